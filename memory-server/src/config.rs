//! Sizes and planning constants of one memory table.

use serde::{Deserialize, Serialize};

use crate::MemoryError;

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
    /// Most steps one inserted chunk may hold.
    pub max_chunk: usize,
    /// Next states per [`Bootstrap`](hec_core::trajectory::Bootstrap) call when re-planning.
    pub replan_batch: usize,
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
