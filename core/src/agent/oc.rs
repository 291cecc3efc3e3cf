//! Option-critic (Bacon, Harb and Precup 2017) on the same nets: online, one transition at a
//! time in the order they happened. The critic learns Q_Ω(s, ω) and Q_U(s, ω, a) by
//! intra-option Q-learning toward r + γ U(ω, s′), U = (1−β(s′))·Q_Ω(s′, ω) + β(s′)·max Q_Ω(s′, ·);
//! the intra-option policies follow ∇ log π(a|s, ω)·(Q_U(s, ω, a) − Q_Ω(s, ω)); the
//! terminations descend β(s′, ω)·(Q_Ω(s′, ω) − max Q_Ω(s′, ·) + ξ).
//!
//! With `algo.eta` > 0 this is MOC, Klissarov and Precup's multi-updates option-critic
//! (`algo = "moc"`): the updates named by `eta_policy`, `eta_values` and `eta_termination` reach
//! every option o with MOC's weight w(o) (see [`super::multi`]), the previous option taken
//! from the transition before (the learner sees transitions in order; a transition that does
//! not continue the one before is treated as a fresh pick).

use super::multi::{
    egreedy_probs, option_weights, termination_advantages, termination_step_at, Previous,
};
use super::net::{
    expected_value, masked_max, policy_gradient, restore_state, save_state, softmax_t, TrainNet,
};
use super::{
    net_names, online_pass, AgentError, Checkpoint, DataNeed, Learner, LearnerState, LossMean,
    ParamSet, UpdateReport,
};
use crate::config::{Config, TerminationQ, TerminationV};
use crate::env::FixedOptions;
use crate::nn::{sigmoid, MlpSpec};
use crate::trajectory::{all_options, Batch, OPTION_START, SWITCHED, TERMINAL, TRUNCATED};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// The option-critic learner.
pub struct OptionCritic {
    cfg: Config,
    actions: usize,
    q_u: TrainNet,
    q_omega: TrainNet,
    policy: TrainNet,
    termination: TrainNet,
    fixed: Option<Arc<dyn FixedOptions>>,
    steps: u64,
    probs: Vec<f32>,
    /// The transition before, to recognise the next one as its continuation: s′, ω, flags, ω′.
    last: Option<(Vec<f32>, u32, u8, u32)>,
    /// The settings each update reads, copied once (not per transition).
    knobs: Knobs,
    /// The policy and termination losses of the current update.
    losses: [LossMean; 2],
}

/// The scalar settings of an update.
#[derive(Clone, Copy, Debug)]
struct Knobs {
    gamma: f32,
    temperature: f32,
    entropy: f32,
    deliberation_cost: f32,
    termination_q: TerminationQ,
    termination_v: TerminationV,
    eta_policy: bool,
    eta_values: bool,
    eta_termination: bool,
}

impl Knobs {
    fn new(a: &crate::config::AlgoConfig) -> Self {
        Self {
            gamma: a.gamma,
            temperature: a.temperature,
            entropy: a.entropy,
            deliberation_cost: a.deliberation_cost,
            termination_q: a.termination_q,
            termination_v: a.termination_v,
            eta_policy: a.eta_policy,
            eta_values: a.eta_values,
            eta_termination: a.eta_termination,
        }
    }
}

