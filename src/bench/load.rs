//! `hec bench load`: a memory server process under `streams` concurrent actor Push streams
//! on loopback for `seconds`, twice in one run: with no data directory, then with one (so
//! every acknowledgement is a durable one). Reports what was acknowledged and lost, the
//! acknowledgement latencies, the snapshots taken and bytes written to disk, the server's
//! resident memory (which must stay bounded by its capacity once the ring is full), and
//! `durable_over_memory`: the durable run's acknowledged transitions per second over the
//! memory-only run's.

use anyhow::{bail, Context, Result};
use hec_core::config::{AlgoName, Config};
use hec_core::trajectory::{Chunk, TERMINAL};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Settings of one load run.
#[derive(Clone, Debug)]
pub struct LoadArgs {
    /// Concurrent Push streams, each on its own connection, as separate actors would be.
    pub streams: usize,
    /// Seconds of load.
    pub seconds: f64,
    /// Memory capacity in transitions (small enough that the ring fills and wraps).
    pub capacity: usize,
    /// Chunks each stream keeps in flight before waiting for acknowledgements.
    pub in_flight: usize,
    /// `sync` or `buffered` (see `hec memory-server --durability`), each beside a
    /// memory-only run; `none`: the memory-only run alone.
    pub durability: String,
    /// Output JSON (None: print only).
    pub out: Option<PathBuf>,
}

/// Steps per chunk and chunks per trajectory.
const CHUNK: u32 = 25;
const PER_TRAJECTORY: u32 = 4;

