//! The sample-to-insert ratio limiter (as Reverb's `SampleToInsertRatio` with `MinSize`): a
//! learner may not sample before the memory holds `min_size` transitions, and afterwards
//! learner steps and inserted transitions keep a fixed ratio within `slack`, so a fast learner
//! cannot overfit a near-empty memory and fast actors cannot run unboundedly ahead.

/// Counts inserts and samples and says which may proceed.
#[derive(Clone, Debug)]
pub struct RateLimiter {
    /// Learner steps allowed per inserted transition.
    ratio: f64,
    /// Transitions that must be stored before the first sample.
    min_size: usize,
    /// How many transitions inserts may run ahead of what the samples have covered.
    slack: f64,
    inserted: u64,
    /// Transitions the samples so far account for (each sample covers 1 / ratio).
    covered: f64,
    /// Transitions an on-policy learner has taken in order (`Recent`). Counted apart from
    /// `covered`: what Recent takes lets actors go on, and never makes Sample wait.
    consumed: f64,
}

impl RateLimiter {
    /// A limiter with `ratio` learner steps per inserted transition (> 0).
    pub fn new(ratio: f64, min_size: usize, slack: usize) -> Self {
        Self {
            ratio: ratio.max(1e-9),
            min_size,
            slack: slack.max(1) as f64,
            inserted: 0,
            covered: 0.0,
            consumed: 0.0,
        }
    }

    /// A limiter that never blocks (benchmarks, queries).
    pub fn unlimited() -> Self {
        Self {
            ratio: 1.0,
            min_size: 0,
            slack: f64::INFINITY,
            inserted: 0,
            covered: 0.0,
            consumed: 0.0,
        }
    }

    fn started(&self, size: usize) -> bool {
        size >= self.min_size
    }

    /// May actors insert now, with the memory holding `size` transitions?
    pub fn can_insert(&self, size: usize) -> bool {
        !self.started(size) || (self.inserted as f64 - self.covered.max(self.consumed)) < self.slack
    }

    /// May the learner take one sampled step now?
    pub fn can_sample(&self, size: usize) -> bool {
        self.started(size)
            && size > 0
            && self.covered + 1.0 / self.ratio <= self.inserted as f64 + 1e-9
    }

    /// May an on-policy learner take the `fresh` transitions not yet consumed?
    pub fn can_take_recent(&self, fresh: u64) -> bool {
        fresh > 0
    }

    /// Records `n` inserted transitions; `size_before` is what the memory held before them.
    /// Inserts made while the memory was still below `min_size` owe no samples: GEM and TD3
    /// start one update per step at `learning_starts`, not a burst that catches up.
    pub fn inserted(&mut self, n: usize, size_before: usize) {
        self.inserted += n as u64;
        if !self.started(size_before) {
            // Only the part of the insert that fills the memory up to `min_size`.
            self.covered += n.min(self.min_size - size_before) as f64;
        }
    }

    /// Records `n` transitions a recovered memory already holds: they owe no samples.
    pub fn restored(&mut self, n: usize) {
        self.inserted += n as u64;
        self.covered += n as f64;
        self.consumed += n as f64;
    }

    /// Records one sampled learner step.
    pub fn sampled(&mut self) {
        self.covered += 1.0 / self.ratio;
    }

    /// Records `n` transitions consumed in order by an on-policy learner: actors may run
    /// `slack` ahead of them. A sampling learner's budget is its own: a Recent drain leaves
    /// Sample as it was.
    pub fn consumed(&mut self, n: usize) {
        self.consumed = (self.consumed + n as f64).min(self.inserted as f64);
    }

    /// Transitions inserted so far.
    pub fn inserts(&self) -> u64 {
        self.inserted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_sample_below_min_size() {
        let mut l = RateLimiter::new(1.0, 10, 4);
        for _ in 0..9 {
            assert!(l.can_insert(0));
            l.inserted(1, 0);
        }
        assert!(!l.can_sample(9));
        l.inserted(1, 9);
        assert!(!l.can_sample(10), "warm-up inserts owe no samples");
        l.inserted(1, 10);
        assert!(l.can_sample(11));
    }

    #[test]
    fn ratio_holds_within_slack() {
        let mut l = RateLimiter::new(1.0, 1, 3);
        let mut size = 0;
        let (mut ins, mut smp) = (0u64, 0u64);
        // A greedy actor and a greedy learner, alternating tries.
        for _ in 0..1000 {
            if l.can_insert(size) {
                l.inserted(1, size);
                size += 1;
                ins += 1;
            }
            if l.can_sample(size) {
                l.sampled();
                smp += 1;
            }
            assert!(smp <= ins);
            assert!(ins - smp <= 3 + 1, "inserts {ins} samples {smp}");
        }
        assert!(smp > 400);
    }

    #[test]
    fn a_chunk_across_min_size_owes_samples_for_its_tail() {
        let mut l = RateLimiter::new(1.0, 10, 100);
        l.inserted(25, 0);
        assert!(l.can_sample(25));
        for _ in 0..15 {
            assert!(l.can_sample(25));
            l.sampled();
        }
        assert!(!l.can_sample(25));
    }

    #[test]
    fn recent_lets_actors_go_on_and_leaves_sampling_alone() {
        let mut l = RateLimiter::new(1.0, 1, 5);
        for i in 0..10 {
            l.inserted(1, i);
        }
        assert!(!l.can_insert(10), "slack reached with nothing consumed");
        l.consumed(10);
        assert!(l.can_insert(10), "an on-policy learner took them");
        // Nine sampled steps are still owed (the first insert was the warm-up).
        for _ in 0..9 {
            assert!(l.can_sample(10));
            l.sampled();
        }
        assert!(!l.can_sample(10));
    }

    #[test]
    fn learner_blocks_without_inserts() {
        let mut l = RateLimiter::new(2.0, 1, 8);
        l.inserted(1, 0);
        l.inserted(1, 1);
        assert!(l.can_sample(2));
        l.sampled();
        assert!(l.can_sample(2));
        l.sampled();
        assert!(!l.can_sample(2), "two steps per insert at ratio 2");
    }
}
