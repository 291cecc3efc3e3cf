//! `hec bench`: measurements that run the peer and us side by side in one process and report
//! the ratio, written as JSON under `docs/bench/`.

pub mod abuse;
pub mod learner;
pub mod load;
pub mod scaling;
pub mod transport;

use anyhow::{Context, Result};
use hec_core::env::EnvName;
use std::path::{Path, PathBuf};

/// The planner on a memory of `transitions` in `traj_len`-step trajectories: the O(T) twin
/// recursion against GEM's O(T²) horizon matrix, same data, same process.
pub fn planning(
    transitions: usize,
    traj_len: usize,
    seed: u64,
    out: &Path,
) -> Result<serde_json::Value> {
    let b = hec_memory::bench_planning(transitions, traj_len, seed);
    let value = serde_json::to_value(&b)?;
    write_json(out, &value)?;
    Ok(value)
}

/// Runs a peer benchmark script (`what` names it in errors) and returns the last JSON line
/// it printed.
pub fn run_peer(cmd: &mut std::process::Command, what: &str) -> Result<serde_json::Value> {
    let out = cmd
        .output()
        .with_context(|| format!("running {what} ({:?})", cmd.get_program()))?;
    if !out.status.success() {
        anyhow::bail!("{what} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .with_context(|| format!("{what} printed no JSON"))?;
    Ok(serde_json::from_str(line)?)
}

/// The `q` quantile of `v` by nearest rank (`v` sorted in place; not empty).
pub(crate) fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    v[i]
}

/// User + system CPU seconds from the text of a `/proc/.../stat` file: fields 14 and 15, in
/// clock ticks of 1/100 s (`USER_HZ` on every Linux ABI).
pub(crate) fn stat_cpu_seconds(stat: &str) -> Option<f64> {
    // Fields after the command name (which may hold spaces or parentheses), from the state on.
    let (_, rest) = stat.rsplit_once(')')?;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / 100.0)
}

/// Writes pretty JSON, creating the directory.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

/// OptionEM's target nets (K = 4, 8 discrete actions, `hidden` widths, fresh initialisation)
/// as the memory's bootstrap evaluator, for the re-plan benches.
pub(crate) fn bench_targets(
    obs_dim: usize,
    hidden: &[usize],
    traj_len: usize,
) -> Result<Box<dyn hec_core::trajectory::Bootstrap>> {
    use hec_core::agent;
    use hec_core::config::{AlgoName, Config};
    use hec_core::env::{ActionSpace, EnvSpec};
    let mut cfg = Config::defaults_for(AlgoName::Optionem);
    cfg.algo.hidden = hidden.to_vec();
    let spec = EnvSpec {
        obs_dim,
        actions: ActionSpace::Discrete(8),
        max_steps: traj_len,
    };
    let learner = agent::build_learner(&cfg, &spec, 1)?;
    let targets = learner.target_params().context("OptionEM has targets")?;
    Ok(agent::build_bootstrap(&cfg, &spec, &targets)?)
}

/// An empty memory of `capacity` transitions shaped for [`fill_memory`].
pub(crate) fn bench_memory(
    capacity: usize,
    obs_dim: usize,
    traj_len: usize,
) -> Result<hec_memory::EpisodicMemory> {
    Ok(hec_memory::EpisodicMemory::new(hec_memory::MemoryConfig {
        capacity,
        obs_dim,
        action_dim: 1,
        num_options: 4,
        gamma: 0.99,
        floor: true,
        max_chunk: traj_len,
        replan_batch: 8192,
        ..Default::default()
    })?)
}

