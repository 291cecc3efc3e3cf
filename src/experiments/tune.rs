//! `hec experiment four-rooms --tune`: the same tuning budget for every algorithm. Each gets
//! the paper's Table 1 point (plain SGD, learning rate 0.8, or 0.2 for actor-critic, η = 0.3
//! where η applies) and the same number of further points drawn without replacement from its
//! grid (entropy, learning rate, softmax temperature, ξ, η, termination advantage, target
//! period where they apply),
//! then successive halving on the tuning seeds: every point on the first seeds, the better
//! half on more seeds, and so on. A point's score is the mean over its runs of the mean steps
//! per episode over the whole run (the area under the learning curve: speed and final level
//! together; lower is better). For algorithms with options, points whose runs switch option
//! on more than `max_switch_rate` of their steps (last 100 episodes) rank after every point
//! that does not: per-step switching is a mixture of policies, not options. Evaluation seeds
//! are never used here.

use crate::embedded::RunResult;
use crate::experiments::four_rooms::{mean_sd, merge_json, run_parallel};
use anyhow::Result;
use hec_core::config::{AlgoName, Config};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde_json::{json, Value};
use std::path::PathBuf;

/// What to tune.
#[derive(Clone, Debug)]
pub struct TuneSpec {
    /// Algorithms.
    pub algos: Vec<AlgoName>,
    /// Episodes per run.
    pub episodes: usize,
    /// Fixed hallway options.
    pub fixed_options: bool,
    /// Points per algorithm (the Table 1 point included).
    pub points: usize,
    /// Seeds added in each round (round r runs the survivors on the seeds of rounds 0..=r).
    pub round_seeds: Vec<Vec<u64>>,
    /// Extra TOML under every point.
    pub config_toml: Option<String>,
    /// Where the runs go.
    pub out_dir: PathBuf,
    /// The tuning record (JSON).
    pub json_path: PathBuf,
    /// Parallel runs.
    pub jobs: usize,
    /// The largest switch rate a point of an algorithm with options may have to rank by its
    /// score among the admissible points (1: no constraint).
    pub max_switch_rate: f64,
}

/// The default schedule, with 12 points: every point on seeds 100–101, the better 6 also on
/// 102–103, the better 3 also on 104–107, the better 2 also on 108–115; the best of those
/// wins (24 + 12 + 12 + 16 = 64 runs per algorithm).
pub fn default_rounds() -> Vec<Vec<u64>> {
    vec![
        vec![100, 101],
        vec![102, 103],
        vec![104, 105, 106, 107],
        (108..116).collect(),
    ]
}

/// One candidate: a name and the TOML it lays over the algorithm's defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Short description.
    pub name: String,
    /// `[algo]` keys, as TOML.
    pub toml: String,
}

/// The Table 1 point of `algo`.
pub fn table1_point(algo: AlgoName) -> Point {
    let lr = if algo == AlgoName::Ac { 0.2 } else { 0.8 };
    let eta = matches!(algo, AlgoName::Optionem | AlgoName::Moc);
    let mut toml =
        format!("optimizer = \"sgd\"\nlr_value = {lr}\nlr_policy = {lr}\nlr_termination = {lr}\n");
    if eta {
        toml.push_str("eta = 0.3\n");
    }
    Point {
        name: format!("table1 sgd lr={lr}{}", if eta { " eta=0.3" } else { "" }),
        toml,
    }
}

