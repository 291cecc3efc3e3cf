//! The actor's network side: a [`TrajectorySink`] that pushes chunks to the memory server
//! over gRPC, reconnecting with backoff and buffering a bounded number of chunks (dropped
//! ones are counted), and a [`ParamSource`](crate::ParamSource) fed by a `hec.v1.Params` subscription in the
//! background, so acting never waits on the network.

use crate::{ActorError, LatestParams, TrajectorySink};
use hec_core::agent::ParamSet;
use hec_core::trajectory::Chunk;
use hec_proto::security::{AuthChannel, ClientSecurity};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::params_client::ParamsClient;
use hec_proto::v1::{self as pb};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tonic::Code;

pub use hec_proto::MAX_MESSAGE_BYTES;

/// Pushes chunks to a memory server.
pub struct GrpcSink {
    addr: String,
    security: ClientSecurity,
    client: Option<MemoryClient<AuthChannel>>,
    buffer: VecDeque<pb::Chunk>,
    max_buffered: usize,
    /// Chunks dropped because the buffer was full while the server was away.
    pub dropped: Arc<AtomicU64>,
    /// Chunks acknowledged.
    pub acked: Arc<AtomicU64>,
    /// Steps of the chunks acknowledged.
    pub acked_steps: Arc<AtomicU64>,
    /// Chunks the server refused (for example the rest of an episode a restarted server no
    /// longer knows); they are dropped, never retried.
    pub rejected: Arc<AtomicU64>,
    /// When this sink last said that it waits for the memory server (None: connected, or
    /// never tried).
    said_waiting: Option<std::time::Instant>,
}

/// How often a sink that cannot reach the memory server says so.
const WAITING_EVERY: Duration = Duration::from_secs(15);

impl GrpcSink {
    /// A sink for the memory server at `addr`, buffering at most `max_buffered` chunks.
    pub fn new(addr: String, max_buffered: usize) -> Self {
        Self {
            addr,
            security: ClientSecurity::default(),
            client: None,
            buffer: VecDeque::new(),
            max_buffered: max_buffered.max(1),
            dropped: Arc::new(AtomicU64::new(0)),
            acked: Arc::new(AtomicU64::new(0)),
            acked_steps: Arc::new(AtomicU64::new(0)),
            rejected: Arc::new(AtomicU64::new(0)),
            said_waiting: None,
        }
    }

    /// Presents `security`'s token, over TLS if it says so.
    pub fn with_security(mut self, security: ClientSecurity) -> Self {
        self.security = security;
        self
    }

    async fn client(&mut self) -> Option<&mut MemoryClient<AuthChannel>> {
        if self.client.is_none() {
            match self.security.connect(&self.addr).await {
                Ok(c) => {
                    if self.said_waiting.take().is_some() {
                        tracing::info!(addr = %self.addr, "reached the memory server");
                    }
                    self.client = Some(
                        MemoryClient::new(c)
                            .max_decoding_message_size(MAX_MESSAGE_BYTES)
                            .max_encoding_message_size(MAX_MESSAGE_BYTES),
                    )
                }
                Err(e) => {
                    // Said at once and then every WAITING_EVERY, not at every retry.
                    if self
                        .said_waiting
                        .is_none_or(|at| at.elapsed() >= WAITING_EVERY)
                    {
                        tracing::warn!(
                            addr = %self.addr,
                            error = %e,
                            buffered = self.buffer.len(),
                            max_buffered = self.max_buffered,
                            "waiting for the memory server (is `hec memory-server` running there?); chunks are buffered meanwhile, the oldest dropped when full"
                        );
                        self.said_waiting = Some(std::time::Instant::now());
                    } else {
                        tracing::debug!(error = %e, addr = %self.addr, "memory server unreachable");
                    }
                }
            }
        }
        self.client.as_mut()
    }