/// Stores `transitions` random transitions (uniform observations, 8 actions, K = 4, an option
/// start or a switch on 5% of the steps each) as `traj_len`-step trajectories, one chunk each,
/// without target nets; returns the seconds spent in the inserts alone (making the chunks is
/// not counted).
pub(crate) fn fill_memory(
    memory: &mut hec_memory::EpisodicMemory,
    transitions: usize,
    traj_len: usize,
    seed: u64,
) -> Result<f64> {
    use hec_core::trajectory::{Chunk, OPTION_START, SWITCHED, TRUNCATED};
    use rand::{Rng, SeedableRng};
    let obs_dim = memory.config().obs_dim;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut obs = vec![0.0f32; obs_dim];
    let mut next = vec![0.0f32; obs_dim];
    let mut seconds = 0.0;
    for id in 0..transitions.div_ceil(traj_len) as u64 {
        let n = traj_len.min(transitions - id as usize * traj_len);
        let mut chunk = Chunk::new(id, 0, obs_dim, 1);
        for t in 0..n {
            obs.iter_mut().for_each(|x| *x = rng.gen_range(-1.0..1.0));
            next.iter_mut().for_each(|x| *x = rng.gen_range(-1.0..1.0));
            let mut flags = if t == 0 || rng.gen_bool(0.05) {
                OPTION_START
            } else {
                0
            };
            if rng.gen_bool(0.05) {
                flags |= SWITCHED;
            }
            if t + 1 == n {
                flags |= TRUNCATED;
            }
            let o = rng.gen_range(0..4u32);
            chunk.push(
                &obs,
                o,
                &[rng.gen_range(0..8) as f32],
                rng.gen_range(0.0..1.0),
                &next,
                o,
                0b1111,
                flags,
                1,
            );
        }
        let t = std::time::Instant::now();
        memory.insert(&chunk, None)?;
        seconds += t.elapsed().as_secs_f64();
    }
    Ok(seconds)
}

/// Twelve independent chains of 8-lane fused multiply-adds, `rounds` times: 192 FLOPs a round
/// with nothing but the FMA units in the way (twelve chains hide the FMA latency of two
/// pipes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains(rounds: u64) -> f32 {
    use std::arch::x86_64::{
        _mm256_add_ps, _mm256_cvtss_f32, _mm256_fmadd_ps, _mm256_set1_ps, _mm256_setzero_ps,
    };
    let (a, b) = (_mm256_set1_ps(1.000_000_1), _mm256_set1_ps(0.999_999_9));
    let mut acc = [_mm256_setzero_ps(); 12];
    for _ in 0..rounds {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let sum = acc
        .iter()
        .fold(_mm256_setzero_ps(), |s, &x| _mm256_add_ps(s, x));
    _mm256_cvtss_f32(sum)
}

/// This machine's f32 FMA peak on `threads` threads, GFLOP/s (each thread runs
/// [`fma_chains`] for about half a second); None without AVX2 and FMA. The ceiling any
/// product here (ours or PyTorch's) can approach.
pub fn fma_peak_gflops(threads: usize) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        let rounds = 100_000_000u64;
        let t = std::time::Instant::now();
        let sink: f32 = std::thread::scope(|scope| {
            let runs: Vec<_> = (0..threads.max(1))
                .map(|_| {
                    scope.spawn(move || {
                        // SAFETY: AVX2 and FMA were detected just above.
                        #[allow(unsafe_code)]
                        unsafe {
                            fma_chains(rounds)
                        }
                    })
                })
                .collect();
            runs.into_iter().map(|r| r.join().unwrap_or(0.0)).sum()
        });
        let secs = t.elapsed().as_secs_f64();
        std::hint::black_box(sink);
        return Some(rounds as f64 * 192.0 * threads.max(1) as f64 / secs / 1e9);
    }
    let _ = threads;
    None
}

