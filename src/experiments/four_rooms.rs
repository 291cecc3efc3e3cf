//! `hec experiment four-rooms`: the paper's Four Rooms comparison. Every algorithm runs the
//! same seeds (spread over the cores), each run writes its CSV, and the results are summarised
//! into a learning-curve plot (mean ±sd over runs), option maps, and a JSON of final
//! performance, speed to option-critic's level, and option balance.

use crate::embedded::{self, RunOptions, RunResult};
use crate::experiments::plot::{self, Curve};
use anyhow::{bail, Context, Result};
use hec_core::config::{AlgoName, Config};
use hec_core::env::ObsEncoding;
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// What to run.
#[derive(Clone, Debug)]
pub struct ExperimentSpec {
    /// Algorithms, in plot order.
    pub algos: Vec<AlgoName>,
    /// Runs (seeds) per algorithm.
    pub runs: usize,
    /// Episodes per run.
    pub episodes: usize,
    /// Fixed hallway options instead of learned ones.
    pub fixed_options: bool,
    /// The non-stationary protocol: at half the episodes the goal moves to one of cells 74,
    /// 75, 84, 85 and the slip rises to 0.45.
    pub nonstationary: bool,
    /// Base seed: run r uses seed + r, for every algorithm.
    pub seed: u64,
    /// Extra TOML applied to every algorithm's defaults.
    pub config_toml: Option<String>,
    /// Where CSVs and plots go.
    pub out_dir: PathBuf,
    /// The results JSON (merged: other settings already in it are kept).
    pub json_path: PathBuf,
    /// Parallel runs.
    pub jobs: usize,
}

/// Summary of one algorithm in one setting.
#[derive(Clone, Debug, PartialEq)]
pub struct AlgoSummary {
    /// Mean over runs of the mean steps per episode over the last 100 episodes.
    pub final_mean: f64,
    /// Standard deviation over runs of that per-run mean.
    pub final_sd: f64,
    /// First episode (1-based) at which the across-run mean, smoothed over 10 episodes, is at
    /// or below 1.1 × option-critic's final mean.
    pub episodes_to_threshold: Option<usize>,
    /// First episode at which the smoothed across-run mean is at or below each of
    /// [`LEVELS`] steps.
    pub episodes_to_level: Vec<Option<usize>>,
    /// Entropy (nats) of the share of steps spent in each option over the last 100 episodes.
    pub option_entropy: f64,
    /// Option terminations per step over the last 100 episodes of all runs.
    pub switch_rate: f64,
    /// Steps per option segment over the last 100 episodes of all runs.
    pub mean_option_duration: f64,
    /// Entropy (nats) of the share of option segments started in each option, last 100
    /// episodes of all runs: balance over options as executed, not per step.
    pub segment_entropy: f64,
    /// Exact expected steps per episode of each run's final acting policy (ε, softmax, β and
    /// slip as trained), on the task in force at the end: mean and sd over runs.
    pub exact_steps_acting: (f64, f64),
    /// The same nets acting greedily (argmax option and action; β as learned).
    pub exact_steps_greedy: (f64, f64),
    /// The fewest expected steps any policy achieves on that task.
    pub exact_steps_optimal: f64,
    /// Mean steps per episode at each episode, across runs.
    pub mean_curve: Vec<f64>,
    /// Standard deviation at each episode, across runs.
    pub sd_curve: Vec<f64>,
    /// Wall-clock seconds per run, mean.
    pub seconds_per_run: f64,
}

/// The absolute levels (steps per episode) whose first crossing is reported.
pub const LEVELS: [f64; 3] = [30.0, 24.0, 18.0];

/// Mean and sample standard deviation.
pub fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 {
        xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// Trailing moving average over `w` values.
pub fn smooth(xs: &[f64], w: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(xs.len());
    let mut acc = 0.0;
    for i in 0..xs.len() {
        acc += xs[i];
        if i >= w {
            acc -= xs[i - w];
        }
        out.push(acc / (i + 1).min(w) as f64);
    }
    out
}

/// Entropy in nats of a histogram.
pub fn entropy(counts: &[u64]) -> f64 {
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return 0.0;
    }
    counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let p = c as f64 / total as f64;
            -p * p.ln()
        })
        .sum::<f64>()
        .max(0.0)
}

