//! The value nets' regressions: each algorithm's targets (the memory's planned returns for
//! OptionEM and GEM, TD3's clipped twin minimum, option-critic's one-step targets per twin)
//! and the twin regressions toward them.

use super::{critic_input, head_actions, parallel, ActionBox, ContinuousLearner, Shapes, Targets};
use crate::agent::net::{loss_weight, masked_max, TrainNet};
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
    /// The regression targets of both twins into `self.y`: the planned returns, TD3's shared
    /// twin-minimum target, or each twin's one-step target.
    pub(super) fn targets_for(&mut self, b0: &Batch, b1: &Batch) {
        match self.targets {
            Targets::Planned => {
                self.y[0].clear();
                self.y[0].extend_from_slice(&b0.r1);
                self.y[1].clear();
                self.y[1].extend_from_slice(&b1.r2);
            }
            // TD3's twins share one target on one batch.
            Targets::Td3 => {
                self.one_step_targets(0, b0);
                let [y0, y1] = &mut self.y;
                y1.clone_from(y0);
            }
            Targets::OneStep => {
                self.one_step_targets(0, b0);
                self.one_step_targets(1, b1);
            }
        }
    }

    /// One-step targets of twin `i` (TD3: the twin minimum) into `self.y[i]`.
    pub(super) fn one_step_targets(&mut self, i: usize, b: &Batch) {
        let n = b.len();
        let s = self.shapes.clone();
        let gamma = self.cfg.algo.gamma;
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
        let mut cont = vec![0.0; n];
        // TD3 takes the minimum over both twins; option-critic's twin i its own.
        let twins: &[usize] = if self.targets == Targets::Td3 {
            &[0, 1]
        } else {
            std::slice::from_ref(&i)
        };
        if twins.len() == 2 && parallel() {
            // Both target critics at once, on two threads.
            let [t0, t1] = &mut self.theta;
            let x = &self.x;
            let (q0, q1) = std::thread::scope(|scope| {
                let other = scope.spawn(|| t1.target.forward(x, n, &mut t1.ws2).to_vec());
                let mine = t0.target.forward(x, n, &mut t0.ws2).to_vec();
                (mine, other.join().expect("target critic"))
            });
            for j in 0..n {
                let idx = j * s.k + b.options[j] as usize;
                cont[j] = q0[idx].min(q1[idx]);
            }
        } else {
            for (t, &twin) in twins.iter().enumerate() {
                let tn = &mut self.theta[twin];
                let q = tn.target.forward(&self.x, n, &mut tn.ws2);
                for j in 0..n {
                    let v = q[j * s.k + b.options[j] as usize];
                    cont[j] = if t == 0 { v } else { cont[j].min(v) };
                }
            }
        }
        let mut switch = cont.clone();
        if let (Targets::OneStep, Some(alpha)) = (self.targets, self.alpha.as_mut()) {
            let tn = &mut alpha[i];
            let v = tn.target.forward(&b.next_obs, n, &mut tn.ws2);
            for j in 0..n {
                switch[j] = masked_max(&v[j * s.k..(j + 1) * s.k], b.next_masks[j]);
            }
        }
        let y = &mut self.y[i];
        y.clear();
        y.extend((0..n).map(|j| {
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

    /// Both twins' value regressions, on two threads where the machine has two cores: the
    /// twins are independent (their own nets, batches and targets).
    pub(super) fn value_steps(&mut self, data: &[Batch]) -> (f32, usize) {
        let two = [&data[0], &data[data.len() - 1]];
        self.targets_for(two[0], two[1]);
        let a = &self.cfg.algo;
        let planned = self.targets == Targets::Planned;
        let reg = Regression {
            shapes: &self.shapes,
            bounds: &self.bounds,
            theta_on: if planned { a.theta_on } else { TrainOn::All },
            alpha_on: if planned { a.alpha_on } else { TrainOn::All },
            asymmetric: a.asymmetric_loss,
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
                let other = scope.spawn(move || reg.run(t1, a1, two[1], y1, s1));
                let mine = reg.run(t0, a0, two[0], y0, s0);
                (mine, other.join().expect("value step thread"))
            })
        } else {
            (
                reg.run(t0, a0, two[0], y0, s0),
                reg.run(t1, a1, two[1], y1, s1),
            )
        };
        (r0.0 + r1.0, r0.1 + r1.1)
    }
}
