//! Actor-critic (one option): online TD(0) critic V(s) and a softmax policy following
//! ∇ log π(a|s)·δ with an entropy bonus, δ = r + γV(s′) − V(s).

use super::net::{policy_gradient, restore_state, save_state, TrainNet};
use super::{
    net_names, online_pass, AgentError, Checkpoint, DataNeed, Learner, LearnerState, LossMean,
    ParamSet, UpdateReport,
};
use crate::config::{AlgoName, Config};
use crate::nn::MlpSpec;
use crate::trajectory::{Batch, TERMINAL};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The actor-critic learner.
pub struct ActorCritic {
    cfg: Config,
    actions: usize,
    value: TrainNet,
    policy: TrainNet,
    steps: u64,
    probs: Vec<f32>,
    /// The policy losses of the current update.
    policy_losses: LossMean,
}

impl ActorCritic {
    /// Fresh nets.
    pub fn new(cfg: &Config, obs_dim: usize, actions: usize, seed: u64) -> Self {
        let a = &cfg.algo;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let p_spec = MlpSpec::multi_head(obs_dim, &a.hidden, 1, actions, a.layer_norm);
        let v_spec = MlpSpec::multi_head(obs_dim, &a.hidden, 1, 1, a.layer_norm);
        // The acting policy builds its nets from the same seed order; the learner's are loaded
        // into it before the first act, so only the names have to agree.
        Self {
            cfg: cfg.clone(),
            actions,
            value: TrainNet::new(
                net_names::VALUE,
                v_spec,
                (a.optimizer, a.lr_value),
                a.grad_clip,
                &mut rng,
            ),
            policy: TrainNet::new(
                net_names::POLICY,
                p_spec,
                (a.optimizer, a.lr_policy),
                a.grad_clip,
                &mut rng,
            ),
            steps: 0,
            probs: vec![0.0; actions],
            policy_losses: LossMean::default(),
        }
    }

    fn step_one(&mut self, b: &Batch, j: usize) -> f32 {
        let a = &self.cfg.algo;
        let s = b.obs_of(j);
        let s2 = b.next_obs_of(j);
        let terminal = b.flags[j] & TERMINAL != 0;
        let v2 = if terminal {
            0.0
        } else {
            self.value.net.forward(s2, 1, &mut self.value.ws2)[0]
        };
        let target = b.rewards[j] + a.gamma * v2;
        let tn = &mut self.value;
        tn.reset_gout(1);
        let v = tn.net.forward(s, 1, &mut tn.ws)[0];
        let delta = target - v;
        tn.gout[0] = -2.0 * delta;
        tn.backward_and_step();

        let tn = &mut self.policy;
        tn.reset_gout(1);
        let logits = tn.net.forward(s, 1, &mut tn.ws);
        let loss = policy_gradient(
            &logits[..self.actions],
            a.temperature,
            b.actions[j] as usize,
            delta,
            a.entropy,
            &mut self.probs,
            &mut tn.gout[..self.actions],
        );
        self.policy_losses.add(loss);
        tn.backward_and_step();
        delta * delta
    }
}

impl Learner for ActorCritic {
    fn need(&self) -> DataNeed {
        DataNeed::Recent
    }

    fn update(&mut self, data: &[Batch]) -> UpdateReport {
        self.policy_losses = LossMean::default();
        let (value_loss, n) = online_pass(data, |b, j| {
            let loss = self.step_one(b, j);
            self.steps += 1;
            loss
        });
        UpdateReport {
            replan: false,
            value_loss,
            policy_loss: self.policy_losses.mean(),
            termination_loss: None,
            transitions: n,
        }
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn acting_params(&self) -> ParamSet {
        ParamSet {
            version: self.steps,
            nets: vec![self.policy.online_params()],
        }
    }

    fn target_params(&self) -> Option<ParamSet> {
        None
    }

    fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            algo: AlgoName::Ac,
            steps: self.steps,
            online: ParamSet {
                version: self.steps,
                nets: vec![self.value.online_params(), self.policy.online_params()],
            },
            targets: ParamSet::default(),
        }
    }

    fn state(&self) -> LearnerState {
        save_state(AlgoName::Ac, self.steps, &[&self.value, &self.policy], None)
    }

    fn restore(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        self.steps = restore_state(
            state,
            AlgoName::Ac,
            &mut [&mut self.value, &mut self.policy],
            None,
        )?;
        Ok(())
    }
}
