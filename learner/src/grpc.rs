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
use std::pin::Pin;
use std::sync::Arc;
use tokio::sync::{mpsc, watch, Mutex};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

pub use hec_proto::MAX_MESSAGE_BYTES;

fn memory_err<E: std::error::Error + Send + Sync + 'static>(e: E) -> LearnerError {
    LearnerError::Memory(Box::new(e))
}

/// A prefetching stream of sampled batches of one shape.
struct Prefetch {
    shape: (u32, u32),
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

    async fn open(&self, shape: (u32, u32)) -> Result<Prefetch, LearnerError> {
        let mut client = self.client.clone();
        let mut stream = client
            .sample_stream(pb::SampleRequest {
                batch_size: shape.0,
                batches: shape.1,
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

impl MemoryClient for GrpcMemory {
    async fn sample(&self, n: usize, batches: usize) -> Result<Vec<Batch>, LearnerError> {
        let shape = (n as u32, batches as u32);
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

/// `hec.v1.Params` over the learner's `watch` channel of snapshots.
#[derive(Clone, Debug)]
pub struct ParamsGrpc {
    rx: watch::Receiver<Arc<ParamSet>>,
}

impl ParamsGrpc {
    /// Serves the snapshots published into `rx`'s channel.
    pub fn new(rx: watch::Receiver<Arc<ParamSet>>) -> Self {
        Self { rx }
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

    async fn subscribe(
        &self,
        request: Request<pb::SubscribeRequest>,
    ) -> Result<Response<Self::SubscribeStream>, Status> {
        require(&request, Role::Read)?;
        let mut after = request.into_inner().after_version;
        let mut rx = self.rx.clone();
        // Only the newest snapshot matters to an actor: a slow subscriber skips versions
        // instead of queueing them.
        let (tx, out) = mpsc::channel(1);
        tokio::spawn(async move {
            let mut first = true;
            loop {
                let latest = rx.borrow_and_update().clone();
                if latest.version > after || (first && after == 0) {
                    after = latest.version;
                    if tx
                        .send(Ok(pb::ParamSet::from((*latest).clone())))
                        .await
                        .is_err()
                    {
                        return;
                    }
                }
                first = false;
                if rx.changed().await.is_err() {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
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
