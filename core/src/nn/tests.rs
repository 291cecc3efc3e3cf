//! Tests of the MLP: finite-difference gradient checks of every path, the sparse first layer
//! against the dense one, workspace reuse, initialisation and (de)serialisation.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// Central-difference step for parameters: large enough that f32 rounding in the loss stays
/// small against it, small enough that LayerNorm's curvature does not matter at the
/// tolerances below.
const H_PARAM: f32 = 1e-2;

/// Step for inputs, smaller: one input moves every first-layer unit of its sample, so a large
/// step would cross many ReLU kinks.
const H_INPUT: f32 = 2e-3;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn spec(input: usize, hidden: &[usize], output: usize, layer_norm: bool) -> MlpSpec {
    MlpSpec {
        input,
        hidden: hidden.to_vec(),
        output,
        layer_norm,
    }
}

fn uniform_vec(rng: &mut ChaCha8Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(lo..hi)).collect()
}

/// A net whose LayerNorm γ, β are moved off their initial 1, 0 so that their gradients are
/// checked at a generic point.
fn net(spec: MlpSpec, seed: u64) -> Mlp {
    let mut r = rng(seed);
    let mut net = Mlp::new(spec, &mut r);
    for layer in net.layers.clone() {
        if layer.layer_norm {
            for g in &mut net.params_mut()[layer.gamma()] {
                *g = r.gen_range(0.5..1.5);
            }
            for b in &mut net.params_mut()[layer.beta()] {
                *b = r.gen_range(-0.3..0.3);
            }
        }
    }
    net
}

/// A test problem: net, input batch and loss weights `c`, with loss `L = Σ c · output`.
struct Problem {
    net: Mlp,
    x: Vec<f32>,
    batch: usize,
    c: Vec<f32>,
}

impl Problem {
    fn new(net: Mlp, x: Vec<f32>, batch: usize, seed: u64) -> Self {
        let mut r = rng(seed ^ 0x5eed);
        let c = uniform_vec(&mut r, batch * net.spec().output, -1.0, 1.0);
        Self { net, x, batch, c }
    }

    fn dense(spec: MlpSpec, batch: usize, seed: u64) -> Self {
        let x = uniform_vec(&mut rng(seed + 1), batch * spec.input, -1.5, 1.5);
        Self::new(net(spec, seed), x, batch, seed)
    }

    /// Loss (in f64, to keep the rounding of the sum out of the differences) and the ReLU
    /// on/off pattern of the pass.
    fn loss(&self, net: &Mlp, x: &[f32]) -> (f64, Vec<bool>) {
        let mut ws = Workspace::new(net.spec());
        let out = net.forward(x, self.batch, &mut ws);
        let l = out
            .iter()
            .zip(&self.c)
            .map(|(&o, &c)| f64::from(o) * f64::from(c))
            .sum();
        let hidden = &ws.acts[1..ws.acts.len() - 1];
        let pattern = hidden.iter().flatten().map(|&a| a > 0.0).collect();
        (l, pattern)
    }

    /// Analytic gradients with respect to parameters and input.
    fn analytic(&self) -> (Vec<f32>, Vec<f32>, bool) {
        let mut ws = Workspace::new(self.net.spec());
        self.net.forward(&self.x, self.batch, &mut ws);
        let mut gp = vec![0.0; self.net.num_params()];
        let mut gx = vec![0.0; self.x.len()];
        self.net.backward(&mut ws, &self.c, &mut gp, Some(&mut gx));
        (gp, gx, ws.sparse_input)
    }

    /// Central difference in coordinate `i` of a vector `v` that `eval` turns into a loss;
    /// `None` where the step moved a ReLU across its kink, where the loss is not smooth.
    fn central(
        v: &[f32],
        i: usize,
        h: f32,
        eval: impl Fn(&[f32]) -> (f64, Vec<bool>),
    ) -> Option<f64> {
        let (_, base) = eval(v);
        let mut w = v.to_vec();
        w[i] = v[i] + h;
        let (up, p_up) = eval(&w);
        w[i] = v[i] - h;
        let (down, p_down) = eval(&w);
        // The perturbed values as stored, not 2h: f32 rounds v ± h.
        let step = f64::from(v[i] + h) - f64::from(v[i] - h);
        (p_up == base && p_down == base).then(|| (up - down) / step)
    }

