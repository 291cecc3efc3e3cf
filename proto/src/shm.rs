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
/// Actor senders (one per environment) that may connect to one memory server, unless the
/// server says otherwise (`memory-server --shm-clients`).
pub const MAX_CLIENTS: usize = 64;
/// Parameter subscribers (one per shm environment loop) per learner, unless the learner says
/// otherwise (`learner --shm-clients`).
pub const MAX_PARAM_SUBSCRIBERS: usize = 64;
/// The most clients (or subscribers) a server may size its service for.
pub const MAX_CLIENTS_LIMIT: usize = 4096;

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

/// Why an actor's port could not open.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// Every client slot the server sized its service for is taken: a configuration error,
    /// which waiting does not fix.
    #[error("shared memory: {0}")]
    Full(String),
    /// The service is not there (yet) or another failure; opening again later may work.
    #[error(transparent)]
    Other(#[from] ShmError),
}

fn check_slots(n: usize, what: &str) -> Result<usize, ShmError> {
    if n == 0 || n > MAX_CLIENTS_LIMIT {
        return Err(ShmError(format!(
            "{what}: must lie in 1..={MAX_CLIENTS_LIMIT}, got {n}"
        )));
    }
    Ok(n)
}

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

/// The memory server's side creates the chunk service sized for `clients` actor senders (or
/// opens the one a previous server left, if it has at least as many slots).
fn create_chunk_service(
    node: &Node<ipc::Service>,
    names: &Names,
    clients: usize,
) -> Result<ChunkService, ShmError> {
    node.service_builder(&service_name(&names.chunks)?)
        .request_response::<[u8], [u8]>()
        .max_clients(clients)
        .max_servers(2)
        .max_nodes(clients + 8)
        .max_active_requests_per_client(MAX_IN_FLIGHT)
        .max_response_buffer_size(1)
        .max_loaned_requests(2)
        .enable_safe_overflow_for_requests(false)
        .enable_safe_overflow_for_responses(false)
        .open_or_create()
        .map_err(|e| {
            ShmError(format!(
                "opening the chunk service {} for {clients} clients: {e:?} (a service left by \
                 a server with fewer --shm-clients stays while its actors run: stop them, or \
                 keep the old value)",
                names.chunks
            ))
        })
}

/// iceoryx2 failures that mean every slot the creator sized a service for is taken.
trait Slots: std::fmt::Debug {
    fn full(&self) -> bool;
}

macro_rules! slots {
    ($($t:ty => $($v:ident)|+;)*) => {$(
        impl Slots for $t {
            fn full(&self) -> bool {
                matches!(self, $(<$t>::$v)|+)
            }
        }
    )*};
}

use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::builder::request_response::RequestResponseOpenError;
use iceoryx2::service::port_factory::client::ClientCreateError;

slots! {
    RequestResponseOpenError => ExceedsMaxNumberOfNodes;
    EventOpenError => ExceedsMaxNumberOfNodes;
    PublishSubscribeOpenError => ExceedsMaxNumberOfNodes;
    ClientCreateError => ExceedsMaxSupportedClients;
    NotifierCreateError => ExceedsMaxSupportedNotifiers;
    SubscriberCreateError => ExceedsMaxSupportedSubscribers;
}

/// Actors only open what the memory server created, requiring nothing of its sizes, so that
/// the server's `--shm-clients` decides.
fn open_chunk_service(node: &Node<ipc::Service>, names: &Names) -> Result<ChunkService, OpenError> {
    node.service_builder(&service_name(&names.chunks)?)
        .request_response::<[u8], [u8]>()
        .open()
        .map_err(|e| full_or(e, names, "the chunk service"))
}

fn full_or(e: impl Slots, names: &Names, what: &str) -> OpenError {
    if e.full() {
        OpenError::Full(format!(
            "{what} of namespace {} has no free slot ({e:?}): every shared-memory client the \
             server was started for is connected (memory-server / learner --shm-clients; one \
             per environment loop, --envs)",
            names.chunks.trim_end_matches("/chunks")
        ))
    } else {
        OpenError::Other(ShmError(format!("opening {what}: {e:?}")))
    }
}

