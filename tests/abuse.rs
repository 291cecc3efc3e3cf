//! What a hostile or careless client can do to a real `hec memory-server` process on
//! loopback, written from the protocol alone: messages declared large and left half-sent,
//! messages over a method's limit, sockets that never speak and connections left idle.

mod common;

use common::{free_port, spawn_logged, Proc};
use hec::abuse::{frame_header, half_message, send_all, status_of, RawClient};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const RESOURCE_EXHAUSTED: i32 = 8;
const DEADLINE_EXCEEDED: i32 = 4;
const INVALID_ARGUMENT: i32 = 3;

fn tempdir(name: &str) -> PathBuf {
    common::tempdir("abuse", name)
}

/// A server on fresh ports with `extra` flags; returns it, its gRPC and metrics addresses.
async fn server(dir: &Path, extra: &[&str]) -> (Proc, String, String) {
    let cfg = dir.join("hec.toml");
    std::fs::write(
        &cfg,
        "[env]\nname = \"four-rooms\"\n[train]\nmemory_capacity = 10000\nratio_slack = 1000000000\nlearning_starts = 1\n",
    )
    .unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let metrics = format!("127.0.0.1:{}", free_port());
    let mut args = vec!["memory-server", "--listen", &addr, "--metrics", &metrics];
    if !extra.contains(&"--config") {
        args.extend(["--config", cfg.to_str().unwrap()]);
    }
    args.extend_from_slice(extra);
    let log = dir.join("server.log");
    let p = spawn_logged(&args, Some(&log));
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(ch) = hec_proto::connect(format!("http://{addr}")).await {
            if MemoryClient::new(ch)
                .stats(pb::StatsRequest {})
                .await
                .is_ok()
            {
                break;
            }
        }
        assert!(Instant::now() < deadline, "the server did not come up");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    (p, addr, metrics)
}