    fn numeric_params(&self) -> Vec<Option<f64>> {
        let p = self.net.params();
        let eval = |q: &[f32]| {
            let mut n = self.net.clone();
            n.set_params(q).expect("same length");
            self.loss(&n, &self.x)
        };
        (0..p.len())
            .map(|i| Self::central(p, i, H_PARAM, eval))
            .collect()
    }

    fn numeric_input(&self) -> Vec<Option<f64>> {
        let eval = |x: &[f32]| self.loss(&self.net, x);
        (0..self.x.len())
            .map(|i| Self::central(&self.x, i, H_INPUT, eval))
            .collect()
    }
}

/// Whether analytic gradients agree with numeric ones: relative L2 error under 1%, and each
/// coordinate within 2% plus a small floor for f32 noise. A 10% error anywhere significant
/// fails (see `gradient_check_rejects_wrong_gradients`).
fn check(analytic: &[f32], numeric: &[Option<f64>]) -> Result<(), String> {
    assert_eq!(analytic.len(), numeric.len());
    let skipped = numeric.iter().filter(|n| n.is_none()).count();
    if skipped * 10 > numeric.len() {
        return Err(format!(
            "{skipped} of {} coordinates hit a kink",
            numeric.len()
        ));
    }
    let pairs: Vec<(usize, f64, f64)> = analytic
        .iter()
        .zip(numeric)
        .enumerate()
        .filter_map(|(i, (&a, n))| n.map(|n| (i, f64::from(a), n)))
        .collect();
    let norm = pairs.iter().map(|p| p.2 * p.2).sum::<f64>().sqrt();
    let err = pairs
        .iter()
        .map(|p| (p.1 - p.2).powi(2))
        .sum::<f64>()
        .sqrt();
    if norm == 0.0 || err > 1e-2 * norm {
        return Err(format!("relative L2 error {} (norm {norm})", err / norm));
    }
    let scale = pairs.iter().map(|p| p.2.abs()).fold(0.0, f64::max);
    for &(i, a, n) in &pairs {
        if (a - n).abs() > 2e-2 * n.abs() + 1e-3 * scale {
            return Err(format!("coordinate {i}: analytic {a}, numeric {n}"));
        }
    }
    Ok(())
}

fn check_params(p: &Problem) {
    let (gp, _, _) = p.analytic();
    if let Err(e) = check(&gp, &p.numeric_params()) {
        panic!("parameter gradient: {e}");
    }
}

fn check_input(p: &Problem) {
    let (_, gx, _) = p.analytic();
    if let Err(e) = check(&gx, &p.numeric_input()) {
        panic!("input gradient: {e}");
    }
}

#[test]
fn linear_only_gradients_match_finite_differences() {
    let p = Problem::dense(spec(5, &[], 3, false), 4, 1);
    check_params(&p);
    check_input(&p);
}

#[test]
fn relu_hidden_gradients_match_finite_differences() {
    check_params(&Problem::dense(spec(6, &[8, 7], 4, false), 5, 2));
}

#[test]
fn layer_norm_gradients_match_finite_differences() {
    check_params(&Problem::dense(spec(6, &[8, 7], 4, true), 5, 3));
}

#[test]
fn input_gradients_match_finite_differences() {
    check_input(&Problem::dense(spec(6, &[8, 7], 4, false), 5, 4));
    check_input(&Problem::dense(spec(6, &[8, 7], 4, true), 5, 5));
}

#[test]
fn input_only_backward_gives_the_same_input_gradient() {
    for ln in [false, true] {
        let p = Problem::dense(spec(9, &[12, 10], 4, ln), 7, 21);
        let (_, full, _) = p.analytic();
        let mut ws = Workspace::new(p.net.spec());
        p.net.forward(&p.x, p.batch, &mut ws);
        let mut scratch = vec![0.0; p.net.num_params()];
        let mut gx = vec![0.0; p.x.len()];
        p.net.backward_input(&mut ws, &p.c, &mut scratch, &mut gx);
        assert_eq!(gx, full, "layer norm {ln}");
    }
}

