//! The typed configuration: one struct read from TOML (every section optional, every key
//! checked: an unknown key is an error that names it), then validated so that a bad value
//! stops the run at start with a message naming the field.
//!
//! ## Where things live
//!
//! - this file: the schema, the sections and their enums, [`ConfigError`];
//! - `defaults.rs`: every section's defaults and the per algorithm × environment defaults
//!   ([`Config::defaults_for`], [`Config::defaults_for_env`]);
//! - `load.rs`: TOML parsing and layering over the defaults ([`Config::load_for`]);
//! - `validate.rs`: [`Config::validate`], which names the first bad field;
//! - the `[env]` section and the environment registry live in [`crate::env`] (re-exported here).

mod defaults;
mod load;
mod validate;

pub use crate::env::{EnvConfig, GymSpec, GYM_PREFIX};
use serde::{Deserialize, Serialize};
use std::fmt;

/// A configuration problem, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The TOML did not parse or named an unknown key.
    #[error("config: {0}")]
    Parse(#[source] toml::de::Error),
    /// The defaults could not be written as the TOML table the file is layered over.
    #[error("config: {0}")]
    Layer(#[source] toml::ser::Error),
    /// A field holds a value outside its range.
    #[error("config field `{field}`: {problem}")]
    Invalid {
        /// Dotted path of the field.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
}

/// The algorithms `hec` trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AlgoName {
    /// OptionEM: hierarchical episodic control.
    #[default]
    Optionem,
    /// Option-critic (Bacon, Harb and Precup 2017).
    Oc,
    /// Flexible option-critic / multi-updates option-critic (Klissarov and Precup 2021):
    /// option-critic whose updates reach every option consistent with the experience, mixed
    /// with the sampled option by `algo.eta`.
    Moc,
    /// Actor-critic (one option).
    Ac,
    /// GEM, "bootstrappedEM" (Hu et al. 2021): OptionEM with one option and no termination,
    /// continuous actions.
    Gem,
    /// TD3 (Fujimoto et al. 2018), continuous actions.
    Td3,
}

impl AlgoName {
    /// Parses a command-line name.
    pub fn parse(s: &str) -> Result<Self, ConfigError> {
        match s {
            "optionem" => Ok(Self::Optionem),
            "oc" => Ok(Self::Oc),
            "moc" => Ok(Self::Moc),
            "ac" => Ok(Self::Ac),
            "gem" => Ok(Self::Gem),
            "td3" => Ok(Self::Td3),
            other => Err(ConfigError::Invalid {
                field: "algo.name",
                problem: format!(
                    "unknown algorithm `{other}` (expected optionem, oc, moc, ac, gem or td3)"
                ),
            }),
        }
    }

    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Optionem => "optionem",
            Self::Oc => "oc",
            Self::Moc => "moc",
            Self::Ac => "ac",
            Self::Gem => "gem",
            Self::Td3 => "td3",
        }
    }

    /// Whether the learner samples batches from the memory (off-policy) rather than taking the
    /// newest transitions in order.
    pub fn samples(self, continuous: bool) -> bool {
        match self {
            Self::Optionem | Self::Gem | Self::Td3 => true,
            // Continuous option-critic learns off-policy from replay (deterministic policies).
            Self::Oc | Self::Moc => continuous,
            Self::Ac => false,
        }
    }

    /// Whether the algorithm has options (K > 1 possible, π_Ω, terminations).
    pub fn has_options(self) -> bool {
        matches!(self, Self::Optionem | Self::Oc | Self::Moc)
    }
}

impl PartialEq<&str> for AlgoName {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

impl fmt::Display for AlgoName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which transitions train a value net (the paper's rule and its ablations).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrainOn {
    /// Every sampled transition.
    All,
    /// Only transitions that start an option.
    OptionStarts,
    /// Only transitions that continue an option.
    Continuing,
}

/// How the discrete intra-option policy gradient is estimated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyGradient {
    /// ∇ log π(a|s,ω)·(M_θ¹(s,ω,a) − M_α¹(s,ω)) on the sampled action (docs/algorithm.md, "Training").
    Sampled,
    /// Σ_a ∇π(a|s,ω)·M_θ¹(s,ω,a): the same gradient's expectation over every action.
    Expected,
}

