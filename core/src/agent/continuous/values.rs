//! The pieces of the value step that every continuous algorithm shares: the twin regressions
//! toward targets in `y`, the target policy's smoothed action at s′ as the target critics'
//! input, and the one-step Bellman target. Each algorithm's own targets are in its module
//! (`planned.rs`, `td3.rs`, `option_critic.rs`).

use super::{critic_input, head_actions, parallel, ActionBox, ContinuousLearner, Shapes};
use crate::agent::net::{loss_weight, TrainNet};
use crate::agent::optionem::trains;
use crate::config::TrainOn;
use crate::trajectory::{Batch, SWITCHED, TERMINAL};

/// Scratch of one twin's value step.
#[derive(Default)]
pub(super) struct TwinScratch {
    unit: Vec<f32>,
    x: Vec<f32>,
}

/// What a value step needs besides its nets.
struct Regression<'a> {
    shapes: &'a Shapes,
    bounds: &'a ActionBox,
    theta_on: TrainOn,
    alpha_on: TrainOn,
    asymmetric: bool,
}

impl Regression<'_> {
    /// Regresses one twin's M_θ (and M_α) toward `y` on `b`; returns the summed squared error
    /// and the count.
    fn run(
        &self,
        theta: &mut TrainNet,
        alpha: Option<&mut TrainNet>,
        b: &Batch,
        y: &[f32],
        sc: &mut TwinScratch,
    ) -> (f32, usize) {
        let n = b.len();
        let s = self.shapes;
        sc.unit.resize(n * s.act, 0.0);
        for j in 0..n {
            self.bounds
                .to_unit(b.action_of(j), &mut sc.unit[j * s.act..(j + 1) * s.act]);
        }
        critic_input(&b.obs, &sc.unit, s, &mut sc.x);
        let mut total = (0.0, 0);
        let q = theta.net.forward(&sc.x, n, &mut theta.ws).to_vec();
        total = self.fit(theta, &q, b, y, self.theta_on, total);
        if let Some(alpha) = alpha {
            let v = alpha.net.forward(&b.obs, n, &mut alpha.ws).to_vec();
            total = self.fit(alpha, &v, b, y, self.alpha_on, total);
        }
        total
    }

    /// The squared-error gradient of the selected heads of `out` (the last forward of `tn`),
    /// then one optimizer step.
    fn fit(
        &self,
        tn: &mut TrainNet,
        out: &[f32],
        b: &Batch,
        y: &[f32],
        on: TrainOn,
        (mut sse, mut count): (f32, usize),
    ) -> (f32, usize) {
        let n = b.len();
        let k = self.shapes.k;
        tn.reset_gout(n);
        let mut used = 0;
        for j in 0..n {
            if !trains(on, b.flags[j]) {
                continue;
            }
            let idx = j * k + b.options[j] as usize;
            let d = out[idx] - y[j];
            let w = loss_weight(self.asymmetric, d);
            sse += d * d;
            count += 1;
            used += 1;
            tn.gout[idx] = 2.0 * w * d;
        }
        tn.step_on_mean(used);
        (sse, count)
    }
}

impl ContinuousLearner {
    /// Both twins' regressions of M_θ^i (and M_α^i) toward `self.y[i]` on `batches[i]`, each
    /// net on the transitions its `TrainOn` selects; on two threads where the machine has two
    /// cores (the twins are independent: their own nets, batches and targets). Returns the
    /// summed squared error and the count.
    pub(super) fn regress_twins(
        &mut self,
        batches: [&Batch; 2],
        (theta_on, alpha_on): (TrainOn, TrainOn),
    ) -> (f32, usize) {
        let reg = Regression {
            shapes: &self.shapes,
            bounds: &self.bounds,
            theta_on,
            alpha_on,
            asymmetric: self.cfg.algo.asymmetric_loss,
        };
        let [t0, t1] = &mut self.theta;
        let (a0, a1) = match self.alpha.as_mut() {
            Some([a0, a1]) => (Some(a0), Some(a1)),
            None => (None, None),
        };
        let [s0, s1] = &mut self.twin_scratch;
        let [y0, y1] = &self.y;
        let (r0, r1) = if parallel() {
            std::thread::scope(|scope| {
                let reg = &reg;
                let other = scope.spawn(move || reg.run(t1, a1, batches[1], y1, s1));
                let mine = reg.run(t0, a0, batches[0], y0, s0);
                (mine, other.join().expect("value step thread"))
            })
        } else {
            (
                reg.run(t0, a0, batches[0], y0, s0),
                reg.run(t1, a1, batches[1], y1, s1),
            )
        };
        (r0.0 + r1.0, r0.1 + r1.1)
    }

    /// The target critics' input at s′ into `self.x`: `[s′, ã]` with ã = tanh(π_φ′(s′, ω)) plus
    /// clipped Gaussian smoothing noise, clipped to `[−1, 1]` (TD3's target policy smoothing).
    pub(super) fn smoothed_target_input(&mut self, b: &Batch) {
        let n = b.len();
        let s = self.shapes.clone();
        let (sigma, clip) = (self.cfg.algo.target_noise, self.cfg.algo.target_noise_clip);
        let pre = self
            .policy
            .target
            .forward(&b.next_obs, n, &mut self.policy.ws2);
        let mut act = Vec::new();
        head_actions(
            pre,
            &b.options,
            &s,
            Some((sigma, clip, &mut self.rng)),
            &mut act,
        );
        critic_input(&b.next_obs, &act, &s, &mut self.x);
    }

    /// `self.y[i] = r + γ·boot` per row: boot is 0 past a terminal, `switch` where the option
    /// ended at s′ (SWITCHED), `cont` where it goes on.
    pub(super) fn one_step_y(&mut self, i: usize, b: &Batch, cont: &[f32], switch: &[f32]) {
        let gamma = self.cfg.algo.gamma;
        let y = &mut self.y[i];
        y.clear();
        y.extend((0..b.len()).map(|j| {
            let f = b.flags[j];
            let boot = if f & TERMINAL != 0 {
                0.0
            } else if f & SWITCHED != 0 {
                switch[j]
            } else {
                cont[j]
            };
            b.rewards[j] + gamma * boot
        }));
    }
}

/// The mean squared error of a value step (0 when no row trained).
pub(super) fn mean_loss(sse: f32, count: usize) -> f32 {
    if count > 0 {
        sse / count as f32
    } else {
        0.0
    }
}