#[test]
fn large_batch_gradients_use_the_blocked_products() {
    // Every dimension above nalgebra's small-matrix threshold, so matrixmultiply and the
    // strided transposes carry the whole pass.
    let p = Problem::dense(spec(9, &[12], 7, true), 8, 6);
    check_params(&p);
    check_input(&p);
}

#[test]
fn skinny_output_layers_take_the_dot_product_kernels_and_match_finite_differences() {
    // Outputs of 1 and 4 (value heads) below wide inputs: the skinny forward, weight-gradient
    // and input-gradient kernels carry the last layer.
    for (out, seed) in [(1, 11), (4, 12)] {
        let p = Problem::dense(spec(9, &[8, 7], out, false), 5, seed);
        check_params(&p);
        check_input(&p);
    }
}

#[test]
fn multi_head_net_with_a_loss_on_one_head() {
    let (heads, head_dim, picked) = (4, 3, 2);
    let mut p = Problem::dense(MlpSpec::multi_head(6, &[10], heads, head_dim, true), 5, 7);
    for (k, c) in p.c.iter_mut().enumerate() {
        if (k % (heads * head_dim)) / head_dim != picked {
            *c = 0.0;
        }
    }
    check_params(&p);
    check_input(&p);
    // Head-major output: the final rows of every other head get exactly no gradient.
    let (gp, _, _) = p.analytic();
    let top = *p.net.layers.last().expect("layers");
    let dw = &gp[top.w()];
    let db = &gp[top.b()];
    for (row, &bias_grad) in db.iter().enumerate() {
        let own_head = row / head_dim == picked;
        let weight_grads = dw.iter().skip(row).step_by(top.fan_out);
        let nonzero = weight_grads.chain([&bias_grad]).any(|&g| g != 0.0);
        assert_eq!(nonzero, own_head, "row {row}");
    }
}

/// One-hot rows (some scaled, as with a one-hot plus a feature) in an input of width `input`.
fn one_hot(input: usize, batch: usize, seed: u64) -> Vec<f32> {
    let mut r = rng(seed);
    let mut x = vec![0.0; batch * input];
    for row in x.chunks_exact_mut(input) {
        row[r.gen_range(0..input)] = 1.0;
        row[r.gen_range(0..input)] = r.gen_range(-1.0..1.0);
    }
    x
}

#[test]
fn sparse_path_gradients_match_finite_differences() {
    let (input, batch) = (20, 6);
    let p = Problem::new(
        net(spec(input, &[9], 5, true), 8),
        one_hot(input, batch, 8),
        batch,
        8,
    );
    let (_, _, sparse) = p.analytic();
    assert!(sparse, "one-hot input must take the sparse path");
    check_params(&p);
    check_input(&p);
}

/// Forward and backward with the first layer's path forced, for comparison.
fn run_path(net: &Mlp, x: &[f32], batch: usize, c: &[f32], sparse: bool) -> [Vec<f32>; 3] {
    let mut ws = Workspace::new(net.spec());
    let out = net.forward_with(x, batch, &mut ws, Some(sparse)).to_vec();
    let mut gp = vec![0.0; net.num_params()];
    let mut gx = vec![0.0; x.len()];
    net.backward(&mut ws, c, &mut gp, Some(&mut gx));
    [out, gp, gx]
}

fn assert_close(a: &[f32], b: &[f32], what: &str) {
    let scale = b.iter().fold(0.0_f32, |m, v| m.max(v.abs())).max(1e-3);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= 1e-5 * scale, "{what}[{i}]: {x} vs {y}");
    }
}

#[test]
fn sparse_one_hot_path_matches_dense() {
    for layer_norm in [false, true] {
        let (input, batch) = (104, 9);
        let net = net(spec(input, &[100], 16, layer_norm), 9);
        let x = one_hot(input, batch, 9);
        let c = uniform_vec(&mut rng(10), batch * 16, -1.0, 1.0);
        let sparse = run_path(&net, &x, batch, &c, true);
        let dense = run_path(&net, &x, batch, &c, false);
        for (k, what) in ["output", "param grad", "input grad"].iter().enumerate() {
            assert_close(&sparse[k], &dense[k], what);
        }
    }
}

