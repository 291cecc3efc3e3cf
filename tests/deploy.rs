//! What a cluster deployment relies on, against real processes on loopback: actor ids handed
//! out by the memory server never collide (1000 actors at once, across a crash), a memory
//! killed while it recovers a large table comes back with everything, a failing data
//! directory turns health NOT_SERVING, and a data directory of another shape is archived by
//! `hec memory-reset` for a fresh start.

mod common;

use common::{connect, exit_status, free_port, open_config, spawn, spawn_logged, Proc};
use hec_core::trajectory::{Chunk, TERMINAL};
use hec_proto::security::AuthChannel;
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn tempdir(name: &str) -> PathBuf {
    common::tempdir("deploy", name)
}

/// `steps` steps from `first` of trajectory `traj`, the last one terminal when `last`.
fn chunk(traj: u64, first: u32, steps: u32, last: bool) -> Chunk {
    let (obs_dim, k) = common::memory_shape();
    let mut c = Chunk::new(traj, first, obs_dim, 1);
    for t in first..first + steps {
        let mut obs = vec![0.0; obs_dim];
        obs[(t as usize) % obs_dim] = 1.0;
        let flags = if last && t + 1 == first + steps {
            TERMINAL
        } else {
            0
        };
        c.push(
            &obs,
            (t as usize % k) as u32,
            &[(t % 4) as f32],
            (t % 3) as f32,
            &obs,
            (t as usize % k) as u32,
            (1 << k) - 1,
            flags,
            1,
        );
    }
    c
}

fn memory_server(listen: &str, cfg: &Path, data: Option<&Path>, log: &Path) -> Proc {
    let mut args = vec![
        "memory-server",
        "--listen",
        listen,
        "--config",
        cfg.to_str().unwrap(),
        // Everything stays in the log: recovery replays all of it.
        "--snapshot-every",
        "100000000",
        "--snapshot-seconds",
        "100000",
    ];
    if let Some(d) = data {
        args.extend(["--data-dir", d.to_str().unwrap()]);
    }
    spawn_logged(&args, Some(log))
}

/// 1000 registrations at once, each on its own connection and through the actor's own
/// registration (with its retries), as 1000 actor processes starting together would, for 1–3
/// ids each.
async fn register_many(addr: &str, n: u32) -> Vec<(u32, u32)> {
    let mut tasks = tokio::task::JoinSet::new();
    for i in 0..n {
        let addr = addr.to_string();
        tasks.spawn(async move {
            let count = 1 + i % 3;
            let first = hec_actor::grpc::register(
                &addr,
                &Default::default(),
                count,
                &format!("actor-{i}"),
                Duration::from_secs(120),
            )
            .await
            .expect("ids handed out");
            (first, count)
        });
    }
    let mut out = Vec::new();
    while let Some(r) = tasks.join_next().await {
        out.push(r.unwrap());
    }
    out
}