/// A full re-plan of a memory of `transitions` (obs f32[`obs_dim`], 8 discrete actions, K = 4
/// options, `traj_len`-step trajectories) with OptionEM's target nets of `hidden` widths: the
/// batched network pass over every stored next state, then the O(T) walk of every trajectory.
/// With `torch` (a Python with torch, and `bench/peers/torch_replan.py`), the same network pass
/// in PyTorch runs first, on the same number of threads, and the ratio is reported.
pub fn replan(
    transitions: usize,
    traj_len: usize,
    obs_dim: usize,
    hidden: &[usize],
    torch: Option<(&Path, &Path)>,
    out: &Path,
) -> Result<serde_json::Value> {
    let mut boot = bench_targets(obs_dim, hidden, traj_len)?;
    let mut memory = bench_memory(transitions, obs_dim, traj_len)?;
    fill_memory(&mut memory, transitions, traj_len, 5)?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let peer = match torch {
        Some((python, script)) => {
            let widths: Vec<String> = hidden.iter().map(|h| h.to_string()).collect();
            let mut cmd = std::process::Command::new(python);
            cmd.arg(script)
                .args(["--transitions", &transitions.to_string()])
                .args(["--obs", &obs_dim.to_string()])
                .args(["--hidden", &widths.join(",")])
                .args(["--options", "4", "--actions", "8", "--batch", "8192"])
                .args(["--threads", &threads.to_string()]);
            Some(run_peer(&mut cmd, "the PyTorch re-plan peer")?)
        }
        None => None,
    };
    let stats = memory.replan(boot.as_mut());
    // Multiply-adds per input: the policy and the twin M_θ (K·A outputs each), the twin M_α
    // (K outputs each).
    let macs = |out: usize| {
        let w: Vec<usize> = std::iter::once(obs_dim)
            .chain(hidden.iter().copied())
            .chain(std::iter::once(out))
            .collect();
        w.windows(2).map(|p| p[0] * p[1]).sum::<usize>()
    };
    let flops = 2.0 * (3 * macs(4 * 8) + 2 * macs(4)) as f64 * stats.transitions as f64;
    let torch_seconds = peer.as_ref().and_then(|p| p["seconds"].as_f64());
    let gflops = flops / stats.seconds_bootstrap.max(1e-12) / 1e9;
    let peak = fma_peak_gflops(threads);
    let value = serde_json::json!({
        "transitions": stats.transitions,
        "trajectories": stats.trajectories,
        "obs_dim": obs_dim,
        "hidden": hidden,
        "options": 4,
        "actions": 8,
        "threads": threads,
        "seconds_network": stats.seconds_bootstrap,
        "gflops": gflops,
        // The machine's f32 FMA peak on the same threads, and the share of it each side's
        // pass reaches.
        "fma_peak_gflops": peak,
        "share_of_peak": peak.map(|p| gflops / p),
        "torch_share_of_peak": peak.and_then(|p| torch_seconds.map(|t| flops / t / 1e9 / p)),
        "torch": peer,
        "torch_ratio": torch_seconds.map(|t| t / stats.seconds_bootstrap.max(1e-12)),
        "seconds_walk": stats.seconds_walk,
        "seconds_total": stats.seconds_bootstrap + stats.seconds_walk,
        "transitions_per_s": stats.transitions as f64 / (stats.seconds_bootstrap + stats.seconds_walk).max(1e-12),
    });
    write_json(out, &value)?;
    Ok(value)
}

/// A float tensor as protobuf `repeated float` (packed).
#[derive(Clone, PartialEq, prost::Message)]
struct PackedFloats {
    #[prost(float, repeated, tag = "1")]
    values: Vec<f32>,
}

/// The same tensor as little-endian f32 bytes.
#[derive(Clone, PartialEq, prost::Message)]
struct LeBytes {
    #[prost(bytes = "vec", tag = "1")]
    values: Vec<u8>,
}

/// Encodes and decodes a tensor of `floats` values `rounds` times in both wire forms, in one
/// process, and reports floats per second of each (encode + decode, conversion to and from
/// `Vec<f32>` included) and their ratio.
pub fn encoding(floats: usize, rounds: usize, out: &Path) -> Result<serde_json::Value> {
    use prost::Message;
    use std::time::Instant;
    let data: Vec<f32> = (0..floats).map(|i| (i as f32 * 0.37).sin()).collect();
    let rounds = rounds.max(1);

    let started = Instant::now();
    for r in 0..rounds {
        let bytes = PackedFloats {
            values: data.clone(),
        }
        .encode_to_vec();
        let back = PackedFloats::decode(bytes.as_slice())?.values;
        anyhow::ensure!(
            r > 0 || back == data,
            "packed floats must decode to the same floats"
        );
        std::hint::black_box(back);
    }
    let packed_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    for r in 0..rounds {
        let raw: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        let bytes = LeBytes { values: raw }.encode_to_vec();
        let back: Vec<f32> = LeBytes::decode(bytes.as_slice())?
            .values
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        anyhow::ensure!(
            r > 0 || back == data,
            "bytes must decode to the same floats"
        );
        std::hint::black_box(back);
    }
    let bytes_s = started.elapsed().as_secs_f64();

    let total = (floats * rounds) as f64;
    let value = serde_json::json!({
        "floats_per_message": floats,
        "rounds": rounds,
        "packed_floats_per_s": total / packed_s,
        "le_bytes_floats_per_s": total / bytes_s,
        "packed_over_bytes": bytes_s / packed_s,
        "wire_bytes_packed": PackedFloats { values: data.clone() }.encoded_len(),
        "wire_bytes_le": LeBytes { values: vec![0; floats * 4] }.encoded_len(),
    });
    write_json(out, &value)?;
    Ok(value)
}

