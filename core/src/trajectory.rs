//! Step records, trajectory chunks and sampled batches: the data that flows between actors,
//! the memory and the learner. Columnar (one flat vector per field) so that a chunk or batch
//! is a handful of allocations, whatever its length, and maps one to one onto the wire format.

use serde::{Deserialize, Serialize};

/// Flag bit: the episode truly ended at this step (stop bootstrapping).
pub const TERMINAL: u8 = 1;
/// Flag bit: the episode was cut by a time limit at this step (keep bootstrapping).
pub const TRUNCATED: u8 = 1 << 1;
/// Flag bit: the option ω_t was picked at s_t (this step starts an option).
pub const OPTION_START: u8 = 1 << 2;
/// Flag bit: β_{t+1}, the option ω_t terminated at s_{t+1}.
pub const SWITCHED: u8 = 1 << 3;
/// Every flag bit that has a meaning; any other bit set is invalid input.
pub const ALL_FLAGS: u8 = TERMINAL | TRUNCATED | OPTION_START | SWITCHED;

/// A mask with every one of `k` options available (k ≤ 64).
pub fn all_options(k: usize) -> u64 {
    if k >= 64 {
        u64::MAX
    } else {
        (1u64 << k) - 1
    }
}

/// Consecutive steps of one trajectory, as an actor pushes them. Long episodes arrive in several
/// chunks that the memory stitches by `trajectory` and `first_step`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Chunk {
    /// Trajectory id, unique per actor stream (actors put their id in the high bits).
    pub trajectory: u64,
    /// Index within the trajectory of the first step in this chunk.
    pub first_step: u32,
    /// Length of one observation vector.
    pub obs_dim: usize,
    /// Length of one action vector (1 for discrete actions: the index, stored as f32).
    pub action_dim: usize,
    /// s_t, `len × obs_dim`.
    pub obs: Vec<f32>,
    /// a_t, `len × action_dim`.
    pub actions: Vec<f32>,
    /// r_t.
    pub rewards: Vec<f32>,
    /// s_{t+1}, `len × obs_dim`.
    pub next_obs: Vec<f32>,
    /// ω_t.
    pub options: Vec<u32>,
    /// ω_{t+1} (equal to ω_t unless SWITCHED).
    pub next_options: Vec<u32>,
    /// Options available at s_{t+1}, one bit each (all ones where every option is).
    pub next_masks: Vec<u64>,
    /// TERMINAL | TRUNCATED | OPTION_START | SWITCHED bits.
    pub flags: Vec<u8>,
    /// Parameter version that chose a_t.
    pub versions: Vec<u64>,
}

impl Chunk {
    /// An empty chunk for `trajectory` starting at step `first_step`.
    pub fn new(trajectory: u64, first_step: u32, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            trajectory,
            first_step,
            obs_dim,
            action_dim,
            ..Self::default()
        }
    }

    /// Number of steps in the chunk.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True when the chunk holds no step.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Appends one step record.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        obs: &[f32],
        option: u32,
        action: &[f32],
        reward: f32,
        next_obs: &[f32],
        next_option: u32,
        next_mask: u64,
        flags: u8,
        version: u64,
    ) {
        self.obs.extend_from_slice(obs);
        self.options.push(option);
        self.actions.extend_from_slice(action);
        self.rewards.push(reward);
        self.next_obs.extend_from_slice(next_obs);
        self.next_options.push(next_option);
        self.next_masks.push(next_mask);
        self.flags.push(flags);
        self.versions.push(version);
    }

    /// True when the last step ends the trajectory (terminal or truncated).
    pub fn ends_trajectory(&self) -> bool {
        self.flags
            .last()
            .is_some_and(|f| f & (TERMINAL | TRUNCATED) != 0)
    }
}

