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
    /// Learner updates per run, mean (what the replay ratio costs).
    pub learner_updates: f64,
    /// Each run's steps per episode (for the bootstrap over runs).
    pub run_curves: Vec<Vec<f64>>,
    /// Across-run mean steps per episode over each of [`WINDOWS`] (1-based, inclusive).
    pub window_means: Vec<((usize, usize), f64)>,
    /// The first crossing of 1.1 × option-critic's final mean that holds for
    /// [`PERSIST`] episodes, with its bootstrap interval over runs.
    pub persistent_to_threshold: Crossing,
    /// The same for each of [`LEVELS`].
    pub persistent_to_level: Vec<Crossing>,
    /// The final option-value estimates (M_α¹, option-critic's Q_Ω) minus the exact option
    /// values of the acting policy: mean over cells and options, then mean and sd over runs
    /// (NaN without option values).
    pub value_bias: (f64, f64),
    /// The root mean square of that error, mean over runs.
    pub value_rmse: f64,
    /// Non-stationary protocol: the recovery after the switch ([`Recovery`]).
    pub recovery: Option<Recovery>,
}

/// How an algorithm recovers from the non-stationary switch: its own level before the switch
/// (the across-run mean steps per episode over the 100 episodes before it) and the episodes
/// after the switch until the smoothed across-run mean (10 episodes, over post-switch episodes
/// only) is back at or below 1.1 × that level: first touch, and persistent for [`PERSIST`]
/// episodes with its bootstrap interval.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovery {
    /// The pre-switch level.
    pub pre_switch_level: f64,
    /// Episodes after the switch to the first touch of 1.1 × the level (None: never).
    pub first: Option<usize>,
    /// Episodes after the switch to the persistent crossing, with its interval.
    pub persistent: Crossing,
}

/// [`Recovery`] of `runs`' curves from a switch before episode `switch` (0-based: the first
/// episode of the new task).
pub fn recovery(runs: &[Vec<f64>], switch: usize) -> Option<Recovery> {
    let n = runs.iter().map(|r| r.len()).min()?;
    if switch == 0 || switch >= n {
        return None;
    }
    let all: Vec<&Vec<f64>> = runs.iter().collect();
    let mean = mean_of(&all);
    let before = &mean[switch.saturating_sub(100)..switch];
    let level = before.iter().sum::<f64>() / before.len() as f64;
    let after: Vec<Vec<f64>> = runs.iter().map(|r| r[switch..n].to_vec()).collect();
    Some(Recovery {
        pre_switch_level: level,
        first: episodes_to(&mean[switch..], 1.1 * level),
        persistent: persistent_crossing(&after, 1.1 * level),
    })
}

/// A persistent crossing: the first episode (1-based) from which the smoothed across-run
/// mean stays at or below a level for [`PERSIST`] episodes, and the 2.5 and 97.5 percentiles
/// of the same over [`BOOTSTRAP`] resamples of the runs (None: never, within the episodes).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Crossing {
    /// The crossing on the runs as they are.
    pub episode: Option<usize>,
    /// The bootstrap interval's lower end.
    pub low: Option<usize>,
    /// Its upper end (None: more than 2.5% of resamples never cross).
    pub high: Option<usize>,
}

/// Episodes a crossing must hold for.
pub const PERSIST: usize = 20;
/// Bootstrap resamples of the runs.
pub const BOOTSTRAP: usize = 1000;
/// The windows whose mean steps per episode are reported (1-based, inclusive; cut to the
/// episodes run).
pub const WINDOWS: [(usize, usize); 6] = [
    (1, 50),
    (51, 100),
    (101, 200),
    (201, 300),
    (301, 400),
    (401, 500),
];

/// First episode (1-based) from which the 10-episode smoothed `curve` stays at or below
/// `threshold` for `persist` episodes (all of them inside the curve).
pub fn persistent_episodes_to(curve: &[f64], threshold: f64, persist: usize) -> Option<usize> {
    let s = smooth(curve, 10);
    let mut run = 0usize;
    for (i, &m) in s.iter().enumerate() {
        if m <= threshold {
            run += 1;
            if run >= persist {
                return Some(i + 2 - persist);
            }
        } else {
            run = 0;
        }
    }
    None
}

