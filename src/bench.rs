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

/// Writes pretty JSON, creating the directory.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}
