//! Single-precision matrix products for the nets' layers: `C ← α·A·B + β·C` with `C`
//! column-major and `A`, `B` of any strides (a transpose is a stride swap).
//!
//! The product is blocked as in GotoBLAS/BLIS: `B` is packed `KC` rows at a time into panels of
//! `NR` columns, `A` into panels of `MR` rows, and a register-blocked micro-kernel computes each
//! `MR × NR` tile of `C` from one panel of each. On x86-64 with AVX2 and FMA (detected at run
//! time, so the binary still runs on any x86-64) the micro-kernel holds a 16 × 6 tile in twelve
//! 8-lane registers and does 12 fused multiply-adds per step of `k`; elsewhere a portable
//! kernel of the same shape runs. A `B` whose rows are contiguous (the forward pass and the
//! input gradient) is read in place, six columns side by side, and only its last partial panel
//! is packed. Edge tiles are computed whole on zero-padded panels and only their valid part is
//! written; whole tiles are scaled straight into `C`.

use std::sync::OnceLock;

/// Rows of a `C` tile (two 8-lane vectors).
const MR: usize = 16;
/// Columns of a `C` tile.
const NR: usize = 6;
/// Depth of one packed block (`A` block `MC × KC` stays in L2, a `B` panel `KC × NR` in L1).
const KC: usize = 256;
/// Rows of `A` per packed block.
const MC: usize = 128;
/// Columns of `B` per packed block.
const NC: usize = 2048;

/// A read-only matrix: element `(i, j)` at `data[i * rs + j * cs]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatRef<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) rs: usize,
    pub(crate) cs: usize,
}

impl<'a> MatRef<'a> {
    /// A column-major `rows × cols` matrix.
    pub(crate) fn col_major(data: &'a [f32], rows: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: rows,
        }
    }

    /// The transpose of the column-major matrix with `rows` rows in `data`.
    pub(crate) fn transposed(data: &'a [f32], rows: usize) -> Self {
        Self {
            data,
            rs: rows,
            cs: 1,
        }
    }

    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.rs + j * self.cs]
    }
}

/// Which micro-kernel this machine runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// Plain Rust, any target.
    Portable,
    /// AVX2 + FMA intrinsics; only [`best_kernel`] makes it, after detecting both.
    #[cfg(target_arch = "x86_64")]
    Fma,
}

/// The fastest kernel this machine supports (detected once).
pub(crate) fn best_kernel() -> Kernel {
    static K: OnceLock<Kernel> = OnceLock::new();
    *K.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Kernel::Fma;
        }
        Kernel::Portable
    })
}

/// Reusable packing buffers.
#[derive(Default)]
struct Packs {
    a: Vec<f32>,
    b: Vec<f32>,
}

/// Packing buffers not in use. The learner runs its nets on short-lived scoped threads, so
/// per-thread buffers would be allocated (and their pages faulted in) on every update; these
/// are taken for one product and put back.
static PACKS: std::sync::Mutex<Vec<Packs>> = std::sync::Mutex::new(Vec::new());

/// `C ← α·A·B + β·C`: `A` is `m × k`, `B` is `k × n`, `C` is column-major `m × n` with column
/// stride `ldc` (≥ m). `β = 0` overwrites `C` (whatever it held, NaN included).
///
/// # Panics
///
/// If a matrix's data is too short for its shape.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: MatRef<'_>,
    b: MatRef<'_>,
    beta: f32,
    c: &mut [f32],
    ldc: usize,
) {
    gemm_with(best_kernel(), m, n, k, alpha, a, b, beta, c, ldc);
}

