//! # hec-learner: the training loop on three timescales
//!
//! The learner pulls data from the memory (sampled batches with planned returns, or the newest
//! transitions in order for on-policy baselines), takes one [`Learner`] step at a time (the
//! agent itself keeps the memory, policy and termination timescales p, q, u), sends new target
//! nets to the memory for re-planning whenever the agent's targets move, and publishes acting
//! parameters every `publish_every` steps.
//!
//! ## Where things live
//!
//! - this file: [`MemoryClient`], what the learner needs of a memory, implemented for the
//!   embedded [`hec_memory::MemoryHandle`]; [`ParamPublisher`], where parameters go
//!   (a tokio `watch` channel); [`run`] and [`run_checkpointed`], the loop, and its
//!   [`Progress`].
//! - [`grpc`]: the same [`MemoryClient`] over gRPC (`GrpcMemory`), and the parameter
//!   service that streams snapshots to actors.
//! - [`checkpoint`]: the learner's checkpoint files (write, list, restore the newest).

pub mod checkpoint;
pub mod grpc;

use hec_core::agent::{DataNeed, Learner, ParamSet};
use hec_core::trajectory::Batch;
use hec_memory::MemoryHandle;
use std::sync::Arc;
use tokio::sync::watch;

/// The cause an error carries: any error, or a message where there is no typed one.
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

/// Errors of the learner loop.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The memory went away or refused a request; the cause is the memory's error (the
    /// embedded service's, or the gRPC status).
    #[error("memory unavailable: {0}")]
    Memory(#[source] Cause),
}

/// What the learner needs of a memory.
pub trait MemoryClient {
    /// `batches` uniform batches of `n` transitions each.
    fn sample(
        &self,
        n: usize,
        batches: usize,
    ) -> impl std::future::Future<Output = Result<Vec<Batch>, LearnerError>>;
    /// The transitions inserted since the last call, in order (at most `max`).
    fn recent(&self, max: usize) -> impl std::future::Future<Output = Result<Batch, LearnerError>>;
    /// The transitions inserted since the last call (at most `max`), at once, possibly none,
    /// without counting against the memory's rate limiter.
    fn peek_recent(
        &self,
        max: usize,
    ) -> impl std::future::Future<Output = Result<Batch, LearnerError>>;
    /// `batches` sampled batches and after them the transitions inserted since the last
    /// call (at most `recent_max`, possibly none, not counted by the rate limiter): by
    /// default [`sample`](Self::sample) then [`peek_recent`](Self::peek_recent); a memory
    /// across a network brings both in one reply.
    fn sample_with_recent(
        &self,
        n: usize,
        batches: usize,
        recent_max: usize,
    ) -> impl std::future::Future<Output = Result<Vec<Batch>, LearnerError>> {
        async move {
            let mut data = self.sample(n, batches).await?;
            data.push(self.peek_recent(recent_max).await?);
            Ok(data)
        }
    }
    /// New target nets; returns once the memory has re-planned with them.
    fn set_targets(
        &self,
        params: ParamSet,
    ) -> impl std::future::Future<Output = Result<(), LearnerError>>;
}

impl MemoryClient for MemoryHandle {
    async fn sample(&self, n: usize, batches: usize) -> Result<Vec<Batch>, LearnerError> {
        MemoryHandle::sample(self, n, batches)
            .await
            .map_err(|e| LearnerError::Memory(e.into()))
    }

    async fn recent(&self, max: usize) -> Result<Batch, LearnerError> {
        MemoryHandle::recent(self, max)
            .await
            .map_err(|e| LearnerError::Memory(e.into()))
    }

    async fn peek_recent(&self, max: usize) -> Result<Batch, LearnerError> {
        MemoryHandle::peek_recent(self, max)
            .await
            .map_err(|e| LearnerError::Memory(e.into()))
    }

    async fn set_targets(&self, params: ParamSet) -> Result<(), LearnerError> {
        MemoryHandle::set_targets(self, params)
            .await
            .map(|_| ())
            .map_err(|e| LearnerError::Memory(e.into()))
    }
}