/// A child process killed and reaped when dropped.
pub(crate) struct Killed(pub(crate) Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A client of the memory server at `url` once it answers `Stats` (waits as long as it takes).
pub(crate) async fn answering(url: &str) -> MemoryClient<hec_proto::security::AuthChannel> {
    loop {
        if let Ok(ch) = hec_proto::connect(url.to_string()).await {
            let mut c = MemoryClient::new(ch);
            if c.stats(pb::StatsRequest {}).await.is_ok() {
                return c;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// (VmRSS, VmHWM) of process `pid` in MiB, from /proc (zeros when it cannot be read).
pub fn rss_mib(pid: u32) -> (f64, f64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(0.0, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// Steps `first..first + CHUNK` of trajectory `traj`, as an actor sends them: each step's s′
/// is the next step's s.
fn chunk(traj: u64, first: u32, obs_dim: usize, k: usize) -> pb::Chunk {
    let mut c = Chunk::new(traj, first, obs_dim, 1);
    let obs_at = |t: u32| {
        let mut obs = vec![0.0; obs_dim];
        obs[0] = (traj % 977) as f32;
        obs[1 % obs_dim] = t as f32;
        obs
    };
    for t in first..first + CHUNK {
        let (obs, next) = (obs_at(t), obs_at(t + 1));
        let flags = if t + 1 == CHUNK * PER_TRAJECTORY {
            TERMINAL
        } else {
            0
        };
        let o = (t as usize % k) as u32;
        c.push(
            &obs,
            o,
            &[(t % 4) as f32],
            0.5,
            &next,
            o,
            (1 << k) - 1,
            flags,
            1,
        );
    }
    c.into()
}

/// What one stream did.
#[derive(Default)]
struct StreamResult {
    sent: u64,
    acked: u64,
    transitions: u64,
    latencies_ms: Vec<f32>,
    error: Option<String>,
}

async fn stream(
    addr: String,
    id: u64,
    obs_dim: usize,
    k: usize,
    in_flight: usize,
    stop: Arc<AtomicBool>,
) -> StreamResult {
    let mut r = StreamResult::default();
    let mut c = match hec_proto::connect(addr).await {
        Ok(ch) => MemoryClient::new(ch),
        Err(e) => {
            r.error = Some(e.to_string());
            return r;
        }
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<pb::Chunk>(in_flight.max(1));
    let mut acks = match c
        .push(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
    {
        Ok(a) => a.into_inner(),
        Err(e) => {
            r.error = Some(e.to_string());
            return r;
        }
    };
    let window = Arc::new(tokio::sync::Semaphore::new(in_flight.max(1)));
    let (sent_tx, mut sent_rx) = tokio::sync::mpsc::unbounded_channel::<Instant>();
    let sender = {
        let window = window.clone();
        tokio::spawn(async move {
            let mut sent = 0u64;
            'outer: for n in 0u64.. {
                let traj = (id + 1) << 40 | n;
                for i in 0..PER_TRAJECTORY {
                    if stop.load(Ordering::Relaxed) {
                        break 'outer;
                    }
                    let Ok(permit) = window.acquire().await else {
                        break 'outer;
                    };
                    permit.forget();
                    let _ = sent_tx.send(Instant::now());
                    if tx.send(chunk(traj, i * CHUNK, obs_dim, k)).await.is_err() {
                        break 'outer;
                    }
                    sent += 1;
                }
            }
            sent
        })
    };
    loop {
        match acks.message().await {
            Ok(Some(a)) => {
                let Some(at) = sent_rx.recv().await else {
                    break;
                };
                r.latencies_ms.push(at.elapsed().as_secs_f32() * 1000.0);
                r.acked += 1;
                r.transitions += a.stored as u64;
                window.add_permits(1);
            }
            Ok(None) => break,
            Err(s) => {
                r.error = Some(s.to_string());
                break;
            }
        }
    }
    r.sent = sender.await.unwrap_or(0);
    r
}

fn percentile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    f64::from(sorted[i])
}

/// Bytes process `pid` has caused to be written to storage, from /proc (0 when unreadable).
fn written_bytes(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/io"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("write_bytes:"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0)
}

/// Runs the load and returns (and writes) the report. With a durability (`sync` or
/// `buffered`) the same load runs twice in this one run: first against a server with no
/// data directory, then against one with a data directory in that mode; the report is the
/// durable run's, with the memory-only run under `memory_only` and `durable_over_memory`,
/// the ratio of their acknowledged transitions per second. `none` runs the memory-only load
/// alone.
pub fn load(a: &LoadArgs) -> Result<serde_json::Value> {
    if a.streams == 0 || a.streams > 1024 || a.seconds.is_nan() || a.seconds <= 0.0 {
        bail!("--streams must be 1 to 1024 and --seconds positive");
    }
    if !matches!(a.durability.as_str(), "sync" | "buffered" | "none") {
        bail!(
            "--durability must be sync, buffered or none (no data directory), not {:?}",
            a.durability
        );
    }
    let memory = run(a, None)?;
    let report = if a.durability == "none" {
        memory
    } else {
        let mut durable = run(a, Some(&a.durability))?;
        let rate = |r: &serde_json::Value| r["transitions_per_s"].as_f64().unwrap_or(0.0);
        let ratio = rate(&durable) / rate(&memory).max(1.0);
        let keys = [
            "transitions_per_s",
            "p50_ms",
            "p99_ms",
            "max_ms",
            "lost",
            "peak_rss_mb",
            "disk_written_mb",
            "stream_errors",
        ];
        let baseline: serde_json::Map<String, serde_json::Value> = keys
            .iter()
            .map(|k| (k.to_string(), memory[*k].clone()))
            .collect();
        durable["memory_only"] = baseline.into();
        durable["durable_over_memory"] = ((ratio * 1000.0).round() / 1000.0).into();
        durable
    };
    if let Some(out) = &a.out {
        crate::bench::write_json(out, &report)?;
    }
    Ok(report)
}

/// One load against a fresh server: with a data directory in durability `durable`, or none.
fn run(a: &LoadArgs, durable: Option<&str>) -> Result<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("hec-load-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let toml = dir.join("hec.toml");
    std::fs::write(
        &toml,
        format!("[env]\nname = \"four-rooms\"\n[train]\nmemory_capacity = {}\nratio_slack = 1000000000\nlearning_starts = 1\n", a.capacity),
    )?;
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0")?;
        l.local_addr()?.port()
    };
    let listen = format!("127.0.0.1:{port}");
    let exe = std::env::current_exe().context("finding the hec binary")?;
    let mut cmd = Command::new(exe);
    cmd.args(["memory-server", "--listen", &listen, "--config"])
        .arg(&toml)
        .args(["--max-streams", "1024"]);
    if let Some(mode) = durable {
        cmd.arg("--data-dir")
            .arg(dir.join("data"))
            .args(["--durability", mode]);
    }
    let server = Killed(
        cmd
            // The server's own log level (its output goes to this process's stderr).
            .env(
                "RUST_LOG",
                std::env::var("HEC_LOAD_SERVER_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdout(Stdio::null())
            .spawn()
            .context("starting the memory server")?,
    );
    let pid = server.0.id();
    let cfg = Config::load_for(Some(AlgoName::Optionem), Some("four-rooms"), None)?;
    let spec = hec_core::env::make(&cfg.env, 0)
        .context("the four-rooms environment")?
        .spec();
    let (obs_dim, k) = (spec.obs_dim, cfg.num_options());
    let addr = format!("http://{listen}");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let report = rt.block_on(async {
        let mut probe = answering(&addr).await;
        let idle_rss = rss_mib(pid).0;
        let written_at_start = written_bytes(pid);
        let stop = Arc::new(AtomicBool::new(false));
        let started = Instant::now();
        let tasks: Vec<_> = (0..a.streams as u64)
            .map(|id| tokio::spawn(stream(addr.clone(), id, obs_dim, k, a.in_flight, stop.clone())))
            .collect();
        let mut rss_samples = Vec::new();
        while started.elapsed().as_secs_f64() < a.seconds {
            tokio::time::sleep(Duration::from_millis(500)).await;
            rss_samples.push((started.elapsed().as_secs_f64(), rss_mib(pid).0));
        }
        stop.store(true, Ordering::Relaxed);
        let mut results = Vec::new();
        for t in tasks {
            results.push(t.await?);
        }
        let seconds = started.elapsed().as_secs_f64();
        let stats = probe.stats(pb::StatsRequest {}).await?.into_inner();
        let written = written_bytes(pid).saturating_sub(written_at_start);
        let (_, peak) = rss_mib(pid);
        let mut lat: Vec<f32> = results.iter().flat_map(|r| r.latencies_ms.iter().copied()).collect();
        lat.sort_by(f32::total_cmp);
        let sent: u64 = results.iter().map(|r| r.sent).sum();
        let acked: u64 = results.iter().map(|r| r.acked).sum();
        let transitions: u64 = results.iter().map(|r| r.transitions).sum();
        let errors: Vec<String> = results.iter().filter_map(|r| r.error.clone()).collect();
        // After the ring filled (the first third of the run), resident memory must not grow.
        let third = rss_samples.iter().find(|s| s.0 >= seconds / 3.0).map_or(0.0, |s| s.1);
        let last = rss_samples.last().map_or(0.0, |s| s.1);
        let max_after = rss_samples
            .iter()
            .filter(|s| s.0 >= seconds / 3.0)
            .map(|s| s.1)
            .fold(0.0, f64::max);
        let durability = durable.unwrap_or("none");
        anyhow::Ok(serde_json::json!({
            "streams": a.streams,
            "seconds": (seconds * 10.0).round() / 10.0,
            "sent": sent,
            "acked": acked,
            "lost": sent - acked,
            "acked_transitions": transitions,
            "server_inserted": stats.inserted,
            "server_size": stats.size,
            "capacity": stats.capacity,
            "snapshots": stats.snapshots,
            "disk_written_mb": (written as f64 / (1 << 20) as f64).round(),
            "chunks_per_s": (acked as f64 / seconds).round(),
            "transitions_per_s": (transitions as f64 / seconds).round(),
            "p50_ms": (percentile(&lat, 0.50) * 100.0).round() / 100.0,
            "p99_ms": (percentile(&lat, 0.99) * 100.0).round() / 100.0,
            "max_ms": (percentile(&lat, 1.0) * 100.0).round() / 100.0,
            "idle_rss_mb": idle_rss.round(),
            "rss_mb_at_one_third": third.round(),
            "rss_mb_at_end": last.round(),
            "rss_mb_max_after_one_third": max_after.round(),
            "peak_rss_mb": peak.round(),
            "durability": durability,
            "build": if cfg!(debug_assertions) { "dev" } else { "release" },
            "in_flight_per_stream": a.in_flight,
            "chunk_steps": CHUNK,
            "stream_errors": errors,
            "command": format!("hec bench load --streams {} --seconds {} --capacity {} --durability {}", a.streams, a.seconds, a.capacity, a.durability),
        }))
    })?;
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(report)
}
