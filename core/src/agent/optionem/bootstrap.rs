//! The memory's bootstrap with discrete actions: what OptionEM's target nets say a stored
//! next state is worth, going on with its option and switching.

use crate::agent::net::{load_into, masked_max, softmax_t};
use crate::agent::net_names;
use crate::agent::{AgentError, ParamSet};
use crate::config::Config;
use crate::env::FixedOptions;
use crate::nn::{sigmoid, Mlp, MlpSpec, Workspace};
use crate::trajectory::{Bootstrap, BootstrapOut};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Per-thread scratch of the bootstrap evaluation.
struct EvalScratch {
    ws_q: Workspace,
    ws_v: Workspace,
    ws_p: Workspace,
    probs: Vec<f32>,
}

/// The target nets as the memory sees them: continuation and switch values of next states.
pub struct DiscreteBootstrap {
    k: usize,
    actions: usize,
    obs_dim: usize,
    temperature: f32,
    expected: bool,
    version: u64,
    theta: [Mlp; 2],
    alpha: [Mlp; 2],
    policy: Mlp,
    termination: Mlp,
    fixed: Option<Arc<dyn FixedOptions>>,
    scratch: Vec<EvalScratch>,
}

impl DiscreteBootstrap {
    /// Builds the evaluator from a target parameter set of [`OptionEm::target_params`].
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        actions: usize,
        fixed: Option<Arc<dyn FixedOptions>>,
        targets: &ParamSet,
    ) -> Result<Self, AgentError> {
        let a = &cfg.algo;
        let k = cfg.num_options();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let q_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, actions, a.layer_norm);
        let v_spec = MlpSpec::multi_head(obs_dim, &a.hidden, k, 1, a.layer_norm);
        let mut load = |name: &str, spec: &MlpSpec| -> Result<Mlp, AgentError> {
            let mut m = Mlp::new(spec.clone(), &mut rng);
            load_into(&mut m, name, targets.get(name)?)?;
            Ok(m)
        };
        let theta = [
            load(net_names::THETA[0], &q_spec)?,
            load(net_names::THETA[1], &q_spec)?,
        ];
        let alpha = [
            load(net_names::ALPHA[0], &v_spec)?,
            load(net_names::ALPHA[1], &v_spec)?,
        ];
        let policy = load(net_names::POLICY, &q_spec)?;
        let termination = load(net_names::TERMINATION, &v_spec)?;
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .clamp(1, 8);
        let scratch = (0..threads)
            .map(|_| EvalScratch {
                ws_q: Workspace::new(&q_spec),
                ws_v: Workspace::new(&v_spec),
                ws_p: Workspace::new(&q_spec),
                probs: vec![0.0; actions],
            })
            .collect();
        Ok(Self {
            k,
            actions,
            obs_dim,
            temperature: a.temperature,
            expected: a.expected_arrival,
            version: targets.version,
            theta,
            alpha,
            policy,
            termination,
            fixed,
            scratch,
        })
    }
}

/// Shared, read-only view of the target nets for one evaluation slice.
struct EvalNets<'a> {
    k: usize,
    actions: usize,
    temperature: f32,
    expected: bool,
    theta: &'a [Mlp; 2],
    alpha: &'a [Mlp; 2],
    policy: &'a Mlp,
    termination: &'a Mlp,
    fixed: Option<&'a dyn FixedOptions>,
}

