//! The table's state in binary: the index and the stored slots (only those, in insertion
//! order, each at the ring position it had), so that a loaded table is the saved one exactly:
//! links, returns, bootstraps and the insertion counter included. Loading checks every link
//! and index entry against the capacity and then the table's invariants, so bytes that are
//! not a table of this configuration are an error, never a table.

use super::{EpisodicMemory, TrajInfo, NONE};
use crate::persist::codec::{DecodeError, Reader, Writer};
use crate::MemoryConfig;
use std::collections::HashMap;

fn bad(msg: String) -> DecodeError {
    DecodeError(msg)
}

impl EpisodicMemory {
    /// Appends the table's state to `w`.
    pub(crate) fn encode_state(&self, w: &mut Writer) {
        debug_assert!(self.is_planned(), "a snapshot of returns not yet planned");
        let (d, a) = (self.cfg.obs_dim, self.cfg.action_dim);
        w.u64(self.len as u64);
        w.u64(self.inserted);
        w.u64(self.stored_trajectories as u64);
        w.u64(self.index.len() as u64);
        let mut ids: Vec<&u64> = self.index.keys().collect();
        ids.sort_unstable();
        for id in ids {
            let info = &self.index[id];
            w.u64(*id);
            w.u32(info.head);
            w.u32(info.tail);
            w.u32(info.len);
            w.u32(info.next_step);
            w.u8(info.finished as u8);
        }
        let s = &self.slots;
        w.buf.reserve(self.len * (8 * d + 4 * a + 90));
        for seq in self.inserted - self.len as u64..self.inserted {
            let i = (seq % self.cfg.capacity as u64) as usize;
            w.f32s(&s.obs[i * d..(i + 1) * d]);
            w.f32s(&s.actions[i * a..(i + 1) * a]);
            w.f32(s.rewards[i]);
            w.f32s(&s.next_obs[i * d..(i + 1) * d]);
            w.u32(s.options[i]);
            w.u32(s.next_options[i]);
            w.u64(s.next_masks[i]);
            w.u8(s.flags[i]);
            w.u64(s.versions[i]);
            w.u64(s.traj[i]);
            w.u32(s.step[i]);
            w.u32(s.prev[i]);
            w.u32(s.next[i]);
            w.f32s(&s.boot[i]);
            w.u64(s.boot_version[i]);
            w.f32s(&s.ret[i]);
            w.u64(s.planned_with[i]);
        }
    }

    /// Reads a state written by [`encode_state`](Self::encode_state) for a memory of `cfg`.
    pub(crate) fn decode_state(cfg: MemoryConfig, r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        let mut m = Self::new(cfg).map_err(|e| bad(e.to_string()))?;
        let cap = m.cfg.capacity;
        let (d, a) = (m.cfg.obs_dim, m.cfg.action_dim);
        let len = r.u64("table len")?;
        let inserted = r.u64("table inserted")?;
        let stored = r.u64("table trajectories")?;
        if len > cap as u64 || len != inserted.min(cap as u64) {
            return Err(bad(format!(
                "table len {len} with {inserted} inserted does not fit capacity {cap}"
            )));
        }
        let link_ok = |l: u32| l == NONE || (l as usize) < cap;
        let entries = r.count(8 + 4 * 4 + 1, "index entries")?;
        let mut index = HashMap::with_capacity(entries);
        for _ in 0..entries {
            let id = r.u64("index id")?;
            let info = TrajInfo {
                head: r.u32("index head")?,
                tail: r.u32("index tail")?,
                len: r.u32("index len")?,
                next_step: r.u32("index next_step")?,
                finished: match r.u8("index finished")? {
                    0 => false,
                    1 => true,
                    v => return Err(bad(format!("index finished flag {v} of trajectory {id}"))),
                },
                stale: false,
            };
            if !link_ok(info.head) || !link_ok(info.tail) || info.len as usize > cap {
                return Err(bad(format!(
                    "index entry of trajectory {id} out of range: {info:?}"
                )));
            }
            if index.insert(id, info).is_some() {
                return Err(bad(format!("trajectory {id} indexed twice")));
            }
        }
        let len = len as usize;
        let per_slot = 4 * (2 * d + a) + 4 + 4 + 4 + 8 + 1 + 8 + 8 + 4 + 4 + 4 + 8 + 8 + 8 + 8;
        if len.checked_mul(per_slot).is_none_or(|b| b > r.remaining()) {
            return Err(bad(format!(
                "{len} slots of {per_slot} bytes do not fit the {} bytes left",
                r.remaining()
            )));
        }
        let s = &mut m.slots;
        for seq in inserted - len as u64..inserted {
            let i = (seq % cap as u64) as usize;
            s.obs[i * d..(i + 1) * d].copy_from_slice(&r.f32s(d, "slot obs")?);
            s.actions[i * a..(i + 1) * a].copy_from_slice(&r.f32s(a, "slot actions")?);
            s.rewards[i] = r.f32("slot reward")?;
            s.next_obs[i * d..(i + 1) * d].copy_from_slice(&r.f32s(d, "slot next_obs")?);
            s.options[i] = r.u32("slot option")?;
            s.next_options[i] = r.u32("slot next_option")?;
            s.next_masks[i] = r.u64("slot next_mask")?;
            s.flags[i] = r.u8("slot flags")?;
            s.versions[i] = r.u64("slot version")?;
            s.traj[i] = r.u64("slot trajectory")?;
            s.step[i] = r.u32("slot step")?;
            s.prev[i] = r.u32("slot prev")?;
            s.next[i] = r.u32("slot next")?;
            s.boot[i] = [r.f32("slot boot")?, r.f32("slot boot")?];
            s.boot_version[i] = r.u64("slot boot_version")?;
            s.ret[i] = [r.f32("slot return")?, r.f32("slot return")?];
            s.planned_with[i] = r.u64("slot planned_with")?;
            if !link_ok(s.prev[i]) || !link_ok(s.next[i]) || s.step[i] == u32::MAX {
                return Err(bad(format!("slot {i} has links or step out of range")));
            }
            if s.options[i] as usize >= m.cfg.num_options
                || s.next_options[i] as usize >= m.cfg.num_options
            {
                return Err(bad(format!("slot {i} has an option id out of range")));
            }
        }
        m.index = index;
        m.len = len;
        m.inserted = inserted;
        m.stored_trajectories =
            usize::try_from(stored).map_err(|_| bad(format!("{stored} trajectories")))?;
        m.check_invariants()
            .map_err(|e| bad(format!("the table's links are inconsistent: {e}")))?;
        Ok(m)
    }
}
