//! Optimisers and parameter-vector arithmetic: Adam, SGD, soft target updates, gradient
//! clipping.

use serde::{Deserialize, Serialize};

/// Adam's hyperparameters.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct AdamConfig {
    /// Learning rate α.
    pub lr: f32,
    /// Decay of the first-moment estimate, β₁.
    pub beta1: f32,
    /// Decay of the second-moment estimate, β₂.
    pub beta2: f32,
    /// Added to √v̂ so that near-zero second moments do not blow up the step, ε.
    pub eps: f32,
}

impl Default for AdamConfig {
    /// PyTorch's defaults: `lr 1e-3, betas (0.9, 0.999), eps 1e-8`.
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam (Kingma & Ba) with bias correction, computed as `torch.optim.Adam` does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// First-moment estimate, one per parameter.
    m: Vec<f32>,
    /// Second-moment estimate, one per parameter.
    v: Vec<f32>,
    /// Steps taken so far.
    t: u64,
    /// Hyperparameters.
    cfg: AdamConfig,
}

impl Adam {
    /// Parameters this optimiser keeps moments for.
    pub fn num_params(&self) -> usize {
        self.m.len()
    }

    /// An optimiser for `num_params` parameters with zeroed moments.
    pub fn new(num_params: usize, cfg: AdamConfig) -> Self {
        Self {
            m: vec![0.0; num_params],
            v: vec![0.0; num_params],
            t: 0,
            cfg,
        }
    }

    /// One update of `params` against `grads` (both of the length given to [`Adam::new`]).
    ///
    /// # Panics
    /// If a length differs from the optimiser's.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        assert_eq!(
            params.len(),
            self.m.len(),
            "Adam::step: {} params for an optimiser of {}",
            params.len(),
            self.m.len()
        );
        assert_eq!(
            grads.len(),
            self.m.len(),
            "Adam::step: {} grads for an optimiser of {}",
            grads.len(),
            self.m.len()
        );
        self.t += 1;
        let k = AdamStep::new(self.cfg, self.t);
        let (m, v) = (&mut self.m[..], &mut self.v[..]);
        #[cfg(target_arch = "x86_64")]
        if super::gemm::best_kernel() == super::gemm::Kernel::Fma {
            // SAFETY: `Kernel::Fma` is only chosen where AVX2 and FMA were detected at run
            // time; the function reads and writes only through the slices it is given.
            #[allow(unsafe_code)]
            unsafe {
                adam_avx2(params, grads, m, v, k)
            };
            return;
        }
        adam_update(params, grads, m, v, k);
    }

    /// Changes the learning rate for later steps (schedules); moments are kept.
    pub fn set_lr(&mut self, lr: f32) {
        self.cfg.lr = lr;
    }

    /// The current hyperparameters.
    pub fn config(&self) -> AdamConfig {
        self.cfg
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.t
    }
}

/// The constants of one Adam step.
#[derive(Clone, Copy)]
struct AdamStep {
    beta1: f32,
    beta2: f32,
    eps: f32,
    /// α / (1 − β₁ᵗ).
    step_size: f32,
    /// 1 / √(1 − β₂ᵗ).
    inv_sqrt_bc2: f32,
}

impl AdamStep {
    /// The constants of step `t` (from 1) with `cfg`.
    fn new(cfg: AdamConfig, t: u64) -> Self {
        // In f64: β^t for t in the millions underflows gracefully there, and the corrections
        // near t = 1 are differences of nearly equal numbers.
        let t = t as f64;
        let bc1 = 1.0 - f64::from(cfg.beta1).powf(t);
        let bc2 = 1.0 - f64::from(cfg.beta2).powf(t);
        Self {
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            eps: cfg.eps,
            step_size: (f64::from(cfg.lr) / bc1) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
        }
    }
}

/// Adam's element-wise update. Inlined into [`adam_avx2`] too, where the same operations in
/// the same order run eight lanes wide: IEEE square roots and divisions are exact and nothing
/// is contracted into fused multiply-adds, so both give the same bits.
#[inline(always)]
fn adam_update(params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep) {
    for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(m).zip(v) {
        *m = k.beta1 * *m + (1.0 - k.beta1) * g;
        *v = k.beta2 * *v + (1.0 - k.beta2) * g * g;
        let denom = v.sqrt() * k.inv_sqrt_bc2 + k.eps;
        *p -= k.step_size * *m / denom;
    }
}

