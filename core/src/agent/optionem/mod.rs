//! OptionEM for discrete actions (docs/algorithm.md, "Training"): twin M_θ^i (s → K·|A|, the
//! intra-option value Q_U) and M_α^i (s → K, the option value Q_Ω) regressed to the planned
//! returns R^i on the memory timescale; softmax intra-option policies π_φ by policy gradient
//! with advantage M_θ¹ − M_α¹ every p steps; sigmoid terminations β_η by the termination
//! gradient on A_Ω + ξ every q steps; soft target updates with τ and a re-plan every u steps.
//!
//! ## Where things live
//!
//! - this file: the learner ([`OptionEm`]);
//! - `bootstrap.rs`: the memory's bootstrap with the target nets ([`DiscreteBootstrap`]);
//! - `tests.rs`: its tests.

use super::multi::{
    egreedy_probs, option_weights, termination_batch_step, Previous, TerminationInputs,
};
use super::net::{
    expected_policy_gradient, expected_value, loss_weight, masked_max, policy_gradient, softmax_t,
    TrainNet,
};
use super::net::{restore_state, save_state};
use super::window::RecentTerminations;
use super::{
    net_names, AgentError, Checkpoint, DataNeed, Learner, LearnerState, ParamSet, UpdateReport,
};
use crate::config::{
    AlgoName, Config, PolicyGradient, TerminationData, TerminationQ, TerminationV, TrainOn,
};
use crate::env::FixedOptions;
use crate::nn::{sigmoid, MlpSpec};
use crate::trajectory::{all_options, Batch, OPTION_START, TERMINAL};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

mod bootstrap;

pub use bootstrap::DiscreteBootstrap;

/// Whether a transition with `flags` trains a net set to `on`.
pub(crate) fn trains(on: TrainOn, flags: u8) -> bool {
    match on {
        TrainOn::All => true,
        TrainOn::OptionStarts => flags & OPTION_START != 0,
        TrainOn::Continuing => flags & OPTION_START == 0,
    }
}

/// The OptionEM learner.
pub struct OptionEm {
    cfg: Config,
    k: usize,
    actions: usize,
    theta: [TrainNet; 2],
    alpha: [TrainNet; 2],
    policy: TrainNet,
    termination: TrainNet,
    fixed: Option<Arc<dyn FixedOptions>>,
    steps: u64,
    /// Pre-update M_θ¹(s, ω, a) and M_α¹(s, ω) of batch 0, for the policy advantage.
    q_sa: Vec<f32>,
    /// Pre-update M_θ¹(s, ω, ·) rows of batch 0 (n × |A|), for the expected gradient.
    q_row: Vec<f32>,
    v_s: Vec<f32>,
    probs: Vec<f32>,
    /// Multi-option scratch (η > 0), per batch: MOC weights and action likelihood ratios
    /// (n × K each), and the one-step targets of the options that did not run.
    multi: [MultiScratch; 2],
    /// Pre-update M_θ¹(s, ·, ·) (n × K·|A|) and M_α¹(s, ·) (n × K) of batch 0 (η > 0).
    q_all: Vec<f32>,
    v_all: Vec<f32>,
    /// The termination batches with `termination_data = "recent"`.
    recent: Option<RecentTerminations>,
}

/// Per-batch scratch of the multi-option update.
#[derive(Default)]
struct MultiScratch {
    /// w(o) of each transition, n × K.
    weights: Vec<f32>,
    /// ρ(o) = π(a|s, o) / π(a|s, ω), n × K.
    ratios: Vec<f32>,
    /// r + γ U′(o, s′) of this batch's twin, n × K.
    targets: Vec<f32>,
}

