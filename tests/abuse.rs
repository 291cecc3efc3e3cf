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
    let d = std::env::temp_dir().join(format!("hec-abuse-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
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
    let mut args = vec![
        "memory-server",
        "--listen",
        &addr,
        "--metrics",
        &metrics,
        "--config",
        cfg.to_str().unwrap(),
    ];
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
    let addr = addr.to_string();
    let name = name.to_string();
    tokio::task::spawn_blocking(move || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
            .unwrap();
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        out.lines()
            .find_map(|l| {
                l.strip_prefix(name.as_str())
                    .filter(|r| r.starts_with(' '))
                    .and_then(|v| v.trim().parse().ok())
            })
            .unwrap_or(-1.0)
    })
    .await
    .unwrap()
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
    let cfg = hec_core::config::Config::load_for(
        Some(hec_core::config::AlgoName::Optionem),
        Some("four-rooms"),
        None,
    )
    .unwrap();
    let obs_dim = hec_core::env::make(&cfg.env, 0).unwrap().spec().obs_dim;
    let k = cfg.num_options();
    let mut honest = MemoryClient::new(hec_proto::connect(format!("http://{addr}")).await.unwrap());
    let mut ch = hec_core::trajectory::Chunk::new(7, 0, obs_dim, 1);
    let obs = vec![0.5; obs_dim];
    ch.push(&obs, 0, &[1.0], 1.0, &obs, 0, (1 << k) - 1, 0, 1);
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
    let ack = honest.insert(pb::Chunk::from(ch)).await;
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
    // The open call still works.
    let mut body = open.body;
    send_all(&mut body, frame_header(0), true).await.unwrap();
    let (code, msg) = status_of(open.response, Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!(code, INVALID_ARGUMENT, "an empty chunk is refused: {msg}");
}
