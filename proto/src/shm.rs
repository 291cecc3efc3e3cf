//! The same-host transport: iceoryx2 shared memory.
//!
//! Three iceoryx2 services per namespace (`--shm-namespace`, so that several stacks can share
//! a host):
//!
//! - `hec/<ns>/chunks`, request-response `[u8] -> [u8]`: an actor loans a request in shared
//!   memory, encodes a `hec.v1.Chunk` into it in place and sends it; the memory server answers
//!   with a `hec.v1.ShmReply` carrying the status code and message the same chunk would get
//!   over gRPC. The payload is the protobuf encoding, so both transports share one decoder and
//!   one validator.
//! - `hec/<ns>/chunks-ready`, an event: actors notify it after each request so that the memory
//!   server's WaitSet wakes up instead of polling.
//! - `hec/<ns>/params`, publish-subscribe `[u8]`: the learner publishes every parameter
//!   snapshot (`hec.v1.ParamSet`); a history of one delivers the newest at once to a
//!   subscriber that joins late, and a safely overflowing one-slot buffer means a slow actor
//!   only ever sees the newest.
//!
//! Every type here owns its iceoryx2 node and ports and is meant to live on one thread: the
//! callers put each on a thread of its own (the memory server's WaitSet thread, the actor's
//! sender thread, the learner's publisher thread).

use crate::v1;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};
use prost::Message;
use std::collections::VecDeque;
use std::time::Duration;

/// Chunks in flight per actor sender before it waits for replies.
pub const MAX_IN_FLIGHT: usize = 16;
/// Actor senders (one per environment) that may connect to one memory server.
pub const MAX_CLIENTS: usize = 64;
/// Parameter subscribers (one per shm environment loop) per learner.
pub const MAX_PARAM_SUBSCRIBERS: usize = 64;

/// Largest encoded reply; longer messages are cut to fit.
pub const MAX_REPLY_BYTES: usize = 4096;

/// An upper bound of the encoded size of a chunk of `steps` steps with these dimensions.
pub fn chunk_bytes_bound(steps: usize, obs_dim: usize, action_dim: usize) -> usize {
    // Per step: obs and next_obs, actions and reward as f32; options, next options, masks and
    // versions as varints (at most 5, 5, 10, 10 bytes) and one flag byte; plus the field tags
    // and lengths of the whole message.
    128 + steps * (8 * obs_dim + 4 * action_dim + 4 + 31)
}

/// A failure of the shared-memory transport (iceoryx2's own error, rendered).
#[derive(Debug, thiserror::Error)]
#[error("shared memory: {0}")]
pub struct ShmError(pub String);

fn err<E: std::fmt::Debug>(what: &str) -> impl FnOnce(E) -> ShmError + '_ {
    move |e| ShmError(format!("{what}: {e:?}"))
}

/// The iceoryx2 service names of one namespace.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Names {
    /// Request-response service of chunk pushes.
    pub chunks: String,
    /// Event that wakes the memory server.
    pub ready: String,
    /// Publish-subscribe service of parameter snapshots.
    pub params: String,
}

impl Names {
    /// The names under `namespace`, which must be non-empty and made of ASCII letters, digits,
    /// `-`, `_` and `.`.
    pub fn new(namespace: &str) -> Result<Self, ShmError> {
        let ok = !namespace.is_empty()
            && namespace.len() <= 64
            && namespace
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if !ok {
            return Err(ShmError(format!(
                "namespace `{namespace}` must be 1 to 64 ASCII letters, digits, `-`, `_` or `.`"
            )));
        }
        Ok(Self {
            chunks: format!("hec/{namespace}/chunks"),
            ready: format!("hec/{namespace}/chunks-ready"),
            params: format!("hec/{namespace}/params"),
        })
    }
}

