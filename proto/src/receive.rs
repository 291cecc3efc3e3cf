//! What a server takes in while a request is still arriving: a size limit per method, a
//! deadline for each message, and a budget for the bytes of all messages being received at
//! once, so that clients who declare large messages and stall cannot pin the server's memory.
//!
//! [`ReceiveLayer`] wraps every request body of a server. It follows the gRPC framing of the
//! body (a 5-byte header: compressed flag and big-endian length, then the message) and:
//!
//! - refuses a message whose declared length is over its method's limit as soon as its header
//!   arrives (`RESOURCE_EXHAUSTED`): [`LARGE_METHODS`] carry data and may send
//!   [`ReceiveLimits::max_message`] bytes, every other method (queries, sampling requests,
//!   health, reflection) [`ReceiveLimits::max_query_message`];
//! - fails a message that has not arrived in full within [`ReceiveLimits::message_timeout`]
//!   of time spent waiting for the client's bytes (`DEADLINE_EXCEEDED`; time the server
//!   itself spends not reading, under back-pressure, does not count);
//! - charges every received byte of a message to the server's budget until the message has
//!   been handed on (tonic asks for more, or the call ends). A message whose declared length
//!   cannot fit beside what the other calls hold and have not stalled on is refused at its
//!   header, before its body flows. When a frame would take the budget over
//!   [`ReceiveLimits::max_receiving`], the messages that have received nothing for
//!   [`STALLED`] are failed first, oldest first (`RESOURCE_EXHAUSTED`), so a stalled client
//!   loses its call rather than an active one; if that does not free enough, the call whose
//!   frame did not fit is failed instead.
//!
//! The layer also counts each connection's open calls, which the accept loop uses to close
//! connections that stay idle ([`crate::accept::ConnectionLimits::idle`]). Everything it
//! refuses is counted in [`RECEIVE`].

use crate::accept::{Activity, CallGuard, ConnInfo};
use bytes::Bytes;
use http_body::{Body as HttpBody, Frame, SizeHint};
use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};
use std::time::{Duration, Instant};
use tonic::body::Body;
use tonic::transport::server::TlsConnectInfo;
use tonic::Status;

/// Methods whose requests carry data (chunks, parameter sets): they may send messages of
/// [`ReceiveLimits::max_message`] bytes.
pub const LARGE_METHODS: &[&str] = &[
    "/hec.v1.Memory/Insert",
    "/hec.v1.Memory/Push",
    "/hec.v1.Memory/PushBatch",
    "/hec.v1.Memory/Replan",
];

/// A partial message that has received nothing for this long may be failed to make room for
/// others when the receive budget is full.
pub const STALLED: Duration = Duration::from_secs(1);

/// Limits on the requests a server is receiving.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReceiveLimits {
    /// Largest message of the [`LARGE_METHODS`].
    pub max_message: usize,
    /// Largest message of every other method.
    pub max_query_message: usize,
    /// Bytes of request messages received and not yet handed on, over all calls at once.
    pub max_receiving: usize,
    /// How long the server waits for the rest of a message once its first byte arrived.
    pub message_timeout: Duration,
}

impl Default for ReceiveLimits {
    fn default() -> Self {
        Self {
            max_message: crate::MAX_MESSAGE_BYTES,
            max_query_message: 1 << 20,
            max_receiving: crate::MAX_MESSAGE_BYTES,
            message_timeout: Duration::from_secs(20),
        }
    }
}

impl ReceiveLimits {
    /// The limit of a message of `path` (`/package.Service/Method`).
    pub fn limit_of(&self, path: &str) -> usize {
        if LARGE_METHODS.contains(&path) {
            self.max_message
        } else {
            self.max_query_message
        }
    }
}