impl OptionCritic {
    /// Fresh nets.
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
        let q_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, actions, a.layer_norm);
        let v_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, 1, a.layer_norm);
        let clip = a.grad_clip;
        Self {
            cfg: cfg.clone(),
            actions,
            q_u: TrainNet::new(
                net_names::Q_U,
                q_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
            q_omega: TrainNet::new(
                net_names::Q_OMEGA,
                v_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
            policy: TrainNet::new(
                net_names::POLICY,
                q_spec,
                (a.optimizer, a.lr_policy),
                clip,
                &mut rng,
            ),
            termination: TrainNet::termination(cfg, v_spec, &mut rng),
            fixed,
            steps: 0,
            probs: vec![0.0; actions],
            losses: [LossMean::default(); 2],
            last: None,
            knobs: Knobs::new(&cfg.algo),
        }
    }

    fn k(&self) -> usize {
        self.cfg.num_options()
    }

    fn multi(&self) -> bool {
        let a = &self.cfg.algo;
        a.eta > 0.0 && (a.eta_policy || a.eta_values || a.eta_termination)
    }

    /// β(s, o) from the online terminations or the fixed options.
    fn betas(&mut self, s: &[f32]) -> Vec<f32> {
        match &self.fixed {
            Some(f) => (0..self.k()).map(|o| f.termination(o, s)).collect(),
            None => self
                .termination
                .net
                .forward(s, 1, &mut self.termination.ws2)
                .iter()
                .map(|&z| sigmoid(z))
                .collect(),
        }
    }

    /// The option mask at `s`.
    fn mask(&self, s: &[f32]) -> u64 {
        self.fixed
            .as_ref()
            .map_or(all_options(self.k()), |f| f.mask(s))
    }

    /// MOC's weights w(o) and likelihood ratios ρ(o) for transition `j` of `b`, from the
    /// current nets; `prev` is the option that ran into s_j, if known.
    fn moc_weights(&mut self, b: &Batch, j: usize, prev: Option<u32>) -> (Vec<f32>, Vec<f32>) {
        let (k, na) = (self.k(), self.actions);
        let s = b.obs_of(j);
        let o = b.options[j] as usize;
        let act = b.actions[j] as usize;
        let mask = self.mask(s);
        let values = self
            .q_omega
            .net
            .forward(s, 1, &mut self.q_omega.ws2)
            .to_vec();
        let mut pi = vec![0.0; k];
        egreedy_probs(&values, mask, self.cfg.algo.option_epsilon, &mut pi);
        let previous = match prev {
            Some(p) => Previous::Ran {
                option: p as usize,
                beta: self.betas(s)[p as usize],
            },
            None => Previous::Picked,
        };
        let mut w = vec![0.0; k];
        option_weights(self.cfg.algo.eta, o, previous, &pi, &mut w);
        let mut rho = vec![0.0; k];
        match &self.fixed {
            Some(f) => {
                for (c, r) in rho.iter_mut().enumerate() {
                    let on = c == o || (mask & (1 << c) != 0 && f.action(c, s) == act);
                    *r = if on { 1.0 } else { 0.0 };
                }
            }
            None => {
                let t = self.cfg.algo.temperature;
                let logits = self.policy.net.forward(s, 1, &mut self.policy.ws2).to_vec();
                softmax_t(&logits[o * na..(o + 1) * na], t, &mut self.probs);
                let own = self.probs[act].max(1e-12);
                for (c, r) in rho.iter_mut().enumerate() {
                    softmax_t(&logits[c * na..(c + 1) * na], t, &mut self.probs);
                    *r = if c == o { 1.0 } else { self.probs[act] / own };
                }
            }
        }
        (w, rho)
    }

    /// The option that ran into s_j: ω_j itself when the record says ω_j was not picked at
    /// s_j; after a recorded termination, the option of the transition before if it is this
    /// one's predecessor (its s′ is s_j, it switched, and to ω_j); else unknown.
    fn previous_option(&self, b: &Batch, j: usize) -> Option<u32> {
        if b.flags[j] & OPTION_START == 0 {
            return Some(b.options[j]);
        }
        let (s2, o, flags, next) = self.last.as_ref()?;
        let continues = flags & (TERMINAL | TRUNCATED) == 0
            && flags & SWITCHED != 0
            && *next == b.options[j]
            && s2.as_slice() == b.obs_of(j);
        continues.then_some(*o)
    }

    /// U(o, s′) of every option from the current critic and terminations.
    fn arrival_values(&mut self, s2: &[f32], mask2: u64) -> Vec<f32> {
        let v2 = self
            .q_omega
            .net
            .forward(s2, 1, &mut self.q_omega.ws2)
            .to_vec();
        let best = masked_max(&v2, mask2);
        let betas = self.betas(s2);
        v2.iter()
            .zip(&betas)
            .map(|(&c, &beta)| (1.0 - beta) * c + beta * best)
            .collect()
    }

    /// Termination advantages A_Ω(s′, o) + ξ of every option, as `termination_q` and
    /// `termination_v` say.
    fn advantages(&mut self, s2: &[f32], mask2: u64) -> Vec<f32> {
        let (k, na) = (self.k(), self.actions);
        let a = &self.cfg.algo;
        let (xi, eps, t) = (a.deliberation_cost, a.option_epsilon, a.temperature);
        let (qm, vm) = (a.termination_q, a.termination_v);
        let head = self
            .q_omega
            .net
            .forward(s2, 1, &mut self.q_omega.ws2)
            .to_vec();
        let q = if qm == TerminationQ::Expected {
            let qu = self.q_u.net.forward(s2, 1, &mut self.q_u.ws2).to_vec();
            let logits = self
                .policy
                .net
                .forward(s2, 1, &mut self.policy.ws2)
                .to_vec();
            (0..k)
                .map(|o| {
                    let r = o * na..(o + 1) * na;
                    expected_value(&logits[r.clone()], &qu[r], t, &mut self.probs)
                })
                .collect()
        } else {
            head.clone()
        };
        let mut pi = vec![0.0; k];
        let policy_v = vm == TerminationV::Policy;
        if policy_v {
            egreedy_probs(&head, mask2, eps, &mut pi);
        }
        let mut adv = vec![0.0; k];
        termination_advantages(&q, &head, mask2, policy_v.then_some(&pi[..]), xi, &mut adv);
        adv
    }

    /// One MOC update (η > 0) on transition `j` of `b`; returns the squared TD error of the
    /// sampled option.
    fn step_multi(&mut self, b: &Batch, j: usize) -> f32 {
        let (k, na) = (self.k(), self.actions);
        let prev = self.previous_option(b, j);
        let (w, rho) = self.moc_weights(b, j, prev);
        let a = self.knobs;
        let s = b.obs_of(j);
        let s2 = b.next_obs_of(j);
        let o = b.options[j] as usize;
        let act = b.actions[j] as usize;
        let terminal = b.flags[j] & TERMINAL != 0;
        let mask2 = b.next_masks[j];
        let one_hot = |c: usize| if c == o { 1.0 } else { 0.0 };

        // Targets r + γ U(c, s′) for every option c; the sampled option's U uses its β as
        // option-critic does.
        let u = if terminal {
            vec![0.0; k]
        } else {
            self.arrival_values(s2, mask2)
        };
        let target: Vec<f32> = u.iter().map(|&u| b.rewards[j] + a.gamma * u).collect();

        // Critic: Q_Ω(s, c) with w·ρ, Q_U(s, c, a) with w (η on the values), else ω only.
        let tn = &mut self.q_omega;
        tn.reset_gout(1);
        let v = tn.net.forward(s, 1, &mut tn.ws).to_vec();
        let td = v[o] - target[o];
        for c in 0..k {
            let m = if a.eta_values {
                w[c] * rho[c]
            } else {
                one_hot(c)
            };
            if m > 0.0 {
                tn.gout[c] = 2.0 * m * (v[c] - target[c]);
            }
        }
        tn.backward_and_step();
        let tn = &mut self.q_u;
        tn.reset_gout(1);
        let qa = tn.net.forward(s, 1, &mut tn.ws).to_vec();
        for c in 0..k {
            let m = if a.eta_values { w[c] } else { one_hot(c) };
            if m > 0.0 {
                tn.gout[c * na + act] = 2.0 * m * (qa[c * na + act] - target[c]);
            }
        }
        tn.backward_and_step();

        if self.fixed.is_none() {
            let qa = self.q_u.net.forward(s, 1, &mut self.q_u.ws2).to_vec();
            let v = self
                .q_omega
                .net
                .forward(s, 1, &mut self.q_omega.ws2)
                .to_vec();
            let tn = &mut self.policy;
            tn.reset_gout(1);
            let logits = tn.net.forward(s, 1, &mut tn.ws).to_vec();
            let mut policy_loss = 0.0;
            for c in 0..k {
                let m = if a.eta_policy {
                    w[c] * rho[c]
                } else {
                    one_hot(c)
                };
                if m <= 0.0 {
                    continue;
                }
                let off = c * na;
                let loss = policy_gradient(
                    &logits[off..off + na],
                    a.temperature,
                    act,
                    qa[off + act] - v[c],
                    a.entropy,
                    &mut self.probs,
                    &mut tn.gout[off..off + na],
                );
                tn.gout[off..off + na].iter_mut().for_each(|g| *g *= m);
                policy_loss += m * loss;
            }
            self.losses[0].add(policy_loss);
            tn.backward_and_step();

            if !terminal {
                let adv = self.advantages(s2, mask2);
                let terms = (0..k).map(|c| {
                    let m = if a.eta_termination {
                        w[c] * rho[c]
                    } else {
                        one_hot(c)
                    };
                    (c, m, adv[c])
                });
                let loss = termination_step_at(&mut self.termination, s2, terms);
                self.losses[1].add(loss);
            }
        }
        td * td
    }

    /// One online update on transition `j` of `b`; returns the squared TD error.
    fn step_one(&mut self, b: &Batch, j: usize) -> f32 {
        let td2 = if self.multi() {
            self.step_multi(b, j)
        } else {
            self.step_sampled(b, j)
        };
        self.last = Some((
            b.next_obs_of(j).to_vec(),
            b.options[j],
            b.flags[j],
            b.next_options[j],
        ));
        td2
    }

    /// Option-critic's update of the sampled option only (η = 0).
    fn step_sampled(&mut self, b: &Batch, j: usize) -> f32 {
        let na = self.actions;
        let a = self.knobs;
        let s = b.obs_of(j);
        let s2 = b.next_obs_of(j);
        let o = b.options[j] as usize;
        let act = b.actions[j] as usize;
        let terminal = b.flags[j] & TERMINAL != 0;
        let mask2 = b.next_masks[j];

        // U(ω, s′) from the current critic and terminations.
        let target = if terminal {
            b.rewards[j]
        } else {
            let v2 = self.q_omega.net.forward(s2, 1, &mut self.q_omega.ws2);
            let (cont, best) = (v2[o], masked_max(v2, mask2));
            let beta = match &self.fixed {
                Some(f) => f.termination(o, s2),
                None => sigmoid(
                    self.termination
                        .net
                        .forward(s2, 1, &mut self.termination.ws2)[o],
                ),
            };
            b.rewards[j] + a.gamma * ((1.0 - beta) * cont + beta * best)
        };

        // Critic: Q_Ω(s, ω) and Q_U(s, ω, a) toward the same target.
        let tn = &mut self.q_omega;
        tn.reset_gout(1);
        let v = tn.net.forward(s, 1, &mut tn.ws)[o];
        let td = v - target;
        tn.gout[o] = 2.0 * td;
        tn.backward_and_step();
        let tn = &mut self.q_u;
        tn.reset_gout(1);
        let qa = tn.net.forward(s, 1, &mut tn.ws)[o * na + act];
        tn.gout[o * na + act] = 2.0 * (qa - target);
        tn.backward_and_step();

        if self.fixed.is_none() {
            // Intra-option policy gradient with the Q_Ω baseline, from the updated critic.
            let qa = self.q_u.net.forward(s, 1, &mut self.q_u.ws2)[o * na + act];
            let v = self.q_omega.net.forward(s, 1, &mut self.q_omega.ws2)[o];
            let tn = &mut self.policy;
            tn.reset_gout(1);
            let logits = tn.net.forward(s, 1, &mut tn.ws);
            let off = o * na;
            let loss = policy_gradient(
                &logits[off..off + na],
                a.temperature,
                act,
                qa - v,
                a.entropy,
                &mut self.probs,
                &mut tn.gout[off..off + na],
            );
            self.losses[0].add(loss);
            tn.backward_and_step();

            if !terminal {
                let default_adv =
                    a.termination_q == TerminationQ::Head && a.termination_v == TerminationV::Max;
                let adv = if default_adv {
                    let v2 = self.q_omega.net.forward(s2, 1, &mut self.q_omega.ws2);
                    v2[o] - masked_max(v2, mask2) + a.deliberation_cost
                } else {
                    self.advantages(s2, mask2)[o]
                };
                let loss = termination_step_at(&mut self.termination, s2, [(o, 1.0, adv)]);
                self.losses[1].add(loss);
            }
        }
        td * td
    }
}

