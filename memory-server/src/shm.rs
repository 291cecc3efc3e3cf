//! The memory's shared-memory front end: an iceoryx2 request-response server on a thread of
//! its own, woken by a WaitSet, feeding every chunk into the same [`MemoryHandle`] as gRPC.
//! A chunk gets the status code and message it would get over gRPC (see [`status_of`]).

use crate::grpc::status_of;
use crate::service::MemoryHandle;
use hec_proto::shm::{ChunkServer, Names, ShmError};
use hec_proto::v1 as pb;
use prost::Message;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// What the shared-memory front end has seen.
#[derive(Debug, Default)]
pub struct ShmCounters {
    /// Chunk requests answered.
    pub requests: AtomicU64,
    /// Chunks stored.
    pub stored: AtomicU64,
    /// Chunks refused (with the status they were answered with).
    pub rejected: AtomicU64,
}

/// A running shared-memory front end.
pub struct ShmFrontEnd {
    /// Its counters.
    pub counters: Arc<ShmCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<(), ShmError>>>,
}

impl ShmFrontEnd {
    /// Stops the thread and returns how it ended.
    pub fn stop(mut self) -> Result<(), ShmError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(ShmError("the shared-memory thread panicked".into())),
            None => Ok(()),
        }
    }
}

impl Drop for ShmFrontEnd {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Answers one request: decode, insert through the handle, reply with the gRPC status.
fn answer(
    handle: &MemoryHandle,
    rt: &tokio::runtime::Handle,
    bytes: &[u8],
    counters: &ShmCounters,
) -> pb::ShmReply {
    counters.requests.fetch_add(1, Ordering::Relaxed);
    let reply = match pb::Chunk::decode(bytes) {
        Err(e) => pb::ShmReply {
            code: tonic::Code::InvalidArgument as i32,
            message: format!("undecodable hec.v1.Chunk ({} bytes): {e}", bytes.len()),
            ack: None,
        },
        Ok(chunk) => {
            let (traj, first) = (chunk.trajectory, chunk.first_step);
            match rt.block_on(handle.insert(chunk.into())) {
                Ok(a) => pb::ShmReply {
                    code: 0,
                    message: String::new(),
                    ack: Some(pb::PushAck {
                        trajectory: traj,
                        first_step: first,
                        stored: a.stored as u32,
                        size: a.size as u64,
                    }),
                },
                Err(e) => {
                    let s = status_of(e);
                    pb::ShmReply {
                        code: s.code() as i32,
                        message: s.message().to_string(),
                        ack: None,
                    }
                }
            }
        }
    };
    if reply.code == 0 {
        counters.stored.fetch_add(1, Ordering::Relaxed);
    } else {
        counters.rejected.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(code = reply.code, message = %reply.message, "shm chunk refused");
    }
    reply
}

/// Starts serving chunks over shared memory in `namespace`, on a thread of its own, inserting
/// through `handle` (whose runtime is `rt`). Returns once the iceoryx2 services are open.
pub fn serve(
    handle: MemoryHandle,
    namespace: &str,
    rt: tokio::runtime::Handle,
) -> Result<ShmFrontEnd, ShmError> {
    let names = Names::new(namespace)?;
    let counters = Arc::new(ShmCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let thread = {
        let (counters, stop) = (counters.clone(), stop.clone());
        std::thread::Builder::new()
            .name("hec-shm-ingest".into())
            .spawn(move || {
                let server = match ChunkServer::open(&names) {
                    Ok(s) => {
                        let _ = ready_tx.send(Ok(()));
                        s
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return Ok(());
                    }
                };
                tracing::info!(service = %names.chunks, "memory serving chunks over shared memory");
                while !stop.load(Ordering::Relaxed) {
                    server.serve_once(Duration::from_millis(100), |bytes| {
                        answer(&handle, &rt, bytes, &counters)
                    })?;
                }
                Ok(())
            })
            .map_err(|e| ShmError(format!("spawning the shared-memory thread: {e}")))?
    };
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(ShmFrontEnd {
            counters,
            stop,
            thread: Some(thread),
        }),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(ShmError("the shared-memory thread ended at start".into())),
    }
}
