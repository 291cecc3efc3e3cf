//! TD3 (Fujimoto et al., 2018) on the continuous nets, K = 1: no options, no terminations, no
//! memory planning. One step, top to bottom:
//!
//! 1. one target for both twins, `y = r + γ·min_i M_θ′^i(s′, ã)` (0 past a terminal), ã the
//!    target policy's action with clipped smoothing noise;
//! 2. both twins regress toward y on the same batch;
//! 3. every p steps the policy ascends M_θ¹(s, π_φ(s)) (the delayed policy update);
//! 4. every u steps every target net moves by τ (TD3's defaults have u = p).

use super::values::mean_loss;
use super::{parallel, ContinuousLearner};
use crate::agent::UpdateReport;
use crate::config::TrainOn;
use crate::trajectory::Batch;

impl ContinuousLearner {
    /// One TD3 step on batch `b`.
    pub(super) fn td3_update(&mut self, b: &Batch) -> UpdateReport {
        self.steps += 1;
        self.td3_targets(b);
        let [y0, y1] = &mut self.y;
        y1.clone_from(y0);
        let (sse, count) = self.regress_twins([b, b], (TrainOn::All, TrainOn::All));
        let policy_loss = self
            .steps
            .is_multiple_of(self.cfg.algo.policy_every as u64)
            .then(|| self.policy_step_on(b, None));
        self.move_targets();
        UpdateReport {
            replan: false,
            value_loss: mean_loss(sse, count),
            policy_loss,
            termination_loss: None,
            transitions: b.len(),
        }
    }

    /// TD3's target into `self.y[0]`: r + γ·min(M_θ′¹, M_θ′²)(s′, ã).
    pub(super) fn td3_targets(&mut self, b: &Batch) {
        let n = b.len();
        let k = self.shapes.k;
        self.smoothed_target_input(b);
        let x = &self.x;
        let [t0, t1] = &mut self.theta;
        let (q0, q1) = if parallel() {
            // Both target critics at once, on two threads.
            std::thread::scope(|scope| {
                let other = scope.spawn(|| t1.target.forward(x, n, &mut t1.ws2).to_vec());
                let mine = t0.target.forward(x, n, &mut t0.ws2).to_vec();
                (mine, other.join().expect("target critic"))
            })
        } else {
            (
                t0.target.forward(x, n, &mut t0.ws2).to_vec(),
                t1.target.forward(x, n, &mut t1.ws2).to_vec(),
            )
        };
        let min: Vec<f32> = (0..n)
            .map(|j| {
                let idx = j * k + b.options[j] as usize;
                q0[idx].min(q1[idx])
            })
            .collect();
        self.one_step_y(0, b, &min, &min);
    }
}