    /// Sends what is buffered, oldest first; stops at the first transport failure.
    async fn flush(&mut self) -> Result<(), ActorError> {
        while let Some(chunk) = self.buffer.front().cloned() {
            let Some(client) = self.client().await else {
                return Ok(());
            };
            // The memory holds inserts while the learner is behind (its rate limiter): say so
            // once a wait gets long, instead of blocking silently.
            let steps = chunk.options.len() as u64;
            let result = {
                let insert = client.insert(chunk);
                tokio::pin!(insert);
                tokio::select! {
                    r = &mut insert => r,
                    _ = tokio::time::sleep(Duration::from_secs(5)) => {
                        tracing::info!("waiting for the learner: the memory holds inserts back until it samples");
                        insert.await
                    }
                }
            };
            match result {
                Ok(_) => {
                    self.buffer.pop_front();
                    self.acked.fetch_add(1, Ordering::Relaxed);
                    self.acked_steps.fetch_add(steps, Ordering::Relaxed);
                }
                Err(s) if matches!(s.code(), Code::Unauthenticated | Code::PermissionDenied) => {
                    // Retrying with the same token cannot help: stop and say so.
                    return Err(ActorError::Push(
                        format!(
                            "the memory server refused this actor's token: {}",
                            s.message()
                        )
                        .into(),
                    ));
                }
                Err(s) if s.code() == Code::InvalidArgument => {
                    // A chunk this actor built wrongly: a bug, not a transient fault.
                    self.buffer.pop_front();
                    return Err(ActorError::Push(s.message().into()));
                }
                Err(s) if s.code() == Code::FailedPrecondition => {
                    // Out of order for the server: after a server restart, the rest of an
                    // episode it never saw the start of. Drop it; the next episode is new.
                    self.buffer.pop_front();
                    self.rejected.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(status = %s.message(), "memory refused a chunk; dropped");
                }
                Err(s) if s.code() == Code::DeadlineExceeded => {
                    // The memory held the insert past its deadline (the learner is behind) and
                    // did not store it: keep the chunk and the connection, and send it again.
                    tracing::info!(status = %s.message(), "waiting for the learner: an insert waited past the memory's deadline");
                    return Ok(());
                }
                Err(s) if s.code() == Code::ResourceExhausted => {
                    // Too many inserts already wait for the learner: keep the chunk and the
                    // connection, and try again with the next push.
                    tracing::info!(status = %s.message(), "waiting for the learner: the memory is full of waiting inserts");
                    tokio::time::sleep(Duration::from_millis(200)).await;
                    return Ok(());
                }
                Err(s) => {
                    tracing::debug!(status = %s, "push failed; will retry");
                    self.client = None;
                    return Ok(());
                }
            }
        }
        Ok(())
    }
}

impl TrajectorySink for GrpcSink {
    async fn push(&mut self, chunk: Chunk) -> Result<(), ActorError> {
        if self.buffer.len() >= self.max_buffered {
            self.buffer.pop_front();
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.buffer.push_back(chunk.into());
        let mut backoff = Duration::from_millis(50);
        loop {
            self.flush().await?;
            // Acting goes on while the buffer has room; only a full buffer waits for the server.
            if self.buffer.len() < self.max_buffered {
                return Ok(());
            }
            tokio::time::sleep(backoff).await;
            backoff = (backoff * 2).min(Duration::from_secs(2));
        }
    }
}

/// A background subscription to the learner's parameters over gRPC.
pub struct GrpcParams;

impl GrpcParams {
    /// Subscribes to the learner's `hec.v1.Params` at `addr` in the background, resubscribing
    /// with backoff whenever the learner goes away.
    pub fn spawn(addr: String) -> LatestParams {
        Self::spawn_with(addr, ClientSecurity::default())
    }

