//! The servers' accept loop: TCP_NODELAY on every connection, a cap on open connections, a
//! deadline for a client's first bytes, and closing of connections that hold no call for
//! [`ConnectionLimits::idle`], so that sockets that never speak, or spoke once and stay open,
//! cannot hold the process's file descriptors.
//!
//! A connection is handed to the gRPC server only once the client has sent the 24 bytes an
//! HTTP/2 client sends first (its preface; with TLS, the start of its hello) within
//! [`ConnectionLimits::first_bytes`]; one that has not is closed. Past
//! [`ConnectionLimits::max_connections`] open connections, a new one is closed as soon as it
//! is accepted. A connection's open calls are counted by [`crate::receive::ReceiveLayer`]
//! (through [`ConnInfo`]); one with none open for `idle` is closed (keepalive pings do not
//! count as activity). All of it is counted in [`CONNECTIONS`].

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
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
    /// A connection with no call open for this long is closed.
    pub idle: Duration,
    /// Open connections from one client IP address at most, so that one client cannot take
    /// every connection of the server from the others.
    pub max_per_address: usize,
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        Self {
            max_connections: 4096,
            first_bytes: Duration::from_secs(5),
            idle: Duration::from_secs(120),
            max_per_address: 1024,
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
    /// Connections closed after `idle` with no call open.
    pub idle: AtomicU64,
    /// Connections closed at once because their address held `max_per_address` already.
    pub refused_per_address: AtomicU64,
    /// Accepts that failed (out of file descriptors, a connection reset before accept).
    pub accept_failed: AtomicU64,
}

/// The counters of every accept loop in this process.
pub static CONNECTIONS: ConnectionStats = ConnectionStats {
    open: AtomicUsize::new(0),
    accepted: AtomicU64::new(0),
    refused: AtomicU64::new(0),
    silent: AtomicU64::new(0),
    idle: AtomicU64::new(0),
    refused_per_address: AtomicU64::new(0),
    accept_failed: AtomicU64::new(0),
};

/// When this process's clock started, for [`Activity`]'s timestamps.
fn epoch() -> Instant {
    static EPOCH: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// The calls of one connection: how many are open, and when the last one ended.
#[derive(Debug)]
pub struct Activity {
    open: AtomicUsize,
    /// Microseconds since [`epoch`] at which the connection last had a call end (or was
    /// accepted).
    last: AtomicU64,
}

impl Activity {
    fn new() -> Self {
        let a = Self {
            open: AtomicUsize::new(0),
            last: AtomicU64::new(0),
        };
        a.touch();
        a
    }

    fn touch(&self) {
        self.last
            .store(epoch().elapsed().as_micros() as u64, Ordering::Relaxed);
    }

    /// When the connection became idle; `None` while a call is open.
    fn idle_since(&self) -> Option<Instant> {
        (self.open.load(Ordering::Acquire) == 0)
            .then(|| epoch() + Duration::from_micros(self.last.load(Ordering::Relaxed)))
    }
}

/// Counts one call of a connection as open while it lives.
#[derive(Debug)]
pub struct CallGuard(Arc<Activity>);

impl CallGuard {
    /// Counts a call of the connection of `activity` as open.
    pub fn new(activity: Arc<Activity>) -> Self {
        activity.open.fetch_add(1, Ordering::AcqRel);
        Self(activity)
    }
}

impl Drop for CallGuard {
    fn drop(&mut self) {
        self.0.touch();
        self.0.open.fetch_sub(1, Ordering::AcqRel);
    }
}

/// What a request knows of its connection (in the request's extensions): the TCP addresses
/// and the connection's [`Activity`].
#[derive(Clone, Debug)]
pub struct ConnInfo {
    /// The TCP connection's addresses.
    pub tcp: TcpConnectInfo,
    pub(crate) activity: Arc<Activity>,
}

/// Open connections of one server per client address.
type PerAddress = Arc<std::sync::Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>;

/// One open connection of one server (its own count, which its cap applies to, and its
/// address's) and of [`CONNECTIONS`]; released when dropped.
#[derive(Debug)]
struct Slot {
    open: Arc<AtomicUsize>,
    per_address: PerAddress,
    ip: std::net::IpAddr,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.open.fetch_sub(1, Ordering::Relaxed);
        CONNECTIONS.open.fetch_sub(1, Ordering::Relaxed);
        let mut map = self.per_address.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = map.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                map.remove(&self.ip);
            }
        }
    }
}