#[test]
fn path_choice_follows_the_share_of_zeros() {
    let net = net(spec(16, &[4], 2, false), 11);
    let mut ws = Workspace::new(net.spec());
    net.forward(&one_hot(16, 3, 11), 3, &mut ws);
    assert!(ws.sparse_input, "2 nonzeros in 16: sparse");
    let quarter: Vec<f32> = (0..48).map(|i| f32::from(u8::from(i % 4 == 0))).collect();
    net.forward(&quarter, 3, &mut ws);
    assert!(!ws.sparse_input, "exactly 75% zeros: dense");
    net.forward(&[0.5; 48], 3, &mut ws);
    assert!(!ws.sparse_input);
}

#[test]
fn gradient_check_rejects_wrong_gradients() {
    let p = Problem::dense(spec(6, &[8, 7], 4, true), 5, 12);
    let (gp, _, _) = p.analytic();
    let numeric = p.numeric_params();
    assert!(check(&gp, &numeric).is_ok());
    let scaled: Vec<f32> = gp.iter().map(|g| g * 1.1).collect();
    assert!(check(&scaled, &numeric).is_err(), "a 10% scale must fail");
    // One wrong coordinate: the largest bias gradient of the first layer, 10% off.
    let first = p.net.layers[0];
    let i = first
        .b()
        .max_by(|&a, &b| gp[a].abs().total_cmp(&gp[b].abs()))
        .expect("nonempty");
    let mut one_off = gp.clone();
    one_off[i] *= 1.1;
    assert!(
        check(&one_off, &numeric).is_err(),
        "one coordinate 10% off must fail"
    );
}

#[test]
fn backward_adds_into_grad_params() {
    let p = Problem::dense(spec(4, &[5], 3, true), 3, 13);
    let mut ws = Workspace::new(p.net.spec());
    p.net.forward(&p.x, p.batch, &mut ws);
    let mut once = vec![0.0; p.net.num_params()];
    p.net.backward(&mut ws, &p.c, &mut once, None);
    let mut twice = once.clone();
    p.net.backward(&mut ws, &p.c, &mut twice, None);
    for (t, o) in twice.iter().zip(&once) {
        assert!((t - 2.0 * o).abs() <= 1e-6 * (1.0 + o.abs()));
    }
}

#[test]
fn batched_forward_equals_per_sample_forward() {
    let p = Problem::dense(spec(7, &[10, 6], 3, true), 9, 14);
    let mut ws = Workspace::new(p.net.spec());
    let batched = p.net.forward(&p.x, p.batch, &mut ws).to_vec();
    for (s, row) in p.x.chunks_exact(7).enumerate() {
        let single = p.net.forward(row, 1, &mut ws);
        assert_close(single, &batched[s * 3..s * 3 + 3], "sample");
    }
}

/// (pointer, capacity) of every workspace buffer.
fn buffers(ws: &Workspace) -> Vec<(*const f32, usize)> {
    ws.acts
        .iter()
        .chain(&ws.xhat)
        .chain(&ws.inv_std)
        .chain(ws.grad.iter())
        .map(|b| (b.as_ptr(), b.capacity()))
        .collect()
}

#[test]
fn forward_and_backward_do_not_reallocate_a_warm_workspace() {
    let p = Problem::dense(spec(12, &[16, 8], 4, true), 32, 15);
    let mut ws = Workspace::new(p.net.spec());
    let mut gp = vec![0.0; p.net.num_params()];
    let mut gx = vec![0.0; p.x.len()];
    p.net.forward(&p.x, 32, &mut ws);
    let warm = buffers(&ws);
    p.net.backward(&mut ws, &p.c, &mut gp, Some(&mut gx));
    p.net.forward(&p.x, 32, &mut ws);
    p.net.backward(&mut ws, &p.c, &mut gp, Some(&mut gx));
    p.net.forward(&p.x[..16 * 12], 16, &mut ws);
    assert_eq!(
        buffers(&ws),
        warm,
        "same or smaller batch must reuse the buffers"
    );
    assert_eq!(ws.capacity, 32);
    let big: Vec<f32> = p.x.iter().chain(&p.x).copied().collect();
    p.net.forward(&big, 64, &mut ws);
    assert_eq!(ws.capacity, 64, "a larger batch grows the buffers");
}