/// [`train_time`]'s warm-up of random actions, in steps (every algorithm's default is at
/// least this).
pub const LEARNING_STARTS: usize = 1000;

/// One run of [`train_time`]: an algorithm on an environment.
#[derive(Clone, Debug)]
pub struct TrainTimeCase {
    /// The algorithm.
    pub algo: hec_core::config::AlgoName,
    /// The environment.
    pub env: &'static str,
    /// Options (K) for the option-based algorithms.
    pub options: Option<usize>,
    /// A rolling re-plan of this many transitions per target set (None: the full re-plan).
    pub rolling: Option<usize>,
}

/// The paper's training-time claim measured here: embedded runs (actor, memory and learner as
/// tasks of one single-threaded runtime, so that their times add up to the wall clock) of
/// each case for `episodes` episodes from the same seeds; per run, the wall-clock seconds per
/// 1000 environment steps with learning and its split into acting, storing (the memory's
/// inserts: checks, bootstraps of new states, the trajectory's re-plan), re-planning (whole
/// memory, new targets) and updating (the learner's gradient steps), each per 1000 steps.
pub fn train_time(
    cases: &[TrainTimeCase],
    episodes_for: impl Fn(&str) -> usize,
    seeds: &[u64],
    out: &Path,
) -> Result<serde_json::Value> {
    use hec_core::config::Config;
    let mut rows = Vec::new();
    for case in cases {
        let mut runs = Vec::new();
        for &seed in seeds {
            let mut cfg = Config::load_for(Some(case.algo), Some(case.env), None)?;
            if let Some(k) = case.options {
                cfg.algo.options = k;
            }
            if let Some(slice) = case.rolling {
                cfg.memory.replan = hec_core::config::ReplanKind::Rolling;
                cfg.memory.replan_slice = slice;
            }
            cfg.seed = seed;
            cfg.train.episodes = episodes_for(case.env);
            // Learning from the first thousand steps for every algorithm alike, so that a
            // short budget measures training, not the random warm-up.
            cfg.train.learning_starts = cfg.train.learning_starts.min(LEARNING_STARTS);
            let r = crate::embedded::run(
                &cfg,
                &crate::embedded::RunOptions {
                    out_dir: None,
                    progress: false,
                    tensorboard: None,
                },
            )?;
            let steps = r.actor.steps.max(1) as f64;
            let per_k = |s: f64| s / steps * 1000.0;
            let acting = r.actor.seconds - r.actor.push_seconds;
            let storing = r.memory.insert_seconds_total;
            let replanning = r.memory.replan_seconds_total;
            let updating = r.learner.update_seconds;
            runs.push(serde_json::json!({
                "seed": seed,
                "steps": r.actor.steps,
                "episodes": r.episodes.len(),
                "learner_updates": r.learner.steps,
                "replans": r.memory.replans,
                "seconds": r.seconds,
                "seconds_per_1k_steps": per_k(r.seconds),
                "acting_per_1k_steps": per_k(acting),
                "storing_per_1k_steps": per_k(storing),
                "replanning_per_1k_steps": per_k(replanning),
                "updating_per_1k_steps": per_k(updating),
                "other_per_1k_steps": per_k((r.seconds - acting - storing - replanning - updating).max(0.0)),
                "mean_steps_last_10_episodes": r.episodes.iter().rev().take(10).map(|e| e.steps as f64).sum::<f64>()
                    / r.episodes.len().clamp(1, 10) as f64,
            }));
        }
        let mean = |key: &str| {
            runs.iter()
                .map(|r| r[key].as_f64().unwrap_or(0.0))
                .sum::<f64>()
                / runs.len().max(1) as f64
        };
        rows.push(serde_json::json!({
            "algo": case.algo.as_str(),
            "env": case.env,
            "options": case.options,
            "replan": if case.rolling.is_some() { "rolling" } else { "full" },
            "replan_slice": case.rolling,
            "episodes": episodes_for(case.env),
            "seconds_per_1k_steps": mean("seconds_per_1k_steps"),
            "acting_per_1k_steps": mean("acting_per_1k_steps"),
            "storing_per_1k_steps": mean("storing_per_1k_steps"),
            "replanning_per_1k_steps": mean("replanning_per_1k_steps"),
            "updating_per_1k_steps": mean("updating_per_1k_steps"),
            "other_per_1k_steps": mean("other_per_1k_steps"),
            "runs": runs,
        }));
    }
    // OptionEM's time over each other algorithm's, per environment.
    let mut ratios = Vec::new();
    for a in &rows {
        if a["algo"] != "optionem" {
            continue;
        }
        for b in &rows {
            if b["env"] == a["env"] && b["algo"] != "optionem" {
                ratios.push(serde_json::json!({
                    "env": a["env"],
                    "optionem_replan": a["replan"],
                    "optionem_over": b["algo"],
                    "time_ratio": a["seconds_per_1k_steps"].as_f64().unwrap_or(0.0)
                        / b["seconds_per_1k_steps"].as_f64().unwrap_or(1.0).max(1e-12),
                }));
            }
        }
    }
    let value = serde_json::json!({
        "what": "wall-clock seconds per 1000 environment steps with learning, embedded (one single-threaded runtime), split by component; mean over seeds",
        "seeds": seeds,
        "cases": rows,
        "optionem_time_ratios": ratios,
    });
    write_json(out, &value)?;
    Ok(value)
}

