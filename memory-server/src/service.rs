//! The memory as a service: one task owns the [`EpisodicMemory`] and the [`RateLimiter`] and
//! serves commands from a bounded channel. The embedded mode talks to it through
//! [`MemoryHandle`]; the gRPC and shared-memory front ends feed the same commands, so every
//! transport shares one ingest, sampling and re-planning path.

use crate::limiter::RateLimiter;
use crate::persist::{PersistConfig, PersistError, RecoveryReport, Store};
use crate::{EpisodicMemory, MemoryConfig, MemoryError, ReplanStats};
use hec_core::agent::ParamSet;
use hec_core::trajectory::{Batch, Bootstrap, Chunk};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::{mpsc, oneshot};

/// Builds the memory's view of the target nets from a target parameter set.
pub type BootstrapFactory = Box<dyn Fn(&ParamSet) -> Result<Box<dyn Bootstrap>, String> + Send>;

/// Settings of the memory service.
#[derive(Clone, Debug)]
pub struct ServiceConfig {
    /// The table.
    pub memory: MemoryConfig,
    /// Learner steps per inserted transition.
    pub ratio: f64,
    /// Transitions stored before the first sample.
    pub min_size: usize,
    /// How far inserts may run ahead of the ratio, in transitions.
    pub slack: usize,
    /// Seed of the sampling generator.
    pub seed: u64,
    /// Bound of the command queue.
    pub queue: usize,
    /// What one target set re-plans.
    pub replan: ReplanMode,
}

/// What a new target set re-plans.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ReplanMode {
    /// Every stored transition's bootstraps, then every trajectory: O(stored) per target set.
    #[default]
    Full,
    /// The bootstraps of the next `slice` stored slots (a cursor that goes round the ring, so
    /// that every slot is re-evaluated once per `stored / slice` target sets), then the
    /// trajectories with a step among them: a cost per target set that does not grow with the
    /// memory. Transitions inserted meanwhile are bootstrapped with the new targets too.
    Rolling {
        /// Slots per target set (≥ 1).
        slice: usize,
    },
}

/// Counters and gauges of the memory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MemoryStats {
    /// Stored transitions.
    pub size: usize,
    /// Capacity in transitions.
    pub capacity: usize,
    /// Stored trajectories.
    pub trajectories: usize,
    /// Transitions inserted since start.
    pub inserted: u64,
    /// Sampled batches served since start.
    pub samples: u64,
    /// Re-plans done.
    pub replans: u64,
    /// Version of the targets of the last re-plan (0: none).
    pub replan_version: u64,
    /// Seconds the last re-plan took, from its start to its end (commands served between its
    /// pieces included).
    pub replan_seconds: f64,
    /// Seconds the memory's task spent re-planning, all re-plans together (its pieces and
    /// its final pass; not the commands served between pieces).
    pub replan_seconds_total: f64,
    /// Seconds the memory spent storing chunks (checking, bootstrapping their new states,
    /// re-planning their trajectories), acknowledged or refused.
    pub insert_seconds_total: f64,
    /// Stored transitions per option.
    pub option_usage: Vec<u64>,
    /// The newest parameter version any stored transition was acted with (0: empty).
    pub acting_version: u64,
    /// Seconds since the service started.
    pub uptime_seconds: f64,
    /// Snapshots begun since start (0 without persistence).
    pub snapshots: u64,
    /// The current log generation (0 without persistence).
    pub log_generation: u64,
    /// The data directory failed: inserts are refused until a restart.
    pub write_failed: bool,
    /// Bytes of damaged log records the last recovery skipped (acknowledged chunks lost,
    /// started with `allow_data_loss`).
    pub recovery_lost_bytes: u64,
    /// Logged chunks the last recovery could not apply (after a lost one).
    pub recovery_unapplied_chunks: u64,
    /// Inserts waiting for the rate limiter now (the learner is behind or not sampling).
    pub waiting_inserts: usize,
    /// Inserts refused because too many were waiting.
    pub inserts_refused_busy: u64,
    /// Resent chunks that were already stored, acknowledged without storing them again.
    pub duplicates: u64,
}

/// What an insert returns once stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InsertAck {
    /// Transitions stored (0 for a resend of a chunk already stored: a duplicate).
    pub stored: usize,
    /// Transitions in the memory after the insert.
    pub size: usize,
}

/// The service stopped (its task ended).
#[derive(Debug, thiserror::Error)]
#[error("the memory service has stopped")]
pub struct Stopped;

