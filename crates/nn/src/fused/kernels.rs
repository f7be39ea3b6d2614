//! The plain-slice kernels behind [`super`]'s fused ops: LayerNorm, linear layers with a bias,
//! residual or GELU epilogue, and packed-QKV softmax attention, each with its hand-written
//! backward pass.
//!
//! Everything works on contiguous row-major `f32` slices and knows nothing of burn, so each
//! kernel is tested here against a naive `f64` computation. Work is split over rayon in chunks
//! of a fixed number of rows, and every reduction across rows (the parameter gradients) sums
//! one partial per chunk in chunk order: the result does not depend on the thread count or on
//! work stealing, which keeps training bit-reproducible.
//!
//! The loops are written branch-free over contiguous rows so the compiler vectorises them; the
//! exponential is a polynomial ([`exp`]) rather than libm's scalar call for the same reason.
//! The attention's matrix products go to the `gemm` crate (the kernels burn-flex itself uses,
//! dispatched at run time to AVX2/AVX-512) on strided views, so the packed `[B, L, 3D]`
//! projection is read in place, never split or transposed.

use rayon::prelude::*;

/// Rows per parallel work item. Fixed (not derived from the thread count) so that the order of
/// every floating-point reduction is too.
const ROWS_PER_TASK: usize = 32;

/// Elements per parallel work item of the elementwise kernels.
const ELEMENTS_PER_TASK: usize = 16 * 1024;

/// Below this many elements a kernel runs in the calling thread: a rayon call from outside the
/// pool costs a thread hop (tens of µs), more than a small tensor's work (batch-1 inference
/// calls dozens of these per action chunk).
const MIN_PARALLEL_ELEMENTS: usize = 64 * 1024;

/// Whether work over `elements` values is worth the rayon pool.
pub(super) fn parallel(elements: usize) -> bool {
    elements >= MIN_PARALLEL_ELEMENTS
}

/// One chunk iterator of [`for_each_chunk!`] / [`map_chunks!`]: `(mut v, n)` for mutable chunks
/// of `n`, `(ref v, n)` for shared ones; `par` or `seq`.
macro_rules! chunk_iter {
    (par (mut $a:expr, $n:expr)) => {
        $a.par_chunks_mut($n)
    };
    (par (ref $a:expr, $n:expr)) => {
        $a.par_chunks($n)
    };
    (seq (mut $a:expr, $n:expr)) => {
        $a.chunks_mut($n)
    };
    (seq (ref $a:expr, $n:expr)) => {
        $a.chunks($n)
    };
    ($mode:ident $first:tt $(, $rest:tt)*) => {
        chunk_iter!($mode $first)$(.zip(chunk_iter!($mode $rest)))*
    };
}

/// `for_each_chunk!(parallel, [(mut y, n), (ref x, n)], |(y, x)| …)`: zip the slices' chunks and
/// run the body on each, over rayon when `parallel`, else in this thread (same chunks, same
/// order of every reduction either way). `enumerate` before the list numbers the chunks.
macro_rules! for_each_chunk {
    ($parallel:expr, enumerate [$($it:tt),+], $body:expr) => {{
        let body = $body;
        if $parallel {
            chunk_iter!(par $($it),+).enumerate().for_each(&body)
        } else {
            chunk_iter!(seq $($it),+).enumerate().for_each(&body)
        }
    }};
    ($parallel:expr, [$($it:tt),+], $body:expr) => {{
        let body = $body;
        if $parallel {
            chunk_iter!(par $($it),+).for_each(&body)
        } else {
            chunk_iter!(seq $($it),+).for_each(&body)
        }
    }};
}

/// Like [`for_each_chunk!`], collecting the body's results in chunk order.
macro_rules! map_chunks {
    ($parallel:expr, enumerate [$($it:tt),+], $body:expr) => {{
        let body = $body;
        if $parallel {
            chunk_iter!(par $($it),+).enumerate().map(&body).collect()
        } else {
            chunk_iter!(seq $($it),+).enumerate().map(&body).collect()
        }
    }};
    ($parallel:expr, [$($it:tt),+], $body:expr) => {{
        let body = $body;
        if $parallel {
            chunk_iter!(par $($it),+).map(&body).collect()
        } else {
            chunk_iter!(seq $($it),+).map(&body).collect()
        }
    }};
}

/// A mutable chunk, as the chunk macros hand it to their bodies.
type Out<'a> = &'a mut [f32];
/// A shared chunk.
type In<'a> = &'a [f32];
/// One output chunk zipped with three inputs.
type OutInInIn<'a> = (((Out<'a>, In<'a>), In<'a>), In<'a>);

/// A raw pointer that may cross threads. Used where parallel tasks write disjoint, strided parts
/// of one buffer (heads of an attention output), which slices cannot express.
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: every user writes a set of elements no other task touches (documented at each use).
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

impl SendPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// `e^x` in `f32`, branch-free so loops over it vectorise: `x = k·ln 2 + r` with `|r| ≤ ln2/2`
/// and a degree-6 Taylor polynomial for `e^r` (relative error < 2·10⁻⁷); inputs are clamped to
/// `[-87, 88]` (below: ≈ 0, the smallest normal range; `-inf` gives ≈ 1.6·10⁻³⁸, not 0, which
/// is harmless in a softmax whose other terms are ≥ 1).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding 1.5·2²³ rounds to the nearest integer in the mantissa (no `round` call, which
    // would not vectorise without SSE4.1).
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + MAGIC;
    let k = t - MAGIC;
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    let ki = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    p * f32::from_bits(((ki + 127) << 23) as u32)
}

/// `erf(z)` and `e^{-z²}` together (the GELU needs both): Abramowitz & Stegun 7.1.26
/// (absolute error ≤ 1.5·10⁻⁷), odd extension for `z < 0`.
#[inline(always)]
fn erf_and_gauss(z: f32) -> (f32, f32) {
    const P: f32 = 0.327_591_1;
    const A: [f32; 5] = [
        0.254_829_6,
        -0.284_496_74,
        1.421_413_7,
        -1.453_152_1,
        1.061_405_4,
    ];
    let a = z.abs();
    let t = 1.0 / (1.0 + P * a);
    let poly = t * (A[0] + t * (A[1] + t * (A[2] + t * (A[3] + t * A[4]))));
    let g = exp(-a * a);
    let e = 1.0 - poly * g;
    (e.copysign(z), g)
}

