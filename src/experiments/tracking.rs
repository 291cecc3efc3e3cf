//! `hec experiment tracking`: the paper's active-tracking comparison (Table 4, Figure 6) on the
//! native tracking worlds, trained the way the paper trains: per run a `hec memory-server`, a
//! `hec learner` and six `hec actor` processes on `tracking-s1sp1` (training conditions). While
//! they train, this process takes the learner's newest parameters each time the actors have
//! taken another `--validate-every-steps` steps together; after training it validates each
//! snapshot (episodes on `tracking-s1sp1` under the testing conditions, seeds of their own)
//! and keeps the best; that tracker is then tested, without further training, on the four variants
//! under the testing conditions. Per variant and algorithm: the mean (sd) over runs of the test
//! reward, the success rate and the episode length; learning curves; and, for the algorithms
//! with options, which option runs at which distance, bearing and orientation of the target.

use crate::experiments::ant::{spawn, Servers};
use crate::experiments::four_rooms::mean_sd;
use crate::experiments::maze::Variant;
use crate::experiments::plot;
use anyhow::{bail, Context, Result};
use hec_actor::{EpisodeReport, ParamSource};
use hec_core::agent::ParamSet;
use hec_core::config::{AlgoName, Config};
use hec_core::env::tracking::{self, StateBin, Tracking, TrackingConfig, UNSEEN_STATE};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The environment trained on.
pub const TRAIN_ENV: &str = "tracking-s1sp1";
/// Seeds of validation episodes (apart from training's and testing's).
const VALIDATION_SEED: u64 = 1_000_000;
/// Seeds of test episodes.
const TEST_SEED: u64 = 2_000_000;

/// What to run.
#[derive(Clone, Debug)]
pub struct TrackingSpec {
    /// Algorithms, in table order.
    pub variants: Vec<Variant>,
    /// Runs (seeds) per algorithm.
    pub runs: usize,
    /// Actor processes per run.
    pub actors: usize,
    /// Training episodes per actor (at most).
    pub episodes: usize,
    /// Training steps per actor: each stops after the episode in which it reaches them
    /// (None: `episodes` alone bounds training).
    pub actor_steps: Option<usize>,
    /// Validation episodes per snapshot validated.
    pub validation_episodes: usize,
    /// Environment steps (all actors together) between parameter snapshots.
    pub validate_every_steps: usize,
    /// Test episodes per variant.
    pub test_episodes: usize,
    /// Base seed: run r uses seed + r.
    pub seed: u64,
    /// Extra TOML over every algorithm's defaults.
    pub config_toml: Option<String>,
    /// Where per-run files and plots go.
    pub out_dir: PathBuf,
    /// The results JSON.
    pub json_path: PathBuf,
    /// The `hec` binary the processes run.
    pub hec: PathBuf,
}

/// Episodes of `env` (a tracking variant, under the testing conditions) acting with `params`.
fn evaluate(
    rt: &tokio::runtime::Runtime,
    cfg: &Config,
    env: &str,
    params: &Arc<ParamSet>,
    episodes: usize,
    seed: u64,
) -> Result<(Vec<EpisodeReport>, Vec<Vec<u64>>)> {
    let variant = tracking::variant(env).with_context(|| format!("no tracking variant {env}"))?;
    let mut world = Tracking::new(variant, cfg.env.tracking.testing(), seed);
    crate::eval::episodes(rt, cfg, &mut world, params, episodes, seed)
}

fn mean_return(reports: &[EpisodeReport]) -> f64 {
    reports.iter().map(|r| f64::from(r.ret)).sum::<f64>() / reports.len().max(1) as f64
}

/// A policy that needs no training, run as a reference on the same test episodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reference {
    /// Uniform random actions: what a tracker that learned nothing scores.
    Random,
    /// [`Tracking::scripted_action`]: a follower that reads the true poses and the target's
    /// trail (which no learning tracker sees).
    Scripted,
}

impl Reference {
    /// Its name in the results.
    pub fn label(self) -> &'static str {
        match self {
            Reference::Random => "random",
            Reference::Scripted => "scripted follower",
        }
    }
}

