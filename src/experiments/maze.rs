//! `hec experiment point-maze` (and `point-wall`): the paper's continuous-control comparison on
//! the native point mazes. OptionEM and option-critic with each number of options, GEM and
//! TD3, the same seeds for every variant (spread over the cores); per variant the mean (sd)
//! over runs of the final return and success rate (the paper's Table 3 form), learning curves,
//! and the map of where each option is active for OptionEM.

use crate::embedded::RunResult;
use crate::experiments::four_rooms::{entropy, mean_sd, merge_json, run_parallel, smooth};
use crate::experiments::plot::{self, Curve};
use anyhow::{bail, Context, Result};
use hec_actor::EpisodeReport;
use hec_core::config::{AlgoName, Config};
use hec_core::env::point_maze::MazeMap;
use hec_core::env::{self, MazeLayout};
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};

/// One algorithm with one number of options.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    /// Algorithm.
    pub algo: AlgoName,
    /// K (1 for GEM and TD3).
    pub options: usize,
}

impl Variant {
    /// `optionem-4`, `oc-2`, `gem`, `td3`.
    pub fn label(&self) -> String {
        if self.algo.has_options() {
            format!("{}-{}", self.algo, self.options)
        } else {
            self.algo.to_string()
        }
    }
}

/// Every algorithm with options at each K, the others once.
pub fn variants(algos: &[AlgoName], options: &[usize]) -> Vec<Variant> {
    algos
        .iter()
        .flat_map(|&algo| {
            let ks: Vec<usize> = if algo.has_options() {
                options.to_vec()
            } else {
                vec![1]
            };
            ks.into_iter().map(move |options| Variant { algo, options })
        })
        .collect()
}

/// What to run.
#[derive(Clone, Debug)]
pub struct MazeSpec {
    /// `point-umaze` or `point-wall`.
    pub env: String,
    /// Variants, in table order.
    pub variants: Vec<Variant>,
    /// Runs (seeds) per variant.
    pub runs: usize,
    /// Episodes per run.
    pub episodes: usize,
    /// Base seed: run r uses seed + r for every variant (and, on the wall maze, walls placed
    /// by that seed).
    pub seed: u64,
    /// Extra TOML applied to every variant's defaults.
    pub config_toml: Option<String>,
    /// Where CSVs and plots go.
    pub out_dir: PathBuf,
    /// The results JSON (other environments already in it are kept).
    pub json_path: PathBuf,
    /// Parallel runs.
    pub jobs: usize,
}

/// One variant's summary.
#[derive(Clone, Debug)]
pub struct MazeSummary {
    /// The variant.
    pub variant: Variant,
    /// Mean over runs of the mean return over the final episodes.
    pub return_mean: f64,
    /// Standard deviation over runs of that per-run mean.
    pub return_sd: f64,
    /// Mean over runs of the share of the final episodes that reached the goal.
    pub success_mean: f64,
    /// Standard deviation over runs of that share.
    pub success_sd: f64,
    /// Episodes counted as final.
    pub final_episodes: usize,
    /// Entropy (nats) of the share of final-episode steps in each option.
    pub option_entropy: f64,
    /// Terminations per step over the final episodes (all runs).
    pub switch_rate: f64,
    /// Final-episode steps per option segment (all runs).
    pub mean_option_duration: f64,
    /// Entropy (nats) of the share of final-episode option segments per option.
    pub segment_entropy: f64,
    /// Each run's switch rate over its final episodes.
    pub switch_rates: Vec<f64>,
    /// Wall-clock seconds per run, mean.
    pub seconds_per_run: f64,
}

impl MazeSummary {
    /// The summary as the results JSON holds it.
    pub(crate) fn json(&self) -> serde_json::Value {
        json!({
            "algo": self.variant.algo.as_str(),
            "options": self.variant.options,
            "return_mean": self.return_mean,
            "return_sd": self.return_sd,
            "success_mean": self.success_mean,
            "success_sd": self.success_sd,
            "option_entropy": self.option_entropy,
            "switch_rate": self.switch_rate,
            "mean_option_duration": self.mean_option_duration,
            "segment_entropy": self.segment_entropy,
            "switch_rates": self.switch_rates,
            "seconds_per_run": self.seconds_per_run,
        })
    }
}