/// Environments measured by `hec bench env`: the tracking variants (training settings, walls
/// and light drawn anew each episode) and, for scale, the other built-in environments.
pub const ENV_BENCH: [EnvName; 6] = [
    EnvName::TrackingS1sp1,
    EnvName::TrackingS1mp1,
    EnvName::TrackingS1sp2,
    EnvName::TrackingS2mp2,
    EnvName::FourRooms,
    EnvName::PointUmaze,
];

/// What the tracking simulator must reach on one core (steps/s), so that an experiment's time
/// goes to learning.
pub const TRACKING_TARGET_STEPS_PER_S: f64 = 20_000.0;

/// Steps per second of each built-in environment on one thread, random actions, episodes
/// reset as they end; each measured for `seconds`.
pub fn env(seconds: f64, out: &Path) -> Result<serde_json::Value> {
    use hec_core::env::ActionSpace;
    use rand::{Rng, SeedableRng};
    let mut rows = Vec::new();
    for name in ENV_BENCH {
        let cfg = hec_core::config::EnvConfig {
            name: name.to_string(),
            ..Default::default()
        };
        let mut env =
            hec_core::env::make(&cfg, 1).with_context(|| format!("no environment {name}"))?;
        let spec = env.spec();
        let mut obs = vec![0.0; spec.obs_dim];
        let mut action = vec![0.0; spec.actions.dim()];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        env.reset(Some(1), &mut obs);
        let (mut steps, mut episodes) = (0u64, 0u64);
        let started = std::time::Instant::now();
        while started.elapsed().as_secs_f64() < seconds {
            for _ in 0..1000 {
                match &spec.actions {
                    ActionSpace::Discrete(n) => action[0] = rng.gen_range(0..*n) as f32,
                    ActionSpace::Continuous { low, high } => {
                        for (a, (l, h)) in action.iter_mut().zip(low.iter().zip(high)) {
                            *a = rng.gen_range(*l..*h);
                        }
                    }
                }
                let o = env.step(&action, &mut obs);
                steps += 1;
                if o.terminal || o.truncated {
                    episodes += 1;
                    env.reset(None, &mut obs);
                }
            }
        }
        let secs = started.elapsed().as_secs_f64();
        let rate = steps as f64 / secs;
        let mut row = serde_json::json!({
            "env": name.as_str(),
            "obs_dim": spec.obs_dim,
            "steps": steps,
            "episodes": episodes,
            "seconds": secs,
            "steps_per_s": rate,
        });
        if name.tracking_variant().is_some() {
            row["target_steps_per_s"] = TRACKING_TARGET_STEPS_PER_S.into();
            row["meets_target"] = (rate >= TRACKING_TARGET_STEPS_PER_S).into();
        }
        println!("{name}: {rate:.0} steps/s ({episodes} episodes)");
        rows.push(row);
    }
    let value = serde_json::json!({
        "what": "environment steps per second on one thread, random actions, episodes reset as they end; the tracking variants with their training settings (32 rays over 90 degrees, 3 frames, walls and light drawn anew each episode)",
        "command": "hec bench env",
        "seconds_each": seconds,
        "cases": rows,
    });
    write_json(out, &value)?;
    Ok(value)
}

