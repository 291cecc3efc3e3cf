//! The per-layer arithmetic of forward and backward, on flat column-major slices.
//!
//! A sample-major batch of width `d` is a column-major `d × batch` matrix, so activations are
//! viewed in place. Products with every dimension above `SMALL_DIM` go through our blocked
//! [`gemm`](super::gemm); smaller ones (acting on one state, say) through nalgebra's loops.

use super::gemm::{gemm, MatRef};
use nalgebra::{DMatrixView, DMatrixViewMut, Dyn};

/// LayerNorm's variance floor, as in `torch.nn.LayerNorm`.
const LN_EPS: f32 = 1e-5;

/// nalgebra's threshold: products with any dimension at most this use its own column loops.
const SMALL_DIM: usize = 5;

/// A column-major `rows × cols` view of `data`.
fn view(data: &[f32], rows: usize, cols: usize) -> DMatrixView<'_, f32> {
    DMatrixView::from_slice(&data[..rows * cols], rows, cols)
}

/// The `rows × cols` transpose of the column-major `cols × rows` matrix in `data`, without a
/// copy: strides swap.
fn view_t(data: &[f32], rows: usize, cols: usize) -> DMatrixView<'_, f32, Dyn, Dyn> {
    DMatrixView::from_slice_with_strides(&data[..rows * cols], rows, cols, cols, 1)
}

/// `y += a * x`, elementwise; the loop the sparse paths spend their time in.
fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// The nonzero entries of `x` with their indices. Scans blocks of 8 with a branch-free test
/// first, so a one-hot row costs a few vector compares instead of a branch per entry.
fn nonzeros(x: &[f32]) -> impl Iterator<Item = (usize, f32)> + '_ {
    const BLOCK: usize = 8;
    x.chunks(BLOCK)
        .enumerate()
        .filter(|(_, block)| block.iter().fold(false, |any, &v| any | (v != 0.0)))
        .flat_map(|(b, block)| {
            block
                .iter()
                .enumerate()
                .filter(|(_, &v)| v != 0.0)
                .map(move |(k, &v)| (b * BLOCK + k, v))
        })
}

/// Whether more than three quarters of `x` is exactly zero (one-hot style observations), so
/// that skipping zero inputs beats a dense product.
pub(super) fn mostly_zeros(x: &[f32]) -> bool {
    // Sums of 0/1 in u32 lanes rather than `filter().count()`: it vectorises four wide.
    let zeros: usize = x
        .chunks(1 << 20)
        .map(|c| c.iter().map(|&v| u32::from(v == 0.0)).sum::<u32>() as usize)
        .sum();
    !x.is_empty() && zeros * 4 > x.len() * 3
}

/// Sizes of one linear layer applied to a batch.
#[derive(Clone, Copy, Debug)]
pub(super) struct Dims {
    /// Input features.
    pub(super) fan_in: usize,
    /// Output features.
    pub(super) fan_out: usize,
    /// Samples.
    pub(super) batch: usize,
}

/// Whether a product is large enough for the blocked [`gemm`]: packing pays off once every
/// dimension exceeds `SMALL_DIM`.
fn blocked(m: usize, n: usize, k: usize) -> bool {
    m > SMALL_DIM && n > SMALL_DIM && k > SMALL_DIM
}

/// Whether a layer's output is too narrow for a blocked product (nalgebra would fall back to
/// its scalar column loops): value heads of 1 to 5 outputs. Such layers take the dot-product
/// and axpy kernels below, which vectorise over the wide dimension instead.
fn skinny(d: Dims) -> bool {
    d.fan_out <= SMALL_DIM && d.fan_in > SMALL_DIM && d.batch > 0
}

/// `W` (`fan_out × fan_in`, column-major) as `fan_out` contiguous rows of `fan_in`.
fn rows_of(w: &[f32], d: Dims) -> Vec<f32> {
    let mut t = vec![0.0; d.fan_out * d.fan_in];
    for (i, col) in w[..d.fan_out * d.fan_in]
        .chunks_exact(d.fan_out)
        .enumerate()
    {
        for (o, &v) in col.iter().enumerate() {
            t[o * d.fan_in + i] = v;
        }
    }
    t
}

