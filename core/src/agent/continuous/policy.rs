//! Acting with continuous actions.

use super::{gaussian, ActionBox, Shapes};
use crate::agent::net::masked_argmax;
use crate::agent::policy::{load_acting, termination_prob};
use crate::agent::{AgentError, ParamSet, Policy};
use crate::config::Config;
use crate::env::ActionSpace;
use crate::nn::{Mlp, Workspace};
use crate::trajectory::all_options;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Acting with continuous actions: ε-greedy π_Ω over `option_value`, the tanh head of the
/// running option plus Gaussian exploration noise, sigmoid terminations.
pub struct ContinuousPolicy {
    shapes: Shapes,
    bounds: ActionBox,
    epsilon: f32,
    noise: f32,
    greedy: bool,
    version: u64,
    option_value: Option<Mlp>,
    policy: Mlp,
    termination: Option<Mlp>,
    ws_value: Workspace,
    ws_policy: Workspace,
    ws_term: Workspace,
    unit: Vec<f32>,
}

impl ContinuousPolicy {
    /// A policy with freshly initialised nets (replaced by [`Policy::load`]).
    pub fn new(cfg: &Config, obs_dim: usize, actions: &ActionSpace) -> Result<Self, AgentError> {
        let bounds = ActionBox::new(actions)?;
        let shapes = Shapes::new(cfg, obs_dim, bounds.dim());
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let options = cfg.algo.name.has_options();
        Ok(Self {
            epsilon: cfg.algo.option_epsilon,
            noise: cfg.algo.exploration_noise,
            greedy: false,
            version: 0,
            option_value: options.then(|| Mlp::new(shapes.v.clone(), &mut rng)),
            policy: Mlp::new(shapes.pi.clone(), &mut rng),
            termination: options.then(|| Mlp::new(shapes.v.clone(), &mut rng)),
            ws_value: Workspace::new(&shapes.v),
            ws_policy: Workspace::new(&shapes.pi),
            ws_term: Workspace::new(&shapes.v),
            unit: vec![0.0; bounds.dim()],
            shapes,
            bounds,
        })
    }

    /// The noiseless action of `option` at `obs`, in environment units.
    pub fn greedy(&mut self, obs: &[f32], option: u32, action: &mut [f32]) {
        let pre = self.policy.forward(obs, 1, &mut self.ws_policy);
        let off = option as usize * self.shapes.act;
        for d in 0..self.shapes.act {
            self.unit[d] = pre[off + d].tanh();
        }
        self.bounds.from_unit(&self.unit, action);
    }

    /// M_α(s, ·) of every option, None without options.
    pub fn option_values(&mut self, obs: &[f32]) -> Option<Vec<f32>> {
        let net = self.option_value.as_ref()?;
        Some(net.forward(obs, 1, &mut self.ws_value).to_vec())
    }

    /// β(s, ω), None without a termination net.
    pub fn termination_prob(&mut self, obs: &[f32], option: u32) -> Option<f32> {
        termination_prob(self.termination.as_ref(), &mut self.ws_term, obs, option)
    }
}

impl Policy for ContinuousPolicy {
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
        self.shapes.k
    }

    fn option_mask(&self, _obs: &[f32]) -> u64 {
        all_options(self.shapes.k)
    }

    fn choose_option(&mut self, obs: &[f32], rng: &mut dyn RngCore) -> u32 {
        let Some(net) = self.option_value.as_ref() else {
            return 0;
        };
        if !self.greedy && rng.gen::<f32>() < self.epsilon {
            return rng.gen_range(0..self.shapes.k as u32);
        }
        let values = net.forward(obs, 1, &mut self.ws_value);
        masked_argmax(values, all_options(self.shapes.k)) as u32
    }

    fn act(&mut self, obs: &[f32], option: u32, rng: &mut dyn RngCore, action: &mut [f32]) {
        if self.greedy {
            return self.greedy(obs, option, action);
        }
        let pre = self.policy.forward(obs, 1, &mut self.ws_policy);
        let off = option as usize * self.shapes.act;
        for d in 0..self.shapes.act {
            self.unit[d] = (pre[off + d].tanh() + self.noise * gaussian(rng)).clamp(-1.0, 1.0);
        }
        self.bounds.from_unit(&self.unit, action);
    }

    fn terminates(&mut self, obs: &[f32], option: u32, rng: &mut dyn RngCore) -> bool {
        termination_prob(self.termination.as_ref(), &mut self.ws_term, obs, option)
            .is_some_and(|beta| rng.gen::<f32>() < beta)
    }

    fn set_greedy(&mut self, greedy: bool) {
        self.greedy = greedy;
    }
}