/// Where the learner's acting parameters go.
pub trait ParamPublisher {
    /// Publishes a new versioned snapshot.
    fn publish(&mut self, params: ParamSet);
}

impl ParamPublisher for watch::Sender<Arc<ParamSet>> {
    fn publish(&mut self, params: ParamSet) {
        // Receivers that went away do not stop training.
        let _ = self.send(Arc::new(params));
    }
}

/// Loop settings.
#[derive(Clone, Copy, Debug)]
pub struct LoopConfig {
    /// Publish acting parameters every this many learner steps.
    pub publish_every: u64,
    /// And at most once per this long (zero: no time bound). A version held back goes out
    /// when the interval ends, whether or not the loop is between steps then.
    pub publish_interval: std::time::Duration,
    /// And at most this many parameter bytes per second (None: no bound): the interval is at
    /// least a snapshot's size (4 bytes a parameter) over this rate.
    pub publish_bytes_per_s: Option<f64>,
    /// Most transitions an on-policy step takes at once.
    pub recent_max: usize,
}

/// What the loop did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopSummary {
    /// Learner steps.
    pub steps: u64,
    /// Re-plans requested.
    pub replans: u64,
    /// Parameter snapshots published.
    pub published: u64,
    /// Mean value loss over the last 1000 steps.
    pub recent_value_loss: f32,
    /// Mean policy loss over the last 1000 policy updates (None: none yet).
    pub recent_policy_loss: Option<f32>,
    /// Mean termination loss over the last 1000 termination updates (None: none yet).
    pub recent_termination_loss: Option<f32>,
    /// Seconds in the learner's updates (the gradient steps on all timescales).
    pub update_seconds: f64,
    /// Seconds waiting for batches from the memory (the rate limiter's waits included).
    pub fetch_seconds: f64,
    /// Seconds waiting for the memory to re-plan with new targets.
    pub replan_seconds: f64,
}

/// The loop's figures while it runs, sent after every step (see [`run_checkpointed`]): what
/// the learner's TensorBoard log, metrics and dashboard read.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Progress {
    /// Learner steps.
    pub steps: u64,
    /// Version of the newest published parameters.
    pub version: u64,
    /// Parameter snapshots published.
    pub published: u64,
    /// Re-plans requested.
    pub replans: u64,
    /// Learner steps per wall-clock second since the loop started.
    pub updates_per_s: f64,
    /// The memory timescale: mean value loss over the last [`PROGRESS_WINDOW`] steps.
    pub value_loss: Option<f32>,
    /// The policy timescale: mean loss over the last [`PROGRESS_WINDOW`] policy updates.
    pub policy_loss: Option<f32>,
    /// The termination timescale: mean loss over the last [`PROGRESS_WINDOW`] termination
    /// updates.
    pub termination_loss: Option<f32>,
    /// Seconds in updates, waiting for batches, and waiting for re-plans, so far.
    pub update_seconds: f64,
    /// See `update_seconds`.
    pub fetch_seconds: f64,
    /// See `update_seconds`.
    pub replan_seconds: f64,
    /// Seconds waiting for data per learner step, over this loop's steps: near zero while the
    /// memory keeps ahead of the learner, the time of an update's round trip (or of the
    /// actors' pace, through the rate limiter) where the memory is the limit.
    pub fetch_wait_per_update: f64,
}

/// Updates each live loss of [`Progress`] averages over.
pub const PROGRESS_WINDOW: u32 = 100;

/// The mean of a loss over consecutive windows of `size` values: the last full window's, or
/// the one filling until the first is full.
#[derive(Clone, Copy, Debug)]
struct Window {
    size: u32,
    sum: f64,
    n: u32,
    last: Option<f32>,
}

impl Window {
    fn new(size: u32) -> Self {
        Self {
            size,
            sum: 0.0,
            n: 0,
            last: None,
        }
    }

    fn add(&mut self, x: f32) {
        self.sum += f64::from(x);
        self.n += 1;
        if self.n == self.size {
            self.last = Some((self.sum / f64::from(self.n)) as f32);
            (self.sum, self.n) = (0.0, 0);
        }
    }

