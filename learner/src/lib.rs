//! # hec-learner: the training loop on three timescales
//!
//! The learner pulls data from the memory (sampled batches with planned returns, or the newest
//! transitions in order for on-policy baselines), takes one [`Learner`] step at a time (the
//! agent itself keeps the memory, policy and termination timescales p, q, u), sends new target
//! nets to the memory for re-planning whenever the agent's targets move, and publishes acting
//! parameters every `publish_every` steps.
//!
//! ## Layout
//!
//! - [`MemoryClient`]: what the learner needs of a memory; implemented for the embedded
//!   [`hec_memory::MemoryHandle`] (and, later, for the gRPC client).
//! - [`ParamPublisher`]: where parameters go; implemented for a tokio `watch` channel.
//! - [`run`]: the loop.

pub mod checkpoint;
pub mod grpc;

use hec_core::agent::{DataNeed, Learner, ParamSet};
use hec_core::trajectory::Batch;
use hec_memory::MemoryHandle;
use std::sync::Arc;
use tokio::sync::watch;

/// Errors of the learner loop.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The memory went away.
    #[error("memory unavailable: {0}")]
    Memory(String),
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
            .map_err(|e| LearnerError::Memory(e.to_string()))
    }

    async fn recent(&self, max: usize) -> Result<Batch, LearnerError> {
        MemoryHandle::recent(self, max)
            .await
            .map_err(|e| LearnerError::Memory(e.to_string()))
    }

    async fn peek_recent(&self, max: usize) -> Result<Batch, LearnerError> {
        MemoryHandle::peek_recent(self, max)
            .await
            .map_err(|e| LearnerError::Memory(e.to_string()))
    }

    async fn set_targets(&self, params: ParamSet) -> Result<(), LearnerError> {
        MemoryHandle::set_targets(self, params)
            .await
            .map(|_| ())
            .map_err(|e| LearnerError::Memory(e.to_string()))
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
    /// Seconds in the learner's updates (the gradient steps on all timescales).
    pub update_seconds: f64,
    /// Seconds waiting for batches from the memory (the rate limiter's waits included).
    pub fetch_seconds: f64,
    /// Seconds waiting for the memory to re-plan with new targets.
    pub replan_seconds: f64,
}

/// Runs the learner until `shutdown` turns true (or the memory goes away).
pub async fn run<M: MemoryClient, P: ParamPublisher>(
    learner: &mut dyn Learner,
    memory: &M,
    publisher: &mut P,
    cfg: LoopConfig,
    shutdown: watch::Receiver<bool>,
) -> Result<LoopSummary, LearnerError> {
    run_checkpointed(learner, memory, publisher, cfg, shutdown, None).await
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
/// the loop does not wait) and once more when it stops.
pub async fn run_checkpointed<M: MemoryClient, P: ParamPublisher>(
    learner: &mut dyn Learner,
    memory: &M,
    publisher: &mut P,
    cfg: LoopConfig,
    mut shutdown: watch::Receiver<bool>,
    checkpoint: Option<&checkpoint::CheckpointConfig>,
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
) -> Result<LoopSummary, LearnerError> {
    let mut summary = LoopSummary::default();
    publisher.publish(learner.acting_params());
    summary.published += 1;
    let mut last_publish = learner.steps();
    let mut loss_acc = 0.0f64;
    let mut loss_n = 0u32;
    loop {
        if *shutdown.borrow() {
            break;
        }
        let fetching = std::time::Instant::now();
        let data = tokio::select! {
            biased;
            _ = shutdown.changed() => break,
            d = fetch(learner.need(), memory, cfg.recent_max) => d?,
        };
        summary.fetch_seconds += fetching.elapsed().as_secs_f64();
        let _span = tracing::trace_span!("learner_step", step = learner.steps()).entered();
        let updating = std::time::Instant::now();
        let report = learner.update(&data);
        summary.update_seconds += updating.elapsed().as_secs_f64();
        loss_acc += report.value_loss as f64;
        loss_n += 1;
        if loss_n == 1000 {
            summary.recent_value_loss = (loss_acc / loss_n as f64) as f32;
            loss_acc = 0.0;
            loss_n = 0;
        }
        if report.replan {
            if let Some(targets) = learner.target_params() {
                let replanning = std::time::Instant::now();
                memory.set_targets(targets).await?;
                summary.replan_seconds += replanning.elapsed().as_secs_f64();
                summary.replans += 1;
            }
        }
        if learner.steps() >= last_publish + cfg.publish_every {
            publisher.publish(learner.acting_params());
            summary.published += 1;
            last_publish = learner.steps();
        }
        if let Some(s) = saver.as_deref_mut().filter(|s| s.due()) {
            s.save(learner);
        }
    }
    summary.steps = learner.steps();
    if loss_n > 0 && summary.recent_value_loss == 0.0 {
        summary.recent_value_loss = (loss_acc / loss_n as f64) as f32;
    }
    Ok(summary)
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
            let mut data = memory.sample(batch, batches).await?;
            if recent {
                data.push(memory.peek_recent(recent_max).await?);
            }
            Ok(data)
        }
        DataNeed::Recent => Ok(vec![memory.recent(recent_max).await?]),
    }
}
