//! Authentication, TLS, limits and malformed requests over real gRPC on loopback. Every
//! refused request is checked for its status and for leaving `Stats` exactly as it was.
#![cfg(feature = "server")]

mod common;

use bytes::{Buf, BufMut};
use hec_core::trajectory::{Chunk, OPTION_START, TERMINAL};
use hec_memory::grpc;
use hec_proto::security::{AuthChannel, ClientSecurity, Gate, ServerSecurity};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use prost::Message;
use std::path::PathBuf;
use std::time::Duration;
use tokio::net::TcpListener;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::Code;

const WRITE: &str = "w-0123456789abcdef";
const READ: &str = "r-fedcba9876543210";

fn certs(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/certs")
        .join(name)
}

fn secured() -> ServerSecurity {
    ServerSecurity {
        gate: Gate::new(Some(WRITE.into()), Some(READ.into())),
        ..ServerSecurity::default()
    }
}

async fn start(security: ServerSecurity) -> (String, tokio::sync::oneshot::Sender<()>) {
    let (handle, _task) = common::service(4);
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let tls = security.tls.is_some();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(async move {
        grpc::serve_secure(handle, listener, security, async {
            let _ = stopped.await;
        })
        .await
        .expect("serve")
    });
    let scheme = if tls { "https" } else { "http" };
    (format!("{scheme}://localhost:{port}"), stop)
}

async fn client(addr: &str, token: Option<&str>) -> MemoryClient<AuthChannel> {
    connect(
        addr,
        ClientSecurity {
            token: token.map(Into::into),
            ..ClientSecurity::default()
        },
    )
    .await
}