/// Episodes of `env` under the testing conditions acting by `reference`, seeded as the tests
/// of the trained trackers are (the same targets, speeds and paths).
pub fn reference_episodes(
    reference: Reference,
    env: &str,
    cfg: &TrackingConfig,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EpisodeReport>> {
    use hec_core::env::Env;
    use rand::{Rng, SeedableRng};
    let variant = tracking::variant(env).with_context(|| format!("no tracking variant {env}"))?;
    let mut world = Tracking::new(variant, cfg.testing(), seed);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x7e57);
    let mut obs = vec![0.0f32; world.spec().obs_dim];
    let mut reports = Vec::with_capacity(episodes);
    for episode in 0..episodes {
        world.reset(None, &mut obs);
        let mut report = EpisodeReport {
            episode,
            steps: 0,
            ret: 0.0,
            option_steps: vec![0],
            switches: 0,
            option_segments: vec![1],
            version: 0,
            solved: false,
        };
        loop {
            let a = match reference {
                Reference::Random => rng.gen_range(0..tracking::ACTIONS.len()),
                Reference::Scripted => world.scripted_action(),
            };
            let out = world.step(&[a as f32], &mut obs);
            report.steps += 1;
            report.ret += out.reward;
            if out.terminal || out.truncated {
                report.solved = world.success() == Some(true);
                break;
            }
        }
        report.option_steps[0] = report.steps as u64;
        reports.push(report);
    }
    Ok(reports)
}

struct RunResult {
    /// (environment steps, learner version, mean validation return) of every snapshot
    /// validated.
    validation: Vec<(u64, u64, f64)>,
    best_version: u64,
    /// Per test variant: its episodes.
    tests: Vec<(String, Vec<EpisodeReport>)>,
    /// The option map of the training variant's test episodes.
    option_map: Vec<Vec<u64>>,
    /// Returns of every actor's training episodes, in time order (by episode number, the
    /// actors' n-th episodes side by side).
    curve: Vec<f64>,
    /// Environment steps of every actor's training episodes together.
    training_steps: u64,
    seconds: f64,
}

fn config(spec: &TrackingSpec, v: Variant, run: usize) -> Result<Config> {
    let mut cfg = Config::load_for(Some(v.algo), Some(TRAIN_ENV), spec.config_toml.as_deref())?;
    cfg.algo.options = v.options;
    cfg.seed = spec.seed + run as u64;
    cfg.validate()?;
    Ok(cfg)
}

fn latest_snapshot(
    rt: &tokio::runtime::Runtime,
    params: &mut hec_actor::LatestParams,
) -> Option<Arc<ParamSet>> {
    // The subscription runs on `rt`; give it a moment to deliver.
    rt.block_on(async { tokio::time::sleep(Duration::from_millis(50)).await });
    params.poll()
}

