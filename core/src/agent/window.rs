//! The newest transitions a replay learner has seen, for the termination gradient on recent,
//! near on-policy data (`algo.termination_data = "recent"`).
//!
//! Equation 5's termination gradient weights states by the current policy's discounted
//! occupancy; a uniform sample of the whole memory weights them by every past policy's. The
//! window holds the last `cap` transitions that arrived (the learner receives them as one
//! extra batch per step, [`super::DataNeed::Sampled`] with `recent`), overwriting the oldest,
//! and draws uniform batches from them. It is not part of a learner's saved state: after a
//! restore it refills from the next `cap` transitions the actors insert.

use crate::trajectory::Batch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A ring of the newest transitions.
pub(crate) struct RecentWindow {
    cap: usize,
    /// The stored transitions, at most `cap`, in ring order.
    ring: Batch,
    /// Where the next arrival goes once the ring is full.
    next: usize,
}

impl RecentWindow {
    /// An empty window of `cap` transitions.
    pub(crate) fn new(cap: usize) -> Self {
        Self {
            cap: cap.max(1),
            ring: Batch::default(),
            next: 0,
        }
    }

    /// Number of transitions held.
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.ring.len()
    }

    /// Appends every transition of `b`, overwriting the oldest once full.
    pub(crate) fn extend(&mut self, b: &Batch) {
        if b.is_empty() {
            return;
        }
        if self.ring.is_empty() {
            self.ring.obs_dim = b.obs_dim;
            self.ring.action_dim = b.action_dim;
        }
        assert_eq!(
            (self.ring.obs_dim, self.ring.action_dim),
            (b.obs_dim, b.action_dim),
            "transitions of another shape"
        );
        // Only the last `cap` of a large arrival can survive.
        let start = b.len().saturating_sub(self.cap);
        for i in start..b.len() {
            self.put(b, i);
        }
    }

    fn put(&mut self, b: &Batch, i: usize) {
        let (d, ad) = (b.obs_dim, b.action_dim);
        let r = &mut self.ring;
        if r.len() < self.cap {
            r.push_from(b, i);
            return;
        }
        let s = self.next;
        r.obs[s * d..(s + 1) * d].copy_from_slice(b.obs_of(i));
        r.actions[s * ad..(s + 1) * ad].copy_from_slice(b.action_of(i));
        r.rewards[s] = b.rewards[i];
        r.next_obs[s * d..(s + 1) * d].copy_from_slice(b.next_obs_of(i));
        r.options[s] = b.options[i];
        r.next_options[s] = b.next_options[i];
        r.next_masks[s] = b.next_masks[i];
        r.flags[s] = b.flags[i];
        r.r1[s] = b.r1.get(i).copied().unwrap_or(0.0);
        r.r2[s] = b.r2.get(i).copied().unwrap_or(0.0);
        r.planned_with[s] = b.planned_with.get(i).copied().unwrap_or(0);
        self.next = (s + 1) % self.cap;
    }

    /// A uniform sample (with replacement) of `n` held transitions into `out`; empty when the
    /// window is.
    pub(crate) fn sample(&self, n: usize, rng: &mut impl Rng, out: &mut Batch) {
        out.clear();
        let r = &self.ring;
        out.obs_dim = r.obs_dim;
        out.action_dim = r.action_dim;
        if r.is_empty() {
            return;
        }
        for _ in 0..n {
            out.push_from(r, rng.gen_range(0..r.len()));
        }
    }
}

/// The termination batches of a learner with `termination_data = "recent"`: the window, its
/// own sampling stream, and the batch it last drew.
pub(crate) struct RecentTerminations {
    window: RecentWindow,
    rng: ChaCha8Rng,
    batch: Batch,
}

impl RecentTerminations {
    /// A window of `cap` transitions whose draws follow `seed`.
    pub(crate) fn new(cap: usize, seed: u64) -> Self {
        Self {
            window: RecentWindow::new(cap),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7e_c3a7),
            batch: Batch::default(),
        }
    }

    /// Takes in this step's `arrivals`.
    pub(crate) fn take_in(&mut self, arrivals: &Batch) {
        self.window.extend(arrivals);
    }

    /// `n` transitions drawn from the window; None while nothing has arrived.
    pub(crate) fn draw(&mut self, n: usize) -> Option<&Batch> {
        self.window.sample(n, &mut self.rng, &mut self.batch);
        (!self.batch.is_empty()).then_some(&self.batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A batch of `n` one-dimensional transitions whose every field encodes `first + i`.
    fn numbered(first: u32, n: u32) -> Batch {
        let mut b = Batch {
            obs_dim: 1,
            action_dim: 1,
            ..Batch::default()
        };
        for t in first..first + n {
            let x = t as f32;
            b.obs.push(x);
            b.actions.push(-x);
            b.rewards.push(x);
            b.next_obs.push(x + 0.5);
            b.options.push(t);
            b.next_options.push(t);
            b.next_masks.push(t as u64);
            b.flags.push((t % 7) as u8);
            b.r1.push(x);
            b.r2.push(x);
            b.planned_with.push(t as u64);
        }
        b
    }

    #[test]
    fn keeps_exactly_the_newest_transitions_and_their_fields_together() {
        let mut w = RecentWindow::new(5);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut out = Batch::default();
        w.sample(4, &mut rng, &mut out);
        assert!(out.is_empty(), "an empty window samples nothing");
        w.extend(&numbered(0, 3));
        w.extend(&numbered(3, 4));
        w.extend(&numbered(7, 1));
        assert_eq!(w.len(), 5);
        w.sample(400, &mut rng, &mut out);
        assert_eq!(out.len(), 400);
        let mut seen = std::collections::BTreeSet::new();
        for j in 0..out.len() {
            let t = out.options[j];
            seen.insert(t);
            let x = t as f32;
            assert_eq!(
                (out.obs[j], out.actions[j], out.rewards[j], out.next_obs[j]),
                (x, -x, x, x + 0.5)
            );
            assert_eq!(out.flags[j], (t % 7) as u8);
            assert_eq!(out.planned_with[j], t as u64);
        }
        // Transitions 3..=7 are the newest five; 0..=2 were overwritten.
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![3, 4, 5, 6, 7]);
        // An arrival larger than the window keeps its own last `cap`.
        w.extend(&numbered(100, 12));
        w.sample(400, &mut rng, &mut out);
        assert!(out.options.iter().all(|&t| (107..112).contains(&t)));
    }
}