/// The encoded length of `msg`, refused when over the port's `max` bytes.
fn fitting_len(msg: &impl Message, max: usize, what: &str) -> Result<usize, ShmError> {
    let len = msg.encoded_len();
    if len > max {
        return Err(ShmError(format!(
            "{what} of {len} bytes is over this port's {max} byte limit"
        )));
    }
    Ok(len)
}

/// Encodes `msg` in place into a loaned payload of exactly its encoded length.
fn encode_into(msg: &impl Message, mut buf: &mut [u8], what: &str) -> Result<(), ShmError> {
    msg.encode(&mut buf)
        .map_err(|e| ShmError(format!("encoding a {what}: {e}")))
}

fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    let name = NodeName::new(name).map_err(err("node name"))?;
    NodeBuilder::new()
        .name(&name)
        // tokio owns SIGINT and SIGTERM in every hec process.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(err("creating the iceoryx2 node"))
}

fn service_name(s: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(s).map_err(err("service name"))
}

type ChunkService = request_response::PortFactory<ipc::Service, [u8], (), [u8], ()>;

fn chunk_service(node: &Node<ipc::Service>, names: &Names) -> Result<ChunkService, ShmError> {
    node.service_builder(&service_name(&names.chunks)?)
        .request_response::<[u8], [u8]>()
        .max_clients(MAX_CLIENTS)
        .max_servers(2)
        .max_nodes(MAX_CLIENTS + 8)
        .max_active_requests_per_client(MAX_IN_FLIGHT)
        .max_response_buffer_size(1)
        .max_loaned_requests(2)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .open_or_create()
        .map_err(err("opening the chunk service"))
}

fn ready_service(
    node: &Node<ipc::Service>,
    names: &Names,
) -> Result<event::PortFactory<ipc::Service>, ShmError> {
    node.service_builder(&service_name(&names.ready)?)
        .event()
        .max_notifiers(MAX_CLIENTS)
        .max_listeners(2)
        .max_nodes(MAX_CLIENTS + 8)
        .open_or_create()
        .map_err(err("opening the wake-up event"))
}

type ParamService = publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

fn param_service(node: &Node<ipc::Service>, names: &Names) -> Result<ParamService, ShmError> {
    node.service_builder(&service_name(&names.params)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(2)
        .max_subscribers(MAX_PARAM_SUBSCRIBERS)
        .max_nodes(MAX_PARAM_SUBSCRIBERS + 8)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err("opening the parameter service"))
}

/// The memory server's end of `chunks`: waits on a WaitSet and answers every request.
pub struct ChunkServer {
    _node: Node<ipc::Service>,
    server: iceoryx2::port::server::Server<ipc::Service, [u8], (), [u8], ()>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    waitset: WaitSet<ipc::Service>,
}

impl ChunkServer {
    /// Opens (or creates) the services of `names` and attaches the wake-up event.
    pub fn open(names: &Names) -> Result<Self, ShmError> {
        let node = node("hec-memory-server")?;
        let service = chunk_service(&node, names)?;
        let server = service
            .server_builder()
            .initial_max_slice_len(MAX_REPLY_BYTES)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(err("creating the chunk server port"))?;
        let listener = ready_service(&node, names)?
            .listener_builder()
            .create()
            .map_err(err("creating the wake-up listener"))?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(err("creating the WaitSet"))?;
        Ok(Self {
            _node: node,
            server,
            listener,
            waitset,
        })
    }

