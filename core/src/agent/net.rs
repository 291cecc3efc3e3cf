//! A trained net: the online MLP, its target copy, Adam, and preallocated buffers, plus the
//! loss gradients the agents share (the averaged regression step, the softmax policy
//! gradients), state save and restore, and parameter loading. The termination gradient is in
//! `multi.rs`.

use super::{AgentError, NamedParams};
use crate::config::{AlgoName, Optimizer};
use crate::nn::{clip_grad_norm, sgd_step, soft_update, Adam, AdamConfig, Mlp, MlpSpec, Workspace};
use rand::Rng;

/// Online net, target net, optimizer and scratch.
pub(crate) struct TrainNet {
    /// Name in parameter sets.
    pub(crate) name: &'static str,
    /// The online net.
    pub(crate) net: Mlp,
    /// The target copy (′).
    pub(crate) target: Mlp,
    /// Adam's state, or None for plain SGD.
    adam: Option<Adam>,
    lr: f32,
    /// Accumulated parameter gradient.
    pub(crate) grad: Vec<f32>,
    /// A second gradient buffer, for a batch split over two threads.
    pub(crate) grad2: Vec<f32>,
    /// Workspace of the main forward pass (the one backward follows).
    pub(crate) ws: Workspace,
    /// Workspace for a second forward pass (next states, targets).
    pub(crate) ws2: Workspace,
    /// dL/d(output) scratch.
    pub(crate) gout: Vec<f32>,
    clip: f32,
}

impl TrainNet {
    pub(crate) fn new(
        name: &'static str,
        spec: MlpSpec,
        opt: (Optimizer, f32),
        clip: f32,
        rng: &mut impl Rng,
    ) -> Self {
        let (optimizer, lr) = opt;
        let net = Mlp::new(spec.clone(), rng);
        let n = net.num_params();
        Self {
            name,
            target: net.clone(),
            adam: (optimizer == Optimizer::Adam).then(|| {
                Adam::new(
                    n,
                    AdamConfig {
                        lr,
                        ..AdamConfig::default()
                    },
                )
            }),
            lr,
            grad: vec![0.0; n],
            grad2: vec![0.0; n],
            ws: Workspace::new(&spec),
            ws2: Workspace::new(&spec),
            gout: Vec::new(),
            clip,
            net,
        }
    }

    /// The termination net of `cfg`: its own optimizer if `algo.termination_optimizer` names
    /// one, `algo.lr_termination`, and `algo.termination_bias` added to every head's initial
    /// logit bias (online and target alike).
    pub(crate) fn termination(
        cfg: &crate::config::Config,
        spec: MlpSpec,
        rng: &mut impl Rng,
    ) -> Self {
        let a = &cfg.algo;
        let opt = a.termination_optimizer.unwrap_or(a.optimizer);
        let mut t = Self::new(
            super::net_names::TERMINATION,
            spec,
            (opt, a.lr_termination),
            a.grad_clip,
            rng,
        );
        if a.termination_bias != 0.0 {
            t.net.shift_output_bias(a.termination_bias);
            t.target.shift_output_bias(a.termination_bias);
        }
        t
    }

    /// Output width.
    pub(crate) fn out_dim(&self) -> usize {
        self.net.spec().output
    }

    /// Zeroes the output-gradient scratch for a batch of `n`.
    pub(crate) fn reset_gout(&mut self, n: usize) {
        self.gout.clear();
        self.gout.resize(n * self.out_dim(), 0.0);
    }

    /// Backward of the last `ws` forward with `gout`, then one clipped optimizer step.
    pub(crate) fn backward_and_step(&mut self) {
        self.grad.fill(0.0);
        self.net
            .backward(&mut self.ws, &self.gout, &mut self.grad, None);
        self.apply_grad();
    }

