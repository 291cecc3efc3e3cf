//! # hec-actor: environment loops and trajectory transports
//!
//! An actor runs an environment with the newest parameters it has (it polls for a new
//! snapshot before each step and never waits for one), records every field of the step record
//! (options, option starts, terminations, the parameter version), and pushes trajectories in
//! chunks to a [`TrajectorySink`].
//!
//! ## Layout
//!
//! - [`TrajectorySink`]: where chunks go; implemented for the embedded
//!   [`hec_memory::MemoryHandle`], and by [`grpc::GrpcSink`] and [`shm::ShmSink`].
//! - [`ParamSource`]: where parameters come from; implemented for a tokio `watch` channel and
//!   [`LatestParams`], which a gRPC ([`grpc::GrpcParams`]) or shared-memory
//!   ([`shm::subscribe`]) subscription keeps current.
//! - [`run`]: the episode loop, with per-episode [`EpisodeReport`]s.
//! - [`Transport`]: which of the two sinks an actor process uses.

pub mod grpc;
#[cfg(feature = "shm")]
pub mod shm;

use hec_core::agent::{ParamSet, Policy};
use hec_core::env::{ActionSpace, Env};
use hec_core::trajectory::{Chunk, OPTION_START, SWITCHED, TERMINAL, TRUNCATED};
use hec_memory::MemoryHandle;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use tokio::sync::{mpsc, watch};

/// The cause an error carries: any error, or a message where there is no typed one.
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

/// Errors of the actor loop.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The sink refused a chunk or went away.
    #[error("push failed: {0}")]
    Push(#[source] Cause),
    /// A parameter snapshot did not fit the policy, or its channel could not be opened.
    #[error("bad parameters: {0}")]
    Params(#[source] Cause),
    /// The memory server could not be reached or refused a request other than a push.
    #[error("{0}")]
    Transport(String),
}

/// How an actor process reaches the memory server.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Transport {
    /// gRPC (tonic), local or remote: [`grpc::GrpcSink`].
    #[default]
    Grpc,
    /// iceoryx2 shared memory on the memory server's host: [`shm::ShmSink`].
    Shm,
}

impl Transport {
    /// The name as command lines spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Grpc => "grpc",
            Self::Shm => "shm",
        }
    }
}

impl std::fmt::Display for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A transport name that is neither `grpc` nor `shm`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown transport `{0}` (expected grpc or shm)")]
pub struct UnknownTransport(pub String);

impl std::str::FromStr for Transport {
    type Err = UnknownTransport;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "grpc" => Ok(Self::Grpc),
            "shm" => Ok(Self::Shm),
            other => Err(UnknownTransport(other.to_string())),
        }
    }
}

/// Where trajectory chunks go.
pub trait TrajectorySink {
    /// Pushes one chunk; returns once it is acknowledged.
    fn push(&mut self, chunk: Chunk) -> impl std::future::Future<Output = Result<(), ActorError>>;
}

impl TrajectorySink for MemoryHandle {
    async fn push(&mut self, chunk: Chunk) -> Result<(), ActorError> {
        self.insert(chunk)
            .await
            .map(|_| ())
            .map_err(|e| ActorError::Push(e.into()))
    }
}

/// Where parameter snapshots come from.
pub trait ParamSource {
    /// A snapshot newer than the last one returned, if any; never waits.
    fn poll(&mut self) -> Option<Arc<ParamSet>>;
}

impl ParamSource for watch::Receiver<Arc<ParamSet>> {
    fn poll(&mut self) -> Option<Arc<ParamSet>> {
        match self.has_changed() {
            Ok(true) => Some(self.borrow_and_update().clone()),
            _ => None,
        }
    }
}

/// The newest parameters, kept current by a background subscription (gRPC or shared memory);
/// a clone reads the same subscription (every environment loop of a process shares one).
#[derive(Clone)]
pub struct LatestParams {
    rx: watch::Receiver<Arc<ParamSet>>,
}

impl LatestParams {
    /// Reads the snapshots a subscription sends into `rx`.
    pub fn new(rx: watch::Receiver<Arc<ParamSet>>) -> Self {
        Self { rx }
    }
}

impl ParamSource for LatestParams {
    fn poll(&mut self) -> Option<Arc<ParamSet>> {
        let p = self.rx.poll()?;
        // The initial placeholder carries no nets.
        (!p.nets.is_empty()).then_some(p)
    }
}

/// Actor settings.
#[derive(Clone, Debug)]
pub struct ActorConfig {
    /// Actor id: the high bits of every trajectory id.
    pub actor_id: u32,
    /// Episodes to run.
    pub episodes: usize,
    /// Stop after the episode in which this many environment steps are reached (None: run
    /// every episode).
    pub max_steps: Option<usize>,
    /// Environment steps with uniform random actions and options first.
    pub learning_starts: usize,
    /// Steps per pushed chunk (an episode end always flushes).
    pub chunk_len: usize,
    /// Seed of the acting generator.
    pub seed: u64,
    /// Count which option is active in which state over this many final episodes.
    pub map_last_episodes: usize,
}

