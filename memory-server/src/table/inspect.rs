//! Reading the table back: a trajectory's stored steps, their planning state, and the
//! consistency check the tests run after every operation.

use hec_core::trajectory::{Chunk, TERMINAL, TRUNCATED};

use super::{EpisodicMemory, PlannedStep, NONE};

impl EpisodicMemory {
    /// The stored part of trajectory `id`, in order, with `first_step` its first stored step
    /// (empty, at the next expected step, when every step was evicted); None if unknown.
    pub fn trajectory(&self, id: u64) -> Option<Chunk> {
        let info = self.index.get(&id)?;
        let s = &self.slots;
        let first = if info.head == NONE {
            info.next_step
        } else {
            s.step[info.head as usize]
        };
        let mut chunk = Chunk::new(id, first, self.cfg.obs_dim, self.cfg.action_dim);
        for slot in self.links(info.head) {
            chunk.push(
                self.obs_of(slot),
                s.options[slot],
                self.action_of(slot),
                s.rewards[slot],
                self.next_obs_of(slot),
                s.next_options[slot],
                s.next_masks[slot],
                s.flags[slot],
                s.versions[slot],
            );
        }
        Some(chunk)
    }

    /// Whether every step of `chunk` is already stored, equal field by field: a resend of an
    /// acknowledged chunk (its acknowledgement lost), not a conflicting one. False when any of
    /// its steps is not (or no longer) in the table.
    pub fn holds_copy_of(&self, chunk: &Chunk) -> bool {
        let n = chunk.rewards.len();
        let Some(info) = self.index.get(&chunk.trajectory) else {
            return false;
        };
        if n == 0 || u64::from(chunk.first_step) + n as u64 > u64::from(info.next_step) {
            return false;
        }
        let Some(stored) = self.trajectory(chunk.trajectory) else {
            return false;
        };
        if chunk.first_step < stored.first_step
            || (chunk.obs_dim, chunk.action_dim) != (stored.obs_dim, stored.action_dim)
        {
            return false;
        }
        let at = (chunk.first_step - stored.first_step) as usize;
        if at + n > stored.rewards.len() {
            return false;
        }
        let (d, a) = (chunk.obs_dim, chunk.action_dim);
        let same = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
        same(&chunk.obs, &stored.obs[at * d..(at + n) * d])
            && same(&chunk.next_obs, &stored.next_obs[at * d..(at + n) * d])
            && same(&chunk.actions, &stored.actions[at * a..(at + n) * a])
            && same(&chunk.rewards, &stored.rewards[at..at + n])
            && chunk.options == stored.options[at..at + n]
            && chunk.next_options == stored.next_options[at..at + n]
            && chunk.next_masks == stored.next_masks[at..at + n]
            && chunk.flags == stored.flags[at..at + n]
            && chunk.versions == stored.versions[at..at + n]
    }

    /// Bootstraps, returns and planning versions of trajectory `id`'s stored steps, in order.
    pub fn planned(&self, id: u64) -> Option<Vec<PlannedStep>> {
        let info = self.index.get(&id)?;
        let s = &self.slots;
        Some(
            self.links(info.head)
                .map(|slot| PlannedStep {
                    step: s.step[slot],
                    bootstrap: s.boot[slot],
                    returns: s.ret[slot],
                    planned_with: s.planned_with[slot],
                })
                .collect(),
        )
    }

    /// Checks the ring, the links and the index against each other; `Err` says what broke.
    /// O(capacity + trajectories): for tests.
    pub fn check_invariants(&self) -> Result<(), String> {
        let cap = self.cfg.capacity;
        if self.len != (self.inserted.min(cap as u64) as usize) {
            return Err(format!("len {} after {} inserts", self.len, self.inserted));
        }
        let s = &self.slots;
        let oldest = self.inserted - self.len as u64;
        let seq_of =
            |slot: usize| oldest + ((slot as u64 + cap as u64 - oldest % cap as u64) % cap as u64);
        for slot in 0..self.len {
            let id = s.traj[slot];
            let info = self
                .index
                .get(&id)
                .ok_or_else(|| format!("slot {slot}: trajectory {id} not indexed"))?;
            for (dir, link, back) in [
                ("prev", s.prev[slot], &s.next),
                ("next", s.next[slot], &s.prev),
            ] {
                if link == NONE {
                    let end = if dir == "prev" { info.head } else { info.tail };
                    if end as usize != slot {
                        return Err(format!(
                            "slot {slot} has no {dir} but is not the end of trajectory {id}"
                        ));
                    }
                    continue;
                }
                let l = link as usize;
                let later = dir == "next";
                let step_ok = if later {
                    s.step[l] == s.step[slot] + 1
                } else {
                    s.step[l] + 1 == s.step[slot]
                };
                let seq_ok = (seq_of(l) > seq_of(slot)) == later;
                if l >= self.len
                    || s.traj[l] != id
                    || !step_ok
                    || !seq_ok
                    || back[l] as usize != slot
                {
                    return Err(format!(
                        "slot {slot} (trajectory {id}, step {}) has {dir} {l} (trajectory {}, step {}), not its neighbour",
                        s.step[slot], s.traj[l], s.step[l]
                    ));
                }
            }
        }
        let (mut total, mut with_steps) = (0usize, 0usize);
        for (&id, info) in &self.index {
            if (info.head == NONE) != (info.tail == NONE) || (info.head == NONE) != (info.len == 0)
            {
                return Err(format!(
                    "trajectory {id}: head, tail and len disagree: {info:?}"
                ));
            }
            if info.len == 0 {
                if info.finished {
                    return Err(format!(
                        "trajectory {id} is finished with no stored step but still indexed"
                    ));
                }
                continue;
            }
            let slots: Vec<usize> = self.links(info.head).take(info.len as usize + 1).collect();
            if slots.len() != info.len as usize || *slots.last().unwrap() != info.tail as usize {
                return Err(format!(
                    "trajectory {id}: walking from the head gives {} steps, index says {info:?}",
                    slots.len()
                ));
            }
            let tail = info.tail as usize;
            if s.step[tail] + 1 != info.next_step {
                return Err(format!(
                    "trajectory {id}: tail step {} but next step {}",
                    s.step[tail], info.next_step
                ));
            }
            if let Some(&bad) = slots.iter().find(|&&l| l >= self.len || s.traj[l] != id) {
                return Err(format!(
                    "trajectory {id}: its chain holds slot {bad} of trajectory {}",
                    s.traj[bad]
                ));
            }
            if info.finished != (s.flags[tail] & (TERMINAL | TRUNCATED) != 0) {
                return Err(format!(
                    "trajectory {id}: finished = {} but tail flags {:#04x}",
                    info.finished, s.flags[tail]
                ));
            }
            total += info.len as usize;
            with_steps += 1;
        }
        if total != self.len || with_steps != self.stored_trajectories {
            return Err(format!(
                "index holds {total} steps in {with_steps} trajectories; memory says {} in {}",
                self.len, self.stored_trajectories
            ));
        }
        Ok(())
    }
}
