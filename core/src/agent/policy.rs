//! The acting side shared by the discrete algorithms: ε-greedy π_Ω over an option-value net,
//! softmax intra-option policies π_ω, sigmoid terminations β, or the environment's fixed
//! options in their place.

use super::net::{load_into, masked_argmax, softmax_t};
use super::net_names::{OPTION_VALUE, POLICY, TERMINATION};
use super::{AgentError, ParamSet, Policy};
use crate::config::{AlgoName, Config};
use crate::env::FixedOptions;
use crate::nn::{sigmoid, Mlp, MlpSpec, Workspace};
use crate::trajectory::all_options;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Discrete-action acting policy: nets `option_value` (s → K), `policy` (s → K·|A| logits) and
/// `termination` (s → K logits); actor-critic uses only `policy` with K = 1.
pub struct DiscretePolicy {
    k: usize,
    actions: usize,
    epsilon: f32,
    temperature: f32,
    greedy: bool,
    version: u64,
    option_value: Option<Mlp>,
    policy: Mlp,
    termination: Option<Mlp>,
    fixed: Option<Arc<dyn FixedOptions>>,
    ws_value: Workspace,
    ws_policy: Workspace,
    ws_term: Workspace,
    probs: Vec<f32>,
}

impl DiscretePolicy {
    /// A policy with freshly initialised nets (they are replaced by [`Policy::load`]).
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        actions: usize,
        fixed: Option<Arc<dyn FixedOptions>>,
    ) -> Self {
        let k = cfg.num_options();
        let a = &cfg.algo;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let ln = a.layer_norm;
        let policy_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, actions, ln);
        let value_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, 1, ln);
        let has_options = a.name != AlgoName::Ac;
        let option_value = has_options.then(|| Mlp::new(value_spec.clone(), &mut rng));
        let termination = has_options.then(|| Mlp::new(value_spec.clone(), &mut rng));
        Self {
            k,
            actions,
            epsilon: a.option_epsilon,
            temperature: a.temperature,
            greedy: false,
            version: 0,
            option_value,
            policy: Mlp::new(policy_spec.clone(), &mut rng),
            termination,
            fixed,
            ws_value: Workspace::new(&value_spec),
            ws_policy: Workspace::new(&policy_spec),
            ws_term: Workspace::new(&value_spec),
            probs: vec![0.0; actions],
        }
    }
}

impl DiscretePolicy {
    /// M_α(s, ·) of every option, None without options (what π_Ω maximises).
    pub fn option_values(&mut self, obs: &[f32]) -> Option<Vec<f32>> {
        let net = self.option_value.as_ref()?;
        Some(net.forward(obs, 1, &mut self.ws_value).to_vec())
    }

    /// π(·|s, ω): the softmax with temperature over `option`'s logits.
    pub fn action_probs(&mut self, obs: &[f32], option: u32) -> Vec<f32> {
        let logits = self.policy.forward(obs, 1, &mut self.ws_policy);
        let o = option as usize;
        let mut probs = vec![0.0; self.actions];
        softmax_t(
            &logits[o * self.actions..(o + 1) * self.actions],
            self.temperature,
            &mut probs,
        );
        probs
    }

    /// ε of the option policy.
    pub fn epsilon(&self) -> f32 {
        self.epsilon
    }

    /// π(·|s, ω) as the actor draws from it: the fixed option's action, or the softmax.
    pub fn action_dist(&mut self, obs: &[f32], option: u32) -> Vec<f32> {
        match &self.fixed {
            Some(f) => {
                let mut p = vec![0.0; self.actions];
                p[f.action(option as usize, obs)] = 1.0;
                p
            }
            None => self.action_probs(obs, option),
        }
    }

    /// β(s, ω) as the actor samples it: the fixed option's, the net's, or None without one.
    pub fn beta_at(&mut self, obs: &[f32], option: u32) -> Option<f32> {
        match &self.fixed {
            Some(f) => Some(f.termination(option as usize, obs)),
            None => self.termination_prob(obs, option),
        }
    }