impl OptionEm {
    /// Fresh nets for `obs_dim` observations and `actions` discrete actions.
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        actions: usize,
        fixed: Option<Arc<dyn FixedOptions>>,
        seed: u64,
    ) -> Self {
        let a = &cfg.algo;
        let k = cfg.num_options();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ln = a.layer_norm;
        let q_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, actions, ln);
        let v_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, 1, ln);
        let clip = a.grad_clip;
        let theta = [
            TrainNet::new(
                net_names::THETA[0],
                q_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
            TrainNet::new(
                net_names::THETA[1],
                q_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
        ];
        let alpha = [
            TrainNet::new(
                net_names::ALPHA[0],
                v_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
            TrainNet::new(
                net_names::ALPHA[1],
                v_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
        ];
        let policy = TrainNet::new(
            net_names::POLICY,
            q_spec,
            (a.optimizer, a.lr_policy),
            clip,
            &mut rng,
        );
        let termination = TrainNet::termination(cfg, v_spec, &mut rng);
        Self {
            cfg: cfg.clone(),
            k,
            actions,
            theta,
            alpha,
            policy,
            termination,
            fixed,
            steps: 0,
            q_sa: Vec::new(),
            q_row: Vec::new(),
            v_s: Vec::new(),
            probs: vec![0.0; actions],
            multi: Default::default(),
            q_all: Vec::new(),
            v_all: Vec::new(),
            recent: (a.termination_data == TerminationData::Recent)
                .then(|| RecentTerminations::new(a.termination_window, seed)),
        }
    }

    /// Whether the multi-option update is on for any part.
    fn multi(&self) -> bool {
        let a = &self.cfg.algo;
        a.eta > 0.0 && (a.eta_policy || a.eta_values || a.eta_termination)
    }

    /// MOC's weights and likelihood ratios of every option on batch `b`, from the current
    /// online nets (π_Ω over M_α¹, β, π), into `self.multi[slot]`. The record says whether ω
    /// was picked at s (then P = π_Ω(·|s): the previous option is not recorded) or ran into s
    /// (then ω₋ = ω and P = β(s, ω)·π_Ω + (1−β(s, ω))·e_ω).
    fn moc_weights(&mut self, slot: usize, b: &Batch) {
        let n = b.len();
        let (k, na) = (self.k, self.actions);
        let a = &self.cfg.algo;
        let (eta, eps, temp) = (a.eta, a.option_epsilon, a.temperature);
        let d = b.obs_dim;
        let alpha = &mut self.alpha[0];
        let values = alpha.net.forward(&b.obs, n, &mut alpha.ws2).to_vec();
        let (betas, logits) = match &self.fixed {
            Some(_) => (Vec::new(), Vec::new()),
            None => {
                let t = &mut self.termination;
                let betas: Vec<f32> = t
                    .net
                    .forward(&b.obs, n, &mut t.ws2)
                    .iter()
                    .map(|&z| sigmoid(z))
                    .collect();
                let p = &mut self.policy;
                (betas, p.net.forward(&b.obs, n, &mut p.ws2).to_vec())
            }
        };
        let m = &mut self.multi[slot];
        m.weights.resize(n * k, 0.0);
        m.ratios.resize(n * k, 0.0);
        let mut pi = vec![0.0; k];
        let mut probs = vec![0.0; na];
        for j in 0..n {
            let obs = &b.obs[j * d..(j + 1) * d];
            let o = b.options[j] as usize;
            let act = b.actions[j] as usize;
            let mask = self.fixed.as_ref().map_or(all_options(k), |f| f.mask(obs));
            egreedy_probs(&values[j * k..(j + 1) * k], mask, eps, &mut pi);
            let prev = Previous::from_record(b.flags[j], o, || match &self.fixed {
                Some(f) => f.termination(o, obs),
                None => betas[j * k + o],
            });
            option_weights(eta, o, prev, &pi, &mut m.weights[j * k..(j + 1) * k]);
            let ratios = &mut m.ratios[j * k..(j + 1) * k];
            match &self.fixed {
                Some(f) => {
                    for (c, r) in ratios.iter_mut().enumerate() {
                        let on = c == o || (mask & (1 << c) != 0 && f.action(c, obs) == act);
                        *r = if on { 1.0 } else { 0.0 };
                    }
                }
                None => {
                    let row = &logits[j * k * na..(j + 1) * k * na];
                    softmax_t(&row[o * na..(o + 1) * na], temp, &mut probs);
                    let own = probs[act].max(1e-12);
                    for (c, r) in ratios.iter_mut().enumerate() {
                        softmax_t(&row[c * na..(c + 1) * na], temp, &mut probs);
                        *r = if c == o { 1.0 } else { probs[act] / own };
                    }
                }
            }
        }
    }

    /// The one-step intra-option targets r + γ·U′^i(o, s′) of every option on batch `b`
    /// (equations 2 and 3 on twin `i`'s target nets: U′ = (1−β′)·Σ_a π′ M_θ′ + β′·max M_α′),
    /// into `self.multi[i].targets`.
    fn one_step_targets(&mut self, i: usize, b: &Batch) {
        let n = b.len();
        let (k, na) = (self.k, self.actions);
        let gamma = self.cfg.algo.gamma;
        let temp = self.cfg.algo.temperature;
        let d = b.obs_dim;
        let th = &mut self.theta[i];
        let q = th.target.forward(&b.next_obs, n, &mut th.ws2).to_vec();
        let al = &mut self.alpha[i];
        let v = al.target.forward(&b.next_obs, n, &mut al.ws2).to_vec();
        let (betas, logits) = match &self.fixed {
            Some(_) => (Vec::new(), Vec::new()),
            None => {
                let t = &mut self.termination;
                let betas = t.target.forward(&b.next_obs, n, &mut t.ws2).to_vec();
                let p = &mut self.policy;
                (betas, p.target.forward(&b.next_obs, n, &mut p.ws2).to_vec())
            }
        };
        let y = &mut self.multi[i].targets;
        y.resize(n * k, 0.0);
        let mut probs = vec![0.0; na];
        for j in 0..n {
            let s2 = &b.next_obs[j * d..(j + 1) * d];
            let terminal = b.flags[j] & TERMINAL != 0;
            let best = masked_max(&v[j * k..(j + 1) * k], b.next_masks[j]);
            for o in 0..k {
                let row = &q[j * k * na + o * na..j * k * na + (o + 1) * na];
                let (cont, beta) = match &self.fixed {
                    Some(f) => (row[f.action(o, s2)], f.termination(o, s2)),
                    None => {
                        let off = j * k * na + o * na;
                        let c = expected_value(&logits[off..off + na], row, temp, &mut probs);
                        (c, sigmoid(betas[j * k + o]))
                    }
                };
                let u = (1.0 - beta) * cont + beta * best;
                y[j * k + o] = b.rewards[j] + if terminal { 0.0 } else { gamma * u };
            }
        }
    }

    /// Regresses twin `i`'s M_θ and M_α to R^i on `b`; returns the summed squared error and
    /// the count. With η on the values, every other option o also regresses, with MOC's weight
    /// (times ρ(o) for M_α), to its one-step target r + γ U′^i(o, s′); the sampled option's
    /// error is weighted by its own w(ω).
    fn value_step(&mut self, i: usize, b: &Batch) -> (f32, usize) {
        let n = b.len();
        let (k, na) = (self.k, self.actions);
        let a = &self.cfg.algo;
        let multi = self.multi() && a.eta_values;
        let keep_all = i == 0 && self.multi();
        let r = if i == 0 { &b.r1 } else { &b.r2 };
        let weight = |d: f32| loss_weight(a.asymmetric_loss, d);
        let (mut sse, mut count) = (0.0, 0);
        let ms = &self.multi[i];

        // M_θ^i(s, ω, a) → R^i.
        let tn = &mut self.theta[i];
        tn.reset_gout(n);
        let q = tn.net.forward(&b.obs, n, &mut tn.ws);
        if keep_all {
            self.q_all.clear();
            self.q_all.extend_from_slice(q);
        }
        let mut used = 0usize;
        for j in 0..n {
            let o = b.options[j] as usize;
            let act = b.actions[j] as usize;
            let idx = j * k * na + o * na + act;
            if i == 0 {
                self.q_sa[j] = q[idx];
                let row = j * k * na + o * na;
                self.q_row[j * na..(j + 1) * na].copy_from_slice(&q[row..row + na]);
            }
            if trains(a.theta_on, b.flags[j]) {
                let d = q[idx] - r[j];
                let w = weight(d);
                sse += d * d;
                count += 1;
                used += 1;
                tn.gout[idx] = 2.0 * w * d;
                if multi {
                    tn.gout[idx] *= ms.weights[j * k + o];
                    for c in (0..k).filter(|&c| c != o) {
                        let m = ms.weights[j * k + c];
                        if m > 0.0 {
                            let idx = j * k * na + c * na + act;
                            let d = q[idx] - ms.targets[j * k + c];
                            tn.gout[idx] = 2.0 * weight(d) * m * d;
                        }
                    }
                }
            }
        }
        tn.step_on_mean(used);

        // M_α^i(s, ω) → R^i.
        let tn = &mut self.alpha[i];
        tn.reset_gout(n);
        let v = tn.net.forward(&b.obs, n, &mut tn.ws);
        if keep_all {
            self.v_all.clear();
            self.v_all.extend_from_slice(v);
        }
        let mut used = 0usize;
        for j in 0..n {
            let o = b.options[j] as usize;
            let idx = j * k + o;
            if i == 0 {
                self.v_s[j] = v[idx];
            }
            if trains(a.alpha_on, b.flags[j]) {
                let d = v[idx] - r[j];
                let w = weight(d);
                sse += d * d;
                count += 1;
                used += 1;
                tn.gout[idx] = 2.0 * w * d;
                if multi {
                    tn.gout[idx] *= ms.weights[idx];
                    for c in (0..k).filter(|&c| c != o) {
                        let m = ms.weights[j * k + c] * ms.ratios[j * k + c];
                        if m > 0.0 {
                            let d = v[j * k + c] - ms.targets[j * k + c];
                            tn.gout[j * k + c] = 2.0 * weight(d) * m * d;
                        }
                    }
                }
            }
        }
        tn.step_on_mean(used);
        (sse, count)
    }

    /// Intra-option policy gradient with advantage M_θ¹(s,ω,a) − M_α¹(s,ω) and entropy bonus
    /// (`sampled`), or its expectation over every action under π (`expected`). With η on the
    /// policy, every option o takes the same gradient on its own head, weighted by w(o) (and
    /// ρ(o) for the sampled-action estimate).
    fn policy_step(&mut self, b: &Batch) -> f32 {
        let n = b.len();
        let (k, na) = (self.k, self.actions);
        let (t, ent) = (self.cfg.algo.temperature, self.cfg.algo.entropy);
        let expected = self.cfg.algo.policy_gradient == PolicyGradient::Expected;
        let multi = self.multi() && self.cfg.algo.eta_policy;
        let tn = &mut self.policy;
        tn.reset_gout(n);
        let logits = tn.net.forward(&b.obs, n, &mut tn.ws);
        let scale = 1.0 / n as f32;
        let mut loss = 0.0f64;
        for j in 0..n {
            let sampled = b.options[j] as usize;
            for o in 0..k {
                let m = if multi {
                    let w = self.multi[0].weights[j * k + o];
                    if expected {
                        w
                    } else {
                        w * self.multi[0].ratios[j * k + o]
                    }
                } else if o == sampled {
                    1.0
                } else {
                    0.0
                };
                if m <= 0.0 {
                    continue;
                }
                let off = j * k * na + o * na;
                let head_loss = if expected {
                    let q = if multi {
                        &self.q_all[off..off + na]
                    } else {
                        &self.q_row[j * na..(j + 1) * na]
                    };
                    expected_policy_gradient(
                        &logits[off..off + na],
                        t,
                        q,
                        ent,
                        &mut self.probs,
                        &mut tn.gout[off..off + na],
                    )
                } else {
                    let adv = if multi {
                        self.q_all[off + b.actions[j] as usize] - self.v_all[j * k + o]
                    } else {
                        self.q_sa[j] - self.v_s[j]
                    };
                    policy_gradient(
                        &logits[off..off + na],
                        t,
                        b.actions[j] as usize,
                        adv,
                        ent,
                        &mut self.probs,
                        &mut tn.gout[off..off + na],
                    )
                };
                if multi {
                    tn.gout[off..off + na].iter_mut().for_each(|g| *g *= m);
                }
                tn.gout[off..off + na].iter_mut().for_each(|g| *g *= scale);
                loss += f64::from(if multi { m * head_loss } else { head_loss });
            }
        }
        tn.backward_and_step();
        (loss / n as f64) as f32
    }

    /// The termination update of this step (`due`) on the value batch or, with
    /// `termination_data = "recent"`, on a draw of the newest transitions (`data[2]` are this
    /// step's arrivals, taken into the window every step). The multi-option weights of a
    /// recent draw come from the nets as they are after this step's value and policy updates.
    fn terminations(&mut self, data: &[Batch], due: bool) -> Option<f32> {
        let Some(mut recent) = self.recent.take() else {
            return due.then(|| self.termination_step(&data[0])).flatten();
        };
        // The newest transitions come as a third batch (none: nothing new arrived).
        if let Some(arrivals) = data.get(2) {
            recent.take_in(arrivals);
        }
        let mut loss = None;
        if let Some(b) = due.then(|| recent.draw(self.cfg.algo.batch_size)).flatten() {
            if self.multi() && self.cfg.algo.eta_termination {
                self.moc_weights(0, b);
            }
            loss = self.termination_step(b);
        }
        self.recent = Some(recent);
        loss
    }

    /// The termination gradient, descending β(s′, ω)·(A_Ω(s′, ω) + ξ): Q_Ω from the head or
    /// from equation 1 (Σ_a π(a|s′,o)·M_θ¹(s′,o,a)), V_Ω from the head's max or from equation
    /// 3 (Σ π_Ω·Q_Ω), on the sampled option or, with η on the terminations, on every option
    /// weighted by w(o)·ρ(o). Returns the loss (None: every row was terminal, no update).
    fn termination_step(&mut self, b: &Batch) -> Option<f32> {
        let multi = self.multi() && self.cfg.algo.eta_termination;
        let n = b.len();
        let (k, na) = (self.k, self.actions);
        let a = &self.cfg.algo;
        let (xi, eps, temp) = (a.deliberation_cost, a.option_epsilon, a.temperature);
        let al = &mut self.alpha[0];
        let head = al.net.forward(&b.next_obs, n, &mut al.ws2).to_vec();
        let q_exp = if a.termination_q == TerminationQ::Expected {
            let th = &mut self.theta[0];
            let q = th.net.forward(&b.next_obs, n, &mut th.ws2).to_vec();
            let p = &mut self.policy;
            let logits = p.net.forward(&b.next_obs, n, &mut p.ws2);
            let mut out = vec![0.0; n * k];
            for (j, o) in (0..n).flat_map(|j| (0..k).map(move |o| (j, o))) {
                let off = j * k * na + o * na;
                out[j * k + o] = expected_value(
                    &logits[off..off + na],
                    &q[off..off + na],
                    temp,
                    &mut self.probs,
                );
            }
            Some(out)
        } else {
            None
        };
        let policy_v = a.termination_v == TerminationV::Policy;
        let weights: Option<Vec<f32>> = multi.then(|| {
            let m = &self.multi[0];
            m.weights
                .iter()
                .zip(&m.ratios)
                .map(|(w, r)| w * r)
                .collect()
        });
        let inputs = TerminationInputs {
            batch: b,
            head: &head,
            expected: q_exp.as_deref(),
            weights: weights.as_deref(),
            policy_v,
            epsilon: eps,
            xi,
        };
        termination_batch_step(&mut self.termination, &inputs, k)
    }

    fn all_nets(&self) -> [&TrainNet; 6] {
        [
            &self.theta[0],
            &self.theta[1],
            &self.alpha[0],
            &self.alpha[1],
            &self.policy,
            &self.termination,
        ]
    }
}

impl Learner for OptionEm {
    fn need(&self) -> DataNeed {
        DataNeed::Sampled {
            batch: self.cfg.algo.batch_size,
            batches: 2,
            recent: self.recent.is_some() && self.fixed.is_none(),
        }
    }

    fn update(&mut self, data: &[Batch]) -> UpdateReport {
        assert!(data.len() >= 2, "OptionEM needs one batch per twin");
        self.steps += 1;
        let n0 = data[0].len();
        self.q_sa.resize(n0, 0.0);
        self.q_row.resize(n0 * self.actions, 0.0);
        self.v_s.resize(n0, 0.0);
        let (mut sse, mut count) = (0.0, 0);
        if self.multi() {
            // Weights and targets from the nets as they are before this step's updates.
            for (i, b) in data.iter().take(2).enumerate() {
                self.moc_weights(i, b);
                if self.cfg.algo.eta_values {
                    self.one_step_targets(i, b);
                }
            }
        }
        for (i, b) in data.iter().take(2).enumerate() {
            let (s, c) = self.value_step(i, b);
            sse += s;
            count += c;
        }
        let (p, q, u, tau) = {
            let a = &self.cfg.algo;
            (
                a.policy_every as u64,
                a.termination_every as u64,
                a.replan_every as u64,
                a.tau,
            )
        };
        let learn_options = self.fixed.is_none();
        let policy_loss =
            (learn_options && self.steps.is_multiple_of(p)).then(|| self.policy_step(&data[0]));
        let termination_loss = if learn_options {
            self.terminations(data, self.steps.is_multiple_of(q))
        } else {
            None
        };
        let replan = self.steps.is_multiple_of(u);
        if replan {
            for tn in self
                .theta
                .iter_mut()
                .chain(self.alpha.iter_mut())
                .chain([&mut self.policy, &mut self.termination])
            {
                tn.soft_update(tau);
            }
        }
        UpdateReport {
            replan,
            value_loss: if count > 0 { sse / count as f32 } else { 0.0 },
            policy_loss,
            termination_loss,
            transitions: data.iter().take(2).map(Batch::len).sum(),
        }
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn acting_params(&self) -> ParamSet {
        let mut value = self.alpha[0].online_params();
        value.name = net_names::OPTION_VALUE.into();
        ParamSet {
            version: self.steps,
            nets: vec![
                value,
                self.policy.online_params(),
                self.termination.online_params(),
            ],
        }
    }

    fn target_params(&self) -> Option<ParamSet> {
        Some(ParamSet {
            version: self.steps,
            nets: self.all_nets().iter().map(|t| t.target_params()).collect(),
        })
    }

    fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            algo: AlgoName::Optionem,
            steps: self.steps,
            online: ParamSet {
                version: self.steps,
                nets: self.all_nets().iter().map(|t| t.online_params()).collect(),
            },
            targets: self.target_params().unwrap_or_default(),
        }
    }

    fn state(&self) -> LearnerState {
        save_state(AlgoName::Optionem, self.steps, &self.all_nets(), None)
    }

    fn restore(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        let [t0, t1] = &mut self.theta;
        let [a0, a1] = &mut self.alpha;
        self.steps = restore_state(
            state,
            AlgoName::Optionem,
            &mut [t0, t1, a0, a1, &mut self.policy, &mut self.termination],
            None,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
