//! The learner's network side: a [`MemoryClient`] over gRPC with a prefetch stream (the
//! learner never waits on the network when batches are there), and the `hec.v1.Params`
//! service that actors subscribe to.

use crate::{LearnerError, MemoryClient};
use hec_core::agent::ParamSet;
use hec_core::trajectory::Batch;
use hec_proto::security::{require, AuthChannel, ClientSecurity, Gate, Role};
use hec_proto::v1::memory_client::MemoryClient as PbMemoryClient;
use hec_proto::v1::params_server::{Params, ParamsServer};
use hec_proto::v1::{self as pb};
use prost::Message as _;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tokio::sync::{mpsc, watch, Mutex};
use tokio_stream::wrappers::WatchStream;
use tokio_stream::{Stream, StreamExt as _};
use tonic::{Request, Response, Status};

pub use hec_proto::MAX_MESSAGE_BYTES;

fn memory_err<E: std::error::Error + Send + Sync + 'static>(e: E) -> LearnerError {
    LearnerError::Memory(Box::new(e))
}

/// A prefetching stream of sampled batches of one shape: (batch size, batches, the most
/// recent transitions with each reply).
struct Prefetch {
    shape: (u32, u32, u32),
    rx: mpsc::Receiver<Result<Vec<Batch>, Status>>,
}

/// The memory server, seen from the learner over gRPC.
pub struct GrpcMemory {
    client: PbMemoryClient<AuthChannel>,
    prefetch: Mutex<Option<Prefetch>>,
    depth: usize,
}

impl GrpcMemory {
    /// `Recent`, waiting for a new transition or (`peek`) answering at once.
    async fn recent_batch(&self, max: usize, peek: bool) -> Result<Batch, LearnerError> {
        let mut c = self.client.clone();
        let b = c
            .recent(pb::RecentRequest {
                max: max as u32,
                peek,
            })
            .await
            .map_err(memory_err)?
            .into_inner();
        Batch::try_from(b).map_err(|e| LearnerError::Memory(format!("malformed batch: {e}").into()))
    }

    /// Connects to the memory server at `addr` (e.g. `http://127.0.0.1:50051`), keeping up
    /// to `depth` sampled replies in flight.
    pub async fn connect(addr: String, depth: usize) -> Result<Self, LearnerError> {
        Self::connect_with(addr, depth, &ClientSecurity::default()).await
    }

    /// [`connect`](Self::connect) presenting `security`'s token, over TLS if it says so.
    pub async fn connect_with(
        addr: String,
        depth: usize,
        security: &ClientSecurity,
    ) -> Result<Self, LearnerError> {
        let channel = security.connect(&addr).await.map_err(memory_err)?;
        let client = PbMemoryClient::new(channel)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        Ok(Self {
            client,
            prefetch: Mutex::new(None),
            depth: depth.max(1),
        })
    }

    async fn open(&self, shape: (u32, u32, u32)) -> Result<Prefetch, LearnerError> {
        let mut client = self.client.clone();
        let mut stream = client
            .sample_stream(pb::SampleRequest {
                batch_size: shape.0,
                batches: shape.1,
                recent_max: shape.2,
            })
            .await
            .map_err(memory_err)?
            .into_inner();
        let (tx, rx) = mpsc::channel(self.depth);
        tokio::spawn(async move {
            loop {
                let item = match stream.message().await {
                    Ok(Some(reply)) => reply
                        .batches
                        .into_iter()
                        .chain(reply.recent.or_else(|| {
                            // Asked for, the newest transitions come in every reply (an
                            // empty batch when there are none).
                            (shape.2 > 0).then(pb::Batch::default)
                        }))
                        .map(Batch::try_from)
                        .collect::<Result<Vec<_>, _>>()
                        .map_err(|e| Status::internal(format!("malformed batch: {e}"))),
                    Ok(None) => Err(Status::unavailable("sample stream ended")),
                    Err(s) => Err(s),
                };
                let end = item.is_err();
                if tx.send(item).await.is_err() || end {
                    return;
                }
            }
        });
        Ok(Prefetch { shape, rx })
    }
}

impl GrpcMemory {
    /// The next reply of the prefetching stream of `shape`, opened (or re-opened for another
    /// shape) as needed.
    async fn next_sampled(&self, shape: (u32, u32, u32)) -> Result<Vec<Batch>, LearnerError> {
        let mut guard = self.prefetch.lock().await;
        if guard.as_ref().is_none_or(|p| p.shape != shape) {
            *guard = Some(self.open(shape).await?);
        }
        let p = guard.as_mut().expect("just opened");
        match p.rx.recv().await {
            Some(Ok(b)) => Ok(b),
            Some(Err(s)) => {
                *guard = None;
                Err(memory_err(s))
            }
            None => {
                *guard = None;
                Err(LearnerError::Memory("sample stream closed".into()))
            }
        }
    }
}

impl MemoryClient for GrpcMemory {
    async fn sample(&self, n: usize, batches: usize) -> Result<Vec<Batch>, LearnerError> {
        self.next_sampled((n as u32, batches as u32, 0)).await
    }

    /// One reply of the prefetching stream: the sampled batches and the newest transitions
    /// taken when the memory sampled them (a few replies ahead of the learner), so that the
    /// learner waits on no round trip for either.
    async fn sample_with_recent(
        &self,
        n: usize,
        batches: usize,
        recent_max: usize,
    ) -> Result<Vec<Batch>, LearnerError> {
        let recent = recent_max.clamp(1, hec_proto::RECENT_PER_REPLY) as u32;
        self.next_sampled((n as u32, batches as u32, recent)).await
    }