/// Summarises the runs of one algorithm (threshold filled in later).
pub fn summarise(runs: &[RunResult]) -> AlgoSummary {
    let episodes = runs.iter().map(|r| r.episodes.len()).min().unwrap_or(0);
    let last = 100.min(episodes);
    let per_run: Vec<f64> = runs
        .iter()
        .map(|r| {
            let tail = &r.episodes[episodes - last..episodes];
            tail.iter().map(|e| e.steps as f64).sum::<f64>() / last.max(1) as f64
        })
        .collect();
    let (final_mean, final_sd) = mean_sd(&per_run);
    let mut mean_curve = Vec::with_capacity(episodes);
    let mut sd_curve = Vec::with_capacity(episodes);
    for e in 0..episodes {
        let xs: Vec<f64> = runs.iter().map(|r| r.episodes[e].steps as f64).collect();
        let (m, s) = mean_sd(&xs);
        mean_curve.push(m);
        sd_curve.push(s);
    }
    let k = runs
        .iter()
        .flat_map(|r| r.episodes.iter().map(|e| e.option_steps.len()))
        .max()
        .unwrap_or(1);
    let mut usage = vec![0u64; k];
    for r in runs {
        for e in &r.episodes[episodes - last..episodes] {
            for (u, c) in usage.iter_mut().zip(&e.option_steps) {
                *u += c;
            }
        }
    }
    let (mut steps, mut switches) = (0u64, 0u64);
    let mut segments = vec![0u64; k];
    for r in runs {
        for e in &r.episodes[episodes - last..episodes] {
            steps += e.steps as u64;
            switches += e.switches;
            for (u, c) in segments.iter_mut().zip(&e.option_segments) {
                *u += c;
            }
        }
    }
    let total_segments: u64 = segments.iter().sum();
    AlgoSummary {
        final_mean,
        final_sd,
        episodes_to_threshold: None,
        episodes_to_level: LEVELS
            .iter()
            .map(|&l| episodes_to(&mean_curve, l))
            .collect(),
        option_entropy: entropy(&usage),
        switch_rate: switches as f64 / steps.max(1) as f64,
        mean_option_duration: steps as f64 / total_segments.max(1) as f64,
        segment_entropy: entropy(&segments),
        exact_steps_acting: (f64::NAN, f64::NAN),
        exact_steps_greedy: (f64::NAN, f64::NAN),
        exact_steps_optimal: f64::NAN,
        mean_curve,
        sd_curve,
        seconds_per_run: runs.iter().map(|r| r.seconds).sum::<f64>() / runs.len().max(1) as f64,
    }
}

/// Exact expected steps of run `r`'s final acting policy (as trained, greedy) and the
/// optimum, on the task in force at its end.
pub fn exact_steps(cfg: &Config, r: &RunResult) -> Result<(f64, f64, f64)> {
    use hec_core::exact::{expected_steps, Acting, FourRoomsModel, PolicyTable};
    let (goal, slip) = r
        .actor
        .grid_task
        .context("the environment is not a known grid task")?;
    let enc = cfg.env.four_rooms.obs;
    let mut policy = hec_core::agent::DiscretePolicy::new(
        cfg,
        enc.dim(),
        4,
        hec_core::agent::fixed_options(cfg),
    );
    hec_core::agent::Policy::load(&mut policy, &r.final_params)?;
    let model = FourRoomsModel::new(goal, slip as f64);
    let cap = cfg.env.four_rooms.max_steps;
    let acting = PolicyTable::from_policy(&mut policy, enc, Acting::AsTrained);
    let greedy = PolicyTable::from_policy(&mut policy, enc, Acting::Greedy);
    Ok((
        expected_steps(&model, &acting, cap),
        expected_steps(&model, &greedy, cap),
        model.optimal_steps(),
    ))
}

/// Fills the exact-evaluation fields of `s` from its runs.
pub fn add_exact(s: &mut AlgoSummary, cfgs: &[&Config], runs: &[RunResult]) -> Result<()> {
    let mut acting = Vec::new();
    let mut greedy = Vec::new();
    for (cfg, r) in cfgs.iter().zip(runs) {
        let (a, g, o) = exact_steps(cfg, r)?;
        acting.push(a);
        greedy.push(g);
        s.exact_steps_optimal = o;
    }
    s.exact_steps_acting = mean_sd(&acting);
    s.exact_steps_greedy = mean_sd(&greedy);
    Ok(())
}

/// First episode (1-based) where the 10-episode smoothed mean is at or below `threshold`.
pub fn episodes_to(curve: &[f64], threshold: f64) -> Option<usize> {
    smooth(curve, 10)
        .iter()
        .position(|&m| m <= threshold)
        .map(|i| i + 1)
}