/// `hec bench`'s measurements and their flags.
#[derive(clap::Subcommand, Debug)]
pub enum BenchCommand {
    /// Steps per second of each built-in environment (the tracking simulator's ≥ 20,000).
    Env {
        /// Seconds per environment.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/env.json")]
        out: PathBuf,
    },
    /// The O(T) planner against GEM's O(T²) form on a full memory.
    Planning {
        /// Transitions in the memory.
        #[arg(long, default_value_t = 1_000_000)]
        transitions: usize,
        /// Steps per trajectory.
        #[arg(long, default_value_t = 1000)]
        traj_len: usize,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/planning.json")]
        out: PathBuf,
    },
    /// Tensors on the wire: packed repeated float against little-endian f32 bytes.
    Encoding {
        /// Floats per message (a 1000-step chunk of obs f32[30] and next obs: 60,000).
        #[arg(long, default_value_t = 60_000)]
        floats: usize,
        /// Encode/decode rounds of each form.
        #[arg(long, default_value_t = 2000)]
        rounds: usize,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/encoding.json")]
        out: PathBuf,
    },
    /// Insert and sample rates over gRPC and shared memory, beside DeepMind Reverb's.
    Transport(transport::TransportArgs),
    /// Learner updates per second (continuous OptionEM and TD3) beside the same update in
    /// PyTorch.
    Learner(learner::LearnerBenchArgs),
    /// A memory server process under many concurrent actor Push streams on loopback, with
    /// and without a data directory in one run: acknowledged and lost chunks,
    /// acknowledgement latency, snapshots and disk writes, resident memory.
    Load {
        /// Concurrent Push streams (one connection each).
        #[arg(long, default_value_t = 64)]
        streams: usize,
        /// Seconds of load.
        #[arg(long, default_value_t = 180.0)]
        seconds: f64,
        /// Memory capacity in transitions.
        #[arg(long, default_value_t = 200_000)]
        capacity: usize,
        /// Chunks each stream keeps in flight.
        #[arg(long, default_value_t = 4)]
        in_flight: usize,
        /// The data directory's durability: acknowledge after fsync (`sync`) or after the OS
        /// has the write (`buffered`), each measured beside the same load with no data
        /// directory (`durable_over_memory`); `none`: only the load with no data directory.
        #[arg(long, default_value = "sync")]
        durability: String,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/load.json")]
        out: PathBuf,
    },
    /// A training run (memory server, learner, actor as processes) undisturbed and then
    /// under attackers on loopback (half-sent messages, silent sockets, bad and abandoned
    /// inserts, huge samples): the actor's rate, the server's memory and Stats latency.
    Abuse {
        /// Seconds of each phase.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// The memory server's durability: `sync` (acknowledge after fsync) or `buffered`.
        #[arg(long, default_value = "sync")]
        durability: String,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/abuse.json")]
        out: PathBuf,
        /// Run only the attackers, against the memory server at this address (the bench
        /// starts them so, as a process of their own).
        #[arg(long, hide = true)]
        attack: Option<String>,
    },
    /// The paper's training-time claim: wall-clock per 1000 environment steps with learning
    /// for OptionEM (K = 4), option-critic and (continuous actions only) GEM on Four Rooms and
    /// the point U-maze, split into acting, storing, re-planning and updating.
    TrainTime {
        /// Episodes per Four Rooms run.
        #[arg(long, default_value_t = 300)]
        four_rooms_episodes: usize,
        /// Episodes per point U-maze run.
        #[arg(long, default_value_t = 8)]
        maze_episodes: usize,
        /// Seeds (each case runs once per seed).
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        seeds: Vec<u64>,
        /// OptionEM also with a rolling re-plan of this many transitions per target set
        /// (0: not).
        #[arg(long, default_value_t = 2048)]
        rolling_slice: usize,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/train-time.json")]
        out: PathBuf,
    },
    /// How the memory's costs grow with its size: inserts, resident memory, full and rolling
    /// re-plans, sampling latency; log-log slopes and a plot.
    Scaling {
        /// Memory sizes in transitions.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "10000,100000,1000000,10000000"
        )]
        sizes: Vec<usize>,
        /// Observation width.
        #[arg(long, default_value_t = 30)]
        obs_dim: usize,
        /// Hidden layer widths of the target nets.
        #[arg(long, value_delimiter = ',', default_value = "256,256")]
        hidden: Vec<usize>,
        /// Steps per trajectory.
        #[arg(long, default_value_t = 1000)]
        traj_len: usize,
        /// Transitions per rolling re-plan.
        #[arg(long, default_value_t = 16_384)]
        slice: usize,
        /// Batches drawn for the sampling latency.
        #[arg(long, default_value_t = 2000)]
        samples: usize,
        /// Transitions per drawn batch.
        #[arg(long, default_value_t = 256)]
        sample_batch: usize,
        /// Output JSON (the plot goes beside it, as .png).
        #[arg(long, default_value = "docs/bench/scaling.json")]
        out: PathBuf,
    },
    /// A full re-plan of the memory with OptionEM's target nets, network pass included.
    Replan {
        /// Transitions in the memory.
        #[arg(long, default_value_t = 1_000_000)]
        transitions: usize,
        /// Steps per trajectory.
        #[arg(long, default_value_t = 1000)]
        traj_len: usize,
        /// Observation width (Reverb's anchor transition: 30).
        #[arg(long, default_value_t = 30)]
        obs_dim: usize,
        /// Hidden layer widths.
        #[arg(long, value_delimiter = ',', default_value = "256,256")]
        hidden: Vec<usize>,
        /// A Python with torch: the same network pass in PyTorch runs first, in this command.
        #[arg(long)]
        torch_python: Option<PathBuf>,
        /// The PyTorch peer's script.
        #[arg(long, default_value = "bench/peers/torch_replan.py")]
        torch_script: PathBuf,
        /// Output JSON.
        #[arg(long, default_value = "docs/bench/replan.json")]
        out: PathBuf,
    },
}