/// GELU (exact, erf form) of `u` and its derivative `Φ(u) + u·φ(u)`.
#[inline(always)]
pub fn gelu_and_slope(u: f32) -> (f32, f32) {
    const SQRT_HALF: f32 = std::f32::consts::FRAC_1_SQRT_2;
    // 1/√(2π)
    const INV_SQRT_TAU: f32 = 0.398_942_3;
    let (e, g) = erf_and_gauss(u * SQRT_HALF);
    let cdf = 0.5 * (1.0 + e);
    (u * cdf, cdf + u * INV_SQRT_TAU * g)
}

/// Sum the per-chunk partials (each `width` long) in chunk order.
pub(super) fn sum_partials(partials: Vec<Vec<f32>>, width: usize) -> Vec<f32> {
    let mut total = vec![0.0f32; width];
    for p in partials {
        for (t, v) in total.iter_mut().zip(p) {
            *t += v;
        }
    }
    total
}

/// LayerNorm forward over rows of width `d`: `y = (x − μ)/√(σ² + ε)·γ + β` (biased variance,
/// like burn and PyTorch). Also returns each row's `(μ, 1/√(σ² + ε))` for the backward pass.
///
/// Shapes: `x [n, d]`, `gamma [d]`, `beta [d]` → `(y [n, d], stats [n, 2])`.
pub fn layer_norm_forward(
    x: &[f32],
    d: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = x.len() / d;
    let mut y = vec![0.0f32; n * d];
    let mut stats = vec![0.0f32; n * 2];
    for_each_chunk!(
    parallel(x.len()),
    [(mut y, ROWS_PER_TASK * d), (mut stats, ROWS_PER_TASK * 2), (ref x, ROWS_PER_TASK * d)],
    |((y, st), x): ((&mut [f32], &mut [f32]), &[f32])| {
        for ((yr, s), xr) in y.chunks_mut(d).zip(st.chunks_mut(2)).zip(x.chunks(d)) {
            let mean = xr.iter().sum::<f32>() / d as f32;
            let var = xr.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
            let rstd = 1.0 / (var + eps).sqrt();
            for (((o, &v), &g), &b) in yr.iter_mut().zip(xr).zip(gamma).zip(beta) {
                *o = (v - mean) * rstd * g + b;
            }
            s[0] = mean;
            s[1] = rstd;
        }
    });
    (y, stats)
}

/// LayerNorm backward. With `x̂ = (x − μ)·r` and `g = dy·γ`:
/// `dx = r·(g − mean(g) − x̂·mean(g·x̂))`, `dγ = Σ_rows dy·x̂`, `dβ = Σ_rows dy`.
///
/// Shapes: `x, dy [n, d]`, `gamma [d]`, `stats [n, 2]` → `(dx [n, d], dγ [d], dβ [d])`.
pub fn layer_norm_backward(
    x: &[f32],
    d: usize,
    gamma: &[f32],
    stats: &[f32],
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let n = x.len() / d;
    let mut dx = vec![0.0f32; n * d];
    let partials: Vec<Vec<f32>> = map_chunks!(
        parallel(x.len()),
        [
            (mut dx, ROWS_PER_TASK * d),
            (ref x, ROWS_PER_TASK * d),
            (ref dy, ROWS_PER_TASK * d),
            (ref stats, ROWS_PER_TASK * 2)
        ],
        |(((dx, x), dy), st): OutInInIn| {
            // [dγ | dβ] of this chunk.
            let mut part = vec![0.0f32; 2 * d];
            let mut xhat = vec![0.0f32; d];
            for (((dxr, xr), dyr), s) in dx
                .chunks_mut(d)
                .zip(x.chunks(d))
                .zip(dy.chunks(d))
                .zip(st.chunks(2))
            {
                let (mean, rstd) = (s[0], s[1]);
                let mut sum_g = 0.0f32;
                let mut sum_gx = 0.0f32;
                for ((h, &v), (&g, &o)) in xhat.iter_mut().zip(xr).zip(gamma.iter().zip(dyr)) {
                    *h = (v - mean) * rstd;
                    sum_g += o * g;
                    sum_gx += o * g * *h;
                }
                let (mg, mgx) = (sum_g / d as f32, sum_gx / d as f32);
                for (((o, &h), &g), &t) in dxr.iter_mut().zip(&xhat).zip(gamma).zip(dyr) {
                    *o = rstd * (t * g - mg - h * mgx);
                }
                let (pg, pb) = part.split_at_mut(d);
                for (((a, b), &h), &t) in pg.iter_mut().zip(pb.iter_mut()).zip(&xhat).zip(dyr) {
                    *a += t * h;
                    *b += t;
                }
            }
            part
        }
    );
    let total = sum_partials(partials, 2 * d);
    let (dgamma, dbeta) = total.split_at(d);
    (dx, dgamma.to_vec(), dbeta.to_vec())
}

/// GroupNorm forward on `x [B, C, S]` (`S` = the product of any trailing axes) with `groups`
/// groups: each `(b, group)` block of `C/groups · S` contiguous values is normalised by its own
/// mean and biased variance, then scaled and shifted per channel. Also returns each block's
/// `(μ, 1/√(σ² + ε))`.
///
/// Shapes: `x [B, C, S]`, `gamma, beta [C]` → `(y [B, C, S], stats [B·groups, 2])`.
pub fn group_norm_forward(
    x: &[f32],
    (c, s): (usize, usize),
    groups: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let cg = c / groups;
    let block = cg * s;
    let mut y = vec![0.0f32; x.len()];
    let mut stats = vec![0.0f32; x.len() / block * 2];
    for_each_chunk!(
    parallel(x.len()),
    enumerate [(mut y, block), (mut stats, 2), (ref x, block)],
    |(i, ((yb, st), xb)): (usize, ((Out, Out), In))| {
        let n = block as f32;
        let mean = xb.iter().sum::<f32>() / n;
        let var = xb.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let rstd = 1.0 / (var + eps).sqrt();
        let c0 = (i % groups) * cg;
        for (j, (yr, xr)) in yb.chunks_mut(s).zip(xb.chunks(s)).enumerate() {
            let (g, b) = (gamma[c0 + j] * rstd, beta[c0 + j]);
            for (o, &v) in yr.iter_mut().zip(xr) {
                *o = (v - mean) * g + b;
            }
        }
        st[0] = mean;
        st[1] = rstd;
    });
    (y, stats)
}

