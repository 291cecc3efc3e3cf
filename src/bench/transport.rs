//! `hec bench transport`: insert and sample rates of the memory over gRPC and over iceoryx2
//! shared memory, beside DeepMind Reverb's (its anchor script, run by the same command just
//! before ours), in transitions per second. Inserts count from the client's send to the
//! server's acknowledgement of the stored chunk; samples from the memory to a decoded batch in
//! the client (`sample_per_s` through `SampleStream`, as the learner pulls; also one unary
//! `Sample` after another).
//!
//! Our side: one memory service (the real one: validation, trajectory stitching, planning on
//! insert, the rate limiter opened wide) behind its gRPC server on loopback and its
//! shared-memory front end, on a runtime of its own; writers and the sampler are clients in
//! the same process, as Reverb's are processes on the same host. A transition carries
//! obs f32[obs], next obs f32[obs], action f32[act], reward, option, next option, option mask,
//! flags and parameter version (Reverb's: obs, action, reward, done, option: we move more bytes
//! per transition). Items are `item_steps`-step chunks of 1000-step trajectories.
//!
//! Each transport's insert rate is measured `repeats` times, gRPC and shared memory
//! alternating, and the median is reported beside every measurement: this machine has modes
//! that last a measurement or two, and a single one of either side can be caught in one.
//!
//! Beside the rates: the writers' own CPU time per stored transition (the actor's cost of the
//! transport: the gRPC client runtime's threads, the shared-memory writer threads; from
//! `/proc`, so Linux only), and the acknowledgement latency of one chunk at a time (p50, p99;
//! no load behind it) over each transport.

use crate::bench::stat_cpu_seconds;
use anyhow::{bail, Context, Result};
use hec_core::trajectory::{Chunk, OPTION_START, TERMINAL};
use hec_memory::{MemoryConfig, ServiceConfig};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Settings of the transport benchmark (`hec bench transport`'s flags).
#[derive(clap::Args, Clone, Debug)]
pub struct TransportArgs {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 8.0)]
    pub seconds: f64,
    /// Insert measurements per transport, gRPC and shared memory alternating (the rates
    /// reported are their medians).
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Concurrent writers.
    #[arg(long, default_value_t = 1)]
    pub writers: usize,
    /// Steps per inserted item.
    #[arg(long, default_value_t = 100)]
    pub item_steps: usize,
    /// Transitions per sample request.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Observation width.
    #[arg(long, default_value_t = 30)]
    pub obs: usize,
    /// Action width.
    #[arg(long, default_value_t = 8)]
    pub act: usize,
    /// A Python with `dm-reverb` installed, to run Reverb's anchor first.
    #[arg(long)]
    pub reverb_python: Option<PathBuf>,
    /// The Reverb anchor script.
    #[arg(long, default_value = "bench/peers/reverb_bench.py")]
    pub reverb_script: PathBuf,
    /// Output JSON.
    #[arg(long, default_value = "docs/bench/transport.json")]
    pub out: PathBuf,
}

const TRAJ_LEN: usize = 1000;

/// The three chunk shapes of a trajectory: its first, a middle and its last chunk.
fn templates(item_steps: usize, obs: usize, act: usize) -> [pb::Chunk; 3] {
    let make = |first: bool, last: bool| {
        let mut c = Chunk::new(0, 0, obs, act);
        let o: Vec<f32> = (0..obs).map(|i| i as f32 * 0.01).collect();
        let a: Vec<f32> = (0..act).map(|i| i as f32 * 0.1).collect();
        for t in 0..item_steps {
            let flags = if first && t == 0 { OPTION_START } else { 0 }
                | if last && t + 1 == item_steps {
                    TERMINAL
                } else {
                    0
                };
            c.push(&o, 1, &a, 0.5, &o, 1, 0b1111, flags, 0);
        }
        pb::Chunk::from(c)
    };
    [make(true, false), make(false, false), make(false, true)]
}

/// The `n`-th chunk a writer sends: trajectory `writer << 40 | n / per_traj`.
fn nth(t: &[pb::Chunk; 3], writer: usize, n: u64, item_steps: usize) -> pb::Chunk {
    let per_traj = (TRAJ_LEN / item_steps).max(1) as u64;
    let k = n % per_traj;
    let mut c = t[if k == 0 {
        0
    } else if k + 1 == per_traj {
        2
    } else {
        1
    }]
    .clone();
    c.trajectory = ((writer as u64 + 1) << 40) | (n / per_traj);
    c.first_step = (k as usize * item_steps) as u32;
    c
}