/// The mean curve of `runs` (equal lengths: the shortest).
fn mean_of(runs: &[&Vec<f64>]) -> Vec<f64> {
    let n = runs.iter().map(|r| r.len()).min().unwrap_or(0);
    (0..n)
        .map(|e| runs.iter().map(|r| r[e]).sum::<f64>() / runs.len().max(1) as f64)
        .collect()
}

/// [`persistent_episodes_to`] on the across-run mean of `runs`, with its bootstrap interval:
/// runs drawn with replacement, [`BOOTSTRAP`] times (a fixed seed: reproducible); a resample
/// that never crosses counts as later than every episode.
pub fn persistent_crossing(runs: &[Vec<f64>], threshold: f64) -> Crossing {
    use rand::{Rng, SeedableRng};
    let all: Vec<&Vec<f64>> = runs.iter().collect();
    let episode = persistent_episodes_to(&mean_of(&all), threshold, PERSIST);
    if runs.is_empty() {
        return Crossing::default();
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x4f0u64);
    let mut draws: Vec<usize> = (0..BOOTSTRAP)
        .map(|_| {
            let pick: Vec<&Vec<f64>> = (0..runs.len())
                .map(|_| &runs[rng.gen_range(0..runs.len())])
                .collect();
            persistent_episodes_to(&mean_of(&pick), threshold, PERSIST).unwrap_or(usize::MAX)
        })
        .collect();
    draws.sort_unstable();
    let at = |q: f64| {
        let i = ((q * (BOOTSTRAP - 1) as f64).round() as usize).min(BOOTSTRAP - 1);
        Some(draws[i]).filter(|&e| e != usize::MAX)
    };
    Crossing {
        episode,
        low: at(0.025),
        high: at(0.975),
    }
}

/// Across-run mean steps per episode over each window of [`WINDOWS`] that starts within
/// `curve`.
pub fn window_means(curve: &[f64]) -> Vec<((usize, usize), f64)> {
    WINDOWS
        .iter()
        .filter(|(a, _)| *a <= curve.len())
        .map(|&(a, b)| {
            let b = b.min(curve.len());
            let xs = &curve[a - 1..b];
            ((a, b), xs.iter().sum::<f64>() / xs.len() as f64)
        })
        .collect()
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
    let run_curves: Vec<Vec<f64>> = runs
        .iter()
        .map(|r| {
            r.episodes[..episodes]
                .iter()
                .map(|e| e.steps as f64)
                .collect()
        })
        .collect();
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
        seconds_per_run: runs.iter().map(|r| r.seconds).sum::<f64>() / runs.len().max(1) as f64,
        learner_updates: runs.iter().map(|r| r.learner.steps as f64).sum::<f64>()
            / runs.len().max(1) as f64,
        window_means: window_means(&mean_curve),
        persistent_to_threshold: Crossing::default(),
        persistent_to_level: LEVELS
            .iter()
            .map(|&l| persistent_crossing(&run_curves, l))
            .collect(),
        run_curves,
        value_bias: (f64::NAN, f64::NAN),
        value_rmse: f64::NAN,
        recovery: None,
        mean_curve,
        sd_curve,
    }
}

/// Exact expected steps of run `r`'s final acting policy (as trained, greedy) and the
/// optimum, on the task in force at its end.
pub fn exact_steps(cfg: &Config, r: &RunResult) -> Result<Exact> {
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
    Ok(Exact {
        acting: expected_steps(&model, &acting, cap),
        greedy: expected_steps(&model, &greedy, cap),
        optimal: model.optimal_steps(),
        value_error: value_error_of(cfg, &mut policy, &model, &acting),
    })
}

/// What the exact evaluation says of one run.
#[derive(Clone, Copy, Debug)]
pub struct Exact {
    /// Expected steps per episode acting as trained.
    pub acting: f64,
    /// The same, greedy.
    pub greedy: f64,
    /// The optimum over primitive policies.
    pub optimal: f64,
    /// (bias, RMSE) of the option-value estimates against the acting policy's exact values
    /// (None: the policy has no option values).
    pub value_error: Option<(f64, f64)>,
}