/// What the receive layers of this process refused.
#[derive(Debug, Default)]
pub struct ReceiveStats {
    /// Bytes of request messages being received now (all servers of the process).
    pub receiving_bytes: AtomicUsize,
    /// Messages refused because their declared length was over their method's limit.
    pub too_large: AtomicU64,
    /// Calls failed because the receive budget was full.
    pub over_budget: AtomicU64,
    /// Stalled messages failed to make room in a full budget.
    pub evicted: AtomicU64,
    /// Messages that did not arrive within the message timeout.
    pub timed_out: AtomicU64,
}

/// The counters of every receive layer in this process.
pub static RECEIVE: ReceiveStats = ReceiveStats {
    receiving_bytes: AtomicUsize::new(0),
    too_large: AtomicU64::new(0),
    over_budget: AtomicU64::new(0),
    evicted: AtomicU64::new(0),
    timed_out: AtomicU64::new(0),
};

/// One call's share of the budget.
#[derive(Debug)]
struct Share {
    bytes: usize,
    /// The call is in the middle of a message (only such calls can be evicted).
    partial: bool,
    last: Instant,
    evicted: bool,
    waker: Option<Waker>,
}

#[derive(Debug, Default)]
struct Ledger {
    total: usize,
    next: u64,
    shares: HashMap<u64, Share>,
}

/// The bytes a server is receiving, and who holds them.
#[derive(Debug)]
struct Budget {
    cap: usize,
    ledger: Mutex<Ledger>,
}

enum Charge {
    Ok,
    /// This call was evicted earlier.
    Evicted,
    /// The frame did not fit.
    Full(usize),
}

impl Budget {
    fn ledger(&self) -> std::sync::MutexGuard<'_, Ledger> {
        self.ledger.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn open(&self) -> u64 {
        let mut l = self.ledger();
        l.next += 1;
        let id = l.next;
        l.shares.insert(
            id,
            Share {
                bytes: 0,
                partial: false,
                last: Instant::now(),
                evicted: false,
                waker: None,
            },
        );
        id
    }

    /// Gives back `release` bytes of `id` (messages handed on), then charges `add` more;
    /// `progressed`: bytes arrived (the call is not stalled).
    fn charge(
        &self,
        id: u64,
        release: usize,
        add: usize,
        partial: bool,
        progressed: bool,
        now: Instant,
    ) -> Charge {
        let mut l = self.ledger();
        let l = &mut *l;
        let Some(me) = l.shares.get_mut(&id) else {
            return Charge::Evicted;
        };
        if me.evicted {
            return Charge::Evicted;
        }
        let release = release.min(me.bytes);
        me.bytes = me.bytes - release + add;
        me.partial = partial;
        if progressed {
            me.last = now;
        }
        l.total = l.total - release + add;
        RECEIVE.receiving_bytes.fetch_add(add, Ordering::Relaxed);
        RECEIVE
            .receiving_bytes
            .fetch_sub(release, Ordering::Relaxed);
        if l.total <= self.cap {
            return Charge::Ok;
        }
        let mut stalled: Vec<(Instant, u64)> = l
            .shares
            .iter()
            .filter(|(&k, s)| {
                k != id && s.partial && !s.evicted && s.bytes > 0 && now - s.last >= STALLED
            })
            .map(|(&k, s)| (s.last, k))
            .collect();
        stalled.sort_unstable();
        for (_, k) in stalled {
            if l.total <= self.cap {
                break;
            }
            let s = l.shares.get_mut(&k).expect("listed");
            s.evicted = true;
            l.total -= s.bytes;
            RECEIVE
                .receiving_bytes
                .fetch_sub(s.bytes, Ordering::Relaxed);
            s.bytes = 0;
            RECEIVE.evicted.fetch_add(1, Ordering::Relaxed);
            if let Some(w) = s.waker.take() {
                w.wake();
            }
        }
        if l.total <= self.cap {
            return Charge::Ok;
        }
        let total = l.total;
        let me = l.shares.get_mut(&id).expect("present");
        l.total -= me.bytes;
        RECEIVE
            .receiving_bytes
            .fetch_sub(me.bytes, Ordering::Relaxed);
        me.bytes = 0;
        me.evicted = true;
        Charge::Full(total)
    }