/// An accepted connection that counts as open until it is dropped.
#[derive(Debug)]
pub struct Guarded {
    stream: TcpStream,
    _slot: Slot,
    activity: Arc<Activity>,
    idle: Duration,
    timer: Option<Pin<Box<tokio::time::Sleep>>>,
    closed_idle: bool,
}

impl Guarded {
    /// Whether the connection has been idle for `idle`; if not, arms the timer to look again.
    fn idle_out(&mut self, cx: &mut Context<'_>) -> bool {
        loop {
            let now = Instant::now();
            let at = match self.activity.idle_since() {
                Some(since) if now >= since + self.idle => return true,
                Some(since) => since + self.idle,
                // A call is open: look again in `idle` unless a look is already due.
                None => match &self.timer {
                    Some(t) if t.deadline().into_std() > now => return false,
                    _ => now + self.idle,
                },
            };
            let timer = self
                .timer
                .get_or_insert_with(|| Box::pin(tokio::time::sleep_until(at.into())));
            if timer.deadline().into_std() != at {
                timer.as_mut().reset(at.into());
            }
            if timer.as_mut().poll(cx).is_pending() {
                return false;
            }
        }
    }
}

impl AsyncRead for Guarded {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if self.closed_idle {
            return Poll::Ready(Ok(()));
        }
        let read = Pin::new(&mut self.stream).poll_read(cx, buf);
        if read.is_pending() && self.idle_out(cx) {
            // End of stream: the HTTP/2 connection ends and the socket is closed.
            CONNECTIONS.idle.fetch_add(1, Ordering::Relaxed);
            self.closed_idle = true;
            return Poll::Ready(Ok(()));
        }
        read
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
    type ConnectInfo = ConnInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        ConnInfo {
            tcp: self.stream.connect_info(),
            activity: self.activity.clone(),
        }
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
    let per_address = PerAddress::default();
    tokio::spawn(async move {
        // Accept failures come in bursts (out of file descriptors: every accept fails until
        // a connection closes): one line per burst, at most every 5 s, with the count.
        let mut failed_since_said = 0u64;
        let mut said_at: Option<tokio::time::Instant> = None;
        loop {
            let accepted = tokio::select! {
                a = listener.accept() => a,
                _ = tx.closed() => return,
            };
            let (stream, peer) = match accepted {
                Ok(a) => a,
                Err(e) => {
                    CONNECTIONS.accept_failed.fetch_add(1, Ordering::Relaxed);
                    failed_since_said += 1;
                    if said_at.is_none_or(|at| at.elapsed() >= Duration::from_secs(5)) {
                        tracing::warn!(
                            error = %e,
                            failed = failed_since_said,
                            "accept failed (out of file descriptors, or a connection reset before accept); going on"
                        );
                        failed_since_said = 0;
                        said_at = Some(tokio::time::Instant::now());
                    }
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
            let ip = peer.ip();
            {
                let mut map = per_address.lock().unwrap_or_else(|e| e.into_inner());
                let n = map.entry(ip).or_insert(0);
                if *n >= limits.max_per_address {
                    drop(map);
                    CONNECTIONS
                        .refused_per_address
                        .fetch_add(1, Ordering::Relaxed);
                    drop(stream);
                    continue;
                }
                *n += 1;
            }
            open.fetch_add(1, Ordering::Relaxed);
            CONNECTIONS.open.fetch_add(1, Ordering::Relaxed);
            let slot = Slot {
                open: open.clone(),
                per_address: per_address.clone(),
                ip,
            };
            let _ = stream.set_nodelay(true);
            let tx = tx.clone();
            tokio::spawn(async move {
                match tokio::time::timeout(limits.first_bytes, first_bytes(&stream)).await {
                    Ok(true) => {
                        let _ = tx
                            .send(Ok(Guarded {
                                stream,
                                _slot: slot,
                                activity: Arc::new(Activity::new()),
                                idle: limits.idle,
                                timer: None,
                                closed_idle: false,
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