/// The option-value estimates of `policy` at every cell (its M_α¹ or Q_Ω) against the exact
/// option values of `acting` on `model`, over the options available at each cell.
fn value_error_of(
    cfg: &Config,
    policy: &mut hec_core::agent::DiscretePolicy,
    model: &hec_core::exact::FourRoomsModel,
    acting: &hec_core::exact::PolicyTable,
) -> Option<(f64, f64)> {
    use hec_core::agent::Policy;
    use hec_core::env::{FourRooms, NUM_CELLS};
    let enc = cfg.env.four_rooms.obs;
    let k = acting.k;
    let exact = hec_core::exact::option_values(model, acting, cfg.algo.gamma as f64);
    let mut obs = vec![0.0f32; enc.dim()];
    let mut est = vec![0.0f64; NUM_CELLS * k];
    let mut avail = vec![false; NUM_CELLS * k];
    for s in 0..NUM_CELLS {
        FourRooms::obs_of(s, enc, &mut obs);
        let values = policy.option_values(&obs)?;
        let mask = policy.option_mask(&obs);
        for o in 0..k {
            est[s * k + o] = values[o] as f64;
            avail[s * k + o] = mask & (1 << o) != 0;
        }
    }
    Some(hec_core::exact::value_error(
        &exact,
        &est,
        &avail,
        model.goal(),
        k,
    ))
}

/// Fills the exact-evaluation fields of `s` from its runs.
pub fn add_exact(s: &mut AlgoSummary, cfgs: &[&Config], runs: &[RunResult]) -> Result<()> {
    let mut acting = Vec::new();
    let mut greedy = Vec::new();
    let (mut bias, mut rmse) = (Vec::new(), Vec::new());
    for (cfg, r) in cfgs.iter().zip(runs) {
        let x = exact_steps(cfg, r)?;
        acting.push(x.acting);
        greedy.push(x.greedy);
        s.exact_steps_optimal = x.optimal;
        if let Some((b, e)) = x.value_error {
            bias.push(b);
            rmse.push(e);
        }
    }
    s.exact_steps_acting = mean_sd(&acting);
    s.exact_steps_greedy = mean_sd(&greedy);
    if !bias.is_empty() {
        s.value_bias = mean_sd(&bias);
        s.value_rmse = mean_sd(&rmse).0;
    }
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
    if spec.fixed_options && algo != AlgoName::Ac {
        cfg.use_fixed_options();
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
        if let Some(f) = oc_final {
            s.persistent_to_threshold = persistent_crossing(&s.run_curves, 1.1 * f);
        }
        if spec.nonstationary {
            s.recovery = recovery(&s.run_curves, spec.episodes / 2);
        }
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
        "seconds": s.seconds_per_run,
        "learner_updates": s.learner_updates,
        "persist_episodes": PERSIST,
        "persistent_to_threshold": crossing_json(&s.persistent_to_threshold),
        "persistent_to_level": LEVELS
            .iter()
            .zip(&s.persistent_to_level)
            .map(|(l, c)| (format!("{l}"), crossing_json(c)))
            .collect::<Map<String, Value>>(),
        "window_means": s.window_means.iter().map(|((a, b), m)| json!({
            "episodes": [a, b],
            "mean_steps": m,
        })).collect::<Vec<Value>>(),
        "value_bias": finite(s.value_bias.0),
        "value_bias_sd": finite(s.value_bias.1),
        "value_rmse": finite(s.value_rmse),
        "recovery": s.recovery.as_ref().map(|r| json!({
            "pre_switch_level": r.pre_switch_level,
            "threshold": 1.1 * r.pre_switch_level,
            "episodes_after_switch_first": r.first,
            "episodes_after_switch_persistent": crossing_json(&r.persistent),
        })),
    })
}

/// A crossing as JSON: the episode and its bootstrap interval (null: never).
fn crossing_json(c: &Crossing) -> Value {
    json!({ "episode": c.episode, "ci95": [c.low, c.high] })
}

/// A crossing as a table cell: `episode [low, high]`.
pub fn crossing_cell(c: &Crossing) -> String {
    let ep = |e: Option<usize>| e.map_or("never".into(), |e: usize| e.to_string());
    format!("{} [{}, {}]", ep(c.episode), ep(c.low), ep(c.high))
}

