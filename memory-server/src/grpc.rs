//! The memory service over gRPC (`hec.v1.Memory`), with the standard health service and
//! server reflection so that grpcurl or any gRPC client can list and call everything. Every
//! RPC goes through the same [`MemoryHandle`] as the embedded mode: one ingest path, one
//! validation, one rate limiter.

use crate::service::{MemoryHandle, MemoryStats, RequestError};
use crate::MemoryError;
use hec_core::agent::ParamSet;
use hec_core::trajectory::Chunk;
use hec_proto::security::{require, Role, ServerSecurity};
use hec_proto::v1::memory_server::{Memory, MemoryServer};
use hec_proto::v1::{self as pb};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

pub use hec_proto::MAX_MESSAGE_BYTES;

/// The `Stats` reply for the memory's counters `s` (rates averaged since the start).
pub fn stats_reply(s: &MemoryStats) -> pb::StatsReply {
    let up = s.uptime_seconds.max(1e-9);
    pb::StatsReply {
        size: s.size as u64,
        capacity: s.capacity as u64,
        trajectories: s.trajectories as u64,
        inserted: s.inserted,
        samples: s.samples,
        inserts_per_s: s.inserted as f64 / up,
        samples_per_s: s.samples as f64 / up,
        replans: s.replans,
        replan_version: s.replan_version,
        replan_seconds: s.replan_seconds,
        option_usage: s.option_usage.clone(),
        recovery_lost_bytes: s.recovery_lost_bytes,
        recovery_unapplied_chunks: s.recovery_unapplied_chunks,
        acting_version: s.acting_version,
        snapshots: s.snapshots,
    }
}

/// The gRPC front end of a memory service.
#[derive(Clone, Debug)]
pub struct MemoryGrpc {
    handle: MemoryHandle,
    security: Arc<ServerSecurity>,
    /// KiB of SampleStream replies sampled and not yet handed on, over all streams
    /// (`ServerSecurity::max_streamed_bytes`).
    streamed: Arc<tokio::sync::Semaphore>,
    /// The memory's configuration, learned from it on first use.
    config: Arc<tokio::sync::OnceCell<crate::MemoryConfig>>,
}

impl MemoryGrpc {
    /// Checks and stores one chunk (Insert, and each chunk of Push and PushBatch).
    async fn store(&self, chunk: pb::Chunk) -> Result<pb::PushAck, Status> {
        let (traj, first) = (chunk.trajectory, chunk.first_step);
        let chunk = self.convert(chunk).await?;
        let a = self.handle.insert(chunk).await.map_err(status_of)?;
        Ok(ack(traj, first, a.stored, a.size))
    }

    /// Serves `handle` over gRPC with no authentication and the default limits.
    pub fn new(handle: MemoryHandle) -> Self {
        Self::with_security(handle, ServerSecurity::default())
    }

    /// Serves `handle` with `security`'s roles, deadline and limits.
    pub fn with_security(handle: MemoryHandle, security: ServerSecurity) -> Self {
        let kib = (security.max_streamed_bytes >> 10).clamp(1, tokio::sync::Semaphore::MAX_PERMITS);
        Self {
            handle,
            security: Arc::new(security),
            streamed: Arc::new(tokio::sync::Semaphore::new(kib)),
            config: Arc::default(),
        }
    }

    /// Refuses a sample whose reply could not be sent (over the message limit) before the
    /// memory builds it.
    async fn config(&self) -> Result<&crate::MemoryConfig, Status> {
        self.config
            .get_or_try_init(|| async {
                self.handle
                    .query(|m| m.config().clone())
                    .await
                    .map_err(unavailable)
            })
            .await
    }

    /// An upper bound on the encoded bytes of one transition in a reply.
    async fn row_bytes(&self) -> Result<usize, Status> {
        Ok(self.config().await?.batch_row_bytes())
    }