fn run_one(spec: &TrackingSpec, v: Variant, run: usize, dir: &Path) -> Result<RunResult> {
    std::fs::create_dir_all(dir)?;
    let cfg = config(spec, v, run)?;
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, toml::to_string(&cfg)?)?;
    let config_path = config_path.to_str().context("a UTF-8 path")?;
    let algo = v.algo.as_str();
    let servers = Servers::start(&spec.hec, algo, config_path, dir, &[], &[])?;
    let (mem, par) = (&servers.memory_addr, &servers.params_addr);
    let started = Instant::now();
    let episodes = spec.episodes.to_string();
    let steps = spec.actor_steps.map(|s| s.to_string());
    // The actors' episodes beside the learner's log (`<run dir>/tensorboard/actor-<id>`).
    let board = dir.join("tensorboard");
    let board = board.to_str().context("a UTF-8 path")?;
    let mut actors = Vec::new();
    for a in 0..spec.actors {
        let id = (a + 1).to_string();
        let csv = dir.join(format!("actor-{a}.csv"));
        let mut budget = vec!["--episodes", episodes.as_str(), "--tensorboard", board];
        if let Some(s) = &steps {
            budget.extend(["--steps", s.as_str()]);
        }
        actors.push(spawn(
            &spec.hec,
            &[
                "actor",
                "--memory",
                &format!("http://{mem}"),
                "--params",
                &format!("http://{par}"),
                "--algo",
                algo,
                "--config",
                config_path,
                "--env",
                TRAIN_ENV,
                "--id",
                &id,
                "--episodes-csv",
                csv.to_str().context("a UTF-8 path")?,
            ]
            .into_iter()
            .chain(budget)
            .collect::<Vec<_>>(),
            &dir.join(format!("actor-{a}.log")),
        )?);
    }
    // Snapshots beside training: the learner's newest parameters each time the actors together
    // have taken another `validate_every_steps` steps (the memory's insert count), so every
    // algorithm is validated at the same points of its training, however fast it runs.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let mut params = {
        let _guard = rt.enter();
        hec_actor::grpc::GrpcParams::spawn(format!("http://{par}"))
    };
    let mut memory = rt
        .block_on(hec_proto::v1::memory_client::MemoryClient::connect(
            format!("http://{mem}"),
        ))
        .context("connecting to the run's memory server")?;
    let mut inserted = || -> Result<u64> {
        Ok(rt
            .block_on(memory.stats(hec_proto::v1::StatsRequest {}))?
            .into_inner()
            .inserted)
    };
    let every = spec.validate_every_steps as u64;
    let mut next_mark = every;
    let mut current: Option<Arc<ParamSet>> = None;
    // (environment steps when taken, snapshot)
    let mut snapshots: Vec<(u64, Arc<ParamSet>)> = Vec::new();
    loop {
        let mut running = 0;
        for (a, p) in actors.iter_mut().enumerate() {
            match p.0.try_wait()? {
                None => running += 1,
                Some(s) if !s.success() => bail!(
                    "actor {a} of {} run {run} failed ({s}): see {}",
                    v.label(),
                    dir.join(format!("actor-{a}.log")).display()
                ),
                Some(_) => {}
            }
        }
        if let Some(snap) = latest_snapshot(&rt, &mut params) {
            current = Some(snap);
        }
        let steps = inserted()?;
        if running == 0 {
            if let Some(snap) = &current {
                if snapshots
                    .last()
                    .is_none_or(|(_, s)| s.version != snap.version)
                {
                    snapshots.push((steps, snap.clone()));
                }
            }
            break;
        }
        if steps >= next_mark {
            if let Some(snap) = &current {
                snapshots.push((steps, snap.clone()));
            }
            while next_mark <= steps {
                next_mark += every;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let seconds = started.elapsed().as_secs_f64();
    drop(actors);
    drop(servers);
    // Validation: every snapshot on the validation episodes; the best is the run's tracker.
    let mut validation = Vec::new();
    let mut best: Option<(f64, Arc<ParamSet>)> = None;
    for (steps, snap) in snapshots {
        let (reports, _) = evaluate(
            &rt,
            &cfg,
            TRAIN_ENV,
            &snap,
            spec.validation_episodes,
            VALIDATION_SEED,
        )?;
        let m = mean_return(&reports);
        validation.push((steps, snap.version, m));
        if best.as_ref().is_none_or(|(b, _)| m > *b) {
            best = Some((m, snap));
        }
    }
    let (_, best) = best.context("no parameter snapshot came from the learner")?;
    let mut tests = Vec::new();
    let mut option_map = Vec::new();
    for (name, _) in tracking::VARIANTS {
        let (reports, map) = evaluate(&rt, &cfg, name, &best, spec.test_episodes, TEST_SEED)?;
        if name == TRAIN_ENV {
            option_map = map;
        }
        tests.push((name.to_string(), reports));
    }
    let mut episodes = Vec::new();
    let mut training_steps = 0u64;
    for a in 0..spec.actors {
        let text = std::fs::read_to_string(dir.join(format!("actor-{a}.csv")))?;
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            if let (Some(episode), Some(steps), Some(ret)) = (f.first(), f.get(1), f.get(2)) {
                episodes.push((episode.parse::<usize>()?, ret.parse::<f64>()?));
                training_steps += steps.parse::<u64>()?;
            }
        }
    }
    episodes.sort_by_key(|e| e.0);
    let curve = episodes.into_iter().map(|e| e.1).collect();
    Ok(RunResult {
        validation,
        best_version: best.version,
        tests,
        option_map,
        curve,
        training_steps,
        seconds,
    })
}

/// Figure 6 in numbers: per option, its share of the steps in each kind of situation.
fn option_situations(map: &[Vec<u64>], k: usize) -> Value {
    let kinds = [
        "unseen",
        "back, near (< 2 m)",
        "back, far",
        "facing the camera",
    ];
    let mut counts = vec![vec![0u64; kinds.len()]; k];
    for (id, per_option) in map.iter().enumerate() {
        let kind = match StateBin::of(id) {
            Some(StateBin::Unseen) => 0,
            Some(StateBin::Seen {
                back: true,
                distance,
                ..
            }) if (distance as f32 + 1.0) * tracking::DISTANCE_BIN <= 2.0 => 1,
            Some(StateBin::Seen { back: true, .. }) => 2,
            Some(StateBin::Seen { back: false, .. }) => 3,
            None => continue,
        };
        for (o, c) in per_option.iter().enumerate().take(k) {
            counts[o][kind] += c;
        }
    }
    let total: u64 = counts.iter().flatten().sum();
    json!({
        "situations": kinds,
        "unseen_state": UNSEEN_STATE,
        "steps": total,
        // share[o][kind]: the fraction of all steps spent in option o in that situation.
        "share": counts.iter().map(|row| row.iter().map(|&c| c as f64 / total.max(1) as f64).collect::<Vec<_>>()).collect::<Vec<_>>(),
    })
}

/// Runs the experiment; writes the JSON, the Markdown tables ([`tables_path`])
/// and the learning-curve plot.
pub fn run(spec: &TrackingSpec) -> Result<Value> {
    std::fs::create_dir_all(&spec.out_dir)?;
    let mut algos = serde_json::Map::new();
    let mut curves = Vec::new();
    for &v in &spec.variants {
        let mut runs = Vec::new();
        for r in 0..spec.runs {
            let dir = spec.out_dir.join(format!("{}-run{r}", v.label()));
            tracing::info!(algo = %v.label(), run = r, "tracking run");
            runs.push(run_one(spec, v, r, &dir)?);
        }
        let mut per_variant = serde_json::Map::new();
        for (i, (name, _)) in tracking::VARIANTS.iter().enumerate() {
            let per_run: Vec<crate::eval::EvalSummary> = runs
                .iter()
                .map(|r| crate::eval::summarise(name, r.best_version, &r.tests[i].1))
                .collect();
            let rewards: Vec<f64> = per_run.iter().map(|e| e.return_mean).collect();
            let success: Vec<f64> = per_run.iter().map(|e| e.success_rate).collect();
            let lengths: Vec<f64> = per_run.iter().map(|e| e.steps_mean).collect();
            let (rm, rs) = mean_sd(&rewards);
            let (sm, _) = mean_sd(&success);
            let (lm, _) = mean_sd(&lengths);
            per_variant.insert(
                name.to_string(),
                json!({"reward_mean": rm, "reward_sd": rs, "success_rate": sm, "episode_length": lm, "run_rewards": rewards}),
            );
        }
        // Learning curve: mean training return per bin of each run's episodes, over runs.
        let bins = 20usize;
        let most = runs.iter().map(|r| r.curve.len()).max().unwrap_or(0).max(1);
        let mut mean = vec![0.0; bins];
        let mut sd = vec![0.0; bins];
        for b in 0..bins {
            let vals: Vec<f64> = runs
                .iter()
                .filter_map(|r| {
                    let (lo, hi) = (
                        b * r.curve.len() / bins,
                        ((b + 1) * r.curve.len() / bins).max(b * r.curve.len() / bins + 1),
                    );
                    let xs: Vec<f64> = r.curve.get(lo..hi.min(r.curve.len()))?.to_vec();
                    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
                })
                .collect();
            (mean[b], sd[b]) = mean_sd(&vals);
        }
        curves.push((v.label(), mean, sd));
        let label = v.label();
        if v.options > 1 {
            plot::tracking_option_map(
                &spec.out_dir.join(format!("tracking-options-{label}.png")),
                &format!(
                    "{label}: option shares by the target's distance and bearing (s1sp1 tests, run 0)"
                ),
                &runs[0].option_map,
            )?;
        }
        algos.insert(
            label,
            json!({
                "algo": v.algo.as_str(),
                "options": v.options,
                "variants": per_variant,
                "runs": runs.iter().map(|r| json!({
                    "seconds": r.seconds,
                    "training_episodes": r.curve.len(),
                    "training_steps": r.training_steps,
                    "best_version": r.best_version,
                    "validation": r.validation,
                })).collect::<Vec<_>>(),
                "options_by_situation": (v.options > 1).then(|| option_situations(&runs[0].option_map, v.options)),
                "training_episodes_per_run": most,
            }),
        );
    }
    let tracking_cfg: TrackingConfig = match spec.variants.first() {
        Some(&v) => config(spec, v, 0)?.env.tracking,
        None => TrackingConfig::default(),
    };
    // References on the same test episodes: a random tracker and the scripted follower.
    let mut references = serde_json::Map::new();
    for reference in [Reference::Random, Reference::Scripted] {
        let mut per_variant = serde_json::Map::new();
        for (name, _) in tracking::VARIANTS {
            let reports = reference_episodes(
                reference,
                name,
                &tracking_cfg,
                spec.test_episodes,
                TEST_SEED,
            )?;
            let e = crate::eval::summarise(name, 0, &reports);
            per_variant.insert(
                name.to_string(),
                json!({
                    "reward_mean": e.return_mean,
                    // Over episodes (a reference has no runs).
                    "reward_sd": e.return_sd,
                    "success_rate": e.success_rate,
                    "episode_length": e.steps_mean,
                }),
            );
        }
        references.insert(
            reference.label().to_string(),
            json!({"variants": per_variant}),
        );
    }
    let doc = json!({
        "what": "active tracking (the paper's Table 4): reward of the best validated tracker, tested without training on four variants under the testing conditions; mean (sd) over runs",
        // The command as given (the output paths dropped, so it reads as the reproduction).
        "command": command_line(),
        "budget": {
            "runs": spec.runs,
            "actors": spec.actors,
            "episodes_per_actor": (spec.episodes < usize::MAX).then_some(spec.episodes),
            "steps_per_actor": spec.actor_steps,
            "validation_episodes": spec.validation_episodes,
            "snapshot_every_steps": spec.validate_every_steps,
            "test_episodes": spec.test_episodes,
        },
        "train_env": TRAIN_ENV,
        "train_speed_m_per_s": tracking_cfg.speed,
        "test_speed_m_per_s": tracking_cfg.testing().speed,
        "env_tracking": tracking_cfg,
        "algos": algos,
        "references": references,
    });
    crate::bench::write_json(&spec.json_path, &doc)?;
    let plot_curves: Vec<plot::Curve> = curves
        .iter()
        .map(|(l, m, s)| plot::Curve {
            label: l,
            mean: m,
            sd: s,
        })
        .collect();
    plot::learning_curves(
        &spec.out_dir.join("tracking-returns.png"),
        "Tracking: training return (tracking-s1sp1), 20 bins of each run's episodes",
        "return",
        &plot_curves,
    )?;
    std::fs::write(tables_path(&spec.json_path), markdown(&doc))?;
    Ok(doc)
}

/// `hec experiment tracking` and its flags as this process was started, without `--out` and
/// `--json` and their values.
fn command_line() -> String {
    let mut words = vec!["hec".to_string()];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--out" || a == "--json" {
            args.next();
        } else if !(a.starts_with("--out=") || a.starts_with("--json=")) {
            words.push(a);
        }
    }
    words.join(" ")
}

