//! The memory as a service: one task owns the [`EpisodicMemory`] and the [`RateLimiter`] and
//! serves commands from a bounded channel. The embedded mode talks to it through
//! [`MemoryHandle`]; the gRPC and shared-memory front ends feed the same commands, so every
//! transport shares one ingest, sampling and re-planning path.

use crate::limiter::RateLimiter;
use crate::{EpisodicMemory, MemoryConfig, MemoryError, ReplanStats};
use hec_core::agent::ParamSet;
use hec_core::trajectory::{Batch, Bootstrap, Chunk};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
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
    /// Seconds the last re-plan took.
    pub replan_seconds: f64,
    /// Stored transitions per option.
    pub option_usage: Vec<u64>,
    /// Seconds since the service started.
    pub uptime_seconds: f64,
}

/// What an insert returns once stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InsertAck {
    /// Transitions stored.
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
}

/// Where an insert's acknowledgement goes.
type InsertReply = oneshot::Sender<Result<InsertAck, MemoryError>>;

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
}

/// A cloneable handle on the memory service.
#[derive(Clone, Debug)]
pub struct MemoryHandle {
    tx: mpsc::Sender<Command>,
}

impl MemoryHandle {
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
        Ok(self
            .call(|reply| Command::Insert {
                chunk: Box::new(chunk),
                reply,
            })
            .await??)
    }

    /// Stores chunks in order, queueing them all before waiting for the first acknowledgement
    /// (one round trip to the service for the lot), and hands each result to
    /// `on_result(index, result)` as soon as it is in, in order.
    pub async fn insert_all_with(
        &self,
        chunks: Vec<Chunk>,
        mut on_result: impl FnMut(usize, Result<InsertAck, RequestError>),
    ) {
        let mut pending = Vec::with_capacity(chunks.len());
        for chunk in chunks {
            let (reply, rx) = oneshot::channel();
            let sent = self.tx.send(Command::Insert {
                chunk: Box::new(chunk),
                reply,
            });
            pending.push(sent.await.ok().map(|_| rx));
        }
        for (i, rx) in pending.into_iter().enumerate() {
            on_result(
                i,
                match rx {
                    Some(rx) => match rx.await {
                        Ok(r) => r.map_err(RequestError::from),
                        Err(_) => Err(Stopped.into()),
                    },
                    None => Err(Stopped.into()),
                },
            );
        }
    }

    /// `batches` uniform batches of `n` transitions (waits for the rate limiter).
    pub async fn sample(&self, n: usize, batches: usize) -> Result<Vec<Batch>, Stopped> {
        self.call(|reply| Command::Sample { n, batches, reply })
            .await
    }

    /// Up to `max` transitions inserted since the last call, in order (waits for one).
    pub async fn recent(&self, max: usize) -> Result<Batch, Stopped> {
        self.call(|reply| Command::Recent { max, reply }).await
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
        self.call(|reply| Command::Stats { reply }).await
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
    memory: EpisodicMemory,
    limiter: RateLimiter,
    factory: BootstrapFactory,
    targets: Option<Box<dyn Bootstrap>>,
    rng: ChaCha8Rng,
    cursor: u64,
    stats: MemoryStats,
    pending_inserts: VecDeque<(Box<Chunk>, InsertReply)>,
    pending_samples: VecDeque<(usize, usize, oneshot::Sender<Vec<Batch>>)>,
    pending_recent: Option<(usize, oneshot::Sender<Batch>)>,
}

impl Service {
    fn try_insert(&mut self, chunk: &Chunk) -> Result<InsertAck, MemoryError> {
        let before = self.memory.len();
        let targets = self.targets.as_deref_mut().map(|t| t as &mut dyn Bootstrap);
        self.memory.insert(chunk, targets)?;
        self.limiter.inserted(chunk.len(), before);
        Ok(InsertAck {
            stored: chunk.len(),
            size: self.memory.len(),
        })
    }

    fn fresh(&self) -> u64 {
        self.memory.inserted_total().saturating_sub(self.cursor)
    }