/// [`gemm`] with a chosen kernel (the tests run every kernel this machine has).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm_with(
    kernel: Kernel,
    m: usize,
    n: usize,
    k: usize,
    alpha: f32,
    a: MatRef<'_>,
    b: MatRef<'_>,
    beta: f32,
    c: &mut [f32],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(ldc >= m && c.len() >= ldc * (n - 1) + m, "C too short");
    if k > 0 {
        assert!(
            a.data.len() > (m - 1) * a.rs + (k - 1) * a.cs,
            "A too short for {m} × {k}"
        );
        assert!(
            b.data.len() > (k - 1) * b.rs + (n - 1) * b.cs,
            "B too short for {k} × {n}"
        );
    }
    if k == 0 || alpha == 0.0 {
        scale(c, m, n, ldc, beta);
        return;
    }
    let mut packs = PACKS
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .pop()
        .unwrap_or_default();
    {
        let Packs { a: pa, b: pb } = &mut packs;
        for jc in (0..n).step_by(NC) {
            let nc = NC.min(n - jc);
            for pc in (0..k).step_by(KC) {
                let kc = KC.min(k - pc);
                // The first depth block applies β; the later ones add.
                let beta = if pc == 0 { beta } else { 1.0 };
                // B with unit row stride is read where it lies, six columns side by side (they
                // stay in L1 across the row panels); only a strided B, and the last partial
                // panel, are packed.
                let direct = b.rs == 1;
                let full = nc / NR * NR;
                if direct {
                    if full < nc {
                        pack_b(pb, b, pc, kc, jc + full, nc - full);
                    }
                } else {
                    pack_b(pb, b, pc, kc, jc, nc);
                }
                for ic in (0..m).step_by(MC) {
                    let mc = MC.min(m - ic);
                    pack_a(pa, a, ic, mc, pc, kc);
                    for jr in (0..nc).step_by(NR) {
                        let nr = NR.min(nc - jr);
                        let bp = if !direct {
                            BPanel::Packed(&pb[jr * kc..(jr + NR) * kc])
                        } else if jr < full {
                            let start = pc + (jc + jr) * b.cs;
                            BPanel::Direct(&b.data[start..start + (NR - 1) * b.cs + kc], b.cs)
                        } else {
                            BPanel::Packed(&pb[..NR * kc])
                        };
                        for ir in (0..mc).step_by(MR) {
                            let mr = MR.min(mc - ir);
                            let ap = &pa[ir * kc..(ir + MR) * kc];
                            let at = (ic + ir) + (jc + jr) * ldc;
                            tile(kernel, kc, alpha, ap, bp, beta, &mut c[at..], ldc, mr, nr);
                        }
                    }
                }
            }
        }
    }
    PACKS.lock().unwrap_or_else(|e| e.into_inner()).push(packs);
}

/// `C ← β·C` over the `m × n` block (β = 0 writes zeros).
fn scale(c: &mut [f32], m: usize, n: usize, ldc: usize, beta: f32) {
    for j in 0..n {
        let col = &mut c[j * ldc..j * ldc + m];
        if beta == 0.0 {
            col.fill(0.0);
        } else if beta != 1.0 {
            col.iter_mut().for_each(|v| *v *= beta);
        }
    }
}

/// Packs `A[ic..ic+mc, pc..pc+kc]` as panels of `MR` rows: panel `r` holds, for each `p`, the
/// `MR` values of column `pc + p` (zero past row `mc`).
fn pack_a(buf: &mut Vec<f32>, a: MatRef<'_>, ic: usize, mc: usize, pc: usize, kc: usize) {
    let panels = mc.div_ceil(MR);
    // Every value is written below (padding rows as zeros): no need to clear.
    buf.resize(panels * MR * kc, 0.0);
    for r in 0..panels {
        let rows = MR.min(mc - r * MR);
        let panel = &mut buf[r * MR * kc..(r + 1) * MR * kc];
        if a.rs == 1 {
            for (p, dst) in panel.chunks_exact_mut(MR).enumerate() {
                let start = (ic + r * MR) + (pc + p) * a.cs;
                dst[..rows].copy_from_slice(&a.data[start..start + rows]);
                dst[rows..].fill(0.0);
            }
        } else {
            // A transpose: each row of A is read along its length (contiguous when cs = 1)
            // and written down the panel.
            for i in 0..rows {
                let row = ic + r * MR + i;
                if a.cs == 1 {
                    let src = &a.data[row * a.rs + pc..][..kc];
                    for (dst, &v) in panel[i..].iter_mut().step_by(MR).zip(src) {
                        *dst = v;
                    }
                } else {
                    for p in 0..kc {
                        panel[p * MR + i] = a.at(row, pc + p);
                    }
                }
            }
            for dst in panel.chunks_exact_mut(MR) {
                dst[rows..].fill(0.0);
            }
        }
    }
}