async fn metric(addr: &str, name: &str) -> f64 {
    hec::metrics::scrape(addr, name).await.unwrap_or(-1.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn half_sent_messages_are_bounded_evicted_and_timed_out() {
    let dir = tempdir("half");
    let (p, addr, metrics) = server(
        &dir,
        &[
            "--max-message-mib",
            "32",
            "--max-receiving-mib",
            "48",
            "--message-receive-s",
            "3",
        ],
    )
    .await;
    let (base_rss, _) = p.rss_mib();

    // A query method takes kilobytes: a 2 MiB Nearest is refused from its header alone.
    let mut c = RawClient::connect(&addr).await.unwrap();
    let mut call = c.call("/hec.v1.Memory/Nearest", None).await.unwrap();
    send_all(&mut call.body, frame_header(2 << 20), false)
        .await
        .unwrap();
    let (code, msg) = status_of(call.response, Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!(code, RESOURCE_EXHAUSTED, "{msg}");
    assert!(msg.contains("limit of /hec.v1.Memory/Nearest"), "{msg}");

    // 16 Inserts, each on its own connection, declare 32 MiB and send 12 MiB: 192 MiB that
    // the old server pinned until the connections closed. The budget holds 48 MiB.
    let mut stalled = Vec::new();
    for _ in 0..16 {
        let addr = addr.clone();
        stalled.push(tokio::spawn(async move {
            let mut c = RawClient::connect(&addr).await.unwrap();
            let mut call = c.call("/hec.v1.Memory/Insert", None).await.unwrap();
            let started = Instant::now();
            // Sending stops early when the server refuses the stream.
            let _ = half_message(&mut call.body, 32 << 20, 12 << 20).await;
            let status = status_of(call.response, Duration::from_secs(30)).await;
            (status, started.elapsed(), c)
        }));
    }
    // Meanwhile an honest client's small insert goes through.
    let mut honest = client(&addr).await;
    let mut peak = 0.0f64;
    let mut codes = Vec::new();
    for h in stalled {
        let (status, took, _conn) = h.await.unwrap();
        let (code, msg) = status.unwrap();
        assert!(
            code == RESOURCE_EXHAUSTED || code == DEADLINE_EXCEEDED,
            "{code}: {msg}"
        );
        if code == DEADLINE_EXCEEDED {
            assert!(took >= Duration::from_millis(2900), "{took:?}: {msg}");
        }
        codes.push(code);
        peak = peak.max(p.rss_mib().0);
    }
    let ack = honest.insert(chunk(7, 0, 1, false)).await;
    assert!(ack.is_ok(), "{ack:?}");
    assert!(codes.contains(&RESOURCE_EXHAUSTED), "{codes:?}");
    assert!(codes.contains(&DEADLINE_EXCEEDED), "{codes:?}");
    let (_, hwm) = p.rss_mib();
    eprintln!("codes {codes:?}, base {base_rss:.0} MiB, peak {hwm:.0} MiB");
    assert!(
        hwm - base_rss < 100.0,
        "peak resident memory grew by {:.0} MiB (from {base_rss:.0}) under 192 MiB of half-sent messages",
        hwm - base_rss
    );
    assert!(metric(&metrics, "hec_grpc_receive_timed_out_total").await >= 1.0);
    assert!(metric(&metrics, "hec_grpc_receive_over_budget_total").await >= 1.0);
    assert!(metric(&metrics, "hec_grpc_messages_too_large_total").await >= 1.0);
    assert_eq!(metric(&metrics, "hec_grpc_receiving_bytes").await, 0.0);

    // A stalled message is failed to make room for an active one.
    let mut a = RawClient::connect(&addr).await.unwrap();
    let mut stalled_call = a.call("/hec.v1.Memory/Insert", None).await.unwrap();
    half_message(&mut stalled_call.body, 32 << 20, 30 << 20)
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let mut b = RawClient::connect(&addr).await.unwrap();
    let mut active = b.call("/hec.v1.Memory/Insert", None).await.unwrap();
    half_message(&mut active.body, 30 << 20, 30 << 20)
        .await
        .unwrap();
    let (code, msg) = status_of(stalled_call.response, Duration::from_secs(10))
        .await
        .unwrap();
    assert_eq!(code, RESOURCE_EXHAUSTED, "{msg}");
    assert!(msg.contains("stalled"), "{msg}");
    // The active one was received in full (30 MiB of zeros is no chunk).
    let (code, msg) = status_of(active.response, Duration::from_secs(10))
        .await
        .unwrap();
    assert_eq!(code, INVALID_ARGUMENT, "{msg}");
    assert!(metric(&metrics, "hec_grpc_receive_evicted_total").await >= 1.0);
    drop(p);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_client_address_cannot_take_every_connection_of_the_server() {
    let dir = tempdir("per-address");
    let (_p, addr, metrics) = server(
        &dir,
        &[
            "--max-connections",
            "40",
            "--max-connections-per-address",
            "8",
            "--first-bytes-s",
            "60",
        ],
    )
    .await;
    // A client at 127.0.0.2 opens 50 sockets and says nothing (before, 40 of them took every
    // connection the server would open, and every other client was turned away).
    let target: std::net::SocketAddr = addr.parse().unwrap();
    let mut hog = Vec::new();
    for _ in 0..50 {
        let sock = tokio::net::TcpSocket::new_v4().unwrap();
        sock.bind("127.0.0.2:0".parse().unwrap()).unwrap();
        hog.push(sock.connect(target).await.unwrap());
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while metric(&metrics, "hec_grpc_connections_refused_per_address_total").await < 42.0 {
        assert!(
            Instant::now() < deadline,
            "the address's extra connections were not refused"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Its first 8 stay open (until --first-bytes-s); the 42 past them were closed at once.
    let mut closed = 0;
    for s in &mut hog {
        use tokio::io::AsyncReadExt;
        let mut buf = [0u8; 1];
        if let Ok(n) = tokio::time::timeout(Duration::from_millis(300), s.read(&mut buf)).await {
            assert!(matches!(n, Ok(0) | Err(_)), "{n:?}");
            closed += 1;
        }
    }
    assert_eq!(closed, 42);
    // A client at another address is served.
    let mut c = client(&addr).await;
    c.stats(pb::StatsRequest {}).await.unwrap();
    assert_eq!(
        metric(&metrics, "hec_grpc_connections_refused_total").await,
        0.0,
        "the server-wide cap was never reached"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_and_idle_connections_are_closed_and_open_calls_are_not() {
    let dir = tempdir("idle");
    let (_p, addr, metrics) = server(&dir, &["--idle-s", "1", "--first-bytes-s", "1"]).await;

    // Sockets that never speak are closed after --first-bytes-s.
    let mut silent = Vec::new();
    for _ in 0..200 {
        silent.push(tokio::net::TcpStream::connect(&addr).await.unwrap());
    }
    // A connection that made one call and went quiet (it still answers pings) is closed
    // after --idle-s.
    let mut idle = RawClient::connect(&addr).await.unwrap();
    let call = idle.call("/hec.v1.Memory/Stats", None).await.unwrap();
    let mut body = call.body;
    send_all(&mut body, frame_header(0), true).await.unwrap();
    let (code, msg) = status_of(call.response, Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!(code, 0, "{msg}");
    // A connection with a call open is kept however long the call is quiet.
    let mut busy = RawClient::connect(&addr).await.unwrap();
    let open = busy.call("/hec.v1.Memory/Push", None).await.unwrap();

    tokio::time::sleep(Duration::from_millis(3000)).await;
    for mut s in silent {
        use tokio::io::AsyncReadExt;
        let mut buf = [0u8; 1];
        let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut buf))
            .await
            .expect("a silent socket was left open");
        assert!(matches!(n, Ok(0) | Err(_)), "{n:?}");
    }
    assert!(idle.closed(), "an idle connection was left open");
    assert!(!busy.closed(), "a connection with an open call was closed");
    assert!(metric(&metrics, "hec_grpc_connections_silent_total").await >= 200.0);
    assert!(metric(&metrics, "hec_grpc_connections_idle_total").await >= 1.0);
    drop(open);
}

/// The memory's shape (OptionEM on Four Rooms, the server's default).
fn shape() -> (usize, usize) {
    common::memory_shape()
}

/// Steps `first .. first + len` of trajectory `traj` (`bad_reward`: a NaN in the last one).
fn chunk(traj: u64, first: u32, len: u32, bad_reward: bool) -> pb::Chunk {
    let (obs_dim, k) = shape();
    let mut c = hec_core::trajectory::Chunk::new(traj, first, obs_dim, 1);
    for t in first..first + len {
        let obs = vec![t as f32; obs_dim];
        let r = if bad_reward && t + 1 == first + len {
            f32::NAN
        } else {
            1.0
        };
        c.push(&obs, 0, &[1.0], r, &obs, 0, (1 << k) - 1, 0, 1);
    }
    c.into()
}

async fn client(addr: &str) -> MemoryClient<hec_proto::security::AuthChannel> {
    MemoryClient::new(hec_proto::connect(format!("http://{addr}")).await.unwrap())
        .max_decoding_message_size(hec_proto::MAX_MESSAGE_BYTES)
}

/// A config whose limiter closes after 10 + 50 transitions with nothing sampling.
fn limited_config(dir: &Path) -> String {
    let p = dir.join("limited.toml");
    std::fs::write(
        &p,
        "[env]\nname = \"four-rooms\"\n[train]\nmemory_capacity = 100000\nratio_slack = 50\nupdates_per_step = 1.0\nlearning_starts = 10\n[algo]\nbatch_size = 10\n",
    )
    .unwrap();
    p.to_str().unwrap().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn held_inserts_are_validated_bounded_and_dropped_with_their_callers() {
    let dir = tempdir("held");
    let cfg = limited_config(&dir);
    let (_p, addr, metrics) = server(&dir, &["--config", &cfg, "--deadline-s", "3"]).await;
    let mut c = client(&addr).await;
    for i in 0..3 {
        c.insert(chunk(1, i * 25, 25, false)).await.unwrap();
    }
    // The limiter is closed now. A NaN is refused at once, not after a wait.
    let t = Instant::now();
    let e = c.insert(chunk(2, 0, 25, true)).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{}", e.message());
    assert!(t.elapsed() < Duration::from_secs(5));
    // A resend of a stored chunk is acknowledged as a duplicate, at once.
    let ack = c
        .insert(chunk(1, 25, 25, false))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(ack.stored, 0);
    // An insert whose caller gives up is never stored.
    let mut req = tonic::Request::new(chunk(3, 0, 25, false));
    req.set_timeout(Duration::from_millis(300));
    let e = c.insert(req).await.unwrap_err();
    assert!(
        matches!(
            e.code(),
            tonic::Code::DeadlineExceeded | tonic::Code::Cancelled
        ),
        "{e:?}"
    );
    assert!(metric(&metrics, "hec_memory_waiting_inserts").await >= 0.0);
    // An insert with no deadline of its own waits no longer than the server's (--deadline-s 3),
    // and is not stored either (it waited 100 s and more before).
    let t = Instant::now();
    let e = tokio::time::timeout(Duration::from_secs(30), c.insert(chunk(4, 0, 25, false)))
        .await
        .expect("the server ended the insert within 30 s")
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::DeadlineExceeded, "{e:?}");
    assert!(e.message().contains("not stored"), "{}", e.message());
    assert!(t.elapsed() < Duration::from_secs(20), "{:?}", t.elapsed());
    // The queue is bounded: 1100 inserts waiting at once (5 connections, 220 calls each).
    let mut waiting = Vec::new();
    for conn in 0..5u64 {
        let c = client(&addr).await;
        for i in 0..220u64 {
            let mut c = c.clone();
            waiting.push(tokio::spawn(async move {
                c.insert(chunk(1000 + conn * 1000 + i, 0, 1, false)).await
            }));
        }
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    while metric(&metrics, "hec_memory_inserts_refused_busy_total").await < 1.0 {
        assert!(Instant::now() < deadline, "no insert was refused as busy");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    for h in &waiting {
        h.abort();
    }
    let mut refused = 0;
    for h in waiting {
        match h.await {
            // Those that waited past the server's deadline before the abort.
            Ok(Err(e)) if e.code() == tonic::Code::DeadlineExceeded => {}
            Ok(Err(e)) => {
                assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{}", e.message());
                assert!(
                    e.message().contains("wait for the learner"),
                    "{}",
                    e.message()
                );
                refused += 1;
            }
            _ => {}
        }
    }
    assert!(refused >= 1);
    // A learner samples: the limiter opens, and what waited for callers that left is dropped.
    // 65 samples cover the 75 stored transitions (10 of them the warm-up).
    for _ in 0..65 {
        let mut req = tonic::Request::new(pb::SampleRequest {
            recent_max: 0,
            batch_size: 1,
            batches: 1,
        });
        req.set_timeout(Duration::from_secs(10));
        c.sample(req).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    for id in [3, 4] {
        let e = c
            .get_trajectory(pb::GetTrajectoryRequest { id })
            .await
            .unwrap_err();
        assert_eq!(
            e.code(),
            tonic::Code::NotFound,
            "the abandoned insert of {id} was stored"
        );
    }
    let stats = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!(stats.size, 75, "{stats:?}");
    // The resend is acknowledged as it was before (a duplicate), not as out of order.
    let ack = c.insert(chunk(1, 0, 25, false)).await.unwrap().into_inner();
    assert_eq!(ack.stored, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recent_delivers_everything_once_in_replies_that_fit() {
    let dir = tempdir("recent");
    // 1 MiB messages: a Recent reply holds at most ~3/4 MiB.
    let (_p, addr, _m) = server(
        &dir,
        &["--max-message-mib", "1", "--max-query-message-kib", "64"],
    )
    .await;
    let mut c = client(&addr).await;
    let (obs_dim, _) = shape();
    let per = 8 * obs_dim + 4 + 48;
    let total: u32 = 3 * (1 << 20) / per as u32 / 25 * 25;
    for traj in 0..total / 25 {
        c.insert(chunk(u64::from(traj) + 1, 0, 25, false))
            .await
            .unwrap();
    }
    // max = 2³²−1: answered with what fits, and the rest is delivered by the next calls.
    let mut got = 0u32;
    let mut calls = 0;
    while got < total {
        let b = c
            .recent(pb::RecentRequest {
                max: u32::MAX,
                peek: false,
            })
            .await
            .unwrap()
            .into_inner();
        let n = b.rewards.len() as u32 / 4;
        assert!(n > 0);
        got += n;
        calls += 1;
    }
    assert_eq!(got, total);
    assert!(calls >= 3, "{calls} replies for over 3 MiB");
    // Two waiting Recents are both served, neither told the service stopped.
    let waiters: Vec<_> = (0..2)
        .map(|_| {
            let mut c = c.clone();
            tokio::spawn(async move {
                c.recent(pb::RecentRequest {
                    max: 25,
                    peek: false,
                })
                .await
            })
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(300)).await;
    c.insert(chunk(900_001, 0, 25, false)).await.unwrap();
    c.insert(chunk(900_002, 0, 25, false)).await.unwrap();
    for w in waiters {
        let r = tokio::time::timeout(Duration::from_secs(10), w)
            .await
            .expect("a waiting Recent was not served")
            .unwrap();
        assert_eq!(r.unwrap().into_inner().rewards.len(), 100);
    }
    // Sampling is not held up by the Recent drain.
    let t = Instant::now();
    c.sample(pb::SampleRequest {
        recent_max: 0,
        batch_size: 32,
        batches: 1,
    })
    .await
    .unwrap();
    assert!(t.elapsed() < Duration::from_secs(10));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sample_too_large_to_send_is_refused_before_it_is_built() {
    let dir = tempdir("sample");
    let (p, addr, _m) = server(&dir, &[]).await;
    let mut c = client(&addr).await;
    for traj in 0..40 {
        c.insert(chunk(traj + 1, 0, 25, false)).await.unwrap();
    }
    let (base, _) = p.rss_mib();
    let t = Instant::now();
    let e = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 65536,
            batches: 16,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{}", e.message());
    assert!(e.message().contains("message limit"), "{}", e.message());
    assert!(t.elapsed() < Duration::from_secs(10));
    let (_, peak) = p.rss_mib();
    assert!(
        peak - base < 100.0,
        "a refused sample grew the server by {:.0} MiB",
        peak - base
    );
    // The largest sample that fits is built in pieces and sent.
    let (obs_dim, _) = shape();
    let fits = (hec_proto::MAX_MESSAGE_BYTES * 3 / 4 / (8 * obs_dim + 4 + 48)) as u32;
    let r = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: fits / 2,
            batches: 2,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.batches.len(), 2);
    assert_eq!(r.batches[1].rewards.len() as u32, fits / 2 * 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sample_streams_nobody_reads_hold_a_bounded_share_of_the_server() {
    let dir = tempdir("unread");
    // A 64 MiB budget of streamed replies over all streams.
    let (p, addr, _m) = server(&dir, &["--max-streamed-mib", "64"]).await;
    let mut c = client(&addr).await;
    for traj in 0..40 {
        c.insert(chunk(traj + 1, 0, 25, false)).await.unwrap();
    }
    let (base, _) = p.rss_mib();
    // Replies of about 48 MiB that no one reads, on 8 streams of their own connections (each
    // such stream took about 480 MiB before: replies queued in the server without bound).
    let (obs_dim, _) = shape();
    let big = (48 << 20) / (8 * obs_dim + 4 + 48) as u32;
    let mut held = Vec::new();
    for _ in 0..8 {
        let mut hog = client(&addr).await;
        let s = hog
            .sample_stream(pb::SampleRequest {
                recent_max: 0,
                batch_size: big,
                batches: 1,
            })
            .await
            .unwrap()
            .into_inner();
        held.push((hog, s));
    }
    // Give the server time to sample what it would.
    tokio::time::sleep(Duration::from_secs(12)).await;
    let (now, peak) = p.rss_mib();
    // The budget (64 MiB) plus the one reply being encoded and the buffers of the replies
    // sent into the streams' HTTP/2 windows.
    assert!(
        peak - base < 400.0,
        "eight unread streams grew the server by {:.0} MiB (peak), {:.0} MiB now",
        peak - base,
        now - base
    );
    // Everything else is still served while they hold their share.
    let t = Instant::now();
    c.insert(chunk(1000, 0, 25, false)).await.unwrap();
    let r = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 32,
            batches: 1,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.batches[0].rewards.len(), 32 * 4);
    assert!(t.elapsed() < Duration::from_secs(10));
    // A reader that does read gets its replies once the hogs are gone.
    drop(held);
    let mut reader = client(&addr).await;
    let mut s = reader
        .sample_stream(pb::SampleRequest {
            recent_max: 0,
            batch_size: 64,
            batches: 2,
        })
        .await
        .unwrap()
        .into_inner();
    for _ in 0..20 {
        let reply = tokio::time::timeout(Duration::from_secs(10), s.message())
            .await
            .expect("a reply within 10 s")
            .unwrap()
            .unwrap();
        assert_eq!(reply.batches.len(), 2);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn small_defects_an_outside_client_found_stay_fixed() {
    let dir = tempdir("small");
    let (_p, addr, _m) = server(&dir, &[]).await;
    let mut c = client(&addr).await;
    c.insert(chunk(1, 0, 25, false)).await.unwrap();
    // Recent with max 0 takes nothing (it took and consumed one transition).
    for peek in [false, true] {
        let e = c
            .recent(pb::RecentRequest { max: 0, peek })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains("at least 1"), "{e:?}");
    }
    let all = c
        .recent(pb::RecentRequest {
            max: 100,
            peek: true,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        all.rewards.len(),
        25 * 4,
        "every transition still there to take"
    );
    // A page token past the end ends the listing.
    let r = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_token: u64::MAX.to_string(),
            page_size: 2,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(
        r.trajectories.is_empty() && r.next_page_token.is_empty(),
        "{r:?}"
    );
    // Errors do not echo unbounded input.
    let e = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_token: "x".repeat(500_000),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().len() < 200);
    // Malformed protobuf is the client's error, not the server's.
    let mut raw = RawClient::connect(&addr).await.unwrap();
    let mut call = raw.call("/hec.v1.Memory/Nearest", None).await.unwrap();
    let garbage = bytes::Bytes::from_static(&[0x0a, 0xff, 0xff]);
    send_all(&mut call.body, frame_header(3), false)
        .await
        .unwrap();
    send_all(&mut call.body, garbage, true).await.unwrap();
    let (code, msg) = status_of(call.response, Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!(code, INVALID_ARGUMENT, "{msg}");
    // Reflection speaks v1 and v1alpha, and lists what this server serves.
    for v in ["v1", "v1alpha"] {
        let path = format!("/grpc.reflection.{v}.ServerReflection/ServerReflectionInfo");
        let mut call = raw.call(&path, None).await.unwrap();
        // ServerReflectionRequest { list_services: "" } (field 7, length 0).
        send_all(&mut call.body, frame_header(2), false)
            .await
            .unwrap();
        send_all(
            &mut call.body,
            bytes::Bytes::from_static(&[0x3a, 0x00]),
            true,
        )
        .await
        .unwrap();
        let a = hec::abuse::answer(call.response, Duration::from_secs(5))
            .await
            .unwrap();
        assert_eq!(a.code, 0, "{v}: {}", a.message);
        let text = String::from_utf8_lossy(&a.data);
        assert!(text.contains("hec.v1.Memory"), "{v}: {text}");
        assert!(!text.contains("hec.v1.Params"), "{v}: {text}");
    }
    // One token for both roles is refused at start.
    let token = dir.join("token");
    std::fs::write(&token, "the-same-secret-token-for-both\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hec"))
        .args([
            "memory-server",
            "--listen",
            &format!("127.0.0.1:{}", free_port()),
            "--token-file",
            token.to_str().unwrap(),
            "--read-token-file",
            token.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("same token"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_data_directory_stays_bounded_however_much_is_logged() {
    let dir = tempdir("logs");
    let data = dir.join("data");
    // No snapshot by count or time: only the log outgrowing the last snapshots (≥ 1 MiB)
    // retires logs.
    let (_p, addr, _m) = server(
        &dir,
        &[
            "--data-dir",
            data.to_str().unwrap(),
            "--durability",
            "buffered",
            "--snapshot-every",
            "1000000000",
            "--snapshot-seconds",
            "100000",
        ],
    )
    .await;
    let mut c = client(&addr).await;
    // (bytes of logs, of snapshots, of everything)
    let size = |d: &Path| -> (u64, u64, u64) {
        let (mut logs, mut snaps, mut all) = (0, 0, 0);
        for e in std::fs::read_dir(d).unwrap() {
            // A file retired or renamed while listing is simply not counted.
            let Ok(e) = e else { continue };
            let Ok(meta) = e.metadata() else { continue };
            let n = meta.len();
            all += n;
            let name = e.file_name().to_string_lossy().to_string();
            if name.starts_with("wal-") {
                logs += n;
            } else if name.ends_with(".snap") {
                snaps = snaps.max(n);
            }
        }
        (logs, snaps, all)
    };
    let mut logged = 0u64;
    let (mut peak, mut snapshot) = (0u64, 0u64);
    for traj in 0..8000u64 {
        let ch = chunk(traj + 1, 0, 25, false);
        logged += prost::Message::encoded_len(&ch) as u64;
        c.insert(ch).await.unwrap();
        if traj % 100 == 0 {
            let (_, snap, all) = size(&data);
            peak = peak.max(all);
            snapshot = snapshot.max(snap);
        }
    }
    let (logs, snap, all) = size(&data);
    peak = peak.max(all);
    snapshot = snapshot.max(snap);
    // The memory holds 10 000 transitions; its snapshot is `snapshot` bytes. Two snapshots
    // are kept, and a log is retired by the next snapshot once it outgrows LOG_CAP_SNAPSHOTS
    // times the last one (at least 1 MiB each): the directory stays within the two kept
    // snapshots, the one being written, two full logs and what is logged while that snapshot
    // is written (counted as one more snapshot's size), whatever was logged (before, one log
    // grew with everything ever acknowledged).
    let per = hec_memory::persist::LOG_CAP_SNAPSHOTS;
    assert!(snapshot > 0, "no snapshot was written");
    assert!(
        logged > (4 + 2 * per) * snapshot + (8 << 20),
        "{logged} bytes logged"
    );
    let bound = (4 + 2 * per) * snapshot.max(1 << 20) + (2 << 20);
    assert!(
        peak < bound,
        "the data directory reached {peak} bytes (bound {bound}) for {logged} logged (logs now {logs})"
    );
}