/// A Markdown table of the summaries.
pub fn table(rows: &[(AlgoName, AlgoSummary)]) -> String {
    let mut t = String::from(
        "| algorithm | final mean (sd) | episodes to 1.1×OC | to 30 / 24 / 18 | persistent to 1.1×OC [95% CI] | persistent to 18 [95% CI] | switch rate | option duration | segment entropy | exact acting / greedy | value bias (sd) | updates / run | s / run |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let ep = |e: Option<usize>| e.map_or("never".into(), |e| e.to_string());
    for (a, s) in rows {
        let levels: Vec<String> = s.episodes_to_level.iter().map(|&e| ep(e)).collect();
        t.push_str(&format!(
            "| {a} | {:.1} ({:.1}) | {} | {} | {} | {} | {:.3} | {:.1} | {:.3} | {:.1} / {:.1} | {:+.3} ({:.3}) | {:.0} | {:.1} |\n",
            s.final_mean,
            s.final_sd,
            ep(s.episodes_to_threshold),
            levels.join(" / "),
            crossing_cell(&s.persistent_to_threshold),
            s.persistent_to_level
                .last()
                .map_or("never".into(), crossing_cell),
            s.switch_rate,
            s.mean_option_duration,
            s.segment_entropy,
            s.exact_steps_acting.0,
            s.exact_steps_greedy.0,
            s.value_bias.0,
            s.value_bias.1,
            s.learner_updates,
            s.seconds_per_run,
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
            stage: args.tune_stage,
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
            println!("{algo}: {}\n[algo]\n{}[train]\n{}", p.name, p.toml, p.train);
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
    fn a_crossing_persists_or_does_not_count() {
        // Dips to 10 for 5 episodes at 20..25, then stays at 10 from 60 on.
        let curve: Vec<f64> = (0..100)
            .map(|i| {
                if (20..25).contains(&i) || i >= 60 {
                    10.0
                } else {
                    50.0
                }
            })
            .collect();
        // The smoothed curve dips under 40 at 21..=28 only briefly; for good from 63.
        let first = episodes_to(&curve, 40.0).unwrap();
        let held = persistent_episodes_to(&curve, 40.0, PERSIST).unwrap();
        assert!(first < 30 && held > 60, "{first} {held}");
        assert_eq!(persistent_episodes_to(&curve[..70], 40.0, PERSIST), None);
        // Identical runs: the interval is the point.
        let c = persistent_crossing(&[curve.clone(), curve.clone()], 40.0);
        assert_eq!(
            (c.episode, c.low, c.high),
            (Some(held), Some(held), Some(held))
        );
        // A run that never crosses widens the interval to never.
        let flat = vec![50.0; 100];
        let c = persistent_crossing(&[curve.clone(), flat.clone(), flat], 40.0);
        assert_eq!(c.high, None);
        assert_eq!(
            window_means(&curve[..60]),
            vec![((1, 50), 46.0), ((51, 60), 50.0)]
        );
    }

    #[test]
    fn recovery_counts_from_the_switch() {
        // 100 episodes at 10, then 30 episodes at 200, then 20 again.
        let run: Vec<f64> = (0..200)
            .map(|i| match i {
                0..=99 => 10.0,
                100..=129 => 200.0,
                _ => 10.5,
            })
            .collect();
        let r = recovery(&[run.clone(), run], 100).unwrap();
        assert_eq!(r.pre_switch_level, 10.0);
        // Smoothed over post-switch episodes only: at or below 11 once the window holds
        // no episode at 200, the 40th episode after the switch.
        assert_eq!(r.first, Some(40));
        assert_eq!(r.persistent.episode, Some(40));
        assert_eq!(recovery(&[vec![1.0; 50]], 0), None);
    }

    #[test]
    fn entropy_of_balanced_and_collapsed() {
        assert!((entropy(&[5, 5, 5, 5]) - 4f64.ln()).abs() < 1e-12);
        assert_eq!(entropy(&[9, 0, 0]), 0.0);
        assert_eq!(entropy(&[]), 0.0);
    }
}