/// GroupNorm backward, per `(b, group)` block with `x̂ = (x − μ)·r` and `g = dy·γ_c`:
/// `dx = r·(g − mean(g) − x̂·mean(g·x̂))`; `dγ_c = Σ dy·x̂`, `dβ_c = Σ dy` over batch and `S`
/// (one partial per block, summed in block order).
///
/// Shapes: `x, dy [B, C, S]`, `gamma [C]`, `stats [B·groups, 2]` → `(dx, dγ [C], dβ [C])`.
pub fn group_norm_backward(
    x: &[f32],
    (c, s): (usize, usize),
    groups: usize,
    gamma: &[f32],
    stats: &[f32],
    dy: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let cg = c / groups;
    let block = cg * s;
    let mut dx = vec![0.0f32; x.len()];
    // Per block: [dγ | dβ] of its cg channels.
    let partials: Vec<Vec<f32>> = map_chunks!(
        parallel(x.len()),
        enumerate [(mut dx, block), (ref x, block), (ref dy, block), (ref stats, 2)],
        |(i, (((dxb, xb), dyb), st)): (usize, OutInInIn)| {
            let (mean, rstd) = (st[0], st[1]);
            let c0 = (i % groups) * cg;
            let mut part = vec![0.0f32; 2 * cg];
            let (mut sum_g, mut sum_gx) = (0.0f32, 0.0f32);
            for (j, (xr, yr)) in xb.chunks(s).zip(dyb.chunks(s)).enumerate() {
                let gm = gamma[c0 + j];
                let (mut a, mut b) = (0.0f32, 0.0f32);
                for (&v, &t) in xr.iter().zip(yr) {
                    let h = (v - mean) * rstd;
                    a += t * h;
                    b += t;
                }
                part[j] = a;
                part[cg + j] = b;
                sum_g += gm * b;
                sum_gx += gm * a;
            }
            let n = block as f32;
            let (mg, mgx) = (sum_g / n, sum_gx / n);
            for (j, (dr, (xr, yr))) in dxb
                .chunks_mut(s)
                .zip(xb.chunks(s).zip(dyb.chunks(s)))
                .enumerate()
            {
                let gm = gamma[c0 + j];
                for ((o, &v), &t) in dr.iter_mut().zip(xr).zip(yr) {
                    let h = (v - mean) * rstd;
                    *o = rstd * (t * gm - mg - h * mgx);
                }
            }
            part
        }
    );
    let mut dgamma = vec![0.0f32; c];
    let mut dbeta = vec![0.0f32; c];
    for (i, part) in partials.iter().enumerate() {
        let c0 = (i % groups) * cg;
        for j in 0..cg {
            dgamma[c0 + j] += part[j];
            dbeta[c0 + j] += part[cg + j];
        }
    }
    (dx, dgamma, dbeta)
}

/// Mish `x·tanh(softplus(x))` and its derivative from one exponential: with `e = eˣ`,
/// `tanh(ln(1 + e)) = n/(n + 2)` where `n = e·(e + 2)`, and
/// `mish'(x) = t + x·(1 − t²)·σ(x)`. `eˣ` is capped at `x = 20`, where `t` is 1 in `f32`.
#[inline(always)]
pub fn mish_and_slope(x: f32) -> (f32, f32) {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    let t = n / (n + 2.0);
    let sigmoid = e / (1.0 + e);
    (x * t, t + x * (1.0 - t * t) * sigmoid)
}

/// `f` of every element, in chunks over rayon for large inputs.
fn map_elements(x: &[f32], f: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    for_each_chunk!(
        parallel(x.len()),
        [(mut y, ELEMENTS_PER_TASK), (ref x, ELEMENTS_PER_TASK)],
        |(y, x): (&mut [f32], &[f32])| {
            for (o, &v) in y.iter_mut().zip(x) {
                *o = f(v);
            }
        }
    );
    y
}

/// Elementwise Mish. Shapes: any → the same.
pub fn mish_forward(x: &[f32]) -> Vec<f32> {
    map_elements(x, |v| mish_and_slope(v).0)
}

/// Elementwise GELU (exact, erf form; the erf is a vectorisable polynomial, not libm's).
/// Shapes: any → the same.
pub fn gelu_forward(x: &[f32]) -> Vec<f32> {
    map_elements(x, |v| gelu_and_slope(v).0)
}

/// `dy·mish'(x)`. Shapes: `x, dy` the same → the same.
pub fn mish_backward(x: &[f32], dy: &[f32]) -> Vec<f32> {
    chain_rule(x, dy, |v| mish_and_slope(v).1)
}

/// `dy·f'(x)` elementwise for an activation whose slope is `slope`, in chunks over rayon for
/// large inputs. Shapes: `x, dy` the same → the same.
fn chain_rule(x: &[f32], dy: &[f32], slope: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    let mut g = vec![0.0f32; x.len()];
    for_each_chunk!(
        parallel(x.len()),
        [(mut g, ELEMENTS_PER_TASK), (ref x, ELEMENTS_PER_TASK), (ref dy, ELEMENTS_PER_TASK)],
        |((g, x), t): ((&mut [f32], &[f32]), &[f32])| {
            for ((o, &v), &d) in g.iter_mut().zip(x).zip(t) {
                *o = d * slope(v);
            }
        }
    );
    g
}

/// What follows the matrix product in [`linear_forward`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epilogue {
    /// `y = x·W + b`.
    Bias,
    /// `y = r + x·W + b` (a residual connection; `r` has the output's shape).
    Residual,
    /// `y = GELU(x·W + b)` (exact erf GELU).
    Gelu,
}

/// Threads for one `m×k · k×n` product: all of them from about 192³ multiply-adds (burn-flex's
/// own threshold), one below.
pub(super) fn gemm_parallelism(m: usize, n: usize, k: usize) -> gemm::Parallelism {
    if m.saturating_mul(n).saturating_mul(k) >= 192 * 192 * 192 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    }
}