/// A variant's summary from its runs' episode reports and wall-clock seconds.
pub(crate) fn summarise(variant: Variant, runs: &[(&[EpisodeReport], f64)]) -> MazeSummary {
    let episodes = runs.iter().map(|r| r.0.len()).min().unwrap_or(0);
    let last = (episodes / 5).max(10).min(episodes);
    let from = episodes - last;
    let returns: Vec<f64> = runs
        .iter()
        .map(|&(r, _)| {
            r[from..episodes].iter().map(|e| e.ret as f64).sum::<f64>() / last.max(1) as f64
        })
        .collect();
    let success: Vec<f64> = runs
        .iter()
        .map(|&(r, _)| {
            r[from..episodes].iter().filter(|e| e.solved).count() as f64 / last.max(1) as f64
        })
        .collect();
    let (return_mean, return_sd) = mean_sd(&returns);
    let (success_mean, success_sd) = mean_sd(&success);
    let k = variant.options.max(1);
    let (mut usage, mut segments) = (vec![0u64; k], vec![0u64; k]);
    let (mut steps, mut switches) = (0u64, 0u64);
    let mut switch_rates = Vec::with_capacity(runs.len());
    for &(r, _) in runs {
        let (mut run_steps, mut run_switches) = (0u64, 0u64);
        for e in &r[from..episodes] {
            for (u, c) in usage.iter_mut().zip(&e.option_steps) {
                *u += c;
            }
            for (u, c) in segments.iter_mut().zip(&e.option_segments) {
                *u += c;
            }
            run_steps += e.steps as u64;
            run_switches += e.switches;
        }
        switch_rates.push(run_switches as f64 / run_steps.max(1) as f64);
        steps += run_steps;
        switches += run_switches;
    }
    let total_segments: u64 = segments.iter().sum();
    MazeSummary {
        variant,
        return_mean,
        return_sd,
        success_mean,
        success_sd,
        final_episodes: last,
        option_entropy: entropy(&usage),
        switch_rate: switches as f64 / steps.max(1) as f64,
        mean_option_duration: steps as f64 / total_segments.max(1) as f64,
        segment_entropy: entropy(&segments),
        switch_rates,
        seconds_per_run: runs.iter().map(|r| r.1).sum::<f64>() / runs.len().max(1) as f64,
    }
}

/// The configuration of one run.
fn config(spec: &MazeSpec, v: Variant, run: usize) -> Result<Config> {
    let mut cfg = Config::load_for(Some(v.algo), Some(&spec.env), spec.config_toml.as_deref())?;
    cfg.algo.options = v.options;
    cfg.seed = spec.seed + run as u64;
    cfg.env.point_maze.wall_seed = cfg.seed;
    cfg.train.episodes = spec.episodes;
    cfg.validate()?;
    Ok(cfg)
}

/// The returns of every episode of run `dir` (its metrics.csv).
fn csv_returns(dir: &std::path::Path) -> Result<Vec<f64>> {
    let path = dir.join("metrics.csv");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .context("empty metrics.csv")?
        .split(',')
        .collect();
    let col = header
        .iter()
        .position(|h| *h == "return")
        .context("metrics.csv has no return column")?;
    lines
        .map(|l| {
            l.split(',')
                .nth(col)
                .context("short row")?
                .parse::<f64>()
                .with_context(|| format!("a return in {}", path.display()))
        })
        .collect()
}

/// Return curves of `per_variant[variant][run][episode]` into `path`: mean ± sd over runs,
/// smoothed over 10 episodes, over the episodes every run has.
pub(crate) fn return_curves(
    path: &std::path::Path,
    env: &str,
    runs: usize,
    labels: &[String],
    per_variant: &[Vec<Vec<f64>>],
) -> Result<()> {
    let smoothed: Vec<(Vec<f64>, Vec<f64>)> = per_variant
        .iter()
        .map(|runs| {
            let episodes = runs.iter().map(Vec::len).min().unwrap_or(0);
            let (mut mean, mut sd) = (Vec::new(), Vec::new());
            for e in 0..episodes {
                let xs: Vec<f64> = runs.iter().map(|r| r[e]).collect();
                let (m, s) = mean_sd(&xs);
                mean.push(m);
                sd.push(s);
            }
            (smooth(&mean, 10), smooth(&sd, 10))
        })
        .collect();
    let curves: Vec<Curve<'_>> = labels
        .iter()
        .zip(&smoothed)
        .map(|(l, (m, s))| Curve {
            label: l,
            mean: m,
            sd: s,
        })
        .collect();
    plot::learning_curves(
        path,
        &format!("{env}: return per episode (mean ± sd over {runs} runs, smoothed over 10)"),
        "return",
        &curves,
    )
}