    /// The regression step of every value net: `gout` holds the loss gradient summed over the
    /// `used` rows that train; it is averaged over them, then backward and one step (nothing
    /// when no row trains).
    pub(crate) fn step_on_mean(&mut self, used: usize) {
        if used > 0 {
            let scale = 1.0 / used as f32;
            self.gout.iter_mut().for_each(|g| *g *= scale);
            self.backward_and_step();
        }
    }

    /// One clipped optimizer step with the gradient in `grad`.
    pub(crate) fn apply_grad(&mut self) {
        if self.clip > 0.0 {
            clip_grad_norm(&mut self.grad, self.clip);
        }
        match self.adam.as_mut() {
            Some(adam) => adam.step(self.net.params_mut(), &self.grad),
            None => sgd_step(self.net.params_mut(), &self.grad, self.lr),
        }
    }

    /// θ′ ← τθ + (1−τ)θ′.
    pub(crate) fn soft_update(&mut self, tau: f32) {
        soft_update(self.target.params_mut(), self.net.params(), tau);
    }

    pub(crate) fn online_params(&self) -> NamedParams {
        NamedParams {
            name: self.name.to_string(),
            params: self.net.params().to_vec(),
        }
    }

    pub(crate) fn target_params(&self) -> NamedParams {
        NamedParams {
            name: self.name.to_string(),
            params: self.target.params().to_vec(),
        }
    }
}

impl TrainNet {
    /// Online, target and optimiser state.
    pub(crate) fn state(&self) -> super::NetState {
        super::NetState {
            name: self.name.to_string(),
            online: self.net.params().to_vec(),
            target: self.target.params().to_vec(),
            adam: self.adam.clone(),
        }
    }

    /// Checks that `s` fits this net (name, lengths, optimiser).
    fn check_state(&self, s: &super::NetState) -> Result<(), AgentError> {
        let n = self.net.num_params();
        let bad = |what: String| Err(AgentError::State(format!("net `{}`: {what}", self.name)));
        if s.name != self.name {
            return bad(format!("saved net is `{}`", s.name));
        }
        if s.online.len() != n || s.target.len() != n {
            return bad(format!(
                "{} parameters, saved {} online and {} target",
                n,
                s.online.len(),
                s.target.len()
            ));
        }
        match (&self.adam, &s.adam) {
            (Some(_), Some(a)) if a.num_params() != n => {
                bad(format!("Adam state for {} parameters", a.num_params()))
            }
            (Some(_), None) | (None, Some(_)) => bad("saved with another optimiser".into()),
            _ => Ok(()),
        }
    }
}

/// The state of a learner made of `nets` (and `rng`).
pub(crate) fn save_state(
    algo: AlgoName,
    steps: u64,
    nets: &[&TrainNet],
    rng: Option<&rand_chacha::ChaCha8Rng>,
) -> super::LearnerState {
    super::LearnerState {
        algo,
        steps,
        nets: nets.iter().map(|n| n.state()).collect(),
        rng: rng.cloned(),
    }
}

/// Loads `state` into `nets` (and `rng`), all checked before anything changes; returns the
/// saved step count.
pub(crate) fn restore_state(
    state: &super::LearnerState,
    algo: AlgoName,
    nets: &mut [&mut TrainNet],
    rng: Option<&mut rand_chacha::ChaCha8Rng>,
) -> Result<u64, AgentError> {
    if state.algo != algo {
        return Err(AgentError::State(format!(
            "saved by `{}`, this learner is `{algo}`",
            state.algo
        )));
    }
    if state.nets.len() != nets.len() {
        return Err(AgentError::State(format!(
            "{} nets saved, this learner has {}",
            state.nets.len(),
            nets.len()
        )));
    }
    for (net, s) in nets.iter().zip(&state.nets) {
        net.check_state(s)?;
    }
    if rng.is_some() != state.rng.is_some() {
        return Err(AgentError::State(
            "random generator saved or missing".into(),
        ));
    }
    for (net, s) in nets.iter_mut().zip(&state.nets) {
        net.net.params_mut().copy_from_slice(&s.online);
        net.target.params_mut().copy_from_slice(&s.target);
        net.adam.clone_from(&s.adam);
        // The moments continue; the learning rate is this run's configuration.
        let lr = net.lr;
        if let Some(a) = &mut net.adam {
            a.set_lr(lr);
        }
    }
    if let (Some(r), Some(saved)) = (rng, &state.rng) {
        r.clone_from(saved);
    }
    Ok(state.steps)
}