/// Column sums of `m [n, f]`, one partial per fixed chunk of rows, summed in chunk order.
fn column_sums(m: &[f32], f: usize) -> Vec<f32> {
    let partials: Vec<Vec<f32>> = map_chunks!(
        parallel(m.len()),
        [(ref m, ROWS_PER_TASK * f)],
        |rows: &[f32]| {
            let mut part = vec![0.0f32; f];
            for row in rows.chunks(f) {
                for (p, &v) in part.iter_mut().zip(row) {
                    *p += v;
                }
            }
            part
        }
    );
    sum_partials(partials, f)
}

/// A linear layer and its epilogue over rows: the output starts as the bias (plus the residual)
/// and the product `x·W` is accumulated into it by one `gemm` call, so the bias and the
/// residual cost no pass of their own.
///
/// Shapes: `x [n, d]`, `w [d, f]`, `bias [f]`, `residual [n, f]` (only for
/// [`Epilogue::Residual`]) → `(y [n, f], pre [n, f])`, where `pre` is the pre-activation
/// `x·W + b` for [`Epilogue::Gelu`] (kept for the backward pass) and empty otherwise.
pub fn linear_forward(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    epilogue: Epilogue,
    residual: Option<&[f32]>,
) -> (Vec<f32>, Vec<f32>) {
    let f = bias.len();
    let d = w.len() / f;
    let n = x.len() / d;
    let mut y = vec![0.0f32; n * f];
    for_each_chunk!(
    parallel(y.len()),
    enumerate [(mut y, ROWS_PER_TASK * f)],
    |(c, rows): (usize, &mut [f32])| {
        for (i, row) in rows.chunks_mut(f).enumerate() {
            row.copy_from_slice(bias);
            if let Some(r) = residual {
                let at = (c * ROWS_PER_TASK + i) * f;
                for (o, &v) in row.iter_mut().zip(&r[at..at + f]) {
                    *o += v;
                }
            }
        }
    });
    // SAFETY: x is [n, d], w is [d, f], y is [n, f], all row-major and distinct.
    unsafe {
        matmul(
            (n, f, d),
            y.as_mut_ptr(),
            (f, 1),
            true,
            x.as_ptr(),
            (d, 1),
            w.as_ptr(),
            (f, 1),
            1.0,
            gemm_parallelism(n, f, d),
        );
    }
    if epilogue != Epilogue::Gelu {
        return (y, Vec::new());
    }
    let mut act = vec![0.0f32; n * f];
    for_each_chunk!(
    parallel(y.len()),
    [(mut act, ROWS_PER_TASK * f), (ref y, ROWS_PER_TASK * f)],
    |(a, h): (&mut [f32], &[f32])| {
        for (o, &v) in a.iter_mut().zip(h) {
            *o = gelu_and_slope(v).0;
        }
    });
    (act, y)
}

/// `dy·GELU'(pre)`: the gradient at the pre-activation of [`Epilogue::Gelu`] (and of
/// [`gelu_forward`]).
pub fn gelu_backward(pre: &[f32], dy: &[f32]) -> Vec<f32> {
    chain_rule(pre, dy, |v| gelu_and_slope(v).1)
}

/// `(dx, dW, db)` of [`linear_backward`], each `None` when not asked for.
pub type LinearGrads = (Option<Vec<f32>>, Option<Vec<f32>>, Option<Vec<f32>>);

/// Gradients of `y = x·W + b` from the gradient `dy` at its output: `dx = dy·Wᵀ`,
/// `dW = xᵀ·dy`, `db = Σ_rows dy`, each only when asked for. The transposes are strides given
/// to `gemm`, never copies.
///
/// Shapes: `x [n, d]`, `w [d, f]`, `dy [n, f]` → `(dx [n, d], dW [d, f], db [f])`.
pub fn linear_backward(
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    f: usize,
    (want_dx, want_dw, want_db): (bool, bool, bool),
) -> LinearGrads {
    let d = w.len() / f;
    let n = x.len() / d;
    let dx = want_dx.then(|| {
        let mut dx = vec![0.0f32; n * d];
        // SAFETY: dy [n, f] · (w [d, f])ᵀ into dx [n, d].
        unsafe {
            matmul(
                (n, d, f),
                dx.as_mut_ptr(),
                (d, 1),
                false,
                dy.as_ptr(),
                (f, 1),
                w.as_ptr(),
                (1, f),
                1.0,
                gemm_parallelism(n, d, f),
            );
        }
        dx
    });
    let dw = want_dw.then(|| {
        let mut dw = vec![0.0f32; d * f];
        // SAFETY: (x [n, d])ᵀ · dy [n, f] into dw [d, f].
        unsafe {
            matmul(
                (d, f, n),
                dw.as_mut_ptr(),
                (f, 1),
                false,
                x.as_ptr(),
                (1, d),
                dy.as_ptr(),
                (f, 1),
                1.0,
                gemm_parallelism(d, f, n),
            );
        }
        dw
    });
    let db = want_db.then(|| column_sums(dy, f));
    (dx, dw, db)
}

/// Shape of one packed-QKV attention call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttentionShape {
    /// Batch.
    pub batch: usize,
    /// Sequence length (queries = keys).
    pub len: usize,
    /// Model width `D` (the packed input has `3D` features: `q | k | v`, heads contiguous).
    pub d_model: usize,
    /// Heads (`D` divisible by it).
    pub heads: usize,
    /// Mask keys after the query.
    pub causal: bool,
    /// RoPE base θ on queries and keys (rotate-half, positions along the sequence), if any.
    pub rope_theta: Option<f64>,
}

impl AttentionShape {
    fn head_dim(&self) -> usize {
        self.d_model / self.heads
    }

    /// Elements of the saved softmax probabilities `[B, H, L, L]`.
    pub fn probs_len(&self) -> usize {
        self.batch * self.heads * self.len * self.len
    }
}

/// `cos`/`sin` tables `[L, hd/2]` of RoPE (angle `p·θ^(−2i/hd)`, computed in `f64`).
fn rope_tables(len: usize, hd: usize, theta: f64) -> (Vec<f32>, Vec<f32>) {
    let half = hd / 2;
    let mut c = Vec::with_capacity(len * half);
    let mut s = Vec::with_capacity(len * half);
    for p in 0..len {
        for i in 0..half {
            let (si, co) = (p as f64 * theta.powf(-(2.0 * i as f64) / hd as f64)).sin_cos();
            c.push(co as f32);
            s.push(si as f32);
        }
    }
    (c, s)
}

