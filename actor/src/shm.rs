//! The actor's same-host side: a [`TrajectorySink`] that pushes chunks to the memory server
//! over iceoryx2 shared memory, and a parameter subscription over shared memory.
//!
//! iceoryx2 ports live on the thread that made them, so each sink owns a sender thread: `push`
//! hands the chunk over through a bounded buffer (the oldest chunk is dropped, and counted,
//! when the buffer is full while the memory server is away) and returns at once while the
//! buffer has room and fewer than `max_ahead` steps wait for the server's answer, so acting
//! waits neither on the transport nor, beyond that bound, outruns the memory's rate limiter
//! (which holds its answers while the learner is behind) as a gRPC actor, waiting for each
//! answer, never does. The sender keeps up to
//! [`MAX_IN_FLIGHT`](hec_proto::shm::MAX_IN_FLIGHT) chunks in flight, re-sends (in order) the
//! ones a vanished server never answered, and retries with backoff while no server is there.

use crate::{ActorError, LatestParams, TrajectorySink};
use hec_core::agent::ParamSet;
use hec_core::trajectory::Chunk;
use hec_proto::shm::{ChunkClient, Names, OpenError, Outcome, ParamSubscriber, MAX_IN_FLIGHT};
use hec_proto::v1 as pb;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use tonic::Code;

#[derive(Default)]
struct State {
    queue: VecDeque<pb::Chunk>,
    /// A chunk this actor built wrongly (the server said INVALID_ARGUMENT): the next push
    /// fails with it, as over gRPC.
    error: Option<String>,
    closed: bool,
}

struct Shared {
    state: Mutex<State>,
    wake: Condvar,
}

/// Pushes chunks to a memory server over shared memory.
pub struct ShmSink {
    shared: Arc<Shared>,
    max_buffered: usize,
    /// Most steps pushed and not yet answered (acknowledged, refused or dropped) before a
    /// push waits.
    max_ahead: u64,
    /// Steps pushed so far.
    pushed_steps: u64,
    /// Steps answered or dropped so far.
    settled_steps: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Chunks dropped because the buffer was full while the server was away.
    pub dropped: Arc<AtomicU64>,
    /// Chunks acknowledged.
    pub acked: Arc<AtomicU64>,
    /// Steps of the chunks acknowledged.
    pub acked_steps: Arc<AtomicU64>,
    /// Chunks the server refused as out of order (the rest of an episode a restarted server
    /// never saw the start of); dropped, never retried.
    pub rejected: Arc<AtomicU64>,
}

impl ShmSink {
    /// A sink into the memory server of `namespace`, for chunks of at most `max_chunk_bytes`
    /// encoded, buffering at most `max_buffered` chunks.
    pub fn new(
        namespace: &str,
        max_chunk_bytes: usize,
        max_buffered: usize,
    ) -> Result<Self, ActorError> {
        let names = Names::new(namespace).map_err(|e| ActorError::Push(e.into()))?;
        let shared = Arc::new(Shared {
            state: Mutex::new(State::default()),
            wake: Condvar::new(),
        });
        let (acked, acked_steps, dropped, rejected) = (
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU64::new(0)),
        );
        let settled_steps = Arc::new(AtomicU64::new(0));
        let thread = {
            let sender = Sender {
                names,
                max_chunk_bytes,
                shared: shared.clone(),
                acked: acked.clone(),
                acked_steps: acked_steps.clone(),
                settled_steps: settled_steps.clone(),
                rejected: rejected.clone(),
            };
            std::thread::Builder::new()
                .name("hec-shm-sender".into())
                .spawn(move || sender.run())
                .map_err(|e| ActorError::Push(format!("spawning the shm sender: {e}").into()))?
        };
        Ok(Self {
            shared,
            max_buffered: max_buffered.max(1),
            max_ahead: u64::MAX,
            pushed_steps: 0,
            settled_steps,
            thread: Some(thread),
            dropped,
            acked,
            acked_steps,
            rejected,
        })
    }

    /// Waits in `push` while more than `steps` steps wait for the server's answer (at least
    /// one chunk is always let through): the memory's rate-limiter slack, so that an actor
    /// acts no further ahead of the learner over shared memory than over gRPC.
    pub fn with_max_ahead(mut self, steps: usize) -> Self {
        self.max_ahead = steps as u64;
        self
    }

    /// Steps pushed and not yet answered or dropped.
    fn unsettled(&self) -> u64 {
        self.pushed_steps
            .saturating_sub(self.settled_steps.load(Ordering::Relaxed))
    }

    /// The shared state, or the sender's failure (taken: reported once).
    fn state(&self) -> Result<std::sync::MutexGuard<'_, State>, ActorError> {
        let mut s = self
            .shared
            .state
            .lock()
            .map_err(|_| ActorError::Push("the shm sender panicked".into()))?;
        match s.error.take() {
            Some(e) => Err(ActorError::Push(e.into())),
            None => Ok(s),
        }
    }
}

