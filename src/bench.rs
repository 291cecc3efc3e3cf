//! `hec bench`: measurements that run the peer and us side by side in one process and report
//! the ratio, written as JSON under `docs/bench/`.

use anyhow::{Context, Result};
use std::path::Path;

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

/// Writes pretty JSON, creating the directory.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

/// A full re-plan of a memory of `transitions` (obs f32[`obs_dim`], 8 discrete actions, K = 4
/// options, `traj_len`-step trajectories) with OptionEM's target nets of `hidden` widths: the
/// batched network pass over every stored next state, then the O(T) walk of every trajectory.
pub fn replan(
    transitions: usize,
    traj_len: usize,
    obs_dim: usize,
    hidden: &[usize],
    out: &Path,
) -> Result<serde_json::Value> {
    use hec_core::agent;
    use hec_core::config::{AlgoName, Config};
    use hec_core::env::{ActionSpace, EnvSpec};
    use hec_core::trajectory::{Chunk, OPTION_START, SWITCHED, TRUNCATED};
    use hec_memory::{EpisodicMemory, MemoryConfig};
    use rand::{Rng, SeedableRng};

    let mut cfg = Config::defaults_for(AlgoName::Optionem);
    cfg.algo.hidden = hidden.to_vec();
    let spec = EnvSpec {
        obs_dim,
        actions: ActionSpace::Discrete(8),
        max_steps: traj_len,
    };
    let learner = agent::build_learner(&cfg, &spec, 1)?;
    let targets = learner.target_params().context("OptionEM has targets")?;
    let mut boot = agent::build_bootstrap(&cfg, &spec, &targets)?;
    let mut memory = EpisodicMemory::new(MemoryConfig {
        capacity: transitions,
        obs_dim,
        action_dim: 1,
        num_options: 4,
        gamma: 0.99,
        floor: true,
        max_chunk: traj_len,
        replan_batch: 8192,
    })?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut obs = vec![0.0f32; obs_dim];
    let mut next = vec![0.0f32; obs_dim];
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
        memory.insert(&chunk, None)?;
    }
    let stats = memory.replan(boot.as_mut());
    let value = serde_json::json!({
        "transitions": stats.transitions,
        "trajectories": stats.trajectories,
        "obs_dim": obs_dim,
        "hidden": hidden,
        "options": 4,
        "actions": 8,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "seconds_network": stats.seconds_bootstrap,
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
