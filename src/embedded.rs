//! The embedded mode: actor, memory and learner as tasks of one tokio runtime, connected by
//! bounded channels (the memory service's command queue, a `watch` channel of parameters) —
//! the same [`hec_actor::TrajectorySink`], [`hec_learner::MemoryClient`] and parameter
//! interfaces that the distributed processes implement over the network.

use anyhow::{Context, Result};
use hec_actor::{ActorConfig, ActorSummary, EpisodeReport};
use hec_core::agent::{self, Checkpoint, ParamSet};
use hec_core::config::Config;
use hec_core::env;
use hec_learner::{LoopConfig, LoopSummary};
use hec_memory::{MemoryConfig, MemoryStats, ServiceConfig};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::{mpsc, watch};

/// How to run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Where the metrics CSV and the checkpoint go (None: nowhere).
    pub out_dir: Option<PathBuf>,
    /// Show a progress bar on stderr.
    pub progress: bool,
    /// Write TensorBoard event files here (None: none).
    pub tensorboard: Option<PathBuf>,
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// One report per episode.
    pub episodes: Vec<EpisodeReport>,
    /// What the actor saw.
    pub actor: ActorSummary,
    /// What the learner did.
    pub learner: LoopSummary,
    /// The memory's counters at the end.
    pub memory: MemoryStats,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// The acting nets at the end.
    pub final_params: ParamSet,
}

/// Runs one embedded training run on a fresh single-threaded runtime (deterministic for a
/// seed: the three tasks interleave the same way every time).
pub fn run(cfg: &Config, opts: &RunOptions) -> Result<RunResult> {
    cfg.validate()?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("building the runtime")?;
    rt.block_on(run_async(cfg, opts))
}

/// The memory service a configuration asks for: the table's shape from the environment, the
/// rate limiter from the training section (OptionEM waits for `learning_starts` transitions).
pub fn memory_service_config(cfg: &Config, spec: &env::EnvSpec) -> ServiceConfig {
    let sampled = cfg.algo.name.samples(cfg.continuous());
    let min_size = if sampled {
        cfg.train.learning_starts.max(cfg.algo.batch_size)
    } else {
        1
    };
    ServiceConfig {
        memory: MemoryConfig {
            capacity: cfg.train.memory_capacity,
            obs_dim: spec.obs_dim,
            action_dim: spec.actions.dim(),
            num_options: cfg.num_options(),
            gamma: cfg.algo.gamma,
            floor: cfg.algo.one_step_floor,
            planner: cfg.algo.planner,
            planner_lambda: cfg.algo.planner_lambda,
            max_chunk: cfg.train.chunk_len.max(spec.max_steps),
            replan_batch: 8192,
        },
        ratio: cfg.train.updates_per_step as f64,
        min_size: min_size.min(cfg.train.memory_capacity),
        slack: cfg.train.ratio_slack,
        seed: cfg.seed ^ 0x6d65_6d6f,
        queue: 1024,
        replan: match cfg.memory.replan {
            hec_core::config::ReplanKind::Full => hec_memory::ReplanMode::Full,
            hec_core::config::ReplanKind::Rolling => hec_memory::ReplanMode::Rolling {
                slice: cfg.memory.replan_slice,
            },
        },
    }
}

/// Turns target parameter sets into the memory's bootstrap evaluator for `cfg`'s algorithm.
pub fn bootstrap_factory(cfg: &Config, spec: &env::EnvSpec) -> hec_memory::BootstrapFactory {
    let cfg = cfg.clone();
    let spec = spec.clone();
    Box::new(move |p: &ParamSet| agent::build_bootstrap(&cfg, &spec, p).map_err(|e| e.to_string()))
}

/// Metrics CSV header for `k` options.
pub fn csv_header(k: usize) -> String {
    let mut h = String::from("episode,steps,return,solved,version,switches");
    for o in 0..k {
        h.push_str(&format!(",option{o}_steps"));
    }
    for o in 0..k {
        h.push_str(&format!(",option{o}_segments"));
    }
    h
}

/// One metrics CSV row.
pub fn csv_row(r: &EpisodeReport) -> String {
    let mut s = format!(
        "{},{},{},{},{},{}",
        r.episode, r.steps, r.ret, r.solved as u8, r.version, r.switches
    );
    for c in r.option_steps.iter().chain(&r.option_segments) {
        s.push_str(&format!(",{c}"));
    }
    s
}