/// Which option value the termination gradient's advantage A_Ω(s′, ω) = Q_Ω(s′, ω) − V_Ω(s′)
/// uses for Q_Ω.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TerminationQ {
    /// The option-value head: M_α¹(s′, ω) (OptionEM), Q_Ω(s′, ω) (option-critic).
    Head,
    /// Equation 1: Σ_a π(a|s′, ω)·M_θ¹(s′, ω, a) (OptionEM; option-critic's Q_U likewise).
    Expected,
}

/// Which state value V_Ω(s′) the termination advantage subtracts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TerminationV {
    /// max over the available options of the option-value head.
    Max,
    /// Equation 3: Σ_ω′ π_Ω(ω′|s′)·Q_Ω(s′, ω′), π_Ω the acting ε-greedy option policy.
    Policy,
}

/// Which transitions the termination gradient of a replay learner (OptionEM, continuous
/// option-critic and MOC) is taken on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TerminationData {
    /// A uniform sample of the whole memory (the value batch).
    Sampled,
    /// A uniform sample of the newest `termination_window` transitions the learner has seen:
    /// close to the current policy's occupancy, which equation 5 weights by.
    Recent,
}

/// The optimizer of every net.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Optimizer {
    /// Adam (Kingma and Ba), β = (0.9, 0.999).
    Adam,
    /// Plain stochastic gradient descent (the tabular learning rates of the literature).
    Sgd,
}

/// Algorithm section: every hyperparameter of every algorithm (each uses its own).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlgoConfig {
    /// optionem, oc or ac.
    pub name: AlgoName,
    /// K: number of options (ac uses 1 whatever this says).
    pub options: usize,
    /// γ: discount.
    pub gamma: f32,
    /// Hidden layer widths of every net (the paper's Four Rooms nets: one layer of 100).
    pub hidden: Vec<usize>,
    /// LayerNorm after each hidden linear layer.
    pub layer_norm: bool,
    /// Optimizer of every net.
    pub optimizer: Optimizer,
    /// Learning rate of the value nets (M_θ, M_α; Q_U, Q_Ω; V).
    pub lr_value: f32,
    /// Learning rate of the intra-option policies π_φ.
    pub lr_policy: f32,
    /// Learning rate of the terminations β_η.
    pub lr_termination: f32,
    /// ε of the ε-greedy option policy π_Ω.
    pub option_epsilon: f32,
    /// Entropy bonus on the intra-option policies.
    pub entropy: f32,
    /// ξ: deliberation cost added to the termination advantage.
    pub deliberation_cost: f32,
    /// Softmax temperature of the intra-option policies.
    pub temperature: f32,
    /// Gradient-norm clip per net update (0: off).
    pub grad_clip: f32,
    /// N: transitions per sampled batch (OptionEM).
    pub batch_size: usize,
    /// p: policy update every p learner steps.
    pub policy_every: usize,
    /// q: termination update every q learner steps.
    pub termination_every: usize,
    /// u: soft target update and memory re-plan every u learner steps.
    pub replan_every: usize,
    /// τ: soft target update rate.
    pub tau: f32,
    /// Floor each planned return at its one-step value (GEM).
    pub one_step_floor: bool,
    /// Which return the memory plans: the best horizon (`max`, equations 6 and 7), the other
    /// twin's one-step value (`one-step`), or GEM's λ-weighted horizon average (`soft`).
    pub planner: crate::planning::Planner,
    /// λ of `planner = "soft"`: horizon h weighs λ^h (0 ..= 1).
    pub planner_lambda: f32,
    /// Plan with the expected arrival value U = (1−β)·continue + β·switch instead of the
    /// recorded termination.
    pub expected_arrival: bool,
    /// Sampled or expected intra-option policy gradient (OptionEM).
    pub policy_gradient: PolicyGradient,
    /// Which transitions train M_θ.
    pub theta_on: TrainOn,
    /// Which transitions train M_α.
    pub alpha_on: TrainOn,
    /// GEM's asymmetric loss: over-estimates weigh 2×, under-estimates 0.5×.
    pub asymmetric_loss: bool,
    /// η: weight of the multi-option update (Klissarov and Precup 2021). Every option ω
    /// consistent with a transition is updated with weight η·P(ω executing at s) + (1−η)·1[ω
    /// sampled] (times the action likelihood ratio where the update needs it); 0 updates only
    /// the sampled option.
    pub eta: f32,
    /// η applies to the intra-option policy gradient.
    pub eta_policy: bool,
    /// η applies to the value regressions (M_θ, M_α; option-critic's critic): options other
    /// than the sampled one regress to the one-step target r + γ U′(ω, s′).
    pub eta_values: bool,
    /// η applies to the termination gradient.
    pub eta_termination: bool,
    /// Q_Ω in the termination advantage.
    pub termination_q: TerminationQ,
    /// V_Ω in the termination advantage.
    pub termination_v: TerminationV,
    /// The terminations' optimizer (None: `optimizer`).
    pub termination_optimizer: Option<Optimizer>,
    /// Initial bias of every termination head's logit (0: β starts at 0.5; −2: 0.12).
    pub termination_bias: f32,
    /// Which transitions the termination gradient uses (replay learners).
    pub termination_data: TerminationData,
    /// With `termination_data = "recent"`: how many of the newest transitions to sample from.
    pub termination_window: usize,
    /// Continuous actions: σ of the Gaussian exploration noise, as a fraction of each action
    /// dimension's half-range.
    pub exploration_noise: f32,
    /// Continuous actions: σ of the target policy smoothing noise (same units).
    pub target_noise: f32,
    /// Continuous actions: the smoothing noise is clipped to ± this.
    pub target_noise_clip: f32,
}