/// Runs the measurement `what` names (`hec bench`).
pub fn run(what: BenchCommand) -> Result<()> {
    let v = match what {
        // Its table goes to the terminal as it measures.
        BenchCommand::Env { seconds, out } => return crate::bench::env(seconds, &out).map(drop),
        BenchCommand::Planning {
            transitions,
            traj_len,
            out,
        } => crate::bench::planning(transitions, traj_len, 7, &out)?,
        BenchCommand::Encoding {
            floats,
            rounds,
            out,
        } => crate::bench::encoding(floats, rounds, &out)?,
        BenchCommand::Transport(args) => crate::bench::transport::transport(&args)?,
        BenchCommand::Load {
            streams,
            seconds,
            capacity,
            in_flight,
            durability,
            out,
        } => crate::bench::load::load(&crate::bench::load::LoadArgs {
            streams,
            seconds,
            capacity,
            in_flight,
            durability,
            out: Some(out),
        })?,
        BenchCommand::Abuse {
            seconds,
            attack: Some(addr),
            ..
        } => {
            // One line for the harness that started this attacker.
            println!("{}", crate::bench::abuse::attack_only(&addr, seconds)?);
            return Ok(());
        }
        BenchCommand::Abuse {
            seconds,
            out,
            durability,
            attack: None,
        } => crate::bench::abuse::abuse(&crate::bench::abuse::AbuseArgs {
            seconds,
            durability,
            out: Some(out),
        })?,
        BenchCommand::Learner(args) => crate::bench::learner::learner(&args)?,
        BenchCommand::TrainTime {
            four_rooms_episodes,
            maze_episodes,
            seeds,
            rolling_slice,
            out,
        } => {
            use hec_core::config::AlgoName;
            let case = |algo, env, options| crate::bench::TrainTimeCase {
                algo,
                env,
                options,
                rolling: None,
            };
            let mut cases = vec![
                case(AlgoName::Optionem, "four-rooms", Some(4)),
                case(AlgoName::Oc, "four-rooms", Some(4)),
                case(AlgoName::Gem, "point-umaze", None),
                case(AlgoName::Optionem, "point-umaze", Some(4)),
                case(AlgoName::Oc, "point-umaze", Some(4)),
            ];
            if rolling_slice > 0 {
                for env in ["four-rooms", "point-umaze"] {
                    cases.push(crate::bench::TrainTimeCase {
                        rolling: Some(rolling_slice),
                        ..case(AlgoName::Optionem, env, Some(4))
                    });
                }
            }
            let episodes = |env: &str| {
                if env == "four-rooms" {
                    four_rooms_episodes
                } else {
                    maze_episodes
                }
            };
            crate::bench::train_time(&cases, episodes, &seeds, &out)?
        }
        BenchCommand::Scaling {
            sizes,
            obs_dim,
            hidden,
            traj_len,
            slice,
            samples,
            sample_batch,
            out,
        } => crate::bench::scaling::scaling(&crate::bench::scaling::ScalingArgs {
            sizes,
            obs_dim,
            hidden,
            traj_len,
            slice,
            samples,
            sample_batch,
            plot: out.with_extension("png"),
            out,
        })?,
        BenchCommand::Replan {
            transitions,
            traj_len,
            obs_dim,
            hidden,
            torch_python,
            torch_script,
            out,
        } => {
            let torch = torch_python.as_deref().map(|p| (p, torch_script.as_path()));
            crate::bench::replan(transitions, traj_len, obs_dim, &hidden, torch, &out)?
        }
    };
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The split adds up: acting, storing, re-planning and updating happen on the one runtime
    /// thread, so together they never exceed the wall clock, and each run learned (updates,
    /// and OptionEM's re-plans) within its budget.
    #[test]
    fn train_time_splits_add_up_to_at_most_the_wall_clock() {
        use hec_core::config::AlgoName;
        let dir = std::env::temp_dir().join(format!("hec-train-time-{}", std::process::id()));
        let out = dir.join("train-time.json");
        let cases = [
            TrainTimeCase {
                algo: AlgoName::Optionem,
                env: "four-rooms",
                options: Some(4),
                rolling: None,
            },
            TrainTimeCase {
                algo: AlgoName::Oc,
                env: "four-rooms",
                options: Some(4),
                rolling: None,
            },
            TrainTimeCase {
                algo: AlgoName::Optionem,
                env: "four-rooms",
                options: Some(4),
                rolling: Some(100),
            },
        ];
        let v = train_time(&cases, |_| 20, &[3], &out).unwrap();
        // The file holds the same cases (floats compared loosely: JSON text rounds them).
        let written: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(written["cases"].as_array().unwrap().len(), 3);
        assert_eq!(
            (&v["cases"][0]["replan"], &v["cases"][2]["replan"]),
            (&serde_json::json!("full"), &serde_json::json!("rolling"))
        );
        assert_eq!(
            written["cases"][1]["runs"][0]["steps"],
            v["cases"][1]["runs"][0]["steps"]
        );
        for c in v["cases"].as_array().unwrap() {
            let run = &c["runs"][0];
            let f = |k: &str| run[k].as_f64().unwrap();
            let parts = f("acting_per_1k_steps")
                + f("storing_per_1k_steps")
                + f("replanning_per_1k_steps")
                + f("updating_per_1k_steps");
            assert!(
                parts > 0.0 && parts <= f("seconds_per_1k_steps") * 1.001,
                "{c}"
            );
            assert!(run["learner_updates"].as_u64().unwrap() > 0, "{c}");
            assert!(f("updating_per_1k_steps") > 0.0, "{c}");
            if c["algo"] == "optionem" {
                assert!(run["replans"].as_u64().unwrap() > 0, "{c}");
                assert!(f("replanning_per_1k_steps") > 0.0, "{c}");
            }
        }
        let ratios = v["optionem_time_ratios"].as_array().unwrap();
        assert_eq!(ratios.len(), 2, "each OptionEM case against option-critic");
        assert!(ratios.iter().all(|r| r["optionem_over"] == "oc"));
        assert_eq!(ratios[1]["optionem_replan"], "rolling");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
