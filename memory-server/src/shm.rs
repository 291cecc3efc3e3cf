//! The memory's shared-memory front end: an iceoryx2 request-response server on a thread of
//! its own, woken by a WaitSet, feeding every chunk into the same [`MemoryHandle`] as gRPC.
//! A chunk gets the status code and message it would get over gRPC (see [`status_of`]).

use crate::grpc::status_of;
use crate::service::MemoryHandle;
use hec_proto::shm::{ChunkServer, Names, ShmError};
use hec_proto::v1 as pb;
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
    done: std::sync::mpsc::Receiver<()>,
    thread: Option<std::thread::JoinHandle<Result<(), ShmError>>>,
}

impl ShmFrontEnd {
    /// Stops the thread and returns how it ended. A thread held inside an insert (the rate
    /// limiter holds inserts back while no learner samples) is given a second, then left to
    /// end with the process: that chunk was never acknowledged.
    pub fn stop(mut self) -> Result<(), ShmError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.done.recv_timeout(Duration::from_secs(1)) {
            Ok(()) | Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                tracing::warn!("the shared-memory thread is held inside an insert; leaving it");
                return Ok(());
            }
        }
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

/// Answers one round of requests: decode each, insert the decodable ones through the handle
/// in one pipelined batch (order kept), and reply to each with its gRPC status as soon as it
/// is settled.
fn answer(
    handle: &MemoryHandle,
    rt: &tokio::runtime::Handle,
    round: &[&[u8]],
    respond: &mut dyn FnMut(usize, pb::ShmReply),
    counters: &ShmCounters,
) {
    counters
        .requests
        .fetch_add(round.len() as u64, Ordering::Relaxed);
    let settle = |i: usize, r: pb::ShmReply| {
        if r.code == 0 {
            counters.stored.fetch_add(1, Ordering::Relaxed);
        } else {
            counters.rejected.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(code = r.code, message = %r.message, "shm chunk refused");
        }
        respond(i, r);
    };
    // Decoded one by one as the memory takes them (the next is decoded while the last is
    // stored); an undecodable one is answered at once. For each chunk sent to the memory:
    // its request index, trajectory and first step.
    let heads = std::cell::RefCell::new(Vec::with_capacity(round.len()));
    let settle = std::cell::RefCell::new(settle);
    let chunks = round.iter().enumerate().filter_map(|(i, bytes)| {
        let decoded = hec_proto::wire::decode_chunk(bytes)
            .map(|c| ((i, c.trajectory, c.first_step), c))
            .map_err(|e| e.0);
        match decoded {
            Ok((head, c)) => {
                heads.borrow_mut().push(head);
                Some(c)
            }
            Err(message) => {
                (settle.borrow_mut())(
                    i,
                    pb::ShmReply {
                        code: tonic::Code::InvalidArgument as i32,
                        message,
                        ack: None,
                    },
                );
                None
            }
        }
    });
    rt.block_on(handle.insert_all_with(chunks, |k, result| {
        let (i, traj, first) = heads.borrow()[k];
        let reply = match result {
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
        };
        (settle.borrow_mut())(i, reply);
    }));
}

/// Starts serving chunks over shared memory in `namespace` for up to `clients` actor senders
/// (one per environment loop), on a thread of its own, inserting through `handle` (whose
/// runtime is `rt`). Returns once the iceoryx2 services are open.
pub fn serve(
    handle: MemoryHandle,
    namespace: &str,
    clients: usize,
    rt: tokio::runtime::Handle,
) -> Result<ShmFrontEnd, ShmError> {
    let names = Names::new(namespace)?;
    let counters = Arc::new(ShmCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (done_tx, done) = std::sync::mpsc::channel();
    let thread = {
        let (counters, stop) = (counters.clone(), stop.clone());
        std::thread::Builder::new()
            .name("hec-shm-ingest".into())
            .spawn(move || {
                let server = match ChunkServer::open(&names, clients) {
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
                let result = (|| {
                    while !stop.load(Ordering::Relaxed) {
                        server.serve_once(Duration::from_millis(100), |round, respond| {
                            answer(&handle, &rt, round, respond, &counters)
                        })?;
                    }
                    Ok(())
                })();
                let _ = done_tx.send(());
                result
            })
            .map_err(|e| ShmError(format!("spawning the shared-memory thread: {e}")))?
    };
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(ShmFrontEnd {
            counters,
            stop,
            done,
            thread: Some(thread),
        }),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(ShmError("the shared-memory thread ended at start".into())),
    }
}
