//! `hec bench abuse`: a real training run (memory server with its data directory, learner,
//! actor, each its own process on loopback) measured for `seconds` undisturbed and then for
//! `seconds` while attackers on loopback do at once what an outside client found:
//!
//! - **half-sent messages**: 16 clients each declare a 64 MiB Insert, send half and stall
//!   until the server ends the call, then start again a second later;
//! - **silent sockets**: 1100 TCP connections that never speak, reopened as they are closed;
//! - **inserts whose callers leave, and inserts that cannot be stored**: every 10 s, 20
//!   inserts of 50 MB at once with a 50 ms deadline; every second an 8 MB chunk with a NaN;
//! - **huge samples**: Sample(65536 × 16) ten times a second.
//!
//! Each attacker paces itself as written: flat out, on the two cores this runs on, they
//! measure how the operating system shares the CPU between attackers and the training run
//! rather than what the server bounds.
//!
//! Reports the actor's acknowledged chunks/s in both phases and their ratio, the server's peak
//! resident memory in both, Stats latency percentiles in both, and `acked_lost`: steps the
//! actor saw acknowledged that the memory did not store.

use crate::abuse::{half_message, status_of, RawClient};
use crate::bench::load::{answering, Killed};
use anyhow::{bail, Context, Result};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Settings of one abuse run.
#[derive(Clone, Debug)]
pub struct AbuseArgs {
    /// Seconds of each phase (undisturbed, then under attack).
    pub seconds: f64,
    /// The memory server's `--durability` (`sync` or `buffered`).
    pub durability: String,
    /// Output JSON (None: print only).
    pub out: Option<PathBuf>,
}

fn port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

fn start(args: &[&str]) -> Result<Killed> {
    let exe = std::env::current_exe().context("finding the hec binary")?;
    Ok(Killed(
        Command::new(exe)
            .args(args)
            .env("RUST_LOG", "error")
            .stdout(Stdio::null())
            .spawn()
            .with_context(|| format!("starting hec {}", args[0]))?,
    ))
}

/// CPU seconds (user + system) process `pid` has used, from /proc.
fn cpu_s(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| crate::bench::stat_cpu_seconds(&s))
        .unwrap_or(0.0)
}

