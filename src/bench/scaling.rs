//! `hec bench scaling`: how the memory's costs grow with what it holds. At each size, a memory
//! of that many transitions (obs f32[30], 8 actions, K = 4, 1000-step trajectories) is filled,
//! then measured: the insert rate, the resident memory, one full re-plan, one rolling re-plan
//! of a fixed slice, and the latency of drawing a batch. A log–log fit of each against the size
//! gives its growth: about 1 for a full re-plan, about 0 for a rolling one and for sampling.

use crate::bench::{bench_memory, bench_targets, fill_memory, quantile, write_json};
use anyhow::Result;
use hec_core::trajectory::Batch;
use rand::SeedableRng;
use std::path::PathBuf;
use std::time::Instant;

/// What to measure.
#[derive(Clone, Debug)]
pub struct ScalingArgs {
    /// Memory sizes in transitions.
    pub sizes: Vec<usize>,
    /// Observation width.
    pub obs_dim: usize,
    /// Hidden widths of the target nets.
    pub hidden: Vec<usize>,
    /// Steps per trajectory.
    pub traj_len: usize,
    /// Transitions per rolling re-plan (the `memory.replan_slice` default).
    pub slice: usize,
    /// Batches drawn for the sampling latency.
    pub samples: usize,
    /// Transitions per drawn batch.
    pub sample_batch: usize,
    /// The JSON.
    pub out: PathBuf,
    /// The log–log plot.
    pub plot: PathBuf,
}

/// This process's resident memory (`VmRSS`), in bytes.
fn rss_bytes() -> Option<u64> {
    let (rss_mib, _) = crate::bench::load::rss_mib(std::process::id());
    (rss_mib > 0.0).then(|| (rss_mib * 1024.0) as u64 * 1024)
}