fn create_ready_service(
    node: &Node<ipc::Service>,
    names: &Names,
    clients: usize,
) -> Result<event::PortFactory<ipc::Service>, ShmError> {
    node.service_builder(&service_name(&names.ready)?)
        .event()
        .max_notifiers(clients)
        .max_listeners(2)
        .max_nodes(clients + 8)
        .open_or_create()
        .map_err(err("opening the wake-up event"))
}

fn open_ready_service(
    node: &Node<ipc::Service>,
    names: &Names,
) -> Result<event::PortFactory<ipc::Service>, OpenError> {
    node.service_builder(&service_name(&names.ready)?)
        .event()
        .open()
        .map_err(|e| full_or(e, names, "the wake-up event"))
}

type ParamService = publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

fn create_param_service(
    node: &Node<ipc::Service>,
    names: &Names,
    subscribers: usize,
) -> Result<ParamService, ShmError> {
    node.service_builder(&service_name(&names.params)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(2)
        .max_subscribers(subscribers)
        .max_nodes(subscribers + 8)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err("opening the parameter service"))
}

fn open_param_service(node: &Node<ipc::Service>, names: &Names) -> Result<ParamService, OpenError> {
    node.service_builder(&service_name(&names.params)?)
        .publish_subscribe::<[u8]>()
        .open()
        .map_err(|e| full_or(e, names, "the parameter service"))
}

/// The memory server's end of `chunks`: waits on a WaitSet and answers every request.
pub struct ChunkServer {
    _node: Node<ipc::Service>,
    server: iceoryx2::port::server::Server<ipc::Service, [u8], (), [u8], ()>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    waitset: WaitSet<ipc::Service>,
}