/// Sets `key` of the JSON object in `path` to `value`, keeping its other keys (a missing or
/// unreadable file starts empty), and writes it back.
pub fn merge_json(path: &Path, key: &str, value: Value) -> Result<()> {
    let mut doc: Map<String, Value> = std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    doc.insert(key.into(), value);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(
        path,
        serde_json::to_string_pretty(&Value::Object(doc))? + "\n",
    )
    .with_context(|| format!("writing {}", path.display()))
}

/// Runs every configuration (embedded mode, `jobs` at a time), writing run `i`'s CSV and
/// checkpoint under `dirs[i]`; the results in the order of `configs`.
pub fn run_parallel(
    configs: &[Config],
    dirs: &[PathBuf],
    labels: &[String],
    jobs: usize,
) -> Result<Vec<RunResult>> {
    let results: Mutex<Vec<Option<RunResult>>> = Mutex::new(vec![None; configs.len()]);
    let next = AtomicUsize::new(0);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let bar = indicatif::ProgressBar::new(configs.len() as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{bar:30} {pos}/{len} runs  {elapsed_precise}  {msg}",
    ) {
        bar.set_style(style);
    }
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= configs.len() {
                    break;
                }
                let opts = RunOptions {
                    out_dir: Some(dirs[i].clone()),
                    progress: false,
                    tensorboard: Some(dirs[i].join("tensorboard")),
                };
                match embedded::run(&configs[i], &opts) {
                    Ok(res) => {
                        bar.set_message(format!("{}: {:.0}s", labels[i], res.seconds));
                        results.lock().expect("results lock")[i] = Some(res);
                    }
                    Err(e) => {
                        *failure.lock().expect("failure lock") = Some(e.context(labels[i].clone()));
                    }
                }
                bar.inc(1);
            });
        }
    });
    bar.finish();
    if let Some(e) = failure.into_inner().expect("failure lock") {
        return Err(e);
    }
    Ok(results
        .into_inner()
        .expect("results lock")
        .into_iter()
        .map(|r| r.expect("every run finished"))
        .collect())
}

/// The name of a setting: `learned` or `fixed`, then `-nonstationary` and `-coords` where
/// they apply.
pub fn setting_name(fixed: bool, nonstationary: bool, obs: ObsEncoding) -> String {
    let mut s = String::from(if fixed { "fixed" } else { "learned" });
    if nonstationary {
        s.push_str("-nonstationary");
    }
    match obs {
        ObsEncoding::Onehot => {}
        ObsEncoding::Coords => s.push_str("-coords"),
        ObsEncoding::CoordsRoom => s.push_str("-coords-room"),
    }
    s
}

/// The configuration of run `r` of `algo` in `spec`'s setting (the algorithm's defaults, then
/// the spec's TOML, then the protocol).
pub fn run_config(spec: &ExperimentSpec, algo: AlgoName, r: usize) -> Result<Config> {
    let mut cfg = Config::load(Some(algo), spec.config_toml.as_deref())?;
    cfg.seed = spec.seed + r as u64;
    cfg.train.episodes = spec.episodes;
    cfg.env.fixed_options = spec.fixed_options && algo != AlgoName::Ac;
    if cfg.env.fixed_options {
        // Only the values learn with fixed options: η reaches them (MOC's fixed-options rule).
        cfg.algo.eta_values = true;
    }
    if spec.nonstationary {
        cfg.env.four_rooms.goal_switch_episode = Some(spec.episodes / 2);
    }
    cfg.validate()?;
    Ok(cfg)
}

/// One algorithm's runs: their configurations and results.
pub type AlgoRuns = (AlgoName, Vec<Config>, Vec<RunResult>);

/// Runs every (algorithm, run) of `spec`, `jobs` at a time, in `spec.algos` order.
pub fn run_all(spec: &ExperimentSpec, setting: &str) -> Result<Vec<AlgoRuns>> {
    let jobs: Vec<(AlgoName, usize)> = spec
        .algos
        .iter()
        .flat_map(|&a| (0..spec.runs).map(move |r| (a, r)))
        .collect();
    let configs = jobs
        .iter()
        .map(|&(a, r)| run_config(spec, a, r))
        .collect::<Result<Vec<_>>>()?;
    let dirs: Vec<PathBuf> = jobs
        .iter()
        .map(|(algo, r)| {
            spec.out_dir
                .join(setting)
                .join(algo.as_str())
                .join(format!("run{r}"))
        })
        .collect();
    let labels: Vec<String> = jobs.iter().map(|(a, r)| format!("{a} run {r}")).collect();
    let results = run_parallel(&configs, &dirs, &labels, spec.jobs)?;
    let mut out: Vec<AlgoRuns> = Vec::new();
    for ((algo, _), (cfg, res)) in jobs.iter().zip(configs.into_iter().zip(results)) {
        match out.iter_mut().find(|(a, _, _)| a == algo) {
            Some((_, c, r)) => {
                c.push(cfg);
                r.push(res);
            }
            None => out.push((*algo, vec![cfg], vec![res])),
        }
    }
    Ok(out)
}