/// N transitions sampled from the memory, with the planned returns R¹ and R² of both twins.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Batch {
    /// Length of one observation vector.
    pub obs_dim: usize,
    /// Length of one action vector.
    pub action_dim: usize,
    /// s, `n × obs_dim`.
    pub obs: Vec<f32>,
    /// a, `n × action_dim`.
    pub actions: Vec<f32>,
    /// r.
    pub rewards: Vec<f32>,
    /// s′, `n × obs_dim`.
    pub next_obs: Vec<f32>,
    /// ω.
    pub options: Vec<u32>,
    /// ω′.
    pub next_options: Vec<u32>,
    /// Options available at s′.
    pub next_masks: Vec<u64>,
    /// Step flags (TERMINAL, TRUNCATED, OPTION_START, SWITCHED).
    pub flags: Vec<u8>,
    /// R¹: planned return of twin 1.
    pub r1: Vec<f32>,
    /// R²: planned return of twin 2.
    pub r2: Vec<f32>,
    /// Parameter version of the target nets that planned each return (0: none yet).
    pub planned_with: Vec<u64>,
}

impl Batch {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// True when the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Removes every transition, keeping the allocations.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.actions.clear();
        self.rewards.clear();
        self.next_obs.clear();
        self.options.clear();
        self.next_options.clear();
        self.next_masks.clear();
        self.flags.clear();
        self.r1.clear();
        self.r2.clear();
        self.planned_with.clear();
    }

    /// Observation of transition `i`.
    pub fn obs_of(&self, i: usize) -> &[f32] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Next observation of transition `i`.
    pub fn next_obs_of(&self, i: usize) -> &[f32] {
        &self.next_obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Action of transition `i`.
    pub fn action_of(&self, i: usize) -> &[f32] {
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }

    /// Appends transition `i` of `other` (of the same shape), every field; the returns and
    /// planning versions are 0 where `other` has none.
    pub fn push_from(&mut self, other: &Batch, i: usize) {
        self.obs.extend_from_slice(other.obs_of(i));
        self.actions.extend_from_slice(other.action_of(i));
        self.rewards.push(other.rewards[i]);
        self.next_obs.extend_from_slice(other.next_obs_of(i));
        self.options.push(other.options[i]);
        self.next_options.push(other.next_options[i]);
        self.next_masks.push(other.next_masks[i]);
        self.flags.push(other.flags[i]);
        self.r1.push(other.r1.get(i).copied().unwrap_or(0.0));
        self.r2.push(other.r2.get(i).copied().unwrap_or(0.0));
        self.planned_with
            .push(other.planned_with.get(i).copied().unwrap_or(0));
    }
}

/// What the memory asks of the target nets when it plans: for each next state s′ with the
/// option ω that was running, the value if ω goes on and the value if it switches, per twin.
#[derive(Clone, Debug, Default)]
pub struct BootstrapOut {
    /// M_θ′^i(s′, ω, ã) (continuous) or Σ_a π′(a|s′,ω) M_θ′^i(s′, ω, a) (discrete), i = 1, 2.
    pub cont: [Vec<f32>; 2],
    /// max over available ω′ of M_α′^i(s′, ω′), i = 1, 2.
    pub switch: [Vec<f32>; 2],
    /// β_η′(s′, ω): used only in the expected-arrival ablation; may stay empty otherwise.
    pub beta: Vec<f32>,
}

impl BootstrapOut {
    /// Clears and resizes every output to `n` zeros.
    pub fn reset(&mut self, n: usize, with_beta: bool) {
        for v in self.cont.iter_mut().chain(self.switch.iter_mut()) {
            v.clear();
            v.resize(n, 0.0);
        }
        self.beta.clear();
        if with_beta {
            self.beta.resize(n, 0.0);
        }
    }
}

/// The target nets, seen from the memory: bootstrap values for a batch of next states.
pub trait Bootstrap: Send {
    /// Fills `out` (already reset to `options.len()` entries) for the next states `next_obs`
    /// (`options.len() × obs_dim`), the running options and the available-option masks.
    fn bootstrap(
        &mut self,
        next_obs: &[f32],
        options: &[u32],
        masks: &[u64],
        out: &mut BootstrapOut,
    );
    /// Whether `beta` must be filled (the expected-arrival ablation).
    fn wants_beta(&self) -> bool {
        false
    }
    /// Parameter version of the target nets.
    fn version(&self) -> u64;
}