/// Where the tables go: `<json stem>-tables.md` beside the JSON (so that a rerun does not
/// overwrite a written-up `tracking.md`).
pub fn tables_path(json: &Path) -> PathBuf {
    let stem = json
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("tracking");
    json.with_file_name(format!("{stem}-tables.md"))
}

/// Table 4's layout: variants as rows, algorithms as columns.
pub fn markdown(doc: &Value) -> String {
    let mut algos = doc["algos"].as_object().cloned().unwrap_or_default();
    let trained = algos.len();
    for (name, v) in doc["references"].as_object().cloned().unwrap_or_default() {
        algos.insert(format!("{name} (reference)"), v);
    }
    let labels: Vec<&String> = algos.keys().collect();
    let mut s = String::from("# Active tracking\n\n");
    s += &format!(
        "Command: `{}`. Budget: {}.\n\n",
        doc["command"].as_str().unwrap_or(""),
        doc["budget"]
    );
    for (title, field) in [
        ("Reward, mean (sd) over runs", "reward"),
        ("Success rate", "success_rate"),
        ("Episode length", "episode_length"),
    ] {
        s += &format!(
            "## {title}\n\n| variant | {} |\n|---|{}\n",
            labels
                .iter()
                .map(|l| l.as_str())
                .collect::<Vec<_>>()
                .join(" | "),
            "---|".repeat(labels.len())
        );
        for (name, _) in tracking::VARIANTS {
            let cells: Vec<String> = labels
                .iter()
                .map(|l| {
                    let v = &algos[*l]["variants"][name];
                    if field == "reward" {
                        format!(
                            "{:.1} ({:.1})",
                            v["reward_mean"].as_f64().unwrap_or(f64::NAN),
                            v["reward_sd"].as_f64().unwrap_or(f64::NAN)
                        )
                    } else {
                        format!("{:.2}", v[field].as_f64().unwrap_or(f64::NAN))
                    }
                })
                .collect();
            s += &format!("| {name} | {} |\n", cells.join(" | "));
        }
        s += "\n";
    }
    if algos.len() > trained {
        s += "The references are not trained and are tested on the same episodes; their sd is \
              over episodes. The scripted follower reads the true poses and the target's trail, \
              which no learning tracker sees.\n";
    }
    s
}