/// Runs the experiment and writes everything; returns the per-algorithm summaries.
pub fn run(spec: &ExperimentSpec) -> Result<Vec<(AlgoName, AlgoSummary)>> {
    let obs = Config::load(None, spec.config_toml.as_deref())?
        .env
        .four_rooms
        .obs;
    let setting = setting_name(spec.fixed_options, spec.nonstationary, obs);
    let setting = setting.as_str();
    let all = run_all(spec, setting)?;
    let mut summaries = Vec::new();
    for (algo, cfgs, runs) in all {
        let mut s = summarise(&runs);
        let refs: Vec<&Config> = cfgs.iter().collect();
        add_exact(&mut s, &refs, &runs)?;
        summaries.push((algo, s, runs));
    }
    let oc_final = summaries
        .iter()
        .find(|(a, _, _)| *a == AlgoName::Oc)
        .map(|(_, s, _)| s.final_mean);
    for (_, s, _) in summaries.iter_mut() {
        s.episodes_to_threshold = oc_final.and_then(|f| episodes_to(&s.mean_curve, 1.1 * f));
    }

    std::fs::create_dir_all(&spec.out_dir)?;
    let smoothed: Vec<(Vec<f64>, Vec<f64>)> = summaries
        .iter()
        .map(|(_, s, _)| (smooth(&s.mean_curve, 10), smooth(&s.sd_curve, 10)))
        .collect();
    let smoothed_curves: Vec<Curve<'_>> = summaries
        .iter()
        .zip(&smoothed)
        .map(|((a, _, _), (m, s))| Curve {
            label: a.as_str(),
            mean: m,
            sd: s,
        })
        .collect();
    plot::learning_curves_log(
        &spec.out_dir.join(format!("four-rooms-{setting}.png")),
        &format!(
            "Four Rooms, {setting}: steps per episode, mean ± sd of {} runs, 10-episode mean",
            spec.runs
        ),
        "steps per episode (log scale)",
        &smoothed_curves,
    )?;
    for (algo, _, runs) in &summaries {
        for (r, run) in runs.iter().enumerate() {
            plot::option_map(
                &spec
                    .out_dir
                    .join(format!("options-{setting}-{algo}-run{r}.png")),
                &format!(
                    "{algo}, {setting}, run {r}: where each option is active (last 100 episodes)"
                ),
                &run.actor.option_map,
                run.actor.grid_task.map_or(62, |(g, _)| g),
            )?;
        }
    }

    let mut algos = Map::new();
    for (algo, s, _) in &summaries {
        algos.insert(algo.as_str().into(), summary_json(s));
    }
    merge_json(
        &spec.json_path,
        setting,
        json!({
            "runs": spec.runs,
            "episodes": spec.episodes,
            "seed": spec.seed,
            "threshold": oc_final.map(|f| 1.1 * f),
            "levels": LEVELS,
            "algos": algos,
        }),
    )?;
    Ok(summaries.into_iter().map(|(a, s, _)| (a, s)).collect())
}

/// The JSON of one summary (curves left out).
pub fn summary_json(s: &AlgoSummary) -> Value {
    let finite = |x: f64| if x.is_finite() { json!(x) } else { Value::Null };
    json!({
        "final_mean": s.final_mean,
        "final_sd": s.final_sd,
        "episodes_to_threshold": s.episodes_to_threshold,
        "episodes_to_level": LEVELS
            .iter()
            .zip(&s.episodes_to_level)
            .map(|(l, e)| (format!("{l}"), json!(e)))
            .collect::<Map<String, Value>>(),
        "switch_rate": s.switch_rate,
        "mean_option_duration": s.mean_option_duration,
        "segment_entropy": s.segment_entropy,
        "option_entropy": s.option_entropy,
        "exact_steps_acting": finite(s.exact_steps_acting.0),
        "exact_steps_acting_sd": finite(s.exact_steps_acting.1),
        "exact_steps_greedy": finite(s.exact_steps_greedy.0),
        "exact_steps_greedy_sd": finite(s.exact_steps_greedy.1),
        "exact_steps_optimal": finite(s.exact_steps_optimal),
        "seconds_per_run": s.seconds_per_run,
    })
}