/// Packs `B[pc..pc+kc, jc..jc+nc]` as panels of `NR` columns: panel `s` holds, for each `p`,
/// the `NR` values of row `pc + p` (zero past column `nc`).
fn pack_b(buf: &mut Vec<f32>, b: MatRef<'_>, pc: usize, kc: usize, jc: usize, nc: usize) {
    let panels = nc.div_ceil(NR);
    // Every value is written below (padding columns as zeros): no need to clear.
    buf.resize(panels * NR * kc, 0.0);
    for s in 0..panels {
        let cols = NR.min(nc - s * NR);
        let panel = &mut buf[s * NR * kc..(s + 1) * NR * kc];
        let col0 = jc + s * NR;
        if b.rs == 1 && cols == NR {
            // Six contiguous columns read side by side, the panel written in order.
            let c: [&[f32]; NR] = std::array::from_fn(|j| &b.data[pc + (col0 + j) * b.cs..][..kc]);
            for (p, dst) in panel.chunks_exact_mut(NR).enumerate() {
                for j in 0..NR {
                    dst[j] = c[j][p];
                }
            }
        } else if b.cs == 1 {
            // A transpose: each row of B holds the panel's columns side by side.
            for (p, dst) in panel.chunks_exact_mut(NR).enumerate() {
                let start = (pc + p) * b.rs + col0;
                dst[..cols].copy_from_slice(&b.data[start..start + cols]);
                dst[cols..].fill(0.0);
            }
        } else {
            for (p, dst) in panel.chunks_exact_mut(NR).enumerate() {
                for (j, d) in dst.iter_mut().enumerate() {
                    *d = if j < cols {
                        b.at(pc + p, col0 + j)
                    } else {
                        0.0
                    };
                }
            }
        }
    }
}

/// The `kc × NR` panel of B a tile reads: packed (row `p` at `NR·p`), or in place (column `j`
/// at `cs·j`, its rows contiguous).
#[derive(Clone, Copy)]
enum BPanel<'a> {
    Packed(&'a [f32]),
    Direct(&'a [f32], usize),
}

impl BPanel<'_> {
    /// The slice, the step between rows and the step between columns.
    fn parts(&self) -> (&[f32], usize, usize) {
        match *self {
            BPanel::Packed(s) => (s, NR, 1),
            BPanel::Direct(s, cs) => (s, 1, cs),
        }
    }
}

/// One `MR × NR` tile: `C[..mr, ..nr] ← α·(Ap·Bp) + β·C`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn tile(
    kernel: Kernel,
    kc: usize,
    alpha: f32,
    ap: &[f32],
    bp: BPanel<'_>,
    beta: f32,
    c: &mut [f32],
    ldc: usize,
    mr: usize,
    nr: usize,
) {
    let mut acc = [[0.0f32; MR]; NR];
    let (b, rstep, cstep) = bp.parts();
    assert!(ap.len() >= kc * MR, "short A panel");
    assert!(
        kc == 0 || b.len() > (kc - 1) * rstep + (NR - 1) * cstep,
        "short B panel"
    );
    match kernel {
        Kernel::Portable => micro_portable(kc, ap, b, rstep, cstep, &mut acc),
        #[cfg(target_arch = "x86_64")]
        Kernel::Fma => {
            let b = (b.as_ptr(), rstep, cstep);
            if mr == MR && nr == NR {
                assert!(c.len() >= (NR - 1) * ldc + MR, "short C");
                // SAFETY: `Kernel::Fma` exists only where `best_kernel` detected AVX2 and FMA
                // (the tests take it from there too); the panels and the tile of C were just
                // checked to hold what the kernel reads and writes.
                #[allow(unsafe_code)]
                unsafe {
                    micro_fma(kc, ap.as_ptr(), b, Out::C(c.as_mut_ptr(), ldc, alpha, beta))
                };
                return;
            }
            // SAFETY: as above; an edge tile goes to `acc`, which holds MR × NR values.
            #[allow(unsafe_code)]
            unsafe {
                micro_fma(kc, ap.as_ptr(), b, Out::Acc(&mut acc))
            }
        }
    }
    for (j, col) in acc.iter().enumerate().take(nr) {
        let out = &mut c[j * ldc..j * ldc + mr];
        if beta == 0.0 {
            for (o, &v) in out.iter_mut().zip(col) {
                *o = alpha * v;
            }
        } else {
            for (o, &v) in out.iter_mut().zip(col) {
                *o = alpha * v + beta * *o;
            }
        }
    }
}

