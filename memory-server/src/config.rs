//! Sizes and planning constants of one memory table.

use serde::{Deserialize, Serialize};

use crate::MemoryError;
use hec_core::planning::Planner;

fn default_lambda() -> f32 {
    0.9
}

/// Configuration of an [`EpisodicMemory`](crate::EpisodicMemory): fixed for its lifetime.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MemoryConfig {
    /// Transitions the ring holds; all storage is allocated for this many up front.
    pub capacity: usize,
    /// Length of one observation vector.
    pub obs_dim: usize,
    /// Length of one action vector (1 for a discrete action index).
    pub action_dim: usize,
    /// K: number of options (1 ..= 64, one bit each in the masks).
    pub num_options: usize,
    /// γ: discount of the planned returns.
    pub gamma: f32,
    /// GEM's floor of each return at its one-step value.
    pub floor: bool,
    /// Which return is planned (not stored in snapshots: a restart may change it, and the next
    /// re-plan applies it).
    #[serde(default)]
    pub planner: Planner,
    /// λ of [`Planner::Soft`].
    #[serde(default = "default_lambda")]
    pub planner_lambda: f32,
    /// Most steps one inserted chunk may hold.
    pub max_chunk: usize,
    /// Next states per [`Bootstrap`](hec_core::trajectory::Bootstrap) call when re-planning.
    pub replan_batch: usize,
}

/// Resident bytes of a memory server beyond its rows: the runtime, the binary, the target nets
/// and the re-plan's batch buffers (measured: `memory-server/tests/footprint.rs`).
pub const FOOTPRINT_BASE_BYTES: u64 = 128 << 20;
/// Conservative rates of recovery and of the final snapshot (a slow network disk; measured
/// several times faster on a laptop SSD, see docs/deploy.md).
const RECOVERY_READ_BYTES_PER_S: f64 = 50e6;
const RECOVERY_REPLAY_PER_S: f64 = 20e3;
const SNAPSHOT_WRITE_BYTES_PER_S: f64 = 50e6;

/// A memory server's resource needs ([`MemoryConfig::footprint`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Footprint {
    /// Bytes per stored transition (table rows plus the index allowance).
    pub bytes_per_transition: u64,
    /// The table at capacity.
    pub table_bytes: u64,
    /// One snapshot's image.
    pub snapshot_bytes: u64,
    /// Peak resident bytes: the base, the table and a snapshot image.
    pub peak_bytes: u64,
    /// The memory request and limit to give the container: the peak and a quarter.
    pub recommended_bytes: u64,
    /// A generous bound of the time from start to serving: reading the newest snapshot and
    /// replaying a full log.
    pub recovery_seconds: f64,
    /// A generous bound of the final snapshot's time at shutdown.
    pub snapshot_seconds: f64,
}

impl Default for MemoryConfig {
    fn default() -> Self {
        Self {
            capacity: 1 << 20,
            obs_dim: 1,
            action_dim: 1,
            num_options: 4,
            gamma: 0.99,
            floor: true,
            planner: Planner::Max,
            planner_lambda: default_lambda(),
            max_chunk: 4096,
            replan_batch: 8192,
        }
    }
}

impl MemoryConfig {
    /// An upper bound on the encoded bytes of one transition in a reply batch: obs and next
    /// obs, the action, reward, options, mask, flags, two returns, the planning version, and
    /// the fields' framing.
    pub fn batch_row_bytes(&self) -> usize {
        8 * self.obs_dim + 4 * self.action_dim + 48
    }

    /// Bytes one stored transition takes in the table's columns (and again in a snapshot's
    /// image): obs and next obs, the action as f32; reward, options, next options, mask,
    /// flags, version, trajectory, step, links, twin bootstraps and returns, their versions
    /// (89 bytes); plus an allowance for the trajectory index (one entry of ~64 bytes per
    /// trajectory, counted as 8 per transition: trajectories of 8 steps or more).
    pub fn bytes_per_transition(&self) -> usize {
        8 * self.obs_dim + 4 * self.action_dim + 89 + 8
    }

    /// What a memory server of this shape needs, for sizing its container (`hec config
    /// --resources`). `snapshot_every`: transitions the log may hold past the last snapshot.
    pub fn footprint(&self, snapshot_every: u64) -> Footprint {
        const MIB: u64 = 1 << 20;
        let row = self.bytes_per_transition() as u64;
        let table = row * self.capacity as u64;
        // The snapshot image is a second copy of the rows (kept for reuse once taken); at
        // recovery the snapshot file's bytes sit beside the table being rebuilt, likewise.
        let snapshot = row * self.capacity as u64;
        let peak = FOOTPRINT_BASE_BYTES + table + snapshot;
        // A quarter of headroom, rounded up to whole 64 MiB.
        let recommended = (peak + peak / 4).div_ceil(64 * MIB) * 64 * MIB;
        let replayed = snapshot_every.min(u64::MAX / 2) as f64;
        Footprint {
            bytes_per_transition: row,
            table_bytes: table,
            snapshot_bytes: snapshot,
            peak_bytes: peak,
            recommended_bytes: recommended,
            recovery_seconds: 30.0
                + snapshot as f64 / RECOVERY_READ_BYTES_PER_S
                + replayed / RECOVERY_REPLAY_PER_S,
            snapshot_seconds: 30.0 + snapshot as f64 / SNAPSHOT_WRITE_BYTES_PER_S,
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), MemoryError> {
        let bad = |field: &'static str, reason: String| Err(MemoryError::Config { field, reason });
        // Slot links are u32 with u32::MAX as "none".
        if self.capacity == 0 || self.capacity >= u32::MAX as usize {
            return bad(
                "capacity",
                format!("is {}, must be in 1 ..= {}", self.capacity, u32::MAX - 1),
            );
        }
        if self.obs_dim == 0 {
            return bad("obs_dim", "is 0, must be at least 1".into());
        }
        if self.action_dim == 0 {
            return bad("action_dim", "is 0, must be at least 1".into());
        }
        if !(1..=64).contains(&self.num_options) {
            return bad(
                "num_options",
                format!("is {}, must be in 1 ..= 64", self.num_options),
            );
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", format!("is {}, must be in [0, 1]", self.gamma));
        }
        if self.max_chunk == 0 {
            return bad("max_chunk", "is 0, must be at least 1".into());
        }
        if self.replan_batch == 0 {
            return bad("replan_batch", "is 0, must be at least 1".into());
        }
        Ok(())
    }
}
