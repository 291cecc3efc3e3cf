//! OptionEM and GEM: the value nets regress toward the memory's planned returns. One step, top
//! to bottom:
//!
//! 1. twin i regresses M_θ^i (and M_α^i) toward R^i of its own batch, the returns the memory
//!    planned with the other twin's target estimates (the twin cross-estimates), each net on
//!    the transitions its `theta_on` / `alpha_on` selects;
//! 2. every p steps the intra-option policy ascends M_θ¹ (with MOC's weights where η applies);
//! 3. every q steps the terminations follow the termination gradient (OptionEM; GEM has none);
//! 4. every u steps every target net moves by τ and the memory re-plans with the new targets.

use super::values::mean_loss;
use super::ContinuousLearner;
use crate::agent::UpdateReport;
use crate::trajectory::Batch;

impl ContinuousLearner {
    /// One step on the twins' batches `data[0]`, `data[1]` (and, with
    /// `termination_data = "recent"`, the newest transitions as `data[2]`).
    pub(super) fn planned_update(&mut self, data: &[Batch]) -> UpdateReport {
        assert!(data.len() >= 2, "expected 2 batches");
        let (b0, b1) = (&data[0], &data[1]);
        self.steps += 1;
        self.y[0].clone_from(&b0.r1);
        self.y[1].clone_from(&b1.r2);
        let on = (self.cfg.algo.theta_on, self.cfg.algo.alpha_on);
        let (sse, count) = self.regress_twins([b0, b1], on);
        let policy_loss = self
            .steps
            .is_multiple_of(self.cfg.algo.policy_every as u64)
            .then(|| self.policy_step(b0));
        let termination_loss = self.terminations(b0, data.get(2));
        let moved = self.move_targets();
        UpdateReport {
            replan: moved,
            value_loss: mean_loss(sse, count),
            policy_loss,
            termination_loss,
            transitions: b0.len() + b1.len(),
        }
    }
}