/// Training-loop section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Episodes to run.
    pub episodes: usize,
    /// Environment steps with uniform random actions before acting with the nets.
    pub learning_starts: usize,
    /// Memory capacity in transitions.
    pub memory_capacity: usize,
    /// Learner updates per inserted transition (1: one update per environment step).
    pub updates_per_step: f32,
    /// How far (in transitions) actors may run ahead of the learner's ratio.
    pub ratio_slack: usize,
    /// Publish acting parameters every this many learner steps.
    pub publish_every: usize,
    /// Distributed mode: publish acting parameters also at most once per this many
    /// milliseconds (0: no time bound, every `publish_every` steps). Bounds the parameter
    /// traffic to each actor; the embedded mode, whose actor reads the nets in place, ignores it.
    pub publish_interval_ms: u64,
    /// Distributed mode: and at most this many bytes of parameters per second to each actor
    /// (0: no bound): the interval stretches to a version's size over this rate, so that a
    /// large net (a 1.1 MB point-maze snapshot) is sent as rarely as its size needs.
    pub publish_bytes_per_s: u64,
    /// Distributed mode: send actors their parameters rounded to bfloat16 (half the bytes; a
    /// relative error of at most 2⁻⁸ per weight) instead of exact f32. Off by default: on
    /// Four Rooms it cost sample efficiency (41.0 against 35.2 steps per episode over 500
    /// episodes, 10 seeds, at an 80 ms interval); for large nets on a thin network.
    pub publish_bf16: bool,
    /// Distributed mode: run as the embedded mode does, for a comparison of the two: chunks of
    /// exactly `chunk_len` steps (otherwise at least 16, for the transport's sake) and a
    /// publication of the exact f32 parameters after every learner step (`publish_every`,
    /// `publish_interval_ms` and `publish_bf16` are ignored).
    pub lock_step: bool,
    /// Steps per pushed chunk (an episode end always flushes).
    pub chunk_len: usize,
}