async fn connect(addr: &str, security: ClientSecurity) -> MemoryClient<AuthChannel> {
    for _ in 0..100 {
        if let Ok(c) = security.connect(addr).await {
            return MemoryClient::new(c)
                .max_decoding_message_size(grpc::MAX_MESSAGE_BYTES)
                .max_encoding_message_size(grpc::MAX_MESSAGE_BYTES);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("server at {addr} did not come up");
}

fn episode(id: u64, first: u32, n: u32, end: bool) -> Chunk {
    let mut c = Chunk::new(id, first, 4, 1);
    for t in first..first + n {
        let obs = [id as f32, t as f32, 0.0, 1.0];
        let next = [id as f32, t as f32 + 1.0, 0.0, 1.0];
        let last = end && t + 1 == first + n;
        let flags = if t == 0 { OPTION_START } else { 0 } | if last { TERMINAL } else { 0 };
        c.push(&obs, 1, &[0.5], 0.25, &next, 1, 0b1111, flags, 1);
    }
    c
}

type Counts = (u64, u64, u64, u64, Vec<u64>);

async fn stats(c: &mut MemoryClient<AuthChannel>) -> Counts {
    let s = c
        .stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner();
    (
        s.size,
        s.trajectories,
        s.inserted,
        s.replans,
        s.option_usage,
    )
}

#[tokio::test]
async fn tokens_decide_who_may_write_and_who_may_read() {
    let (addr, _stop) = start(secured()).await;
    let mut writer = client(&addr, Some(WRITE)).await;
    writer
        .insert(pb::Chunk::from(episode(1, 0, 5, false)))
        .await
        .expect("the write token writes");
    let before = stats(&mut writer).await;
    assert_eq!(before.0, 5);

    for (token, code) in [
        (None, Code::Unauthenticated),
        (Some("wrong"), Code::Unauthenticated),
        (Some(READ), Code::PermissionDenied),
    ] {
        let mut c = client(&addr, token).await;
        let e = c
            .insert(pb::Chunk::from(episode(2, 0, 3, false)))
            .await
            .unwrap_err();
        assert_eq!(e.code(), code, "insert with {token:?}: {}", e.message());
        let e = c
            .push(tokio_stream::iter(vec![pb::Chunk::from(episode(
                3, 0, 3, false,
            ))]))
            .await
            .map(|_| ())
            .unwrap_err();
        assert_eq!(e.code(), code, "push with {token:?}");
        let e = c
            .replan(pb::ParamSet {
                version: 1,
                nets: vec![],
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), code, "replan with {token:?}");
        let e = c
            .sample(pb::SampleRequest {
                recent_max: 0,
                batch_size: 2,
                batches: 1,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), code, "sample with {token:?}");
        assert_eq!(
            stats(&mut writer).await,
            before,
            "nothing stored with {token:?}"
        );
    }
    // The read token reads.
    let mut reader = client(&addr, Some(READ)).await;
    assert_eq!(stats(&mut reader).await, before);
    let t = reader
        .get_trajectory(pb::GetTrajectoryRequest { id: 1 })
        .await
        .expect("read token gets trajectories")
        .into_inner();
    assert_eq!(t.r1.len(), 5);
    reader.top_k(pb::TopKRequest { k: 1 }).await.expect("top-k");
    // No token cannot even read.
    let mut anon = client(&addr, None).await;
    assert_eq!(
        anon.stats(pb::StatsRequest {}).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    // Health stays open for probes.
    let channel = ClientSecurity::default().connect(&addr).await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("health needs no token");
}

#[tokio::test]
async fn tls_with_a_trusted_ca_works_and_plaintext_or_an_unknown_ca_does_not() {
    let mut security = secured();
    security.tls = Some((certs("server.pem"), certs("server.key")));
    let (addr, _stop) = start(security).await;
    let mut c = connect(
        &addr,
        ClientSecurity {
            token: Some(WRITE.into()),
            tls_ca: Some(certs("ca.pem")),
            tls_domain: None,
        },
    )
    .await;
    c.insert(pb::Chunk::from(episode(1, 0, 4, true)))
        .await
        .expect("insert over TLS");
    assert_eq!(stats(&mut c).await.0, 4);
    // Plaintext to a TLS port fails.
    let plain = addr.replace("https://", "http://");
    let sec = ClientSecurity {
        token: Some(WRITE.into()),
        ..ClientSecurity::default()
    };
    let r = match sec.connect(&plain).await {
        Ok(ch) => MemoryClient::new(ch)
            .stats(pb::StatsRequest {})
            .await
            .map(|_| ())
            .map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    assert!(r.is_err(), "plaintext must not reach a TLS server");
    // A CA that did not sign the server's certificate is refused (the server's own
    // certificate is not a CA).
    let sec = ClientSecurity {
        token: Some(WRITE.into()),
        tls_ca: Some(certs("server.pem")),
        tls_domain: None,
    };
    let r = match sec.connect(&addr).await {
        Ok(ch) => MemoryClient::new(ch)
            .stats(pb::StatsRequest {})
            .await
            .map(|_| ())
            .map_err(|e| e.to_string()),
        Err(e) => Err(e.to_string()),
    };
    assert!(r.is_err(), "an untrusted certificate must be refused");
}

/// Sends bytes as they are, for requests no well-behaved client would send.
#[derive(Clone, Copy, Default)]
struct Raw;

impl Codec for Raw {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let mut v = vec![0; src.remaining()];
        src.copy_to_slice(&mut v);
        Ok(Some(v))
    }
}

async fn raw_insert(addr: &str, bytes: Vec<u8>) -> tonic::Status {
    let channel = ClientSecurity {
        token: Some(WRITE.into()),
        ..ClientSecurity::default()
    }
    .connect(addr)
    .await
    .unwrap();
    let mut g = tonic::client::Grpc::new(channel);
    g.ready().await.unwrap();
    g.unary(
        tonic::Request::new(bytes),
        tonic::codegen::http::uri::PathAndQuery::from_static("/hec.v1.Memory/Insert"),
        Raw,
    )
    .await
    .map(|_| ())
    .unwrap_err()
}

#[tokio::test]
async fn malformed_requests_get_their_status_and_change_nothing() {
    let mut security = secured();
    security.max_message_bytes = 1 << 20;
    let (addr, _stop) = start(security).await;
    let mut c = client(&addr, Some(WRITE)).await;
    c.insert(pb::Chunk::from(episode(1, 0, 6, false)))
        .await
        .unwrap();
    c.insert(pb::Chunk::from(episode(2, 0, 3, true)))
        .await
        .unwrap();
    let before = stats(&mut c).await;

    let mut cases: Vec<(&str, pb::Chunk, Code)> = Vec::new();
    let mut dims = pb::Chunk::from(episode(5, 0, 3, false));
    dims.obs_dim = 3;
    cases.push(("wrong obs_dim", dims, Code::InvalidArgument));
    let mut act = pb::Chunk::from(episode(5, 0, 3, false));
    act.action_dim = 2;
    cases.push(("wrong action_dim", act, Code::InvalidArgument));
    let mut ragged = pb::Chunk::from(episode(5, 0, 3, false));
    ragged.obs.truncate(ragged.obs.len() - 4);
    cases.push(("an observation short", ragged, Code::InvalidArgument));
    let mut odd = pb::Chunk::from(episode(5, 0, 3, false));
    odd.rewards.truncate(odd.rewards.len() - 1);
    cases.push((
        "float bytes not a multiple of 4",
        odd,
        Code::InvalidArgument,
    ));
    for (name, v) in [
        ("NaN", f32::NAN),
        ("+inf", f32::INFINITY),
        ("-inf", f32::NEG_INFINITY),
    ] {
        let mut e = episode(5, 0, 3, false);
        e.next_obs[5] = v;
        cases.push((name, e.into(), Code::InvalidArgument));
        let mut e = episode(5, 0, 3, false);
        e.actions[2] = v;
        cases.push((name, e.into(), Code::InvalidArgument));
    }
    let mut opt = pb::Chunk::from(episode(5, 0, 3, false));
    opt.options[1] = 4;
    cases.push(("unknown option id", opt, Code::InvalidArgument));
    let mut next_opt = pb::Chunk::from(episode(5, 0, 3, false));
    next_opt.next_options[2] = u32::MAX;
    cases.push(("unknown next option id", next_opt, Code::InvalidArgument));
    let mut mask = pb::Chunk::from(episode(5, 0, 3, false));
    mask.next_masks[0] = 1 << 9;
    cases.push(("mask beyond the options", mask, Code::InvalidArgument));
    let mut flags = pb::Chunk::from(episode(5, 0, 3, false));
    flags.flags[0] = 0x80;
    cases.push(("unknown flag bits", flags, Code::InvalidArgument));
    let mut early_end = pb::Chunk::from(episode(5, 0, 3, false));
    early_end.flags[0] |= TERMINAL;
    cases.push((
        "terminal before the last step",
        early_end,
        Code::InvalidArgument,
    ));
    cases.push((
        "a gap in the steps",
        episode(1, 7, 2, false).into(),
        Code::FailedPrecondition,
    ));
    let mut back: pb::Chunk = episode(1, 4, 2, false).into();
    back.versions[0] = 7;
    cases.push(("steps going back", back, Code::FailedPrecondition));
    // Stored steps sent again with other content (a resend of the very same chunk is a
    // duplicate, acknowledged: memory-server/tests/grpc.rs).
    let mut conflicting: pb::Chunk = episode(1, 0, 6, false).into();
    let mut rewards = conflicting.rewards.to_vec();
    rewards[..4].copy_from_slice(&1.5f32.to_le_bytes());
    conflicting.rewards = rewards.into();
    cases.push((
        "a replayed chunk that differs",
        conflicting,
        Code::FailedPrecondition,
    ));
    cases.push((
        "after the trajectory ended",
        episode(2, 3, 2, false).into(),
        Code::FailedPrecondition,
    ));
    cases.push((
        "an unknown trajectory mid-way",
        episode(9, 4, 2, false).into(),
        Code::FailedPrecondition,
    ));
    cases.push((
        "an oversize message",
        episode(6, 0, 40_000, false).into(),
        Code::ResourceExhausted,
    ));
    for (name, chunk, code) in cases {
        let e = c.insert(chunk.clone()).await.unwrap_err();
        assert_eq!(e.code(), code, "{name}: {}", e.message());
        assert_eq!(stats(&mut c).await, before, "{name} changed the memory");
        // The streaming push ends with the same status.
        let mut acks = c
            .push(tokio_stream::iter(vec![chunk]))
            .await
            .expect("push opens")
            .into_inner();
        let e = acks.message().await.unwrap_err();
        assert_eq!(e.code(), code, "{name} on a stream: {}", e.message());
        assert_eq!(
            stats(&mut c).await,
            before,
            "{name} on a stream changed the memory"
        );
    }
    // Bytes that are not a Chunk at all: truncated protobuf, garbage.
    let good = pb::Chunk::from(episode(7, 0, 3, false)).encode_to_vec();
    for (name, bytes) in [
        ("truncated protobuf", good[..good.len() / 2].to_vec()),
        ("garbage", vec![0xff; 64]),
        (
            "a wire type that lies",
            vec![0x0a, 0xff, 0xff, 0xff, 0xff, 0x0f],
        ),
    ] {
        let e = raw_insert(&addr, bytes).await;
        assert!(
            e.code() == Code::InvalidArgument && e.message().contains("malformed"),
            "{name}: {e:?}"
        );
        assert_eq!(stats(&mut c).await, before, "{name} changed the memory");
    }
    // Bad sample and query requests.
    let e = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 0,
            batches: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 4,
            batches: 1000,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c
        .nearest(pb::NearestRequest {
            obs: vec![f32::NAN; 4],
            k: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c
        .nearest(pb::NearestRequest {
            obs: vec![0.0; 7],
            k: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_token: "zz".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c
        .replan(pb::ParamSet {
            version: 3,
            nets: vec![],
        })
        .await
        .unwrap_err();
    assert_eq!(
        e.code(),
        Code::InvalidArgument,
        "targets the factory refuses"
    );
    assert_eq!(stats(&mut c).await, before);
    // And the memory still takes good chunks.
    c.insert(pb::Chunk::from(episode(1, 6, 2, true)))
        .await
        .expect("a good chunk after all that");
}

#[tokio::test]
async fn a_unary_call_past_the_deadline_gets_deadline_exceeded() {
    let mut security = secured();
    security.deadline = Duration::from_millis(300);
    let (addr, _stop) = start(security).await;
    let mut c = client(&addr, Some(WRITE)).await;
    // An empty memory: the sample waits for data that never comes.
    let e = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 4,
            batches: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e:?}");
    // The server goes on.
    c.insert(pb::Chunk::from(episode(1, 0, 3, false)))
        .await
        .unwrap();
}

#[tokio::test]
async fn one_connection_holds_at_most_the_configured_streams() {
    let mut security = secured();
    security.max_streams_per_connection = 2;
    let (addr, _stop) = start(security).await;
    let c = client(&addr, Some(WRITE)).await;
    // Two push streams held open (their request streams never end).
    let mut held = Vec::new();
    for id in [1u64, 2] {
        let (tx, rx) = tokio::sync::mpsc::channel::<pb::Chunk>(4);
        tx.send(episode(id, 0, 2, false).into()).await.unwrap();
        let mut cc = c.clone();
        let mut acks = cc
            .push(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        acks.message().await.unwrap().expect("first ack");
        held.push((tx, acks));
    }
    // A third call on the same connection waits for a free stream...
    let mut third = c.clone();
    let call = tokio::spawn(async move {
        third
            .stats(pb::StatsRequest {})
            .await
            .map(|r| r.into_inner().size)
    });
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(
        !call.is_finished(),
        "a third concurrent stream was let through"
    );
    // ...and goes through once one closes.
    held.pop();
    let size = tokio::time::timeout(Duration::from_secs(10), call)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(size, 4);
}

#[tokio::test]
async fn sockets_that_never_speak_are_closed_and_the_cap_holds() {
    use hec_proto::accept::{ConnectionLimits, CONNECTIONS};
    use std::sync::atomic::Ordering::Relaxed;
    use tokio::io::AsyncReadExt;
    let security = ServerSecurity {
        connections: ConnectionLimits {
            max_connections: 40,
            first_bytes: Duration::from_millis(300),
            ..ConnectionLimits::default()
        },
        ..ServerSecurity::default()
    };
    let (addr, _stop) = start(security).await;
    let target = addr.trim_start_matches("http://").to_string();
    let silent_before = CONNECTIONS.silent.load(Relaxed);
    // 60 sockets that never speak: 40 held until their deadline, 20 closed at once.
    let mut socks = Vec::new();
    for _ in 0..60 {
        socks.push(tokio::net::TcpStream::connect(&target).await.unwrap());
    }
    let mut closed = 0;
    for s in &mut socks {
        let mut b = [0u8; 1];
        // Closed by the server: the read sees end of file (or a reset) within the deadline.
        match tokio::time::timeout(Duration::from_secs(5), s.read(&mut b)).await {
            Ok(Ok(0)) | Ok(Err(_)) => closed += 1,
            other => panic!("a silent socket stayed open: {other:?}"),
        }
    }
    assert_eq!(closed, 60);
    assert!(CONNECTIONS.silent.load(Relaxed) >= silent_before + 40);
    assert!(CONNECTIONS.refused.load(Relaxed) >= 20);
    // A real client is served afterwards.
    let ch = tonic::transport::Channel::from_shared(addr.clone())
        .unwrap()
        .connect()
        .await
        .expect("connects");
    let mut c = hec_proto::v1::memory_client::MemoryClient::new(ch);
    c.stats(hec_proto::v1::StatsRequest {})
        .await
        .expect("served");
}
