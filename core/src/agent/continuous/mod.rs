//! Continuous actions (docs/algorithm.md, "Continuous control"): OptionEM with
//! K deterministic tanh intra-option heads, and on the same nets GEM, continuous
//! option-critic and TD3.
//!
//! Nets (each with a target copy):
//! - `theta1`, `theta2`: M_θ^i(s, a) → K, one head per option; the action enters scaled to
//!   `[−1, 1]` per dimension.
//! - `alpha1`, `alpha2`: M_α^i(s) → K, the option values (algorithms with options only).
//! - `policy`: π_φ(s) → K·|a| pre-activations; the action of option ω is `tanh` of its head,
//!   scaled to the action box.
//! - `termination`: β_η(s) → K logits (algorithms with options only).
//!
//! What the value nets regress to is the algorithm, and each algorithm's step reads top to
//! bottom in its own file:
//! - OptionEM and GEM (`planned.rs`): the planned returns R^i of the memory (twin
//!   cross-estimates, planned with the target nets by [`ContinuousBootstrap`]); GEM is K = 1
//!   with no termination.
//! - TD3 (`td3.rs`): `r + γ·min_i M_θ′^i(s′, ã)`, ã the target action with clipped smoothing
//!   noise.
//! - Option-critic and MOC (`option_critic.rs`): twin i toward `r + γ·U^i(s′, ω)` with the
//!   recorded termination: `M_θ′^i(s′, ω, ã)` if ω goes on, `max_ω′ M_α′^i(s′, ω′)` if it ended
//!   (intra-option Q-learning with the arrival value of the step that happened), from replay.
//!
//! The policy follows ∇_φ M_θ¹(s, ω, π_φ(s, ω)) through the input gradient of M_θ¹ every p
//! steps (DDPG / TD3); the terminations follow the termination gradient every q steps; the
//! targets move by τ every u steps (TD3's defaults: u = p), after which the planning
//! algorithms ask the memory to re-plan.
//!
//! ## Where things live
//!
//! - this file: the learner ([`ContinuousLearner`]): its nets, MOC's weights, the dispatch of
//!   a step to its algorithm and the soft target update; the net shapes every part shares;
//! - `planned.rs`, `td3.rs`, `option_critic.rs`: each algorithm's targets and step;
//! - `values.rs`: the pieces of the value step they share (the twin regressions, the smoothed
//!   target action, the one-step target);
//! - `policy_step.rs`: the deterministic policy gradient;
//! - `terminations.rs`: the termination gradient;
//! - `policy.rs`: acting ([`ContinuousPolicy`]);
//! - `bootstrap.rs`: the memory's bootstrap with the target nets ([`ContinuousBootstrap`]);
//! - `action_box.rs`: the action box ([`ActionBox`]) and the Gaussian draws;
//! - `option_tests.rs`: the tests of the learners with options (the rest are below).

use super::multi::{egreedy_probs, option_weights, Previous};
use super::net::{restore_state, save_state, TrainNet};
use super::window::RecentTerminations;
use super::{
    net_names, AgentError, Checkpoint, DataNeed, Learner, LearnerState, ParamSet, UpdateReport,
};
use crate::config::{AlgoName, Config, TerminationData};
use crate::env::ActionSpace;
use crate::nn::{sigmoid, MlpSpec};
use crate::trajectory::{all_options, Batch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

mod action_box;
mod bootstrap;
mod option_critic;
mod planned;
mod policy;
mod policy_step;
mod td3;
mod terminations;
mod values;

use values::TwinScratch;

pub(crate) use action_box::gaussian;
pub use action_box::ActionBox;
pub use bootstrap::ContinuousBootstrap;
pub use policy::ContinuousPolicy;

/// How the continuous value nets get their regression targets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Targets {
    /// The memory's planned returns R^i (OptionEM, GEM).
    Planned,
    /// One-step TD3 targets with the twin minimum.
    Td3,
    /// One-step intra-option targets per twin (option-critic).
    OneStep,
}

/// Shapes of the continuous nets.
#[derive(Clone, Debug)]
struct Shapes {
    obs: usize,
    act: usize,
    k: usize,
    q: MlpSpec,
    v: MlpSpec,
    pi: MlpSpec,
}