/// `Σ a·b` with sixteen independent partial sums, so that the loop vectorises.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 16;
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `z = W x + b` for every sample: `W` is `fan_out × fan_in`, `x` is `fan_in × batch`.
pub(super) fn linear_dense(w: &[f32], b: &[f32], x: &[f32], z: &mut [f32], d: Dims) {
    if skinny(d) {
        let rows = rows_of(w, d);
        for (zc, xc) in z.chunks_exact_mut(d.fan_out).zip(x.chunks_exact(d.fan_in)) {
            for (o, zo) in zc.iter_mut().enumerate() {
                *zo = b[o] + dot(&rows[o * d.fan_in..(o + 1) * d.fan_in], xc);
            }
        }
        return;
    }
    for col in z.chunks_exact_mut(d.fan_out) {
        col.copy_from_slice(b);
    }
    if blocked(d.fan_out, d.batch, d.fan_in) {
        let (w, x) = (
            MatRef::col_major(w, d.fan_out),
            MatRef::col_major(x, d.fan_in),
        );
        gemm(d.fan_out, d.batch, d.fan_in, 1.0, w, x, 1.0, z, d.fan_out);
        return;
    }
    let mut zm = DMatrixViewMut::from_slice(&mut z[..d.fan_out * d.batch], d.fan_out, d.batch);
    zm.gemm(
        1.0,
        &view(w, d.fan_out, d.fan_in),
        &view(x, d.fan_in, d.batch),
        1.0,
    );
}

/// [`linear_dense`] that adds only the columns of `W` whose input is nonzero.
pub(super) fn linear_sparse(w: &[f32], b: &[f32], x: &[f32], z: &mut [f32], d: Dims) {
    for (zc, xs) in z.chunks_exact_mut(d.fan_out).zip(x.chunks_exact(d.fan_in)) {
        zc.copy_from_slice(b);
        for (j, xj) in nonzeros(xs) {
            axpy(zc, xj, &w[j * d.fan_out..(j + 1) * d.fan_out]);
        }
    }
}

/// `dW += δ xᵀ`: `δ` is `fan_out × batch`, `x` is `fan_in × batch`.
pub(super) fn weight_grad_dense(dw: &mut [f32], delta: &[f32], x: &[f32], d: Dims) {
    if skinny(d) {
        // Row o of dW is Σ_samples δ_o x: axpys over the wide input, then one transpose-add.
        let mut rows = vec![0.0; d.fan_out * d.fan_in];
        for (dc, xc) in delta.chunks_exact(d.fan_out).zip(x.chunks_exact(d.fan_in)) {
            for (o, &g) in dc.iter().enumerate() {
                if g != 0.0 {
                    axpy(&mut rows[o * d.fan_in..(o + 1) * d.fan_in], g, xc);
                }
            }
        }
        for (i, col) in dw[..d.fan_out * d.fan_in]
            .chunks_exact_mut(d.fan_out)
            .enumerate()
        {
            for (o, v) in col.iter_mut().enumerate() {
                *v += rows[o * d.fan_in + i];
            }
        }
        return;
    }
    if blocked(d.fan_out, d.fan_in, d.batch) {
        let (delta, xt) = (
            MatRef::col_major(delta, d.fan_out),
            MatRef::transposed(x, d.fan_in),
        );
        gemm(
            d.fan_out, d.fan_in, d.batch, 1.0, delta, xt, 1.0, dw, d.fan_out,
        );
        return;
    }
    let mut dwm = DMatrixViewMut::from_slice(dw, d.fan_out, d.fan_in);
    dwm.gemm(
        1.0,
        &view(delta, d.fan_out, d.batch),
        &view_t(x, d.batch, d.fan_in),
        1.0,
    );
}

/// [`weight_grad_dense`] that skips zero inputs, whose weight gradients are zero.
pub(super) fn weight_grad_sparse(dw: &mut [f32], delta: &[f32], x: &[f32], d: Dims) {
    for (dc, xs) in delta.chunks_exact(d.fan_out).zip(x.chunks_exact(d.fan_in)) {
        for (j, xj) in nonzeros(xs) {
            axpy(&mut dw[j * d.fan_out..(j + 1) * d.fan_out], xj, dc);
        }
    }
}

/// `db += Σ_samples δ`.
pub(super) fn bias_grad(db: &mut [f32], delta: &[f32], fan_out: usize) {
    for dc in delta.chunks_exact(fan_out) {
        for (g, d) in db.iter_mut().zip(dc) {
            *g += d;
        }
    }
}

