//! The memory's bootstrap with continuous actions: what the target nets say a stored next
//! state is worth.

use super::{critic_input, head_actions, ActionBox, Shapes};
use crate::agent::net::{load_into, masked_max};
use crate::agent::net_names::{ALPHA, POLICY, THETA};
use crate::agent::{AgentError, ParamSet};
use crate::config::Config;
use crate::env::ActionSpace;
use crate::nn::{Mlp, MlpSpec, Workspace};
use crate::trajectory::{Bootstrap, BootstrapOut};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Per-thread scratch of [`ContinuousBootstrap`].
struct Scratch {
    ws_q: Workspace,
    ws_v: Workspace,
    ws_pi: Workspace,
    act: Vec<f32>,
    x: Vec<f32>,
    rng: ChaCha8Rng,
}

/// The target nets as the memory sees them, continuous case: the continuation value
/// M_θ′^i(s′, ω, ã) with ã = π_φ′(s′, ω) plus clipped smoothing noise, and the switch value
/// max_ω′ M_α′^i(s′, ω′) (GEM, without options, switches never: its switch value is the
/// continuation value).
pub struct ContinuousBootstrap {
    shapes: Shapes,
    sigma: f32,
    clip: f32,
    version: u64,
    theta: [Mlp; 2],
    alpha: Option<[Mlp; 2]>,
    policy: Mlp,
    scratch: Vec<Scratch>,
}

impl ContinuousBootstrap {
    /// Builds the evaluator from a target set of [`ContinuousLearner::target_params`].
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        actions: &ActionSpace,
        targets: &ParamSet,
    ) -> Result<Self, AgentError> {
        let bounds = ActionBox::new(actions)?;
        let shapes = Shapes::new(cfg, obs_dim, bounds.dim());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut load = |name: &str, spec: &MlpSpec| -> Result<Mlp, AgentError> {
            let mut m = Mlp::new(spec.clone(), &mut rng);
            load_into(&mut m, name, targets.get(name)?)?;
            Ok(m)
        };
        let theta = [load(THETA[0], &shapes.q)?, load(THETA[1], &shapes.q)?];
        let alpha = if cfg.algo.name.has_options() {
            Some([load(ALPHA[0], &shapes.v)?, load(ALPHA[1], &shapes.v)?])
        } else {
            None
        };
        let policy = load(POLICY, &shapes.pi)?;
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .clamp(1, 8);
        let scratch = (0..threads)
            .map(|t| Scratch {
                ws_q: Workspace::new(&shapes.q),
                ws_v: Workspace::new(&shapes.v),
                ws_pi: Workspace::new(&shapes.pi),
                act: Vec::new(),
                x: Vec::new(),
                rng: ChaCha8Rng::seed_from_u64(targets.version ^ (t as u64) << 32),
            })
            .collect();
        Ok(Self {
            sigma: cfg.algo.target_noise,
            clip: cfg.algo.target_noise_clip,
            version: targets.version,
            shapes,
            theta,
            alpha,
            policy,
            scratch,
        })
    }
}

/// Read-only nets of one evaluation slice.
struct Nets<'a> {
    shapes: &'a Shapes,
    sigma: f32,
    clip: f32,
    theta: &'a [Mlp; 2],
    alpha: Option<&'a [Mlp; 2]>,
    policy: &'a Mlp,
}

impl Nets<'_> {
    fn eval(
        &self,
        obs: &[f32],
        options: &[u32],
        masks: &[u64],
        sc: &mut Scratch,
        cont: [&mut [f32]; 2],
        switch: [&mut [f32]; 2],
    ) {
        let n = options.len();
        if n == 0 {
            return;
        }
        let s = self.shapes;
        let pre = self.policy.forward(obs, n, &mut sc.ws_pi);
        head_actions(
            pre,
            options,
            s,
            Some((self.sigma, self.clip, &mut sc.rng)),
            &mut sc.act,
        );
        critic_input(obs, &sc.act, s, &mut sc.x);
        for (i, (c, w)) in cont.into_iter().zip(switch).enumerate() {
            let q = self.theta[i].forward(&sc.x, n, &mut sc.ws_q);
            for j in 0..n {
                c[j] = q[j * s.k + options[j] as usize];
            }
            match self.alpha {
                Some(alpha) => {
                    let v = alpha[i].forward(obs, n, &mut sc.ws_v);
                    for j in 0..n {
                        w[j] = masked_max(&v[j * s.k..(j + 1) * s.k], masks[j]);
                    }
                }
                None => w.copy_from_slice(c),
            }
        }
    }
}

impl Bootstrap for ContinuousBootstrap {
    fn bootstrap(
        &mut self,
        next_obs: &[f32],
        options: &[u32],
        masks: &[u64],
        out: &mut BootstrapOut,
    ) {
        let n = options.len();
        let nets = Nets {
            shapes: &self.shapes,
            sigma: self.sigma,
            clip: self.clip,
            theta: &self.theta,
            alpha: self.alpha.as_ref(),
            policy: &self.policy,
        };
        let d = self.shapes.obs;
        let [c1, c2] = &mut out.cont;
        let [s1, s2] = &mut out.switch;
        let threads = if n >= 2048 { self.scratch.len() } else { 1 };
        if threads == 1 {
            nets.eval(
                next_obs,
                options,
                masks,
                &mut self.scratch[0],
                [&mut c1[..n], &mut c2[..n]],
                [&mut s1[..n], &mut s2[..n]],
            );
            return;
        }
        let per = n.div_ceil(threads);
        std::thread::scope(|scope| {
            let parts = c1
                .chunks_mut(per)
                .zip(c2.chunks_mut(per))
                .zip(s1.chunks_mut(per).zip(s2.chunks_mut(per)))
                .zip(self.scratch.iter_mut())
                .enumerate();
            for (t, (((a1, a2), (b1, b2)), sc)) in parts {
                let lo = t * per;
                let hi = (lo + per).min(n);
                let nets = &nets;
                let obs = &next_obs[lo * d..hi * d];
                let (opts, ms) = (&options[lo..hi], &masks[lo..hi]);
                scope.spawn(move || nets.eval(obs, opts, ms, sc, [a1, a2], [b1, b2]));
            }
        });
    }

    fn version(&self) -> u64 {
        self.version
    }
}