    /// [`spawn`](Self::spawn) presenting `security`'s token, over TLS if it says so.
    pub fn spawn_with(addr: String, security: ClientSecurity) -> LatestParams {
        let (tx, rx) = watch::channel(Arc::new(ParamSet::default()));
        tokio::spawn(async move {
            let mut backoff = Duration::from_millis(50);
            loop {
                if tx.is_closed() {
                    return;
                }
                if let Ok(c) = security.connect(&addr).await {
                    let mut c = ParamsClient::new(c).max_decoding_message_size(MAX_MESSAGE_BYTES);
                    if let Ok(resp) = c
                        .subscribe(pb::SubscribeRequest {
                            // A fresh subscription takes the learner's newest snapshot,
                            // whatever its version: a learner restarted without a
                            // checkpoint counts from 0 again.
                            after_version: 0,
                        })
                        .await
                    {
                        backoff = Duration::from_millis(50);
                        let mut stream = resp.into_inner();
                        while let Ok(Some(p)) = stream.message().await {
                            let p = match ParamSet::try_from(p) {
                                Ok(p) => p,
                                Err(e) => {
                                    tracing::warn!(error = %e, "malformed parameters; skipped");
                                    continue;
                                }
                            };
                            if tx.send(Arc::new(p)).is_err() {
                                return;
                            }
                        }
                    }
                }
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
        });
        LatestParams::new(rx)
    }
}

/// Whether a failed call is worth another try: the server is away or unavailable, or the
/// connection broke under the call (closed, reset, a broken pipe: the client's transport
/// reports these, and its statuses carry the transport error as their source, which a status
/// the server sent never does). Many actors starting at once against one server see the
/// latter.
fn retryable(s: &tonic::Status) -> bool {
    matches!(
        s.code(),
        Code::Unavailable | Code::DeadlineExceeded | Code::Cancelled
    ) || (s.code() == Code::Unknown && std::error::Error::source(s).is_some())
}

/// Asks the memory server at `addr` for `count` actor ids (one per environment loop) and
/// returns the first; retries with backoff (up to 5 s apart) while the server is away or
/// unavailable or the connection breaks under the call, for at most `patience`. A refusal (a wrong token, a bad count, ids
/// exhausted) fails at once.
pub async fn register(
    addr: &str,
    security: &ClientSecurity,
    count: u32,
    name: &str,
    patience: Duration,
) -> Result<u32, ActorError> {
    let deadline = tokio::time::Instant::now() + patience;
    let mut wait = Duration::from_millis(100);
    loop {
        let outcome = match security.connect(addr).await {
            Ok(c) => MemoryClient::new(c)
                .register_actors(pb::RegisterActorsRequest {
                    count,
                    name: name.to_string(),
                })
                .await
                .map(|r| r.into_inner()),
            Err(e) => Err(tonic::Status::unavailable(e.to_string())),
        };
        let last = match outcome {
            Ok(r) if r.count == count && r.first_id >= 1 => return Ok(r.first_id),
            Ok(r) => {
                return Err(ActorError::Transport(format!(
                    "the memory at {addr} answered {} ids from {} for {count} asked",
                    r.count, r.first_id
                )))
            }
            Err(s) if retryable(&s) => s,
            Err(s) if matches!(s.code(), Code::Unauthenticated | Code::PermissionDenied) => {
                return Err(ActorError::Transport(format!(
                    "the memory server refused this actor's token: {}",
                    s.message()
                )))
            }
            Err(s) => {
                return Err(ActorError::Transport(format!(
                    "the memory at {addr} refused actor ids: {}: {}",
                    s.code(),
                    s.message()
                )))
            }
        };
        if tokio::time::Instant::now() + wait > deadline {
            return Err(ActorError::Transport(format!(
                "no actor ids from the memory at {addr} within {} s: {}",
                patience.as_secs(),
                last.message()
            )));
        }
        tracing::info!(%addr, error = %last.message(), "waiting for the memory to hand out actor ids");
        tokio::time::sleep(wait).await;
        wait = (wait * 2).min(Duration::from_secs(5));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registration_retries_a_broken_connection_but_not_a_refusal() {
        assert!(retryable(&tonic::Status::unavailable("away")));
        assert!(retryable(&tonic::Status::cancelled("connection closed")));
        // What the client's transport makes of a broken pipe: Unknown, with its error as the
        // source.
        let broken = tonic::Status::from_error(Box::new(std::io::Error::new(
            std::io::ErrorKind::BrokenPipe,
            "stream closed because of a broken pipe",
        )));
        assert_eq!(broken.code(), Code::Unknown);
        assert!(retryable(&broken));
        // The same code sent by a server carries no source: a failure of the call, not of
        // the connection.
        assert!(!retryable(&tonic::Status::unknown("handler failed")));
        assert!(!retryable(&tonic::Status::invalid_argument("count")));
        assert!(!retryable(&tonic::Status::unauthenticated("token")));
    }
}