    fn mean(&self) -> Option<f32> {
        self.last
            .or_else(|| (self.n > 0).then(|| (self.sum / f64::from(self.n)) as f32))
    }
}

/// The loss windows of a running loop: live ([`PROGRESS_WINDOW`]) and for the summary (1000).
struct Losses {
    live: [Window; 3],
    summary: [Window; 3],
}

impl Losses {
    fn new() -> Self {
        Self {
            live: [Window::new(PROGRESS_WINDOW); 3],
            summary: [Window::new(1000); 3],
        }
    }

    fn add(&mut self, r: &hec_core::agent::UpdateReport) {
        for (i, x) in [Some(r.value_loss), r.policy_loss, r.termination_loss]
            .into_iter()
            .enumerate()
        {
            if let Some(x) = x {
                self.live[i].add(x);
                self.summary[i].add(x);
            }
        }
    }
}

/// Runs the learner until `shutdown` turns true (or the memory goes away).
pub async fn run<M: MemoryClient, P: ParamPublisher>(
    learner: &mut dyn Learner,
    memory: &M,
    publisher: &mut P,
    cfg: LoopConfig,
    shutdown: watch::Receiver<bool>,
) -> Result<LoopSummary, LearnerError> {
    run_checkpointed(learner, memory, publisher, cfg, shutdown, None, None).await
}

/// Writes checkpoints in the background, one at a time.
struct Saver<'a> {
    cfg: &'a checkpoint::CheckpointConfig,
    last: std::time::Instant,
    writing: Option<tokio::task::JoinHandle<()>>,
}

impl Saver<'_> {
    fn due(&self) -> bool {
        self.last.elapsed() >= self.cfg.every
            && self.writing.as_ref().is_none_or(|w| w.is_finished())
    }

    fn save(&mut self, learner: &dyn Learner) {
        let state = learner.state();
        let (dir, keep) = (self.cfg.dir.clone(), self.cfg.keep);
        self.last = std::time::Instant::now();
        self.writing = Some(tokio::task::spawn_blocking(
            move || match checkpoint::write(&dir, &state, keep) {
                Ok(p) => tracing::debug!(path = %p.display(), "learner checkpoint written"),
                Err(e) => tracing::error!(error = %e, "learner checkpoint failed"),
            },
        ));
    }

    async fn finish(&mut self, learner: &dyn Learner) {
        if let Some(w) = self.writing.take() {
            let _ = w.await;
        }
        self.save(learner);
        if let Some(w) = self.writing.take() {
            let _ = w.await;
        }
    }
}

/// [`run`], saving the learner's whole state every `checkpoint.every` (in the background,
/// the loop does not wait) and once more when it stops, and sending its [`Progress`] to
/// `progress` after every step.
pub async fn run_checkpointed<M: MemoryClient, P: ParamPublisher>(
    learner: &mut dyn Learner,
    memory: &M,
    publisher: &mut P,
    cfg: LoopConfig,
    mut shutdown: watch::Receiver<bool>,
    checkpoint: Option<&checkpoint::CheckpointConfig>,
    progress: Option<&watch::Sender<Progress>>,
) -> Result<LoopSummary, LearnerError> {
    let mut saver = checkpoint.map(|cfg| Saver {
        cfg,
        last: std::time::Instant::now(),
        writing: None,
    });
    let result = run_loop(
        learner,
        memory,
        publisher,
        cfg,
        &mut shutdown,
        saver.as_mut(),
        progress,
    )
    .await;
    if let Some(s) = saver.as_mut() {
        s.finish(learner).await;
    }
    result
}