/// A Markdown table of the summaries.
pub fn table(rows: &[(AlgoName, AlgoSummary)]) -> String {
    let mut t = String::from(
        "| algorithm | final mean (sd) | episodes to 1.1×OC | to 30 / 24 / 18 | switch rate | option duration | segment entropy | exact acting / greedy |\n|---|---|---|---|---|---|---|---|\n",
    );
    let ep = |e: Option<usize>| e.map_or("never".into(), |e| e.to_string());
    for (a, s) in rows {
        let levels: Vec<String> = s.episodes_to_level.iter().map(|&e| ep(e)).collect();
        t.push_str(&format!(
            "| {a} | {:.1} ({:.1}) | {} | {} | {:.3} | {:.1} | {:.3} | {:.1} / {:.1} |\n",
            s.final_mean,
            s.final_sd,
            ep(s.episodes_to_threshold),
            levels.join(" / "),
            s.switch_rate,
            s.mean_option_duration,
            s.segment_entropy,
            s.exact_steps_acting.0,
            s.exact_steps_greedy.0,
        ));
    }
    t
}

/// Where a run's files go by default.
pub fn default_out(setting_fixed: bool) -> PathBuf {
    Path::new("runs").join(if setting_fixed {
        "four-rooms-fixed"
    } else {
        "four-rooms"
    })
}

/// `hec experiment four-rooms` (and its tuning search with `--tune`).
pub fn drive(args: super::ExperimentArgs) -> anyhow::Result<()> {
    let grid = super::GridRuns::of(&args, super::GridDefaults::FOUR_ROOMS)?;
    if args.tune {
        if args.tune_points == 0 {
            bail!("--tune-points must be at least 1");
        }
        if args.tune_max_switch_rate.is_nan() || args.tune_max_switch_rate < 0.0 {
            bail!("--tune-max-switch-rate must be a number at least 0");
        }
        let spec = super::tune::TuneSpec {
            algos: grid.algos,
            episodes: grid.episodes,
            fixed_options: args.fixed_options,
            points: args.tune_points,
            round_seeds: super::tune::default_rounds(),
            max_switch_rate: args.tune_max_switch_rate,
            config_toml: crate::read_config(&args.config)?,
            out_dir: args
                .out
                .unwrap_or_else(|| PathBuf::from("runs/four-rooms-tuning")),
            json_path: args
                .json
                .unwrap_or_else(|| PathBuf::from("docs/results/four-rooms-tuning.json")),
            jobs: grid.jobs,
        };
        for (algo, p) in super::tune::run(&spec)? {
            println!("{algo}: {}\n{}", p.name, p.toml);
        }
        return Ok(());
    }
    let spec = ExperimentSpec {
        algos: grid.algos,
        runs: grid.runs,
        episodes: grid.episodes,
        fixed_options: args.fixed_options,
        nonstationary: args.nonstationary,
        seed: args.seed,
        config_toml: crate::read_config(&args.config)?,
        out_dir: args.out.unwrap_or_else(|| default_out(args.fixed_options)),
        json_path: args
            .json
            .unwrap_or_else(|| PathBuf::from("docs/results/four-rooms.json")),
        jobs: grid.jobs,
    };
    let rows = run(&spec)?;
    println!("{}", table(&rows));
    Ok(())
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_and_threshold() {
        let xs = [10.0, 8.0, 6.0, 4.0];
        assert_eq!(smooth(&xs, 2), vec![10.0, 9.0, 7.0, 5.0]);
        let curve: Vec<f64> = (0..50).map(|i| 100.0 - i as f64).collect();
        // Smoothed over 10, value at index i (≥ 9) is 100 − i + 4.5.
        assert_eq!(episodes_to(&curve, 60.0), Some(46));
        assert_eq!(episodes_to(&curve, 1.0), None);
    }

    #[test]
    fn entropy_of_balanced_and_collapsed() {
        assert!((entropy(&[5, 5, 5, 5]) - 4f64.ln()).abs() < 1e-12);
        assert_eq!(entropy(&[9, 0, 0]), 0.0);
        assert_eq!(entropy(&[]), 0.0);
    }
}
