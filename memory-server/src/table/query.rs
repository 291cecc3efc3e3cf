//! Queries of memory contents for gRPC clients: per-trajectory summaries (for listing with
//! filters and top-k by reward), the stored transitions nearest to a state, option usage.

use hec_core::trajectory::{TERMINAL, TRUNCATED};

use super::{EpisodicMemory, NONE};

/// One stored trajectory, summarised.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectorySummary {
    /// Trajectory id.
    pub id: u64,
    /// Step index of the first stored step.
    pub first_step: u32,
    /// Stored steps.
    pub stored_steps: u32,
    /// Sum of the stored rewards.
    pub total_reward: f64,
    /// Ended by a terminal or truncated step.
    pub finished: bool,
    /// The option that ran longest in the stored steps.
    pub main_option: u32,
    /// Options that ran in the stored steps, one bit each (options ≥ 64 share bit 63).
    pub options: u64,
    /// Insertion sequence number of the newest stored step.
    pub last_seq: u64,
}

/// A stored transition near a query state.
#[derive(Clone, Debug, PartialEq)]
pub struct NearTransition {
    /// Trajectory id.
    pub trajectory: u64,
    /// Step index in the trajectory.
    pub step: u32,
    /// s.
    pub obs: Vec<f32>,
    /// a.
    pub action: Vec<f32>,
    /// r.
    pub reward: f32,
    /// ω.
    pub option: u32,
    /// R¹, R².
    pub returns: [f32; 2],
    /// Euclidean distance from the query state.
    pub distance: f32,
}

impl EpisodicMemory {
    /// Insertion sequence number of the transition in `slot` (which must hold one).
    fn seq_of(&self, slot: usize) -> u64 {
        let cap = self.cfg.capacity as u64;
        let oldest = self.inserted - self.len as u64;
        oldest + (slot as u64 + cap - oldest % cap) % cap
    }

    /// A summary of every trajectory with at least one stored step, in no particular order.
    pub fn summaries(&self) -> Vec<TrajectorySummary> {
        let k = self.cfg.num_options.max(1);
        let mut per_option = vec![0u32; k];
        let mut out = Vec::with_capacity(self.stored_trajectories);
        for (&id, info) in &self.index {
            if info.head == NONE {
                continue;
            }
            per_option.iter_mut().for_each(|c| *c = 0);
            let mut total = 0.0f64;
            let mut mask = 0u64;
            for slot in self.links(info.head) {
                total += f64::from(self.slots.rewards[slot]);
                let o = self.slots.options[slot] as usize;
                per_option[o.min(k - 1)] += 1;
                mask |= 1 << o.min(63);
            }
            let main_option = (0..k)
                .max_by_key(|&o| (per_option[o], std::cmp::Reverse(o)))
                .unwrap_or(0) as u32;
            let tail = info.tail as usize;
            out.push(TrajectorySummary {
                id,
                first_step: self.slots.step[info.head as usize],
                stored_steps: info.len,
                total_reward: total,
                finished: self.slots.flags[tail] & (TERMINAL | TRUNCATED) != 0,
                main_option,
                options: mask,
                last_seq: self.seq_of(tail),
            });
        }
        out
    }

    /// The `k` stored transitions whose s is nearest to `obs` (Euclidean), nearest first; a
    /// linear scan, for inspection rather than for the training path.
    pub fn nearest(&self, obs: &[f32], k: usize) -> Vec<NearTransition> {
        let d = self.cfg.obs_dim;
        if obs.len() != d || k == 0 {
            return Vec::new();
        }
        let mut best: Vec<(f32, usize)> = Vec::with_capacity(k + 1);
        for slot in 0..self.len {
            let s = &self.slots.obs[slot * d..(slot + 1) * d];
            let dist2: f32 = s.iter().zip(obs).map(|(a, b)| (a - b) * (a - b)).sum();
            if best.len() < k || dist2 < best[best.len() - 1].0 {
                let at = best.partition_point(|&(x, _)| x <= dist2);
                best.insert(at, (dist2, slot));
                best.truncate(k);
            }
        }
        best.into_iter()
            .map(|(dist2, slot)| NearTransition {
                trajectory: self.slots.traj[slot],
                step: self.slots.step[slot],
                obs: self.obs_of(slot).to_vec(),
                action: self.action_of(slot).to_vec(),
                reward: self.slots.rewards[slot],
                option: self.slots.options[slot],
                returns: self.slots.ret[slot],
                distance: dist2.sqrt(),
            })
            .collect()
    }

    /// Stored transitions per option.
    pub fn option_usage(&self) -> Vec<u64> {
        let mut usage = vec![0u64; self.cfg.num_options.max(1)];
        for &o in &self.slots.options[..self.len] {
            if let Some(u) = usage.get_mut(o as usize) {
                *u += 1;
            }
        }
        usage
    }
}

impl EpisodicMemory {
    /// The newest parameter version any stored transition was acted with (0: empty memory):
    /// a learner's version minus this is how far the actors lag behind it.
    pub fn newest_acting_version(&self) -> u64 {
        self.slots.versions[..self.len]
            .iter()
            .copied()
            .max()
            .unwrap_or(0)
    }

    /// Stored transitions per place and option: `counts[place][option]` for every stored s
    /// that `place` maps into `0..places` (others are skipped). The dashboard's option map.
    pub fn option_counts_by(
        &self,
        places: usize,
        place: impl Fn(&[f32]) -> Option<usize>,
    ) -> Vec<Vec<u64>> {
        let k = self.cfg.num_options.max(1);
        let mut counts = vec![vec![0u64; k]; places];
        for slot in 0..self.len {
            let o = (self.slots.options[slot] as usize).min(k - 1);
            if let Some(row) = place(self.obs_of(slot)).and_then(|p| counts.get_mut(p)) {
                row[o] += 1;
            }
        }
        counts
    }
}