/// One finished episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeReport {
    /// Episode number from 0.
    pub episode: usize,
    /// Steps taken.
    pub steps: usize,
    /// Undiscounted return.
    pub ret: f32,
    /// Steps spent in each option.
    pub option_steps: Vec<u64>,
    /// Option terminations (switches).
    pub switches: u64,
    /// Option segments started in each option: one at the episode's start and one after
    /// every termination (a re-pick of the same option starts a new segment).
    pub option_segments: Vec<u64>,
    /// Parameter version acting at the episode's end.
    pub version: u64,
    /// The episode reached a terminal state (not the step cap).
    pub solved: bool,
}

/// What the actor saw over its run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ActorSummary {
    /// Environment steps.
    pub steps: u64,
    /// Episodes finished.
    pub episodes: usize,
    /// `option_map[state][option]`: steps with that option active in that state, over the
    /// final `map_last_episodes` episodes (empty when the environment has no state ids).
    pub option_map: Vec<Vec<u64>>,
    /// The goal cell and slip in force at the end, where the environment is a known grid MDP.
    pub grid_task: Option<(usize, f32)>,
    /// Seconds in this loop, from start to the last episode's end.
    pub seconds: f64,
    /// Of those, seconds handing chunks to the sink (waiting for its room included) and
    /// letting the process's other tasks run after each; the rest is acting: the
    /// environment, the policy and the bookkeeping.
    pub push_seconds: f64,
}