/// The least-squares slope of log10(y) against log10(x).
pub fn log_log_slope(points: &[(f64, f64)]) -> Option<f64> {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.log10(), y.log10()))
        .collect();
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let (mx, my) = (
        pts.iter().map(|p| p.0).sum::<f64>() / n,
        pts.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// One size's measurements.
fn measure(a: &ScalingArgs, size: usize) -> Result<serde_json::Value> {
    let mut boot = bench_targets(a.obs_dim, &a.hidden, a.traj_len)?;
    let before = rss_bytes();
    let mut memory = bench_memory(size, a.obs_dim, a.traj_len)?;
    let insert_seconds = fill_memory(&mut memory, size, a.traj_len, 5)?;
    let rss = rss_bytes();
    let full = memory.replan(boot.as_mut());
    // Rolling re-plans of one slice each, at three places round the ring, as the memory
    // service does them (pieces of replan_batch, then the trajectories they touch).
    let slice = a.slice.min(size);
    let mut rolling = Vec::new();
    for k in 0..3 {
        let start = (k * size / 3).min(size - slice);
        let t = Instant::now();
        memory.rebootstrap_range(boot.as_mut(), start..start + slice);
        let touched: Vec<_> = std::iter::once(start..start + slice).collect();
        let walked = memory.walk_touched(&touched);
        rolling.push((t.elapsed().as_secs_f64(), walked));
    }
    let mut rolling_seconds: Vec<f64> = rolling.iter().map(|r| r.0).collect();
    let rolling_median = quantile(&mut rolling_seconds, 0.5);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut batch = Batch::default();
    let mut lat = Vec::with_capacity(a.samples);
    for _ in 0..a.samples {
        let t = Instant::now();
        memory.sample(a.sample_batch, &mut rng, &mut batch)?;
        lat.push(t.elapsed().as_secs_f64());
    }
    let table_bytes = memory.config().footprint(0).table_bytes;
    let v = serde_json::json!({
        "transitions": size,
        "insert_per_s": size as f64 / insert_seconds.max(1e-12),
        "rss_bytes": rss,
        "rss_growth_bytes": rss.zip(before).map(|(a, b)| a.saturating_sub(b)),
        "table_bytes_estimate": table_bytes,
        "full_replan_seconds": full.seconds_bootstrap + full.seconds_walk,
        "full_replan_network_seconds": full.seconds_bootstrap,
        "rolling_replan_seconds": rolling_median,
        "rolling_slice": slice,
        "rolling_trajectories_walked": rolling.iter().map(|r| r.1).max(),
        "sample_batch": a.sample_batch,
        "sample_p50_seconds": quantile(&mut lat, 0.5),
        "sample_p99_seconds": quantile(&mut lat, 0.99),
    });
    tracing::info!(size, full = %v["full_replan_seconds"], rolling = %v["rolling_replan_seconds"],
        p50 = %v["sample_p50_seconds"], "scaling");
    Ok(v)
}

/// Every size, smallest first, into `a.out` (with the fitted slopes) and a log–log plot.
pub fn scaling(a: &ScalingArgs) -> Result<serde_json::Value> {
    anyhow::ensure!(!a.sizes.is_empty(), "--sizes: at least one size");
    anyhow::ensure!(
        a.sizes.iter().all(|&s| s >= a.traj_len),
        "--sizes: every size must hold one trajectory of --traj-len {} steps",
        a.traj_len
    );
    anyhow::ensure!(
        a.slice >= 1 && a.samples >= 1 && a.sample_batch >= 1,
        "--slice, --samples and --sample-batch must be at least 1"
    );
    let mut sizes = a.sizes.clone();
    sizes.sort_unstable();
    let rows = sizes
        .iter()
        .map(|&s| measure(a, s))
        .collect::<Result<Vec<_>>>()?;
    let series = |key: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|r| Some((r["transitions"].as_f64()?, r[key].as_f64()?)))
            .collect()
    };
    // Per-transition insert cost, so that flat means constant per transition.
    let insert_cost: Vec<(f64, f64)> = series("insert_per_s")
        .into_iter()
        .map(|(x, r)| (x, 1.0 / r))
        .collect();
    let curves = [
        ("full re-plan (s)", series("full_replan_seconds")),
        ("rolling re-plan (s)", series("rolling_replan_seconds")),
        ("sample p50 (s)", series("sample_p50_seconds")),
        ("sample p99 (s)", series("sample_p99_seconds")),
        ("insert (s per transition)", insert_cost.clone()),
        ("resident memory (bytes)", series("rss_bytes")),
    ];
    let slopes: serde_json::Map<String, serde_json::Value> = [
        ("full_replan_seconds", series("full_replan_seconds")),
        ("rolling_replan_seconds", series("rolling_replan_seconds")),
        ("sample_p50_seconds", series("sample_p50_seconds")),
        ("sample_p99_seconds", series("sample_p99_seconds")),
        ("insert_seconds_per_transition", insert_cost),
        ("rss_bytes", series("rss_bytes")),
    ]
    .into_iter()
    .map(|(k, pts)| (k.to_string(), serde_json::json!(log_log_slope(&pts))))
    .collect();
    let value = serde_json::json!({
        "what": "memory costs against the number of stored transitions: insert rate, resident \
                 memory, one full re-plan, one rolling re-plan of a fixed slice, the latency \
                 of drawing one batch; slopes are least-squares fits of log10(cost) on \
                 log10(transitions)",
        "obs_dim": a.obs_dim,
        "hidden": a.hidden,
        "options": 4,
        "actions": 8,
        "traj_len": a.traj_len,
        "threads": std::thread::available_parallelism().map_or(1, |n| n.get()),
        "slopes": slopes,
        "sizes": rows,
    });
    write_json(&a.out, &value)?;
    let named: Vec<(&str, &[(f64, f64)])> =
        curves.iter().map(|(n, p)| (*n, p.as_slice())).collect();
    crate::experiments::plot::log_log(
        &a.plot,
        "memory costs against stored transitions",
        "stored transitions",
        &named,
    )?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slopes_of_known_powers() {
        let lin: Vec<(f64, f64)> = [1e4, 1e5, 1e6].iter().map(|&x| (x, 3.0 * x)).collect();
        assert!((log_log_slope(&lin).unwrap() - 1.0).abs() < 1e-9);
        let flat: Vec<(f64, f64)> = [1e4, 1e5, 1e6].iter().map(|&x| (x, 0.5)).collect();
        assert!(log_log_slope(&flat).unwrap().abs() < 1e-9);
        let sq: Vec<(f64, f64)> = [10.0, 100.0].iter().map(|&x| (x, x * x)).collect();
        assert!((log_log_slope(&sq).unwrap() - 2.0).abs() < 1e-9);
        assert_eq!(log_log_slope(&[(10.0, 1.0)]), None);
    }

    #[test]
    fn quantiles_by_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&mut v, 0.5), 50.0);
        assert_eq!(quantile(&mut v, 0.99), 99.0);
        assert_eq!(quantile(&mut [7.0], 0.99), 7.0);
    }

    #[test]
    fn a_small_scaling_run_writes_its_json_and_plot() {
        let dir = std::env::temp_dir().join(format!("hec-scaling-{}", std::process::id()));
        let a = ScalingArgs {
            sizes: vec![2000, 200],
            obs_dim: 4,
            hidden: vec![8],
            traj_len: 100,
            slice: 300,
            samples: 20,
            sample_batch: 16,
            out: dir.join("scaling.json"),
            plot: dir.join("scaling.png"),
        };
        let v = scaling(&a).unwrap();
        let sizes = v["sizes"].as_array().unwrap();
        assert_eq!(sizes[0]["transitions"], 200);
        // The slice is capped at the memory, and a rolling re-plan walks what it touches.
        assert_eq!(sizes[0]["rolling_slice"], 200);
        assert_eq!(sizes[1]["rolling_slice"], 300);
        assert!(sizes[1]["rolling_trajectories_walked"].as_u64().unwrap() >= 3);
        assert!(sizes
            .iter()
            .all(|s| s["full_replan_seconds"].as_f64().unwrap() > 0.0));
        assert!(v["slopes"]["full_replan_seconds"].is_number());
        assert!(a.plot.exists() && a.out.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
