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
    /// 1: the first search; 2: the second, from the defaults ([`stage2_grid`]).
    pub stage: u8,
}

/// Stage 2's schedule for its six-point grids: every point on seeds 100–103, the better 3
/// also on 104–107, the better 2 also on 108–115; the better of those wins (52 runs).
pub fn stage2_rounds() -> Vec<Vec<u64>> {
    vec![
        (100..104).collect(),
        (104..108).collect(),
        (108..116).collect(),
    ]
}

/// Stage 2a's points of `algo`, from its defaults (point 0 is the defaults themselves):
///
/// - every algorithm: the warm-up `train.learning_starts` ∈ {0, 1000} (random actions, or with
///   fixed options random options followed, before the nets act; a sampling learner also
///   waits for that many transitions before its first update);
/// - OptionEM with learned options, crossed with the replay ratio `train.updates_per_step` ∈
///   {1, 2, 4}, `policy_every` and `termination_every` multiplied by it (the policy and
///   termination updates per environment step stay as the defaults'; the extra updates are
///   value updates): 6 points.
pub fn stage2a_grid(algo: AlgoName, fixed_options: bool) -> Vec<Point> {
    // From the stage-1 winner, every stage-2 key written out: the grid does not move when the
    // defaults take its winner.
    // With fixed options, only the warm-up, over the defaults (stage 2's learned-options
    // winner: its replay ratio, cadence and planner carry over).
    let d = if fixed_options {
        Config::defaults_for(algo)
    } else {
        Config::stage1_defaults(algo)
    };
    let mut starts = vec![d.train.learning_starts];
    starts.extend(
        [0usize, 1000]
            .into_iter()
            .filter(|&x| x != d.train.learning_starts),
    );
    let ratios: &[usize] = if algo == AlgoName::Optionem && !fixed_options {
        &[1, 2, 4]
    } else {
        &[1]
    };
    let mut out = Vec::new();
    for &upd in ratios {
        for &ls in &starts {
            let mut name = String::new();
            if ratios.len() > 1 {
                name = format!("updates_per_step={upd} ");
            }
            name.push_str(&format!("learning_starts={ls}"));
            let mut toml = format!(
                "policy_every = {}\ntermination_every = {}\n",
                d.algo.policy_every * upd,
                d.algo.termination_every * upd
            );
            if algo == AlgoName::Optionem {
                toml.push_str(&format!(
                    "replan_every = {}\ntau = {}\nplanner = \"{}\"\nplanner_lambda = {}\n",
                    d.algo.replan_every,
                    d.algo.tau,
                    serde_json::to_value(d.algo.planner)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_owned))
                        .unwrap_or_default(),
                    d.algo.planner_lambda
                ));
            }
            let upd = upd as f32 * d.train.updates_per_step;
            let train = format!("updates_per_step = {upd}\nlearning_starts = {ls}\n");
            out.push(Point { name, toml, train });
        }
    }
    out
}

/// Stage 2b's points (OptionEM with learned options only), laid over stage 2a's winner `base`:
/// the target cadence (u, τ) ∈ {the defaults' (100, 0.2), (200, 0.633)} (GEM's code moves its
/// targets by about 0.63 per re-plan) crossed with the planner ∈ {max, one-step, soft with
/// λ = 0.9}; point 0 is `base` itself. 6 points.
pub fn stage2b_grid(base: &Point) -> Vec<Point> {
    let d = Config::stage1_defaults(AlgoName::Optionem);
    // The base's own cadence and planner lines give way to the grid's.
    let kept: String = base
        .toml
        .lines()
        .filter(|l| {
            !["replan_every", "tau", "planner"]
                .iter()
                .any(|k| l.starts_with(k))
        })
        .map(|l| format!("{l}\n"))
        .collect();
    let mut out = Vec::new();
    for &(u, tau) in &[(d.algo.replan_every, d.algo.tau), (200, 0.633)] {
        for planner in ["max", "one-step", "soft"] {
            out.push(Point {
                name: format!("{} replan_every={u} tau={tau} planner={planner}", base.name),
                toml: format!("{kept}replan_every = {u}\ntau = {tau}\nplanner = \"{planner}\"\n"),
                train: base.train.clone(),
            });
        }
    }
    out
}