/// Every point of `algo`'s grid (the product of its axes), in a fixed order.
pub fn grid(algo: AlgoName) -> Vec<Point> {
    type Axis = (&'static str, Vec<&'static str>);
    let mut axes: Vec<Axis> = vec![
        ("entropy", vec!["0.01", "0.003", "0.001"]),
        ("lr", vec!["1e-3", "3e-3"]),
        ("temperature", vec!["1.0", "0.3"]),
    ];
    if algo.has_options() {
        axes.push(("deliberation_cost", vec!["0.0", "0.01", "0.03"]));
        axes.push(("termination_q", vec!["\"head\"", "\"expected\""]));
        axes.push(("termination_v", vec!["\"max\"", "\"policy\""]));
    }
    match algo {
        AlgoName::Optionem => {
            axes.push(("eta", vec!["0.0", "0.3", "1.0"]));
            axes.push(("replan_every", vec!["100", "200", "400"]));
            axes.push(("alpha_on", vec!["\"all\"", "\"option-starts\""]));
        }
        AlgoName::Moc => axes.push(("eta", vec!["0.3", "0.5", "1.0"])),
        _ => {}
    }
    let mut points = vec![Point {
        name: String::new(),
        toml: String::new(),
    }];
    for (key, values) in &axes {
        let mut next = Vec::new();
        for p in &points {
            for v in values {
                let (name, toml) = if *key == "lr" {
                    (
                        format!("{} lr={v}", p.name),
                        format!(
                            "{}lr_value = {v}\nlr_policy = {v}\nlr_termination = {v}\n",
                            p.toml
                        ),
                    )
                } else {
                    (
                        format!("{} {key}={}", p.name, v.trim_matches('"')),
                        format!("{}{key} = {v}\n", p.toml),
                    )
                };
                next.push(Point {
                    name: name.trim().to_string(),
                    toml,
                });
            }
        }
        points = next;
    }
    points
}

/// The `n` points of `algo`: Table 1's and `n − 1` drawn from the grid without replacement
/// (a generator seeded by the algorithm's name, so a rerun draws the same points).
pub fn points(algo: AlgoName, n: usize) -> Vec<Point> {
    let seed = algo
        .as_str()
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
        });
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut g = grid(algo);
    g.shuffle(&mut rng);
    let mut out = vec![table1_point(algo)];
    out.extend(g.into_iter().take(n.saturating_sub(1)));
    out
}

/// The score of a run: mean steps per episode over the whole run (lower is better).
pub fn score(r: &RunResult) -> f64 {
    r.episodes.iter().map(|e| e.steps as f64).sum::<f64>() / r.episodes.len().max(1) as f64
}

/// Terminations per step over the last 100 episodes of a run.
pub fn switch_rate(r: &RunResult) -> f64 {
    let tail = &r.episodes[r.episodes.len().saturating_sub(100)..];
    let steps: usize = tail.iter().map(|e| e.steps).sum();
    tail.iter().map(|e| e.switches).sum::<u64>() as f64 / steps.max(1) as f64
}

