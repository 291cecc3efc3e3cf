//! Faults with real processes on loopback: `kill -9` of the memory server during heavy ingest
//! (every acknowledged chunk is there after the restart, exactly once), an actor stopped with
//! SIGSTOP past every timeout and continued, and consumers that stop reading while the
//! server's memory stays bounded.

mod common;

use common::{connect, exit_status, free_port, open_config, spawn, spawn_logged, Proc};
use hec_core::trajectory::{Chunk, TERMINAL};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::Code;

/// Steps per chunk, and chunks per trajectory.
const CHUNK: u32 = 25;
const CHUNKS_PER_TRAJECTORY: u32 = 4;

fn tempdir(name: &str) -> PathBuf {
    common::tempdir("faults", name)
}

/// Observation and action sizes and K of the memory server's default (OptionEM, Four Rooms).
fn shape() -> (usize, usize) {
    common::memory_shape()
}

/// Steps `first .. first + CHUNK` of trajectory `traj`; every value derives from (traj, step).
fn chunk(traj: u64, first: u32, obs_dim: usize, k: usize) -> Chunk {
    let mut c = Chunk::new(traj, first, obs_dim, 1);
    let last = CHUNK * CHUNKS_PER_TRAJECTORY;
    for t in first..first + CHUNK {
        let mut obs = vec![0.0; obs_dim];
        obs[0] = (traj % 1000) as f32;
        obs[1 % obs_dim] = t as f32;
        let flags = if t + 1 == last { TERMINAL } else { 0 };
        let reward = ((traj * 31 + t as u64) % 7) as f32;
        c.push(
            &obs,
            (t as usize % k) as u32,
            &[(t % 4) as f32],
            reward,
            &obs,
            (t as usize % k) as u32,
            (1 << k) - 1,
            flags,
            1,
        );
    }
    c
}

fn memory_server(listen: &str, cfg: &Path, data: &Path, log: &Path, extra: &[&str]) -> Proc {
    let mut args = vec![
        "memory-server",
        "--listen",
        listen,
        "--config",
        cfg.to_str().unwrap(),
        "--data-dir",
        data.to_str().unwrap(),
        "--snapshot-every",
        "20000",
    ];
    args.extend_from_slice(extra);
    spawn_logged(&args, Some(log))
}

/// What one pusher knows: per trajectory, the steps acknowledged and the chunk whose fate
/// the crash left open.
#[derive(Default, Debug)]
struct Ledger {
    acked: HashMap<u64, u32>,
    in_flight: Option<(u64, u32)>,
}

