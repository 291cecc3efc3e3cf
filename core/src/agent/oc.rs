//! Option-critic (Bacon, Harb and Precup 2017) on the same nets: online, one transition at a
//! time in the order they happened. The critic learns Q_Ω(s, ω) and Q_U(s, ω, a) by
//! intra-option Q-learning toward r + γ U(ω, s′), U = (1−β(s′))·Q_Ω(s′, ω) + β(s′)·max Q_Ω(s′, ·);
//! the intra-option policies follow ∇ log π(a|s, ω)·(Q_U(s, ω, a) − Q_Ω(s, ω)); the
//! terminations descend β(s′, ω)·(Q_Ω(s′, ω) − max Q_Ω(s′, ·) + ξ).

use super::net::{masked_max, policy_gradient, restore_state, save_state, TrainNet};
use super::{AgentError, Checkpoint, DataNeed, Learner, LearnerState, ParamSet, UpdateReport};
use crate::config::Config;
use crate::env::FixedOptions;
use crate::nn::{sigmoid, MlpSpec};
use crate::trajectory::{Batch, TERMINAL};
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
                "q_u",
                q_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
            q_omega: TrainNet::new(
                "q_omega",
                v_spec.clone(),
                (a.optimizer, a.lr_value),
                clip,
                &mut rng,
            ),
            policy: TrainNet::new("policy", q_spec, (a.optimizer, a.lr_policy), clip, &mut rng),
            termination: TrainNet::new(
                "termination",
                v_spec,
                (a.optimizer, a.lr_termination),
                clip,
                &mut rng,
            ),
            fixed,
            steps: 0,
            probs: vec![0.0; actions],
        }
    }

    /// One online update on transition `j` of `b`; returns the squared TD error.
    fn step_one(&mut self, b: &Batch, j: usize) -> f32 {
        let na = self.actions;
        let a = &self.cfg.algo;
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
            policy_gradient(
                &logits[off..off + na],
                a.temperature,
                act,
                qa - v,
                a.entropy,
                &mut self.probs,
                &mut tn.gout[off..off + na],
            );
            tn.backward_and_step();

            if !terminal {
                let v2 = self.q_omega.net.forward(s2, 1, &mut self.q_omega.ws2);
                let adv = v2[o] - masked_max(v2, mask2);
                let tn = &mut self.termination;
                tn.reset_gout(1);
                let beta = sigmoid(tn.net.forward(s2, 1, &mut tn.ws)[o]);
                tn.gout[o] = beta * (1.0 - beta) * (adv + a.deliberation_cost);
                tn.backward_and_step();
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
        let mut sse = 0.0;
        let mut n = 0;
        for b in data {
            for j in 0..b.len() {
                sse += self.step_one(b, j);
                self.steps += 1;
                n += 1;
            }
        }
        UpdateReport {
            replan: false,
            value_loss: if n > 0 { sse / n as f32 } else { 0.0 },
            transitions: n,
        }
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn acting_params(&self) -> ParamSet {
        let mut value = self.q_omega.online_params();
        value.name = "option_value".into();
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
            algo: "oc".into(),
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
            "oc",
            self.steps,
            &[&self.q_u, &self.q_omega, &self.policy, &self.termination],
            None,
        )
    }

    fn restore(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        self.steps = restore_state(
            state,
            "oc",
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
