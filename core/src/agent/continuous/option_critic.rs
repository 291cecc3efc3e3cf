//! Continuous option-critic and its flexible variant (MOC): intra-option Q-learning on the
//! twins from replay. One step, top to bottom:
//!
//! 1. twin i regresses M_θ^i and M_α^i toward `r + γ·U^i(s′, ω)` on its own batch, with the
//!    termination that was recorded: `M_θ′^i(s′, ω, ã)` if ω went on, `max_ω′ M_α′^i(s′, ω′)`
//!    if it ended (0 past a terminal), ã the target action with clipped smoothing noise;
//! 2. every p steps the intra-option policy ascends M_θ¹ (MOC: every option weighted by w(o));
//! 3. every q steps the terminations follow the termination gradient (MOC: weighted by
//!    w(o)·ρ(o));
//! 4. every u steps every target net moves by τ.

use super::values::mean_loss;
use super::ContinuousLearner;
use crate::agent::net::masked_max;
use crate::agent::UpdateReport;
use crate::config::TrainOn;
use crate::trajectory::Batch;

impl ContinuousLearner {
    /// One step on the twins' batches `data[0]`, `data[1]` (and, with
    /// `termination_data = "recent"`, the newest transitions as `data[2]`).
    pub(super) fn option_critic_update(&mut self, data: &[Batch]) -> UpdateReport {
        assert!(data.len() >= 2, "expected 2 batches");
        let (b0, b1) = (&data[0], &data[1]);
        self.steps += 1;
        self.option_critic_targets(0, b0);
        self.option_critic_targets(1, b1);
        let (sse, count) = self.regress_twins([b0, b1], (TrainOn::All, TrainOn::All));
        let policy_loss = self
            .steps
            .is_multiple_of(self.cfg.algo.policy_every as u64)
            .then(|| self.policy_step(b0));
        let termination_loss = self.terminations(b0, data.get(2));
        self.move_targets();
        UpdateReport {
            replan: false,
            value_loss: mean_loss(sse, count),
            policy_loss,
            termination_loss,
            transitions: b0.len() + b1.len(),
        }
    }

    /// Twin `i`'s one-step targets on `b` into `self.y[i]`, from its own target nets.
    pub(super) fn option_critic_targets(&mut self, i: usize, b: &Batch) {
        let n = b.len();
        let k = self.shapes.k;
        self.smoothed_target_input(b);
        let tn = &mut self.theta[i];
        let q = tn.target.forward(&self.x, n, &mut tn.ws2);
        let cont: Vec<f32> = (0..n).map(|j| q[j * k + b.options[j] as usize]).collect();
        let alpha = self
            .alpha
            .as_mut()
            .expect("option-critic has option values");
        let tn = &mut alpha[i];
        let v = tn.target.forward(&b.next_obs, n, &mut tn.ws2);
        let switch: Vec<f32> = (0..n)
            .map(|j| masked_max(&v[j * k..(j + 1) * k], b.next_masks[j]))
            .collect();
        self.one_step_y(i, b, &cont, &switch);
    }
}