impl TrajectorySink for ShmSink {
    async fn push(&mut self, chunk: Chunk) -> Result<(), ActorError> {
        let steps = chunk.len() as u64;
        {
            let mut s = self.state()?;
            if s.queue.len() >= self.max_buffered {
                if let Some(old) = s.queue.pop_front() {
                    self.settled_steps
                        .fetch_add(old.options.len() as u64, Ordering::Relaxed);
                }
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
            s.queue.push_back(chunk.into());
        }
        self.pushed_steps += steps;
        self.shared.wake.notify_one();
        // Acting goes on while the buffer has room; only a full buffer waits for the server,
        // or for the sender's failure (which may come while the buffer is full: a sender
        // that found no free slot after the memory appeared).
        let mut backoff = Duration::from_millis(1);
        loop {
            let room = self.state()?.queue.len() < self.max_buffered;
            // The newest chunk's own steps never count against the bound: one chunk longer
            // than it still goes.
            if room && self.unsettled() <= self.max_ahead.saturating_add(steps) {
                return Ok(());
            }
            tokio::time::sleep(backoff).await;
            backoff = (backoff * 2).min(Duration::from_millis(200));
        }
    }
}

impl Drop for ShmSink {
    /// Gives the sender up to two seconds to deliver what is buffered, then stops it.
    fn drop(&mut self) {
        if let Ok(mut s) = self.shared.state.lock() {
            s.closed = true;
        }
        self.shared.wake.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Sender {
    names: Names,
    max_chunk_bytes: usize,
    shared: Arc<Shared>,
    acked: Arc<AtomicU64>,
    acked_steps: Arc<AtomicU64>,
    settled_steps: Arc<AtomicU64>,
    rejected: Arc<AtomicU64>,
}

impl Sender {
    fn run(self) {
        let mut client: Option<ChunkClient<pb::Chunk>> = None;
        let mut backoff = Duration::from_millis(20);
        let mut closed_at: Option<Instant> = None;
        let mut idle = Duration::from_micros(50);
        loop {
            let closed = self.shared.state.lock().map(|s| s.closed).unwrap_or(true);
            if closed {
                let since = *closed_at.get_or_insert_with(Instant::now);
                let idle = self
                    .shared
                    .state
                    .lock()
                    .map(|s| s.queue.is_empty())
                    .unwrap_or(true)
                    && client.as_ref().is_none_or(|c| c.in_flight() == 0);
                if idle || since.elapsed() > Duration::from_secs(2) {
                    return;
                }
            }
            if client.is_none() {
                match ChunkClient::open(&self.names, self.max_chunk_bytes) {
                    Ok(c) => client = Some(c),
                    // No slot for this sender: waiting does not help; the actor stops with it.
                    Err(OpenError::Full(message)) => {
                        tracing::error!(%message, "no shared-memory slot for this environment loop");
                        if let Ok(mut s) = self.shared.state.lock() {
                            s.error = Some(message);
                        }
                        return;
                    }
                    Err(e) => {
                        tracing::debug!(error = %e, "shm client unavailable");
                        std::thread::sleep(backoff);
                        backoff = (backoff * 2).min(Duration::from_secs(2));
                        continue;
                    }
                }
            }
            let Some(c) = client.as_mut() else { continue };
            let mut progressed = false;
            let mut no_server = false;
            // Send while there is room in flight.
            while c.in_flight() < MAX_IN_FLIGHT {
                let Some(chunk) = self
                    .shared
                    .state
                    .lock()
                    .ok()
                    .and_then(|mut s| s.queue.pop_front())
                else {
                    break;
                };
                match c.send(&chunk, chunk.clone()) {
                    Ok(true) => progressed = true,
                    Ok(false) => {
                        tracing::debug!("no memory server on shared memory yet");
                        if let Ok(mut s) = self.shared.state.lock() {
                            s.queue.push_front(chunk);
                        }
                        no_server = true;
                        break;
                    }
                    Err(e) => {
                        self.fail(e.to_string());
                        progressed = true;
                    }
                }
            }
            match c.poll() {
                Ok(outcomes) => {
                    let mut lost = Vec::new();
                    for o in outcomes {
                        progressed = true;
                        match o {
                            Outcome::Replied(chunk, r) if r.code == 0 => {
                                let steps = chunk.options.len() as u64;
                                self.acked.fetch_add(1, Ordering::Relaxed);
                                self.acked_steps.fetch_add(steps, Ordering::Relaxed);
                                self.settled_steps.fetch_add(steps, Ordering::Relaxed);
                            }
                            Outcome::Replied(chunk, r)
                                if r.code == Code::FailedPrecondition as i32 =>
                            {
                                self.settled_steps
                                    .fetch_add(chunk.options.len() as u64, Ordering::Relaxed);
                                self.rejected.fetch_add(1, Ordering::Relaxed);
                                tracing::warn!(status = %r.message, "memory refused a chunk; dropped");
                            }
                            Outcome::Replied(chunk, r) if r.code == Code::Unavailable as i32 => {
                                lost.push(chunk);
                            }
                            Outcome::Replied(_, r) => self.fail(r.message),
                            Outcome::Lost(chunk) => {
                                tracing::debug!(
                                    trajectory = chunk.trajectory,
                                    first_step = chunk.first_step,
                                    "shm request unanswered; sending again"
                                );
                                lost.push(chunk)
                            }
                        }
                    }
                    if !lost.is_empty() {
                        // Unanswered: send again, in their order, before anything newer.
                        if let Ok(mut s) = self.shared.state.lock() {
                            for chunk in lost.into_iter().rev() {
                                s.queue.push_front(chunk);
                            }
                        }
                        no_server = true;
                    }
                }
                Err(e) => {
                    tracing::debug!(error = %e, "shm poll failed; reconnecting");
                    client = None;
                    no_server = true;
                }
            }
            if no_server {
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(2));
                continue;
            }
            backoff = Duration::from_millis(20);
            if progressed {
                idle = Duration::from_micros(50);
            } else {
                // Answers the server holds back (its rate limiter waits for the learner) are
                // waited for with a growing pause, 50 µs to 5 ms, not a spin.
                let in_flight = client.as_ref().map_or(0, |c| c.in_flight());
                let wait = if in_flight > 0 {
                    let w = idle;
                    idle = (idle * 2).min(Duration::from_millis(5));
                    w
                } else {
                    Duration::from_millis(50)
                };
                if let Ok(s) = self.shared.state.lock() {
                    // Nothing to send, or no room in flight for what is queued.
                    if (s.queue.is_empty() || in_flight >= MAX_IN_FLIGHT) && !s.closed {
                        let _ = self.shared.wake.wait_timeout(s, wait);
                    }
                }
            }
        }
    }

    fn fail(&self, message: String) {
        tracing::error!(%message, "memory refused a chunk as invalid");
        if let Ok(mut s) = self.shared.state.lock() {
            s.error = Some(message);
        }
    }
}

/// Subscribes to the learner's parameter snapshots over shared memory in `namespace`, on a
/// thread of its own that reconnects while no learner publishes.
pub fn subscribe(namespace: &str) -> Result<LatestParams, ActorError> {
    let names = Names::new(namespace).map_err(|e| ActorError::Params(e.into()))?;
    let (tx, rx) = watch::channel(Arc::new(ParamSet::default()));
    std::thread::Builder::new()
        .name("hec-shm-params".into())
        .spawn(move || {
            let mut sub: Option<ParamSubscriber> = None;
            while !tx.is_closed() {
                if sub.is_none() {
                    sub = match ParamSubscriber::open(&names) {
                        Ok(s) => Some(s),
                        Err(OpenError::Full(message)) => {
                            // The actor acts on its first parameters for ever: say so loudly,
                            // again every minute.
                            tracing::error!(%message, "no shared-memory slot for parameters; this environment loop gets no new parameters");
                            std::thread::sleep(Duration::from_secs(60));
                            None
                        }
                        Err(e) => {
                            tracing::debug!(error = %e, "shm parameters unavailable");
                            None
                        }
                    };
                }
                if let Some(s) = &sub {
                    match s.latest() {
                        Ok(Some(p)) => match ParamSet::try_from(p) {
                            Ok(p) => {
                                if tx.send(Arc::new(p)).is_err() {
                                    return;
                                }
                            }
                            Err(e) => tracing::warn!(error = %e, "malformed parameters; skipped"),
                        },
                        Ok(None) => {}
                        Err(e) => {
                            tracing::warn!(error = %e, "bad parameter sample; resubscribing");
                            sub = None;
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        })
        .map_err(|e| ActorError::Params(format!("spawning the shm subscriber: {e}").into()))?;
    Ok(LatestParams::new(rx))
}