fn ids_of(blocks: &[(u32, u32)]) -> Vec<u32> {
    blocks
        .iter()
        .flat_map(|&(first, n)| first..first + n)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_thousand_actors_started_at_once_get_distinct_ids_also_after_a_crash() {
    let dir = tempdir("ids");
    let cfg = open_config(&dir, 10_000);
    let data = dir.join("data");
    let addr_s = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{addr_s}");
    let log = dir.join("memory.log");
    let deadline = Instant::now() + Duration::from_secs(120);
    let server = memory_server(&addr_s, &cfg, Some(&data), &log);
    connect(&addr, deadline).await;
    let before = ids_of(&register_many(&addr, 1000).await);
    let unique: HashSet<u32> = before.iter().copied().collect();
    assert_eq!(unique.len(), before.len(), "an id was handed out twice");
    assert!(before.iter().all(|&id| (1..1 << 24).contains(&id)));

    // A crash (no chance to write anything more) and a restart on the same data directory:
    // no id handed out before comes again.
    server.signal("-9");
    drop(server);
    let server = memory_server(&addr_s, &cfg, Some(&data), &log);
    connect(&addr, deadline).await;
    let after = ids_of(&register_many(&addr, 100).await);
    assert!(
        after.iter().all(|id| !unique.contains(id)),
        "an id from before the crash came again"
    );
    // Bad counts are refused with the rule.
    let mut c = connect(&addr, deadline).await;
    let e = c
        .register_actors(pb::RegisterActorsRequest {
            count: 0,
            name: String::new(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("1..=256"), "{}", e.message());

    // Real actor processes with no --id: each environment loop's trajectories carry an id of
    // its own.
    let mut actors: Vec<Proc> = (0..3)
        .map(|_| {
            spawn(&[
                "actor",
                "--memory",
                &addr,
                "--params",
                "http://127.0.0.1:9",
                "--config",
                cfg.to_str().unwrap(),
                "--envs",
                "2",
                "--episodes",
                "1",
            ])
        })
        .collect();
    for a in &mut actors {
        let s = exit_status(a, deadline, "actors did not finish").await;
        assert!(s.success(), "an actor failed: {s}");
    }
    let listed = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_size: 1000,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let owners: HashSet<u64> = listed.trajectories.iter().map(|t| t.id >> 40).collect();
    assert_eq!(owners.len(), 6, "3 actors × 2 environments: {owners:?}");
    assert!(owners.iter().all(|&o| !unique.contains(&(o as u32))));
    drop(server);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Pushes `n` trajectories of 100 steps, acknowledged one by one.
async fn fill(c: &mut MemoryClient<AuthChannel>, n: u64) -> u64 {
    for traj in 1..=n {
        c.insert(pb::Chunk::from(chunk(traj, 0, 100, true)))
            .await
            .expect("stored");
    }
    n * 100
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_memory_killed_during_recovery_of_a_large_table_comes_back_with_everything() {
    let dir = tempdir("recovery");
    let cfg = open_config(&dir, 200_000);
    let data = dir.join("data");
    let addr_s = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{addr_s}");
    let log = dir.join("memory.log");
    let deadline = Instant::now() + Duration::from_secs(300);
    let server = memory_server(&addr_s, &cfg, Some(&data), &log);
    let mut c = connect(&addr, deadline).await;
    let stored = fill(&mut c, 2000).await;
    drop(c);
    server.signal("-9");
    drop(server);

    // Restarted, and killed again before it serves (while it replays the log), twice; then
    // left to finish. Each restart begins recovery again from what is on disk, which the
    // interrupted recoveries did not damage.
    for attempt in 0..2 {
        let server = memory_server(&addr_s, &cfg, Some(&data), &log);
        // Recovery has begun once the server holds the data directory's lock (its pid in
        // LOCK); kill it a little later, before it serves.
        let pid = server.0.id().to_string();
        while !std::fs::read_to_string(data.join("LOCK")).is_ok_and(|s| s.trim() == pid) {
            assert!(
                Instant::now() < deadline,
                "attempt {attempt}: recovery never began"
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        let up = tokio::net::TcpStream::connect(&addr_s).await.is_ok();
        assert!(
            !up,
            "attempt {attempt}: recovery ended within 100 ms; the table is too small to interrupt it"
        );
        server.signal("-9");
    }
    let t0 = Instant::now();
    let server = memory_server(&addr_s, &cfg, Some(&data), &log);
    let mut c = connect(&addr, deadline).await;
    let recovery = t0.elapsed();
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!(s.size, stored, "every acknowledged transition is back");
    assert_eq!(s.trajectories, 2000);
    assert_eq!(s.recovery_lost_bytes, 0);
    eprintln!(
        "recovered {stored} transitions from the log in {:.2} s",
        recovery.as_secs_f64()
    );
    drop(server);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A small tmpfs of its own under `dir` (the test runs as root, as CI does), unmounted when
/// dropped; `None` where mounting is not allowed.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(dir: &Path, size: &str) -> Option<Self> {
        let at = dir.join("disk");
        std::fs::create_dir_all(&at).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&at)
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self(at))
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

fn health(addr: &str) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["health", "--addr", addr, "--timeout", "5"])
        .output()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_turns_health_not_serving_so_that_probes_restart_the_memory() {
    let dir = tempdir("disk");
    let Some(disk) = SmallDisk::mount(&dir, "3m") else {
        // Not root: nothing can make a real disk fail here. CI runs as root, where this runs.
        eprintln!("skipped: cannot mount a small tmpfs (not root)");
        return;
    };
    let cfg = open_config(&dir, 100_000);
    let addr_s = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{addr_s}");
    let log = dir.join("memory.log");
    let deadline = Instant::now() + Duration::from_secs(120);
    let server = memory_server(&addr_s, &cfg, Some(&disk.0.join("data")), &log);
    let mut c = connect(&addr, deadline).await;
    assert!(
        health(&addr).status.success(),
        "serving while the disk has room"
    );
    // Each chunk is ~85 kB in the log: the 3 MiB disk fills within 40 of them.
    let mut refused = None;
    for traj in 1..=200u64 {
        if let Err(e) = c.insert(pb::Chunk::from(chunk(traj, 0, 100, true))).await {
            refused = Some(e);
            break;
        }
    }
    let e = refused.expect("a full disk refuses the insert");
    assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
    // The probe's view: NOT_SERVING within a commit tick, while Stats still answers.
    let t0 = Instant::now();
    loop {
        let o = health(&addr);
        if !o.status.success() {
            let err = String::from_utf8_lossy(&o.stderr).to_string();
            assert!(err.contains("not serving"), "{err}");
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "health stayed SERVING"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert!(s.size > 0);
    drop(server);
    drop(disk);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_data_directory_of_another_shape_is_archived_by_memory_reset_and_the_memory_starts_empty()
{
    let dir = tempdir("reset");
    let data = dir.join("data");
    let addr_s = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{addr_s}");
    let log = dir.join("memory.log");
    let deadline = Instant::now() + Duration::from_secs(120);
    let small = open_config(&dir, 5_000);
    let server = memory_server(&addr_s, &small, Some(&data), &log);
    let mut c = connect(&addr, deadline).await;
    fill(&mut c, 10).await;
    // Held by a server: refused, nothing moved.
    let hec = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_hec"))
            .args(args)
            .output()
            .unwrap()
    };
    let o = hec(&["memory-reset", "--data-dir", data.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("in use by another memory server"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(data.is_dir());
    drop(c);
    server.signal("-9");
    drop(server);

    // Another capacity: the old directory is refused, and says how to reset it.
    let big = dir.join("big.toml");
    std::fs::write(
        &big,
        std::fs::read_to_string(&small)
            .unwrap()
            .replace("5000", "6000"),
    )
    .unwrap();
    let mut refused = memory_server(&addr_s, &big, Some(&data), &log);
    let status = exit_status(&mut refused, deadline, "a mismatched data dir was accepted").await;
    assert!(!status.success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("hec memory-reset"), "{text}");

    let o = hec(&["memory-reset", "--data-dir", data.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let archived = PathBuf::from(String::from_utf8_lossy(&o.stdout).trim());
    assert!(archived.is_dir() && !data.exists());
    assert!(archived
        .file_name()
        .unwrap()
        .to_string_lossy()
        .starts_with("data.archived-"));
    let server = memory_server(&addr_s, &big, Some(&data), &log);
    let mut c = connect(&addr, deadline).await;
    let s = c.stats(pb::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!((s.size, s.capacity), (0, 6000));
    drop(server);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_memory_servers_peak_resident_memory_stays_within_hec_config_resources() {
    let dir = tempdir("footprint");
    let cfg = open_config(&dir, 100_000);
    let data = dir.join("data");
    let addr_s = format!("127.0.0.1:{}", free_port());
    let metrics = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{addr_s}");
    let log = dir.join("memory.log");
    let deadline = Instant::now() + Duration::from_secs(300);
    let server = spawn_logged(
        &[
            "memory-server",
            "--listen",
            &addr_s,
            "--metrics",
            &metrics,
            "--config",
            cfg.to_str().unwrap(),
            "--data-dir",
            data.to_str().unwrap(),
            "--snapshot-every",
            "40000",
        ],
        Some(&log),
    );
    let mut c = connect(&addr, deadline).await;
    // Past capacity (evictions), with snapshots along the way and a last one at the end.
    fill(&mut c, 1300).await;
    loop {
        let n = hec::metrics::scrape(&metrics, "hec_memory_snapshots_total").await;
        if n.is_some_and(|n| n >= 3.0) {
            break;
        }
        assert!(Instant::now() < deadline, "no snapshots");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (_, hwm_mib) = server.rss_mib();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(["config", "--config", cfg.to_str().unwrap(), "--resources"])
        .args(["--snapshot-every", "40000"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let m = &v["memory_server"];
    let mib = |k: &str| m[k].as_u64().unwrap() as f64 / (1 << 20) as f64;
    eprintln!(
        "peak resident {hwm_mib:.0} MiB; estimated peak {:.0} MiB (table {:.0}, snapshot {:.0}), recommended {:.0}",
        mib("peak_bytes"),
        mib("table_bytes"),
        mib("snapshot_bytes"),
        mib("recommended_bytes")
    );
    assert!(
        hwm_mib <= mib("peak_bytes"),
        "the estimate is too low: an OOM kill waits at the limit"
    );
    assert!(
        hwm_mib >= mib("table_bytes") + mib("snapshot_bytes") * 0.5,
        "the table and the snapshot image are resident: an estimate far above is not one"
    );
    drop(server);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_shm_actor_past_the_memorys_shm_clients_stops_with_an_error_that_names_the_flag() {
    let dir = tempdir("shm-clients");
    let cfg = open_config(&dir, 10_000);
    let ns = format!("deploy-{}", std::process::id());
    let addr_s = format!("127.0.0.1:{}", free_port());
    let addr = format!("http://{addr_s}");
    let deadline = Instant::now() + Duration::from_secs(120);
    let _server = spawn_logged(
        &[
            "memory-server",
            "--listen",
            &addr_s,
            "--config",
            cfg.to_str().unwrap(),
            "--shm",
            "--shm-namespace",
            &ns,
            "--shm-clients",
            "2",
        ],
        Some(&dir.join("memory.log")),
    );
    connect(&addr, deadline).await;
    let log = dir.join("actor.log");
    // Three environment loops, one client each, for two slots.
    let mut actor = spawn_logged(
        &[
            "actor",
            "--transport",
            "shm",
            "--shm-namespace",
            &ns,
            "--memory",
            &addr,
            "--params",
            "http://127.0.0.1:9",
            "--config",
            cfg.to_str().unwrap(),
            "--envs",
            "3",
            "--episodes",
            "100000",
        ],
        Some(&log),
    );
    let status = exit_status(
        &mut actor,
        deadline,
        "the actor runs on without a slot for one of its environments",
    )
    .await;
    assert!(!status.success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("--shm-clients"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}