/// [`adam_update`] compiled for AVX2 (8-lane square roots and divisions: about 1.8× the
/// baseline x86-64 build's 4-lane ones on the learner's nets).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn adam_avx2(params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep) {
    adam_update(params, grads, m, v, k);
}

/// Plain gradient descent: `params -= lr * grads`.
///
/// # Panics
/// If the lengths differ.
pub fn sgd_step(params: &mut [f32], grads: &[f32], lr: f32) {
    assert_eq!(
        params.len(),
        grads.len(),
        "sgd_step: {} params, {} grads",
        params.len(),
        grads.len()
    );
    for (p, g) in params.iter_mut().zip(grads) {
        *p -= lr * g;
    }
}

/// Polyak averaging of a target net: `target = tau * online + (1 - tau) * target`.
///
/// # Panics
/// If the lengths differ.
pub fn soft_update(target: &mut [f32], online: &[f32], tau: f32) {
    assert_eq!(
        target.len(),
        online.len(),
        "soft_update: target has {} params, online {}",
        target.len(),
        online.len()
    );
    for (t, o) in target.iter_mut().zip(online) {
        *t = tau * o + (1.0 - tau) * *t;
    }
}

/// Scales `grads` so that their L2 norm is at most `max_norm`, as
/// `torch.nn.utils.clip_grad_norm_`; returns the norm before clipping. A non-finite norm is
/// returned with `grads` untouched, so the caller can skip the step.
pub fn clip_grad_norm(grads: &mut [f32], max_norm: f32) -> f32 {
    // f64 accumulation: f32 sums of ~10⁵ squares lose several digits.
    let norm = grads
        .iter()
        .map(|&g| f64::from(g) * f64::from(g))
        .sum::<f64>()
        .sqrt() as f32;
    if norm.is_finite() && norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for g in grads.iter_mut() {
            *g *= scale;
        }
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    type StepFn<'a> = dyn Fn(&mut [f32], &[f32], &mut [f32], &mut [f32]) + 'a;

    /// The AVX2 build of the update gives the portable build's bits, at lengths around the
    /// vector widths and on gradients from tiny to huge; and `Adam::step` is that update.
    #[test]
    fn the_vectorised_step_gives_the_portable_steps_bits() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let k = AdamStep {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step_size: 3e-4,
            inv_sqrt_bc2: 1.7,
        };
        for n in [1, 3, 7, 8, 9, 15, 16, 17, 31, 64, 1000, 4099] {
            let mut draw = |scale: f32| -> Vec<f32> {
                (0..n)
                    .map(|_| {
                        rng.gen_range(-1.0f32..1.0) * scale * 10f32.powi(rng.gen_range(-20..20))
                    })
                    .collect()
            };
            let (p, g, m) = (draw(1.0), draw(1.0), draw(1e-3));
            let v: Vec<f32> = draw(1e-3).iter().map(|x| x * x).collect();
            let run = |f: &StepFn<'_>| {
                let (mut p, mut m, mut v) = (p.clone(), m.clone(), v.clone());
                f(&mut p, &g, &mut m, &mut v);
                [p, m, v].map(|x| x.iter().map(|y| y.to_bits()).collect::<Vec<_>>())
            };
            let portable = run(&|p, g, m, v| adam_update(p, g, m, v, k));
            #[cfg(target_arch = "x86_64")]
            if crate::nn::gemm::best_kernel() == crate::nn::gemm::Kernel::Fma {
                // SAFETY: AVX2 and FMA were detected.
                #[allow(unsafe_code)]
                let avx = run(&|p, g, m, v| unsafe { adam_avx2(p, g, m, v, k) });
                assert_eq!(avx, portable, "n = {n}");
            }
            // Through the optimiser, at its first step.
            let cfg = AdamConfig::default();
            let mut adam = Adam::new(n, cfg);
            let mut q = p.clone();
            adam.step(&mut q, &g);
            let first = AdamStep::new(cfg, 1);
            let (mut r, mut m0, mut v0) = (p.clone(), vec![0.0; n], vec![0.0; n]);
            adam_update(&mut r, &g, &mut m0, &mut v0, first);
            let bits = |x: &[f32]| x.iter().map(|y| y.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&q), bits(&r), "n = {n}");
        }
    }

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-6 * (1.0 + b.abs())
    }

    #[test]
    fn adam_two_steps_match_hand_computation() {
        let cfg = AdamConfig {
            lr: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let mut adam = Adam::new(2, cfg);
        let mut p = [1.0_f32, -2.0];

        // Step 1, g = (0.5, -1): m = 0.1 g, v = 0.001 g², m̂ = g, v̂ = g², so
        // p -= 0.1 · g / (|g| + 1e-8) = 0.1 · sign(g) (to 1e-8 relative).
        adam.step(&mut p, &[0.5, -1.0]);
        assert!(close(p[0], 0.9), "{}", p[0]);
        assert!(close(p[1], -1.9), "{}", p[1]);

        // Step 2, g = (0.25, 2):
        // m = 0.9·0.05 + 0.1·0.25 = 0.07,  v = 0.999·0.00025 + 0.001·0.0625 = 0.00031225
        // m̂ = 0.07 / 0.19 = 0.368421..., v̂ = 0.00031225 / 0.001999 = 0.156203...
        // p0 = 0.9 - 0.1 · 0.368421 / 0.395225 = 0.806782...
        // m = 0.9·(-0.1) + 0.1·2 = 0.11,  v = 0.999·0.001 + 0.001·4 = 0.004999
        // m̂ = 0.11 / 0.19 = 0.578947..., v̂ = 0.004999 / 0.001999 = 2.500750...
        // p1 = -1.9 - 0.1 · 0.578947 / 1.581376 = -1.936610...
        adam.step(&mut p, &[0.25, 2.0]);
        let expect0 = 0.9 - 0.1 * (0.07 / 0.19) / ((0.000_312_25_f64 / 0.001_999).sqrt() + 1e-8);
        let expect1 = -1.9 - 0.1 * (0.11 / 0.19) / ((0.004_999_f64 / 0.001_999).sqrt() + 1e-8);
        assert!((expect0 - 0.806_782).abs() < 1e-5, "hand value {expect0}");
        assert!((expect1 + 1.936_610).abs() < 1e-5, "hand value {expect1}");
        assert!(close(p[0], expect0 as f32), "{} vs {expect0}", p[0]);
        assert!(close(p[1], expect1 as f32), "{} vs {expect1}", p[1]);
        assert_eq!(adam.steps(), 2);
    }

    #[test]
    fn adam_set_lr_changes_only_the_step_size() {
        let mut a = Adam::new(1, AdamConfig::default());
        let mut b = a.clone();
        b.set_lr(2e-3);
        let (mut pa, mut pb) = ([0.0_f32], [0.0_f32]);
        a.step(&mut pa, &[3.0]);
        b.step(&mut pb, &[3.0]);
        assert!(close(pb[0], 2.0 * pa[0]), "{} vs {}", pb[0], pa[0]);
        assert_eq!(b.config().lr, 2e-3);
    }

    #[test]
    fn adam_survives_long_runs() {
        // β^t underflows to 0 after many steps; the corrections must tend to 1, not NaN.
        let mut adam = Adam::new(1, AdamConfig::default());
        adam.t = 10_000_000;
        let mut p = [1.0_f32];
        adam.step(&mut p, &[1.0]);
        assert!(p[0].is_finite());
    }

    #[test]
    fn sgd_steps_against_the_gradient() {
        let mut p = [1.0_f32, 2.0];
        sgd_step(&mut p, &[0.5, -1.0], 0.1);
        assert_eq!(p, [0.95, 2.1]);
    }

    #[test]
    fn soft_update_blends_and_keeps_endpoints() {
        let online = [1.0_f32, -1.0, 3.0];
        let mut target = [0.0_f32, 1.0, 3.0];
        soft_update(&mut target, &online, 0.25);
        assert_eq!(target, [0.25, 0.5, 3.0]);
        let mut kept = [5.0_f32; 3];
        soft_update(&mut kept, &online, 0.0);
        assert_eq!(kept, [5.0; 3]);
        let mut copied = [5.0_f32; 3];
        soft_update(&mut copied, &online, 1.0);
        assert_eq!(copied, online);
    }

    #[test]
    fn clip_grad_norm_scales_only_above_the_limit() {
        let mut g = [3.0_f32, 4.0];
        assert_eq!(clip_grad_norm(&mut g, 10.0), 5.0);
        assert_eq!(g, [3.0, 4.0]);
        assert_eq!(clip_grad_norm(&mut g, 1.0), 5.0);
        let after = (g[0] * g[0] + g[1] * g[1]).sqrt();
        assert!((after - 1.0).abs() < 1e-5, "{after}");
        assert!((g[0] / g[1] - 0.75).abs() < 1e-6, "direction kept");
        let mut bad = [f32::NAN, 1.0];
        assert!(clip_grad_norm(&mut bad, 1.0).is_nan());
        assert_eq!(bad[1], 1.0);
    }
}