async fn run_loop<M: MemoryClient, P: ParamPublisher>(
    learner: &mut dyn Learner,
    memory: &M,
    publisher: &mut P,
    cfg: LoopConfig,
    shutdown: &mut watch::Receiver<bool>,
    mut saver: Option<&mut Saver<'_>>,
    progress: Option<&watch::Sender<Progress>>,
) -> Result<LoopSummary, LearnerError> {
    let mut summary = LoopSummary::default();
    let first = learner.acting_params();
    let snapshot_bytes = first.nets.iter().map(|n| 4 * n.params.len()).sum();
    let mut publication = Publication::new(cfg, learner.steps(), snapshot_bytes);
    let mut version = publication.publish(first, learner.steps(), publisher);
    let mut losses = Losses::new();
    let (started, first_step) = (std::time::Instant::now(), learner.steps());
    'steps: loop {
        if *shutdown.borrow() {
            break;
        }
        let fetching = std::time::Instant::now();
        let data = {
            let need = learner.need();
            let data = fetch(need, memory, cfg.recent_max);
            tokio::pin!(data);
            loop {
                // A version the interval held back goes out when it ends, while the loop
                // waits for data: actors do not act on older nets for want of a step.
                let held = publication.held_until(learner.steps());
                tokio::select! {
                    biased;
                    _ = shutdown.changed() => break 'steps,
                    d = &mut data => break d?,
                    _ = tokio::time::sleep_until(held.unwrap_or_else(tokio::time::Instant::now)), if held.is_some() => {
                        version = publication.publish(learner.acting_params(), learner.steps(), publisher);
                    }
                }
            }
        };
        summary.fetch_seconds += fetching.elapsed().as_secs_f64();
        let _span = tracing::trace_span!("learner_step", step = learner.steps()).entered();
        let updating = std::time::Instant::now();
        let report = learner.update(&data);
        summary.update_seconds += updating.elapsed().as_secs_f64();
        losses.add(&report);
        if report.replan {
            if let Some(targets) = learner.target_params() {
                let replanning = std::time::Instant::now();
                memory.set_targets(targets).await?;
                summary.replan_seconds += replanning.elapsed().as_secs_f64();
                summary.replans += 1;
            }
        }
        if publication.due(learner.steps()) {
            version = publication.publish(learner.acting_params(), learner.steps(), publisher);
        }
        summary.published = publication.published;
        if let Some(tx) = progress {
            let [value_loss, policy_loss, termination_loss] = losses.live.map(|w| w.mean());
            tx.send_replace(Progress {
                steps: learner.steps(),
                version,
                published: summary.published,
                replans: summary.replans,
                updates_per_s: (learner.steps() - first_step) as f64
                    / started.elapsed().as_secs_f64().max(1e-9),
                value_loss,
                policy_loss,
                termination_loss,
                update_seconds: summary.update_seconds,
                fetch_seconds: summary.fetch_seconds,
                replan_seconds: summary.replan_seconds,
                fetch_wait_per_update: summary.fetch_seconds
                    / (learner.steps() - first_step).max(1) as f64,
            });
        }
        if let Some(s) = saver.as_deref_mut().filter(|s| s.due()) {
            s.save(learner);
        }
    }
    summary.steps = learner.steps();
    summary.published = publication.published;
    let [value, policy, termination] = losses.summary.map(|w| w.mean());
    summary.recent_value_loss = value.unwrap_or(0.0);
    summary.recent_policy_loss = policy;
    summary.recent_termination_loss = termination;
    Ok(summary)
}

/// When the loop publishes: every `publish_every` steps, and at most once per
/// `publish_interval`.
struct Publication {
    every: u64,
    interval: std::time::Duration,
    /// The step count and time of the last publication.
    step: u64,
    at: tokio::time::Instant,
    published: u64,
}

impl Publication {
    fn new(cfg: LoopConfig, steps: u64, snapshot_bytes: usize) -> Self {
        let by_size = cfg
            .publish_bytes_per_s
            .filter(|r| *r > 0.0)
            .map_or(std::time::Duration::ZERO, |r| {
                std::time::Duration::from_secs_f64(snapshot_bytes as f64 / r)
            });
        Self {
            every: cfg.publish_every.max(1),
            interval: cfg.publish_interval.max(by_size),
            step: steps,
            at: tokio::time::Instant::now(),
            published: 0,
        }
    }