/// Pushes trajectories `base + 0, 1, …` until a push fails; returns what was acknowledged.
async fn pusher(addr: String, base: u64, obs_dim: usize, k: usize, ledger: Arc<Mutex<Ledger>>) {
    let Ok(ch) = hec_proto::connect(addr).await else {
        return;
    };
    let mut c = MemoryClient::new(ch);
    for n in 0.. {
        let traj = base + n;
        for i in 0..CHUNKS_PER_TRAJECTORY {
            let first = i * CHUNK;
            ledger.lock().unwrap().in_flight = Some((traj, first));
            match c
                .insert(pb::Chunk::from(chunk(traj, first, obs_dim, k)))
                .await
            {
                Ok(_) => {
                    let mut l = ledger.lock().unwrap();
                    l.acked.insert(traj, first + CHUNK);
                    l.in_flight = None;
                }
                Err(_) => return,
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_during_heavy_ingest_loses_no_acknowledged_chunk_and_doubles_none() {
    let deadline = Instant::now() + Duration::from_secs(240);
    let dir = tempdir("kill9");
    let cfg = open_config(&dir, 1_000_000);
    let data = dir.join("data");
    let listen = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{listen}");
    let (obs_dim, k) = shape();
    let server = memory_server(&listen, &cfg, &data, &dir.join("server1.log"), &[]);
    let mut c = connect(&addr, deadline).await;

    // 16 concurrent pushers; kill -9 once enough is acknowledged for snapshots and a log tail.
    let ledgers: Vec<Arc<Mutex<Ledger>>> = (0..16).map(|_| Arc::default()).collect();
    let mut tasks = Vec::new();
    for (i, l) in ledgers.iter().enumerate() {
        tasks.push(tokio::spawn(pusher(
            addr.clone(),
            (i as u64 + 1) << 32,
            obs_dim,
            k,
            l.clone(),
        )));
    }
    loop {
        let acked: u64 = ledgers
            .iter()
            .map(|l| {
                l.lock()
                    .unwrap()
                    .acked
                    .values()
                    .map(|&v| v as u64)
                    .sum::<u64>()
            })
            .sum();
        if acked >= 50_000 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "ingest too slow: {acked} acknowledged"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.signal("-9");
    for t in tasks {
        t.await.unwrap();
    }
    drop(server);
    let acked_total: u64 = ledgers
        .iter()
        .map(|l| {
            l.lock()
                .unwrap()
                .acked
                .values()
                .map(|&v| v as u64)
                .sum::<u64>()
        })
        .sum();

    // Restart on the same data directory.
    let _server = memory_server(&listen, &cfg, &data, &dir.join("server2.log"), &[]);
    c = {
        drop(c);
        connect(&addr, deadline).await
    };
    let stats = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert!(
        stats.inserted >= acked_total,
        "{} stored, {acked_total} acknowledged",
        stats.inserted
    );
    let mut stored_total = 0u64;
    let ledgers: Vec<Ledger> = ledgers
        .iter()
        .map(|l| std::mem::take(&mut *l.lock().unwrap()))
        .collect();
    for l in &ledgers {
        let mut ids: Vec<u64> = l.acked.keys().copied().collect();
        ids.extend(l.in_flight.map(|f| f.0));
        ids.sort_unstable();
        ids.dedup();
        for id in ids {
            let acked = l.acked.get(&id).copied().unwrap_or(0);
            let open = l.in_flight.filter(|f| f.0 == id).map(|f| f.1 + CHUNK);
            let got = c.get_trajectory(pb::GetTrajectoryRequest { id }).await;
            let steps = match got {
                Ok(t) => Chunk::try_from(t.into_inner().steps.unwrap()).unwrap(),
                Err(s) if s.code() == Code::NotFound && acked == 0 => continue,
                Err(s) => panic!("trajectory {id} ({acked} steps acknowledged): {s:?}"),
            };
            let n = steps.len() as u32;
            assert_eq!(
                steps.first_step, 0,
                "trajectory {id} starts at its first step"
            );
            assert!(
                n == acked || Some(n) == open,
                "trajectory {id}: {n} steps stored, {acked} acknowledged, in flight up to {open:?}"
            );
            // Exactly the steps sent, once each, in order.
            let mut want = chunk(id, 0, obs_dim, k);
            for i in 1..n / CHUNK {
                let more = chunk(id, i * CHUNK, obs_dim, k);
                want.obs.extend(more.obs);
                want.rewards.extend(more.rewards);
            }
            assert_eq!(steps.rewards, want.rewards, "trajectory {id}'s rewards");
            assert_eq!(steps.obs, want.obs, "trajectory {id}'s observations");
            stored_total += n as u64;
        }
    }
    assert_eq!(
        stats.inserted, stored_total,
        "nothing stored twice or from nowhere"
    );

    // The pushers' open chunks, sent again: stored if they were not, refused as already
    // there if they were; then every trajectory finishes.
    for l in &ledgers {
        if let Some((id, first)) = l.in_flight {
            match c
                .insert(pb::Chunk::from(chunk(id, first, obs_dim, k)))
                .await
            {
                Ok(_) => {}
                Err(s) => {
                    assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
                    // Already stored: the memory expects the next chunk, or (for a
                    // trajectory's last chunk) says the trajectory ended with it.
                    let m = s.message();
                    assert!(
                        m.contains(&format!("expects step {}", first + CHUNK))
                            || m.contains(&format!("already ended at step {}", first + CHUNK - 1)),
                        "{m}"
                    );
                }
            }
        }
    }
    let after = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert!(after.inserted >= stats.inserted);
    let log = std::fs::read_to_string(dir.join("server2.log")).unwrap_or_default();
    assert!(!log.contains("ERROR"), "recovery reported errors:\n{log}");
}

async fn scrape_counter(addr: &str, name: &str) -> f64 {
    let body = tokio::task::spawn_blocking({
        let addr = addr.to_string();
        move || {
            use std::io::{Read, Write};
            let Ok(mut s) = std::net::TcpStream::connect(&addr) else {
                return String::new();
            };
            let _ = s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n");
            let mut out = String::new();
            let _ = s.read_to_string(&mut out);
            out
        }
    })
    .await
    .unwrap();
    body.lines()
        .find_map(|l| l.strip_prefix(name).and_then(|v| v.trim().parse().ok()))
        .unwrap_or(-1.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_actor_stopped_past_every_timeout_resumes_and_the_server_serves_on() {
    let deadline = Instant::now() + Duration::from_secs(120);
    let dir = tempdir("sigstop");
    let cfg = open_config(&dir, 200_000);
    let (mp, lp) = (free_port(), free_port());
    let (mem_listen, params_listen) = (format!("127.0.0.1:{mp}"), format!("127.0.0.1:{lp}"));
    let mem = format!("http://{mem_listen}");
    let params = format!("http://{params_listen}");
    let metrics = format!("127.0.0.1:{}", free_port());
    let cfg_s = cfg.to_str().unwrap();
    let _memory = spawn_logged(
        &[
            "memory-server",
            "--listen",
            &mem_listen,
            "--config",
            cfg_s,
            "--keepalive-s",
            "1",
            "--deadline-s",
            "2",
        ],
        Some(&dir.join("memory.log")),
    );
    let _learner = spawn(&[
        "learner",
        "--memory",
        &mem,
        "--listen",
        &params_listen,
        "--config",
        cfg_s,
        "--keepalive-s",
        "1",
    ]);
    let stopped = spawn(&[
        "actor",
        "--memory",
        &mem,
        "--params",
        &params,
        "--config",
        cfg_s,
        "--metrics",
        &metrics,
    ]);
    let _other = spawn(&[
        "actor", "--memory", &mem, "--params", &params, "--config", cfg_s,
    ]);
    let mut c = connect(&mem, deadline).await;
    let acked = loop {
        let a = scrape_counter(&metrics, "hec_actor_chunks_acked_total").await;
        if a > 0.0 {
            break a;
        }
        assert!(
            Instant::now() < deadline,
            "the actor never got an acknowledgement"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    stopped.signal("-STOP");
    let before = c
        .stats(pb::StatsRequest {})
        .await
        .unwrap()
        .into_inner()
        .inserted;
    // Longer than the keepalive (1 s, dropped after 2) and the deadline (2 s).
    tokio::time::sleep(Duration::from_secs(6)).await;
    let during = c
        .stats(pb::StatsRequest {})
        .await
        .expect("the server answers while an actor is stopped")
        .into_inner()
        .inserted;
    assert!(
        during > before,
        "the other actor goes on: {before} → {during}"
    );
    stopped.signal("-CONT");
    loop {
        let a = scrape_counter(&metrics, "hec_actor_chunks_acked_total").await;
        if a > acked {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the continued actor never pushed again ({a} acknowledged)"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn consumers_that_stop_reading_do_not_grow_the_server() {
    let deadline = Instant::now() + Duration::from_secs(120);
    let dir = tempdir("stalled");
    let cfg = open_config(&dir, 50_000);
    let listen = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{listen}");
    let (obs_dim, k) = shape();
    let server = spawn_logged(
        &[
            "memory-server",
            "--listen",
            &listen,
            "--config",
            cfg.to_str().unwrap(),
        ],
        Some(&dir.join("memory.log")),
    );
    let mut c = connect(&addr, deadline).await;
    for traj in 0..500u64 {
        for i in 0..CHUNKS_PER_TRAJECTORY {
            c.insert(pb::Chunk::from(chunk(traj, i * CHUNK, obs_dim, k)))
                .await
                .unwrap();
        }
    }
    let (base_rss, _) = server.rss_mib();
    // Eight sample streams of big batches that nobody reads, and eight Push streams whose
    // acknowledgements nobody reads while their chunks keep coming.
    let mut held = Vec::new();
    for i in 0..8u64 {
        // Each on a connection of its own, as separate learners and actors would be.
        let mut stalled = connect(&addr, deadline).await;
        held.push(
            stalled
                .sample_stream(pb::SampleRequest {
                    recent_max: 0,
                    batch_size: 1024,
                    batches: 2,
                })
                .await
                .unwrap()
                .into_inner(),
        );
        let chunks: Vec<pb::Chunk> = (0..1000u64)
            .flat_map(|t| (0..CHUNKS_PER_TRAJECTORY).map(move |j| (t, j)))
            .map(|(t, j)| pb::Chunk::from(chunk(((i + 1) << 40) + t, j * CHUNK, obs_dim, k)))
            .collect();
        let mut pushing = connect(&addr, deadline).await;
        tokio::spawn(async move {
            // The response is taken and never read.
            let _acks = pushing.push(tokio_stream::iter(chunks)).await;
            tokio::time::sleep(Duration::from_secs(3600)).await;
        });
    }
    let mut peak = 0.0f64;
    for _ in 0..30 {
        tokio::time::sleep(Duration::from_millis(200)).await;
        peak = peak.max(server.rss_mib().0);
    }
    // Bounded by the flow-control windows and the per-stream queues (a few replies each), not
    // by what the streams would produce unread (thousands of batches a second).
    assert!(
        peak - base_rss < 300.0,
        "server grew from {base_rss:.0} to {peak:.0} MiB with stalled consumers"
    );
    // And it still serves.
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert!(s.size <= s.capacity);
    drop(held);
}

fn checkpoints(dir: &Path) -> Vec<u64> {
    let mut v: Vec<u64> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .filter_map(|e| {
                    e.file_name()
                        .to_str()?
                        .strip_prefix("learner-")?
                        .strip_suffix(".ckpt")?
                        .parse()
                        .ok()
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort_unstable();
    v
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_learner_resumes_from_its_checkpoint_and_actors_follow() {
    let deadline = Instant::now() + Duration::from_secs(180);
    let dir = tempdir("learner");
    let ckpt = dir.join("ckpt");
    let (mp, lp) = (free_port(), free_port());
    let (mem_listen, params_listen) = (format!("127.0.0.1:{mp}"), format!("127.0.0.1:{lp}"));
    let (mem, params) = (
        format!("http://{mem_listen}"),
        format!("http://{params_listen}"),
    );
    let metrics = format!("127.0.0.1:{}", free_port());
    let _memory = spawn(&["memory-server", "--listen", &mem_listen]);
    let learner_args = [
        "learner",
        "--memory",
        &mem,
        "--listen",
        &params_listen,
        "--checkpoint-dir",
        ckpt.to_str().unwrap(),
        "--checkpoint-every-s",
        "0.5",
    ];
    let learner = spawn_logged(&learner_args, Some(&dir.join("learner1.log")));
    let _actor = spawn(&[
        "actor",
        "--memory",
        &mem,
        "--params",
        &params,
        "--metrics",
        &metrics,
    ]);
    // Train until a checkpoint past a few hundred steps is on disk.
    let saved = loop {
        if let Some(&s) = checkpoints(&ckpt).last().filter(|&&s| s >= 300) {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "no checkpoint past 300 steps: {:?}",
            checkpoints(&ckpt)
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    // The published version catches up with the saved state within one publication interval.
    let before = loop {
        let v = hec::distributed::latest_version(&params)
            .await
            .expect("learner up");
        if v >= saved {
            break v;
        }
        assert!(Instant::now() < deadline, "published {v}, saved {saved}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    learner.signal("-9");
    drop(learner);
    let learner = spawn_logged(&learner_args, Some(&dir.join("learner2.log")));
    // The restarted learner starts from its checkpoint, not from 0...
    let first = loop {
        if let Ok(v) = hec::distributed::latest_version(&params).await {
            break v;
        }
        assert!(
            Instant::now() < deadline,
            "the restarted learner did not come up"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(
        first >= saved,
        "resumed at version {first}, the newest checkpoint was {saved}"
    );
    // ...goes on past where the killed one was, and the actor takes its parameters.
    loop {
        let v = hec::distributed::latest_version(&params).await.unwrap_or(0);
        let acting = scrape_counter(&metrics, "hec_actor_param_version").await;
        if v > before && acting > before as f64 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "learner at {v}, actor at {acting}, killed at {before}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let log = std::fs::read_to_string(dir.join("learner2.log")).unwrap_or_default();
    assert!(!log.contains("ERROR"), "{log}");
    drop(learner);
    // `hec eval` acts with the newest checkpoint of the directory.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["eval", "--episodes", "2", "--checkpoint"])
        .arg(&ckpt)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["version"].as_u64().unwrap() >= saved, "{v}");
    assert_eq!(v["episodes"], 2, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_server_on_the_same_data_dir_refuses_to_start_and_names_the_holder() {
    let dir = tempdir("lock");
    let cfg = open_config(&dir, 10_000);
    let data = dir.join("data");
    let first_addr = format!("127.0.0.1:{}", free_port());
    let first = memory_server(&first_addr, &cfg, &data, &dir.join("first.log"), &[]);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut c = connect(&format!("http://{first_addr}"), deadline).await;
    let (obs_dim, k) = shape();
    c.insert(pb::Chunk::from(chunk(7, 0, obs_dim, k)))
        .await
        .expect("the first server stores");

    // The second exits at once with an error naming the first's pid, and binds nothing.
    let second_addr = format!("127.0.0.1:{}", free_port());
    let log = dir.join("second.log");
    let mut second = memory_server(&second_addr, &cfg, &data, &log, &[]);
    let status = exit_status(
        &mut second,
        deadline,
        "the second server is still running on a held data directory",
    )
    .await;
    assert!(!status.success());
    let text = std::fs::read_to_string(&log).unwrap();
    let pid = first.0.id().to_string();
    assert!(
        text.contains("in use by another memory server") && text.contains(&pid),
        "{text}"
    );
    assert!(
        std::net::TcpStream::connect(&second_addr).is_err(),
        "nothing listens for the refused server"
    );
    // The first serves on, its data untouched.
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!(s.size, CHUNK as u64);

    // Once the holder is gone the directory can be taken, with what it stored.
    drop(first);
    let third_addr = format!("127.0.0.1:{}", free_port());
    let _third = memory_server(&third_addr, &cfg, &data, &dir.join("third.log"), &[]);
    let mut c = connect(&format!("http://{third_addr}"), deadline).await;
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!(s.size, CHUNK as u64, "the acknowledged chunk survived");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_damaged_log_stops_a_real_server_unless_data_loss_is_allowed() {
    let deadline = Instant::now() + Duration::from_secs(120);
    let dir = tempdir("damaged");
    let cfg = open_config(&dir, 100_000);
    let data = dir.join("data");
    let (obs_dim, k) = shape();
    let listen = format!("127.0.0.1:{}", free_port());
    let server = memory_server(&listen, &cfg, &data, &dir.join("first.log"), &[]);
    let mut c = connect(&format!("http://{listen}"), deadline).await;
    // Ten one-chunk trajectories, acknowledged (so logged and fsynced), then kill -9.
    for traj in 0..10u64 {
        for i in 0..CHUNKS_PER_TRAJECTORY {
            c.insert(pb::Chunk::from(chunk(traj, i * CHUNK, obs_dim, k)))
                .await
                .unwrap();
        }
    }
    server.signal("-9");
    drop(server);
    // Four flipped bytes in the middle of the newest log.
    let mut logs: Vec<PathBuf> = std::fs::read_dir(&data)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "log"))
        .collect();
    logs.sort();
    let log = logs.pop().expect("a log");
    let mut bytes = std::fs::read(&log).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 4] {
        *b ^= 0xff;
    }
    std::fs::write(&log, &bytes).unwrap();

    // A plain restart refuses, naming the damage and the flag, and binds nothing.
    let listen2 = format!("127.0.0.1:{}", free_port());
    let refused_log = dir.join("refused.log");
    let mut refused = memory_server(&listen2, &cfg, &data, &refused_log, &[]);
    let status = exit_status(
        &mut refused,
        deadline,
        "the server started on a damaged log",
    )
    .await;
    assert!(!status.success());
    let text = std::fs::read_to_string(&refused_log).unwrap();
    assert!(
        text.contains("log damaged") && text.contains("--allow-data-loss"),
        "{text}"
    );
    assert_eq!(
        std::fs::read(&log).unwrap(),
        bytes,
        "the refused start changed the log"
    );

    // With --allow-data-loss it serves everything but the damaged record, and says so.
    let listen3 = format!("127.0.0.1:{}", free_port());
    let _server = memory_server(
        &listen3,
        &cfg,
        &data,
        &dir.join("third.log"),
        &["--allow-data-loss"],
    );
    let mut c = connect(&format!("http://{listen3}"), deadline).await;
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    let all = (10 * CHUNK * CHUNKS_PER_TRAJECTORY) as u64;
    assert!(s.recovery_lost_bytes > 0, "{s:?}");
    // One damaged record (one chunk), and the chunks after it in that trajectory.
    assert!(
        s.size < all && s.size >= all - (CHUNK * CHUNKS_PER_TRAJECTORY) as u64,
        "{} of {all} transitions back: {s:?}",
        s.size
    );
    assert_eq!(
        s.size + CHUNK as u64 * (1 + s.recovery_unapplied_chunks),
        all,
        "what is back, the lost chunk and the unapplied ones make up everything"
    );
}