impl Shapes {
    fn new(cfg: &Config, obs: usize, act: usize) -> Self {
        let a = &cfg.algo;
        let k = cfg.num_options();
        Self {
            obs,
            act,
            k,
            q: MlpSpec::multi_head(obs + act, &a.hidden, k, 1, a.layer_norm),
            v: MlpSpec::multi_head(obs, &a.hidden, k, 1, a.layer_norm),
            pi: MlpSpec::multi_head(obs, &a.hidden, k, act, a.layer_norm),
        }
    }
}

/// Writes `[obs_j, unit(a_j)]` rows for a batch.
fn critic_input(obs: &[f32], unit_actions: &[f32], s: &Shapes, out: &mut Vec<f32>) {
    let n = obs.len() / s.obs;
    out.clear();
    out.reserve(n * (s.obs + s.act));
    for j in 0..n {
        out.extend_from_slice(&obs[j * s.obs..(j + 1) * s.obs]);
        out.extend_from_slice(&unit_actions[j * s.act..(j + 1) * s.act]);
    }
}

/// tanh of option `options[j]`'s head for each row, plus clipped noise when `noise` is set:
/// the target actions ã in `[−1, 1]`.
fn head_actions(
    pre: &[f32],
    options: &[u32],
    s: &Shapes,
    noise: Option<(f32, f32, &mut ChaCha8Rng)>,
    out: &mut Vec<f32>,
) {
    let n = options.len();
    out.clear();
    out.resize(n * s.act, 0.0);
    let mut noise = noise;
    for j in 0..n {
        let off = j * s.k * s.act + options[j] as usize * s.act;
        for d in 0..s.act {
            let mut a = pre[off + d].tanh();
            if let Some((sigma, clip, rng)) = noise.as_mut() {
                a += (*sigma * gaussian(*rng)).clamp(-*clip, *clip);
            }
            out[j * s.act + d] = a.clamp(-1.0, 1.0);
        }
    }
}

/// Whether this machine has a second core for the learner's two-way splits (asked once: the
/// standard library reads the cgroup's CPU quota from files on every call).
fn parallel() -> bool {
    static TWO: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *TWO.get_or_init(|| std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2))
}

/// The continuous learner: OptionEM, GEM, option-critic or TD3 (module docs).
pub struct ContinuousLearner {
    cfg: Config,
    algo: AlgoName,
    targets: Targets,
    shapes: Shapes,
    bounds: ActionBox,
    theta: [TrainNet; 2],
    alpha: Option<[TrainNet; 2]>,
    policy: TrainNet,
    termination: Option<TrainNet>,
    rng: ChaCha8Rng,
    steps: u64,
    /// Per-twin scratch of the value step.
    twin_scratch: [TwinScratch; 2],
    x: Vec<f32>,
    y: [Vec<f32>; 2],
    /// The termination batches with `termination_data = "recent"`.
    recent: Option<RecentTerminations>,
}

/// MOC's weights of one batch (n × K each): w(o), and w(o)·ρ(o) with the likelihood ratio of
/// the recorded action under option o's exploration density against the sampled option's.
#[derive(Default)]
struct MultiWeights {
    weights: Vec<f32>,
    weighted_ratios: Vec<f32>,
}