    async fn recent(&self, max: usize) -> Result<Batch, LearnerError> {
        self.recent_batch(max, false).await
    }

    async fn peek_recent(&self, max: usize) -> Result<Batch, LearnerError> {
        self.recent_batch(max, true).await
    }

    async fn set_targets(&self, params: ParamSet) -> Result<(), LearnerError> {
        let mut c = self.client.clone();
        c.replan(pb::ParamSet::from(params))
            .await
            .map_err(memory_err)?;
        Ok(())
    }
}

/// Parameter traffic: the bytes of snapshots handed to subscribers and the subscribers now
/// connected, over gRPC and over shared memory (where one snapshot written reaches every
/// subscriber, and counts once for each).
#[derive(Debug, Default)]
pub struct ParamTraffic {
    /// Bytes of snapshots handed to gRPC subscribers' streams.
    pub grpc_bytes: AtomicU64,
    /// gRPC subscriptions open now.
    pub grpc_subscribers: AtomicU64,
    /// Bytes of snapshots published over shared memory, times the subscribers each reached.
    pub shm_bytes: AtomicU64,
    /// Shared-memory subscribers the last snapshot reached.
    pub shm_subscribers: AtomicU64,
}

impl ParamTraffic {
    /// Bytes sent to all subscribers so far, and the subscribers now, over both transports.
    pub fn totals(&self) -> (u64, u64) {
        (
            self.grpc_bytes.load(Ordering::Relaxed) + self.shm_bytes.load(Ordering::Relaxed),
            self.grpc_subscribers.load(Ordering::Relaxed)
                + self.shm_subscribers.load(Ordering::Relaxed),
        )
    }
}

/// Counts a gRPC subscription while its stream lives.
struct Subscribed(Arc<ParamTraffic>);

impl Subscribed {
    fn new(traffic: Arc<ParamTraffic>) -> Self {
        traffic.grpc_subscribers.fetch_add(1, Ordering::Relaxed);
        Self(traffic)
    }
}

impl Drop for Subscribed {
    fn drop(&mut self) {
        self.0.grpc_subscribers.fetch_sub(1, Ordering::Relaxed);
    }
}

/// `hec.v1.Params` over the learner's `watch` channel of snapshots.
#[derive(Clone, Debug)]
pub struct ParamsGrpc {
    rx: watch::Receiver<Arc<ParamSet>>,
    traffic: Arc<ParamTraffic>,
    bf16: bool,
}

impl ParamsGrpc {
    /// Serves the snapshots published into `rx`'s channel.
    pub fn new(rx: watch::Receiver<Arc<ParamSet>>) -> Self {
        Self {
            rx,
            traffic: Arc::default(),
            bf16: false,
        }
    }

    /// Streams subscribers the parameters rounded to bfloat16 (half the bytes);
    /// `GetLatest` stays exact.
    pub fn with_bf16(mut self, bf16: bool) -> Self {
        self.bf16 = bf16;
        self
    }

    /// Counts what it sends in `traffic`.
    pub fn with_traffic(mut self, traffic: Arc<ParamTraffic>) -> Self {
        self.traffic = traffic;
        self
    }

    /// The tonic service, with message limits set for full parameter sets.
    pub fn into_server(self) -> ParamsServer<Self> {
        ParamsServer::new(self)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES)
    }

    /// [`into_server`](Self::into_server) behind `gate`: subscribing needs the read (or
    /// write) token.
    pub fn into_gated(
        self,
        gate: Gate,
    ) -> tonic::service::interceptor::InterceptedService<ParamsServer<Self>, Gate> {
        tonic::service::interceptor::InterceptedService::new(self.into_server(), gate)
    }
}

type ParamStream = Pin<Box<dyn Stream<Item = Result<pb::ParamSet, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Params for ParamsGrpc {
    type SubscribeStream = ParamStream;

    /// The newest snapshot, then each newer one as the stream is read: the snapshot is taken
    /// when the transport asks for the next message, so a subscriber that reads slowly skips
    /// the versions published meanwhile instead of receiving a queue of old ones.
    async fn subscribe(
        &self,
        request: Request<pb::SubscribeRequest>,
    ) -> Result<Response<Self::SubscribeStream>, Status> {
        require(&request, Role::Read)?;
        let mut after = request.into_inner().after_version;
        let mut first = true;
        let subscribed = Subscribed::new(self.traffic.clone());
        let bf16 = self.bf16;
        let stream = WatchStream::new(self.rx.clone()).filter_map(move |latest| {
            let traffic = &subscribed.0;
            let send = latest.version > after || (first && after == 0);
            first = false;
            if !send {
                return None;
            }
            after = latest.version;
            let message = if bf16 {
                hec_proto::params_bf16(&latest)
            } else {
                pb::ParamSet::from((*latest).clone())
            };
            traffic
                .grpc_bytes
                .fetch_add(message.encoded_len() as u64, Ordering::Relaxed);
            Some(Ok(message))
        });
        Ok(Response::new(Box::pin(stream)))
    }

    async fn get_latest(
        &self,
        request: Request<pb::GetLatestRequest>,
    ) -> Result<Response<pb::ParamSet>, Status> {
        require(&request, Role::Read)?;
        let latest = self.rx.borrow().clone();
        Ok(Response::new(pb::ParamSet::from((*latest).clone())))
    }
}