    /// Converts `chunk` and checks its shape and every value here, off the memory's own task
    /// (and, for a large chunk, off the runtime's workers too), so that a large bad chunk
    /// costs the memory and every other call nothing. (The memory checks again, with the
    /// trajectory-order checks that need its index.)
    async fn convert(&self, chunk: pb::Chunk) -> Result<Chunk, Status> {
        let cfg = self.config().await?.clone();
        let large = chunk.obs.len() + chunk.next_obs.len() > 1 << 20;
        let work = move || {
            let c = Chunk::try_from(chunk).map_err(|e| Status::invalid_argument(e.0))?;
            crate::validate::check_shape(&cfg, &c, cfg.max_chunk)
                .and_then(|_| crate::validate::check_steps(&cfg, &c))
                .map_err(|e| status_of(e.into()))?;
            Ok(c)
        };
        if large {
            tokio::task::spawn_blocking(work)
                .await
                .map_err(|e| Status::internal(format!("checking a chunk failed: {e}")))?
        } else {
            work()
        }
    }

    async fn check_reply_size(&self, r: &pb::SampleRequest) -> Result<(), Status> {
        let row = self.row_bytes().await?;
        let bytes = row as u64 * r.batch_size as u64 * r.batches.max(1) as u64;
        let limit = self.security.max_message_bytes as u64;
        if bytes > limit {
            return Err(Status::invalid_argument(format!(
                "a reply of {} × {} transitions is about {} MiB, over the {} MiB message limit: ask for fewer or smaller batches",
                r.batches.max(1),
                r.batch_size,
                bytes >> 20,
                limit >> 20
            )));
        }
        Ok(())
    }
}

/// Bytes of sampled replies one SampleStream keeps ahead of its reader (at least one reply).
const STREAM_AHEAD_BYTES: usize = 8 << 20;
use hec_proto::RECENT_PER_REPLY;

/// What a streamed reply holds while it waits and while it is sent: a slot of its stream's
/// depth and its share of the server's streamed bytes.
type Held = (
    tokio::sync::OwnedSemaphorePermit,
    tokio::sync::OwnedSemaphorePermit,
);

/// The replies of a SampleStream, each holding its [`Held`] share until the reader asks for
/// the next reply (by then the previous one has left the encoder), or the stream ends.
struct HeldUntilNext<T> {
    rx: ReceiverStream<(Held, Result<T, Status>)>,
    last: Option<Held>,
}

impl<T> Stream for HeldUntilNext<T> {
    type Item = Result<T, Status>;

    fn poll_next(
        mut self: Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Self::Item>> {
        let this = &mut *self;
        match Pin::new(&mut this.rx).poll_next(cx) {
            std::task::Poll::Ready(Some((held, reply))) => {
                this.last = Some(held);
                std::task::Poll::Ready(Some(reply))
            }
            std::task::Poll::Ready(None) => {
                this.last = None;
                std::task::Poll::Ready(None)
            }
            std::task::Poll::Pending => std::task::Poll::Pending,
        }
    }
}

/// The status a rejected request gets: the validator's message, which names the problem.
pub fn status_of(e: RequestError) -> Status {
    match e {
        RequestError::Invalid(e) => match e {
            MemoryError::OutOfOrder { .. }
            | MemoryError::UnknownTrajectory { .. }
            | MemoryError::TrajectoryFinished { .. } => Status::failed_precondition(e.to_string()),
            MemoryError::EmptyMemory { .. } => Status::failed_precondition(e.to_string()),
            other => Status::invalid_argument(other.to_string()),
        },
        RequestError::Targets(m) => Status::invalid_argument(m),
        RequestError::Stopped(s) => Status::unavailable(s.to_string()),
        e @ RequestError::Unavailable(_) => Status::unavailable(e.to_string()),
        RequestError::Busy(m) => Status::resource_exhausted(m),
    }
}

fn unavailable<E: std::fmt::Display>(e: E) -> Status {
    Status::unavailable(e.to_string())
}

fn ack(chunk_traj: u64, first: u32, stored: usize, size: usize) -> pb::PushAck {
    pb::PushAck {
        trajectory: chunk_traj,
        first_step: first,
        stored: stored as u32,
        size: size as u64,
    }
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

/// At most the first 64 characters of client input, for an error message: an error never
/// echoes unbounded input back.
/// Client input as it may appear in a log line or an error: control characters (a newline
/// that would forge a log line, an ESC that would drive the operator's terminal) escaped as
/// Rust escapes them, and at most 64 characters, the rest counted.
fn shown(input: &str) -> String {
    const MAX: usize = 64;
    let escaped = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_control() {
                    c.escape_default().to_string()
                } else {
                    c.to_string()
                }
            })
            .collect()
    };
    match input.char_indices().nth(MAX) {
        Some((cut, _)) => format!("{}… ({} bytes)", escaped(&input[..cut]), input.len()),
        None => escaped(input),
    }
}