/// Output slices of one evaluation slice.
struct EvalOut<'a> {
    cont: [&'a mut [f32]; 2],
    switch: [&'a mut [f32]; 2],
    beta: &'a mut [f32],
}

impl EvalNets<'_> {
    fn eval(
        &self,
        obs: &[f32],
        options: &[u32],
        masks: &[u64],
        s: &mut EvalScratch,
        out: EvalOut<'_>,
    ) {
        let n = options.len();
        if n == 0 {
            return;
        }
        let (k, na) = (self.k, self.actions);
        let obs_dim = obs.len() / n;
        let EvalOut { cont, switch, beta } = out;
        // π′(·|s′, ω) once, shared by both twins.
        let mut probs_all = Vec::new();
        if self.fixed.is_none() {
            let logits = self.policy.forward(obs, n, &mut s.ws_p);
            probs_all.resize(n * na, 0.0);
            for j in 0..n {
                let off = j * k * na + options[j] as usize * na;
                softmax_t(&logits[off..off + na], self.temperature, &mut s.probs);
                probs_all[j * na..(j + 1) * na].copy_from_slice(&s.probs);
            }
        }
        for (i, (c_out, s_out)) in cont.into_iter().zip(switch).enumerate() {
            let q = self.theta[i].forward(obs, n, &mut s.ws_q);
            for j in 0..n {
                let o = options[j] as usize;
                let row = &q[j * k * na + o * na..j * k * na + (o + 1) * na];
                c_out[j] = match self.fixed {
                    Some(f) => row[f.action(o, &obs[j * obs_dim..(j + 1) * obs_dim])],
                    None => row
                        .iter()
                        .zip(&probs_all[j * na..(j + 1) * na])
                        .map(|(q, p)| q * p)
                        .sum(),
                };
            }
            let v = self.alpha[i].forward(obs, n, &mut s.ws_v);
            for j in 0..n {
                s_out[j] = masked_max(&v[j * k..(j + 1) * k], masks[j]);
            }
        }
        if self.expected && !beta.is_empty() {
            match self.fixed {
                Some(f) => {
                    for j in 0..n {
                        beta[j] = f
                            .termination(options[j] as usize, &obs[j * obs_dim..(j + 1) * obs_dim]);
                    }
                }
                None => {
                    let logits = self.termination.forward(obs, n, &mut s.ws_v);
                    for j in 0..n {
                        beta[j] = sigmoid(logits[j * k + options[j] as usize]);
                    }
                }
            }
        }
    }
}

impl Bootstrap for DiscreteBootstrap {
    fn bootstrap(
        &mut self,
        next_obs: &[f32],
        options: &[u32],
        masks: &[u64],
        out: &mut BootstrapOut,
    ) {
        let n = options.len();
        let nets = EvalNets {
            k: self.k,
            actions: self.actions,
            temperature: self.temperature,
            expected: self.expected,
            theta: &self.theta,
            alpha: &self.alpha,
            policy: &self.policy,
            termination: &self.termination,
            fixed: self.fixed.as_deref(),
        };
        let d = self.obs_dim;
        // Small batches (one inserted chunk) stay on this thread; large ones (a re-plan of the
        // whole memory) are split across the cores.
        let threads = if n >= 2048 { self.scratch.len() } else { 1 };
        let per = n.div_ceil(threads.max(1)).max(1);
        let [c1, c2] = &mut out.cont;
        let [s1, s2] = &mut out.switch;
        let beta_len = out.beta.len();
        let beta: &mut [f32] = &mut out.beta;
        if threads == 1 {
            let (b, _) = beta.split_at_mut(beta_len.min(n));
            nets.eval(
                next_obs,
                options,
                masks,
                &mut self.scratch[0],
                EvalOut {
                    cont: [c1.as_mut_slice(), c2.as_mut_slice()],
                    switch: [s1.as_mut_slice(), s2.as_mut_slice()],
                    beta: b,
                },
            );
            return;
        }
        std::thread::scope(|scope| {
            let mut c1 = c1.chunks_mut(per);
            let mut c2 = c2.chunks_mut(per);
            let mut s1 = s1.chunks_mut(per);
            let mut s2 = s2.chunks_mut(per);
            let mut bs: Vec<&mut [f32]> = if beta_len > 0 {
                beta.chunks_mut(per).collect()
            } else {
                Vec::new()
            };
            bs.reverse();
            for (t, scratch) in self.scratch.iter_mut().enumerate() {
                let lo = t * per;
                if lo >= n {
                    break;
                }
                let hi = (lo + per).min(n);
                let (Some(a1), Some(a2), Some(b1), Some(b2)) =
                    (c1.next(), c2.next(), s1.next(), s2.next())
                else {
                    break;
                };
                let b = bs.pop().unwrap_or_default();
                let nets = &nets;
                let obs = &next_obs[lo * d..hi * d];
                let opts = &options[lo..hi];
                let ms = &masks[lo..hi];
                scope.spawn(move || {
                    nets.eval(
                        obs,
                        opts,
                        ms,
                        scratch,
                        EvalOut {
                            cont: [a1, a2],
                            switch: [b1, b2],
                            beta: b,
                        },
                    );
                });
            }
        });
    }

    fn wants_beta(&self) -> bool {
        self.expected
    }

    fn version(&self) -> u64 {
        self.version
    }
}