    /// Waits up to `timeout` for a wake-up (returns early when one arrives), then takes every
    /// pending request and calls `handle(all request payloads, respond)`, which must call
    /// `respond(index, reply)` once for each request (as soon as each is settled, so that an
    /// actor can send again while the rest of the round is processed). Requests left without a
    /// reply are dropped, which their actors see as lost. Returns the number answered.
    pub fn serve_once(
        &self,
        timeout: Duration,
        mut handle: impl FnMut(&[&[u8]], &mut dyn FnMut(usize, v1::ShmReply)),
    ) -> Result<usize, ShmError> {
        if !self
            .server
            .has_requests()
            .map_err(err("polling requests"))?
        {
            let guard = self
                .waitset
                .attach_notification(&self.listener)
                .map_err(err("attaching the wake-up event"))?;
            self.waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
                .map_err(err("waiting on the WaitSet"))?;
            drop(guard);
        }
        // Consume the notifications; the requests themselves are the truth.
        let _ = self.listener.try_wait(|_| {});
        // Take every request that is there before answering any: iceoryx2 hands out requests
        // connection by connection, so answering as they come would let one busy actor, which
        // refills its queue with every reply, starve the others. An actor has at most
        // MAX_IN_FLIGHT requests queued, so a round is bounded and every actor gets one.
        let mut round = Vec::new();
        loop {
            match self.server.receive() {
                Ok(Some(request)) => round.push(request),
                Ok(None) => break,
                // The round holds as many requests of every connection as iceoryx2 lends out.
                Err(iceoryx2::port::ReceiveError::ExceedsMaxBorrows) if !round.is_empty() => break,
                Err(e) => return Err(err("receiving a request")(e)),
            }
        }
        if round.is_empty() {
            return Ok(0);
        }
        let payloads: Vec<&[u8]> = round.iter().map(|r| r.payload()).collect();
        let mut answered = 0;
        let mut respond = |i: usize, mut reply: v1::ShmReply| {
            let Some(request) = round.get(i) else {
                return;
            };
            if reply.encoded_len() > MAX_REPLY_BYTES {
                let mut cut = MAX_REPLY_BYTES / 2;
                while !reply.message.is_char_boundary(cut) {
                    cut -= 1;
                }
                reply.message.truncate(cut);
            }
            let reply = reply.encode_to_vec();
            // An actor that went away meanwhile cannot take its reply: the failure is logged and
            // the actor, seeing its request disconnected, sends the chunk again.
            match request.loan_slice_uninit(reply.len()) {
                Ok(response) => {
                    if let Err(e) = response.write_from_slice(&reply).send() {
                        tracing::warn!(error = ?e, "shm reply not delivered");
                    }
                }
                Err(e) => tracing::warn!(error = ?e, "no shared memory for an shm reply"),
            }
            answered += 1;
        };
        handle(&payloads, &mut respond);
        Ok(answered)
    }
}

/// What happened to a chunk request.
#[derive(Debug)]
pub enum Outcome<T> {
    /// The server answered.
    Replied(T, v1::ShmReply),
    /// The server went away before answering: the request may or may not have been stored.
    Lost(T),
}

type Pending = iceoryx2::pending_response::PendingResponse<ipc::Service, [u8], (), [u8], ()>;

/// An actor's end of `chunks`.
pub struct ChunkClient<T> {
    _node: Node<ipc::Service>,
    client: iceoryx2::port::client::Client<ipc::Service, [u8], (), [u8], ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    in_flight: VecDeque<(Pending, T)>,
}

impl<T> ChunkClient<T> {
    /// Opens (or creates) the services of `names`, for chunks of at most `max_chunk_bytes`
    /// encoded (see [`chunk_bytes_bound`]). Each client preallocates
    /// `(MAX_IN_FLIGHT + 2) × max_chunk_bytes` of shared memory.
    pub fn open(names: &Names, max_chunk_bytes: usize) -> Result<Self, ShmError> {
        let node = node("hec-actor")?;
        let client = chunk_service(&node, names)?
            .client_builder()
            .initial_max_slice_len(max_chunk_bytes.clamp(64, crate::MAX_MESSAGE_BYTES))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(err("creating the chunk client port"))?;
        let notifier = ready_service(&node, names)?
            .notifier_builder()
            .create()
            .map_err(err("creating the wake-up notifier"))?;
        Ok(Self {
            _node: node,
            client,
            notifier,
            in_flight: VecDeque::new(),
        })
    }

