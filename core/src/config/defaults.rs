//! The defaults: each section's own, and those of an algorithm on an environment (the
//! tuned Four Rooms winners, the continuous-control settings).

use crate::planning::Planner;

use super::{
    AlgoConfig, AlgoName, Config, MemorySection, Optimizer, PolicyGradient, ReplanKind,
    TerminationData, TerminationQ, TerminationV, TrainConfig, TrainOn,
};

impl Default for AlgoConfig {
    fn default() -> Self {
        Self {
            name: AlgoName::Optionem,
            options: 4,
            gamma: 0.99,
            hidden: vec![100],
            layer_norm: false,
            optimizer: Optimizer::Adam,
            lr_value: 1e-3,
            lr_policy: 1e-3,
            lr_termination: 1e-3,
            option_epsilon: 0.05,
            entropy: 0.01,
            deliberation_cost: 0.01,
            temperature: 1.0,
            grad_clip: 10.0,
            batch_size: 32,
            policy_every: 2,
            termination_every: 4,
            replan_every: 200,
            tau: 0.2,
            one_step_floor: true,
            planner: crate::planning::Planner::Max,
            planner_lambda: 0.9,
            expected_arrival: false,
            policy_gradient: PolicyGradient::Expected,
            theta_on: TrainOn::All,
            alpha_on: TrainOn::OptionStarts,
            asymmetric_loss: false,
            eta: 0.0,
            eta_policy: true,
            eta_values: false,
            eta_termination: false,
            termination_q: TerminationQ::Head,
            termination_v: TerminationV::Max,
            termination_optimizer: None,
            termination_bias: 0.0,
            termination_data: TerminationData::Sampled,
            termination_window: 5000,
            exploration_noise: 0.1,
            target_noise: 0.2,
            target_noise_clip: 0.5,
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            episodes: 500,
            learning_starts: 1000,
            memory_capacity: 100_000,
            updates_per_step: 1.0,
            ratio_slack: 64,
            publish_every: 1,
            publish_interval_ms: 150,
            publish_bytes_per_s: 1_000_000,
            publish_bf16: false,
            lock_step: false,
            chunk_len: 1,
        }
    }
}

impl Default for MemorySection {
    fn default() -> Self {
        Self {
            replan: ReplanKind::Full,
            replan_slice: 16_384,
        }
    }
}

impl Config {
    /// The defaults for an algorithm on an environment. Continuous control takes GEM's and
    /// TD3's settings: [400, 300] nets, batch 128, exploration σ 0.1, smoothing σ 0.2 clipped
    /// at 0.5, policy every 2 steps; TD3 moves its targets by τ = 0.005 at each policy step,
    /// the memory-planning algorithms by τ = 0.05 every 20 steps (then re-plan).
    pub fn defaults_for_env(algo: AlgoName, env: &str) -> Self {
        Self::defaults_with(algo, env, Self::is_continuous_env(env))
    }

    /// [`Config::defaults_for_env`] for an environment whose action kind is `continuous`.
    pub(super) fn defaults_with(algo: AlgoName, env: &str, continuous: bool) -> Self {
        // Stage 2 of the tuning ran on Four Rooms only: elsewhere the stage-1 settings.
        let mut cfg = if env == "four-rooms" {
            Self::defaults_for(algo)
        } else {
            Self::stage1_defaults(algo)
        };
        cfg.env.name = env.to_string();
        if continuous {
            let a = &mut cfg.algo;
            // The Four Rooms tuning does not carry over to continuous control.
            let generic = AlgoConfig::default();
            a.entropy = generic.entropy;
            a.temperature = generic.temperature;
            a.eta = generic.eta;
            a.termination_data = generic.termination_data;
            // One termination rule for every continuous algorithm with options, chosen on
            // point-umaze seeds 100–102 (docs/algorithm.md, "Continuous terminations"): the
            // advantage of equations 1 and 3, ξ = 0.1 (the returns here are in the hundreds).
            a.deliberation_cost = 0.1;
            a.termination_q = TerminationQ::Expected;
            a.termination_v = TerminationV::Policy;
            a.alpha_on = generic.alpha_on;
            a.hidden = vec![400, 300];
            a.layer_norm = true;
            a.batch_size = 128;
            a.policy_every = 2;
            a.termination_every = 4;
            a.grad_clip = 0.0;
            a.option_epsilon = 0.05;
            if algo == AlgoName::Moc {
                // Flexible OC's own value for learned options, on the policy gradient.
                a.eta = 0.3;
            }
            match algo {
                AlgoName::Td3 => {
                    a.layer_norm = false;
                    a.replan_every = 2;
                    a.tau = 0.005;
                }
                _ => {
                    a.replan_every = 20;
                    a.tau = 0.05;
                }
            }
            cfg.train.learning_starts = 5000;
            cfg.train.memory_capacity = 100_000;
            cfg.train.episodes = 200;
        }
        cfg
    }

