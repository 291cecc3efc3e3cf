//! Agents behind one interface that acting (the actor) and updating (the learner) both use.
//!
//! - [`Policy`]: the acting side. Built from a versioned [`ParamSet`] that the learner
//!   broadcasts; picks options (π_Ω), actions (π_ω) and terminations (β).
//! - [`Learner`]: the updating side. Says what data it needs ([`DataNeed`]: sampled batches with
//!   planned returns for OptionEM, the newest transitions in order for the on-policy baselines),
//!   takes one learner step per call, and hands out acting and target parameters.
//! - [`crate::trajectory::Bootstrap`]: the target nets as the memory sees them when it plans.
//!
//! Algorithms: [`optionem`] (OptionEM, discrete actions, K options), [`oc`] (option-critic) and
//! [`ac`] (actor-critic), and for continuous actions [`continuous`] (OptionEM, GEM, option-critic
//! and TD3), all on the same [`crate::nn`] building blocks.
//!
//! ## Where things live
//!
//! - this file: the interfaces, checkpoints and learner states, and the constructors
//!   ([`build_learner`], [`build_policy`], [`build_bootstrap`]) that pick the algorithm;
//! - `optionem.rs`, `oc.rs`, `ac.rs`, `continuous/`: one learner each (continuous actions
//!   with its own acting policy and bootstrap);
//! - `net.rs`: a net with its optimiser and target copy (`TrainNet`), and the
//!   regression, policy-gradient and loading steps every learner shares;
//! - `multi.rs`: the option weights of the multi-option update and the termination gradient;
//! - `window.rs`: the window of recent transitions the terminations train on;
//! - `policy.rs`: acting with discrete actions ([`DiscretePolicy`]).

pub mod ac;
pub mod continuous;
pub(crate) mod multi;
mod net;
pub mod oc;
pub mod optionem;
mod policy;
#[cfg(test)]
mod state_tests;
mod window;

pub use net::masked_argmax;

pub mod net_names;
pub use policy::DiscretePolicy;

use crate::config::{AlgoName, Config};
use crate::env::{ActionSpace, EnvSpec, FixedOptions};
use crate::trajectory::{Batch, Bootstrap};
use rand::RngCore;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// An agent-level error (mismatched parameters, unsupported spaces).
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A parameter set lacks a net this agent needs.
    #[error("parameter set has no net `{0}`")]
    MissingNet(String),
    /// A net's parameter vector has the wrong length.
    #[error("net `{name}`: expected {expected} parameters, got {got}")]
    ParamLength {
        /// Net name.
        name: String,
        /// Length this agent's net has.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// A saved learner state does not fit this learner.
    #[error("saved learner state does not fit: {0}")]
    State(String),
    /// The environment's action space does not suit the algorithm.
    #[error("{algo} does not support this action space: {space}")]
    Unsupported {
        /// Algorithm name.
        algo: &'static str,
        /// The space, described.
        space: String,
    },
}

/// One named net's flat parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NamedParams {
    /// Net name (`policy`, `termination`, `option_value`, `theta1`, …).
    pub name: String,
    /// Flat parameters, in [`crate::nn::Mlp::params`] layout.
    pub params: Vec<f32>,
}

/// A versioned set of nets: what the learner broadcasts to actors (acting nets) and to the
/// memory (target nets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct ParamSet {
    /// Learner steps applied when the set was taken; increases monotonically.
    pub version: u64,
    /// The nets.
    pub nets: Vec<NamedParams>,
}

impl ParamSet {
    /// The parameters of net `name`.
    pub fn get(&self, name: &str) -> Result<&[f32], AgentError> {
        self.nets
            .iter()
            .find(|n| n.name == name)
            .map(|n| n.params.as_slice())
            .ok_or_else(|| AgentError::MissingNet(name.to_string()))
    }

    /// Total number of floats.
    pub fn num_floats(&self) -> usize {
        self.nets.iter().map(|n| n.params.len()).sum()
    }
}