fn name_seed(algo: AlgoName) -> u64 {
    algo.as_str()
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
        })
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
    /// `[train]` keys, as TOML.
    pub train: String,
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
        train: String::new(),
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
        train: String::new(),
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
                    train: String::new(),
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
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(name_seed(algo));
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
        let (winner, entry) = if spec.stage == 2 {
            let grid_a = stage2a_grid(algo, spec.fixed_options);
            // A grid of two points (the warm-up alone) runs both on every seed.
            let schedule = if grid_a.len() <= 2 {
                vec![stage2_rounds().concat()]
            } else {
                stage2_rounds()
            };
            let (best_a, rec_a) = search(spec, algo, &grid_a, &schedule, "2a")?;
            if algo == AlgoName::Optionem && !spec.fixed_options {
                let grid_b = stage2b_grid(&best_a);
                let (best_b, rec_b) = search(spec, algo, &grid_b, &stage2_rounds(), "2b")?;
                (
                    best_b.clone(),
                    json!({ "2a": rec_a, "2b": rec_b, "winner": point_json(&best_b) }),
                )
            } else {
                (
                    best_a.clone(),
                    json!({ "2a": rec_a, "winner": point_json(&best_a) }),
                )
            }
        } else {
            let pts = points(algo, spec.points);
            let (best, rec) = search(spec, algo, &pts, &spec.round_seeds, "1")?;
            (best, rec)
        };
        tracing::info!(%algo, point = %winner.name, "tuned");
        record.insert(algo.as_str().into(), entry);
        winners.push((algo, winner));
        let setting = match (spec.fixed_options, spec.stage) {
            (true, 1) => "fixed",
            (false, 1) => "learned",
            (true, _) => "fixed-stage2",
            (false, _) => "learned-stage2",
        };
        merge_json(
            &spec.json_path,
            setting,
            json!({
                "episodes": spec.episodes,
                "points_per_algorithm": spec.points,
                "stage": spec.stage,
                "round_seeds": if spec.stage == 1 { spec.round_seeds.clone() } else { stage2_rounds() },
                "score": "mean steps per episode over the whole run, averaged over the point's runs",
                "max_switch_rate": spec.max_switch_rate,
                "algos": Value::Object(record.clone()),
            }),
        )?;
    }
    Ok(winners)
}

/// A point as JSON.
fn point_json(p: &Point) -> Value {
    json!({ "name": p.name, "toml": p.toml, "train": p.train })
}