impl ContinuousLearner {
    /// Fresh nets for `obs_dim` observations and the continuous `actions` box.
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        actions: &ActionSpace,
        seed: u64,
    ) -> Result<Self, AgentError> {
        let bounds = ActionBox::new(actions)?;
        let algo = cfg.algo.name;
        let targets = match algo {
            AlgoName::Optionem | AlgoName::Gem => Targets::Planned,
            AlgoName::Td3 => Targets::Td3,
            AlgoName::Oc | AlgoName::Moc => Targets::OneStep,
            AlgoName::Ac => {
                return Err(AgentError::Unsupported {
                    algo: algo.as_str(),
                    space: format!("{actions:?}"),
                })
            }
        };
        let shapes = Shapes::new(cfg, obs_dim, bounds.dim());
        let a = &cfg.algo;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let clip = a.grad_clip;
        let value = (a.optimizer, a.lr_value);
        let theta = [
            TrainNet::new(net_names::THETA[0], shapes.q.clone(), value, clip, &mut rng),
            TrainNet::new(net_names::THETA[1], shapes.q.clone(), value, clip, &mut rng),
        ];
        let options = algo.has_options();
        let alpha = options.then(|| {
            [
                TrainNet::new(net_names::ALPHA[0], shapes.v.clone(), value, clip, &mut rng),
                TrainNet::new(net_names::ALPHA[1], shapes.v.clone(), value, clip, &mut rng),
            ]
        });
        let policy = TrainNet::new(
            net_names::POLICY,
            shapes.pi.clone(),
            (a.optimizer, a.lr_policy),
            clip,
            &mut rng,
        );
        let termination = options.then(|| TrainNet::termination(cfg, shapes.v.clone(), &mut rng));
        Ok(Self {
            cfg: cfg.clone(),
            algo,
            targets,
            shapes,
            bounds,
            theta,
            alpha,
            policy,
            termination,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x007a_46e7),
            steps: 0,
            twin_scratch: Default::default(),
            x: Vec::new(),
            y: Default::default(),
            recent: (options && a.termination_data == TerminationData::Recent)
                .then(|| RecentTerminations::new(a.termination_window, seed)),
        })
    }

    /// Whether η moves `part` (the policy gradient or the terminations).
    fn multi(&self, part: bool) -> bool {
        self.termination.is_some() && self.cfg.algo.eta > 0.0 && part
    }

    /// MOC's weights on batch `b` from the current online nets: π_Ω(·|s) ε-greedy over
    /// M_α¹(s), β(s, ω) for an option that ran into s (the record's OPTION_START says whether ω
    /// was picked at s), and the ratio ρ(o) = N(u; tanh μ_o(s), σ²) / N(u; tanh μ_ω(s), σ²) of
    /// the recorded action u (in the unit box) under each option's Gaussian exploration (the
    /// clipping to the box is ignored).
    fn moc_weights(&mut self, b: &Batch) -> MultiWeights {
        let n = b.len();
        let s = self.shapes.clone();
        let (k, na) = (s.k, s.act);
        let a = &self.cfg.algo;
        let (eta, eps, sigma) = (a.eta, a.option_epsilon, a.exploration_noise);
        let Some((alpha, term)) = self.alpha.as_mut().zip(self.termination.as_mut()) else {
            return MultiWeights::default();
        };
        let values = alpha[0].net.forward(&b.obs, n, &mut alpha[0].ws2).to_vec();
        let betas: Vec<f32> = term
            .net
            .forward(&b.obs, n, &mut term.ws2)
            .iter()
            .map(|&z| sigmoid(z))
            .collect();
        let pre = self.policy.net.forward(&b.obs, n, &mut self.policy.ws2);
        let mut m = MultiWeights {
            weights: vec![0.0; n * k],
            weighted_ratios: vec![0.0; n * k],
        };
        let (mut pi, mut u, mut d2) = (vec![0.0; k], vec![0.0; na], vec![0.0; k]);
        for j in 0..n {
            let o = b.options[j] as usize;
            egreedy_probs(&values[j * k..(j + 1) * k], all_options(k), eps, &mut pi);
            let prev = Previous::from_record(b.flags[j], o, || betas[j * k + o]);
            let w = &mut m.weights[j * k..(j + 1) * k];
            option_weights(eta, o, prev, &pi, w);
            self.bounds.to_unit(b.action_of(j), &mut u);
            for (c, d) in d2.iter_mut().enumerate() {
                let off = j * k * na + c * na;
                *d = (0..na).map(|i| (u[i] - pre[off + i].tanh()).powi(2)).sum();
            }
            for c in 0..k {
                let rho = if c == o {
                    1.0
                } else if sigma > 0.0 {
                    (-(d2[c] - d2[o]) / (2.0 * sigma * sigma)).exp()
                } else {
                    0.0
                };
                m.weighted_ratios[j * k + c] = w[c] * rho;
            }
        }
        m
    }

    /// Every u steps, every target net moves by τ toward its online net; returns whether they
    /// moved.
    fn move_targets(&mut self) -> bool {
        let a = &self.cfg.algo;
        let (u, tau) = (a.replan_every as u64, a.tau);
        let moved = self.steps.is_multiple_of(u);
        if moved {
            for tn in self.nets_mut() {
                tn.soft_update(tau);
            }
        }
        moved
    }

    fn nets(&self) -> Vec<&TrainNet> {
        let mut v: Vec<&TrainNet> = self.theta.iter().collect();
        if let Some(a) = &self.alpha {
            v.extend(a.iter());
        }
        v.push(&self.policy);
        if let Some(t) = &self.termination {
            v.push(t);
        }
        v
    }

    fn nets_mut(&mut self) -> Vec<&mut TrainNet> {
        let mut v: Vec<&mut TrainNet> = self.theta.iter_mut().collect();
        if let Some(a) = self.alpha.as_mut() {
            v.extend(a.iter_mut());
        }
        v.push(&mut self.policy);
        if let Some(t) = self.termination.as_mut() {
            v.push(t);
        }
        v
    }
}