/// The acting side of an agent.
pub trait Policy: Send {
    /// Loads a parameter set from the learner.
    fn load(&mut self, params: &ParamSet) -> Result<(), AgentError>;
    /// Version of the loaded parameters (0: the initial ones).
    fn version(&self) -> u64;
    /// K.
    fn num_options(&self) -> usize;
    /// Options available at `obs`.
    fn option_mask(&self, obs: &[f32]) -> u64;
    /// π_Ω: picks an option at `obs`.
    fn choose_option(&mut self, obs: &[f32], rng: &mut dyn RngCore) -> u32;
    /// π_ω: writes an action for `option` at `obs` into `action`.
    fn act(&mut self, obs: &[f32], option: u32, rng: &mut dyn RngCore, action: &mut [f32]);
    /// Samples β(obs, option): whether the running option ends here.
    fn terminates(&mut self, obs: &[f32], option: u32, rng: &mut dyn RngCore) -> bool;
    /// The options are given, not learned (Four Rooms' hallway options): the random warm-up
    /// then picks options at random and follows them, instead of taking random actions that
    /// no option would take.
    fn options_fixed(&self) -> bool {
        false
    }
    /// Greedy acting (evaluation): π_Ω without ε (the best option by its value), and the most
    /// probable (discrete) or noiseless (continuous) action of π_ω; terminations are still
    /// drawn from β. Off (the acting policy of training) unless turned on.
    fn set_greedy(&mut self, greedy: bool);
}

/// What a learner step consumes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataNeed {
    /// `batches` independent uniform samples of `batch` transitions with planned returns.
    Sampled {
        /// Transitions per batch.
        batch: usize,
        /// Batches per step (one per twin).
        batches: usize,
        /// Also the transitions inserted since the last call, as one more batch after the
        /// sampled ones (for updates on the newest, near on-policy data).
        recent: bool,
    },
    /// The transitions inserted since the last call, in order (on-policy, online).
    Recent,
}

/// What a learner step did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateReport {
    /// Targets moved: the memory should re-plan with [`Learner::target_params`].
    pub replan: bool,
    /// Mean squared error of the value nets on this step (the memory timescale).
    pub value_loss: f32,
    /// The policy timescale's loss: the mean, over the rows of this step's policy update, of
    /// the objective its gradient descends (None: no policy update on this step).
    pub policy_loss: Option<f32>,
    /// The termination timescale's loss: the mean over rows of Σ_o m(o)·β(s′, o)·(A_Ω + ξ),
    /// the objective of the termination gradient (None: no termination update on this step,
    /// or the algorithm has no terminations).
    pub termination_loss: Option<f32>,
    /// Transitions consumed.
    pub transitions: usize,
}

/// The running mean of a loss over the updates of one step.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct LossMean {
    sum: f64,
    n: u32,
}

impl LossMean {
    pub(crate) fn add(&mut self, x: f32) {
        self.sum += f64::from(x);
        self.n += 1;
    }

    /// The mean, or None when nothing was added.
    pub(crate) fn mean(self) -> Option<f32> {
        (self.n > 0).then(|| (self.sum / f64::from(self.n)) as f32)
    }
}

/// The online learners' pass (actor-critic, option-critic on discrete actions): `step` on every
/// transition of `data` once, in order; returns the mean of the losses it returned and the
/// number of transitions.
pub(crate) fn online_pass(
    data: &[Batch],
    mut step: impl FnMut(&Batch, usize) -> f32,
) -> (f32, usize) {
    let mut sse = 0.0;
    let mut n = 0;
    for b in data {
        for j in 0..b.len() {
            sse += step(b, j);
            n += 1;
        }
    }
    (if n > 0 { sse / n as f32 } else { 0.0 }, n)
}

/// A checkpoint of a learner's nets.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Algorithm.
    pub algo: AlgoName,
    /// Learner steps.
    pub steps: u64,
    /// Online nets.
    pub online: ParamSet,
    /// Target nets (empty for algorithms without targets).
    pub targets: ParamSet,
}

/// The whole training state of one net: online and target parameters and the optimiser's
/// moments and step count.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetState {
    /// Net name.
    pub name: String,
    /// Online parameters.
    pub online: Vec<f32>,
    /// Target parameters.
    pub target: Vec<f32>,
    /// Adam's state (None: plain SGD).
    pub adam: Option<crate::nn::Adam>,
}

/// Everything a learner needs to continue a run where it stopped: every net's
/// [`NetState`], the step counter (the three timescales p, q and u, and the parameter
/// version, all derive from it) and the generator of the update's noise, if it has one.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LearnerState {
    /// Algorithm (saved as its name: `optionem`, `oc`, `moc`, `ac`, `gem`, `td3`).
    pub algo: AlgoName,
    /// Learner steps taken.
    pub steps: u64,
    /// Every net, in the learner's order.
    pub nets: Vec<NetState>,
    /// The update's random generator (target smoothing, exploration of the policy step).
    pub rng: Option<rand_chacha::ChaCha8Rng>,
}

