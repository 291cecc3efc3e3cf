//! The deterministic policy gradient (DDPG / TD3) of the intra-option heads, with MOC's
//! weights where η applies to the policy.

use super::{critic_input, head_actions, parallel, ContinuousLearner, Shapes};
use crate::agent::net::TrainNet;
use crate::nn::{Mlp, Workspace};
use crate::trajectory::Batch;

/// Rows of a batch for one half of the policy step.
struct PolicyHalf<'a> {
    obs: &'a [f32],
    options: &'a [u32],
    /// Each row's weight (the multi-option update); None: 1.
    weights: Option<&'a [f32]>,
    /// 1 / (the whole batch's size): the loss is the mean over the whole batch.
    scale: f32,
}

/// The deterministic policy gradient of `rows`, ADDED into `grads.0` (the policy's); `grads.1`
/// is M_θ¹'s scratch (the critic does not move: only its input gradient is computed).
fn policy_half(
    policy: &Mlp,
    theta1: &Mlp,
    (ws_pi, ws_q): (&mut Workspace, &mut Workspace),
    (pi_grad, q_grad): (&mut [f32], &mut [f32]),
    rows: PolicyHalf<'_>,
    s: &Shapes,
) -> f32 {
    let m = rows.options.len();
    if m == 0 {
        return 0.0;
    }
    let pre = policy.forward(rows.obs, m, ws_pi);
    let mut act = Vec::new();
    head_actions(pre, rows.options, s, None, &mut act);
    let mut x = Vec::new();
    critic_input(rows.obs, &act, s, &mut x);
    let q = theta1.forward(&x, m, ws_q);
    let mut gq = vec![0.0; m * s.k];
    let mut loss = 0.0f32;
    for j in 0..m {
        let w = rows.weights.map_or(1.0, |w| w[j]);
        let at = j * s.k + rows.options[j] as usize;
        gq[at] = -rows.scale * w;
        loss += gq[at] * q[at];
    }
    let mut gin = vec![0.0; m * (s.obs + s.act)];
    theta1.backward_input(ws_q, &gq, q_grad, &mut gin);
    let mut gpi = vec![0.0; m * s.k * s.act];
    for j in 0..m {
        let off = j * s.k * s.act + rows.options[j] as usize * s.act;
        for d in 0..s.act {
            let a = act[j * s.act + d];
            let da = gin[j * (s.obs + s.act) + s.obs + d];
            gpi[off + d] = da * (1.0 - a * a);
        }
    }
    policy.backward(ws_pi, &gpi, pi_grad, None);
    loss
}

impl ContinuousLearner {
    /// Deterministic policy gradient: ascend M_θ¹(s, ω, π_φ(s, ω)) through M_θ¹'s input
    /// gradient; M_θ¹ itself is not changed.
    /// Returns the loss, −mean_s Σ_o w(o)·M_θ¹(s, o, μ_o(s)).
    pub(super) fn policy_step(&mut self, b: &Batch) -> f32 {
        if !self.multi(self.cfg.algo.eta_policy) {
            return self.policy_step_on(b, None);
        }
        // Every option with a weight at s gets its own row: ascend Σ_o w(o)·M_θ¹(s, o, μ_o(s)).
        let m = self.moc_weights(b);
        let k = self.shapes.k;
        let mut rows = Batch {
            obs_dim: b.obs_dim,
            action_dim: b.action_dim,
            ..Batch::default()
        };
        let mut weights = Vec::new();
        for j in 0..b.len() {
            for o in 0..k {
                let w = m.weights[j * k + o];
                if w > 0.0 {
                    rows.obs.extend_from_slice(b.obs_of(j));
                    rows.options.push(o as u32);
                    weights.push(w);
                }
            }
        }
        rows.rewards.resize(rows.options.len(), 0.0);
        self.policy_step_on(&rows, Some((&weights, b.len())))
    }

    /// The policy step on the rows of `b`, each weighted (with the original batch's size,
    /// whose mean the loss is) or not.
    pub(super) fn policy_step_on(&mut self, b: &Batch, weighted: Option<(&[f32], usize)>) -> f32 {
        let n = b.len();
        let whole = weighted.map_or(n, |(_, size)| size);
        let weights = weighted.map(|(w, _)| w);
        let s = self.shapes.clone();
        let TrainNet {
            net: pi_net,
            ws: pi_ws,
            ws2: pi_ws2,
            grad: pi_grad,
            grad2: pi_grad2,
            ..
        } = &mut self.policy;
        let TrainNet {
            net: q_net,
            ws: q_ws,
            ws2: q_ws2,
            grad: q_grad,
            grad2: q_grad2,
            ..
        } = &mut self.theta[0];
        pi_grad.fill(0.0);
        // Two halves of the batch on two threads (their gradients add), one where the batch or
        // the machine is small.
        let h = if n >= 32 && parallel() { n / 2 } else { n };
        let half = |lo: usize, hi: usize| PolicyHalf {
            obs: &b.obs[lo * s.obs..hi * s.obs],
            options: &b.options[lo..hi],
            weights: weights.map(|w| &w[lo..hi]),
            scale: 1.0 / whole as f32,
        };
        let loss = if h == n {
            policy_half(
                pi_net,
                q_net,
                (pi_ws, q_ws2),
                (pi_grad, q_grad),
                half(0, n),
                &s,
            )
        } else {
            pi_grad2.fill(0.0);
            let (pi_net, q_net, s) = (&*pi_net, &*q_net, &s);
            let (pg2, qg2) = (&mut *pi_grad2, &mut *q_grad2);
            let loss = std::thread::scope(|scope| {
                let other = scope.spawn(move || {
                    policy_half(pi_net, q_net, (pi_ws2, q_ws), (pg2, qg2), half(h, n), s)
                });
                let mine = policy_half(
                    pi_net,
                    q_net,
                    (pi_ws, q_ws2),
                    (pi_grad, q_grad),
                    half(0, h),
                    s,
                );
                mine + other.join().expect("policy half")
            });
            for (g, g2) in pi_grad.iter_mut().zip(pi_grad2.iter()) {
                *g += g2;
            }
            loss
        };
        self.policy.apply_grad();
        loss
    }
}