/// The whole configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Master seed: every generator of a run derives from it.
    pub seed: u64,
    /// Environment.
    pub env: EnvConfig,
    /// Algorithm.
    pub algo: AlgoConfig,
    /// Training loop.
    pub train: TrainConfig,
    /// The memory server's re-planning.
    pub memory: MemorySection,
}

/// What a target set re-plans in the memory (`memory.replan`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplanKind {
    /// Every stored transition and every trajectory: the paper's re-plan, O(stored) each time.
    #[default]
    Full,
    /// The next `memory.replan_slice` stored transitions, round the ring, and the
    /// trajectories they belong to: a constant cost whatever the memory holds.
    Rolling,
}

/// The `[memory]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MemorySection {
    /// `full` or `rolling`.
    pub replan: ReplanKind,
    /// Transitions re-evaluated per target set by a rolling re-plan.
    pub replan_slice: usize,
}

impl Config {
    /// Whether the built-in environment `env` has continuous actions (an external one's
    /// spec says: [`Config::continuous`]).
    pub fn is_continuous_env(env: &str) -> bool {
        crate::env::EnvName::parse(env).is_some_and(crate::env::EnvName::is_continuous)
    }

    /// Turns on the environment's fixed options (Four Rooms' hallway options) as the
    /// experiments run them: only the values learn, so η reaches the values
    /// (`algo.eta_values`, MOC's fixed-options rule). `hec train --fixed-options` and
    /// `hec experiment four-rooms --fixed-options` both go through here (the experiment runs
    /// actor-critic without options instead).
    pub fn use_fixed_options(&mut self) {
        self.env.fixed_options = true;
        self.algo.eta_values |= self.algo.name.has_options();
    }

    /// K as the agent sees it (1 for actor-critic, GEM and TD3).
    pub fn num_options(&self) -> usize {
        if self.algo.name.has_options() {
            self.algo.options
        } else {
            1
        }
    }

    /// Whether the configured environment has continuous actions.
    pub fn continuous(&self) -> bool {
        if self.env.name.starts_with(GYM_PREFIX) {
            !self.env.gym.low.is_empty()
        } else {
            Self::is_continuous_env(&self.env.name)
        }
    }