/// Runs the Reverb anchor and returns its JSON line.
fn reverb(a: &TransportArgs, python: &PathBuf) -> Result<serde_json::Value> {
    let mut cmd = std::process::Command::new(python);
    cmd.arg(&a.reverb_script)
        .args(["--obs", &a.obs.to_string(), "--act", &a.act.to_string()])
        .args(["--seconds", &a.seconds.to_string()])
        .args(["--writers", &a.writers.to_string()])
        .args(["--batch", &a.batch.to_string()])
        .args(["--item-steps", &a.item_steps.to_string()]);
    crate::bench::run_peer(&mut cmd, "the Reverb anchor")
}

/// CPU seconds used so far by the calling thread (0 where `/proc` is not there).
fn this_thread_cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/thread-self/stat")
        .ok()
        .and_then(|s| stat_cpu_seconds(&s))
        .unwrap_or(0.0)
}

/// The `/proc` task directories of this process's threads whose name starts with `prefix`.
fn threads_named(prefix: &str) -> Vec<PathBuf> {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    tasks
        .flatten()
        .map(|t| t.path())
        .filter(|t| {
            std::fs::read_to_string(t.join("comm")).is_ok_and(|c| c.trim_end().starts_with(prefix))
        })
        .collect()
}

/// Context switches (voluntary: the thread waited; involuntary: it was preempted) so far of
/// this process's threads whose name starts with `prefix` (0 where `/proc` is not there).
fn threads_switches(prefix: &str) -> u64 {
    threads_named(prefix)
        .iter()
        .filter_map(|t| std::fs::read_to_string(t.join("status")).ok())
        .map(|s| {
            s.lines()
                .filter(|l| l.contains("ctxt_switches:"))
                .filter_map(|l| l.split_whitespace().last()?.parse::<u64>().ok())
                .sum::<u64>()
        })
        .sum()
}

/// CPU seconds used so far by this process's threads whose name starts with `prefix`.
fn threads_cpu_seconds(prefix: &str) -> f64 {
    threads_named(prefix)
        .iter()
        .filter_map(|t| std::fs::read_to_string(t.join("stat")).ok())
        .filter_map(|s| stat_cpu_seconds(&s))
        .sum()
}

/// The memory's CPU seconds and its threads' context switches, so far or over a measurement.
#[derive(Clone, Copy)]
struct MemoryMeter {
    cpu: f64,
    switches: u64,
}

impl MemoryMeter {
    /// What was used since `before`.
    fn since(self, before: Self) -> Self {
        Self {
            cpu: self.cpu - before.cpu,
            switches: self.switches - before.switches,
        }
    }
}

/// One insert measurement of one transport.
struct Insertion {
    /// Transitions stored per second.
    rate: f64,
    /// Transitions stored.
    stored: u64,
    /// The writers' CPU seconds.
    writer_cpu: f64,
    /// What the memory used meanwhile.
    memory: MemoryMeter,
}