/// Successive halving of `pts` of `algo` over `schedule` (round r runs the survivors on its
/// seeds); returns the winner and the record of every point and round. `stage` names the
/// runs' directory.
fn search(
    spec: &TuneSpec,
    algo: AlgoName,
    pts: &[Point],
    schedule: &[Vec<u64>],
    stage: &str,
) -> Result<(Point, Value)> {
    {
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
        for (round, seeds) in schedule.iter().enumerate() {
            let mut configs = Vec::new();
            let mut dirs = Vec::new();
            let mut labels = Vec::new();
            let mut owners = Vec::new();
            for &i in &alive {
                // The search ran with OptionEM's terminations on sampled batches; the window
                // of newest transitions (its default now) was the ablation after it
                // (docs/algorithm.md). Written out, so that --tune reproduces the record.
                let base = if algo == AlgoName::Optionem && spec.stage == 1 {
                    "termination_data = \"sampled\"\n"
                } else {
                    ""
                };
                let toml = format!(
                    "{}\n[algo]\n{base}{}\n[train]\n{}",
                    spec.config_toml.clone().unwrap_or_default(),
                    pts[i].toml,
                    pts[i].train
                );
                for &seed in seeds {
                    // Every stage lays its points over stage 1's base (the stage-2 keys as
                    // they were before stage 2), so a rerun reproduces the record whatever
                    // the defaults are now.
                    let mut cfg = Config::load_over(&Config::stage1_defaults(algo), &toml)?;
                    cfg.seed = seed;
                    cfg.train.episodes = spec.episodes;
                    if spec.fixed_options && algo != AlgoName::Ac {
                        cfg.use_fixed_options();
                    }
                    cfg.validate()?;
                    configs.push(cfg);
                    let point_dir = if stage == "1" {
                        format!("point{i}")
                    } else {
                        format!("stage{stage}-point{i}")
                    };
                    dirs.push(
                        spec.out_dir
                            .join(algo.as_str())
                            .join(point_dir)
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
            let keep = if round + 1 == schedule.len() {
                1
            } else {
                alive.len().div_ceil(2).max(1)
            };
            alive = ranked.into_iter().take(keep).collect();
        }
        let best = alive[0];
        let record = json!({
            "points": pts.iter().enumerate().map(|(i, p)| json!({
                "point": i,
                "name": p.name,
                "toml": p.toml,
                "train": p.train,
                "scores": scores[i],
                "switch_rates": switches[i],
            })).collect::<Vec<Value>>(),
            "rounds": rounds,
            "winner": { "point": best, "name": pts[best].name, "toml": pts[best].toml, "train": pts[best].train },
        });
        Ok((pts[best].clone(), record))
    }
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

    #[test]
    fn stage2_starts_at_the_defaults_and_scales_the_periods() {
        let load = |algo: AlgoName, p: &Point| {
            let cfg = Config::load(
                Some(algo),
                Some(&format!("[algo]\n{}\n[train]\n{}", p.toml, p.train)),
            )
            .unwrap_or_else(|e| panic!("{algo} {}: {e}", p.name));
            cfg.validate().unwrap();
            cfg
        };
        let distinct = |g: &[Point]| {
            for (i, p) in g.iter().enumerate() {
                assert!(g[..i]
                    .iter()
                    .all(|q| (&q.toml, &q.train) != (&p.toml, &p.train)));
            }
        };
        for algo in [
            AlgoName::Optionem,
            AlgoName::Oc,
            AlgoName::Moc,
            AlgoName::Ac,
        ] {
            let d = Config::stage1_defaults(algo);
            for fixed in [false, true] {
                let g = stage2a_grid(algo, fixed);
                let want = if algo == AlgoName::Optionem && !fixed {
                    6
                } else {
                    2
                };
                assert_eq!(g.len(), want, "{algo} fixed={fixed}");
                // Point 0: stage 1's winner; with fixed options, the defaults.
                let first = if fixed {
                    Config::defaults_for(algo)
                } else {
                    d.clone()
                };
                assert_eq!(load(algo, &g[0]), first, "{algo} fixed={fixed}");
                // The defaults are one of the grid's points (stage 2's winner).
                let defaults = Config::defaults_for(algo);
                assert!(
                    fixed
                        || g.iter().any(|p| load(algo, p) == defaults)
                        || algo == AlgoName::Optionem,
                    "{algo}"
                );
                distinct(&g);
                for p in &g {
                    let cfg = load(algo, p);
                    // Policy and termination updates per environment step as the defaults'.
                    let u = cfg.train.updates_per_step as usize;
                    assert_eq!(cfg.algo.policy_every, d.algo.policy_every * u);
                    assert_eq!(cfg.algo.termination_every, d.algo.termination_every * u);
                }
            }
        }
        let a = stage2a_grid(AlgoName::Optionem, false);
        let four = a
            .iter()
            .find(|p| p.name.starts_with("updates_per_step=4"))
            .unwrap();
        let b = stage2b_grid(four);
        assert_eq!(b.len(), 6);
        distinct(&b);
        let d = Config::stage1_defaults(AlgoName::Optionem);
        assert_eq!(
            load(AlgoName::Optionem, &b[0]),
            load(AlgoName::Optionem, four)
        );
        // OptionEM's defaults are one of stage 2b's points over stage 2a's winner.
        let winner_a = a
            .iter()
            .find(|p| p.name == "updates_per_step=4 learning_starts=0")
            .unwrap();
        let defaults = Config::defaults_for(AlgoName::Optionem);
        assert!(stage2b_grid(winner_a)
            .iter()
            .any(|p| load(AlgoName::Optionem, p) == defaults));
        for p in &b {
            let cfg = load(AlgoName::Optionem, p);
            assert_eq!(cfg.train.updates_per_step, 4.0);
            assert_eq!(cfg.algo.policy_every, 4 * d.algo.policy_every);
        }
    }
}