/// `dx = Wᵀ δ` (overwrites `dx`, `fan_in × batch`).
pub(super) fn input_grad(w: &[f32], delta: &[f32], dx: &mut [f32], d: Dims) {
    if skinny(d) {
        // dx = Σ_o δ_o · (row o of W): axpys over the wide input.
        let rows = rows_of(w, d);
        for (dxc, dc) in dx
            .chunks_exact_mut(d.fan_in)
            .zip(delta.chunks_exact(d.fan_out))
        {
            dxc.fill(0.0);
            for (o, &g) in dc.iter().enumerate() {
                if g != 0.0 {
                    axpy(dxc, g, &rows[o * d.fan_in..(o + 1) * d.fan_in]);
                }
            }
        }
        return;
    }
    if blocked(d.fan_in, d.batch, d.fan_out) {
        // The packing takes the strided transpose as is.
        let (wt, delta) = (
            MatRef::transposed(w, d.fan_out),
            MatRef::col_major(delta, d.fan_out),
        );
        gemm(
            d.fan_in, d.batch, d.fan_out, 1.0, wt, delta, 0.0, dx, d.fan_in,
        );
        return;
    }
    let delta = view(delta, d.fan_out, d.batch);
    let mut dxm = DMatrixViewMut::from_slice(&mut dx[..d.fan_in * d.batch], d.fan_in, d.batch);
    {
        // nalgebra's small-product loop would walk Wᵀ with a stride; dot products over W's
        // contiguous columns are faster.
        dxm.gemm_tr(1.0, &view(w, d.fan_out, d.fan_in), &delta, 0.0);
    }
}

/// ReLU in place; NaN passes through so that divergence stays visible.
pub(super) fn relu(z: &mut [f32]) {
    // A select written back unconditionally, so that it vectorises (a conditional store
    // does not).
    for v in z {
        *v = if *v < 0.0 { 0.0 } else { *v };
    }
}

/// Backward of ReLU in place, from its output `act`: zero where the unit was off (as torch,
/// the derivative at 0 is 0).
pub(super) fn relu_backward(g: &mut [f32], act: &[f32]) {
    for (g, &a) in g.iter_mut().zip(act) {
        *g = if a > 0.0 { *g } else { 0.0 };
    }
}

/// LayerNorm's learnable affine map `γ x̂ + β`.
pub(super) struct Affine<'a> {
    /// Scale γ.
    pub(super) gamma: &'a [f32],
    /// Shift β.
    pub(super) beta: &'a [f32],
}

/// Where LayerNorm's parameter gradients accumulate.
pub(super) struct AffineGrad<'a> {
    /// dL/dγ.
    pub(super) gamma: &'a mut [f32],
    /// dL/dβ.
    pub(super) beta: &'a mut [f32],
}

/// LayerNorm then ReLU over each sample's `width` features, in place on `z`; keeps `x̂` and
/// `1 / σ` for the backward.
pub(super) fn layer_norm_relu(
    z: &mut [f32],
    xhat: &mut [f32],
    inv_std: &mut [f32],
    affine: Affine<'_>,
    width: usize,
) {
    let n = width as f32;
    let samples = z
        .chunks_exact_mut(width)
        .zip(xhat.chunks_exact_mut(width))
        .zip(inv_std.iter_mut());
    for ((zc, xc), is) in samples {
        let mean = zc.iter().sum::<f32>() / n;
        // Two passes: the one-pass formula loses everything to cancellation when |mean| ≫ σ.
        let var = zc.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let s = 1.0 / (var + LN_EPS).sqrt();
        *is = s;
        for (((zi, xi), g), b) in zc
            .iter_mut()
            .zip(xc.iter_mut())
            .zip(affine.gamma)
            .zip(affine.beta)
        {
            *xi = (*zi - mean) * s;
            let y = g * *xi + b;
            *zi = if y < 0.0 { 0.0 } else { y };
        }
    }
}

/// Backward of [`layer_norm_relu`] in place: `g` holds dL/d(output) on entry and dL/d(z) on
/// exit; adds into `grads`.
pub(super) fn layer_norm_relu_backward(
    g: &mut [f32],
    act: &[f32],
    xhat: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
    grads: AffineGrad<'_>,
    width: usize,
) {
    relu_backward(g, act);
    let n = width as f32;
    let samples = g
        .chunks_exact_mut(width)
        .zip(xhat.chunks_exact(width))
        .zip(inv_std);
    for ((gc, xc), &s) in samples {
        // dL/dx̂ = g γ; dL/dz = (dx̂ − mean(dx̂) − x̂ mean(dx̂ x̂)) / σ.
        let mut m1 = 0.0;
        let mut m2 = 0.0;
        for (i, (&gi, &xi)) in gc.iter().zip(xc).enumerate() {
            grads.gamma[i] += gi * xi;
            grads.beta[i] += gi;
            let dx = gi * gamma[i];
            m1 += dx;
            m2 += dx * xi;
        }
        m1 /= n;
        m2 /= n;
        for ((gi, &xi), &ga) in gc.iter_mut().zip(xc).zip(gamma) {
            *gi = s * (*gi * ga - m1 - xi * m2);
        }
    }
}