/// The median of `v` (the mean of the middle two for an even count; NaN when empty).
fn median(v: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = v.collect();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// The `q` quantile (nearest rank) of `v`, in microseconds (NaN when empty).
fn quantile_us(v: &mut [Duration], q: f64) -> f64 {
    let mut us: Vec<f64> = v.iter().map(|d| d.as_secs_f64() * 1e6).collect();
    if us.is_empty() {
        return f64::NAN;
    }
    crate::bench::quantile(&mut us, q)
}

/// Chunks sent one at a time for the acknowledgement latency.
const LATENCY_CHUNKS: u64 = 2000;

/// gRPC: one chunk in flight on a Push stream, from handing it over to its acknowledgement.
async fn grpc_latency(addr: String, t: [pb::Chunk; 3], item_steps: usize) -> Result<Vec<Duration>> {
    let mut c = MemoryClient::new(hec_proto::connect(addr).await?)
        .max_encoding_message_size(hec_proto::MAX_MESSAGE_BYTES);
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let mut acks = c
        .push(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await?
        .into_inner();
    let mut out = Vec::with_capacity(LATENCY_CHUNKS as usize);
    for n in 0..LATENCY_CHUNKS {
        // Writer ids far from the throughput writers': fresh trajectories.
        let chunk = nth(&t, 1000, n, item_steps);
        let t0 = Instant::now();
        tx.send(chunk).await.context("the push stream closed")?;
        acks.message().await?.context("no acknowledgement")?;
        out.push(t0.elapsed());
    }
    Ok(out)
}

/// Shared memory: one chunk in flight, the client polling without sleeping.
fn shm_latency(
    ns: &str,
    t: &[pb::Chunk; 3],
    item_steps: usize,
    obs: usize,
    act: usize,
) -> Result<Vec<Duration>> {
    use hec_proto::shm::{chunk_bytes_bound, ChunkClient, Names, Outcome};
    let mut c: ChunkClient<()> =
        ChunkClient::open(&Names::new(ns)?, chunk_bytes_bound(item_steps, obs, act))?;
    let mut out = Vec::with_capacity(LATENCY_CHUNKS as usize);
    for n in 0..LATENCY_CHUNKS {
        let chunk = nth(t, 1001, n, item_steps);
        let t0 = Instant::now();
        if !c.send(&chunk, ())? {
            bail!("no memory server on shared memory");
        }
        // One chunk in flight: the first outcome is its own.
        let outcome = loop {
            if let Some(o) = c.poll()?.into_iter().next() {
                break o;
            }
            std::thread::yield_now();
        };
        match outcome {
            Outcome::Replied(_, r) if r.code == 0 => {}
            Outcome::Replied(_, r) => bail!("shm insert refused: {}", r.message),
            Outcome::Lost(_) => bail!("the memory server went away"),
        }
        out.push(t0.elapsed());
    }
    Ok(out)
}

async fn grpc_writer(
    addr: String,
    writer: usize,
    t: [pb::Chunk; 3],
    item_steps: usize,
    seconds: f64,
) -> Result<(u64, f64)> {
    let mut c = MemoryClient::new(hec_proto::connect(addr).await?)
        .max_encoding_message_size(hec_proto::MAX_MESSAGE_BYTES);
    let (tx, rx) = tokio::sync::mpsc::channel(32);
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs_f64(seconds);
    let sender = tokio::spawn(async move {
        let mut n = 0u64;
        while Instant::now() < deadline {
            if tx.send(nth(&t, writer, n, item_steps)).await.is_err() {
                break;
            }
            n += 1;
        }
    });
    let mut acks = c
        .push(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await?
        .into_inner();
    let mut stored = 0u64;
    while let Some(a) = acks.message().await? {
        stored += u64::from(a.stored);
    }
    sender.await?;
    Ok((stored, t0.elapsed().as_secs_f64()))
}

fn shm_writer(
    ns: String,
    writer: usize,
    t: [pb::Chunk; 3],
    item_steps: usize,
    obs: usize,
    act: usize,
    seconds: f64,
) -> Result<(u64, f64, f64)> {
    use hec_proto::shm::{chunk_bytes_bound, ChunkClient, Names, Outcome, MAX_IN_FLIGHT};
    let cpu0 = this_thread_cpu_seconds();
    let mut c: ChunkClient<()> =
        ChunkClient::open(&Names::new(&ns)?, chunk_bytes_bound(item_steps, obs, act))?;
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs_f64(seconds);
    let (mut n, mut stored) = (0u64, 0u64);
    loop {
        let sending = Instant::now() < deadline;
        let mut progressed = false;
        while sending && c.in_flight() < MAX_IN_FLIGHT {
            if !c.send(&nth(&t, writer, n, item_steps), ())? {
                bail!("no memory server on shared memory");
            }
            n += 1;
            progressed = true;
        }
        for o in c.poll()? {
            progressed = true;
            match o {
                Outcome::Replied(_, r) if r.code == 0 => {
                    stored += u64::from(r.ack.map_or(0, |a| a.stored));
                }
                Outcome::Replied(_, r) => bail!("shm insert refused: {}", r.message),
                Outcome::Lost(_) => bail!("the memory server went away"),
            }
        }
        if !sending && c.in_flight() == 0 {
            let cpu = this_thread_cpu_seconds() - cpu0;
            return Ok((stored, t0.elapsed().as_secs_f64(), cpu));
        }
        // As an actor's sender does: wait only when nothing moved.
        if !progressed {
            std::thread::sleep(Duration::from_micros(50));
        }
    }
}

/// Measures Reverb (when its Python is given), then our gRPC insert, shared-memory insert
/// and gRPC sample rates; writes the JSON to `a.out`.
pub fn transport(a: &TransportArgs) -> Result<serde_json::Value> {
    if a.writers == 0
        || a.item_steps == 0
        || a.batch == 0
        || a.obs == 0
        || a.act == 0
        || a.repeats == 0
    {
        bail!("--repeats, --writers, --item-steps, --batch, --obs and --act must be at least 1");
    }
    // Writer ids: 2 × writers per repeat, below the latency writers' 1000 and 1001.
    if a.repeats.saturating_mul(2).saturating_mul(a.writers) > 900 {
        bail!("--repeats × --writers must be at most 450");
    }
    let peer = match &a.reverb_python {
        Some(py) => Some(reverb(a, py)?),
        None => None,
    };

    let server_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("bench-memory")
        .enable_all()
        .build()?;
    let client_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("bench-client")
        .enable_all()
        .build()?;
    let ns = format!("bench-{}", std::process::id());
    let service = ServiceConfig {
        memory: MemoryConfig {
            capacity: 1_000_000,
            obs_dim: a.obs,
            action_dim: a.act,
            num_options: 4,
            gamma: 0.99,
            floor: true,
            max_chunk: a.item_steps.max(TRAJ_LEN),
            replan_batch: 8192,
            ..Default::default()
        },
        // Wide open: the benchmark measures the transport and the table, not the limiter.
        ratio: 1e9,
        min_size: 1,
        slack: usize::MAX >> 2,
        seed: 7,
        queue: 1024,
        replan: Default::default(),
    };
    let (handle, addr, stop, front) = server_rt.block_on(async {
        let (handle, _task) = hec_memory::spawn(
            service,
            Box::new(|_| Err("the benchmark sets no targets".into())),
        )?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = format!("http://{}", listener.local_addr()?);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        tokio::spawn(hec_memory::grpc::serve(handle.clone(), listener, async {
            let _ = stopped.await;
        }));
        let front = hec_memory::shm::serve(
            handle.clone(),
            &ns,
            hec_proto::shm::MAX_CLIENTS,
            tokio::runtime::Handle::current(),
        )?;
        anyhow::Ok((handle, addr, stop, front))
    })?;
    let t = templates(a.item_steps, a.obs, a.act);

    // The memory's side: its runtime's threads (the service, the gRPC server) and the
    // shared-memory ingest thread; their CPU seconds and context switches (waking up and
    // going to sleep) so far.
    let memory_now = || MemoryMeter {
        cpu: threads_cpu_seconds("bench-memory") + threads_cpu_seconds("hec-shm-ingest"),
        switches: threads_switches("bench-memory") + threads_switches("hec-shm-ingest"),
    };
    // Insert measurements, gRPC then shared memory, `repeats` times over (this machine has
    // modes that last a measurement or two: the medians are what is reported).
    let mut grpc_runs: Vec<Insertion> = Vec::new();
    let mut shm_runs: Vec<Insertion> = Vec::new();
    for rep in 0..a.repeats {
        // Fresh writer ids each measurement: fresh trajectories.
        let base = rep * 2 * a.writers;
        // gRPC insert: W writers, each on a Push stream with its acknowledgements.
        let memory0 = memory_now();
        let client_cpu0 = threads_cpu_seconds("bench-client");
        let (rate, stored) = client_rt.block_on(async {
            let mut tasks = Vec::new();
            for w in 0..a.writers {
                tasks.push(tokio::spawn(grpc_writer(
                    addr.clone(),
                    base + w,
                    t.clone(),
                    a.item_steps,
                    a.seconds,
                )));
            }
            let (mut n, mut secs) = (0u64, 0f64);
            for task in tasks {
                let (k, s) = task.await??;
                n += k;
                secs = secs.max(s);
            }
            anyhow::Ok((n as f64 / secs, n))
        })?;
        grpc_runs.push(Insertion {
            rate,
            stored,
            writer_cpu: threads_cpu_seconds("bench-client") - client_cpu0,
            memory: memory_now().since(memory0),
        });

        // Shared-memory insert: W writer threads, MAX_IN_FLIGHT chunks in flight each.
        let memory0 = memory_now();
        let threads: Vec<_> = (0..a.writers)
            .map(|w| {
                let (ns, t, a) = (ns.clone(), t.clone(), a.clone());
                std::thread::spawn(move || {
                    shm_writer(
                        ns,
                        base + a.writers + w,
                        t,
                        a.item_steps,
                        a.obs,
                        a.act,
                        a.seconds,
                    )
                })
            })
            .collect();
        let (mut n, mut secs, mut cpu) = (0u64, 0f64, 0f64);
        for th in threads {
            let (k, s, c) = th
                .join()
                .map_err(|_| anyhow::anyhow!("shm writer panicked"))??;
            n += k;
            secs = secs.max(s);
            cpu += c;
        }
        shm_runs.push(Insertion {
            rate: n as f64 / secs,
            stored: n,
            writer_cpu: cpu,
            memory: memory_now().since(memory0),
        });
    }
    let grpc = median(grpc_runs.iter().map(|r| r.rate));
    let shm = median(shm_runs.iter().map(|r| r.rate));
    // CPU per stored transition over all measurements of a transport, microseconds.
    let per_transition = |runs: &[Insertion], cpu: fn(&Insertion) -> f64| {
        let stored: u64 = runs.iter().map(|r| r.stored).sum();
        let secs: f64 = runs.iter().map(cpu).sum();
        (secs > 0.0).then(|| secs * 1e6 / stored.max(1) as f64)
    };
    // The memory's context switches per stored chunk of each measurement.
    let switches_per_chunk = |runs: &[Insertion]| -> Vec<f64> {
        runs.iter()
            .map(|r| {
                let chunks = (r.stored as f64 / a.item_steps as f64).max(1.0);
                (r.memory.switches as f64 / chunks * 100.0).round() / 100.0
            })
            .collect()
    };

    // Acknowledgement latency, one chunk in flight, no other load.
    let mut grpc_lat = client_rt.block_on(grpc_latency(addr.clone(), t.clone(), a.item_steps))?;
    let mut shm_lat = shm_latency(&ns, &t, a.item_steps, a.obs, a.act)?;

    // gRPC sample, the learner's way: one SampleStream of `batch`-transition batches (with
    // R¹, R²), the server sampling ahead while the client decodes; and, for reference, one
    // unary Sample after another.
    let (sample, sample_unary) = client_rt.block_on(async {
        let mut c = MemoryClient::new(hec_proto::connect(addr.clone()).await?)
            .max_decoding_message_size(hec_proto::MAX_MESSAGE_BYTES);
        let req = pb::SampleRequest {
            recent_max: 0,
            batch_size: a.batch as u32,
            batches: 1,
        };
        let count = |r: &pb::SampleReply| {
            r.batches
                .iter()
                .map(|b| b.rewards.len() as u64)
                .sum::<u64>()
        };
        let mut stream = c.sample_stream(req).await?.into_inner();
        let t0 = Instant::now();
        let mut n = 0u64;
        while t0.elapsed().as_secs_f64() < a.seconds {
            let r = stream.message().await?.context("the sample stream ended")?;
            n += count(&r);
        }
        let streamed = n as f64 / t0.elapsed().as_secs_f64();
        drop(stream);
        let t0 = Instant::now();
        let mut n = 0u64;
        while t0.elapsed().as_secs_f64() < a.seconds {
            n += count(&c.sample(req).await?.into_inner());
        }
        anyhow::Ok((streamed, n as f64 / t0.elapsed().as_secs_f64()))
    })?;
    let size = server_rt.block_on(handle.stats())?.size;
    let _ = stop.send(());
    front.stop()?;

    let round = |x: f64| x.round();
    let mut v = serde_json::json!({
        "transition": {"obs": a.obs, "act": a.act},
        "writers": a.writers,
        "item_steps": a.item_steps,
        "batch": a.batch,
        "seconds": a.seconds,
        "memory_size_after": size,
        "repeats": a.repeats,
        "grpc_insert_per_s": round(grpc),
        "shm_insert_per_s": round(shm),
        "shm_over_grpc": (shm / grpc * 100.0).round() / 100.0,
        // Each measurement's rates, in the order they ran (gRPC i just before shared memory i).
        "grpc_insert_runs": grpc_runs.iter().map(|r| round(r.rate)).collect::<Vec<_>>(),
        "shm_insert_runs": shm_runs.iter().map(|r| round(r.rate)).collect::<Vec<_>>(),
        "sample_per_s": round(sample),
        "sample_unary_per_s": round(sample_unary),
        // The writers' CPU per stored transition (gRPC: the client runtime's threads, which
        // run nothing else meanwhile; shm: the writer threads), microseconds; None off Linux.
        "grpc_actor_cpu_us_per_transition": per_transition(&grpc_runs, |r| r.writer_cpu),
        "shm_actor_cpu_us_per_transition": per_transition(&shm_runs, |r| r.writer_cpu),
        // The memory's CPU per stored transition (its runtime's threads and the shm ingest
        // thread), microseconds; None off Linux.
        "grpc_server_cpu_us_per_transition": per_transition(&grpc_runs, |r| r.memory.cpu),
        "shm_server_cpu_us_per_transition": per_transition(&shm_runs, |r| r.memory.cpu),
        // The memory's threads' context switches per stored chunk, each measurement (Linux
        // only): how often its threads slept and were woken (or preempted) per chunk.
        "grpc_server_switches_per_chunk_runs": switches_per_chunk(&grpc_runs),
        "shm_server_switches_per_chunk_runs": switches_per_chunk(&shm_runs),
        "latency_chunks": LATENCY_CHUNKS,
        "grpc_ack_p50_us": quantile_us(&mut grpc_lat, 0.5),
        "grpc_ack_p99_us": quantile_us(&mut grpc_lat, 0.99),
        "shm_ack_p50_us": quantile_us(&mut shm_lat, 0.5),
        "shm_ack_p99_us": quantile_us(&mut shm_lat, 0.99),
        "command": format!(
            "hec bench transport --seconds {} --repeats {} --writers {} --item-steps {} --batch {}{}",
            a.seconds,
            a.repeats,
            a.writers,
            a.item_steps,
            a.batch,
            a.reverb_python
                .as_ref()
                .map(|p| format!(" --reverb-python {}", p.display()))
                .unwrap_or_default()
        ),
    });
    if let Some(p) = peer {
        let ri = p["insert_transitions_per_s"].as_f64().unwrap_or(f64::NAN);
        let rs = p["sample_transitions_per_s"].as_f64().unwrap_or(f64::NAN);
        let ratio = |x: f64, y: f64| ((x / y) * 100.0).round() / 100.0;
        v["reverb"] = p.clone();
        v["reverb_insert_per_s"] = serde_json::json!(ri);
        v["reverb_sample_per_s"] = serde_json::json!(rs);
        v["grpc_insert_ratio"] = serde_json::json!(ratio(grpc, ri));
        v["shm_insert_ratio"] = serde_json::json!(ratio(shm, ri));
        v["sample_ratio"] = serde_json::json!(ratio(sample, rs));
    }
    crate::bench::write_json(&a.out, &v)?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_times_are_read_past_a_command_name_with_spaces_and_parentheses() {
        // pid (comm) state ppid ... utime stime: fields 14 and 15.
        let stat = "4242 (bench (shm) w) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 1 0";
        assert_eq!(stat_cpu_seconds(stat), Some(3.0));
        assert_eq!(stat_cpu_seconds("garbage"), None);
        assert!(this_thread_cpu_seconds() >= 0.0);
    }

    #[test]
    fn medians_of_odd_and_even_counts() {
        assert_eq!(median([3.0, 1.0, 2.0].into_iter()), 2.0);
        assert_eq!(median([4.0, 1.0, 2.0, 3.0].into_iter()), 2.5);
        assert!(median(std::iter::empty()).is_nan());
    }

    #[test]
    fn latency_quantiles_by_nearest_rank() {
        let mut v: Vec<Duration> = (1..=100).rev().map(Duration::from_micros).collect();
        assert_eq!(quantile_us(&mut v, 0.5), 50.0);
        assert_eq!(quantile_us(&mut v, 0.99), 99.0);
        assert!(quantile_us(&mut [], 0.5).is_nan());
    }
}
