//! `hec memory-server` as a real process on loopback, and `hec query` against it.

use hec_core::trajectory::{Chunk, OPTION_START, TERMINAL};
use hec_proto::v1::memory_client::MemoryClient;
mod common;

use common::free_port;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn query(addr: &str, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["query", "--addr", addr])
        .args(args)
        .output()
        .expect("hec query runs")
}

#[test]
fn memory_server_process_stores_what_is_pushed_and_query_prints_it() {
    let port = free_port();
    let listen = format!("127.0.0.1:{port}");
    let addr = format!("http://{listen}");
    let _server = Server(
        Command::new(env!("CARGO_BIN_EXE_hec"))
            .args(["memory-server", "--listen", &listen])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("memory server starts"),
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let o = query(&addr, &["stats"]);
        if o.status.success() {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("stats json");
            assert_eq!(v["size"], 0);
            assert_eq!(v["capacity"], 100_000);
            break;
        }
        assert!(Instant::now() < deadline, "memory server did not answer");
        std::thread::sleep(Duration::from_millis(100));
    }

    // Push one Four Rooms trajectory with a real gRPC client.
    let mut chunk = Chunk::new(7, 0, 104, 1);
    for t in 0..5usize {
        let mut obs = vec![0.0; 104];
        obs[t] = 1.0;
        let mut next = vec![0.0; 104];
        next[t + 1] = 1.0;
        let last = t == 4;
        let flags = if t == 0 { OPTION_START } else { 0 } | if last { TERMINAL } else { 0 };
        chunk.push(
            &obs,
            2,
            &[3.0],
            if last { 1.0 } else { 0.0 },
            &next,
            2,
            0b1111,
            flags,
            0,
        );
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("rt");
    rt.block_on(async {
        let mut c = MemoryClient::connect(addr.clone()).await.expect("connect");
        let ack = c
            .insert(hec_proto::v1::Chunk::from(chunk.clone()))
            .await
            .expect("insert")
            .into_inner();
        assert_eq!(ack.stored, 5);
    });

    let o = query(&addr, &["trajectory", "7"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["rewards"], serde_json::json!([0.0, 0.0, 0.0, 0.0, 1.0]));
    assert_eq!(v["options"], serde_json::json!([2, 2, 2, 2, 2]));
    assert_eq!(v["finished"], true);
    // With no target nets yet every bootstrap is 0. The Four Rooms default planner is the soft
    // horizon average (λ = 0.9): of the horizons h = 0 ..= 4−t from step t only the longest
    // reaches the reward, so R_t = (λγ)^(4−t) / Σ_h λ^h (the max planner would give the
    // discounted reward sum γ^(4−t)); the floor at the one-step value r_t lifts the last step
    // to 1.
    let r1: Vec<f64> = serde_json::from_value(v["r1"].clone()).expect("r1");
    let (gamma, lambda) = (0.99f64, 0.9f64);
    for (t, r) in r1.iter().enumerate() {
        let h = 4 - t as i32;
        let weights: f64 = (0..=h).map(|k| lambda.powi(k)).sum();
        let want = (lambda * gamma).powi(h) / weights;
        assert!((r - want).abs() < 1e-5, "R1[{t}] = {r}, want {want}");
    }
    let o = query(&addr, &["top-k", "1"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["trajectories"][0]["id"], 7);
    let obs: Vec<String> = (0..104)
        .map(|i| if i == 2 { "1".into() } else { "0".into() })
        .collect();
    let o = query(&addr, &["nearest", "--obs", &obs.join(","), "--k", "1"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v[0]["step"], 2);
    let o = query(&addr, &["trajectory", "99"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("99"));
    // The address without its scheme, as hec-gym takes it, works too.
    let o = query(&listen, &["stats"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("stats json");
    assert_eq!(v["size"], 5);
    assert_eq!(v["snapshots"], 0, "no data directory, no snapshots: {v}");
}

#[test]
fn query_against_nothing_says_how_to_start_a_server_and_lists_only_client_flags() {
    let o = query(&format!("127.0.0.1:{}", free_port()), &["stats"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("hec memory-server --listen"), "{err}");
    assert!(!err.contains("scheme"), "{err}");
    let o = query("ftp://127.0.0.1:1", &["stats"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("expected host:port"), "{err}");
    // `hec query --help` and `hec actor --help` list what a client presents, not a server's
    // certificate or limits.
    for cmd in ["query", "actor"] {
        let o = Command::new(env!("CARGO_BIN_EXE_hec"))
            .args([cmd, "--help"])
            .output()
            .expect("hec runs");
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(
            help.contains("--token-file") && help.contains("--tls-ca"),
            "{cmd}: {help}"
        );
        for server_only in [
            "--tls-cert",
            "--tls-key",
            "--max-streams",
            "--deadline-s",
            "--idle-s",
        ] {
            assert!(
                !help.contains(server_only),
                "{cmd} --help lists {server_only}"
            );
        }
    }
}

#[test]
fn an_actor_with_no_memory_server_says_what_it_waits_for() {
    let port = free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args([
            "actor",
            "--memory",
            &format!("127.0.0.1:{port}"),
            "--id",
            "5",
            "--episodes",
            "100000",
        ])
        .env("RUST_LOG", "warn")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("actor starts");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut seen = Vec::new();
    let said = loop {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(line) if line.contains("waiting for the memory server") => break Some(line),
            Ok(line) => seen.push(line),
            Err(_) if Instant::now() > deadline => break None,
            Err(_) => {}
        }
    };
    let _ = child.kill();
    let _ = child.wait();
    let said = said.unwrap_or_else(|| panic!("no waiting message within 20 s: {seen:?}"));
    assert!(said.contains(&format!("127.0.0.1:{port}")), "{said}");
}