    /// The defaults for an algorithm on Four Rooms: each algorithm's winner of the same tuning
    /// search in two stages (`hec experiment four-rooms --tune`, then `--tune --tune-stage 2`;
    /// seeds 100–115, never the evaluation seeds; docs/algorithm.md has the grids, the budget
    /// and every score): [`Config::stage1_defaults`], then stage 2's keys (the warm-up; for
    /// OptionEM also the replay ratio with its policy and termination periods, the target
    /// cadence and the planner).
    pub fn defaults_for(algo: AlgoName) -> Self {
        let mut cfg = Self::stage1_defaults(algo);
        match algo {
            AlgoName::Optionem => {
                // Stage 2a: 4 updates per step, the policy and termination updates per
                // environment step as before (periods × 4), no warm-up.
                cfg.train.updates_per_step = 4.0;
                cfg.algo.policy_every = 8;
                cfg.algo.termination_every = 16;
                cfg.train.learning_starts = 0;
                // Stage 2b: GEM's cadence (re-plan every 200 updates, τ = 0.633) and its soft
                // horizon average (λ = 0.9) instead of the max.
                cfg.algo.replan_every = 200;
                cfg.algo.tau = 0.633;
                cfg.algo.planner = Planner::Soft;
                cfg.algo.planner_lambda = 0.9;
            }
            // Stage 2a: the warm-up. Option-critic and MOC learn from the first step;
            // actor-critic's random first 1000 steps won narrowly (28.0 against 28.6).
            AlgoName::Oc | AlgoName::Moc => cfg.train.learning_starts = 0,
            AlgoName::Ac => cfg.train.learning_starts = 1000,
            AlgoName::Gem | AlgoName::Td3 => {}
        }
        cfg
    }

    /// The stage-1 winners (and the defaults on every environment but Four Rooms, where
    /// stage 2 was not run): entropy, learning rates, temperature, ξ, the termination
    /// advantage, η and the target period as the first search chose them.
    pub fn stage1_defaults(algo: AlgoName) -> Self {
        let mut cfg = Config::default();
        cfg.algo.name = algo;
        if matches!(
            algo,
            AlgoName::Optionem | AlgoName::Oc | AlgoName::Moc | AlgoName::Ac
        ) {
            // Every discrete winner shares these.
            cfg.algo.entropy = 0.003;
            cfg.algo.temperature = 0.3;
        }
        match algo {
            AlgoName::Optionem => {
                let a = &mut cfg.algo;
                a.deliberation_cost = 0.01;
                a.termination_q = TerminationQ::Expected;
                a.termination_v = TerminationV::Max;
                a.eta = 1.0;
                a.replan_every = 100;
                a.alpha_on = TrainOn::All;
                // The termination ablation after the search (seeds 100–107): terminations on
                // the newest transitions, as option-critic's online ones are.
                a.termination_data = TerminationData::Recent;
            }
            // Online learners: every transition once, in order, from the first step.
            AlgoName::Oc => {
                cfg.train.learning_starts = 0;
                let a = &mut cfg.algo;
                a.deliberation_cost = 0.01;
                a.termination_q = TerminationQ::Head;
                a.termination_v = TerminationV::Policy;
            }
            AlgoName::Moc => {
                cfg.train.learning_starts = 0;
                let a = &mut cfg.algo;
                a.deliberation_cost = 0.01;
                a.termination_q = TerminationQ::Head;
                a.termination_v = TerminationV::Max;
                a.eta = 1.0;
            }
            AlgoName::Ac => {
                cfg.algo.options = 1;
                cfg.train.learning_starts = 0;
            }
            AlgoName::Gem | AlgoName::Td3 => {
                cfg.algo.options = 1;
            }
        }
        cfg
    }
}