/// Runs `cfg.episodes` episodes (fewer where `cfg.max_steps` is reached first), pushing chunks to `sink` and a report per episode to
/// `reports` (which may be dropped by the receiver without stopping the actor).
pub async fn run<S: TrajectorySink, P: ParamSource>(
    cfg: &ActorConfig,
    env: &mut dyn Env,
    policy: &mut dyn Policy,
    sink: &mut S,
    params: &mut P,
    reports: mpsc::UnboundedSender<EpisodeReport>,
) -> Result<ActorSummary, ActorError> {
    let spec = env.spec();
    let k = policy.num_options();
    let n_actions = match spec.actions {
        ActionSpace::Discrete(n) => n,
        ActionSpace::Continuous { .. } => 0,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut obs = vec![0.0f32; spec.obs_dim];
    let mut next_obs = vec![0.0f32; spec.obs_dim];
    let mut action = vec![0.0f32; spec.actions.dim()];
    let mut summary = ActorSummary::default();
    let mut total_steps = 0usize;
    let map_from = cfg.episodes.saturating_sub(cfg.map_last_episodes);
    let started = std::time::Instant::now();

    let random_option = |policy: &dyn Policy, obs: &[f32], rng: &mut ChaCha8Rng| -> u32 {
        let mask = policy.option_mask(obs);
        let avail: Vec<u32> = (0..k as u32)
            .filter(|&o| o < 64 && mask & (1 << o) != 0)
            .collect();
        avail[rng
            .gen_range(0..avail.len().max(1))
            .min(avail.len().saturating_sub(1))]
    };

    for episode in 0..cfg.episodes {
        if let Some(p) = params.poll() {
            policy.load(&p).map_err(|e| ActorError::Params(e.into()))?;
        }
        env.reset(None, &mut obs);
        let traj_id = ((cfg.actor_id as u64) << 40) | episode as u64;
        let mut chunk = Chunk::new(traj_id, 0, spec.obs_dim, spec.actions.dim());
        let warm = |steps: usize| steps < cfg.learning_starts;
        let mut option = if warm(total_steps) {
            random_option(policy, &obs, &mut rng)
        } else {
            policy.choose_option(&obs, &mut rng)
        };
        let mut option_start = true;
        let mut report = EpisodeReport {
            episode,
            steps: 0,
            ret: 0.0,
            option_steps: vec![0; k],
            switches: 0,
            option_segments: vec![0; k],
            version: policy.version(),
            solved: false,
        };
        loop {
            if let Some(p) = params.poll() {
                policy.load(&p).map_err(|e| ActorError::Params(e.into()))?;
            }
            // The warm-up acts at random; with fixed options it picks them at random and follows
            // them, so that a stored action is always its option's (M_α's likelihood ratios).
            let random = warm(total_steps) && !policy.options_fixed();
            match (&spec.actions, random) {
                (ActionSpace::Discrete(_), true) if n_actions > 0 => {
                    action[0] = rng.gen_range(0..n_actions) as f32;
                }
                (ActionSpace::Continuous { low, high }, true) => {
                    for (d, a) in action.iter_mut().enumerate() {
                        *a = rng.gen_range(low[d]..=high[d]);
                    }
                }
                _ => policy.act(&obs, option, &mut rng, &mut action),
            }
            if episode >= map_from {
                if let Some(id) = env.state_id() {
                    if summary.option_map.len() <= id {
                        summary.option_map.resize(id + 1, vec![0; k]);
                    }
                    summary.option_map[id][option as usize] += 1;
                }
            }
            let out = env.step(&action, &mut next_obs);
            total_steps += 1;
            report.steps += 1;
            report.ret += out.reward;
            report.option_steps[option as usize] += 1;
            if option_start {
                report.option_segments[option as usize] += 1;
            }
            let mut flags = 0u8;
            if out.terminal {
                flags |= TERMINAL;
            } else if out.truncated {
                flags |= TRUNCATED;
            }
            if option_start {
                flags |= OPTION_START;
            }
            // β_{t+1}: sampled at s_{t+1} also on a truncated step, whose bootstrap needs it.
            let mut next_option = option;
            if !out.terminal && policy.terminates(&next_obs, option, &mut rng) {
                flags |= SWITCHED;
                report.switches += 1;
                next_option = if warm(total_steps) {
                    random_option(policy, &next_obs, &mut rng)
                } else {
                    policy.choose_option(&next_obs, &mut rng)
                };
            }
            let next_mask = policy.option_mask(&next_obs);
            chunk.push(
                &obs,
                option,
                &action,
                out.reward,
                &next_obs,
                next_option,
                next_mask,
                flags,
                policy.version(),
            );
            let done = out.terminal || out.truncated;
            if done || chunk.len() >= cfg.chunk_len {
                let first = chunk.first_step + chunk.len() as u32;
                let full = std::mem::replace(
                    &mut chunk,
                    Chunk::new(traj_id, first, spec.obs_dim, spec.actions.dim()),
                );
                let pushing = std::time::Instant::now();
                sink.push(full).await?;
                // Acting and a push with room in the buffer never wait: without this an
                // environment loop holds its runtime worker until its buffer fills, and the
                // other loops of the process (and its metrics) wait behind it.
                tokio::task::yield_now().await;
                summary.push_seconds += pushing.elapsed().as_secs_f64();
            }
            if done {
                report.solved = env.success().unwrap_or(out.terminal);
                break;
            }
            option_start = flags & SWITCHED != 0;
            option = next_option;
            std::mem::swap(&mut obs, &mut next_obs);
        }
        report.version = policy.version();
        summary.episodes += 1;
        let _ = reports.send(report);
        if cfg.max_steps.is_some_and(|m| total_steps >= m) {
            break;
        }
    }
    summary.steps = total_steps as u64;
    summary.grid_task = env.grid_task();
    summary.seconds = started.elapsed().as_secs_f64();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hec_core::config::Config;
    use hec_core::env::tracking::{self, Tracking, TrackingConfig};

    struct Count(usize);

    impl TrajectorySink for Count {
        async fn push(&mut self, chunk: Chunk) -> Result<(), ActorError> {
            self.0 += chunk.len();
            Ok(())
        }
    }

    #[tokio::test]
    async fn a_step_budget_stops_the_actor_after_the_episode_that_reaches_it() {
        let variant = tracking::variant("tracking-s1sp1").unwrap();
        let mut env = Tracking::new(variant, TrackingConfig::default(), 7);
        let cfg = Config::defaults_for_env(hec_core::config::AlgoName::Ac, "tracking-s1sp1");
        cfg.validate().unwrap();
        let mut policy = hec_core::agent::build_policy(&cfg, &env.spec()).unwrap();
        let (_keep, mut params) = watch::channel(Arc::new(ParamSet::default()));
        params.mark_unchanged();
        let actor = ActorConfig {
            actor_id: 1,
            episodes: usize::MAX,
            max_steps: Some(100),
            learning_starts: usize::MAX,
            chunk_len: 16,
            seed: 3,
            map_last_episodes: 0,
        };
        let (tx, mut rx) = mpsc::unbounded_channel();
        let mut sink = Count(0);
        let summary = run(
            &actor,
            &mut env,
            policy.as_mut(),
            &mut sink,
            &mut params,
            tx,
        )
        .await
        .unwrap();
        let mut steps = Vec::new();
        while let Ok(r) = rx.try_recv() {
            steps.push(r.steps as u64);
        }
        let total: u64 = steps.iter().sum();
        assert_eq!(total, summary.steps);
        assert_eq!(sink.0 as u64, summary.steps, "every step pushed");
        assert!(summary.steps >= 100, "{} steps", summary.steps);
        // The budget was not yet reached before the last episode.
        assert!(total - steps.last().unwrap() < 100, "{steps:?}");
        assert_eq!(summary.episodes, steps.len());
    }
}