    /// Whether a message of `declared` bytes of `id` can be received beside what the other
    /// calls are receiving and have not stalled on (stalled ones can be evicted for it).
    fn admits(&self, id: u64, declared: usize, now: Instant) -> bool {
        let l = self.ledger();
        if l.total + declared <= self.cap {
            return true;
        }
        let held: usize = l
            .shares
            .iter()
            .filter(|(&k, s)| k != id && !(s.partial && now - s.last >= STALLED))
            .map(|(_, s)| s.bytes)
            .sum();
        held + declared <= self.cap
    }

    /// Whether `id` was evicted; if not, `waker` wakes it when it is.
    fn wait(&self, id: u64, waker: &Waker) -> bool {
        let mut l = self.ledger();
        match l.shares.get_mut(&id) {
            Some(s) if !s.evicted => {
                if !s.waker.as_ref().is_some_and(|w| w.will_wake(waker)) {
                    s.waker = Some(waker.clone());
                }
                false
            }
            _ => true,
        }
    }

    fn close(&self, id: u64) {
        let mut l = self.ledger();
        if let Some(s) = l.shares.remove(&id) {
            l.total -= s.bytes;
            RECEIVE
                .receiving_bytes
                .fetch_sub(s.bytes, Ordering::Relaxed);
        }
    }
}

/// The [`tower_layer::Layer`] of a server's receive limits (one budget per layer).
#[derive(Clone, Debug)]
pub struct ReceiveLayer {
    limits: ReceiveLimits,
    budget: Arc<Budget>,
}

impl ReceiveLayer {
    /// A layer with its own budget of `limits.max_receiving` bytes.
    pub fn new(limits: ReceiveLimits) -> Self {
        Self {
            limits,
            budget: Arc::new(Budget {
                cap: limits.max_receiving,
                ledger: Mutex::new(Ledger::default()),
            }),
        }
    }
}

impl<S> tower_layer::Layer<S> for ReceiveLayer {
    type Service = Receive<S>;

    fn layer(&self, inner: S) -> Receive<S> {
        Receive {
            inner,
            layer: self.clone(),
        }
    }
}

/// The service of [`ReceiveLayer`].
#[derive(Clone, Debug)]
pub struct Receive<S> {
    inner: S,
    layer: ReceiveLayer,
}

fn activity_of(req: &http::Request<Body>) -> Option<Arc<Activity>> {
    let ext = req.extensions();
    ext.get::<ConnInfo>()
        .map(|c| c.activity.clone())
        .or_else(|| {
            ext.get::<TlsConnectInfo<ConnInfo>>()
                .map(|c| c.get_ref().activity.clone())
        })
}

impl<S> tonic::codegen::Service<http::Request<Body>> for Receive<S>
where
    S: tonic::codegen::Service<http::Request<Body>, Response = http::Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<Body>) -> Self::Future {
        let guard = activity_of(&req).map(CallGuard::new);
        let limits = &self.layer.limits;
        let path = req.uri().path();
        let limit = limits.limit_of(path);
        // A cheap copy (the path's bytes are shared): named only in error messages.
        let uri = req.uri().clone();
        let budget = self.layer.budget.clone();
        let id = budget.open();
        let timeout = limits.message_timeout;
        let req = req.map(|inner| {
            Body::new(Metered {
                inner,
                budget,
                id,
                uri,
                limit,
                timeout,
                header: [0; 5],
                have: 0,
                left: 0,
                partial: 0,
                done: 0,
                waited: Duration::ZERO,
                pending_since: None,
                deadline: None,
                failed: false,
            })
        });
        let fut = self.inner.call(req);
        Box::pin(async move {
            let res = fut.await?;
            Ok(match guard {
                Some(guard) => res.map(|inner| {
                    Body::new(Tracked {
                        inner,
                        _guard: guard,
                    })
                }),
                None => res,
            })
        })
    }
}