    /// Enough steps since the last publication.
    fn steps_due(&self, steps: u64) -> bool {
        steps >= self.step + self.every
    }

    /// A publication is due now.
    fn due(&self, steps: u64) -> bool {
        self.steps_due(steps) && self.at.elapsed() >= self.interval
    }

    /// When the interval releases a version that enough steps made due (None: none held).
    fn held_until(&self, steps: u64) -> Option<tokio::time::Instant> {
        self.steps_due(steps).then(|| self.at + self.interval)
    }

    /// Publishes `params`, taken at learner step `steps`; returns their version.
    fn publish<P: ParamPublisher>(
        &mut self,
        params: ParamSet,
        steps: u64,
        publisher: &mut P,
    ) -> u64 {
        let version = params.version;
        publisher.publish(params);
        self.published += 1;
        self.step = steps;
        self.at = tokio::time::Instant::now();
        version
    }
}

async fn fetch<M: MemoryClient>(
    need: DataNeed,
    memory: &M,
    recent_max: usize,
) -> Result<Vec<Batch>, LearnerError> {
    match need {
        DataNeed::Sampled {
            batch,
            batches,
            recent,
        } => {
            if recent {
                memory.sample_with_recent(batch, batches, recent_max).await
            } else {
                memory.sample(batch, batches).await
            }
        }
        DataNeed::Recent => Ok(vec![memory.recent(recent_max).await?]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hec_core::agent::{AgentError, Checkpoint, LearnerState, UpdateReport};
    use std::time::Duration;
    use tokio::time::Instant;

    /// A learner that only counts its steps.
    struct Counting(u64);

    impl Learner for Counting {
        fn need(&self) -> DataNeed {
            DataNeed::Sampled {
                batch: 1,
                batches: 1,
                recent: false,
            }
        }
        fn update(&mut self, _: &[Batch]) -> UpdateReport {
            self.0 += 1;
            UpdateReport::default()
        }
        fn steps(&self) -> u64 {
            self.0
        }
        fn acting_params(&self) -> ParamSet {
            ParamSet {
                version: self.0,
                nets: Vec::new(),
            }
        }
        fn target_params(&self) -> Option<ParamSet> {
            None
        }
        fn checkpoint(&self) -> Checkpoint {
            unreachable!("the loop takes no checkpoint")
        }
        fn state(&self) -> LearnerState {
            unreachable!("the loop saves nothing without a checkpoint directory")
        }
        fn restore(&mut self, _: &LearnerState) -> Result<(), AgentError> {
            unreachable!("nothing is restored")
        }
    }

    /// A memory that answers every 10 ms, once after 2 s (the call `stall_at`), and stops the
    /// loop at the call `stop_at`.
    struct Paced {
        calls: std::sync::atomic::AtomicU64,
        stall_at: u64,
        stop_at: u64,
        stop: watch::Sender<bool>,
    }

    impl MemoryClient for Paced {
        async fn sample(&self, _: usize, _: usize) -> Result<Vec<Batch>, LearnerError> {
            let call = 1 + self
                .calls
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if call == self.stop_at {
                self.stop.send_replace(true);
                std::future::pending::<()>().await;
            }
            let wait = if call == self.stall_at { 2000 } else { 10 };
            tokio::time::sleep(Duration::from_millis(wait)).await;
            Ok(vec![Batch::default()])
        }
        async fn recent(&self, _: usize) -> Result<Batch, LearnerError> {
            unreachable!("a sampling learner")
        }
        async fn peek_recent(&self, _: usize) -> Result<Batch, LearnerError> {
            unreachable!("no recent data asked for")
        }
        async fn set_targets(&self, _: ParamSet) -> Result<(), LearnerError> {
            Ok(())
        }
    }

    /// The versions published, with when.
    #[derive(Default)]
    struct Recorded(Vec<(u64, Instant)>);

    impl ParamPublisher for Recorded {
        fn publish(&mut self, params: ParamSet) {
            self.0.push((params.version, Instant::now()));
        }
    }

    async fn published(interval_ms: u64) -> (Vec<(u64, Instant)>, LoopSummary) {
        let (stop, shutdown) = watch::channel(false);
        let memory = Paced {
            calls: Default::default(),
            stall_at: 56,
            stop_at: 101,
            stop,
        };
        let mut publisher = Recorded::default();
        let cfg = LoopConfig {
            publish_every: 1,
            publish_interval: Duration::from_millis(interval_ms),
            publish_bytes_per_s: None,
            recent_max: 1,
        };
        let summary = run(&mut Counting(0), &memory, &mut publisher, cfg, shutdown)
            .await
            .unwrap();
        (publisher.0, summary)
    }

    /// A byte rate stretches the interval to a snapshot's size over it, never shortens it.
    #[test]
    fn a_byte_rate_stretches_the_interval_to_a_snapshots_size() {
        let cfg = LoopConfig {
            publish_every: 1,
            publish_interval: Duration::from_millis(150),
            publish_bytes_per_s: Some(1e6),
            recent_max: 1,
        };
        let interval = |cfg, bytes| Publication::new(cfg, 0, bytes).interval;
        assert_eq!(interval(cfg, 136_000), Duration::from_millis(150));
        assert_eq!(interval(cfg, 1_140_000), Duration::from_millis(1140));
        let unbounded = LoopConfig {
            publish_bytes_per_s: None,
            ..cfg
        };
        assert_eq!(interval(unbounded, 1_140_000), Duration::from_millis(150));
    }

    /// Every `publish_every` steps and at most once per interval; a version the interval held
    /// back goes out when the interval ends, while the loop waits for data (step 55 here,
    /// during the 2 s the memory takes for the 56th batch).
    #[tokio::test(start_paused = true)]
    async fn the_publication_interval_bounds_the_rate_and_releases_what_it_held() {
        let (all, summary) = published(0).await;
        assert_eq!(summary.steps, 100);
        assert_eq!(
            all.iter().map(|p| p.0).collect::<Vec<_>>(),
            (0..=100).collect::<Vec<_>>(),
            "no interval: every step"
        );
        let (bounded, summary) = published(100).await;
        let versions: Vec<u64> = bounded.iter().map(|p| p.0).collect();
        assert_eq!(summary.published, bounded.len() as u64);
        assert!(
            bounded
                .windows(2)
                .all(|w| w[1].1 - w[0].1 >= Duration::from_millis(100)),
            "{bounded:?}"
        );
        assert!(
            versions.contains(&55),
            "held back, then sent while waiting: {versions:?}"
        );
        assert!(versions.windows(2).all(|w| w[0] < w[1]), "{versions:?}");
        // 1 s of steps before the stall and 0.45 s after it: about 10 and 5 publications.
        assert!((12..=17).contains(&bounded.len()), "{versions:?}");
    }

    /// A window's mean is the filling one's until the first is full, then the last full one's.
    #[test]
    fn loss_windows_report_the_last_full_window() {
        let mut w = Window::new(3);
        assert_eq!(w.mean(), None);
        w.add(1.0);
        w.add(2.0);
        assert_eq!(w.mean(), Some(1.5));
        w.add(3.0);
        assert_eq!(w.mean(), Some(2.0));
        w.add(100.0);
        assert_eq!(
            w.mean(),
            Some(2.0),
            "a partial window does not replace a full one"
        );
        w.add(100.0);
        w.add(100.0);
        assert_eq!(w.mean(), Some(100.0));
    }

    /// Each timescale's loss goes to its own windows, only on the steps it updated.
    #[test]
    fn losses_count_only_the_updates_of_each_timescale() {
        let mut l = Losses::new();
        for step in 0..4u32 {
            l.add(&hec_core::agent::UpdateReport {
                value_loss: step as f32,
                policy_loss: (step % 2 == 1).then_some(10.0),
                termination_loss: None,
                ..Default::default()
            });
        }
        let [v, p, t] = l.live.map(|w| w.mean());
        assert_eq!((v, p, t), (Some(1.5), Some(10.0), None));
    }
}