impl ChunkServer {
    /// Creates (or opens) the services of `names`, sized for `clients` actor senders, and
    /// attaches the wake-up event.
    pub fn open(names: &Names, clients: usize) -> Result<Self, ShmError> {
        let clients = check_slots(clients, "shared-memory clients")?;
        let node = node("hec-memory-server")?;
        let service = create_chunk_service(&node, names, clients)?;
        let server = service
            .server_builder()
            .initial_max_slice_len(MAX_REPLY_BYTES)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(err("creating the chunk server port"))?;
        let listener = create_ready_service(&node, names, clients)?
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
    /// Opens the services of `names` (which the memory server creates: until it has,
    /// [`OpenError::Other`]), for chunks of at most `max_chunk_bytes` encoded (see
    /// [`chunk_bytes_bound`]). [`OpenError::Full`] when every client slot the server sized
    /// the service for is taken. Each client preallocates `(MAX_IN_FLIGHT + 2) ×
    /// max_chunk_bytes` of shared memory.
    pub fn open(names: &Names, max_chunk_bytes: usize) -> Result<Self, OpenError> {
        let node = node("hec-actor")?;
        let client = open_chunk_service(&node, names)?
            .client_builder()
            .initial_max_slice_len(max_chunk_bytes.clamp(64, crate::MAX_MESSAGE_BYTES))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| full_or(e, names, "the chunk service"))?;
        let notifier = open_ready_service(&node, names)?
            .notifier_builder()
            .create()
            .map_err(|e| full_or(e, names, "the wake-up event"))?;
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
    /// Creates (or opens) the parameter service of `names`, sized for `subscribers`
    /// environment loops, for snapshots of at most `max_bytes` encoded (a net's snapshots all
    /// have one size: pass that of the first). Preallocates `(subscribers + 3) × max_bytes`
    /// of shared memory.
    pub fn open(names: &Names, max_bytes: usize, subscribers: usize) -> Result<Self, ShmError> {
        let subscribers = check_slots(subscribers, "shared-memory parameter subscribers")?;
        let node = node("hec-learner")?;
        let publisher = create_param_service(&node, names, subscribers)?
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
    /// Opens the parameter service of `names` (which the learner creates: until it has,
    /// [`OpenError::Other`]; [`OpenError::Full`] when every subscriber slot is taken).
    pub fn open(names: &Names) -> Result<Self, OpenError> {
        let node = node("hec-actor-params")?;
        let subscriber = open_param_service(&node, names)?
            .subscriber_builder()
            .create()
            .map_err(|e| full_or(e, names, "the parameter service"))?;
        Ok(Self {
            _node: node,
            subscriber,
        })
    }

    /// The newest snapshot received since the last call, if any: only that one is decoded,
    /// the older ones waiting behind it are released unread.
    pub fn latest(&self) -> Result<Option<v1::ParamSet>, ShmError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(err("receiving parameters"))?
        {
            newest = Some(sample);
        }
        newest
            .map(|s| {
                v1::ParamSet::decode(s.payload())
                    .map_err(|e| ShmError(format!("undecodable parameters: {e}")))
            })
            .transpose()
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
                obs: crate::f32_bytes(&vec![f32::MAX; steps * obs]).into(),
                actions: crate::f32_bytes(&vec![f32::MAX; steps * act]).into(),
                rewards: crate::f32_bytes(&vec![f32::MAX; steps]).into(),
                next_obs: crate::f32_bytes(&vec![f32::MAX; steps * obs]).into(),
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
        let _server = ChunkServer::open(&n, 4).unwrap();
        let mut c: ChunkClient<u32> = ChunkClient::open(&n, 1024).unwrap();
        let chunk = v1::Chunk {
            obs: vec![1; 4000].into(),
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
        // Before the server: nothing to open, and it is not a lack of slots.
        assert!(matches!(
            ChunkClient::<u32>::open(&n, 8192),
            Err(OpenError::Other(_))
        ));
        let server = ChunkServer::open(&n, 4).unwrap();
        let mut c: ChunkClient<u32> = ChunkClient::open(&n, 8192).unwrap();
        // The server went away: the service stays while the client holds it.
        drop(server);
        assert!(!c.send(&v1::Chunk::default(), 1).unwrap());
        assert_eq!(c.in_flight(), 0);
    }

    /// The server sizes the service; the client past its size is refused as `Full`, and the
    /// error names the flag that sizes it. A freed slot is taken again.
    #[test]
    fn the_client_past_the_servers_size_is_refused_clearly() {
        let n = names("slots");
        let _server = ChunkServer::open(&n, 3).unwrap();
        let mut clients: Vec<ChunkClient<u32>> = (0..3)
            .map(|_| ChunkClient::open(&n, 1024).unwrap())
            .collect();
        let Err(OpenError::Full(m)) = ChunkClient::<u32>::open(&n, 1024) else {
            panic!("a fourth client of three slots opened")
        };
        assert!(m.contains("--shm-clients"), "{m}");
        clients.pop();
        ChunkClient::<u32>::open(&n, 1024).expect("a freed slot");
        assert!(ChunkServer::open(&names("zero"), 0).is_err());
        assert!(ChunkServer::open(&names("many"), MAX_CLIENTS_LIMIT + 1).is_err());
        // Subscribers likewise, sized by the publisher.
        let p = names("subs");
        let _publisher = ParamPublisher::open(&p, 1024, 2).unwrap();
        let _subs: Vec<_> = (0..2).map(|_| ParamSubscriber::open(&p).unwrap()).collect();
        assert!(matches!(ParamSubscriber::open(&p), Err(OpenError::Full(_))));
    }

    #[test]
    fn chunks_round_trip_with_replies_in_order() {
        let n = names("roundtrip");
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let server = {
            let (n, stop) = (n.clone(), stop.clone());
            std::thread::spawn(move || {
                let s = ChunkServer::open(&n, MAX_CLIENTS).unwrap();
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
                obs: crate::f32_bytes(&[i as f32; 1000]).into(),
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
                let s = ChunkServer::open(&n, MAX_CLIENTS).unwrap();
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
        let p = ParamPublisher::open(&n, 500_000, MAX_PARAM_SUBSCRIBERS).unwrap();
        for v in 1..=3 {
            p.publish(&v1::ParamSet {
                version: v,
                nets: vec![v1::NamedParams {
                    name: "q".into(),
                    params: crate::f32_bytes(&vec![v as f32; 100_000]),
                    params_bf16: Vec::new(),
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
        // A subscriber that is behind gets the newest only, never a queue of old ones.
        for v in 5..=9 {
            let reached = p
                .publish(&v1::ParamSet {
                    version: v,
                    nets: vec![],
                })
                .unwrap();
            assert_eq!(reached, 1);
        }
        assert_eq!(s.latest().unwrap().unwrap().version, 9);
        assert!(s.latest().unwrap().is_none());
    }
}
