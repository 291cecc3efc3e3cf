//! `hec bench learner`: learner updates per second of the continuous algorithms (OptionEM with
//! K options and TD3, [400, 300] nets by default), beside the same update written in PyTorch
//! (`bench/peers/torch_learner.py`, CPU, the same thread count), run one after the other in
//! the same command on the same machine. Both sides update on batches made once up front.

use anyhow::Result;
use hec_core::agent::{self, Learner};
use hec_core::config::{AlgoName, Config};
use hec_core::env::{ActionSpace, EnvSpec};
use hec_core::trajectory::{all_options, Batch, OPTION_START};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;
use std::time::Instant;

/// What to measure (`hec bench learner`'s flags).
#[derive(clap::Args, Clone, Debug)]
pub struct LearnerBenchArgs {
    /// Seconds per measurement, each side.
    #[arg(long, default_value_t = 6.0)]
    pub seconds: f64,
    /// Batch sizes.
    #[arg(long, value_delimiter = ',', default_value = "128,256")]
    pub batches: Vec<usize>,
    /// OptionEM's options.
    #[arg(long, default_value_t = 4)]
    pub options: usize,
    /// Hidden layer widths.
    #[arg(long, value_delimiter = ',', default_value = "400,300")]
    pub hidden: Vec<usize>,
    /// Threads for PyTorch (torch.set_num_threads).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// A Python with torch installed, to run the PyTorch peer.
    #[arg(long)]
    pub torch_python: Option<PathBuf>,
    /// The PyTorch peer script.
    #[arg(long, default_value = "bench/peers/torch_learner.py")]
    pub torch_script: PathBuf,
    /// Output JSON.
    #[arg(long, default_value = "docs/bench/learner.json")]
    pub out: PathBuf,
}

/// The point maze's shapes: 7 observations, 2 actions.
const OBS: usize = 7;
const ACT: usize = 2;

fn synthetic_batch(n: usize, k: usize, seed: u64) -> Batch {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut b = Batch {
        obs_dim: OBS,
        action_dim: ACT,
        ..Batch::default()
    };
    for j in 0..n {
        for _ in 0..OBS {
            b.obs.push(rng.gen_range(-1.0..1.0));
            b.next_obs.push(rng.gen_range(-1.0..1.0));
        }
        b.actions.push(rng.gen_range(-1.0..1.0));
        b.actions.push(rng.gen_range(-0.25..0.25));
        b.rewards.push(-rng.gen::<f32>());
        let o = rng.gen_range(0..k as u32);
        b.options.push(o);
        b.next_options.push(o);
        b.next_masks.push(all_options(k));
        b.flags.push(if j % 3 == 0 { OPTION_START } else { 0 });
        b.r1.push(-5.0 * rng.gen::<f32>());
        b.r2.push(-5.0 * rng.gen::<f32>());
        b.planned_with.push(1);
    }
    b
}

/// Updates per second of hec's learner for `algo` at batch `n`.
fn hec_rate(algo: AlgoName, n: usize, a: &LearnerBenchArgs) -> Result<f64> {
    let mut cfg = Config::defaults_for_env(algo, "point-umaze");
    cfg.algo.hidden = a.hidden.clone();
    cfg.algo.batch_size = n;
    cfg.algo.options = a.options;
    let spec = EnvSpec {
        obs_dim: OBS,
        actions: ActionSpace::Continuous {
            low: vec![-1.0, -0.25],
            high: vec![1.0, 0.25],
        },
        max_steps: 1000,
    };
    let mut learner = agent::build_learner(&cfg, &spec, 1)?;
    let k = cfg.num_options();
    let data = [synthetic_batch(n, k, 1), synthetic_batch(n, k, 2)];
    let step = |l: &mut dyn Learner| {
        let report = l.update(&data);
        std::hint::black_box(report);
    };
    for _ in 0..10 {
        step(learner.as_mut());
    }
    let start = Instant::now();
    let mut updates = 0u64;
    while start.elapsed().as_secs_f64() < a.seconds {
        step(learner.as_mut());
        updates += 1;
    }
    Ok(updates as f64 / start.elapsed().as_secs_f64())
}

/// Runs the PyTorch peer for one case and returns its JSON.
fn torch_rate(algo: AlgoName, n: usize, a: &LearnerBenchArgs) -> Result<Option<serde_json::Value>> {
    let Some(python) = &a.torch_python else {
        return Ok(None);
    };
    let hidden: Vec<String> = a.hidden.iter().map(|h| h.to_string()).collect();
    let mut cmd = std::process::Command::new(python);
    cmd.arg(&a.torch_script)
        .args(["--algo", algo.as_str(), "--batch", &n.to_string()])
        .args(["--seconds", &a.seconds.to_string()])
        .args(["--threads", &a.threads.to_string()])
        .args(["--options", &a.options.to_string()])
        .args(["--hidden", &hidden.join(",")]);
    crate::bench::run_peer(&mut cmd, "the PyTorch peer").map(Some)
}

/// Every case, PyTorch first then hec, into one JSON document.
pub fn learner(a: &LearnerBenchArgs) -> Result<serde_json::Value> {
    let mut cases = Vec::new();
    let mut torch_version = serde_json::Value::Null;
    for algo in [AlgoName::Optionem, AlgoName::Td3] {
        for &n in &a.batches {
            let torch = torch_rate(algo, n, a)?;
            let hec = hec_rate(algo, n, a)?;
            let torch_ups = torch
                .as_ref()
                .and_then(|t| t.get("updates_per_s"))
                .and_then(|v| v.as_f64());
            if let Some(t) = &torch {
                torch_version = t.get("torch").cloned().unwrap_or_default();
            }
            tracing::info!(algo = %algo, batch = n, hec, torch = ?torch_ups, "learner updates/s");
            cases.push(serde_json::json!({
                "algo": algo.as_str(),
                "options": if algo == AlgoName::Optionem { a.options } else { 1 },
                "batch": n,
                "hec_updates_per_s": hec,
                "torch_updates_per_s": torch_ups,
                // The peer's fastest mode (eager, fused Adam, or fused and torch.compile) is
                // the one the ratio counts against; every mode's rate is kept beside it.
                "torch_mode": torch.as_ref().and_then(|t| t.get("mode")).cloned(),
                "torch_updates_per_s_by_mode": torch
                    .as_ref()
                    .and_then(|t| t.get("updates_per_s_by_mode"))
                    .cloned(),
                "ratio": torch_ups.map(|t| hec / t),
            }));
        }
    }
    let value = serde_json::json!({
        "what": "learner updates per second: twin critics plus actor, continuous OptionEM \
                 (K options, planned returns, policy every 2, terminations every 4) and TD3, \
                 obs 7 and 2 actions (the point maze), PyTorch CPU beside hec in one command",
        "hidden": a.hidden,
        "threads": a.threads,
        "seconds_per_case": a.seconds,
        "torch": torch_version,
        "cases": cases,
    });
    crate::bench::write_json(&a.out, &value)?;
    Ok(value)
}