/// A response body that keeps its call counted as open until it ends.
struct Tracked {
    inner: Body,
    _guard: CallGuard,
}

impl HttpBody for Tracked {
    type Data = Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        Pin::new(&mut self.inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// A request body under [`ReceiveLimits`].
struct Metered {
    inner: Body,
    budget: Arc<Budget>,
    id: u64,
    uri: http::Uri,
    limit: usize,
    timeout: Duration,
    /// Header bytes of the message being received (`have` of 5).
    header: [u8; 5],
    have: usize,
    /// Bytes of the message's body still to come (once the header is complete).
    left: usize,
    /// Bytes charged for the message being received (its body bytes so far; headers are not
    /// charged, so a message of the largest size fits a budget of that size).
    partial: usize,
    /// Bytes charged for messages received in full and not yet handed on.
    done: usize,
    /// Time spent waiting for the client's bytes during this message.
    waited: Duration,
    pending_since: Option<Instant>,
    deadline: Option<Pin<Box<tokio::time::Sleep>>>,
    failed: bool,
}

impl Metered {
    /// The call's method (`/package.Service/Method`), cut to 80 characters for messages.
    fn method(&self) -> String {
        self.uri.path().chars().take(80).collect()
    }

    fn in_message(&self) -> bool {
        self.have > 0
    }

    /// Follows the framing through `data`; an error for a message over the limit. Returns the
    /// largest length declared by a header that `data` completed (0: none).
    fn follow(&mut self, mut data: &[u8]) -> Result<usize, Status> {
        let mut declared = 0;
        while !data.is_empty() {
            if self.have < 5 {
                if self.have == 0 {
                    self.waited = Duration::ZERO;
                }
                let take = (5 - self.have).min(data.len());
                self.header[self.have..self.have + take].copy_from_slice(&data[..take]);
                self.have += take;
                data = &data[take..];
                if self.have == 5 {
                    let len = u32::from_be_bytes([
                        self.header[1],
                        self.header[2],
                        self.header[3],
                        self.header[4],
                    ]) as usize;
                    if len > self.limit {
                        RECEIVE.too_large.fetch_add(1, Ordering::Relaxed);
                        return Err(Status::resource_exhausted(format!(
                            "a {len}-byte message is over the {}-byte limit of {}",
                            self.limit,
                            self.method()
                        )));
                    }
                    self.left = len;
                    declared = declared.max(len);
                }
            } else {
                let take = self.left.min(data.len());
                self.left -= take;
                self.partial += take;
                data = &data[take..];
            }
            if self.have == 5 && self.left == 0 {
                self.have = 0;
                self.done += std::mem::take(&mut self.partial);
            }
        }
        Ok(declared)
    }

    fn fail(&mut self, status: Status) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        self.failed = true;
        self.deadline = None;
        self.budget.close(self.id);
        Poll::Ready(Some(Err(status)))
    }

    fn evicted(&self) -> Status {
        Status::resource_exhausted(format!(
            "the server is receiving too many request bytes at once and this call's message had stalled for over {STALLED:?}; retry"
        ))
    }
}

impl HttpBody for Metered {
    type Data = Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        let this = &mut *self;
        if this.failed {
            return Poll::Ready(None);
        }
        // Whatever was received in full before this poll has been handed on.
        let release = std::mem::take(&mut this.done);
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                let now = Instant::now();
                if let Some(t) = this.pending_since.take() {
                    this.waited += now - t;
                }
                let before = this.partial + this.done;
                if let Some(data) = frame.data_ref() {
                    match this.follow(data) {
                        Err(e) => return this.fail(e),
                        Ok(declared)
                            if declared > 0 && !this.budget.admits(this.id, declared, now) =>
                        {
                            RECEIVE.over_budget.fetch_add(1, Ordering::Relaxed);
                            let cap = this.budget.cap;
                            return this.fail(Status::resource_exhausted(format!(
                                "a {declared}-byte message does not fit beside the requests the server is receiving now (limit {} MiB); retry",
                                cap >> 20
                            )));
                        }
                        Ok(_) => {}
                    }
                }
                let added = this.partial + this.done - before;
                let progressed = frame.data_ref().is_some_and(|d| !d.is_empty());
                match this.budget.charge(
                    this.id,
                    release,
                    added,
                    this.in_message(),
                    progressed,
                    now,
                ) {
                    Charge::Ok => {}
                    Charge::Evicted => {
                        let e = this.evicted();
                        return this.fail(e);
                    }
                    Charge::Full(total) => {
                        RECEIVE.over_budget.fetch_add(1, Ordering::Relaxed);
                        let cap = this.budget.cap;
                        return this.fail(Status::resource_exhausted(format!(
                            "the server is receiving {} MiB of requests at once, over its limit of {} MiB; retry",
                            total >> 20,
                            cap >> 20
                        )));
                    }
                }
                if !this.in_message() {
                    this.deadline = None;
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(other) => {
                if other.is_none() {
                    this.budget.close(this.id);
                } else {
                    this.budget
                        .charge(this.id, release, 0, false, false, Instant::now());
                }
                Poll::Ready(other)
            }
            Poll::Pending => {
                if release > 0 {
                    this.budget.charge(
                        this.id,
                        release,
                        0,
                        this.in_message(),
                        false,
                        Instant::now(),
                    );
                }
                if !this.in_message() {
                    return Poll::Pending;
                }
                if this.budget.wait(this.id, cx.waker()) {
                    let e = this.evicted();
                    return this.fail(e);
                }
                let now = Instant::now();
                let since = *this.pending_since.get_or_insert(now);
                let at = since + this.timeout.saturating_sub(this.waited);
                let sleep = this
                    .deadline
                    .get_or_insert_with(|| Box::pin(tokio::time::sleep_until(at.into())));
                if sleep.deadline() != at.into() {
                    sleep.as_mut().reset(at.into());
                }
                if sleep.as_mut().poll(cx).is_ready() {
                    RECEIVE.timed_out.fetch_add(1, Ordering::Relaxed);
                    let t = this.timeout;
                    return this.fail(Status::deadline_exceeded(format!(
                        "a request message of {} was not received in full within {t:?}",
                        this.method()
                    )));
                }
                Poll::Pending
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.failed || self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

impl Drop for Metered {
    fn drop(&mut self) {
        self.budget.close(self.id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_by_method() {
        let l = ReceiveLimits::default();
        assert_eq!(l.limit_of("/hec.v1.Memory/Insert"), l.max_message);
        assert_eq!(l.limit_of("/hec.v1.Memory/Nearest"), l.max_query_message);
        assert_eq!(l.limit_of("/grpc.health.v1.Health/Check"), 1 << 20);
    }

    #[test]
    fn budget_evicts_stalled_before_refusing() {
        let b = Budget {
            cap: 100,
            ledger: Mutex::new(Ledger::default()),
        };
        let t0 = Instant::now();
        let stalled = b.open();
        let active = b.open();
        assert!(matches!(
            b.charge(stalled, 0, 80, true, true, t0),
            Charge::Ok
        ));
        // Not stalled yet: the newcomer does not fit.
        let t1 = t0 + Duration::from_millis(10);
        assert!(matches!(
            b.charge(active, 0, 40, true, true, t1),
            Charge::Full(120)
        ));
        let again = b.open();
        let t2 = t0 + STALLED + Duration::from_millis(1);
        assert!(matches!(b.charge(again, 0, 40, true, true, t2), Charge::Ok));
        assert!(matches!(
            b.charge(stalled, 0, 1, true, true, t2),
            Charge::Evicted
        ));
        assert_eq!(b.ledger().total, 40);
        b.close(again);
        b.close(stalled);
        b.close(active);
        assert_eq!(b.ledger().total, 0);
        assert!(b.ledger().shares.is_empty());
    }
}