/// Loads `params` into `net`, checking the length.
pub(crate) fn load_into(net: &mut Mlp, name: &str, params: &[f32]) -> Result<(), AgentError> {
    if params.len() != net.num_params() {
        return Err(AgentError::ParamLength {
            name: name.to_string(),
            expected: net.num_params(),
            got: params.len(),
        });
    }
    net.params_mut().copy_from_slice(params);
    Ok(())
}

/// Softmax of `logits / temperature` into `probs`.
pub(crate) fn softmax_t(logits: &[f32], temperature: f32, probs: &mut [f32]) {
    let mut m = f32::NEG_INFINITY;
    for &z in logits {
        m = m.max(z / temperature);
    }
    let mut s = 0.0;
    for (p, &z) in probs.iter_mut().zip(logits) {
        *p = (z / temperature - m).exp();
        s += *p;
    }
    for p in probs.iter_mut() {
        *p /= s;
    }
}

/// Σ_a π(a)·q(a) with π = softmax(`logits` / temperature) (equation 1 for one option head);
/// `probs` is scratch of the head's width.
pub(crate) fn expected_value(
    logits: &[f32],
    q: &[f32],
    temperature: f32,
    probs: &mut [f32],
) -> f32 {
    softmax_t(logits, temperature, probs);
    q.iter().zip(probs.iter()).map(|(q, p)| q * p).sum()
}

/// H(π) = −Σ p log p, in nats.
fn entropy_of(probs: &[f32]) -> f32 {
    probs
        .iter()
        .filter(|&&p| p > 0.0)
        .map(|&p| -p * p.ln())
        .sum()
}

/// Gradient of `−log π(a) · advantage − entropy · H(π)` with respect to the logits of one
/// softmax head (π = softmax(z / T)), written into `g`; returns that loss's value (what the
/// learner reports as the policy timescale's loss).
pub(crate) fn policy_gradient(
    logits: &[f32],
    temperature: f32,
    action: usize,
    advantage: f32,
    entropy: f32,
    probs: &mut [f32],
    g: &mut [f32],
) -> f32 {
    softmax_t(logits, temperature, probs);
    let h = entropy_of(probs);
    for (k, (gk, &p)) in g.iter_mut().zip(probs.iter()).enumerate() {
        let onehot = if k == action { 1.0 } else { 0.0 };
        let lp = if p > 0.0 { p.ln() } else { -80.0 };
        // d(−log π(a))/dz_k = p_k − 1[k = a]; d(−H)/dz_k = p_k (log p_k + H).
        *gk = ((p - onehot) * advantage + entropy * p * (lp + h)) / temperature;
    }
    -probs[action].max(1e-30).ln() * advantage - entropy * h
}

/// Gradient of `−Σ_a π(a)·Q(a) − entropy · H(π)` with respect to the logits of one softmax
/// head: the expectation over actions of the sampled policy gradient (the baseline cancels).
/// Returns that loss's value.
pub(crate) fn expected_policy_gradient(
    logits: &[f32],
    temperature: f32,
    q: &[f32],
    entropy: f32,
    probs: &mut [f32],
    g: &mut [f32],
) -> f32 {
    softmax_t(logits, temperature, probs);
    let mean: f32 = probs.iter().zip(q).map(|(p, q)| p * q).sum();
    let h = entropy_of(probs);
    for ((gk, &p), &qk) in g.iter_mut().zip(probs.iter()).zip(q) {
        let lp = if p > 0.0 { p.ln() } else { -80.0 };
        // d(Σ π Q)/dz_k = π_k (Q_k − Σ π Q); d(−H)/dz_k = π_k (log π_k + H).
        *gk = (-p * (qk - mean) + entropy * p * (lp + h)) / temperature;
    }
    -mean - entropy * h
}