/// Rotate the `L` head vectors at `src` (row stride `stride`) into the contiguous `dst [L, hd]`;
/// `sign` −1 applies the inverse rotation (for gradients).
fn rotate(
    src: &[f32],
    stride: usize,
    dst: &mut [f32],
    hd: usize,
    tables: &(Vec<f32>, Vec<f32>),
    sign: f32,
) {
    let half = hd / 2;
    for (p, out) in dst.chunks_mut(hd).enumerate() {
        let row = &src[p * stride..p * stride + hd];
        let (c, s) = (&tables.0[p * half..][..half], &tables.1[p * half..][..half]);
        let (o1, o2) = out.split_at_mut(half);
        for i in 0..half {
            let (a, b) = (row[i], row[half + i]);
            let sn = sign * s[i];
            o1[i] = a * c[i] - b * sn;
            o2[i] = b * c[i] + a * sn;
        }
    }
}

/// `f(i)` for every `i < n`, over rayon when `parallel`, else in this thread.
fn for_each_index(n: usize, parallel: bool, f: impl Fn(usize) + Send + Sync) {
    if parallel {
        (0..n).into_par_iter().for_each(f)
    } else {
        (0..n).for_each(f)
    }
}

/// One strided matrix product `dst[m×n] = scale · lhs[m×k] · rhs[k×n]` (or `+=` when
/// `accumulate`), each operand given by its row and column strides.
///
/// # Safety
/// Every pointer must be valid for the extents its strides imply, and `dst` must not alias
/// the operands.
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    lhs: *const f32,
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: *const f32,
    (rhs_rs, rhs_cs): (usize, usize),
    scale: f32,
    parallelism: gemm::Parallelism,
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        dst_cs as isize,
        dst_rs as isize,
        accumulate,
        lhs,
        lhs_cs as isize,
        lhs_rs as isize,
        rhs,
        rhs_cs as isize,
        rhs_rs as isize,
        1.0,
        scale,
        false,
        false,
        false,
        parallelism,
    );
}

/// [`matmul`] on one thread: the attention's per-head products are small and already run in
/// parallel across heads.
///
/// # Safety
/// As for [`matmul`].
#[allow(clippy::too_many_arguments)]
unsafe fn head_matmul(
    mnk: (usize, usize, usize),
    dst: *mut f32,
    dst_strides: (usize, usize),
    accumulate: bool,
    lhs: *const f32,
    lhs_strides: (usize, usize),
    rhs: *const f32,
    rhs_strides: (usize, usize),
    scale: f32,
) {
    matmul(
        mnk,
        dst,
        dst_strides,
        accumulate,
        lhs,
        lhs_strides,
        rhs,
        rhs_strides,
        scale,
        gemm::Parallelism::None,
    )
}

/// One head's queries and keys as `(q, k, row stride)` views of `base` (one batch's packed
/// `[L, 3D]` rows): the packed rows in place, or, with RoPE tables, rotated copies written to
/// `rot`, which must outlive the pointers.
fn head_queries_keys(
    base: &[f32],
    (q_off, k_off): (usize, usize),
    (len, d, hd): (usize, usize, usize),
    tables: Option<&(Vec<f32>, Vec<f32>)>,
    rot: &mut Vec<f32>,
) -> (*const f32, *const f32, usize) {
    match tables {
        Some(t) => {
            *rot = vec![0.0f32; 2 * len * hd];
            let (rq, rk) = rot.split_at_mut(len * hd);
            rotate(&base[q_off..], 3 * d, rq, hd, t, 1.0);
            rotate(&base[k_off..], 3 * d, rk, hd, t, 1.0);
            (rq.as_ptr(), rk.as_ptr(), hd)
        }
        None => (base[q_off..].as_ptr(), base[k_off..].as_ptr(), 3 * d),
    }
}

/// Row-wise softmax of the `[L, L]` scores in place, keys after the query masked when causal.
fn softmax_rows(s: &mut [f32], len: usize, causal: bool) {
    for (i, row) in s.chunks_mut(len).enumerate() {
        let valid = if causal { i + 1 } else { len };
        let max = row[..valid]
            .iter()
            .fold(f32::NEG_INFINITY, |m, &v| m.max(v));
        let mut sum = 0.0f32;
        for v in &mut row[..valid] {
            *v = exp(*v - max);
            sum += *v;
        }
        let inv = 1.0 / sum;
        for v in &mut row[..valid] {
            *v *= inv;
        }
        for v in &mut row[valid..] {
            *v = 0.0;
        }
    }
}

/// Multi-head softmax attention from the packed projection: for each batch and head,
/// `O = softmax(Q Kᵀ/√hd [+ causal mask]) V`, written to the head's columns of the output.
/// When `probs` is given, the softmax probabilities are kept there for the backward pass.
///
/// Shapes: `qkv [B, L, 3D]` → `(out [B, L, D], probs [B, H, L, L])`.
pub fn attention_forward(
    qkv: &[f32],
    shape: AttentionShape,
    keep_probs: bool,
) -> (Vec<f32>, Vec<f32>) {
    let AttentionShape {
        batch,
        len,
        d_model: d,
        heads,
        causal,
        rope_theta,
    } = shape;
    let hd = shape.head_dim();
    let scale = (hd as f32).powf(-0.5);
    let tables = rope_theta.map(|t| rope_tables(len, hd, t));
    let mut out = vec![0.0f32; batch * len * d];
    let mut probs = vec![0.0f32; if keep_probs { shape.probs_len() } else { 0 }];
    let out_ptr = SendPtr(out.as_mut_ptr());
    let probs_ptr = SendPtr(probs.as_mut_ptr());
    for_each_index(
        batch * heads,
        parallel(batch * heads * len * len * 8),
        |bh| {
            let (b, h) = (bh / heads, bh % heads);
            let base = &qkv[b * len * 3 * d..(b + 1) * len * 3 * d];
            let (q_off, k_off, v_off) = (h * hd, d + h * hd, 2 * d + h * hd);
            let mut rot = Vec::new();
            let (q, k, qk_rs) = head_queries_keys(
                base,
                (q_off, k_off),
                (len, d, hd),
                tables.as_ref(),
                &mut rot,
            );
            let mut scratch = if keep_probs {
                Vec::new()
            } else {
                vec![0.0f32; len * len]
            };
            let s: &mut [f32] = if keep_probs {
                // SAFETY: task `bh` alone owns probs[bh·L² .. (bh+1)·L²].
                unsafe {
                    std::slice::from_raw_parts_mut(probs_ptr.get().add(bh * len * len), len * len)
                }
            } else {
                &mut scratch
            };
            // SAFETY: q, k are [L, hd] views with row stride qk_rs inside `base`/`rot`; s is L×L;
            // the output block (rows of batch b, columns h·hd..) is written by this task only.
            unsafe {
                head_matmul(
                    (len, len, hd),
                    s.as_mut_ptr(),
                    (len, 1),
                    false,
                    q,
                    (qk_rs, 1),
                    k,
                    (1, qk_rs),
                    scale,
                );
                softmax_rows(s, len, causal);
                head_matmul(
                    (len, hd, len),
                    out_ptr.get().add(b * len * d + h * hd),
                    (d, 1),
                    false,
                    s.as_ptr(),
                    (len, 1),
                    base[v_off..].as_ptr(),
                    (3 * d, 1),
                    1.0,
                );
            }
            drop(rot);
        },
    );
    (out, probs)
}

