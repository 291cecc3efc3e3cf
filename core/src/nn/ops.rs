//! Numerically stable elementwise and normalising functions used by policies and critics.

/// The largest entry, or `-inf` for an empty slice or one of only `-inf` (NaN ignored).
fn max(x: &[f32]) -> f32 {
    x.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}

/// Softmax over `x`, in place. Shifted by the maximum so that large logits cannot overflow;
/// if every entry is `-inf` (no option available) the result is uniform.
pub fn softmax_in_place(x: &mut [f32]) {
    let m = max(x);
    if m == f32::NEG_INFINITY {
        let n = x.len() as f32;
        x.fill(1.0 / n);
        return;
    }
    let mut sum = 0.0;
    for v in x.iter_mut() {
        *v = (*v - m).exp();
        sum += *v;
    }
    // sum ≥ 1: the maximum contributes exp(0).
    let inv = 1.0 / sum;
    for v in x.iter_mut() {
        *v *= inv;
    }
}

/// `out = log(softmax(x))`, computed as `x - max - log Σ exp(x - max)` so that neither large
/// nor very negative logits lose precision. If every entry is `-inf` the result is uniform,
/// `-ln n`, matching [`softmax_in_place`].
///
/// # Panics
/// If `out` and `x` differ in length.
pub fn log_softmax(x: &[f32], out: &mut [f32]) {
    assert_eq!(
        x.len(),
        out.len(),
        "log_softmax: input has {} entries, output {}",
        x.len(),
        out.len()
    );
    let m = max(x);
    if m == f32::NEG_INFINITY {
        out.fill(-(x.len() as f32).ln());
        return;
    }
    let sum: f32 = x.iter().map(|&v| (v - m).exp()).sum();
    let shift = m + sum.ln();
    for (o, &v) in out.iter_mut().zip(x) {
        *o = v - shift;
    }
}

/// The logistic function `1 / (1 + e^-x)`, evaluated so that `exp` never overflows.
pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn softmax_is_stable_on_large_inputs() {
        let mut x = [1000.0_f32, 1001.0, 999.0, -1000.0];
        softmax_in_place(&mut x);
        assert!(x.iter().all(|v| v.is_finite()));
        let e = [(-1.0_f32).exp(), 1.0, (-2.0_f32).exp()];
        let z: f32 = e.iter().sum();
        for (got, want) in x.iter().zip(e.iter().map(|v| v / z)) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert_eq!(x[3], 0.0);
    }

    #[test]
    fn log_softmax_is_stable_on_large_inputs() {
        let x = [1000.0_f32, 1001.0, -1000.0];
        let mut out = [0.0; 3];
        log_softmax(&x, &mut out);
        let lse = 1001.0 + (1.0 + (-1.0_f32).exp()).ln();
        assert!((out[0] - (1000.0 - lse)).abs() < 1e-4, "{}", out[0]);
        assert!((out[1] - (1001.0 - lse)).abs() < 1e-4, "{}", out[1]);
        // A naive log(softmax) would give -inf here.
        assert!((out[2] - (-1000.0 - lse)).abs() < 1e-3, "{}", out[2]);
    }

    #[test]
    fn all_masked_logits_give_a_uniform_distribution() {
        let mut x = [f32::NEG_INFINITY; 4];
        softmax_in_place(&mut x);
        assert_eq!(x, [0.25; 4]);
        let mut out = [0.0; 4];
        log_softmax(&[f32::NEG_INFINITY; 4], &mut out);
        assert!((out[0] - 0.25_f32.ln()).abs() < 1e-6);
        let mut masked = [f32::NEG_INFINITY, 2.0];
        softmax_in_place(&mut masked);
        assert_eq!(masked, [0.0, 1.0]);
        softmax_in_place(&mut []);
    }

    #[test]
    fn sigmoid_saturates_without_overflow() {
        assert_eq!(sigmoid(0.0), 0.5);
        assert_eq!(sigmoid(1000.0), 1.0);
        assert_eq!(sigmoid(-1000.0), 0.0);
        assert!(
            sigmoid(-80.0) > 0.0 && sigmoid(-80.0) < 1e-34,
            "tiny but not flushed"
        );
        assert!((sigmoid(2.0) + sigmoid(-2.0) - 1.0).abs() < 1e-7);
    }

    proptest! {
        #[test]
        fn softmax_is_a_distribution(x in prop::collection::vec(-80.0_f32..80.0, 1..20)) {
            let mut p = x.clone();
            softmax_in_place(&mut p);
            let sum: f32 = p.iter().sum();
            prop_assert!((sum - 1.0).abs() < 1e-5);
            prop_assert!(p.iter().all(|&v| (0.0..=1.0).contains(&v)));
        }

        #[test]
        fn log_softmax_is_log_of_softmax(x in prop::collection::vec(-20.0_f32..20.0, 1..20)) {
            let mut p = x.clone();
            softmax_in_place(&mut p);
            let mut lp = vec![0.0; x.len()];
            log_softmax(&x, &mut lp);
            for (l, p) in lp.iter().zip(&p) {
                prop_assert!((l.exp() - p).abs() < 1e-5);
            }
        }
    }
}