/// Where the FMA kernel's tile goes.
#[cfg(target_arch = "x86_64")]
enum Out<'a> {
    /// Straight into a whole `MR × NR` tile of C (pointer, column stride, α, β).
    C(*mut f32, usize, f32, f32),
    /// Into a buffer, for an edge tile.
    Acc(&'a mut [[f32; MR]; NR]),
}

/// The portable micro-kernel: `acc[j][i] = Σ_p Ap[p][i] · B(p, j)`, `B(p, j)` at
/// `b[p·rstep + j·cstep]`.
fn micro_portable(
    kc: usize,
    ap: &[f32],
    b: &[f32],
    rstep: usize,
    cstep: usize,
    acc: &mut [[f32; MR]; NR],
) {
    for (p, a) in ap.chunks_exact(MR).take(kc).enumerate() {
        for (j, col) in acc.iter_mut().enumerate() {
            let bj = b[p * rstep + j * cstep];
            for (c, &ai) in col.iter_mut().zip(a) {
                *c += ai * bj;
            }
        }
    }
}

/// The AVX2 + FMA micro-kernel: twelve accumulators, two loads of `A` and six broadcasts of
/// `B` per step of `k`; the tile is then scaled into C (`α·acc + β·C`) or stored to a buffer.
/// `b` is B's panel: its pointer, the step between rows and the step between columns.
///
/// # Safety
///
/// The CPU must support AVX2 and FMA; `ap` must hold `kc · MR` values, `b` must reach
/// `(kc − 1)·rstep + (NR − 1)·cstep`, and `Out::C` must point at `NR` columns of `MR` writable
/// values `ldc` apart.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
unsafe fn micro_fma(
    kc: usize,
    ap: *const f32,
    (bp, rstep, cstep): (*const f32, usize, usize),
    out: Out<'_>,
) {
    use std::arch::x86_64::*;
    let mut c = [_mm256_setzero_ps(); 2 * NR];
    for p in 0..kc {
        let a0 = _mm256_loadu_ps(ap.add(p * MR));
        let a1 = _mm256_loadu_ps(ap.add(p * MR + 8));
        let b = bp.add(p * rstep);
        for j in 0..NR {
            let bj = _mm256_broadcast_ss(&*b.add(j * cstep));
            c[2 * j] = _mm256_fmadd_ps(a0, bj, c[2 * j]);
            c[2 * j + 1] = _mm256_fmadd_ps(a1, bj, c[2 * j + 1]);
        }
    }
    match out {
        Out::C(ptr, ldc, alpha, beta) => {
            let (va, vb) = (_mm256_set1_ps(alpha), _mm256_set1_ps(beta));
            for j in 0..NR {
                let col = ptr.add(j * ldc);
                for h in 0..2 {
                    let acc = _mm256_mul_ps(va, c[2 * j + h]);
                    let v = if beta == 0.0 {
                        acc
                    } else {
                        _mm256_fmadd_ps(vb, _mm256_loadu_ps(col.add(8 * h)), acc)
                    };
                    _mm256_storeu_ps(col.add(8 * h), v);
                }
            }
        }
        Out::Acc(acc) => {
            for j in 0..NR {
                _mm256_storeu_ps(acc[j].as_mut_ptr(), c[2 * j]);
                _mm256_storeu_ps(acc[j].as_mut_ptr().add(8), c[2 * j + 1]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Every kernel this machine can run.
    fn kernels() -> Vec<Kernel> {
        let mut k = vec![Kernel::Portable];
        if best_kernel() != Kernel::Portable {
            k.push(best_kernel());
        }
        k
    }

    /// The definition, in f64.
    #[allow(clippy::too_many_arguments)]
    fn naive(
        m: usize,
        n: usize,
        k: usize,
        alpha: f32,
        a: MatRef<'_>,
        b: MatRef<'_>,
        beta: f32,
        c: &[f32],
        ldc: usize,
    ) -> Vec<f32> {
        let mut out = c.to_vec();
        for j in 0..n {
            for i in 0..m {
                let s: f64 = (0..k).map(|p| a.at(i, p) as f64 * b.at(p, j) as f64).sum();
                let old = if beta == 0.0 {
                    0.0
                } else {
                    beta as f64 * c[i + j * ldc] as f64
                };
                out[i + j * ldc] = (alpha as f64 * s + old) as f32;
            }
        }
        out
    }

    fn random(n: usize, rng: &mut impl Rng) -> Vec<f32> {
        (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect()
    }

    #[test]
    fn products_of_every_shape_and_layout_match_the_definition() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Edges of every blocking constant, 1 and odd widths, and the nets' own shapes.
        let dims = [1, 2, 5, 7, 15, 16, 17, 31, 130, 257, 300];
        for kernel in kernels() {
            for case in 0..120 {
                let m = dims[rng.gen_range(0..dims.len())];
                let n = dims[rng.gen_range(0..dims.len())];
                let k = dims[rng.gen_range(0..dims.len())];
                let (ta, tb) = (case % 2 == 1, (case / 2) % 2 == 1);
                let ad = random(m * k, &mut rng);
                let bd = random(k * n, &mut rng);
                let a = if ta {
                    MatRef::transposed(&ad, k)
                } else {
                    MatRef::col_major(&ad, m)
                };
                let b = if tb {
                    MatRef::transposed(&bd, n)
                } else {
                    MatRef::col_major(&bd, k)
                };
                let ldc = m + case % 3;
                let c0 = random(ldc * n, &mut rng);
                let (alpha, beta) = [(1.0, 0.0), (1.0, 1.0), (-0.5, 2.0)][case % 3];
                let want = naive(m, n, k, alpha, a, b, beta, &c0, ldc);
                let mut got = c0.clone();
                gemm_with(kernel, m, n, k, alpha, a, b, beta, &mut got, ldc);
                for (idx, (g, w)) in got.iter().zip(&want).enumerate() {
                    assert!(
                        (g - w).abs() <= 1e-4 * (1.0 + w.abs()) * (k as f32).sqrt(),
                        "{kernel:?} {m}×{k}·{k}×{n} ta={ta} tb={tb} at {idx}: {g} vs {w}"
                    );
                }
            }
        }
    }

    #[test]
    fn beta_zero_overwrites_nan_and_padding_rows_stay_untouched() {
        for kernel in kernels() {
            let (m, n, k) = (3, 2, 4);
            let a: Vec<f32> = (0..m * k).map(|v| v as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|v| v as f32 * 0.5).collect();
            // ldc 5: rows 3 and 4 of each column are not part of C.
            let mut c = vec![f32::NAN; 5 * n];
            c[3] = 7.0;
            c[9] = 8.0;
            gemm_with(
                kernel,
                m,
                n,
                k,
                1.0,
                MatRef::col_major(&a, m),
                MatRef::col_major(&b, k),
                0.0,
                &mut c,
                5,
            );
            assert!(c[..3].iter().chain(&c[5..8]).all(|v| v.is_finite()));
            assert_eq!((c[3], c[9]), (7.0, 8.0));
            assert!(c[4].is_nan() && c[8].is_nan());
        }
    }

    #[test]
    fn an_empty_depth_scales_c_by_beta() {
        let mut c = vec![2.0; 6];
        gemm(
            2,
            3,
            0,
            1.0,
            MatRef::col_major(&[], 2),
            MatRef::col_major(&[], 0),
            0.5,
            &mut c,
            2,
        );
        assert_eq!(c, vec![1.0; 6]);
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// GFLOP/s of ours and of nalgebra/matrixmultiply at the nets' shapes, one thread, one
    /// after the other: `HEC_GEMM_JSON=docs/bench/gemm.json cargo test --release -p hec-core
    /// --lib gemm_shapes -- --ignored --nocapture` (the JSON only where the variable is set).
    #[test]
    #[ignore]
    fn gemm_shapes() {
        use nalgebra::{DMatrixView, DMatrixViewMut};
        // (m, n, k, A transposed, B transposed): forward, weight grad, input grad of the
        // learner's 400×300 nets at batch 128 and 256, and the re-plan's 256-wide layer.
        let shapes = [
            (400, 128, 9, false, false),
            (300, 128, 400, false, false),
            (300, 400, 128, false, true),
            (400, 9, 128, false, true),
            (400, 128, 300, true, false),
            (9, 128, 400, true, false),
            (300, 256, 400, false, false),
            (300, 400, 256, false, true),
            (400, 256, 300, true, false),
            (256, 4096, 256, false, false),
        ];
        let mut rows = Vec::new();
        for (m, n, k, ta, tb) in shapes {
            let a: Vec<f32> = (0..m * k).map(|v| (v % 7) as f32 * 0.1).collect();
            let b: Vec<f32> = (0..k * n).map(|v| (v % 5) as f32 * 0.1).collect();
            let mut c = vec![0.0f32; m * n];
            let reps = (1e10 / (2.0 * (m * n * k) as f64)).max(10.0) as usize;
            let ar = if ta {
                MatRef::transposed(&a, k)
            } else {
                MatRef::col_major(&a, m)
            };
            let br = if tb {
                MatRef::transposed(&b, n)
            } else {
                MatRef::col_major(&b, k)
            };
            gemm(m, n, k, 1.0, ar, br, 1.0, &mut c, m);
            let t = std::time::Instant::now();
            for _ in 0..reps {
                gemm(m, n, k, 1.0, ar, br, 1.0, &mut c, m);
            }
            let ours = t.elapsed().as_secs_f64() / reps as f64;
            let av = if ta {
                DMatrixView::from_slice_with_strides(&a[..], m, k, k, 1)
            } else {
                DMatrixView::from_slice_with_strides(&a[..], m, k, 1, m)
            };
            let bv = if tb {
                DMatrixView::from_slice_with_strides(&b[..], k, n, n, 1)
            } else {
                DMatrixView::from_slice_with_strides(&b[..], k, n, 1, k)
            };
            let t = std::time::Instant::now();
            for _ in 0..reps {
                let mut cm = DMatrixViewMut::from_slice(&mut c, m, n);
                cm.gemm(1.0, &av, &bv, 1.0);
            }
            let theirs = t.elapsed().as_secs_f64() / reps as f64;
            let gf = |s: f64| 2.0 * (m * n * k) as f64 / s / 1e9;
            println!(
                "{m:>4}x{n:<4}x{k:<4} ta={ta:<5} tb={tb:<5} ours {:6.1} GFLOP/s  matrixmultiply {:6.1}  ratio {:.2}",
                gf(ours),
                gf(theirs),
                theirs / ours
            );
            rows.push(serde_json::json!({
                "m": m, "n": n, "k": k, "a_transposed": ta, "b_transposed": tb,
                "hec_gflops": gf(ours), "matrixmultiply_gflops": gf(theirs),
                "ratio": theirs / ours,
            }));
        }
        if let Ok(path) = std::env::var("HEC_GEMM_JSON") {
            let v = serde_json::json!({
                "what": "C = A·B + C, f32, one thread: hec's blocked GEMM (AVX2+FMA kernel where \
                         detected) against matrixmultiply through nalgebra, at the shapes of \
                         the learner's 400x300 nets (batch 128, 256: forward, weight and input \
                         gradients) and of the re-plan's 256-wide layer (4096 states per thread)",
                "kernel": format!("{:?}", best_kernel()),
                "shapes": rows,
            });
            std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap() + "\n").unwrap();
        }
    }
}