/// Backward of [`attention_forward`], from the saved probabilities `P`:
/// `dV = Pᵀ dO`, `dP = dO Vᵀ`, `dS = P ⊙ (dP − rowsum(dP ⊙ P))/√hd`, `dQ = dS K`, `dK = dSᵀ Q`
/// (through the inverse rotation when RoPE is on).
///
/// Shapes: `qkv [B, L, 3D]`, `probs [B, H, L, L]`, `dout [B, L, D]` → `dqkv [B, L, 3D]`.
pub fn attention_backward(
    qkv: &[f32],
    probs: &[f32],
    dout: &[f32],
    shape: AttentionShape,
) -> Vec<f32> {
    let AttentionShape {
        batch,
        len,
        d_model: d,
        heads,
        rope_theta,
        ..
    } = shape;
    let hd = shape.head_dim();
    let scale = (hd as f32).powf(-0.5);
    let tables = rope_theta.map(|t| rope_tables(len, hd, t));
    let mut dqkv = vec![0.0f32; batch * len * 3 * d];
    let dptr = SendPtr(dqkv.as_mut_ptr());
    for_each_index(
        batch * heads,
        parallel(batch * heads * len * len * 8),
        |bh| {
            let (b, h) = (bh / heads, bh % heads);
            let base = &qkv[b * len * 3 * d..(b + 1) * len * 3 * d];
            let p = &probs[bh * len * len..(bh + 1) * len * len];
            let dob = dout[b * len * d + h * hd..].as_ptr();
            let (q_off, k_off, v_off) = (h * hd, d + h * hd, 2 * d + h * hd);
            let mut rot = Vec::new();
            let (q, k, qk_rs) = head_queries_keys(
                base,
                (q_off, k_off),
                (len, d, hd),
                tables.as_ref(),
                &mut rot,
            );
            let mut ds = vec![0.0f32; len * len];
            // SAFETY: this task writes only the q/k/v columns of head h in batch b's rows of dqkv;
            // all operands are views of buffers of the documented shapes.
            unsafe {
                let dq_base = dptr.get().add(b * len * 3 * d);
                // dV = Pᵀ dO
                head_matmul(
                    (len, hd, len),
                    dq_base.add(v_off),
                    (3 * d, 1),
                    false,
                    p.as_ptr(),
                    (1, len),
                    dob,
                    (d, 1),
                    1.0,
                );
                // dP = dO Vᵀ
                head_matmul(
                    (len, len, hd),
                    ds.as_mut_ptr(),
                    (len, 1),
                    false,
                    dob,
                    (d, 1),
                    base[v_off..].as_ptr(),
                    (1, 3 * d),
                    1.0,
                );
            }
            for (dr, pr) in ds.chunks_mut(len).zip(p.chunks(len)) {
                let dot: f32 = dr.iter().zip(pr).map(|(a, b)| a * b).sum();
                for (g, &pv) in dr.iter_mut().zip(pr) {
                    *g = pv * (*g - dot) * scale;
                }
            }
            unsafe {
                let dq_base = dptr.get().add(b * len * 3 * d);
                match &tables {
                    None => {
                        head_matmul(
                            (len, hd, len),
                            dq_base.add(q_off),
                            (3 * d, 1),
                            false,
                            ds.as_ptr(),
                            (len, 1),
                            k,
                            (qk_rs, 1),
                            1.0,
                        );
                        head_matmul(
                            (len, hd, len),
                            dq_base.add(k_off),
                            (3 * d, 1),
                            false,
                            ds.as_ptr(),
                            (1, len),
                            q,
                            (qk_rs, 1),
                            1.0,
                        );
                    }
                    Some(t) => {
                        // Gradients w.r.t. the rotated q, k, then rotated back into dqkv.
                        let mut g = vec![0.0f32; 2 * len * hd];
                        let (gq, gk) = g.split_at_mut(len * hd);
                        head_matmul(
                            (len, hd, len),
                            gq.as_mut_ptr(),
                            (hd, 1),
                            false,
                            ds.as_ptr(),
                            (len, 1),
                            k,
                            (qk_rs, 1),
                            1.0,
                        );
                        head_matmul(
                            (len, hd, len),
                            gk.as_mut_ptr(),
                            (hd, 1),
                            false,
                            ds.as_ptr(),
                            (1, len),
                            q,
                            (qk_rs, 1),
                            1.0,
                        );
                        let mut back = vec![0.0f32; len * hd];
                        for (grad, off) in [(&*gq, q_off), (&*gk, k_off)] {
                            rotate(grad, hd, &mut back, hd, t, -1.0);
                            for (p, row) in back.chunks(hd).enumerate() {
                                let dst = dq_base.add(p * 3 * d + off);
                                for (i, &v) in row.iter().enumerate() {
                                    *dst.add(i) = v;
                                }
                            }
                        }
                    }
                }
            }
            drop(rot);
        },
    );
    dqkv
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use crate::fused::with_threads;
    use crate::NnRng;

    fn randn(n: usize, seed: u64) -> Vec<f32> {
        let mut r = NnRng::new(seed);
        (0..n).map(|_| r.normal() as f32).collect()
    }

    fn f64s(v: &[f32]) -> Vec<f64> {
        v.iter().map(|&a| a as f64).collect()
    }

    #[test]
    fn exp_matches_std_to_float_precision() {
        for i in -8700..=8800 {
            let x = i as f32 * 0.01;
            let (got, want) = (exp(x) as f64, (x as f64).exp());
            assert!(
                ((got - want) / want).abs() < 4e-7,
                "exp({x}) = {got}, want {want}"
            );
        }
        assert!(exp(f32::NEG_INFINITY) < 1e-37);
    }

    #[test]
    fn gelu_and_slope_match_erf_form_and_finite_difference() {
        for i in -800..=800 {
            let u = i as f32 * 0.01;
            let (g, s) = gelu_and_slope(u);
            // erf's 1.5e-7 bound, scaled by u/2, plus f32 rounding.
            let tol = 2e-7 * (1.0 + u.abs() as f64);
            assert!((g as f64 - naive::gelu(u as f64)).abs() < tol, "gelu({u})");
            let h = 1e-4;
            let fd = (naive::gelu(u as f64 + h) - naive::gelu(u as f64 - h)) / (2.0 * h);
            assert!((s as f64 - fd).abs() < 1e-6, "gelu'({u}) = {s}, fd {fd}");
        }
    }

    /// Central differences of a scalar function of `x`, for checking backward passes.
    fn numeric_grad(x: &[f64], f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
        let h = 1e-5;
        (0..x.len())
            .map(|i| {
                let mut a = x.to_vec();
                let mut b = x.to_vec();
                a[i] += h;
                b[i] -= h;
                (f(&a) - f(&b)) / (2.0 * h)
            })
            .collect()
    }

    fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    #[test]
    fn layer_norm_forward_and_backward_match_naive() {
        // 70 rows: more than two work items, the last one partial.
        let (n, d) = (70, 12);
        let x = randn(n * d, 1);
        let gamma = randn(d, 2);
        let beta = randn(d, 3);
        let dy = randn(n * d, 4);
        let (y, stats) = layer_norm_forward(&x, d, &gamma, &beta, 1e-5);
        let want = naive::layer_norm(&f64s(&x), d, &f64s(&gamma), &f64s(&beta), 1e-5);
        naive::assert_close(&f64s(&y), &want, 1e-5, "layer norm");
        let (dx, dg, db) = layer_norm_backward(&x, d, &gamma, &stats, &dy);
        let loss_x = |xv: &[f64]| {
            dot(
                &naive::layer_norm(xv, d, &f64s(&gamma), &f64s(&beta), 1e-5),
                &f64s(&dy),
            )
        };
        naive::assert_close(&f64s(&dx), &numeric_grad(&f64s(&x), loss_x), 1e-4, "dx");
        let loss_g = |g: &[f64]| {
            dot(
                &naive::layer_norm(&f64s(&x), d, g, &f64s(&beta), 1e-5),
                &f64s(&dy),
            )
        };
        naive::assert_close(
            &f64s(&dg),
            &numeric_grad(&f64s(&gamma), loss_g),
            1e-3,
            "dgamma",
        );
        let loss_b = |b: &[f64]| {
            dot(
                &naive::layer_norm(&f64s(&x), d, &f64s(&gamma), b, 1e-5),
                &f64s(&dy),
            )
        };
        naive::assert_close(
            &f64s(&db),
            &numeric_grad(&f64s(&beta), loss_b),
            1e-3,
            "dbeta",
        );
    }

    #[test]
    fn mish_and_slope_match_naive_and_finite_difference() {
        for i in -3000..=3000 {
            let x = i as f32 * 0.01;
            let (m, s) = mish_and_slope(x);
            let tol = 3e-7 * (1.0 + x.abs() as f64);
            assert!(
                (m as f64 - naive::mish(x as f64)).abs() < tol,
                "mish({x}) = {m}"
            );
            let h = 1e-4;
            let fd = (naive::mish(x as f64 + h) - naive::mish(x as f64 - h)) / (2.0 * h);
            assert!((s as f64 - fd).abs() < 2e-6, "mish'({x}) = {s}, fd {fd}");
        }
        assert_eq!(mish_and_slope(100.0), (100.0, 1.0));
        assert!(mish_and_slope(-200.0).0.abs() < 1e-30);
        let x = randn(40_000, 20);
        let dy = randn(40_000, 21);
        let want: Vec<f64> = x.iter().map(|&v| naive::mish(v as f64)).collect();
        naive::assert_close(&f64s(&mish_forward(&x)), &want, 1e-5, "mish");
        let g = mish_backward(&x, &dy);
        assert_eq!(g[123], dy[123] * mish_and_slope(x[123]).1);
    }

    #[test]
    fn group_norm_forward_and_backward_match_naive() {
        let (b, c, s, groups) = (3, 6, 5, 2);
        let x = randn(b * c * s, 22);
        let gamma = randn(c, 23);
        let beta = randn(c, 24);
        let dy = randn(b * c * s, 25);
        let naive_gn =
            |xv: &[f64], g: &[f64], bt: &[f64]| naive::group_norm(xv, b, c, s, groups, g, bt, 1e-5);
        let (y, stats) = group_norm_forward(&x, (c, s), groups, &gamma, &beta, 1e-5);
        naive::assert_close(
            &f64s(&y),
            &naive_gn(&f64s(&x), &f64s(&gamma), &f64s(&beta)),
            1e-5,
            "gn",
        );
        let (dx, dg, db) = group_norm_backward(&x, (c, s), groups, &gamma, &stats, &dy);
        let (xs, gs, bs, ys) = (f64s(&x), f64s(&gamma), f64s(&beta), f64s(&dy));
        let want = numeric_grad(&xs, |v| dot(&naive_gn(v, &gs, &bs), &ys));
        naive::assert_close(&f64s(&dx), &want, 1e-4, "dx");
        let want = numeric_grad(&gs, |v| dot(&naive_gn(&xs, v, &bs), &ys));
        naive::assert_close(&f64s(&dg), &want, 1e-3, "dgamma");
        let want = numeric_grad(&bs, |v| dot(&naive_gn(&xs, &gs, v), &ys));
        naive::assert_close(&f64s(&db), &want, 1e-3, "dbeta");
    }

    #[test]
    fn linear_epilogues_and_backward_match_naive() {
        // 70 rows: more than two work items, the last one partial.
        let (n, d, f) = (70, 6, 9);
        let x = randn(n * d, 5);
        let w = randn(d * f, 6);
        let bias = randn(f, 7);
        let r = randn(n * f, 8);
        let dy = randn(n * f, 9);
        let pre = naive::linear(&f64s(&x), n, d, &f64s(&w), Some(&f64s(&bias)), f);
        let (y, none) = linear_forward(&x, &w, &bias, Epilogue::Bias, None);
        naive::assert_close(&f64s(&y), &pre, 1e-5, "linear");
        assert!(none.is_empty());
        let (y, _) = linear_forward(&x, &w, &bias, Epilogue::Residual, Some(&r));
        let want: Vec<f64> = pre.iter().zip(&r).map(|(a, &b)| a + b as f64).collect();
        naive::assert_close(&f64s(&y), &want, 1e-5, "linear + residual");
        let (y, kept) = linear_forward(&x, &w, &bias, Epilogue::Gelu, None);
        naive::assert_close(&f64s(&kept), &pre, 1e-5, "pre-activation");
        let want: Vec<f64> = pre.iter().map(|&v| naive::gelu(v)).collect();
        naive::assert_close(&f64s(&y), &want, 1e-5, "linear + gelu");

        let loss = |xv: &[f64], wv: &[f64], bv: &[f64]| {
            let h = naive::linear(xv, n, d, wv, Some(bv), f);
            let act: Vec<f64> = h.into_iter().map(naive::gelu).collect();
            dot(&act, &f64s(&dy))
        };
        let g = gelu_backward(&kept, &dy);
        let (dx, dw, db) = linear_backward(&x, &w, &g, f, (true, true, true));
        let (xs, ws, bs) = (f64s(&x), f64s(&w), f64s(&bias));
        let want_dx = numeric_grad(&xs, |v| loss(v, &ws, &bs));
        naive::assert_close(&f64s(&dx.unwrap()), &want_dx, 1e-3, "dx");
        let want_dw = numeric_grad(&ws, |v| loss(&xs, v, &bs));
        naive::assert_close(&f64s(&dw.unwrap()), &want_dw, 1e-3, "dW");
        let want_db = numeric_grad(&bs, |v| loss(&xs, &ws, v));
        naive::assert_close(&f64s(&db.unwrap()), &want_db, 1e-3, "db");
        assert_eq!(
            linear_backward(&x, &w, &g, f, (false, false, true)).0,
            None,
            "only what is asked for"
        );
    }

    /// Naive attention on the packed projection (no output projection): split q, k, v from
    /// `qkv [b, l, 3d]`, per-head softmax attention, heads concatenated → `[b, l, d]`.
    fn naive_packed(qkv: &[f64], s: AttentionShape) -> Vec<f64> {
        let (l, d, hd) = (s.len, s.d_model, s.head_dim());
        let mut out = vec![0.0; s.batch * l * d];
        for b in 0..s.batch {
            for h in 0..s.heads {
                let head = |part: usize, p: usize| -> Vec<f64> {
                    let at = (b * l + p) * 3 * d + part * d + h * hd;
                    let mut v = qkv[at..at + hd].to_vec();
                    if let (Some(theta), true) = (s.rope_theta, part < 2) {
                        naive::rope(&mut v, p, theta);
                    }
                    v
                };
                for i in 0..l {
                    let q = head(0, i);
                    let keys = if s.causal { i + 1 } else { l };
                    let scores: Vec<f64> = (0..keys)
                        .map(|j| dot(&q, &head(1, j)) / (hd as f64).sqrt())
                        .collect();
                    let m = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    let e: Vec<f64> = scores.iter().map(|v| (v - m).exp()).collect();
                    let z: f64 = e.iter().sum();
                    for (j, w) in e.iter().enumerate() {
                        let v = head(2, j);
                        for c in 0..hd {
                            out[(b * l + i) * d + h * hd + c] += w / z * v[c];
                        }
                    }
                }
            }
        }
        out
    }

    fn check_attention(causal: bool, rope: bool) {
        let s = AttentionShape {
            batch: 2,
            len: 7,
            d_model: 8,
            heads: 2,
            causal,
            rope_theta: rope.then_some(10_000.0),
        };
        let qkv = randn(s.batch * s.len * 3 * s.d_model, 8);
        let dout = randn(s.batch * s.len * s.d_model, 9);
        let (out, probs) = attention_forward(&qkv, s, true);
        naive::assert_close(
            &f64s(&out),
            &naive_packed(&f64s(&qkv), s),
            1e-5,
            "attention",
        );
        let (out2, none) = attention_forward(&qkv, s, false);
        assert_eq!(out, out2, "keeping the probabilities changes nothing");
        assert!(none.is_empty());
        let dqkv = attention_backward(&qkv, &probs, &dout, s);
        let want = numeric_grad(&f64s(&qkv), |v| dot(&naive_packed(v, s), &f64s(&dout)));
        naive::assert_close(&f64s(&dqkv), &want, 1e-4, "dqkv");
    }

    #[test]
    fn attention_matches_naive() {
        check_attention(false, false);
    }

    #[test]
    fn causal_attention_matches_naive() {
        check_attention(true, false);
    }

    #[test]
    fn rope_attention_matches_naive() {
        check_attention(false, true);
        check_attention(true, true);
    }

    #[test]
    fn reductions_do_not_depend_on_the_thread_count() {
        let (n, d) = (300, 16);
        let x = randn(n * d, 10);
        let g = randn(d, 11);
        let dy = randn(n * d, 12);
        let (_, st) = layer_norm_forward(&x, d, &g, &g, 1e-5);
        let a = with_threads(1, || layer_norm_backward(&x, d, &g, &st, &dy));
        let b = with_threads(3, || layer_norm_backward(&x, d, &g, &st, &dy));
        assert_eq!(a, b);
        let a = with_threads(1, || {
            linear_backward(&x, &dy[..d * d], &dy, d, (true, true, true))
        });
        let b = with_threads(3, || {
            linear_backward(&x, &dy[..d * d], &dy, d, (true, true, true))
        });
        assert_eq!(a, b);
    }
}