#[test]
fn empty_batch_is_a_no_op() {
    let net = net(spec(6, &[8], 3, true), 16);
    let mut ws = Workspace::new(net.spec());
    assert!(net.forward(&[], 0, &mut ws).is_empty());
    let mut gp = vec![0.0; net.num_params()];
    net.backward(&mut ws, &[], &mut gp, Some(&mut []));
    assert!(gp.iter().all(|&g| g == 0.0));
}

#[test]
#[should_panic(expected = "workspace was made for widths")]
fn a_workspace_of_another_shape_is_refused() {
    let net = net(spec(6, &[8], 3, false), 17);
    let mut ws = Workspace::new(&spec(6, &[9], 3, false));
    net.forward(&[0.0; 6], 1, &mut ws);
}

#[test]
fn set_params_checks_length() {
    let mut net = net(spec(3, &[4], 2, false), 18);
    let n = net.num_params();
    assert_eq!(n, 4 * 3 + 4 + 2 * 4 + 2);
    match net.set_params(&vec![0.0; n + 1]) {
        Err(NnError::ParamLength { expected, got }) => assert_eq!((expected, got), (n, n + 1)),
        other => panic!("expected ParamLength, got {other:?}"),
    }
    let p: Vec<f32> = (0..n).map(|i| i as f32).collect();
    net.set_params(&p).expect("right length");
    assert_eq!(net.params(), &p[..]);
}

#[test]
fn init_follows_pytorch_defaults() {
    let s = spec(16, &[25], 4, true);
    let a = Mlp::new(s.clone(), &mut rng(19));
    let b = Mlp::new(s, &mut rng(19));
    assert_eq!(a.params(), b.params(), "same seed, same net");
    let [first, top] = [a.layers[0], a.layers[1]];
    for (range, bound) in [
        (first.offset..first.b().end, 0.25),
        (top.offset..top.b().end, 0.2),
    ] {
        let w = &a.params()[range];
        assert!(w.iter().all(|v| v.abs() < bound), "bound {bound}");
        let spread = w.iter().fold(0.0_f32, |m, v| m.max(v.abs()));
        assert!(spread > 0.8 * bound, "uses the whole range");
    }
    assert!(a.params()[first.gamma()].iter().all(|&g| g == 1.0));
    assert!(a.params()[first.beta()].iter().all(|&b| b == 0.0));
    assert!(matches!(
        Mlp::try_new(spec(0, &[4], 2, false), &mut rng(0)),
        Err(NnError::ZeroWidth { layer: 0 })
    ));
}

#[test]
fn serde_round_trip_checks_the_parameter_length() {
    let net = net(spec(5, &[6], 2, true), 20);
    let json = serde_json::to_string(&net).expect("serialise");
    let back: Mlp = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(back.spec(), net.spec());
    assert_eq!(back.params(), net.params());
    let mut value: serde_json::Value = serde_json::from_str(&json).expect("json");
    value["params"].as_array_mut().expect("params array").pop();
    let err = serde_json::from_value::<Mlp>(value).expect_err("short params");
    assert!(err.to_string().contains("the net needs"), "{err}");
    let pv = ParamVector {
        version: 3,
        data: net.params().to_vec(),
    };
    let pv_back: ParamVector =
        serde_json::from_str(&serde_json::to_string(&pv).expect("ser")).expect("de");
    assert_eq!(pv_back, pv);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn sparse_equals_dense_on_random_sparse_inputs(
        seed in 0_u64..1000,
        batch in 1_usize..12,
        layer_norm in any::<bool>(),
    ) {
        let input = 24;
        let net = net(spec(input, &[10], 6, layer_norm), seed);
        let mut r = rng(seed + 7);
        let x: Vec<f32> = (0..batch * input)
            .map(|_| if r.gen_bool(0.1) { r.gen_range(-2.0..2.0) } else { 0.0 })
            .collect();
        let c = uniform_vec(&mut r, batch * 6, -1.0, 1.0);
        let sparse = run_path(&net, &x, batch, &c, true);
        let dense = run_path(&net, &x, batch, &c, false);
        for k in 0..3 {
            let scale = dense[k].iter().fold(1e-3_f32, |m, v| m.max(v.abs()));
            for (a, b) in sparse[k].iter().zip(&dense[k]) {
                prop_assert!((a - b).abs() <= 1e-5 * scale);
            }
        }
    }
}