    /// Requests sent and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// Sends `chunk`, remembering `tag` for its outcome. `Ok(false)`: no memory server is
    /// connected, nothing was sent (try again later). Fails when [`MAX_IN_FLIGHT`] requests are
    /// already in flight or the chunk is larger than the `max_chunk_bytes` it was opened with.
    pub fn send(&mut self, chunk: &v1::Chunk, tag: T) -> Result<bool, ShmError> {
        if self.in_flight.len() >= MAX_IN_FLIGHT {
            return Err(ShmError(format!(
                "{MAX_IN_FLIGHT} requests already in flight"
            )));
        }
        let len = fitting_len(chunk, self.client.initial_max_slice_len(), "chunk")?;
        let mut request = self
            .client
            .loan_slice(len)
            .map_err(err("loaning a request"))?;
        encode_into(chunk, request.payload_mut(), "chunk")?;
        let pending = request.send().map_err(err("sending a request"))?;
        if pending.number_of_server_connections() == 0 {
            return Ok(false);
        }
        let _ = self.notifier.notify();
        self.in_flight.push_back((pending, tag));
        Ok(true)
    }

    /// Collects the outcomes that are in, in the order the requests were sent: it stops at the
    /// oldest request still waiting, so outcomes never overtake one another.
    pub fn poll(&mut self) -> Result<Vec<Outcome<T>>, ShmError> {
        let mut out = Vec::new();
        while let Some((pending, _)) = self.in_flight.front() {
            // Read the connection state first: the server drops its side right after
            // replying, so a reply may land between the two reads, never after both.
            let connected = pending.is_connected();
            let reply = match pending.receive().map_err(err("receiving a reply"))? {
                Some(response) => Some(v1::ShmReply::decode(response.payload()).map_err(|e| {
                    ShmError(format!("undecodable reply from the memory server: {e}"))
                })?),
                None if connected => break,
                None => None,
            };
            let Some((_, tag)) = self.in_flight.pop_front() else {
                break;
            };
            out.push(match reply {
                Some(r) => Outcome::Replied(tag, r),
                None => Outcome::Lost(tag),
            });
        }
        Ok(out)
    }
}

/// The learner's end of `params`.
pub struct ParamPublisher {
    _node: Node<ipc::Service>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
}

impl ParamPublisher {
    /// Opens (or creates) the parameter service of `names` for snapshots of at most
    /// `max_bytes` encoded (a net's snapshots all have one size: pass that of the first).
    /// Preallocates `(MAX_PARAM_SUBSCRIBERS + 3) × max_bytes` of shared memory.
    pub fn open(names: &Names, max_bytes: usize) -> Result<Self, ShmError> {
        let node = node("hec-learner")?;
        let publisher = param_service(&node, names)?
            .publisher_builder()
            .initial_max_slice_len(max_bytes.clamp(64, crate::MAX_MESSAGE_BYTES))
            .allocation_strategy(AllocationStrategy::Static)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .max_loaned_samples(2)
            .create()
            .map_err(err("creating the parameter publisher"))?;
        Ok(Self {
            _node: node,
            publisher,
        })
    }

    /// Connects subscribers that joined since the last call and hands them the newest snapshot
    /// (iceoryx2 delivers history at connection time); call it every few tens of milliseconds.
    pub fn update_connections(&self) -> Result<(), ShmError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(err("connecting parameter subscribers"))
    }

    /// Publishes one snapshot; returns the number of subscribers it reached.
    pub fn publish(&self, params: &v1::ParamSet) -> Result<usize, ShmError> {
        let len = fitting_len(params, self.publisher.initial_max_slice_len(), "snapshot")?;
        let mut sample = self
            .publisher
            .loan_slice(len)
            .map_err(err("loaning a parameter sample"))?;
        encode_into(params, sample.payload_mut(), "snapshot")?;
        sample.send().map_err(err("publishing parameters"))
    }
}

