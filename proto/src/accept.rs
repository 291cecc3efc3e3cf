//! The servers' accept loop: TCP_NODELAY on every connection, a cap on open connections, and
//! a deadline for a client's first bytes, so that sockets that never speak cannot hold the
//! process's file descriptors.
//!
//! A connection is handed to the gRPC server only once the client has sent the 24 bytes an
//! HTTP/2 client sends first (its preface; with TLS, the start of its hello) within
//! [`ConnectionLimits::first_bytes`]; one that has not is closed. Past
//! [`ConnectionLimits::max_connections`] open connections, a new one is closed as soon as it
//! is accepted. Both are counted in [`CONNECTIONS`].

use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// How many connections a server holds, and how long a new one may stay silent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConnectionLimits {
    /// Open connections of this server at most (accepted and not yet closed, silent ones
    /// included).
    pub max_connections: usize,
    /// How long a new connection may take to send its first 24 bytes.
    pub first_bytes: Duration,
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        Self {
            max_connections: 4096,
            first_bytes: Duration::from_secs(5),
        }
    }
}

/// What the accept loops of this process did.
#[derive(Debug, Default)]
pub struct ConnectionStats {
    /// Connections open now (all servers of the process).
    pub open: AtomicUsize,
    /// Connections accepted since start.
    pub accepted: AtomicU64,
    /// Connections closed at once because `max_connections` were open.
    pub refused: AtomicU64,
    /// Connections closed because their client sent nothing (or too little) in time.
    pub silent: AtomicU64,
}

/// The counters of every accept loop in this process.
pub static CONNECTIONS: ConnectionStats = ConnectionStats {
    open: AtomicUsize::new(0),
    accepted: AtomicU64::new(0),
    refused: AtomicU64::new(0),
    silent: AtomicU64::new(0),
};

/// One open connection of one server (its own count, which its cap applies to) and of
/// [`CONNECTIONS`]; released when dropped.
#[derive(Debug)]
struct Slot(Arc<AtomicUsize>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
        CONNECTIONS.open.fetch_sub(1, Ordering::Relaxed);
    }
}

/// An accepted connection that counts as open until it is dropped.
#[derive(Debug)]
pub struct Guarded {
    stream: TcpStream,
    _slot: Slot,
}

impl AsyncRead for Guarded {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for Guarded {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

impl Connected for Guarded {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

/// Bytes an HTTP/2 client sends before anything else (`PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`).
const PREFACE: usize = 24;

/// Waits until `s` has `PREFACE` bytes to read (without taking them) or the peer closed.
async fn first_bytes(s: &TcpStream) -> bool {
    let mut buf = [0u8; PREFACE];
    loop {
        match s.peek(&mut buf).await {
            Ok(0) | Err(_) => return false,
            Ok(n) if n >= PREFACE => return true,
            // Part of it: wait for more (peek returns at once while bytes are queued).
            Ok(_) => tokio::time::sleep(Duration::from_millis(5)).await,
        }
    }
}

/// Accepted connections of `listener` under `limits`, for `serve_with_incoming`. The accept
/// loop stops when the server drops the stream.
pub fn incoming(
    listener: TcpListener,
    limits: ConnectionLimits,
) -> tokio_stream::wrappers::ReceiverStream<io::Result<Guarded>> {
    let (tx, rx) = mpsc::channel::<io::Result<Guarded>>(64);
    let open = Arc::new(AtomicUsize::new(0));
    tokio::spawn(async move {
        loop {
            let accepted = tokio::select! {
                a = listener.accept() => a,
                _ = tx.closed() => return,
            };
            let stream = match accepted {
                Ok((s, _)) => s,
                Err(e) => {
                    // Out of file descriptors or a connection reset before accept: go on.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    continue;
                }
            };
            CONNECTIONS.accepted.fetch_add(1, Ordering::Relaxed);
            if open.load(Ordering::Relaxed) >= limits.max_connections {
                CONNECTIONS.refused.fetch_add(1, Ordering::Relaxed);
                drop(stream);
                continue;
            }
            open.fetch_add(1, Ordering::Relaxed);
            CONNECTIONS.open.fetch_add(1, Ordering::Relaxed);
            let slot = Slot(open.clone());
            let _ = stream.set_nodelay(true);
            let tx = tx.clone();
            tokio::spawn(async move {
                match tokio::time::timeout(limits.first_bytes, first_bytes(&stream)).await {
                    Ok(true) => {
                        let _ = tx
                            .send(Ok(Guarded {
                                stream,
                                _slot: slot,
                            }))
                            .await;
                    }
                    _ => {
                        CONNECTIONS.silent.fetch_add(1, Ordering::Relaxed);
                    }
                }
            });
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}