/// Errors of a request to the service.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// The input was rejected; nothing was stored.
    #[error(transparent)]
    Invalid(#[from] MemoryError),
    /// Target parameters could not be turned into nets.
    #[error("bad target parameters: {0}")]
    Targets(String),
    /// The service is gone.
    #[error(transparent)]
    Stopped(#[from] Stopped),
    /// The chunk could not be made durable (the data directory failed); nothing is
    /// acknowledged until the server is restarted.
    #[error("the memory cannot persist chunks: {0}")]
    Unavailable(String),
    /// Too many inserts already wait for the rate limiter (the learner is behind or not
    /// sampling); nothing was stored.
    #[error("{0}")]
    Busy(String),
}

/// Inserts that may wait for the rate limiter at once, by count and by bytes; past either an
/// insert is refused ([`RequestError::Busy`]) instead of queued.
pub const MAX_WAITING_INSERTS: usize = 1024;
/// See [`MAX_WAITING_INSERTS`].
pub const MAX_WAITING_INSERT_BYTES: usize = 256 << 20;

/// Approximate resident bytes of a chunk.
fn chunk_bytes(c: &Chunk) -> usize {
    4 * (c.obs.len() + c.next_obs.len() + c.actions.len()) + 32 * c.rewards.len() + 64
}

/// Why the service did not start.
#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    /// A bad configuration.
    #[error(transparent)]
    Config(#[from] MemoryError),
    /// The data directory could not be recovered.
    #[error(transparent)]
    Persist(#[from] PersistError),
    /// The data directory's record of handed-out actor ids is unreadable.
    #[error(transparent)]
    ActorIds(#[from] crate::actor_ids::ActorIdError),
}

/// Acknowledgements waiting for their log's fsync, and the fsync failure if there was one.
type SyncJob = (
    std::fs::File,
    std::path::PathBuf,
    Vec<(InsertReply, InsertAck)>,
);

/// The thread that fsyncs the log (with `sync` durability) and then sends the
/// acknowledgements of what was written before the fsync, so that the memory's task does not
/// wait on the disk. Jobs are done in order; one fsync of a log covers every job queued for it.
struct Syncer {
    tx: Option<std::sync::mpsc::Sender<SyncJob>>,
    thread: Option<std::thread::JoinHandle<()>>,
    failed: Arc<std::sync::Mutex<Option<String>>>,
}

impl Syncer {
    /// A syncer with its thread (`persistent`: the memory has a data directory; otherwise
    /// nothing is ever synced and no thread is started).
    fn new(persistent: bool) -> Self {
        let failed: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
        if !persistent {
            return Self {
                tx: None,
                thread: None,
                failed,
            };
        }
        let (tx, rx) = std::sync::mpsc::channel::<SyncJob>();
        let flag = failed.clone();
        let thread = std::thread::Builder::new()
            .name("hec-log-sync".into())
            .spawn(move || {
                while let Ok(first) = rx.recv() {
                    let mut jobs = vec![first];
                    jobs.extend(rx.try_iter());
                    let mut err = flag.lock().unwrap_or_else(|p| p.into_inner()).clone();
                    if err.is_none() {
                        let mut synced: Vec<&std::path::Path> = Vec::new();
                        for (f, path, _) in jobs.iter().rev() {
                            if synced.contains(&path.as_path()) {
                                continue;
                            }
                            if let Err(e) = f.sync_data() {
                                let e = format!("fsyncing {}: {e}", path.display());
                                tracing::error!(error = %e, "cannot sync the log; refusing inserts from now on");
                                *flag.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.clone());
                                err = Some(e);
                                break;
                            }
                            synced.push(path);
                        }
                    }
                    for (_, _, acks) in jobs {
                        for (reply, ack) in acks {
                            let _ = reply.send(match &err {
                                None => Ok(ack),
                                Some(e) => Err(RequestError::Unavailable(e.clone())),
                            });
                        }
                    }
                }
            })
            .ok();
        Self {
            tx: thread.as_ref().map(|_| tx),
            thread,
            failed,
        }
    }

    /// Fsyncs `file` and then sends `acks` (here and now if the thread is gone).
    fn sync(
        &self,
        file: std::fs::File,
        path: std::path::PathBuf,
        acks: Vec<(InsertReply, InsertAck)>,
    ) {
        let job = match &self.tx {
            Some(tx) => match tx.send((file, path, acks)) {
                Ok(()) => return,
                Err(std::sync::mpsc::SendError(job)) => job,
            },
            None => (file, path, acks),
        };
        let (file, path, acks) = job;
        let err = file
            .sync_data()
            .err()
            .map(|e| format!("fsyncing {}: {e}", path.display()));
        if let Some(e) = &err {
            *self.failed.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.clone());
        }
        for (reply, ack) in acks {
            let _ = reply.send(match &err {
                None => Ok(ack),
                Some(e) => Err(RequestError::Unavailable(e.clone())),
            });
        }
    }

    /// The fsync failure, if one happened.
    fn failed(&self) -> Option<String> {
        self.failed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Waits until every queued job is done.
    fn finish(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Bytes of sampled rows drawn in one turn of the service task: a large Sample is drawn in
/// pieces, with the commands that arrive meanwhile (inserts, Stats) served between them.
const SAMPLE_PIECE_BYTES: usize = 2 << 20;

/// Where a re-plan's outcome goes.
type ReplanReply = oneshot::Sender<Result<ReplanStats, String>>;

/// A re-plan in progress: the bootstraps of the stored slots in pieces of `replan_batch`,
/// with the other commands served between pieces; then, in one go, the slots that arrived
/// meanwhile (stored with the old targets' bootstraps) and the walk of every trajectory.
/// Until it ends, inserts are bootstrapped with the old targets and samples see the old plan
/// (a trajectory that grows meanwhile is re-walked with what its slots hold).
struct ReplanJob {
    params: Box<ParamSet>,
    boot: Box<dyn Bootstrap>,
    reply: ReplanReply,
    started: Instant,
    /// The slot index ranges of the first pass, taken off the front as their pieces are done:
    /// every stored slot for a full re-plan, the cursor's slice for a rolling one. The ring
    /// never shrinks, so slots stored at the start are all still there at the end.
    todo: VecDeque<std::ops::Range<usize>>,
    /// The ranges of the first pass, for a rolling re-plan's walk (empty for a full one,
    /// which walks everything).
    slice: Vec<std::ops::Range<usize>>,
    /// Transitions in the first pass.
    transitions: usize,
    /// The insertion sequence number at the start: later transitions are done again at the
    /// end.
    seq: u64,
    seconds_bootstrap: f64,
}

/// A Sample being drawn.
struct SampleJob {
    n: usize,
    batches: usize,
    /// Batches complete.
    done: usize,
    out: Vec<Batch>,
    reply: oneshot::Sender<Vec<Batch>>,
}

/// Where an insert's acknowledgement goes.
type InsertReply = oneshot::Sender<Result<InsertAck, RequestError>>;

enum Command {
    Insert {
        chunk: Box<Chunk>,
        reply: InsertReply,
    },
    Sample {
        n: usize,
        batches: usize,
        reply: oneshot::Sender<Vec<Batch>>,
    },
    Recent {
        max: usize,
        /// Answer at once (possibly empty) and leave the rate limiter alone.
        peek: bool,
        reply: oneshot::Sender<Batch>,
    },
    SetTargets {
        params: Box<ParamSet>,
        reply: oneshot::Sender<Result<ReplanStats, String>>,
    },
    Stats {
        reply: oneshot::Sender<MemoryStats>,
    },
    /// A read-only look at the table (queries of memory contents).
    Query(Box<dyn FnOnce(&EpisodicMemory) + Send>),
    /// A final snapshot, then the service stops.
    Shutdown {
        reply: oneshot::Sender<Result<(), String>>,
    },
}

/// A cloneable handle on the memory service.
#[derive(Clone, Debug)]
pub struct MemoryHandle {
    tx: mpsc::Sender<Command>,
    /// The stats as of the start of a re-plan, while one runs (the task answers nothing
    /// else meanwhile).
    busy: Arc<std::sync::Mutex<Option<MemoryStats>>>,
    /// The counter of actor ids.
    ids: Arc<crate::actor_ids::ActorIds>,
    /// Set (once, for good) when the data directory fails and acknowledgements stop.
    write_failure: tokio::sync::watch::Receiver<Option<String>>,
}

impl MemoryHandle {
    /// Hands out `count` consecutive actor ids (one per environment loop of a process) and
    /// returns the first.
    pub fn register_actors(&self, count: u32) -> Result<u32, crate::actor_ids::ActorIdError> {
        self.ids.allocate(count)
    }

    /// Watches the data directory's health: `Some(cause)` from the moment writes failed (and
    /// with them every acknowledgement) until a restart.
    pub fn write_failure(&self) -> tokio::sync::watch::Receiver<Option<String>> {
        self.write_failure.clone()
    }

    async fn call<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<T>) -> Command,
    ) -> Result<T, Stopped> {
        let (reply, rx) = oneshot::channel();
        self.tx.send(make(reply)).await.map_err(|_| Stopped)?;
        rx.await.map_err(|_| Stopped)
    }

    /// Stores a chunk (waits while the rate limiter holds inserts back).
    pub async fn insert(&self, chunk: Chunk) -> Result<InsertAck, RequestError> {
        self.call(|reply| Command::Insert {
            chunk: Box::new(chunk),
            reply,
        })
        .await?
    }

    /// Takes a final snapshot (with persistence on) and stops the service; later calls get
    /// [`Stopped`].
    pub async fn shutdown(&self) -> Result<(), RequestError> {
        self.call(|reply| Command::Shutdown { reply })
            .await?
            .map_err(RequestError::Unavailable)
    }

    /// Stores chunks in order, queueing them all before waiting for the first acknowledgement
    /// (one round trip to the service for the lot), and hands each result to
    /// `on_result(index, result)` as soon as it is in, in order. `chunks` is drawn one by one
    /// as each is queued, so a lazily decoding iterator decodes the next chunk while the
    /// service stores the last one.
    pub async fn insert_all_with(
        &self,
        chunks: impl IntoIterator<Item = Chunk>,
        mut on_result: impl FnMut(usize, Result<InsertAck, RequestError>),
    ) {
        let mut pending = VecDeque::new();
        let mut done = 0;
        for chunk in chunks {
            let (reply, rx) = oneshot::channel();
            let sent = self.tx.send(Command::Insert {
                chunk: Box::new(chunk),
                reply,
            });
            pending.push_back(sent.await.ok().map(|_| rx));
            // The results already in go out before the next chunk is drawn, so that a
            // caller answering each at once lets its sender go on meanwhile.
            while let Some(Some(rx)) = pending.front_mut() {
                match rx.try_recv() {
                    Ok(r) => {
                        pending.pop_front();
                        on_result(done, r);
                        done += 1;
                    }
                    Err(oneshot::error::TryRecvError::Empty) => break,
                    Err(oneshot::error::TryRecvError::Closed) => {
                        pending.pop_front();
                        on_result(done, Err(Stopped.into()));
                        done += 1;
                    }
                }
            }
        }
        for rx in pending {
            on_result(
                done,
                match rx {
                    Some(rx) => match rx.await {
                        Ok(r) => r,
                        Err(_) => Err(Stopped.into()),
                    },
                    None => Err(Stopped.into()),
                },
            );
            done += 1;
        }
    }

    /// `batches` uniform batches of `n` transitions (waits for the rate limiter).
    pub async fn sample(&self, n: usize, batches: usize) -> Result<Vec<Batch>, Stopped> {
        self.call(|reply| Command::Sample { n, batches, reply })
            .await
    }

    /// Up to `max` transitions inserted since the last call, in order (waits for one).
    pub async fn recent(&self, max: usize) -> Result<Batch, Stopped> {
        self.call(|reply| Command::Recent {
            max,
            peek: false,
            reply,
        })
        .await
    }

    /// Up to `max` transitions inserted since the last call, in order, at once (possibly
    /// none) and without counting them against the rate limiter: a sampling learner's side
    /// read of the newest data.
    pub async fn peek_recent(&self, max: usize) -> Result<Batch, Stopped> {
        self.call(|reply| Command::Recent {
            max,
            peek: true,
            reply,
        })
        .await
    }

    /// New target nets: re-plans every stored trajectory with them before answering.
    pub async fn set_targets(&self, params: ParamSet) -> Result<ReplanStats, RequestError> {
        self.call(|reply| Command::SetTargets {
            params: Box::new(params),
            reply,
        })
        .await?
        .map_err(RequestError::Targets)
    }

    /// Current counters.
    pub async fn stats(&self) -> Result<MemoryStats, Stopped> {
        let (reply, mut rx) = oneshot::channel();
        self.tx
            .send(Command::Stats { reply })
            .await
            .map_err(|_| Stopped)?;
        // While a re-plan holds the task, answer with the stats as of its start: everything
        // acknowledged before it is counted, and a probe is not held for the whole pass.
        loop {
            tokio::select! {
                r = &mut rx => return r.map_err(|_| Stopped),
                _ = tokio::time::sleep(std::time::Duration::from_millis(5)) => {
                    let snapshot = self.busy.lock().unwrap_or_else(|p| p.into_inner()).clone();
                    if let Some(s) = snapshot {
                        return Ok(s);
                    }
                }
            }
        }
    }

    /// Runs `f` on the table inside the service task (never held back by the rate limiter).
    pub async fn query<T: Send + 'static>(
        &self,
        f: impl FnOnce(&EpisodicMemory) -> T + Send + 'static,
    ) -> Result<T, Stopped> {
        self.call(|reply| {
            Command::Query(Box::new(move |m: &EpisodicMemory| {
                let _ = reply.send(f(m));
            }))
        })
        .await
    }
}

struct Service {
    started: Instant,
    /// What a target set re-plans.
    replan: ReplanMode,
    /// Where the next rolling re-plan's slice starts (a slot index).
    rolling_cursor: usize,
    memory: EpisodicMemory,
    limiter: RateLimiter,
    factory: BootstrapFactory,
    targets: Option<Box<dyn Bootstrap>>,
    rng: ChaCha8Rng,
    cursor: u64,
    stats: MemoryStats,
    pending_inserts: VecDeque<(Box<Chunk>, InsertReply)>,
    /// Bytes of the chunks in `pending_inserts`.
    pending_insert_bytes: usize,
    pending_samples: VecDeque<(usize, usize, oneshot::Sender<Vec<Batch>>)>,
    /// The sample being drawn, piece by piece.
    building: Option<SampleJob>,
    /// The re-plan in progress, and the target sets that came during it (served in order).
    replanning: Option<ReplanJob>,
    pending_targets: VecDeque<(Box<ParamSet>, ReplanReply)>,
    /// Waiting `Recent` calls, served in order as transitions arrive.
    pending_recent: VecDeque<(usize, oneshot::Sender<Batch>)>,
    /// The data directory, with persistence on.
    store: Option<Store>,
    /// The target nets the memory plans with, for the snapshots.
    last_targets: Option<ParamSet>,
    /// Stored chunks whose log records await the next commit before their acknowledgement.
    unsynced: Vec<(InsertReply, InsertAck)>,
    /// Set when the data directory failed: inserts are refused from then on.
    write_error: Option<String>,
    stopping: Option<oneshot::Sender<Result<(), String>>>,
    /// See [`MemoryHandle`]'s field.
    busy: Arc<std::sync::Mutex<Option<MemoryStats>>>,
    syncer: Syncer,
    /// Tells [`MemoryHandle::write_failure`]'s watchers (the health service) about
    /// `write_error`.
    failure: tokio::sync::watch::Sender<Option<String>>,
}

impl Service {
    /// Validates, logs (with persistence on) and stores `chunk`; the acknowledgement goes out
    /// at once, or after the next [`commit`](Self::commit) when it must be durable first.
    fn insert_and_reply(&mut self, chunk: &Chunk, reply: InsertReply) {
        let started = Instant::now();
        self.store_chunk(chunk, reply);
        self.stats.insert_seconds_total += started.elapsed().as_secs_f64();
    }

    fn store_chunk(&mut self, chunk: &Chunk, reply: InsertReply) {
        if let Some(e) = &self.write_error {
            let _ = reply.send(Err(RequestError::Unavailable(e.clone())));
            return;
        }
        let next_step = match self.memory.check(chunk) {
            Ok(n) => n,
            Err(MemoryError::OutOfOrder { .. } | MemoryError::TrajectoryFinished { .. })
                if self.memory.holds_copy_of(chunk) =>
            {
                // A resend of a chunk already stored (its acknowledgement was lost):
                // acknowledged as a duplicate, stored once.
                self.stats.duplicates += 1;
                let _ = reply.send(Ok(InsertAck {
                    stored: 0,
                    size: self.memory.len(),
                }));
                return;
            }
            Err(e) => {
                let _ = reply.send(Err(e.into()));
                return;
            }
        };
        if let Some(store) = &mut self.store {
            if let Err(e) = store.append(chunk) {
                tracing::error!(error = %e, "cannot log a chunk; refusing inserts from now on");
                self.write_error = Some(e.to_string());
                let _ = reply.send(Err(RequestError::Unavailable(e.to_string())));
                return;
            }
        }
        let before = self.memory.len();
        let targets = self.targets.as_deref_mut().map(|t| t as &mut dyn Bootstrap);
        // Planned before the next read of the memory (`plan_stale`), not chunk by chunk.
        self.memory.store_deferred(chunk, next_step, targets);
        self.limiter.inserted(chunk.len(), before);
        let ack = InsertAck {
            stored: chunk.len(),
            size: self.memory.len(),
        };
        if self.store.is_some() {
            self.unsynced.push((reply, ack));
        } else {
            let _ = reply.send(Ok(ack));
        }
    }

    /// Makes the logged chunks durable and acknowledges them; takes a snapshot when one is
    /// due.
    fn commit(&mut self) {
        let Some(store) = &mut self.store else {
            return;
        };
        if self.write_error.is_none() {
            self.write_error = self.syncer.failed();
        }
        let out = store.write_out();
        let failed = match &out {
            Ok(_) => None,
            Err(e) => {
                tracing::error!(error = %e, "cannot write the log; refusing inserts from now on");
                self.write_error = Some(e.to_string());
                Some(e.to_string())
            }
        };
        match out {
            // The fsync, and the acknowledgements after it, on the syncer's thread: the
            // memory goes on serving meanwhile.
            Ok(Some((file, path))) => {
                self.syncer
                    .sync(file, path, std::mem::take(&mut self.unsynced))
            }
            _ => {
                for (reply, ack) in self.unsynced.drain(..) {
                    let _ = reply.send(match &failed {
                        None => Ok(ack),
                        Some(e) => Err(RequestError::Unavailable(e.clone())),
                    });
                }
            }
        }
        // Not in the middle of a re-plan: a snapshot holds one plan's bootstraps.
        if failed.is_none() && self.replanning.is_none() && store.snapshot_due() {
            self.memory.plan_stale();
            if let Err(e) = store.snapshot(&self.memory, self.last_targets.as_ref()) {
                // The data directory is failing: stop acknowledging until a restart.
                tracing::error!(error = %e, "snapshot failed; refusing inserts from now on (the log holds every chunk acknowledged so far)");
                self.write_error = Some(e.to_string());
            }
        }
        if self.write_error.is_some() && self.failure.borrow().is_none() {
            self.failure.send_replace(self.write_error.clone());
        }
    }

    /// Commits, writes the final snapshot and answers the shutdown request.
    fn finish(&mut self) {
        // A re-plan under way ends first, so that the final snapshot holds one plan.
        while self.replanning.is_some() {
            self.replan_piece();
        }
        self.commit();
        // Every acknowledgement waiting for its fsync goes out first.
        self.syncer.finish();
        self.memory.plan_stale();
        let result = match self.store.take() {
            Some(store) => store
                .close(&self.memory, self.last_targets.as_ref())
                .map_err(|e| e.to_string()),
            None => Ok(()),
        };
        if let Err(e) = &result {
            tracing::error!(error = %e, "final snapshot failed; the log still holds every chunk");
        }
        if let Some(reply) = self.stopping.take() {
            let _ = reply.send(result);
        }
    }

    /// The most transitions one `Recent` reply carries: what fits in three quarters of the
    /// largest message (64 MiB), so that a reply is never too large to send.
    fn recent_cap(&self) -> usize {
        (hec_proto::MAX_MESSAGE_BYTES / 4 * 3 / self.memory.config().batch_row_bytes()).max(1)
    }

    /// Takes up to `max` (and [`recent_cap`](Self::recent_cap)) fresh transitions for
    /// `reply`; the cursor moves only if the reply was delivered to the caller. Returns how
    /// many were delivered.
    fn take_recent(&mut self, max: usize, reply: oneshot::Sender<Batch>) -> Option<usize> {
        self.memory.plan_stale();
        let mut b = Batch::default();
        let before = self.cursor;
        let after = self
            .memory
            .recent(before, max.min(self.recent_cap()), &mut b);
        match reply.send(b) {
            Ok(()) => {
                self.cursor = after;
                Some((after - before) as usize)
            }
            // The caller went away: the transitions stay for the next call.
            Err(_) => None,
        }
    }

    /// Queues an insert the rate limiter holds back: checked first (a chunk that could never
    /// be stored is refused now, not after the wait), refused when the queue is full, and
    /// cleared of callers that have gone.
    fn queue_insert(&mut self, chunk: Box<Chunk>, reply: InsertReply) {
        // Shape and values only: the order checks depend on the inserts queued before it.
        if let Err(e) = crate::validate::check_shape(
            self.memory.config(),
            &chunk,
            self.memory.config().max_chunk,
        )
        .and_then(|_| crate::validate::check_steps(self.memory.config(), &chunk))
        {
            let _ = reply.send(Err(e.into()));
            return;
        }
        // A resend of a chunk already stored stores nothing: acknowledged as a duplicate at
        // once rather than after the learner catches up.
        if matches!(
            self.memory.check(&chunk),
            Err(MemoryError::OutOfOrder { .. } | MemoryError::TrajectoryFinished { .. })
        ) && self.memory.holds_copy_of(&chunk)
        {
            self.insert_and_reply(&chunk, reply);
            return;
        }
        let bytes = chunk_bytes(&chunk);
        if self.pending_inserts.len() >= MAX_WAITING_INSERTS
            || self.pending_insert_bytes + bytes > MAX_WAITING_INSERT_BYTES
        {
            let mut freed = 0;
            self.pending_inserts.retain(|(c, r)| {
                let keep = !r.is_closed();
                if !keep {
                    freed += chunk_bytes(c);
                }
                keep
            });
            self.pending_insert_bytes -= freed;
        }
        if self.pending_inserts.len() >= MAX_WAITING_INSERTS
            || self.pending_insert_bytes + bytes > MAX_WAITING_INSERT_BYTES
        {
            self.stats.inserts_refused_busy += 1;
            let _ = reply.send(Err(RequestError::Busy(format!(
                "{} inserts ({} MiB) already wait for the learner to sample (the rate limiter holds inserts while the learner is behind); retry later",
                self.pending_inserts.len(),
                self.pending_insert_bytes >> 20
            ))));
            return;
        }
        self.pending_insert_bytes += bytes;
        self.pending_inserts.push_back((chunk, reply));
    }

    fn fresh(&self) -> u64 {
        self.memory.inserted_total().saturating_sub(self.cursor)
    }

    /// Serves whatever the limiter now allows, until nothing moves.
    /// Starts the next waiting re-plan, unless one runs. A table that fits in one piece is
    /// re-planned at once.
    fn start_replan(&mut self) {
        while self.replanning.is_none() {
            let Some((params, reply)) = self.pending_targets.pop_front() else {
                return;
            };
            match (self.factory)(&params) {
                Err(e) => {
                    let _ = reply.send(Err(e));
                }
                Ok(boot) => {
                    // Every trajectory planned with the old targets before the new ones.
                    self.memory.plan_stale();
                    let len = self.memory.len();
                    let (todo, slice): (VecDeque<_>, Vec<_>) = match self.replan {
                        ReplanMode::Full => {
                            (VecDeque::from_iter(std::iter::once(0..len)), Vec::new())
                        }
                        ReplanMode::Rolling { slice } => {
                            let ranges = self.rolling_slice(slice.max(1));
                            (ranges.iter().cloned().collect(), ranges)
                        }
                    };
                    self.replanning = Some(ReplanJob {
                        params,
                        boot,
                        reply,
                        started: Instant::now(),
                        transitions: todo.iter().map(|r| r.len()).sum(),
                        todo,
                        slice,
                        seq: self.memory.inserted_total(),
                        seconds_bootstrap: 0.0,
                    });
                    self.replan_piece();
                }
            }
        }
    }

    /// The next `slice` stored slots from the rolling cursor, which goes round the stored
    /// slots (one range, or two where it wraps), and moves the cursor past them.
    fn rolling_slice(&mut self, slice: usize) -> Vec<std::ops::Range<usize>> {
        let len = self.memory.len();
        if len == 0 {
            return Vec::new();
        }
        let n = slice.min(len);
        let start = self.rolling_cursor % len;
        self.rolling_cursor = (start + n) % len;
        if start + n <= len {
            std::iter::once(start..start + n).collect()
        } else {
            vec![start..len, 0..start + n - len]
        }
    }

    /// Publishes (or clears) the stats [`MemoryHandle::stats`] answers with while the task is
    /// held by a piece of a re-plan.
    fn set_busy(&self, held: bool) {
        let snapshot = held.then(|| self.stats_now());
        *self.busy.lock().unwrap_or_else(|p| p.into_inner()) = snapshot;
    }

    /// Does one piece of the running re-plan; the last one finishes it.
    fn replan_piece(&mut self) {
        let Some(job) = self.replanning.as_ref() else {
            return;
        };
        if let Some(range) = job.todo.front().cloned() {
            // A piece holds the task for one evaluation of the nets: Stats answers meanwhile
            // with the stats as of its start.
            self.set_busy(true);
            let t = Instant::now();
            let batch = self.memory.config().replan_batch;
            let Some(job) = self.replanning.as_mut() else {
                return;
            };
            let piece = batch.min(range.len());
            let next = self
                .memory
                .rebootstrap(job.boot.as_mut(), range.start, piece)
                .min(range.end);
            if next >= range.end {
                job.todo.pop_front();
            } else if let Some(front) = job.todo.front_mut() {
                front.start = next;
            }
            job.seconds_bootstrap += t.elapsed().as_secs_f64();
            let more = !job.todo.is_empty();
            self.set_busy(false);
            if more {
                return;
            }
        }
        let Some(mut job) = self.replanning.take() else {
            return;
        };
        self.set_busy(true);
        let t = Instant::now();
        let arrived = self.memory.slots_since(job.seq);
        for range in &arrived {
            self.memory
                .rebootstrap_range(job.boot.as_mut(), range.clone());
        }
        job.seconds_bootstrap += t.elapsed().as_secs_f64();
        let walking = Instant::now();
        let trajectories = match self.replan {
            ReplanMode::Full => self.memory.walk_all(),
            ReplanMode::Rolling { .. } => {
                job.slice.extend(arrived.iter().cloned());
                self.memory.walk_touched(&job.slice)
            }
        };
        let transitions = job.transitions + arrived.iter().map(|r| r.len()).sum::<usize>();
        let stats = ReplanStats {
            transitions: match self.replan {
                ReplanMode::Full => self.memory.len(),
                ReplanMode::Rolling { .. } => transitions,
            },
            trajectories,
            version: job.boot.version(),
            seconds_bootstrap: job.seconds_bootstrap,
            seconds_walk: walking.elapsed().as_secs_f64(),
        };
        self.targets = Some(job.boot);
        self.last_targets = Some(*job.params);
        self.stats.replans += 1;
        self.stats.replan_version = stats.version;
        self.stats.replan_seconds = job.started.elapsed().as_secs_f64();
        self.stats.replan_seconds_total += stats.seconds_bootstrap + stats.seconds_walk;
        self.set_busy(false);
        let _ = job.reply.send(Ok(stats));
    }

    fn drain(&mut self) {
        loop {
            let mut progressed = false;
            while !self.pending_inserts.is_empty() && self.limiter.can_insert(self.memory.len()) {
                let (chunk, reply) = self.pending_inserts.pop_front().expect("non-empty");
                self.pending_insert_bytes -= chunk_bytes(&chunk);
                // A caller that gave up (cancelled, or its deadline passed) saw the insert
                // fail: it must not be stored afterwards.
                if !reply.is_closed() {
                    self.insert_and_reply(&chunk, reply);
                }
                progressed = true;
            }
            while self.building.is_none()
                && !self.pending_samples.is_empty()
                && self.limiter.can_sample(self.memory.len())
            {
                let (n, k, reply) = self.pending_samples.pop_front().expect("non-empty");
                progressed = true;
                if reply.is_closed() {
                    // The caller gave up: draw nothing for it.
                    continue;
                }
                self.limiter.sampled();
                self.stats.samples += 1;
                self.building = Some(SampleJob {
                    n,
                    batches: k,
                    done: 0,
                    out: Vec::with_capacity(k),
                    reply,
                });
                self.build_sample();
            }
            while !self.pending_recent.is_empty() && self.limiter.can_take_recent(self.fresh()) {
                let (max, reply) = self.pending_recent.pop_front().expect("non-empty");
                if reply.is_closed() {
                    // The caller gave up: take nothing for it.
                    continue;
                }
                if let Some(n) = self.take_recent(max, reply) {
                    self.limiter.consumed(n);
                    self.stats.samples += 1;
                }
                progressed = true;
            }
            if !progressed {
                break;
            }
        }
    }

    /// Draws the next piece of the sample being built (at most [`SAMPLE_PIECE_BYTES`] of
    /// rows) and sends it when complete; other commands are served between pieces.
    fn build_sample(&mut self) {
        let Some(job) = self.building.as_mut() else {
            return;
        };
        if job.reply.is_closed() {
            self.building = None;
            return;
        }
        self.memory.plan_stale();
        let piece = (SAMPLE_PIECE_BYTES / self.memory.config().batch_row_bytes()).max(1);
        let mut budget = piece;
        while budget > 0 && job.done < job.batches {
            if job.out.len() == job.done {
                let mut b = Batch::default();
                self.memory.begin_sample(job.n, &mut b);
                job.out.push(b);
            }
            let b = job.out.last_mut().expect("begun");
            let take = (job.n - b.len()).min(budget);
            if self.memory.sample_more(take, &mut self.rng, b).is_err() {
                b.clear();
                job.done += 1;
                continue;
            }
            budget -= take;
            if b.len() == job.n {
                job.done += 1;
            }
        }
        if job.done == job.batches {
            let job = self.building.take().expect("building");
            let _ = job.reply.send(job.out);
        }
    }

    /// The stats now.
    fn stats_now(&self) -> MemoryStats {
        let mut s = self.stats.clone();
        s.size = self.memory.len();
        s.capacity = self.memory.capacity();
        s.trajectories = self.memory.num_trajectories();
        s.inserted = self.memory.inserted_total();
        s.option_usage = self.memory.option_usage();
        s.acting_version = self.memory.newest_acting_version();
        s.uptime_seconds = self.started.elapsed().as_secs_f64();
        s.waiting_inserts = self.pending_inserts.len();
        if let Some(store) = &self.store {
            s.log_generation = store.generation();
            s.snapshots = store.snapshots();
        }
        s.write_failed = self.write_error.is_some();
        s
    }

    fn handle(&mut self, cmd: Command) {
        match cmd {
            Command::Insert { chunk, reply } => {
                if self.pending_inserts.is_empty() && self.limiter.can_insert(self.memory.len()) {
                    self.insert_and_reply(&chunk, reply);
                } else {
                    self.queue_insert(chunk, reply);
                }
            }
            Command::Sample { n, batches, reply } => {
                self.pending_samples.push_back((n, batches, reply))
            }
            Command::Recent {
                max,
                peek: true,
                reply,
            } => {
                self.take_recent(max, reply);
            }
            Command::Recent { max, reply, .. } => self.pending_recent.push_back((max, reply)),
            Command::SetTargets { params, reply } => {
                self.pending_targets.push_back((params, reply));
                self.start_replan();
            }
            Command::Stats { reply } => {
                let _ = reply.send(self.stats_now());
            }
            Command::Query(f) => {
                self.memory.plan_stale();
                f(&self.memory)
            }
            Command::Shutdown { reply } => {
                self.stopping = Some(reply);
                return;
            }
        }
        self.drain();
    }
}

/// Starts the memory service on the current tokio runtime, without persistence.
pub fn spawn(
    cfg: ServiceConfig,
    factory: BootstrapFactory,
) -> Result<(MemoryHandle, tokio::task::JoinHandle<()>), MemoryError> {
    let memory = EpisodicMemory::new(cfg.memory.clone())?;
    Ok(start(
        cfg,
        factory,
        memory,
        None,
        None,
        MemoryStats::default(),
        crate::actor_ids::ActorIds::ephemeral(1),
    ))
}

/// Starts the memory service with its table kept in `persist.dir`: what the directory holds
/// is recovered first (see [`persist`](crate::persist)), and every acknowledgement from then
/// on is durable as `persist.durability` says.
pub fn spawn_persistent(
    cfg: ServiceConfig,
    factory: BootstrapFactory,
    persist: PersistConfig,
) -> Result<(MemoryHandle, tokio::task::JoinHandle<()>, RecoveryReport), SpawnError> {
    cfg.memory.validate()?;
    let dir = persist.dir.clone();
    let recovered = Store::open(persist, &cfg.memory, &*factory)?;
    // Past every actor id of the recovered trajectories (and the durable mark).
    let min_next = recovered
        .memory
        .max_trajectory_id()
        .map_or(1, |t| ((t >> 40) as u32).saturating_add(1));
    let ids = crate::actor_ids::ActorIds::open(&dir, min_next)?;
    let stats = MemoryStats {
        recovery_lost_bytes: recovered.report.lost_bytes,
        recovery_unapplied_chunks: recovered.report.unapplied_chunks,
        ..MemoryStats::default()
    };
    let (handle, task) = start(
        cfg,
        factory,
        recovered.memory,
        Some(recovered.store),
        recovered.targets,
        stats,
        ids,
    );
    Ok((handle, task, recovered.report))
}

fn start(
    cfg: ServiceConfig,
    factory: BootstrapFactory,
    memory: EpisodicMemory,
    store: Option<Store>,
    targets: Option<(ParamSet, Box<dyn Bootstrap>)>,
    stats: MemoryStats,
    ids: crate::actor_ids::ActorIds,
) -> (MemoryHandle, tokio::task::JoinHandle<()>) {
    let (failure_tx, write_failure) = tokio::sync::watch::channel(None);
    let (tx, mut rx) = mpsc::channel(cfg.queue.max(1));
    let persistent = store.is_some();
    let mut limiter = RateLimiter::new(cfg.ratio, cfg.min_size, cfg.slack);
    // A recovered memory past `min_size` owes no samples for what it already holds.
    limiter.restored(memory.len());
    let cursor = memory.inserted_total();
    let (last_targets, targets) = match targets {
        Some((p, b)) => (Some(p), Some(b)),
        None => (None, None),
    };
    let mut service = Service {
        started: Instant::now(),
        replan: cfg.replan,
        rolling_cursor: 0,
        memory,
        limiter,
        factory,
        targets,
        rng: ChaCha8Rng::seed_from_u64(cfg.seed),
        // A recovered memory's transitions were taken before the restart (or never will be):
        // on-policy learners go on with what arrives from now on.
        cursor,
        stats,
        pending_inserts: VecDeque::new(),
        pending_insert_bytes: 0,
        pending_samples: VecDeque::new(),
        building: None,
        replanning: None,
        pending_targets: VecDeque::new(),
        pending_recent: VecDeque::new(),
        store,
        last_targets,
        unsynced: Vec::new(),
        write_error: None,
        stopping: None,
        busy: Arc::default(),
        syncer: Syncer::new(persistent),
        failure: failure_tx,
    };
    let busy = service.busy.clone();
    // Every command that is already queued is served before one commit (group commit):
    // one fsync covers all the chunks that arrived together.
    const GROUP: usize = 1024;
    let task = tokio::spawn(async move {
        let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            let cmd = if service.building.is_some() || service.replanning.is_some() {
                // A sample is being drawn or a re-plan runs: let the other tasks run, serve
                // what arrived, and do the next piece (of the sample first).
                tokio::task::yield_now().await;
                match rx.try_recv() {
                    Ok(c) => Some(c),
                    Err(mpsc::error::TryRecvError::Empty) => {
                        if service.building.is_some() {
                            service.build_sample();
                        } else {
                            service.replan_piece();
                            service.start_replan();
                        }
                        if service.building.is_none() {
                            service.drain();
                        }
                        service.commit();
                        continue;
                    }
                    Err(mpsc::error::TryRecvError::Disconnected) => None,
                }
            } else {
                tokio::select! {
                    c = rx.recv() => c,
                    _ = tick.tick() => {
                        service.commit();
                        continue;
                    }
                }
            };
            let Some(cmd) = cmd else { break };
            service.handle(cmd);
            while service.stopping.is_none() && service.unsynced.len() < GROUP {
                match rx.try_recv() {
                    Ok(cmd) => service.handle(cmd),
                    Err(_) => break,
                }
            }
            service.commit();
            if service.stopping.is_some() {
                break;
            }
        }
        service.finish();
    });
    (
        MemoryHandle {
            tx,
            busy,
            ids: Arc::new(ids),
            write_failure,
        },
        task,
    )
}