/// An actor's end of `params`.
pub struct ParamSubscriber {
    _node: Node<ipc::Service>,
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
}

impl ParamSubscriber {
    /// Opens (or creates) the parameter service of `names`.
    pub fn open(names: &Names) -> Result<Self, ShmError> {
        let node = node("hec-actor-params")?;
        let subscriber = param_service(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(err("creating the parameter subscriber"))?;
        Ok(Self {
            _node: node,
            subscriber,
        })
    }

    /// The newest snapshot received since the last call, if any.
    pub fn latest(&self) -> Result<Option<v1::ParamSet>, ShmError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(err("receiving parameters"))?
        {
            newest = Some(
                v1::ParamSet::decode(sample.payload())
                    .map_err(|e| ShmError(format!("undecodable parameters: {e}")))?,
            );
        }
        Ok(newest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    fn names(test: &str) -> Names {
        Names::new(&format!("test-{}-{test}", std::process::id())).unwrap()
    }

    #[test]
    fn the_size_bound_holds_for_the_widest_values() {
        for (steps, obs, act) in [(1, 1, 1), (64, 104, 1), (1000, 30, 8), (17, 3, 2)] {
            let chunk = v1::Chunk {
                trajectory: u64::MAX,
                first_step: u32::MAX,
                obs_dim: u32::MAX,
                action_dim: u32::MAX,
                obs: crate::f32_bytes(&vec![f32::MAX; steps * obs]),
                actions: crate::f32_bytes(&vec![f32::MAX; steps * act]),
                rewards: crate::f32_bytes(&vec![f32::MAX; steps]),
                next_obs: crate::f32_bytes(&vec![f32::MAX; steps * obs]),
                options: vec![u32::MAX; steps],
                next_options: vec![u32::MAX; steps],
                next_masks: vec![u64::MAX; steps],
                flags: vec![0xff; steps],
                versions: vec![u64::MAX; steps],
            };
            assert!(chunk.encoded_len() <= chunk_bytes_bound(steps, obs, act));
        }
    }

    #[test]
    fn an_oversize_chunk_is_refused_before_sending() {
        let n = names("oversize");
        let mut c: ChunkClient<u32> = ChunkClient::open(&n, 1024).unwrap();
        let chunk = v1::Chunk {
            obs: vec![1; 4000],
            ..Default::default()
        };
        let e = c.send(&chunk, 0).unwrap_err();
        assert!(e.to_string().contains("byte limit"), "{e}");
    }

    #[test]
    fn namespaces_are_checked() {
        assert!(Names::new("").is_err());
        assert!(Names::new("a/b").is_err());
        assert!(Names::new("ok-1_2.3").is_ok());
    }

    #[test]
    fn without_a_server_nothing_is_sent() {
        let n = names("noserver");
        let mut c: ChunkClient<u32> = ChunkClient::open(&n, 8192).unwrap();
        assert!(!c.send(&v1::Chunk::default(), 1).unwrap());
        assert_eq!(c.in_flight(), 0);
    }

    #[test]
    fn chunks_round_trip_with_replies_in_order() {
        let n = names("roundtrip");
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let server = {
            let (n, stop) = (n.clone(), stop.clone());
            std::thread::spawn(move || {
                let s = ChunkServer::open(&n).unwrap();
                ready_tx.send(()).unwrap();
                let mut seen = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    s.serve_once(Duration::from_millis(20), |round, respond| {
                        for (i, bytes) in round.iter().enumerate() {
                            let c = v1::Chunk::decode(*bytes).unwrap();
                            seen.push(c.first_step);
                            respond(
                                i,
                                v1::ShmReply {
                                    code: if c.trajectory == 7 { 3 } else { 0 },
                                    message: format!("chunk {}", c.first_step),
                                    ack: None,
                                },
                            );
                        }
                    })
                    .unwrap();
                }
                seen
            })
        };
        ready_rx.recv().unwrap();
        let mut c: ChunkClient<u32> = ChunkClient::open(&n, 8192).unwrap();
        let mut replies = Vec::new();
        for i in 0..40u32 {
            while c.in_flight() >= MAX_IN_FLIGHT {
                for o in c.poll().unwrap() {
                    replies.push(o);
                }
            }
            let chunk = v1::Chunk {
                trajectory: if i == 5 { 7 } else { 1 },
                first_step: i,
                obs: crate::f32_bytes(&[i as f32; 1000]),
                ..Default::default()
            };
            assert!(c.send(&chunk, i).unwrap());
        }
        while replies.len() < 40 {
            replies.extend(c.poll().unwrap());
        }
        stop.store(true, Ordering::Relaxed);
        let seen = server.join().unwrap();
        assert_eq!(seen, (0..40).collect::<Vec<_>>());
        for (i, o) in replies.iter().enumerate() {
            let Outcome::Replied(tag, reply) = o else {
                panic!("lost reply {i}")
            };
            assert_eq!(*tag, i as u32);
            assert_eq!(reply.message, format!("chunk {i}"));
            assert_eq!(reply.code, if i == 5 { 3 } else { 0 });
        }
    }

    /// A busy actor that refills its queue with every reply must not starve one that joins
    /// later (iceoryx2 hands out requests connection by connection).
    #[test]
    fn a_busy_actor_does_not_starve_a_late_one() {
        let n = names("fair");
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let server = {
            let (n, stop) = (n.clone(), stop.clone());
            std::thread::spawn(move || {
                let s = ChunkServer::open(&n).unwrap();
                ready_tx.send(()).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    s.serve_once(Duration::from_millis(20), |round, respond| {
                        for i in 0..round.len() {
                            std::thread::sleep(Duration::from_micros(300));
                            respond(i, v1::ShmReply::default());
                        }
                    })
                    .unwrap();
                }
            })
        };
        ready_rx.recv().unwrap();
        let busy = {
            let (n, stop) = (n.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut c: ChunkClient<()> = ChunkClient::open(&n, 8192).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    while c.in_flight() < MAX_IN_FLIGHT {
                        assert!(c.send(&v1::Chunk::default(), ()).unwrap());
                    }
                    c.poll().unwrap();
                }
            })
        };
        std::thread::sleep(Duration::from_millis(200));
        let mut late: ChunkClient<()> = ChunkClient::open(&n, 8192).unwrap();
        let t0 = std::time::Instant::now();
        let mut got = 0;
        while got < 50 {
            while late.in_flight() < MAX_IN_FLIGHT {
                assert!(late.send(&v1::Chunk::default(), ()).unwrap());
            }
            got += late.poll().unwrap().len();
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "the late actor got {got} replies"
            );
        }
        stop.store(true, Ordering::Relaxed);
        busy.join().unwrap();
        server.join().unwrap();
    }

    #[test]
    fn a_late_subscriber_gets_the_newest_snapshot() {
        let n = names("params");
        let p = ParamPublisher::open(&n, 500_000).unwrap();
        for v in 1..=3 {
            p.publish(&v1::ParamSet {
                version: v,
                nets: vec![v1::NamedParams {
                    name: "q".into(),
                    params: crate::f32_bytes(&vec![v as f32; 100_000]),
                }],
            })
            .unwrap();
        }
        let s = ParamSubscriber::open(&n).unwrap();
        p.update_connections().unwrap();
        let got = s.latest().unwrap().expect("history delivers the newest");
        assert_eq!(got.version, 3);
        assert_eq!(got.nets[0].params.len(), 400_000);
        assert!(s.latest().unwrap().is_none());
        p.publish(&v1::ParamSet {
            version: 4,
            nets: vec![],
        })
        .unwrap();
        assert_eq!(s.latest().unwrap().unwrap().version, 4);
    }
}