/// The runs of one variant: each run's episode reports and wall-clock seconds.
pub(crate) type VariantRuns<'a> = (Variant, Vec<(&'a [EpisodeReport], f64)>);

/// What both maze drivers (the point mazes here, Ant in [`super::ant`]) make of one
/// environment's runs: each variant's summary, the return curves (`{env}-returns.png` under
/// `out_dir`) and each variant's entry of the results JSON.
pub(crate) fn summarise_env(
    out_dir: &Path,
    env: &str,
    runs: usize,
    per_variant: &[VariantRuns<'_>],
) -> Result<(Vec<MazeSummary>, Map<String, Value>)> {
    let summaries: Vec<MazeSummary> = per_variant
        .iter()
        .map(|(v, reports)| summarise(*v, reports))
        .collect();
    std::fs::create_dir_all(out_dir)?;
    let labels: Vec<String> = summaries.iter().map(|s| s.variant.label()).collect();
    let returns: Vec<Vec<Vec<f64>>> = per_variant
        .iter()
        .map(|(_, reports)| {
            reports
                .iter()
                .map(|(episodes, _)| episodes.iter().map(|e| e.ret as f64).collect())
                .collect()
        })
        .collect();
    return_curves(
        &out_dir.join(format!("{env}-returns.png")),
        env,
        runs,
        &labels,
        &returns,
    )?;
    let variants = summaries
        .iter()
        .map(|s| (s.variant.label(), s.json()))
        .collect();
    Ok((summaries, variants))
}

/// The map of where each option of OptionEM variant `v` is active over run 0's final `last`
/// episodes (`counts`: per bin of `maze`, the steps in each option), as
/// `{env}-options-{label}.png` under `out_dir`.
pub(crate) fn option_map(
    out_dir: &Path,
    env: &str,
    v: Variant,
    last: usize,
    counts: &[Vec<u64>],
    maze: &MazeMap,
) -> Result<()> {
    plot::maze_option_map(
        &out_dir.join(format!("{env}-options-{}.png", v.label())),
        &format!(
            "{env}, {}: where each option is active (run 0, last {last} episodes)",
            v.label()
        ),
        counts,
        maze,
    )
}

/// What every maze result records beside its variants: the grid and the learner settings of
/// `sample`, a run's configuration.
pub(crate) fn settings_json(
    sample: &Config,
    (runs, episodes, seed): (usize, usize, u64),
    summaries: &[MazeSummary],
    variants: Map<String, Value>,
) -> Value {
    json!({
        "runs": runs,
        "episodes": episodes,
        "final_episodes": summaries.first().map(|s| s.final_episodes),
        "seed": seed,
        "hidden": sample.algo.hidden,
        "batch_size": sample.algo.batch_size,
        "learning_starts": sample.train.learning_starts,
        "variants": variants,
    })
}

/// `--options` of both maze drivers: every K in 1..=64.
pub(crate) fn check_options(options: &[usize]) -> Result<()> {
    if options.iter().any(|&k| k == 0 || k > 64) {
        bail!("--options must lie in 1..=64");
    }
    Ok(())
}

/// Draws the learning curves again from the runs' CSVs under `spec.out_dir`, without
/// training (for a plot changed after the runs).
pub fn replot(spec: &MazeSpec) -> Result<()> {
    let labels: Vec<String> = spec.variants.iter().map(Variant::label).collect();
    let per_variant = labels
        .iter()
        .map(|l| {
            (0..spec.runs)
                .map(|r| csv_returns(&spec.out_dir.join(l).join(format!("run{r}"))))
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<Vec<_>>>()?;
    return_curves(
        &spec.out_dir.join(format!("{}-returns.png", spec.env)),
        &spec.env,
        spec.runs,
        &labels,
        &per_variant,
    )
}

/// Runs the experiment, writes the plots and the JSON; returns the summaries.
pub fn run(spec: &MazeSpec) -> Result<Vec<MazeSummary>> {
    let Some(layout) = env::maze_layout(&spec.env) else {
        bail!(
            "unknown maze `{}` (expected point-umaze or point-wall)",
            spec.env
        );
    };
    let jobs: Vec<(Variant, usize)> = spec
        .variants
        .iter()
        .flat_map(|&v| (0..spec.runs).map(move |r| (v, r)))
        .collect();
    let configs = jobs
        .iter()
        .map(|&(v, r)| config(spec, v, r))
        .collect::<Result<Vec<_>>>()?;
    let dirs: Vec<PathBuf> = jobs
        .iter()
        .map(|(v, r)| spec.out_dir.join(v.label()).join(format!("run{r}")))
        .collect();
    let labels: Vec<String> = jobs
        .iter()
        .map(|(v, r)| format!("{} run {r}", v.label()))
        .collect();
    let results = run_parallel(&configs, &dirs, &labels, spec.jobs)?;

    let per_variant: Vec<(Variant, Vec<&RunResult>)> = spec
        .variants
        .iter()
        .map(|&v| {
            let runs = jobs
                .iter()
                .zip(&results)
                .filter(|((w, _), _)| *w == v)
                .map(|(_, r)| r)
                .collect();
            (v, runs)
        })
        .collect();
    let reports: Vec<VariantRuns<'_>> = per_variant
        .iter()
        .map(|(v, runs)| {
            let r = runs.iter().map(|r| (&r.episodes[..], r.seconds)).collect();
            (*v, r)
        })
        .collect();
    let (summaries, variants) = summarise_env(&spec.out_dir, &spec.env, spec.runs, &reports)?;
    // The option map of run 0 (option identities differ between runs) of every OptionEM
    // variant, on run 0's maze.
    for (v, runs) in &per_variant {
        if v.algo != AlgoName::Optionem {
            continue;
        }
        let Some(run0) = runs.first() else { continue };
        let maze = match layout {
            MazeLayout::UMaze => MazeMap::u_maze(),
            MazeLayout::Wall => {
                let c = config(spec, *v, 0)?;
                MazeMap::wall_maze(c.env.point_maze.walls, c.env.point_maze.wall_seed)
            }
        };
        option_map(
            &spec.out_dir,
            &spec.env,
            *v,
            100,
            &run0.actor.option_map,
            &maze,
        )?;
    }

    let sample = configs.first().context("no runs")?;
    let grid = (spec.runs, spec.episodes, spec.seed);
    let mut results = settings_json(sample, grid, &summaries, variants);
    results["max_steps"] = json!(sample.env.point_maze.max_steps);
    results["reward"] = json!(sample.env.point_maze.reward);
    merge_json(&spec.json_path, &spec.env, results)?;
    Ok(summaries)
}

/// The Markdown table (the paper's Table 3 form: mean (sd) over runs).
pub fn table(rows: &[MazeSummary]) -> String {
    let mut t = String::from(
        "| algorithm | options | final return | success rate | switch rate | mean option duration | segment entropy (nats) | s per run |\n|---|---|---|---|---|---|---|---|\n",
    );
    for s in rows {
        let options = |x: String| {
            if s.variant.algo.has_options() {
                x
            } else {
                "—".into()
            }
        };
        t.push_str(&format!(
            "| {} | {} | {:.1} ({:.1}) | {:.2} ({:.2}) | {} | {} | {} | {:.0} |\n",
            s.variant.algo,
            s.variant.options,
            s.return_mean,
            s.return_sd,
            s.success_mean,
            s.success_sd,
            options(format!("{:.3}", s.switch_rate)),
            options(format!("{:.1}", s.mean_option_duration)),
            options(format!("{:.3}", s.segment_entropy)),
            s.seconds_per_run
        ));
    }
    t
}

/// `hec experiment point-umaze` and `point-wall`.
pub fn drive(args: super::ExperimentArgs) -> anyhow::Result<()> {
    let grid = super::GridRuns::of(&args, super::GridDefaults::MAZE)?;
    check_options(&args.options)?;
    let spec = MazeSpec {
        env: args.name.as_str().to_string(),
        variants: variants(&grid.algos, &args.options),
        runs: grid.runs,
        episodes: grid.episodes,
        seed: args.seed,
        config_toml: crate::read_config(&args.config)?,
        out_dir: args
            .out
            .unwrap_or_else(|| PathBuf::from("runs").join(args.name.as_str())),
        json_path: args
            .json
            .unwrap_or_else(|| PathBuf::from("docs/results/point-maze.json")),
        jobs: grid.jobs,
    };
    if args.replot {
        return replot(&spec);
    }
    let rows = run(&spec)?;
    println!("{}", table(&rows));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_expand_options_only_where_there_are_options() {
        let v = variants(
            &[
                AlgoName::Optionem,
                AlgoName::Gem,
                AlgoName::Oc,
                AlgoName::Td3,
            ],
            &[2, 4],
        );
        let labels: Vec<String> = v.iter().map(Variant::label).collect();
        assert_eq!(
            labels,
            ["optionem-2", "optionem-4", "gem", "oc-2", "oc-4", "td3"]
        );
    }
}