/// What one phase measured.
struct Phase {
    seconds: f64,
    acked: f64,
    peak_rss: f64,
    stats_ms: Vec<f64>,
    stats_failed: u64,
    /// Re-plans of the memory during the phase, and the longest one's seconds.
    replans: u64,
    longest_replan_s: f64,
    /// CPU seconds used by the server, the actor, the learner and the attackers' process.
    cpu: [f64; 4],
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

impl Phase {
    fn json(&self) -> serde_json::Value {
        let mut s = self.stats_ms.clone();
        s.sort_by(f64::total_cmp);
        let r = |v: f64| (v * 100.0).round() / 100.0;
        serde_json::json!({
            "seconds": r(self.seconds),
            "actor_acked_chunks": self.acked,
            "actor_chunks_per_s": r(self.acked / self.seconds),
            "server_peak_rss_mb": r(self.peak_rss),
            "stats_calls": s.len(),
            "stats_failed": self.stats_failed,
            "stats_p50_ms": r(percentile(&s, 0.5)),
            "stats_p99_ms": r(percentile(&s, 0.99)),
            "stats_max_ms": r(percentile(&s, 1.0)),
            "cpu_s": {
                "server": r(self.cpu[0]),
                "actor": r(self.cpu[1]),
                "learner": r(self.cpu[2]),
                "attackers": r(self.cpu[3]),
            },
            "memory_replans": self.replans,
            "longest_replan_s": r(self.longest_replan_s),
        })
    }
}

/// Runs one phase: the actor's acknowledged chunks, the server's resident memory every
/// 100 ms and a Stats call every 20 ms.
async fn phase(
    seconds: f64,
    pids: [u32; 4],
    actor_metrics: &str,
    probe: &mut MemoryClient<hec_proto::security::AuthChannel>,
) -> Phase {
    let pid = pids[0];
    let cpus = || {
        [
            cpu_s(pids[0]),
            cpu_s(pids[1]),
            cpu_s(pids[2]),
            cpu_s(pids[3]),
        ]
    };
    let cpu_before = cpus();
    let acked = || crate::metrics::scrape(actor_metrics, "hec_actor_chunks_acked_total");
    let before = acked().await.unwrap_or(0.0);
    let started = Instant::now();
    let mut peak: f64 = 0.0;
    let mut stats_ms = Vec::new();
    let mut stats_failed = 0;
    let mut last_rss = Instant::now() - Duration::from_secs(1);
    let (mut replans, mut first_replans, mut longest_replan_s) = (0, None, 0.0f64);
    while started.elapsed().as_secs_f64() < seconds {
        if last_rss.elapsed() >= Duration::from_millis(100) {
            peak = peak.max(crate::bench::load::rss_mib(pid).0);
            last_rss = Instant::now();
        }
        let t = Instant::now();
        let mut req = tonic::Request::new(pb::StatsRequest {});
        req.set_timeout(Duration::from_secs(5));
        match probe.stats(req).await {
            Ok(r) => {
                stats_ms.push(t.elapsed().as_secs_f64() * 1000.0);
                let r = r.into_inner();
                let first = *first_replans.get_or_insert(r.replans);
                if r.replans > replans.max(first) {
                    longest_replan_s = longest_replan_s.max(r.replan_seconds);
                }
                replans = r.replans;
            }
            Err(_) => stats_failed += 1,
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let seconds = started.elapsed().as_secs_f64();
    let after = acked().await.unwrap_or(before);
    let cpu_after = cpus();
    Phase {
        cpu: std::array::from_fn(|i| cpu_after[i] - cpu_before[i]),
        seconds,
        acked: after - before,
        peak_rss: peak.max(crate::bench::load::rss_mib(pid).0),
        stats_ms,
        stats_failed,
        replans: replans - first_replans.unwrap_or(replans),
        longest_replan_s,
    }
}

/// What the attackers did.
#[derive(Default)]
struct Tally {
    half_sent: AtomicU64,
    half_sent_failed: AtomicU64,
    silent_opened: AtomicU64,
    bad_inserts: AtomicU64,
    abandoned_inserts: AtomicU64,
    huge_samples: AtomicU64,
}

impl Tally {
    fn json(&self) -> serde_json::Value {
        let t = |c: &AtomicU64| c.load(Ordering::Relaxed);
        serde_json::json!({
            "half_sent_messages": t(&self.half_sent),
            "half_sent_failed_by_server": t(&self.half_sent_failed),
            "silent_sockets_opened": t(&self.silent_opened),
            "nan_inserts_of_8_mb": t(&self.bad_inserts),
            "inserts_of_50_mb_abandoned_after_50_ms": t(&self.abandoned_inserts),
            "samples_65536x16": t(&self.huge_samples),
        })
    }
}

/// `hec bench abuse --attack ADDR`: the attackers alone against the memory server at `addr`
/// for `seconds`; prints what they did as JSON.
pub fn attack_only(addr: &str, seconds: f64) -> Result<serde_json::Value> {
    let cfg = hec_core::config::Config::load_for(
        Some(hec_core::config::AlgoName::Optionem),
        Some("four-rooms"),
        None,
    )?;
    let spec = hec_core::env::make(&cfg.env, 0)
        .context("the four-rooms environment")?
        .spec();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let stop = Arc::new(AtomicBool::new(false));
    let tally = Arc::new(Tally::default());
    let tasks = attack(
        rt.handle(),
        addr.to_string(),
        spec.obs_dim,
        cfg.num_options(),
        stop.clone(),
        tally.clone(),
    );
    std::thread::sleep(Duration::from_secs_f64(seconds));
    stop.store(true, Ordering::Relaxed);
    for t in &tasks {
        t.abort();
    }
    rt.shutdown_timeout(Duration::from_secs(2));
    Ok(tally.json())
}

/// A chunk of `steps` steps of the memory's shape; `nan`: its last reward is NaN.
fn junk(traj: u64, steps: u32, obs_dim: usize, k: usize, nan: bool) -> pb::Chunk {
    let mut c = hec_core::trajectory::Chunk::new(traj, 0, obs_dim, 1);
    let obs = vec![0.25; obs_dim];
    for t in 0..steps {
        let r = if nan && t + 1 == steps { f32::NAN } else { 0.0 };
        c.push(&obs, 0, &[0.0], r, &obs, 0, (1 << k) - 1, 0, 1);
    }
    c.into()
}

/// Pauses `d` unless `stop` is set first.
async fn pause(stop: &AtomicBool, d: Duration) {
    let until = Instant::now() + d;
    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn attack(
    rt: &tokio::runtime::Handle,
    target: String,
    obs_dim: usize,
    k: usize,
    stop: Arc<AtomicBool>,
    tally: Arc<Tally>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = Vec::new();
    let url = format!("http://{target}");
    let per_step = 8 * obs_dim + 40;
    // Item 2: 16 clients each declare a 64 MiB Insert, send half of it and stall; when the
    // server ends the call they start again a second later.
    for _ in 0..16 {
        let (target, stop, tally) = (target.clone(), stop.clone(), tally.clone());
        tasks.push(rt.spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                let Ok(mut c) = RawClient::connect(&target).await else {
                    pause(&stop, Duration::from_secs(1)).await;
                    continue;
                };
                let Ok(mut call) = c.call("/hec.v1.Memory/Insert", None).await else {
                    pause(&stop, Duration::from_secs(1)).await;
                    continue;
                };
                tally.half_sent.fetch_add(1, Ordering::Relaxed);
                let _ = half_message(&mut call.body, 64 << 20, 32 << 20).await;
                if let Ok((code, _)) = status_of(call.response, Duration::from_secs(120)).await {
                    if code != 0 {
                        tally.half_sent_failed.fetch_add(1, Ordering::Relaxed);
                    }
                }
                pause(&stop, Duration::from_secs(1)).await;
            }
        }));
    }
    // Item 3: 1100 TCP connections that never speak, reopened as the server closes them.
    {
        let (target, stop, tally) = (target.clone(), stop.clone(), tally.clone());
        tasks.push(rt.spawn(async move {
            let mut socks: Vec<tokio::net::TcpStream> = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                // Open ones have nothing to read; closed ones read end of stream or an error.
                socks.retain(|s| {
                    let mut b = [0u8; 1];
                    matches!(s.try_read(&mut b), Err(ref e) if e.kind() == std::io::ErrorKind::WouldBlock)
                });
                while socks.len() < 1100 && !stop.load(Ordering::Relaxed) {
                    match tokio::net::TcpStream::connect(&target).await {
                        Ok(s) => {
                            socks.push(s);
                            tally.silent_opened.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(_) => break,
                    }
                }
                pause(&stop, Duration::from_millis(500)).await;
            }
        }));
    }
    // Item 4: every 10 s, 20 inserts of 50 MB at once whose callers give up after 50 ms;
    // every second, an 8 MB insert with a NaN in it. (With a NaN, none of them could be
    // stored: the memory's contents stay the actor's.)
    for i in 0..20u64 {
        let (url, stop, tally) = (url.clone(), stop.clone(), tally.clone());
        tasks.push(rt.spawn(async move {
            let Ok(ch) = hec_proto::connect(url).await else {
                return;
            };
            let mut c = MemoryClient::new(ch).max_encoding_message_size(64 << 20);
            let big = junk(
                1 << 50 | i,
                (50_000_000 / per_step) as u32,
                obs_dim,
                k,
                true,
            );
            while !stop.load(Ordering::Relaxed) {
                let mut req = tonic::Request::new(big.clone());
                req.set_timeout(Duration::from_millis(50));
                let _ = c.insert(req).await;
                tally.abandoned_inserts.fetch_add(1, Ordering::Relaxed);
                pause(&stop, Duration::from_secs(10)).await;
            }
        }));
    }
    {
        let (url, stop, tally) = (url.clone(), stop.clone(), tally.clone());
        tasks.push(rt.spawn(async move {
            let Ok(ch) = hec_proto::connect(url).await else {
                return;
            };
            let mut c = MemoryClient::new(ch).max_encoding_message_size(64 << 20);
            let bad = junk(1 << 51, (8_000_000 / per_step) as u32, obs_dim, k, true);
            while !stop.load(Ordering::Relaxed) {
                let _ = c.insert(bad.clone()).await;
                tally.bad_inserts.fetch_add(1, Ordering::Relaxed);
                pause(&stop, Duration::from_secs(1)).await;
            }
        }));
    }
    // Item 7: Sample(65536 × 16) ten times a second.
    {
        let (url, stop, tally) = (url.clone(), stop.clone(), tally.clone());
        tasks.push(rt.spawn(async move {
            let Ok(ch) = hec_proto::connect(url).await else {
                return;
            };
            let mut c = MemoryClient::new(ch).max_decoding_message_size(64 << 20);
            while !stop.load(Ordering::Relaxed) {
                let _ = c
                    .sample(pb::SampleRequest {
                        recent_max: 0,
                        batch_size: 65536,
                        batches: 16,
                    })
                    .await;
                tally.huge_samples.fetch_add(1, Ordering::Relaxed);
                pause(&stop, Duration::from_millis(100)).await;
            }
        }));
    }
    tasks
}

/// Runs both phases and returns (and writes) the report.
pub fn abuse(a: &AbuseArgs) -> Result<serde_json::Value> {
    if !a.seconds.is_finite() || a.seconds < 5.0 {
        bail!("--seconds must be at least 5");
    }
    let dir = std::env::temp_dir().join(format!("hec-abuse-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (mem, mem_metrics, params, actor_metrics) = (
        format!("127.0.0.1:{}", port()?),
        format!("127.0.0.1:{}", port()?),
        format!("127.0.0.1:{}", port()?),
        format!("127.0.0.1:{}", port()?),
    );
    let data = dir.join("data");
    let server = start(&[
        "memory-server",
        "--listen",
        &mem,
        "--metrics",
        &mem_metrics,
        "--data-dir",
        data.to_str().context("temp dir")?,
        "--durability",
        &a.durability,
    ])?;
    let pid = server.0.id();
    let mem_url = format!("http://{mem}");
    let params_url = format!("http://{params}");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let report = rt.block_on(async {
        let mut probe = answering(&mem_url).await;
        let learner = start(&["learner", "--memory", &mem_url, "--listen", &params])?;
        let actor = start(&[
            "actor",
            "--memory",
            &mem_url,
            "--params",
            &params_url,
            "--metrics",
            &actor_metrics,
        ])?;
        // Warm-up: the actor connected and acknowledged, the learner sampling.
        let warm = Instant::now();
        loop {
            let acked = crate::metrics::scrape(&actor_metrics, "hec_actor_chunks_acked_total").await;
            let samples = probe.stats(pb::StatsRequest {}).await?.into_inner().samples;
            if acked.unwrap_or(0.0) > 0.0 && samples > 0 {
                break;
            }
            if warm.elapsed() > Duration::from_secs(120) {
                bail!("the training run did not start within 120 s");
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        tokio::time::sleep(Duration::from_secs(5)).await;
        let quiet = phase(
            a.seconds,
            [pid, actor.0.id(), learner.0.id(), std::process::id()],
            &actor_metrics,
            &mut probe,
        )
        .await;
        // The attackers run as a process of their own: once at the lowest priority (as
        // attackers elsewhere would not take this host's CPU; the server's handling of their
        // traffic still does), once at the training run's.
        let mut loud = Vec::new();
        for niced in [true, false] {
            let exe = std::env::current_exe().context("finding the hec binary")?;
            let secs = format!("{}", a.seconds + 1.0);
            let mut cmd = if niced {
                let mut c = Command::new("nice");
                c.args(["-n", "19"]).arg(&exe);
                c
            } else {
                Command::new(&exe)
            };
            let attackers = cmd
                .args(["bench", "abuse", "--attack", &mem, "--seconds", &secs])
                .env("RUST_LOG", "error")
                .stdout(Stdio::piped())
                .spawn()
                .context("starting the attackers")?;
            let apid = attackers.id();
            tokio::time::sleep(Duration::from_millis(500)).await;
            let p = phase(
                a.seconds,
                [pid, actor.0.id(), learner.0.id(), apid],
                &actor_metrics,
                &mut probe,
            )
            .await;
            let out = tokio::task::spawn_blocking(move || attackers.wait_with_output()).await??;
            let tally: serde_json::Value =
                serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
            loud.push((niced, p, tally));
            // Let the server settle before the next phase.
            tokio::time::sleep(Duration::from_secs(5)).await;
        }
        // Every step the actor saw acknowledged is held: the memory counts each transition
        // it stored once (a resend acknowledged as a duplicate stores nothing and its
        // original was counted), and the attackers stored nothing.
        let m = |name: &'static str| {
            let mem_metrics = mem_metrics.clone();
            async move { crate::metrics::scrape(&mem_metrics, name).await.unwrap_or(f64::NAN) }
        };
        let acked_steps = crate::metrics::scrape(&actor_metrics, "hec_actor_steps_acked_total")
            .await
            .unwrap_or(f64::NAN);
        let stats = probe.stats(pb::StatsRequest {}).await?.into_inner();
        let acked_lost = (acked_steps - stats.inserted as f64).max(0.0);
        let r = |v: f64| (v * 1000.0).round() / 1000.0;
        let quiet_rate = quiet.acked / quiet.seconds;
        let attacked: Vec<serde_json::Value> = loud
            .iter()
            .map(|(niced, p, tally)| {
                let mut j = p.json();
                j["attackers_niced"] = serde_json::json!(niced);
                j["actor_rate_ratio"] = serde_json::json!(r(p.acked / p.seconds / quiet_rate));
                j["peak_rss_ratio"] = serde_json::json!(r(p.peak_rss / quiet.peak_rss));
                j["attack"] = tally.clone();
                j
            })
            .collect();
        let main = &loud[0].1;
        anyhow::Ok(serde_json::json!({
            "command": format!("hec bench abuse --seconds {} --durability {}", a.seconds, a.durability),
            "build": if cfg!(debug_assertions) { "dev" } else { "release" },
            "without_attack": quiet.json(),
            "under_attack": attacked,
            "actor_rate_ratio": r(main.acked / main.seconds / quiet_rate),
            "actor_rate_ratio_target": 0.8,
            "peak_rss_ratio": r(main.peak_rss / quiet.peak_rss),
            "peak_rss_ratio_target": "< 2",
            "stats_p99_ms_under_attack": attacked[0]["stats_p99_ms"],
            "stats_p99_ms_under_attack_target": 50.0,
            "acked_lost": acked_lost,
            "acked_lost_unit": "steps the actor saw acknowledged beyond the transitions the memory stored",
            "actor_steps_acked": acked_steps,
            "memory_inserted": stats.inserted,
            "memory_duplicates": m("hec_memory_duplicates_total").await,
            "memory_size": stats.size,
            "server_counters": {
                "messages_too_large": m("hec_grpc_messages_too_large_total").await,
                "receive_over_budget": m("hec_grpc_receive_over_budget_total").await,
                "receive_evicted": m("hec_grpc_receive_evicted_total").await,
                "receive_timed_out": m("hec_grpc_receive_timed_out_total").await,
                "connections_silent": m("hec_grpc_connections_silent_total").await,
                "connections_refused": m("hec_grpc_connections_refused_total").await,
                "inserts_refused_busy": m("hec_memory_inserts_refused_busy_total").await,
            },
        }))
    })?;
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
    if let Some(out) = &a.out {
        crate::bench::write_json(out, &report)?;
    }
    Ok(report)
}