/// Page tokens are the offset into the sorted listing.
fn page_offset(token: &str) -> Result<usize, Status> {
    if token.is_empty() {
        return Ok(0);
    }
    token.parse().map_err(|_| {
        Status::invalid_argument(format!(
            "page_token `{}` is not one this server issued",
            shown(token)
        ))
    })
}

fn summary_pb(s: &crate::TrajectorySummary) -> pb::TrajectorySummary {
    pb::TrajectorySummary {
        id: s.id,
        first_step: s.first_step,
        stored_steps: s.stored_steps,
        total_reward: s.total_reward,
        finished: s.finished,
        main_option: s.main_option,
        last_seq: s.last_seq,
    }
}

#[tonic::async_trait]
impl Memory for MemoryGrpc {
    type PushStream = BoxStream<pb::PushAck>;
    type PushBatchStream = BoxStream<pb::PushBatchAck>;
    type SampleStreamStream = BoxStream<pb::SampleReply>;

    async fn push(
        &self,
        request: Request<Streaming<pb::Chunk>>,
    ) -> Result<Response<Self::PushStream>, Status> {
        require(&request, Role::Write)?;
        let mut inbound = request.into_inner();
        let this = self.clone();
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(async move {
            while let Some(next) = inbound.next().await {
                let chunk = match next {
                    Ok(c) => c,
                    Err(status) => {
                        let _ = tx.send(Err(status)).await;
                        return;
                    }
                };
                let reply = this.store(chunk).await;
                let failed = reply.is_err();
                if tx.send(reply).await.is_err() || failed {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn push_batch(
        &self,
        request: Request<Streaming<pb::ChunkBatch>>,
    ) -> Result<Response<Self::PushBatchStream>, Status> {
        require(&request, Role::Write)?;
        let mut inbound = request.into_inner();
        let this = self.clone();
        let (tx, rx) = mpsc::channel(64);
        tokio::spawn(async move {
            while let Some(next) = inbound.next().await {
                let batch = match next {
                    Ok(b) => b,
                    Err(status) => {
                        let _ = tx.send(Err(status)).await;
                        return;
                    }
                };
                if batch.chunks.is_empty() {
                    let empty = Status::invalid_argument("a ChunkBatch needs at least one chunk");
                    let _ = tx.send(Err(empty)).await;
                    return;
                }
                let mut acks = Vec::with_capacity(batch.chunks.len());
                let mut failure = None;
                for chunk in batch.chunks {
                    match this.store(chunk).await {
                        Ok(a) => acks.push(a),
                        Err(s) => {
                            failure = Some(s);
                            break;
                        }
                    }
                }
                if !acks.is_empty() && tx.send(Ok(pb::PushBatchAck { acks })).await.is_err() {
                    return;
                }
                if let Some(status) = failure {
                    let _ = tx.send(Err(status)).await;
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn insert(&self, request: Request<pb::Chunk>) -> Result<Response<pb::PushAck>, Status> {
        require(&request, Role::Write)?;
        // A rate-limited insert is the actors' back-pressure, but it waits no longer than the
        // server's deadline, as every unary call: then DEADLINE_EXCEEDED, and the chunk is not
        // stored (the caller sends it again). A caller that gives up first (cancels, or its own
        // shorter grpc-timeout passes) drops this future the same way.
        let chunk = request.into_inner();
        let ack = self
            .security
            .within(self.store(chunk))
            .await
            .map_err(|s| {
                if s.code() == tonic::Code::DeadlineExceeded {
                    Status::deadline_exceeded(format!(
                        "{} while the memory held the insert for the learner to sample; it was not stored, send it again",
                        s.message()
                    ))
                } else {
                    s
                }
            })?;
        Ok(Response::new(ack))
    }

    async fn sample(
        &self,
        request: Request<pb::SampleRequest>,
    ) -> Result<Response<pb::SampleReply>, Status> {
        require(&request, Role::Write)?;
        let r = request.into_inner();
        check_sample(&r)?;
        self.check_reply_size(&r).await?;
        let batches = self
            .security
            .within(async {
                self.handle
                    .sample(r.batch_size as usize, r.batches.max(1) as usize)
                    .await
                    .map_err(unavailable)
            })
            .await?;
        Ok(Response::new(pb::SampleReply {
            batches: batches.into_iter().map(Into::into).collect(),
            recent: None,
        }))
    }

    async fn sample_stream(
        &self,
        request: Request<pb::SampleRequest>,
    ) -> Result<Response<Self::SampleStreamStream>, Status> {
        require(&request, Role::Write)?;
        let r = request.into_inner();
        check_sample(&r)?;
        self.check_reply_size(&r).await?;
        let handle = self.handle.clone();
        // What a stream may hold ahead of its reader: replies sampled and not yet taken, plus
        // the one taken last (still being encoded or sent), each counted against this
        // stream's depth and the server's budget of streamed bytes until the reader asks for
        // the next one. A reader that stops reading stops the sampling; many such readers
        // share one bounded budget instead of growing the server.
        let row_bytes = self.row_bytes().await?;
        // The newest transitions that ride along with each reply: at most RECENT_PER_REPLY
        // and what fits beside the batches in one message.
        let fits = (self.security.max_message_bytes / 4 * 3 / row_bytes)
            .saturating_sub(r.batch_size as usize * r.batches.max(1) as usize);
        let recent_max = (r.recent_max as usize).min(RECENT_PER_REPLY).min(fits);
        let reply_bytes =
            row_bytes * (r.batch_size as usize * r.batches.max(1) as usize + recent_max);
        let budget = self.streamed.clone();
        let kib = ((reply_bytes >> 10).max(1) as u64)
            .min((self.security.max_streamed_bytes >> 10).max(1) as u64) as u32;
        // The learner's prefetch depth for small replies; one for replies over 8 MiB.
        let depth = (STREAM_AHEAD_BYTES / reply_bytes.max(1)).clamp(1, 4);
        let slots = Arc::new(tokio::sync::Semaphore::new(depth));
        let (tx, rx) = mpsc::channel(depth);
        tokio::spawn(async move {
            loop {
                let held = tokio::select! {
                    _ = tx.closed() => return,
                    held = async {
                        let slot = slots.clone().acquire_owned().await.ok()?;
                        let bytes = budget.clone().acquire_many_owned(kib).await.ok()?;
                        Some((slot, bytes))
                    } => held,
                };
                let Some(held) = held else { return };
                let sampled = handle
                    .sample(r.batch_size as usize, r.batches.max(1) as usize)
                    .await;
                let recent = match (&sampled, recent_max) {
                    (Ok(_), 1..) => Some(handle.peek_recent(recent_max).await),
                    _ => None,
                };
                let reply = match (sampled, recent.transpose()) {
                    (Ok(b), Ok(recent)) => Ok(pb::SampleReply {
                        batches: b.into_iter().map(Into::into).collect(),
                        recent: recent.map(Into::into),
                    }),
                    (Err(e), _) | (_, Err(e)) => Err(unavailable(e)),
                };
                let failed = reply.is_err();
                if tx.send((held, reply)).await.is_err() || failed {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(HeldUntilNext {
            rx: ReceiverStream::new(rx),
            last: None,
        })))
    }

    async fn recent(
        &self,
        request: Request<pb::RecentRequest>,
    ) -> Result<Response<pb::Batch>, Status> {
        require(&request, Role::Write)?;
        let req = request.into_inner();
        if req.max == 0 {
            // Not "one": a request for nothing must take nothing.
            return Err(Status::invalid_argument(
                "max must be at least 1 (the most transitions to take)",
            ));
        }
        // At most what fits in a reply of this server's message limit (with room for the
        // framing): the rest is left for the next call.
        let fits = (self.security.max_message_bytes / 4 * 3 / self.row_bytes().await?).max(1);
        let max = (req.max as usize).min(fits);
        let b = self
            .security
            .within(async {
                if req.peek {
                    self.handle.peek_recent(max).await
                } else {
                    self.handle.recent(max).await
                }
                .map_err(unavailable)
            })
            .await?;
        Ok(Response::new(b.into()))
    }

    async fn replan(
        &self,
        request: Request<pb::ParamSet>,
    ) -> Result<Response<pb::ReplanReply>, Status> {
        require(&request, Role::Write)?;
        let params =
            ParamSet::try_from(request.into_inner()).map_err(|e| Status::invalid_argument(e.0))?;
        let s = self.handle.set_targets(params).await.map_err(status_of)?;
        Ok(Response::new(pb::ReplanReply {
            transitions: s.transitions as u64,
            trajectories: s.trajectories as u64,
            version: s.version,
            seconds: s.seconds_bootstrap + s.seconds_walk,
        }))
    }

    async fn register_actors(
        &self,
        request: Request<pb::RegisterActorsRequest>,
    ) -> Result<Response<pb::RegisterActorsReply>, Status> {
        require(&request, Role::Write)?;
        let r = request.into_inner();
        let handle = self.handle.clone();
        let count = r.count;
        // A durable reservation (an fsync) now and then: off the runtime's workers.
        let first = tokio::task::spawn_blocking(move || handle.register_actors(count))
            .await
            .map_err(|e| Status::internal(format!("handing out actor ids failed: {e}")))?
            .map_err(|e| match e {
                crate::ActorIdError::BadCount(_) => Status::invalid_argument(e.to_string()),
                crate::ActorIdError::Exhausted => Status::resource_exhausted(e.to_string()),
                _ => Status::unavailable(e.to_string()),
            })?;
        tracing::info!(first, count, name = %shown(&r.name), "actor ids handed out");
        Ok(Response::new(pb::RegisterActorsReply {
            first_id: first,
            count,
        }))
    }

    async fn stats(
        &self,
        request: Request<pb::StatsRequest>,
    ) -> Result<Response<pb::StatsReply>, Status> {
        require(&request, Role::Read)?;
        let s = self.handle.stats().await.map_err(unavailable)?;
        Ok(Response::new(stats_reply(&s)))
    }

    async fn get_trajectory(
        &self,
        request: Request<pb::GetTrajectoryRequest>,
    ) -> Result<Response<pb::Trajectory>, Status> {
        require(&request, Role::Read)?;
        let id = request.into_inner().id;
        let found = self
            .handle
            .query(move |m| m.trajectory(id).zip(m.planned(id)))
            .await
            .map_err(unavailable)?;
        let Some((chunk, planned)) = found else {
            return Err(Status::not_found(format!(
                "no trajectory {id} in the memory"
            )));
        };
        let finished = chunk.ends_trajectory();
        let total_reward = chunk.rewards.iter().map(|&r| f64::from(r)).sum();
        Ok(Response::new(pb::Trajectory {
            r1: planned.iter().map(|p| p.returns[0]).collect(),
            r2: planned.iter().map(|p| p.returns[1]).collect(),
            steps: Some(chunk.into()),
            total_reward,
            finished,
        }))
    }

    async fn list_trajectories(
        &self,
        request: Request<pb::ListTrajectoriesRequest>,
    ) -> Result<Response<pb::ListTrajectoriesReply>, Status> {
        require(&request, Role::Read)?;
        let r = request.into_inner();
        let offset = page_offset(&r.page_token)?;
        let page = if r.page_size == 0 {
            100
        } else {
            r.page_size.min(10_000)
        } as usize;
        let (mut all, newest) = self
            .handle
            .query(|m| (m.summaries(), m.inserted_total()))
            .await
            .map_err(unavailable)?;
        all.retain(|s| {
            r.option.is_none_or(|o| o < 64 && s.options & (1 << o) != 0)
                && r.min_reward.is_none_or(|lo| s.total_reward >= lo)
                && r.max_reward.is_none_or(|hi| s.total_reward <= hi)
                && r.recent
                    .is_none_or(|n| s.last_seq.saturating_add(n) >= newest)
        });
        // Newest first, then by id, so pages are stable between calls on a quiet memory.
        all.sort_by(|a, b| b.last_seq.cmp(&a.last_seq).then(a.id.cmp(&b.id)));
        // A token past the end (the memory shrank, or a forged one) is an empty last page.
        let offset = offset.min(all.len());
        let end = offset.saturating_add(page).min(all.len());
        let next = if end < all.len() {
            end.to_string()
        } else {
            String::new()
        };
        Ok(Response::new(pb::ListTrajectoriesReply {
            trajectories: all
                .get(offset..end)
                .unwrap_or(&[])
                .iter()
                .map(summary_pb)
                .collect(),
            next_page_token: next,
        }))
    }

    async fn top_k(
        &self,
        request: Request<pb::TopKRequest>,
    ) -> Result<Response<pb::ListTrajectoriesReply>, Status> {
        require(&request, Role::Read)?;
        let k = request.into_inner().k.clamp(1, 10_000) as usize;
        let mut all = self
            .handle
            .query(|m| m.summaries())
            .await
            .map_err(unavailable)?;
        all.sort_by(|a, b| {
            b.total_reward
                .total_cmp(&a.total_reward)
                .then(a.id.cmp(&b.id))
        });
        all.truncate(k);
        Ok(Response::new(pb::ListTrajectoriesReply {
            trajectories: all.iter().map(summary_pb).collect(),
            next_page_token: String::new(),
        }))
    }

    async fn nearest(
        &self,
        request: Request<pb::NearestRequest>,
    ) -> Result<Response<pb::NearestReply>, Status> {
        require(&request, Role::Read)?;
        let r = request.into_inner();
        if r.obs.iter().any(|x| !x.is_finite()) {
            return Err(Status::invalid_argument("obs: every value must be finite"));
        }
        let k = r.k.clamp(1, 1000) as usize;
        let obs = r.obs;
        let (dim, near) = self
            .handle
            .query(move |m| (m.config().obs_dim, m.nearest(&obs, k)))
            .await
            .map_err(unavailable)?;
        if near.is_empty() && dim != 0 {
            // nearest() returns nothing for a wrong dimension or an empty memory; say which.
            let size = self.handle.stats().await.map_err(unavailable)?.size;
            if size > 0 {
                return Err(Status::invalid_argument(format!(
                    "obs: expected {dim} values"
                )));
            }
        }
        Ok(Response::new(pb::NearestReply {
            transitions: near
                .into_iter()
                .map(|t| pb::Transition {
                    trajectory: t.trajectory,
                    step: t.step,
                    obs: t.obs,
                    action: t.action,
                    reward: t.reward,
                    option: t.option,
                    r1: t.returns[0],
                    r2: t.returns[1],
                    distance: t.distance,
                })
                .collect(),
        }))
    }
}

fn check_sample(r: &pb::SampleRequest) -> Result<(), Status> {
    if r.batch_size == 0 || r.batch_size > 65_536 {
        return Err(Status::invalid_argument(format!(
            "batch_size: must lie in 1..=65536, got {}",
            r.batch_size
        )));
    }
    if r.batches > 16 {
        return Err(Status::invalid_argument(format!(
            "batches: at most 16, got {}",
            r.batches
        )));
    }
    Ok(())
}

/// The services this server runs, as reflection lists them: exactly those (the descriptor
/// set also describes `hec.v1.Params`, which the learner serves, not the memory).
pub const SERVED: [&str; 4] = [
    "hec.v1.Memory",
    "grpc.health.v1.Health",
    "grpc.reflection.v1.ServerReflection",
    "grpc.reflection.v1alpha.ServerReflection",
];

/// Server reflection over the embedded descriptors, listing [`SERVED`]; built as v1 and as
/// v1alpha (which grpcio-reflection and older grpcurl speak).
fn reflection() -> tonic_reflection::server::Builder<'static> {
    let mut b = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(hec_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET)
        .include_reflection_service(false);
    for name in SERVED {
        b = b.with_service_name(name);
    }
    b
}

/// Serves the memory (with health and reflection) on `listener` until `shutdown` resolves,
/// with no authentication and the default limits.
pub async fn serve(
    handle: MemoryHandle,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), hec_proto::security::SecurityError> {
    serve_secure(handle, listener, ServerSecurity::default(), shutdown).await
}

/// [`serve`] with `security`: tokens, TLS, message size, streams per connection, deadline.
pub async fn serve_secure(
    handle: MemoryHandle,
    listener: TcpListener,
    security: ServerSecurity,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), hec_proto::security::SecurityError> {
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<MemoryServer<MemoryGrpc>>().await;
    // A failed data directory stops every acknowledgement: health turns NOT_SERVING (the
    // whole server, "", which probes ask, and hec.v1.Memory) so that an orchestrator restarts
    // the process instead of routing actors to it.
    let mut failure = handle.write_failure();
    let watcher = tokio::spawn(async move {
        while failure.borrow_and_update().is_none() {
            if failure.changed().await.is_err() {
                return;
            }
        }
        let cause = failure.borrow().clone().unwrap_or_default();
        tracing::error!(error = %cause, "the data directory failed: health is NOT_SERVING");
        reporter.set_not_serving::<MemoryServer<MemoryGrpc>>().await;
        reporter
            .set_service_status("", tonic_health::ServingStatus::NotServing)
            .await;
    });
    let (reflection, reflection_alpha) = (
        reflection().build_v1().expect("valid descriptor sets"),
        reflection().build_v1alpha().expect("valid descriptor sets"),
    );
    let limit = security.max_message_bytes;
    let connections = security.connections;
    let gate = security.gate.clone();
    let mut builder = security.builder()?;
    let memory = MemoryServer::new(MemoryGrpc::with_security(handle, security))
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit);
    builder
        .add_service(health)
        .add_service(reflection)
        .add_service(reflection_alpha)
        .add_service(tonic::service::interceptor::InterceptedService::new(
            memory, gate,
        ))
        .serve_with_incoming_shutdown(hec_proto::incoming(listener, connections), shutdown)
        .await?;
    watcher.abort();
    Ok(())
}

#[cfg(test)]
mod shown_tests {
    #[test]
    fn client_input_is_logged_without_control_characters_and_cut_short() {
        let s = super::shown("box-1\n2026-12-22T00:00:00Z ERROR forged\u{1b}[2J");
        assert!(!s.chars().any(char::is_control), "{s:?}");
        assert!(s.contains("\\n") && s.contains("\\u{1b}"), "{s:?}");
        let long = super::shown(&"x".repeat(1000));
        assert!(long.starts_with(&"x".repeat(64)) && long.contains("(1000 bytes)"));
        assert_eq!(super::shown("plain-name"), "plain-name");
    }
}