async fn run_async(cfg: &Config, opts: &RunOptions) -> Result<RunResult> {
    let started = Instant::now();
    let seed = cfg.seed;
    let mut environment = crate::make_env(cfg, seed ^ 0x5eed_e4f1)?;
    let spec = environment.spec();
    let k = cfg.num_options();
    let mut learner = agent::build_learner(cfg, &spec, seed)?;
    let mut policy = agent::build_policy(cfg, &spec)?;

    // Memory service: the rate limiter keeps `updates_per_step` learner steps per transition.
    let (memory, memory_task) = hec_memory::spawn(
        memory_service_config(cfg, &spec),
        bootstrap_factory(cfg, &spec),
    )?;

    let (param_tx, mut param_rx) = watch::channel(Arc::new(learner.acting_params()));
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let (report_tx, mut report_rx) = mpsc::unbounded_channel::<EpisodeReport>();

    let actor_cfg = ActorConfig {
        actor_id: 0,
        episodes: cfg.train.episodes,
        max_steps: None,
        learning_starts: cfg.train.learning_starts,
        chunk_len: cfg.train.chunk_len,
        seed: seed ^ 0xac70_4000,
        map_last_episodes: 100,
    };
    // Every `publish_every` steps, no time bound: the actor here reads the nets in place, and
    // a clock would make seeded runs differ.
    let loop_cfg = LoopConfig {
        publish_every: cfg.train.publish_every as u64,
        publish_interval: std::time::Duration::ZERO,
        publish_bytes_per_s: None,
        recent_max: 4096,
    };

    let mut csv = match &opts.out_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("metrics.csv"))?);
            writeln!(f, "{}", csv_header(k))?;
            Some(f)
        }
        None => None,
    };
    let bar = progress_bar(opts.progress, cfg.train.episodes as u64);
    // A run into a directory that holds an earlier one replaces it: metrics.csv is rewritten
    // above, and the earlier run's event files go, so that TensorBoard does not draw both.
    let mut board = match &opts.tensorboard {
        Some(dir) => {
            let (w, removed) = crate::tensorboard::EventWriter::replace(dir)?;
            if removed > 0 {
                tracing::info!(
                    dir = %dir.display(),
                    removed,
                    "replaced the TensorBoard events of an earlier run in this directory"
                );
            }
            Some(w)
        }
        None => None,
    };

    let mut actor_sink = memory.clone();
    let actor = async {
        let out = hec_actor::run(
            &actor_cfg,
            environment.as_mut(),
            policy.as_mut(),
            &mut actor_sink,
            &mut param_rx,
            report_tx,
        )
        .await;
        let _ = shutdown_tx.send(true);
        out
    };
    let mut publisher = param_tx;
    let (progress_tx, progress_rx) = watch::channel(hec_learner::Progress::default());
    let learner_fut = hec_learner::run_checkpointed(
        learner.as_mut(),
        &memory,
        &mut publisher,
        loop_cfg,
        shutdown_rx,
        None,
        Some(&progress_tx),
    );
    let mut episodes = Vec::with_capacity(cfg.train.episodes);
    let consume = async {
        let mut window = std::collections::VecDeque::new();
        let mut steps_total = 0u64;
        while let Some(r) = report_rx.recv().await {
            steps_total += r.steps as u64;
            window.push_back(r.steps);
            if window.len() > 10 {
                window.pop_front();
            }
            if let Some(f) = csv.as_mut() {
                writeln!(f, "{}", csv_row(&r))?;
            }
            if let Some(w) = board.as_mut() {
                let mut values = crate::tensorboard::episode_scalars(&r);
                values.extend(crate::tensorboard::learner_scalars(
                    &progress_rx.borrow(),
                    Some(r.version),
                ));
                // The memory, every tenth episode (a request to its task).
                if r.episode % 10 == 0 {
                    let stats = memory.stats().await?;
                    values.extend([
                        ("memory/size".to_string(), stats.size as f64),
                        ("memory/replans".to_string(), stats.replans as f64),
                        ("memory/replan_seconds".to_string(), stats.replan_seconds),
                    ]);
                }
                w.scalars(steps_total, &values)?;
            }
            if let Some(b) = &bar {
                let mean = window.iter().sum::<usize>() as f64 / window.len() as f64;
                let rate = steps_total as f64 / started.elapsed().as_secs_f64().max(1e-9);
                b.set_message(format!(
                    "{rate:.0} steps/s, mean steps (last 10) {mean:.1}, version {}",
                    r.version
                ));
                b.inc(1);
            }
            if r.episode % 50 == 0 {
                tracing::info!(
                    episode = r.episode,
                    steps = r.steps,
                    version = r.version,
                    "episode"
                );
            }
            episodes.push(r);
        }
        anyhow::Ok(())
    };
    let (actor_out, learner_out, consumed) = tokio::join!(actor, learner_fut, consume);
    consumed?;
    let actor_summary = actor_out?;
    let learner_summary = learner_out?;
    let memory_stats = memory.stats().await?;
    if let Some(mut w) = board {
        let l = &learner_summary;
        w.scalars(
            actor_summary.steps,
            &[
                ("learner/steps", l.steps as f64),
                ("learner/replans", l.replans as f64),
                ("memory/size", memory_stats.size as f64),
                ("memory/replans", memory_stats.replans as f64),
                ("memory/replan_seconds", memory_stats.replan_seconds),
            ],
        )?;
        w.flush()?;
    }
    drop(memory);
    drop(actor_sink);
    let _ = memory_task.await;
    if let Some(b) = bar {
        b.finish();
    }
    if let Some(mut f) = csv {
        f.flush()?;
    }
    if let Some(dir) = &opts.out_dir {
        write_checkpoint(&dir.join("checkpoint.json"), &learner.checkpoint())?;
        write_acting(
            &dir.join(crate::eval::ACTING_PARAMS),
            &learner.acting_params(),
        )?;
    }
    Ok(RunResult {
        episodes,
        actor: actor_summary,
        learner: learner_summary,
        memory: memory_stats,
        seconds: started.elapsed().as_secs_f64(),
        final_params: learner.acting_params(),
    })
}

fn progress_bar(on: bool, len: u64) -> Option<indicatif::ProgressBar> {
    if !on {
        return None;
    }
    let bar = indicatif::ProgressBar::new(len);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {msg}")
    {
        bar.set_style(style);
    }
    Some(bar)
}

/// Writes a learner checkpoint as JSON.
pub fn write_checkpoint(path: &Path, ckpt: &Checkpoint) -> Result<()> {
    write_compact_json(path, ckpt)
}

/// Writes the acting parameters (the set actors act with) as JSON: what `hec eval` loads.
pub fn write_acting(path: &Path, params: &ParamSet) -> Result<()> {
    write_compact_json(path, params)
}

fn write_compact_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    serde_json::to_writer(f, value)?;
    Ok(())
}
