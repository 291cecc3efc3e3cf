//! `hec experiment four-rooms`: the paper's Four Rooms comparison. Every algorithm runs the
//! same seeds (spread over the cores), each run writes its CSV, and the results are summarised
//! into a learning-curve plot (mean ±sd over runs), option maps, and a JSON of final
//! performance, speed to option-critic's level, and option balance.

use crate::embedded::{self, RunOptions, RunResult};
use crate::plot::{self, Curve};
use anyhow::{Context, Result};
use hec_core::config::{AlgoName, Config};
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
    /// Entropy (nats) of the share of steps spent in each option over the last 100 episodes.
    pub option_entropy: f64,
    /// Mean steps per episode at each episode, across runs.
    pub mean_curve: Vec<f64>,
    /// Standard deviation at each episode, across runs.
    pub sd_curve: Vec<f64>,
    /// Wall-clock seconds per run, mean.
    pub seconds_per_run: f64,
}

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
    AlgoSummary {
        final_mean,
        final_sd,
        episodes_to_threshold: None,
        option_entropy: entropy(&usage),
        mean_curve,
        sd_curve,
        seconds_per_run: runs.iter().map(|r| r.seconds).sum::<f64>() / runs.len().max(1) as f64,
    }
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

/// Runs the experiment and writes everything; returns the per-algorithm summaries.
pub fn run(spec: &ExperimentSpec) -> Result<Vec<(AlgoName, AlgoSummary)>> {
    let setting = if spec.fixed_options {
        "fixed"
    } else {
        "learned"
    };
    let jobs: Vec<(AlgoName, usize)> = spec
        .algos
        .iter()
        .flat_map(|&a| (0..spec.runs).map(move |r| (a, r)))
        .collect();
    let mut configs = Vec::new();
    for &(algo, r) in &jobs {
        let mut cfg = Config::load(Some(algo), spec.config_toml.as_deref())?;
        cfg.seed = spec.seed + r as u64;
        cfg.train.episodes = spec.episodes;
        cfg.env.fixed_options = spec.fixed_options && algo != AlgoName::Ac;
        cfg.validate()?;
        configs.push(cfg);
    }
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

    let mut summaries = Vec::new();
    for &algo in &spec.algos {
        let runs: Vec<RunResult> = jobs
            .iter()
            .zip(&results)
            .filter(|((a, _), _)| *a == algo)
            .map(|(_, r)| r.clone())
            .collect();
        summaries.push((algo, summarise(&runs), runs));
    }
    let oc_final = summaries
        .iter()
        .find(|(a, _, _)| *a == AlgoName::Oc)
        .map(|(_, s, _)| s.final_mean);
    for (_, s, _) in summaries.iter_mut() {
        s.episodes_to_threshold = oc_final.and_then(|f| episodes_to(&s.mean_curve, 1.1 * f));
    }

    std::fs::create_dir_all(&spec.out_dir)?;
    let curves: Vec<Curve<'_>> = summaries
        .iter()
        .map(|(a, s, _)| Curve {
            label: a.as_str(),
            mean: &s.mean_curve,
            sd: &s.sd_curve,
        })
        .collect();
    let smoothed: Vec<(Vec<f64>, Vec<f64>)> = curves
        .iter()
        .map(|c| (smooth(c.mean, 10), smooth(c.sd, 10)))
        .collect();
    let smoothed_curves: Vec<Curve<'_>> = curves
        .iter()
        .zip(&smoothed)
        .map(|(c, (m, s))| Curve {
            label: c.label,
            mean: m,
            sd: s,
        })
        .collect();
    plot::learning_curves(
        &spec.out_dir.join(format!("four-rooms-{setting}.png")),
        &format!("Four Rooms, {setting} options: steps per episode (mean ± sd over {} runs, smoothed over 10)", spec.runs),
        "steps per episode",
        &smoothed_curves,
    )?;
    for (algo, _, runs) in &summaries {
        let mut map: Vec<Vec<u64>> = Vec::new();
        for r in runs {
            for (id, row) in r.actor.option_map.iter().enumerate() {
                if map.len() <= id {
                    map.resize(id + 1, vec![0; row.len()]);
                }
                for (m, c) in map[id].iter_mut().zip(row) {
                    *m += c;
                }
            }
        }
        plot::option_map(
            &spec.out_dir.join(format!("options-{setting}-{algo}.png")),
            &format!("{algo}, {setting} options: where each option is active (last 100 episodes, all runs)"),
            &map,
            62,
        )?;
    }

    let mut algos = Map::new();
    for (algo, s, _) in &summaries {
        algos.insert(
            algo.as_str().into(),
            json!({
                "final_mean": s.final_mean,
                "final_sd": s.final_sd,
                "episodes_to_threshold": s.episodes_to_threshold,
                "option_entropy": s.option_entropy,
                "seconds_per_run": s.seconds_per_run,
            }),
        );
    }
    merge_json(
        &spec.json_path,
        setting,
        json!({
            "runs": spec.runs,
            "episodes": spec.episodes,
            "seed": spec.seed,
            "threshold": oc_final.map(|f| 1.1 * f),
            "algos": algos,
        }),
    )?;
    Ok(summaries.into_iter().map(|(a, s, _)| (a, s)).collect())
}

/// A Markdown table of the summaries.
pub fn table(rows: &[(AlgoName, AlgoSummary)]) -> String {
    let mut t = String::from("| algorithm | final mean steps | final sd | episodes to 1.1×OC | option entropy (nats) |\n|---|---|---|---|---|\n");
    for (a, s) in rows {
        t.push_str(&format!(
            "| {a} | {:.1} | {:.1} | {} | {:.3} |\n",
            s.final_mean,
            s.final_sd,
            s.episodes_to_threshold
                .map_or("never".into(), |e| e.to_string()),
            s.option_entropy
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