impl Learner for OptionCritic {
    fn need(&self) -> DataNeed {
        DataNeed::Recent
    }

    fn update(&mut self, data: &[Batch]) -> UpdateReport {
        self.losses = [LossMean::default(); 2];
        let (value_loss, n) = online_pass(data, |b, j| {
            let loss = self.step_one(b, j);
            self.steps += 1;
            loss
        });
        UpdateReport {
            replan: false,
            value_loss,
            policy_loss: self.losses[0].mean(),
            termination_loss: self.losses[1].mean(),
            transitions: n,
        }
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn acting_params(&self) -> ParamSet {
        let mut value = self.q_omega.online_params();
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
        None
    }

    fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            algo: self.cfg.algo.name,
            steps: self.steps,
            online: ParamSet {
                version: self.steps,
                nets: [&self.q_u, &self.q_omega, &self.policy, &self.termination]
                    .iter()
                    .map(|t| t.online_params())
                    .collect(),
            },
            targets: ParamSet::default(),
        }
    }

    fn state(&self) -> LearnerState {
        save_state(
            self.cfg.algo.name,
            self.steps,
            &[&self.q_u, &self.q_omega, &self.policy, &self.termination],
            None,
        )
    }

    fn restore(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        self.steps = restore_state(
            state,
            self.cfg.algo.name,
            &mut [
                &mut self.q_u,
                &mut self.q_omega,
                &mut self.policy,
                &mut self.termination,
            ],
            None,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::AlgoName;

    fn batch(n: usize) -> Batch {
        let mut b = Batch {
            obs_dim: 3,
            action_dim: 1,
            ..Batch::default()
        };
        // One trajectory: s_j = (j, 1, −j)/n, option 0 until a switch to 2 at step 3.
        for j in 0..n {
            let s = |i: usize| [i as f32 / n as f32, 1.0, -(i as f32) / n as f32];
            b.obs.extend(s(j));
            b.next_obs.extend(s(j + 1));
            b.actions.push((j % 4) as f32);
            b.rewards.push(if j + 1 == n { 1.0 } else { 0.0 });
            let o = if j < 3 { 0 } else { 2 };
            b.options.push(o);
            b.next_options.push(if j == 2 { 2 } else { o });
            b.next_masks.push(all_options(3));
            b.flags.push(match j {
                0 => OPTION_START,
                2 => SWITCHED,
                3 => OPTION_START,
                _ if j + 1 == n => TERMINAL,
                _ => 0,
            });
        }
        b
    }

    /// Option-critic's defaults under `algo`'s name with η = `eta`.
    fn learner(algo: AlgoName, eta: f32) -> OptionCritic {
        let mut cfg = Config::defaults_for(AlgoName::Oc);
        cfg.algo.name = algo;
        cfg.algo.hidden = vec![8];
        cfg.algo.options = 3;
        cfg.algo.eta = eta;
        OptionCritic::new(&cfg, 3, 4, None, 4)
    }

    fn nets(l: &OptionCritic) -> Vec<Vec<f32>> {
        l.state().nets.into_iter().map(|n| n.online).collect()
    }

    /// MOC with η = 0 is option-critic bit for bit; with η > 0 it is not.
    #[test]
    fn moc_at_eta_zero_is_option_critic() {
        let b = batch(8);
        let mut oc = learner(AlgoName::Oc, 0.0);
        let mut moc0 = learner(AlgoName::Moc, 0.0);
        let mut moc = learner(AlgoName::Moc, 0.3);
        for _ in 0..3 {
            oc.update(std::slice::from_ref(&b));
            moc0.update(std::slice::from_ref(&b));
            moc.update(std::slice::from_ref(&b));
        }
        assert_eq!(nets(&oc), nets(&moc0));
        assert_ne!(nets(&oc), nets(&moc));
        assert_eq!(moc.state().algo, "moc");
    }

    /// The previous option: ω itself where it ran on; after a recorded switch, the option of
    /// the transition before when that one leads into this one; unknown at an episode start.
    #[test]
    fn previous_option_comes_from_the_transition_before() {
        let b = batch(8);
        let mut l = learner(AlgoName::Moc, 0.3);
        assert_eq!(l.previous_option(&b, 0), None);
        l.step_one(&b, 0);
        assert_eq!(l.previous_option(&b, 1), Some(0));
        l.step_one(&b, 1);
        l.step_one(&b, 2);
        // Step 3 starts option 2 after option 0 switched at s_3.
        assert_eq!(l.previous_option(&b, 3), Some(0));
        // A transition from elsewhere (its s is not the last s′) is a fresh pick.
        let other = batch(5);
        assert_eq!(l.previous_option(&other, 3), None);
    }
}