    /// The external environment's id (`gym:<id>`), None for a built-in one.
    pub fn gym_id(&self) -> Option<&str> {
        self.env.name.strip_prefix(GYM_PREFIX)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err_field(text: &str) -> String {
        Config::from_toml(text).unwrap_err().to_string()
    }

    #[test]
    fn a_publication_interval_over_a_minute_is_refused_by_name() {
        let e = err_field("[train]\npublish_interval_ms = 60001");
        assert!(e.contains("train.publish_interval_ms"), "{e}");
        assert!(err_field("[train]\npublish_interval_ms = -1").contains("publish_interval_ms"));
        let ok = Config::from_toml("[train]\npublish_interval_ms = 0\nlock_step = true").unwrap();
        assert_eq!(
            (ok.train.publish_interval_ms, ok.train.lock_step),
            (0, true)
        );
    }

    #[test]
    fn external_environments_need_a_valid_spec() {
        let gym = |spec: &str| format!("[env]\nname = \"gym:X-v1\"\n[env.gym]\n{spec}");
        assert!(err_field(&gym("obs_dim = 4\nmax_steps = 10")).contains("env.gym.actions"));
        assert!(err_field(&gym("actions = 2\nmax_steps = 10")).contains("env.gym.obs_dim"));
        assert!(err_field(&gym("obs_dim = 4\nactions = 2")).contains("env.gym.max_steps"));
        assert!(err_field(&gym(
            "obs_dim = 4\nmax_steps = 9\nlow = [0.0]\nhigh = [0.0]"
        ))
        .contains("env.gym.low"));
        assert!(err_field(&gym(
            "obs_dim = 4\nmax_steps = 9\nlow = [0.0, 1.0]\nhigh = [2.0]"
        ))
        .contains("env.gym.high"));
        assert!(err_field(&gym(
            "obs_dim = 4\nmax_steps = 9\nactions = 3\nlow = [0.0]\nhigh = [1.0]"
        ))
        .contains("env.gym.actions"));
        assert!(err_field("[env]\nname = \"gym:\"").contains("env.name"));
        assert!(err_field(
            &format!("{}\nactions = 2\n", gym("obs_dim = 4\nmax_steps = 9"))
                .replace("[env]\n", "[env]\nfixed_options = true\n")
        )
        .contains("env.fixed_options"));

        let discrete =
            Config::from_toml(&gym("obs_dim = 4\nactions = 2\nmax_steps = 500")).unwrap();
        assert!(!discrete.continuous());
        assert_eq!(discrete.gym_id(), Some("X-v1"));
        assert_eq!(discrete.algo.hidden, Config::default().algo.hidden);
        let boxed = Config::load_for(
            Some(AlgoName::Td3),
            None,
            Some(&gym(
                "obs_dim = 31\nlow = [-1.0, -1.0]\nhigh = [1.0, 1.0]\nmax_steps = 1000",
            )),
        )
        .unwrap();
        assert!(boxed.continuous(), "a box makes it continuous control");
        assert_eq!(
            boxed.algo.hidden,
            vec![400, 300],
            "with the continuous defaults"
        );
        let spec = crate::env::spec(&boxed.env).unwrap();
        assert_eq!(
            (spec.obs_dim, spec.actions.dim(), spec.max_steps),
            (31, 2, 1000)
        );
        assert!(Config::load_for(
            Some(AlgoName::Td3),
            None,
            Some(&gym("obs_dim = 4\nactions = 2\nmax_steps = 9"))
        )
        .unwrap_err()
        .to_string()
        .contains("continuous"));
    }

    #[test]
    fn defaults_are_valid() {
        for a in [
            AlgoName::Optionem,
            AlgoName::Oc,
            AlgoName::Moc,
            AlgoName::Ac,
        ] {
            Config::defaults_for(a)
                .validate()
                .expect("defaults validate");
        }
        for a in [
            AlgoName::Optionem,
            AlgoName::Oc,
            AlgoName::Moc,
            AlgoName::Gem,
            AlgoName::Td3,
        ] {
            Config::defaults_for_env(a, "point-umaze")
                .validate()
                .expect("continuous defaults validate");
        }
        assert_eq!(Config::from_toml("").unwrap(), Config::default());
    }

    #[test]
    fn the_memory_section_picks_the_replan() {
        let c = Config::load(
            None,
            Some("[memory]\nreplan = \"rolling\"\nreplan_slice = 4096"),
        )
        .unwrap();
        assert_eq!(c.memory.replan, ReplanKind::Rolling);
        assert_eq!(c.memory.replan_slice, 4096);
        assert_eq!(
            Config::load(None, None).unwrap().memory.replan,
            ReplanKind::Full
        );
        assert!(err_field("[memory]\nreplan_slice = 0").contains("memory.replan_slice"));
        let e = Config::load(None, Some("[memory]\nreplan = \"sometimes\"")).unwrap_err();
        assert!(e.to_string().contains("rolling"), "{e}");
    }

    #[test]
    fn fixed_options_reach_the_values_alike_everywhere() {
        for algo in [AlgoName::Optionem, AlgoName::Oc, AlgoName::Moc] {
            let mut cfg = Config::defaults_for(algo);
            assert!(!cfg.algo.eta_values);
            cfg.use_fixed_options();
            assert!(cfg.env.fixed_options && cfg.algo.eta_values, "{algo}");
        }
        let mut ac = Config::defaults_for(AlgoName::Ac);
        ac.use_fixed_options();
        assert!(!ac.algo.eta_values);
    }

    #[test]
    fn bad_values_name_their_field() {
        assert!(err_field("[algo]\noptions = 0").contains("algo.options"));
        assert!(err_field("[algo]\nlr_value = -0.1").contains("algo.lr_value"));
        assert!(err_field("[algo]\ngamma = 1.5").contains("algo.gamma"));
        assert!(err_field("[env]\nname = \"pong\"").contains("env.name"));
        assert!(err_field("[algo]\nname = \"dqn\"").contains("dqn"));
        assert!(err_field("[train]\nepisodes = 0").contains("train.episodes"));
        assert!(err_field("[env.four_rooms]\nslip = 2.0").contains("env.four_rooms.slip"));
        assert!(err_field("[algo]\nhidden = [0]").contains("algo.hidden"));
        assert!(err_field("[algo]\ntau = 0.0").contains("algo.tau"));
        assert!(err_field("[algo]\nplanner_lambda = 1.5").contains("algo.planner_lambda"));
        assert!(err_field("[algo]\nplanner = \"best\"").contains("planner"));
    }

    #[test]
    fn unknown_keys_are_rejected_by_name() {
        let e = err_field("[algo]\nlearning_rate = 0.1");
        assert!(e.contains("learning_rate"), "{e}");
        let e = err_field("bogus = 1");
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn load_overlays_toml_on_algorithm_defaults() {
        let cfg = Config::load(Some(AlgoName::Oc), Some("[algo]\nentropy = 0.5")).unwrap();
        assert_eq!(cfg.algo.name, AlgoName::Oc);
        assert_eq!(cfg.algo.entropy, 0.5);
        assert_eq!(
            cfg.algo.lr_value,
            Config::defaults_for(AlgoName::Oc).algo.lr_value
        );
        let cfg = Config::load(None, Some("[algo]\nname = \"ac\"")).unwrap();
        assert_eq!(cfg.num_options(), 1);
        let e = Config::load(None, Some("[train]\nepisodez = 3"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("episodez"), "{e}");
        let e = Config::load(None, Some("[algo]\noptions = 0"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("algo.options"), "{e}");
        let e = Config::load(None, Some("[algo\n")).unwrap_err();
        assert!(matches!(e, ConfigError::Parse(_)));
    }

    #[test]
    fn option_update_settings_are_refused_where_they_do_not_apply() {
        let on = |algo: &str, env: &str, algo_keys: &str| {
            Config::from_toml(&format!(
                "[env]\nname = \"{env}\"\n[algo]\nname = \"{algo}\"\n{algo_keys}"
            ))
        };
        // Continuous MOC exists; η on its value nets does not.
        on("moc", "point-umaze", "eta = 0.3").expect("continuous moc");
        let e = on("moc", "point-umaze", "eta = 0.3\neta_values = true")
            .unwrap_err()
            .to_string();
        assert!(e.contains("algo.eta_values"), "{e}");
        on("moc", "point-umaze", "eta = 0.0\neta_values = true").expect("η = 0 moves nothing");
        // Terminations on the newest transitions: replay learners with options only.
        let recent = "termination_data = \"recent\"";
        on("optionem", "four-rooms", recent).expect("discrete optionem");
        on("oc", "point-wall", recent).expect("continuous oc");
        for (algo, env, why) in [
            ("oc", "four-rooms", "already learns online"),
            ("moc", "four-rooms", "already learns online"),
            ("gem", "point-umaze", "has no terminations"),
        ] {
            let e = on(algo, env, recent).unwrap_err().to_string();
            assert!(
                e.contains("algo.termination_data") && e.contains(why),
                "{e}"
            );
        }
        let e = on(
            "optionem",
            "four-rooms",
            &format!("{recent}\ntermination_window = 0"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("algo.termination_window"), "{e}");
    }

    #[test]
    fn algo_names_parse() {
        assert_eq!(AlgoName::parse("oc").unwrap(), AlgoName::Oc);
        assert!(AlgoName::parse("td4")
            .unwrap_err()
            .to_string()
            .contains("td4"));
    }
}