/// The weight of a regression error `d` (prediction − target): 1, or with GEM's asymmetric
/// loss 2 for an over-estimate and 0.5 for an under-estimate.
pub(crate) fn loss_weight(asymmetric: bool, d: f32) -> f32 {
    match (asymmetric, d > 0.0) {
        (false, _) => 1.0,
        (true, true) => 2.0,
        (true, false) => 0.5,
    }
}

/// Index of the largest entry of `values` among the options set in `mask` (ties to the
/// lowest index): the greedy option choice of every discrete agent.
pub fn masked_argmax(values: &[f32], mask: u64) -> usize {
    let mut best = None::<(usize, f32)>;
    for (k, &v) in values.iter().enumerate() {
        if k < 64 && mask & (1 << k) != 0 && best.is_none_or(|(_, b)| v > b) {
            best = Some((k, v));
        }
    }
    best.map(|(k, _)| k).unwrap_or(0)
}

/// Largest entry of `values` among the options set in `mask`.
pub(crate) fn masked_max(values: &[f32], mask: u64) -> f32 {
    values[masked_argmax(values, mask)]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Central differences of `loss` at `z` against the analytic gradient `g`.
    fn assert_matches_finite_differences(z: [f32; 4], g: &[f32], loss: impl Fn(&[f32]) -> f32) {
        for k in 0..4 {
            let mut zp = z;
            let mut zm = z;
            zp[k] += 1e-3;
            zm[k] -= 1e-3;
            let fd = (loss(&zp) - loss(&zm)) / 2e-3;
            assert!((fd - g[k]).abs() < 2e-3, "k={k}: fd {fd} vs {}", g[k]);
        }
    }

    #[test]
    fn policy_gradient_matches_finite_differences() {
        let z = [0.3f32, -0.7, 1.1, 0.05];
        let (a, adv, ent, t) = (2usize, 0.8f32, 0.1f32, 0.7f32);
        let loss = |z: &[f32]| {
            let mut p = [0.0; 4];
            softmax_t(z, t, &mut p);
            let h: f32 = -p.iter().map(|&q| q * q.ln()).sum::<f32>();
            -(p[a].ln()) * adv - ent * h
        };
        let mut p = [0.0; 4];
        let mut g = [0.0; 4];
        let reported = policy_gradient(&z, t, a, adv, ent, &mut p, &mut g);
        assert!(
            (reported - loss(&z)).abs() < 1e-6,
            "{reported} vs {}",
            loss(&z)
        );
        assert_matches_finite_differences(z, &g, loss);
    }

    #[test]
    fn expected_policy_gradient_matches_finite_differences() {
        let z = [0.3f32, -0.7, 1.1, 0.05];
        let q = [0.5f32, -0.2, 0.9, 0.1];
        let (ent, t) = (0.1f32, 0.7f32);
        let loss = |z: &[f32]| {
            let mut p = [0.0; 4];
            softmax_t(z, t, &mut p);
            let h: f32 = -p.iter().map(|&x| x * x.ln()).sum::<f32>();
            -p.iter().zip(&q).map(|(p, q)| p * q).sum::<f32>() - ent * h
        };
        let mut p = [0.0; 4];
        let mut g = [0.0; 4];
        let reported = expected_policy_gradient(&z, t, &q, ent, &mut p, &mut g);
        assert!(
            (reported - loss(&z)).abs() < 1e-6,
            "{reported} vs {}",
            loss(&z)
        );
        assert_matches_finite_differences(z, &g, loss);
    }

    #[test]
    fn masked_argmax_respects_mask() {
        let v = [5.0, 1.0, 3.0, 9.0];
        assert_eq!(masked_argmax(&v, 0b1111), 3);
        assert_eq!(masked_argmax(&v, 0b0110), 2);
        assert_eq!(masked_max(&v, 0b0010), 1.0);
    }
}