/// `hec experiment tracking`.
pub fn drive(args: super::ExperimentArgs) -> Result<()> {
    // The paper's Table 4: A3C (our many-actor `ac`), bootstrappedEM (GEM: OptionEM with one
    // option, as everywhere on discrete actions), OptionEM(4), OptionEM(8).
    let default = "ac,optionem-1,optionem-4,optionem-8";
    let names = args
        .algos
        .clone()
        .unwrap_or_else(|| default.split(',').map(String::from).collect());
    let variants = names
        .iter()
        .map(|n| {
            let (algo, k) = match n.trim().split_once('-') {
                Some((a, k)) => (
                    a,
                    k.parse::<usize>()
                        .with_context(|| format!("`{n}`: options after `-`"))?,
                ),
                None => (n.trim(), 1),
            };
            let algo = AlgoName::parse(algo)?;
            if !matches!(
                algo,
                AlgoName::Optionem | AlgoName::Oc | AlgoName::Moc | AlgoName::Ac
            ) {
                bail!("`{n}`: tracking has discrete actions (ac, oc, moc or optionem)");
            }
            if k == 0 || k > 64 {
                bail!("`{n}`: options must lie in 1..=64");
            }
            Ok(Variant { algo, options: k })
        })
        .collect::<Result<Vec<_>>>()?;
    // With a step budget the episodes are uncapped unless --episodes says otherwise.
    let episodes = args.episodes.unwrap_or(if args.actor_steps.is_some() {
        usize::MAX
    } else {
        200
    });
    let runs = args.runs.unwrap_or(2);
    if args.actor_steps == Some(0) {
        bail!("--actor-steps must be at least 1");
    }
    if runs == 0
        || episodes == 0
        || args.actors == 0
        || args.validation_episodes == 0
        || args.test_episodes == 0
    {
        bail!("--runs, --episodes, --actors, --validation-episodes and --test-episodes must be at least 1");
    }
    if args.validate_every_steps == 0 {
        bail!("--validate-every-steps must be at least 1");
    }
    let spec = TrackingSpec {
        variants,
        runs,
        actors: args.actors,
        episodes,
        actor_steps: args.actor_steps,
        validation_episodes: args.validation_episodes,
        validate_every_steps: args.validate_every_steps,
        test_episodes: args.test_episodes,
        seed: args.seed,
        config_toml: crate::read_config(&args.config)?,
        out_dir: args.out.unwrap_or_else(|| PathBuf::from("runs/tracking")),
        json_path: args
            .json
            .unwrap_or_else(|| PathBuf::from("docs/results/tracking.json")),
        hec: std::env::current_exe().context("locating the hec binary")?,
    };
    let doc = run(&spec)?;
    print!("{}", markdown(&doc));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_references_are_deterministic_and_the_follower_outlasts_random_actions() {
        let cfg = TrackingConfig::default();
        let run = |r| reference_episodes(r, TRAIN_ENV, &cfg, 8, 5).unwrap();
        let (random, scripted) = (run(Reference::Random), run(Reference::Scripted));
        assert_eq!(random, run(Reference::Random));
        assert_eq!(scripted, run(Reference::Scripted));
        let length = |rs: &[EpisodeReport]| rs.iter().map(|r| r.steps).sum::<usize>();
        assert!(
            length(&scripted) > 4 * length(&random),
            "{} vs {}",
            length(&scripted),
            length(&random)
        );
        assert!(random.iter().all(|r| !r.solved && r.steps < 500));
        for r in scripted.iter().filter(|r| r.solved) {
            assert_eq!(r.steps, cfg.max_steps);
        }
    }
}
