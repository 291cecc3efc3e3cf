//! The termination gradient of the continuous learners with options.

use super::{critic_input, ContinuousLearner, MultiWeights};
use crate::agent::multi::{termination_batch_step, TerminationInputs};
use crate::config::{TerminationQ, TerminationV};
use crate::trajectory::Batch;

impl ContinuousLearner {
    /// This step's termination update (every q steps; none without terminations) on the value
    /// batch or, with `termination_data = "recent"`, on a draw of the newest transitions
    /// (`arrivals`, taken into the window every step).
    pub(super) fn terminations(&mut self, b: &Batch, arrivals: Option<&Batch>) -> Option<f32> {
        self.termination.as_ref()?;
        let due = self
            .steps
            .is_multiple_of(self.cfg.algo.termination_every as u64);
        let multi = self.multi(self.cfg.algo.eta_termination);
        let Some(mut recent) = self.recent.take() else {
            if !due {
                return None;
            }
            let w = multi.then(|| self.moc_weights(b));
            return self.termination_step(b, w.as_ref());
        };
        // The newest transitions come as the last batch (none: nothing new arrived).
        if let Some(arrivals) = arrivals {
            recent.take_in(arrivals);
        }
        let mut loss = None;
        if let Some(b) = due.then(|| recent.draw(self.cfg.algo.batch_size)).flatten() {
            let w = multi.then(|| self.moc_weights(b));
            loss = self.termination_step(b, w.as_ref());
        }
        self.recent = Some(recent);
        loss
    }

    /// The termination gradient on `b`: Q_Ω(s′, o) from the M_α¹ head or from equation 1 (the
    /// deterministic policy's M_θ¹(s′, o, μ_o(s′))), V_Ω from the head's max or from equation
    /// 3 (Σ π_Ω·Q_Ω, π_Ω ε-greedy over M_α¹), on the sampled option or, with `multi`, on every
    /// option weighted by w(o)·ρ(o). Returns the loss (None: every row was terminal).
    pub(super) fn termination_step(
        &mut self,
        b: &Batch,
        multi: Option<&MultiWeights>,
    ) -> Option<f32> {
        let n = b.len();
        let s = self.shapes.clone();
        let k = s.k;
        let a = &self.cfg.algo;
        let (xi, eps) = (a.deliberation_cost, a.option_epsilon);
        let (qm, policy_v) = (a.termination_q, a.termination_v == TerminationV::Policy);
        let (Some(alpha), Some(tn)) = (self.alpha.as_mut(), self.termination.as_mut()) else {
            return None;
        };
        let head = alpha[0]
            .net
            .forward(&b.next_obs, n, &mut alpha[0].ws2)
            .to_vec();
        let q_exp = (qm == TerminationQ::Expected).then(|| {
            // Row j·K + o: [s′_j, tanh μ_o(s′_j)].
            let pre = self
                .policy
                .net
                .forward(&b.next_obs, n, &mut self.policy.ws2)
                .to_vec();
            let mut act = Vec::with_capacity(n * k * s.act);
            let mut obs = Vec::with_capacity(n * k * s.obs);
            for j in 0..n {
                for o in 0..k {
                    obs.extend_from_slice(b.next_obs_of(j));
                    let off = j * k * s.act + o * s.act;
                    act.extend(pre[off..off + s.act].iter().map(|z| z.tanh()));
                }
            }
            critic_input(&obs, &act, &s, &mut self.x);
            let th = &mut self.theta[0];
            let q = th.net.forward(&self.x, n * k, &mut th.ws2);
            (0..n * k).map(|r| q[r * k + r % k]).collect::<Vec<f32>>()
        });
        let inputs = TerminationInputs {
            batch: b,
            head: &head,
            expected: q_exp.as_deref(),
            weights: multi.map(|m| &m.weighted_ratios[..]),
            policy_v,
            epsilon: eps,
            xi,
        };
        termination_batch_step(tn, &inputs, k)
    }
}