    /// β(s, ω), None without a termination net.
    pub fn termination_prob(&mut self, obs: &[f32], option: u32) -> Option<f32> {
        termination_prob(self.termination.as_ref(), &mut self.ws_term, obs, option)
    }
}

/// Loads the acting nets every policy has: the intra-option policies, and where the policy has
/// them π_Ω's option values and the terminations.
pub(crate) fn load_acting(
    policy: &mut Mlp,
    option_value: Option<&mut Mlp>,
    termination: Option<&mut Mlp>,
    params: &ParamSet,
) -> Result<(), AgentError> {
    load_into(policy, POLICY, params.get(POLICY)?)?;
    if let Some(v) = option_value {
        load_into(v, OPTION_VALUE, params.get(OPTION_VALUE)?)?;
    }
    if let Some(t) = termination {
        load_into(t, TERMINATION, params.get(TERMINATION)?)?;
    }
    Ok(())
}

/// β(s, ω) of a termination net (None without one).
pub(crate) fn termination_prob(
    net: Option<&Mlp>,
    ws: &mut Workspace,
    obs: &[f32],
    option: u32,
) -> Option<f32> {
    Some(sigmoid(net?.forward(obs, 1, ws)[option as usize]))
}

impl Policy for DiscretePolicy {
    fn load(&mut self, params: &ParamSet) -> Result<(), AgentError> {
        load_acting(
            &mut self.policy,
            self.option_value.as_mut(),
            self.termination.as_mut(),
            params,
        )?;
        self.version = params.version;
        Ok(())
    }

    fn version(&self) -> u64 {
        self.version
    }

    fn num_options(&self) -> usize {
        self.k
    }

    fn option_mask(&self, obs: &[f32]) -> u64 {
        match &self.fixed {
            Some(f) => f.mask(obs),
            None => all_options(self.k),
        }
    }

    fn choose_option(&mut self, obs: &[f32], rng: &mut dyn RngCore) -> u32 {
        let mask = self.option_mask(obs);
        let Some(net) = self.option_value.as_ref() else {
            return 0;
        };
        if !self.greedy && rng.gen::<f32>() < self.epsilon {
            // Uniform over the available options.
            let n = mask.count_ones();
            let mut pick = rng.gen_range(0..n);
            for k in 0..self.k {
                if mask & (1 << k) != 0 {
                    if pick == 0 {
                        return k as u32;
                    }
                    pick -= 1;
                }
            }
        }
        let values = net.forward(obs, 1, &mut self.ws_value);
        masked_argmax(values, mask) as u32
    }

    fn act(&mut self, obs: &[f32], option: u32, rng: &mut dyn RngCore, action: &mut [f32]) {
        if let Some(f) = &self.fixed {
            action[0] = f.action(option as usize, obs) as f32;
            return;
        }
        let logits = self.policy.forward(obs, 1, &mut self.ws_policy);
        let o = option as usize;
        if self.greedy {
            let head = &logits[o * self.actions..(o + 1) * self.actions];
            // The most probable action of softmax(z / T): the largest logit (ties: lowest).
            let best = (0..head.len()).fold(0, |b, i| if head[i] > head[b] { i } else { b });
            action[0] = best as f32;
            return;
        }
        softmax_t(
            &logits[o * self.actions..(o + 1) * self.actions],
            self.temperature,
            &mut self.probs,
        );
        let u: f32 = rng.gen();
        let mut acc = 0.0;
        let mut chosen = self.actions - 1;
        for (i, &p) in self.probs.iter().enumerate() {
            acc += p;
            if u < acc {
                chosen = i;
                break;
            }
        }
        action[0] = chosen as f32;
    }

    fn terminates(&mut self, obs: &[f32], option: u32, rng: &mut dyn RngCore) -> bool {
        if let Some(f) = &self.fixed {
            return rng.gen::<f32>() < f.termination(option as usize, obs);
        }
        termination_prob(self.termination.as_ref(), &mut self.ws_term, obs, option)
            .is_some_and(|beta| rng.gen::<f32>() < beta)
    }

    fn options_fixed(&self) -> bool {
        self.fixed.is_some()
    }

    fn set_greedy(&mut self, greedy: bool) {
        self.greedy = greedy;
    }
}