/// Runs the search; returns each algorithm's winning point.
pub fn run(spec: &TuneSpec) -> Result<Vec<(AlgoName, Point)>> {
    let mut winners = Vec::new();
    let mut record = serde_json::Map::new();
    for &algo in &spec.algos {
        let pts = points(algo, spec.points);
        for (i, p) in pts.iter().enumerate() {
            tracing::info!(%algo, point = i, name = %p.name, "tuning point");
        }
        // scores[i]: every run score of point i so far.
        let mut scores: Vec<Vec<f64>> = vec![Vec::new(); pts.len()];
        let mut switches: Vec<Vec<f64>> = vec![Vec::new(); pts.len()];
        let limit = if algo.has_options() {
            spec.max_switch_rate
        } else {
            f64::INFINITY
        };
        let mut alive: Vec<usize> = (0..pts.len()).collect();
        let mut rounds = Vec::new();
        for (round, seeds) in spec.round_seeds.iter().enumerate() {
            let mut configs = Vec::new();
            let mut dirs = Vec::new();
            let mut labels = Vec::new();
            let mut owners = Vec::new();
            for &i in &alive {
                // The search ran with OptionEM's terminations on sampled batches; the window
                // of newest transitions (its default now) was the ablation after it
                // (docs/algorithm.md). Written out, so that --tune reproduces the record.
                let base = if algo == AlgoName::Optionem {
                    "termination_data = \"sampled\"\n"
                } else {
                    ""
                };
                let toml = format!(
                    "{}\n[algo]\n{base}{}",
                    spec.config_toml.clone().unwrap_or_default(),
                    pts[i].toml
                );
                for &seed in seeds {
                    let mut cfg = Config::load(Some(algo), Some(&toml))?;
                    cfg.seed = seed;
                    cfg.train.episodes = spec.episodes;
                    cfg.env.fixed_options = spec.fixed_options && algo != AlgoName::Ac;
                    // As in the experiment: with fixed options η reaches the values.
                    cfg.algo.eta_values |= cfg.env.fixed_options;
                    cfg.validate()?;
                    configs.push(cfg);
                    dirs.push(
                        spec.out_dir
                            .join(algo.as_str())
                            .join(format!("point{i}"))
                            .join(format!("seed{seed}")),
                    );
                    labels.push(format!("{algo} point {i} seed {seed}"));
                    owners.push(i);
                }
            }
            let results = run_parallel(&configs, &dirs, &labels, spec.jobs)?;
            for (i, r) in owners.iter().zip(&results) {
                scores[*i].push(score(r));
                switches[*i].push(switch_rate(r));
            }
            let admissible = |i: usize| mean_sd(&switches[i]).0 <= limit;
            let mut ranked = alive.clone();
            ranked.sort_by(|&a, &b| {
                admissible(b)
                    .cmp(&admissible(a))
                    .then(mean_sd(&scores[a]).0.total_cmp(&mean_sd(&scores[b]).0))
            });
            rounds.push(json!({
                "round": round,
                "seeds": seeds,
                "ranking": ranked.iter().map(|&i| json!({
                    "point": i,
                    "name": pts[i].name,
                    "score": mean_sd(&scores[i]).0,
                    "switch_rate": mean_sd(&switches[i]).0,
                    "admissible": admissible(i),
                    "runs": scores[i].len(),
                })).collect::<Vec<Value>>(),
            }));
            let keep = if round + 1 == spec.round_seeds.len() {
                1
            } else {
                alive.len().div_ceil(2).max(1)
            };
            alive = ranked.into_iter().take(keep).collect();
        }
        let best = alive[0];
        tracing::info!(%algo, point = %pts[best].name, "tuned");
        record.insert(
            algo.as_str().into(),
            json!({
                "points": pts.iter().enumerate().map(|(i, p)| json!({
                    "point": i,
                    "name": p.name,
                    "toml": p.toml,
                    "scores": scores[i],
                    "switch_rates": switches[i],
                })).collect::<Vec<Value>>(),
                "rounds": rounds,
                "winner": { "point": best, "name": pts[best].name, "toml": pts[best].toml },
            }),
        );
        winners.push((algo, pts[best].clone()));
        let setting = if spec.fixed_options {
            "fixed"
        } else {
            "learned"
        };
        merge_json(
            &spec.json_path,
            setting,
            json!({
                "episodes": spec.episodes,
                "points_per_algorithm": spec.points,
                "round_seeds": spec.round_seeds,
                "score": "mean steps per episode over the whole run, averaged over the point's runs",
                "max_switch_rate": spec.max_switch_rate,
                "algos": Value::Object(record.clone()),
            }),
        )?;
    }
    Ok(winners)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_algorithm_gets_the_same_budget_and_table1() {
        for algo in [
            AlgoName::Optionem,
            AlgoName::Oc,
            AlgoName::Moc,
            AlgoName::Ac,
        ] {
            let p = points(algo, 12);
            assert_eq!(p.len(), 12, "{algo}");
            assert_eq!(p[0], table1_point(algo));
            // Every point is a valid configuration, and no point repeats.
            for (i, q) in p.iter().enumerate() {
                let cfg = Config::load(Some(algo), Some(&format!("[algo]\n{}", q.toml)))
                    .unwrap_or_else(|e| panic!("{algo} {}: {e}", q.name));
                cfg.validate().unwrap();
                assert!(p[..i].iter().all(|r| r.toml != q.toml), "{}", q.name);
            }
            assert_eq!(points(algo, 12), p, "the draw is reproducible");
        }
        let t = Config::load(
            Some(AlgoName::Ac),
            Some(&format!("[algo]\n{}", table1_point(AlgoName::Ac).toml)),
        )
        .unwrap();
        assert_eq!(t.algo.lr_policy, 0.2);
    }
}