    /// Serves whatever the limiter now allows, until nothing moves.
    fn drain(&mut self) {
        loop {
            let mut progressed = false;
            while !self.pending_inserts.is_empty() && self.limiter.can_insert(self.memory.len()) {
                let (chunk, reply) = self.pending_inserts.pop_front().expect("non-empty");
                let _ = reply.send(self.try_insert(&chunk));
                progressed = true;
            }
            while !self.pending_samples.is_empty() && self.limiter.can_sample(self.memory.len()) {
                let (n, k, reply) = self.pending_samples.pop_front().expect("non-empty");
                let mut out = Vec::with_capacity(k);
                for _ in 0..k {
                    let mut b = Batch::default();
                    if self.memory.sample(n, &mut self.rng, &mut b).is_err() {
                        b.clear();
                    }
                    out.push(b);
                }
                self.limiter.sampled();
                self.stats.samples += 1;
                let _ = reply.send(out);
                progressed = true;
            }
            if self.pending_recent.is_some() && self.limiter.can_take_recent(self.fresh()) {
                let (max, reply) = self.pending_recent.take().expect("some");
                let mut b = Batch::default();
                let before = self.cursor;
                self.cursor = self.memory.recent(self.cursor, max, &mut b);
                self.limiter.consumed((self.cursor - before) as usize);
                self.stats.samples += 1;
                let _ = reply.send(b);
                progressed = true;
            }
            if !progressed {
                break;
            }
        }
    }

    fn handle(&mut self, cmd: Command) {
        match cmd {
            Command::Insert { chunk, reply } => {
                if self.pending_inserts.is_empty() && self.limiter.can_insert(self.memory.len()) {
                    let _ = reply.send(self.try_insert(&chunk));
                } else {
                    self.pending_inserts.push_back((chunk, reply));
                }
            }
            Command::Sample { n, batches, reply } => {
                self.pending_samples.push_back((n, batches, reply))
            }
            Command::Recent { max, reply } => self.pending_recent = Some((max, reply)),
            Command::SetTargets { params, reply } => {
                let started = Instant::now();
                let result = (self.factory)(&params).map(|mut boot| {
                    let stats = self.memory.replan(boot.as_mut());
                    self.targets = Some(boot);
                    stats
                });
                if result.is_ok() {
                    self.stats.replans += 1;
                    self.stats.replan_version = params.version;
                    self.stats.replan_seconds = started.elapsed().as_secs_f64();
                }
                let _ = reply.send(result);
            }
            Command::Stats { reply } => {
                let mut s = self.stats.clone();
                s.size = self.memory.len();
                s.capacity = self.memory.capacity();
                s.trajectories = self.memory.num_trajectories();
                s.inserted = self.memory.inserted_total();
                s.option_usage = self.memory.option_usage();
                s.uptime_seconds = self.started.elapsed().as_secs_f64();
                let _ = reply.send(s);
            }
            Command::Query(f) => f(&self.memory),
        }
        self.drain();
    }
}

/// Starts the memory service on the current tokio runtime.
pub fn spawn(
    cfg: ServiceConfig,
    factory: BootstrapFactory,
) -> Result<(MemoryHandle, tokio::task::JoinHandle<()>), MemoryError> {
    let memory = EpisodicMemory::new(cfg.memory.clone())?;
    let (tx, mut rx) = mpsc::channel(cfg.queue.max(1));
    let mut service = Service {
        started: Instant::now(),
        memory,
        limiter: RateLimiter::new(cfg.ratio, cfg.min_size, cfg.slack),
        factory,
        targets: None,
        rng: ChaCha8Rng::seed_from_u64(cfg.seed),
        cursor: 0,
        stats: MemoryStats::default(),
        pending_inserts: VecDeque::new(),
        pending_samples: VecDeque::new(),
        pending_recent: None,
    };
    let task = tokio::spawn(async move {
        while let Some(cmd) = rx.recv().await {
            service.handle(cmd);
        }
    });
    Ok((MemoryHandle { tx }, task))
}