impl Learner for ContinuousLearner {
    fn need(&self) -> DataNeed {
        DataNeed::Sampled {
            batch: self.cfg.algo.batch_size,
            batches: if self.targets == Targets::Td3 { 1 } else { 2 },
            recent: self.recent.is_some(),
        }
    }

    fn update(&mut self, data: &[Batch]) -> UpdateReport {
        match self.targets {
            Targets::Planned => self.planned_update(data),
            Targets::Td3 => self.td3_update(data.first().expect("expected 1 batch")),
            Targets::OneStep => self.option_critic_update(data),
        }
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn acting_params(&self) -> ParamSet {
        let mut nets = vec![self.policy.online_params()];
        if let Some(alpha) = &self.alpha {
            let mut value = alpha[0].online_params();
            value.name = net_names::OPTION_VALUE.into();
            nets.push(value);
        }
        if let Some(t) = &self.termination {
            nets.push(t.online_params());
        }
        ParamSet {
            version: self.steps,
            nets,
        }
    }

    fn target_params(&self) -> Option<ParamSet> {
        (self.targets == Targets::Planned).then(|| ParamSet {
            version: self.steps,
            nets: self.nets().iter().map(|t| t.target_params()).collect(),
        })
    }

    fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            algo: self.algo,
            steps: self.steps,
            online: ParamSet {
                version: self.steps,
                nets: self.nets().iter().map(|t| t.online_params()).collect(),
            },
            targets: ParamSet {
                version: self.steps,
                nets: self.nets().iter().map(|t| t.target_params()).collect(),
            },
        }
    }

    fn state(&self) -> LearnerState {
        save_state(self.algo, self.steps, &self.nets(), Some(&self.rng))
    }

    fn restore(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        let algo = self.algo;
        let mut rng = self.rng.clone();
        let steps = {
            let mut nets = self.nets_mut();
            restore_state(state, algo, &mut nets, Some(&mut rng))?
        };
        self.rng = rng;
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Policy;
    use crate::nn::Workspace;
    use crate::trajectory::OPTION_START;
    use crate::trajectory::{Bootstrap, BootstrapOut};
    use crate::trajectory::{SWITCHED, TERMINAL};
    use rand::Rng;

    fn cfg(algo: AlgoName, k: usize) -> Config {
        let mut c = Config::defaults_for_env(algo, "point-umaze");
        c.algo.options = k;
        c.algo.hidden = vec![16, 16];
        c.algo.batch_size = 8;
        c
    }

    fn space() -> ActionSpace {
        ActionSpace::Continuous {
            low: vec![-1.0, -0.25],
            high: vec![1.0, 0.25],
        }
    }

    fn batch(n: usize, obs: usize, k: usize, seed: u64) -> Batch {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut b = Batch {
            obs_dim: obs,
            action_dim: 2,
            ..Batch::default()
        };
        for j in 0..n {
            for _ in 0..obs {
                b.obs.push(rng.gen_range(-1.0..1.0));
                b.next_obs.push(rng.gen_range(-1.0..1.0));
            }
            b.actions.push(rng.gen_range(-1.0..1.0));
            b.actions.push(rng.gen_range(-0.25..0.25));
            b.rewards.push(rng.gen_range(-1.0..0.0));
            b.options.push((j % k) as u32);
            b.next_options.push((j % k) as u32);
            b.next_masks.push(all_options(k));
            b.flags.push(if j % 3 == 0 { OPTION_START } else { 0 });
            b.r1.push(rng.gen_range(-5.0..0.0));
            b.r2.push(rng.gen_range(-5.0..0.0));
            b.planned_with.push(1);
        }
        b
    }

    #[test]
    fn action_box_round_trips_and_clamps() {
        let bx = ActionBox::new(&space()).unwrap();
        let mut u = [0.0; 2];
        let mut a = [0.0; 2];
        bx.to_unit(&[0.5, -0.125], &mut u);
        assert_eq!(u, [0.5, -0.5]);
        bx.from_unit(&u, &mut a);
        assert_eq!(a, [0.5, -0.125]);
        bx.to_unit(&[3.0, -3.0], &mut u);
        assert_eq!(u, [1.0, -1.0]);
        assert!(ActionBox::new(&ActionSpace::Discrete(4)).is_err());
        assert!(ActionBox::new(&ActionSpace::Continuous {
            low: vec![1.0],
            high: vec![1.0]
        })
        .is_err());
    }

    /// The policy step's gradient, checked against central differences of the loss
    /// −mean_j M_θ¹(s_j, ω_j, tanh(π_φ(s_j)_ω_j)) in the policy's parameters.
    #[test]
    fn deterministic_policy_gradient_matches_finite_differences() {
        let c = cfg(AlgoName::Optionem, 3);
        let mut l = ContinuousLearner::new(&c, 5, &space(), 1).unwrap();
        // 40 rows: on two cores the step splits them over two threads.
        let b = batch(40, 5, 3, 2);
        let s = l.shapes.clone();
        let loss = |l: &mut ContinuousLearner, params: &[f32]| -> f32 {
            let mut pol = l.policy.net.clone();
            pol.params_mut().copy_from_slice(params);
            let mut ws = Workspace::new(&s.pi);
            let pre = pol.forward(&b.obs, b.len(), &mut ws).to_vec();
            let mut act = Vec::new();
            head_actions(&pre, &b.options, &s, None, &mut act);
            let mut x = Vec::new();
            critic_input(&b.obs, &act, &s, &mut x);
            let mut wq = Workspace::new(&s.q);
            let q = l.theta[0].net.forward(&x, b.len(), &mut wq);
            -(0..b.len())
                .map(|j| q[j * s.k + b.options[j] as usize])
                .sum::<f32>()
                / b.len() as f32
        };
        // The analytic gradient: what policy_step leaves in policy.grad (before its step).
        let before = l.policy.net.params().to_vec();
        let mut probe = ContinuousLearner::new(&c, 5, &space(), 1).unwrap();
        probe.policy_step(&b);
        let grad = probe.policy.grad.clone();
        let mut checked = 0;
        for p in (0..before.len()).step_by(before.len() / 40 + 1) {
            let mut plus = before.clone();
            let mut minus = before.clone();
            plus[p] += 1e-2;
            minus[p] -= 1e-2;
            let fd = (loss(&mut l, &plus) - loss(&mut l, &minus)) / 2e-2;
            let tol = 2e-3 + 0.05 * fd.abs().max(grad[p].abs());
            assert!(
                (fd - grad[p]).abs() < tol,
                "param {p}: fd {fd} vs {}",
                grad[p]
            );
            checked += 1;
        }
        assert!(checked >= 20);
        assert!(grad.iter().any(|g| g.abs() > 1e-5), "a non-zero gradient");
    }

    #[test]
    fn planned_value_step_moves_theta_toward_the_returns() {
        let c = cfg(AlgoName::Optionem, 2);
        let mut l = ContinuousLearner::new(&c, 5, &space(), 3).unwrap();
        let b = batch(32, 5, 2, 4);
        let first = l.update(&[b.clone(), b.clone()]).value_loss;
        let mut last = first;
        for _ in 0..300 {
            last = l.update(&[b.clone(), b.clone()]).value_loss;
        }
        assert!(last < first * 0.2, "loss {first} -> {last}");
    }

    #[test]
    fn td3_targets_use_the_twin_minimum_and_stop_at_terminals() {
        let c = cfg(AlgoName::Td3, 1);
        let mut l = ContinuousLearner::new(&c, 5, &space(), 5).unwrap();
        let mut b = batch(8, 5, 1, 6);
        b.flags[0] = TERMINAL;
        l.cfg.algo.target_noise = 0.0;
        l.td3_targets(&b);
        let y = l.y[0].clone();
        assert_eq!(y[0], b.rewards[0], "no bootstrap past a terminal");
        // Recompute by hand: min over the target twins at the target action.
        let s = l.shapes.clone();
        let mut ws = Workspace::new(&s.pi);
        let pre = l.policy.target.forward(&b.next_obs, 8, &mut ws).to_vec();
        let mut act = Vec::new();
        head_actions(&pre, &b.options, &s, None, &mut act);
        let mut x = Vec::new();
        critic_input(&b.next_obs, &act, &s, &mut x);
        let mut wq = Workspace::new(&s.q);
        let q1 = l.theta[0].target.forward(&x, 8, &mut wq).to_vec();
        let q2 = l.theta[1].target.forward(&x, 8, &mut wq).to_vec();
        for j in 1..8 {
            let want = b.rewards[j] + c.algo.gamma * q1[j].min(q2[j]);
            assert!((y[j] - want).abs() < 1e-5, "{j}: {} vs {want}", y[j]);
        }
        assert!(l.target_params().is_none(), "TD3 does not plan");
        assert_eq!(
            l.need(),
            DataNeed::Sampled {
                batch: 8,
                batches: 1,
                recent: false
            }
        );
    }

    #[test]
    fn option_critic_targets_follow_the_recorded_termination() {
        let mut c = cfg(AlgoName::Oc, 3);
        c.algo.target_noise = 0.0;
        let mut l = ContinuousLearner::new(&c, 5, &space(), 13).unwrap();
        let mut b = batch(9, 5, 3, 14);
        b.flags = vec![0, SWITCHED, TERMINAL, 0, SWITCHED, 0, 0, SWITCHED, TERMINAL];
        let s = l.shapes.clone();
        for twin in 0..2 {
            l.option_critic_targets(twin, &b);
            let mut ws = Workspace::new(&s.pi);
            let pre = l.policy.target.forward(&b.next_obs, 9, &mut ws).to_vec();
            let mut act = Vec::new();
            head_actions(&pre, &b.options, &s, None, &mut act);
            let mut x = Vec::new();
            critic_input(&b.next_obs, &act, &s, &mut x);
            let mut wq = Workspace::new(&s.q);
            let q = l.theta[twin].target.forward(&x, 9, &mut wq).to_vec();
            let mut wv = Workspace::new(&s.v);
            let alpha = l.alpha.as_ref().unwrap();
            let v = alpha[twin].target.forward(&b.next_obs, 9, &mut wv).to_vec();
            for j in 0..9 {
                let boot = match b.flags[j] {
                    TERMINAL => 0.0,
                    SWITCHED => v[j * 3..j * 3 + 3].iter().copied().fold(f32::MIN, f32::max),
                    _ => q[j * 3 + b.options[j] as usize],
                };
                let want = b.rewards[j] + c.algo.gamma * boot;
                assert!(
                    (l.y[twin][j] - want).abs() < 1e-5,
                    "twin {twin}, {j}: {} vs {want}",
                    l.y[twin][j]
                );
            }
        }
        assert!(l.target_params().is_none(), "one-step targets: no planning");
    }

    /// One termination step on a single transition moves β(s′, ω) down where ω is within ξ of
    /// the best option at s′ and up where it is worse (descending β·(A_Ω + ξ)).
    #[test]
    fn termination_step_raises_beta_where_the_option_is_worse() {
        // The head-and-max advantage, which this test computes by hand.
        let mut c = cfg(AlgoName::Optionem, 3);
        c.algo.termination_q = crate::config::TerminationQ::Head;
        c.algo.termination_v = crate::config::TerminationV::Max;
        let xi = c.algo.deliberation_cost;
        let (mut up, mut down) = (0, 0);
        for seed in 0..12 {
            let mut l = ContinuousLearner::new(&c, 5, &space(), 20 + seed).unwrap();
            let b = batch(1, 5, 3, 40 + seed);
            let s = l.shapes.clone();
            let mut wv = Workspace::new(&s.v);
            let alpha = l.alpha.as_ref().unwrap();
            let v = alpha[0].net.forward(&b.next_obs, 1, &mut wv).to_vec();
            let o = b.options[0] as usize;
            let adv = v[o] - v.iter().copied().fold(f32::MIN, f32::max);
            let term = l.termination.as_mut().unwrap();
            let beta = |t: &TrainNet| {
                let mut w = Workspace::new(&s.v);
                sigmoid(t.net.forward(&b.next_obs, 1, &mut w)[o])
            };
            let before = beta(term);
            let _ = term;
            l.termination_step(&b, None);
            let after = beta(l.termination.as_ref().unwrap());
            if adv + xi > 0.0 {
                assert!(after < before, "seed {seed}: A+ξ = {} > 0", adv + xi);
                down += 1;
            } else {
                assert!(after > before, "seed {seed}: A+ξ = {} < 0", adv + xi);
                up += 1;
            }
        }
        assert!(up > 0 && down > 0, "both cases seen: {up} up, {down} down");
    }

    #[test]
    fn gem_has_no_options_and_its_bootstrap_never_switches() {
        let c = cfg(AlgoName::Gem, 4);
        assert_eq!(c.num_options(), 1);
        let l = ContinuousLearner::new(&c, 5, &space(), 7).unwrap();
        let names: Vec<String> = l.acting_params().nets.into_iter().map(|n| n.name).collect();
        assert_eq!(names, ["policy"]);
        let targets = l.target_params().unwrap();
        let mut boot = ContinuousBootstrap::new(&c, 5, &space(), &targets).unwrap();
        let b = batch(10, 5, 1, 8);
        let mut out = BootstrapOut::default();
        out.reset(10, false);
        boot.bootstrap(&b.next_obs, &b.options, &b.next_masks, &mut out);
        assert_eq!(out.cont[0], out.switch[0]);
        assert_ne!(out.cont[0], out.cont[1], "two twins, two estimates");
        let mut p = ContinuousPolicy::new(&c, 5, &space()).unwrap();
        p.load(&l.acting_params()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(p.choose_option(&b.obs[..5], &mut rng), 0);
        assert!(!p.terminates(&b.obs[..5], 0, &mut rng));
    }

    #[test]
    fn bootstrap_threads_agree_with_one_thread_without_noise() {
        let mut c = cfg(AlgoName::Optionem, 3);
        c.algo.target_noise = 0.0;
        let l = ContinuousLearner::new(&c, 5, &space(), 9).unwrap();
        let targets = l.target_params().unwrap();
        let mut boot = ContinuousBootstrap::new(&c, 5, &space(), &targets).unwrap();
        let b = batch(3000, 5, 3, 10);
        let mut big = BootstrapOut::default();
        big.reset(3000, false);
        boot.bootstrap(&b.next_obs, &b.options, &b.next_masks, &mut big);
        for lo in [0usize, 1500, 2990] {
            let hi = (lo + 10).min(3000);
            let mut small = BootstrapOut::default();
            small.reset(hi - lo, false);
            boot.bootstrap(
                &b.next_obs[lo * 5..hi * 5],
                &b.options[lo..hi],
                &b.next_masks[lo..hi],
                &mut small,
            );
            for i in 0..2 {
                for j in 0..hi - lo {
                    assert!((small.cont[i][j] - big.cont[i][lo + j]).abs() < 1e-5);
                    assert!((small.switch[i][j] - big.switch[i][lo + j]).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn acting_stays_in_the_box_and_loads_the_learners_nets() {
        let c = cfg(AlgoName::Optionem, 4);
        let l = ContinuousLearner::new(&c, 5, &space(), 11).unwrap();
        let mut p = ContinuousPolicy::new(&c, 5, &space()).unwrap();
        p.load(&l.acting_params()).unwrap();
        assert_eq!(p.version(), 0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let obs = [0.3, -0.2, 0.1, 0.0, 0.5];
        let mut a = [0.0; 2];
        for _ in 0..200 {
            let o = p.choose_option(&obs, &mut rng);
            assert!(o < 4);
            p.act(&obs, o, &mut rng, &mut a);
            assert!(a[0].abs() <= 1.0 && a[1].abs() <= 0.25, "{a:?}");
        }
        let mut wrong = l.acting_params();
        wrong.nets[0].params.pop();
        assert!(p.load(&wrong).is_err());
    }
}

#[cfg(test)]
mod option_tests;