/// The updating side of an agent.
pub trait Learner: Send {
    /// What the next step consumes.
    fn need(&self) -> DataNeed;
    /// One learner step on `data` (as many batches as [`Learner::need`] said).
    fn update(&mut self, data: &[Batch]) -> UpdateReport;
    /// Learner steps taken (the parameter version).
    fn steps(&self) -> u64;
    /// The nets actors act with, versioned.
    fn acting_params(&self) -> ParamSet;
    /// The target nets the memory plans with; None for algorithms that do not plan.
    fn target_params(&self) -> Option<ParamSet>;
    /// Every net, online and target.
    fn checkpoint(&self) -> Checkpoint;
    /// The whole training state, for a learner that must continue after a restart.
    fn state(&self) -> LearnerState;
    /// Continues from `state` (taken from a learner of the same algorithm and shapes); on
    /// error nothing is changed.
    fn restore(&mut self, state: &LearnerState) -> Result<(), AgentError>;
}

/// The fixed options of the configured environment, when the fixed-options setting is on.
pub fn fixed_options(cfg: &Config) -> Option<Arc<dyn FixedOptions>> {
    if cfg.env.fixed_options && cfg.algo.name.has_options() && !cfg.continuous() {
        Some(Arc::new(crate::env::HallwayOptions::new(
            cfg.env.four_rooms.obs,
        )))
    } else {
        None
    }
}

fn discrete_actions(spec: &EnvSpec, algo: &'static str) -> Result<usize, AgentError> {
    match &spec.actions {
        ActionSpace::Discrete(n) => Ok(*n),
        other => Err(AgentError::Unsupported {
            algo,
            space: format!("{other:?}"),
        }),
    }
}

/// Builds the learner of the configured algorithm.
pub fn build_learner(
    cfg: &Config,
    spec: &EnvSpec,
    seed: u64,
) -> Result<Box<dyn Learner>, AgentError> {
    if let ActionSpace::Continuous { .. } = spec.actions {
        return Ok(Box::new(continuous::ContinuousLearner::new(
            cfg,
            spec.obs_dim,
            &spec.actions,
            seed,
        )?));
    }
    let fixed = fixed_options(cfg);
    Ok(match cfg.algo.name {
        AlgoName::Optionem => {
            let a = discrete_actions(spec, "optionem")?;
            Box::new(optionem::OptionEm::new(cfg, spec.obs_dim, a, fixed, seed))
        }
        AlgoName::Oc | AlgoName::Moc => {
            let a = discrete_actions(spec, cfg.algo.name.as_str())?;
            Box::new(oc::OptionCritic::new(cfg, spec.obs_dim, a, fixed, seed))
        }
        AlgoName::Ac => {
            let a = discrete_actions(spec, "ac")?;
            Box::new(ac::ActorCritic::new(cfg, spec.obs_dim, a, seed))
        }
        AlgoName::Gem | AlgoName::Td3 => {
            return Err(AgentError::Unsupported {
                algo: cfg.algo.name.as_str(),
                space: format!("{:?}", spec.actions),
            })
        }
    })
}

/// Builds the acting policy of the configured algorithm (load parameters before use, or act
/// with the initial nets of `seed`).
pub fn build_policy(cfg: &Config, spec: &EnvSpec) -> Result<Box<dyn Policy>, AgentError> {
    if let ActionSpace::Continuous { .. } = spec.actions {
        return Ok(Box::new(continuous::ContinuousPolicy::new(
            cfg,
            spec.obs_dim,
            &spec.actions,
        )?));
    }
    let a = discrete_actions(spec, cfg.algo.name.as_str())?;
    Ok(Box::new(DiscretePolicy::new(
        cfg,
        spec.obs_dim,
        a,
        fixed_options(cfg),
    )))
}

/// Builds the memory's view of the target nets from a target parameter set.
pub fn build_bootstrap(
    cfg: &Config,
    spec: &EnvSpec,
    targets: &ParamSet,
) -> Result<Box<dyn Bootstrap>, AgentError> {
    if let ActionSpace::Continuous { .. } = spec.actions {
        return Ok(Box::new(continuous::ContinuousBootstrap::new(
            cfg,
            spec.obs_dim,
            &spec.actions,
            targets,
        )?));
    }
    let a = discrete_actions(spec, cfg.algo.name.as_str())?;
    Ok(Box::new(optionem::DiscreteBootstrap::new(
        cfg,
        spec.obs_dim,
        a,
        fixed_options(cfg),
        targets,
    )?))
}
