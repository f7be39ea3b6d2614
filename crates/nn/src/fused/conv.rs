//! Plain-slice 2-D convolution (groups 1, dilation 1, any stride, zero padding per side) and
//! its backward pass, by im2col and `gemm`. A 1-D convolution is the case `H = 1`, `kh = 1`.
//!
//! Why not burn-flex's own: its forward is fine, but its backward computes the weight gradient
//! as a convolution whose "kernel" is the whole output gradient (the `N`/`C` axes swapped) and
//! the input gradient as a transposed convolution, and those two were a third of a Diffusion
//! Policy training step here. With the patch matrix of each sample (`col [C·kh·kw, Ho·Wo]`)
//! every part is one small matrix product:
//!
//! - forward `y_b = W·col_b + b`, with `W [O, C·kh·kw]` (the weight as stored);
//! - `dW = Σ_b dy_b·col_bᵀ`, `db = Σ_b Σ_p dy_b`;
//! - `dcol_b = Wᵀ·dy_b`, scattered back onto `dx_b` (col2im).
//!
//! Samples are processed in fixed chunks of [`SAMPLES_PER_TASK`] over rayon; the weight and
//! bias gradients are one partial per chunk, summed in chunk order, so the result does not
//! depend on the thread count. The patch matrices are rebuilt in the backward pass rather than
//! kept (cheap next to the products, and it keeps the graph's memory at the input's size).

use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::kernels::{gemm_parallelism, matmul, parallel, sum_partials};

/// Samples per parallel work item (fixed, so the order of the gradient sums is too).
const SAMPLES_PER_TASK: usize = 4;

/// The geometry of one convolution call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    /// Batch `B`.
    pub batch: usize,
    /// Input channels `C`.
    pub in_channels: usize,
    /// Output channels `O`.
    pub out_channels: usize,
    /// Input `[H, W]`.
    pub input: [usize; 2],
    /// Kernel `[kh, kw]`.
    pub kernel: [usize; 2],
    /// Stride `[sh, sw]` (each ≥ 1).
    pub stride: [usize; 2],
    /// Zero padding `[top, left, bottom, right]`.
    pub padding: [usize; 4],
}

impl ConvShape {
    /// The convolution of `x [B, C, H, W]` by `w [O, C, kh, kw]` (the input channels are `x`'s;
    /// callers check that `w` agrees).
    pub fn new(x: [usize; 4], w: [usize; 4], stride: [usize; 2], padding: [usize; 4]) -> Self {
        Self {
            batch: x[0],
            in_channels: x[1],
            out_channels: w[0],
            input: [x[2], x[3]],
            kernel: [w[2], w[3]],
            stride,
            padding,
        }
    }

    /// Output `[Ho, Wo]`, or `None` when the kernel does not fit the padded input or a stride
    /// is zero.
    pub fn output(&self) -> Option<[usize; 2]> {
        let [h, w] = self.input;
        let [kh, kw] = self.kernel;
        let [sh, sw] = self.stride;
        let [pt, pl, pb, pr] = self.padding;
        let (ph, pw) = (h + pt + pb, w + pl + pr);
        if sh == 0 || sw == 0 || kh == 0 || kw == 0 || kh > ph || kw > pw {
            return None;
        }
        Some([(ph - kh) / sh + 1, (pw - kw) / sw + 1])
    }

    fn out_hw(&self) -> [usize; 2] {
        self.output()
            .expect("convolution shape checked by the caller (ConvShape::output)")
    }

    /// Rows of the patch matrix: `C·kh·kw`.
    pub fn patch(&self) -> usize {
        self.in_channels * self.kernel[0] * self.kernel[1]
    }

    /// Output positions per channel: `Ho·Wo`.
    pub fn positions(&self) -> usize {
        let [ho, wo] = self.out_hw();
        ho * wo
    }

    fn sample_in(&self) -> usize {
        self.in_channels * self.input[0] * self.input[1]
    }

    fn sample_out(&self) -> usize {
        self.out_channels * self.positions()
    }
}

/// The outputs `o` in `0..out` whose input index `o·stride + tap − pad` lies in `0..size`.
fn valid_range(tap: usize, pad: usize, stride: usize, size: usize, out: usize) -> (usize, usize) {
    let first = pad.saturating_sub(tap).div_ceil(stride).min(out);
    // o·stride < size + pad − tap.
    let end = (size + pad).saturating_sub(tap).div_ceil(stride).min(out);
    (first, end.max(first))
}

/// Walk the patch matrix of one sample: `f(input_row, col_segment, first, end, offset)` for
/// every (patch row, output row) pair. `col_segment` is the offset of that output row (`Wo`
/// values) in `col`; `input_row` is the offset of the input row it reads in `x [C, H, W]`, or
/// `None` when that row falls in the padding. The outputs `first..end` of the segment read
/// `x[input_row + o·sw + offset]` (`offset = tap − pad`), the others fall in the padding.
/// Shared by im2col and col2im so the two cannot disagree.
fn for_each_patch_row(s: &ConvShape, mut f: impl FnMut(Option<usize>, usize, usize, usize, isize)) {
    let [h, w] = s.input;
    let [kh, kw] = s.kernel;
    let [sh, sw] = s.stride;
    let [pt, pl, _, _] = s.padding;
    let [ho, wo] = s.out_hw();
    for c in 0..s.in_channels {
        for i in 0..kh {
            let (oh0, oh1) = valid_range(i, pt, sh, h, ho);
            for j in 0..kw {
                let r = (c * kh + i) * kw + j;
                let (ow0, ow1) = valid_range(j, pl, sw, w, wo);
                for oh in 0..ho {
                    let src = (oh0..oh1)
                        .contains(&oh)
                        .then(|| c * h * w + (oh * sh + i - pt) * w);
                    f(
                        src,
                        r * ho * wo + oh * wo,
                        ow0,
                        ow1,
                        j as isize - pl as isize,
                    );
                }
            }
        }
    }
}

/// The patch matrix `col [C·kh·kw, Ho·Wo]` of one sample `x [C, H, W]`, zeros where a tap falls
/// in the padding. Every element of `col` is written (so it may start uninitialised): the walk
/// visits every output row of every patch row and fills each one whole.
fn im2col(x: &[f32], s: &ConvShape, col: &mut [MaybeUninit<f32>]) {
    let sw = s.stride[1];
    let wo = s.out_hw()[1];
    let zero = |seg: &mut [MaybeUninit<f32>]| {
        for v in seg {
            v.write(0.0);
        }
    };
    for_each_patch_row(s, |src, dst, ow0, ow1, offset| {
        let row = &mut col[dst..dst + wo];
        let Some(src) = src else {
            zero(row);
            return;
        };
        zero(&mut row[..ow0]);
        zero(&mut row[ow1..]);
        let out = &mut row[ow0..ow1];
        let start = (src as isize + ow0 as isize * sw as isize + offset) as usize;
        match sw {
            1 => {
                let n = out.len();
                for (o, &v) in out.iter_mut().zip(&x[start..start + n]) {
                    o.write(v);
                }
            }
            // Pairs as fixed-size chunks: the compiler turns the strided read into shuffles.
            2 => {
                let n = out.len();
                let pairs = x[start..].chunks_exact(2).take(n);
                let got = pairs.len();
                for (o, pair) in out.iter_mut().zip(pairs) {
                    o.write(pair[0]);
                }
                // The last output may sit on the row's final element (no partner).
                if got < n {
                    out[n - 1].write(x[start + 2 * (n - 1)]);
                }
            }
            _ => {
                for (k, o) in out.iter_mut().enumerate() {
                    o.write(x[start + k * sw]);
                }
            }
        }
    });
}

/// `buf` as a slice to write through [`im2col`] (which writes only initialised values, so the
/// `f32` view stays valid).
fn as_uninit(buf: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: same layout; every write through the result stores an initialised f32.
    unsafe { &mut *(buf as *mut [f32] as *mut [MaybeUninit<f32>]) }
}

/// Add the patch-matrix gradient `dcol [C·kh·kw, Ho·Wo]` back onto `dx [C, H, W]` (col2im:
/// each input pixel collects every tap that read it).
fn col2im(dcol: &[f32], s: &ConvShape, dx: &mut [f32]) {
    let sw = s.stride[1];
    for_each_patch_row(s, |src, dst, ow0, ow1, offset| {
        let Some(src) = src else { return };
        let grad = &dcol[dst + ow0..dst + ow1];
        let start = (src as isize + ow0 as isize * sw as isize + offset) as usize;
        if sw == 1 {
            for (d, &g) in dx[start..start + grad.len()].iter_mut().zip(grad) {
                *d += g;
            }
        } else {
            for (k, &g) in grad.iter().enumerate() {
                dx[start + k * sw] += g;
            }
        }
    });
}

/// Forward: `y [B, O, Ho, Wo]` of `x [B, C, H, W]`, `w [O, C, kh, kw]`, `bias [O]`; with
/// `keep`, also every sample's patch matrix (`[B, C·kh·kw, Ho·Wo]`, for [`conv2d_backward`]),
/// else an empty vector.
pub fn conv2d_forward(
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    s: &ConvShape,
    keep: bool,
) -> (Vec<f32>, Vec<f32>) {
    let (k, p, o) = (s.patch(), s.positions(), s.out_channels);
    let (si, so) = (s.sample_in(), s.sample_out());
    // Neither buffer is zeroed first: the bias rows cover `y` whole and im2col every patch
    // matrix (the patch matrices are the largest buffers of a training step, and zeroing them
    // was ~4% of a Diffusion Policy step).
    let (ny, ncols) = (s.batch * so, if keep { s.batch * k * p } else { 0 });
    let mut y: Vec<f32> = Vec::with_capacity(ny);
    let mut cols: Vec<f32> = Vec::with_capacity(ncols);
    let par = parallel(s.batch * k * p);
    // One thread per product when the samples already run in parallel.
    let threads = if par {
        gemm::Parallelism::None
    } else {
        gemm_parallelism(o, p, k)
    };
    type Chunk<'a> = (
        (&'a mut [MaybeUninit<f32>], &'a [f32]),
        &'a mut [MaybeUninit<f32>],
    );
    let task = |((ys, xs), kept): Chunk| {
        let mut scratch = vec![0.0f32; if keep { 0 } else { k * p }];
        for (b, (yb, xb)) in ys.chunks_mut(so).zip(xs.chunks(si)).enumerate() {
            let col = if keep {
                &mut kept[b * k * p..(b + 1) * k * p]
            } else {
                as_uninit(&mut scratch)
            };
            im2col(xb, s, col);
            for (row, &b) in yb.chunks_mut(p).zip(bias) {
                for v in row {
                    v.write(b);
                }
            }
            // SAFETY: w is [O, K], col is [K, P], yb is [O, P], all row-major, distinct and
            // initialised (just written whole).
            unsafe {
                matmul(
                    (o, p, k),
                    yb.as_mut_ptr().cast::<f32>(),
                    (p, 1),
                    true,
                    w.as_ptr(),
                    (k, 1),
                    col.as_ptr().cast::<f32>(),
                    (p, 1),
                    1.0,
                    threads,
                );
            }
        }
    };
    let (yc, xc) = (SAMPLES_PER_TASK * so, SAMPLES_PER_TASK * si);
    // Without kept matrices each task still needs a (dummy, one-element) chunk to zip with.
    let mut dummy = vec![MaybeUninit::new(0.0f32); s.batch.div_ceil(SAMPLES_PER_TASK)];
    let (kept, kc): (&mut [MaybeUninit<f32>], usize) = if keep {
        (
            &mut cols.spare_capacity_mut()[..ncols],
            SAMPLES_PER_TASK * k * p,
        )
    } else {
        (&mut dummy, 1)
    };
    let yu = &mut y.spare_capacity_mut()[..ny];
    for_each_chunk!(par, [(mut yu, yc), (ref x, xc), (mut kept, kc)], task);
    // SAFETY: every sample's output rows were filled with the bias, then accumulated into, and
    // with `keep` every sample's patch matrix was written whole by im2col (see
    // `im2col_writes_every_element`).
    unsafe {
        y.set_len(ny);
        cols.set_len(ncols);
    }
    (y, cols)
}

/// `(dx, dW, db)` of [`conv2d_backward`], each `None` when not asked for.
pub type ConvGrads = (Option<Vec<f32>>, Option<Vec<f32>>, Option<Vec<f32>>);

/// Backward: from `dy [B, O, Ho, Wo]`, the gradients `dx [B, C, H, W]`, `dW [O, C, kh, kw]` and
/// `db [O]`, each only when asked for. `cols` are the forward pass's patch matrices when it
/// kept them (empty: rebuilt from `x`).
pub fn conv2d_backward(
    x: &[f32],
    w: &[f32],
    cols: &[f32],
    dy: &[f32],
    s: &ConvShape,
    (want_dx, want_dw, want_db): (bool, bool, bool),
) -> ConvGrads {
    let (k, p, o) = (s.patch(), s.positions(), s.out_channels);
    let (si, so) = (s.sample_in(), s.sample_out());
    let par = parallel(s.batch * k * p);
    let threads = |m, n, kk| {
        if par {
            gemm::Parallelism::None
        } else {
            gemm_parallelism(m, n, kk)
        }
    };
    let mut dx = want_dx.then(|| vec![0.0f32; s.batch * si]);
    // One task: the samples of one chunk; returns its (dW, db) partials.
    let task = |c: usize, dxs: Option<&mut [f32]>, xs: &[f32], dys: &[f32]| {
        let first = c * SAMPLES_PER_TASK;
        let rebuild = want_dw && cols.is_empty();
        let mut col = vec![0.0f32; if rebuild { k * p } else { 0 }];
        let mut dcol = vec![0.0f32; if want_dx { k * p } else { 0 }];
        let mut dw = vec![0.0f32; if want_dw { o * k } else { 0 }];
        let mut db = vec![0.0f32; if want_db { o } else { 0 }];
        let mut dxs = dxs;
        for (b, (xb, dyb)) in xs.chunks(si).zip(dys.chunks(so)).enumerate() {
            if want_dw {
                let col: &[f32] = if rebuild {
                    im2col(xb, s, as_uninit(&mut col));
                    &col
                } else {
                    let at = (first + b) * k * p;
                    &cols[at..at + k * p]
                };
                // SAFETY: dyb [O, P] · (col [K, P])ᵀ accumulated into dw [O, K].
                unsafe {
                    matmul(
                        (o, k, p),
                        dw.as_mut_ptr(),
                        (k, 1),
                        true,
                        dyb.as_ptr(),
                        (p, 1),
                        col.as_ptr(),
                        (1, p),
                        1.0,
                        threads(o, k, p),
                    );
                }
            }
            if want_db {
                for (d, row) in db.iter_mut().zip(dyb.chunks(p)) {
                    *d += row.iter().sum::<f32>();
                }
            }
            if let Some(dxs) = dxs.as_deref_mut() {
                // SAFETY: (w [O, K])ᵀ · dyb [O, P] into dcol [K, P].
                unsafe {
                    matmul(
                        (k, p, o),
                        dcol.as_mut_ptr(),
                        (p, 1),
                        false,
                        w.as_ptr(),
                        (1, k),
                        dyb.as_ptr(),
                        (p, 1),
                        1.0,
                        threads(k, p, o),
                    );
                }
                col2im(&dcol, s, &mut dxs[b * si..(b + 1) * si]);
            }
        }
        (dw, db)
    };
    let (xc, yc) = (SAMPLES_PER_TASK * si, SAMPLES_PER_TASK * so);
    type Chunk<'a> = (usize, ((&'a mut [f32], &'a [f32]), &'a [f32]));
    let partials: Vec<(Vec<f32>, Vec<f32>)> = match dx.as_deref_mut() {
        Some(dx) => map_chunks!(
            par,
            enumerate [(mut dx, xc), (ref x, xc), (ref dy, yc)],
            |(c, ((d, xs), dys)): Chunk| task(c, Some(d), xs, dys)
        ),
        None => map_chunks!(
            par,
            enumerate [(ref x, xc), (ref dy, yc)],
            |(c, (xs, dys)): (usize, (&[f32], &[f32]))| task(c, None, xs, dys)
        ),
    };
    let (dws, dbs): (Vec<Vec<f32>>, Vec<Vec<f32>>) = partials.into_iter().unzip();
    let dw = want_dw.then(|| sum_partials(dws, o * k));
    let db = want_db.then(|| sum_partials(dbs, o));
    (dx, dw, db)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fused::with_threads;

    fn rand(n: usize, seed: u64) -> Vec<f32> {
        let mut r = crate::NnRng::new(seed);
        (0..n).map(|_| r.normal() as f32).collect()
    }

    /// Direct definition in f64: `y[b,o,i,j] = bias[o] + Σ w[o,c,u,v]·x[b,c,i·sh+u−pt,j·sw+v−pl]`,
    /// and the three gradients of `L = Σ y·g` from the same sum.
    fn naive(
        x: &[f32],
        w: &[f32],
        bias: &[f32],
        g: &[f32],
        s: &ConvShape,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
        let [h, wd] = s.input;
        let [kh, kw] = s.kernel;
        let [sh, sw] = s.stride;
        let [pt, pl, _, _] = s.padding;
        let [ho, wo] = s.output().unwrap();
        let (c_in, c_out) = (s.in_channels, s.out_channels);
        let mut y = vec![0.0f64; s.batch * c_out * ho * wo];
        let mut dx = vec![0.0f64; x.len()];
        let mut dw = vec![0.0f64; w.len()];
        let mut db = vec![0.0f64; c_out];
        for b in 0..s.batch {
            for o in 0..c_out {
                for i in 0..ho {
                    for j in 0..wo {
                        let yi = ((b * c_out + o) * ho + i) * wo + j;
                        let gi = g[yi] as f64;
                        let mut acc = bias[o] as f64;
                        db[o] += gi;
                        for c in 0..c_in {
                            for u in 0..kh {
                                for v in 0..kw {
                                    let r = (i * sh + u) as isize - pt as isize;
                                    let q = (j * sw + v) as isize - pl as isize;
                                    if r < 0 || q < 0 || r as usize >= h || q as usize >= wd {
                                        continue;
                                    }
                                    let xi = ((b * c_in + c) * h + r as usize) * wd + q as usize;
                                    let wi = ((o * c_in + c) * kh + u) * kw + v;
                                    acc += w[wi] as f64 * x[xi] as f64;
                                    dx[xi] += w[wi] as f64 * gi;
                                    dw[wi] += x[xi] as f64 * gi;
                                }
                            }
                        }
                        y[yi] = acc;
                    }
                }
            }
        }
        (y, dx, dw, db)
    }

    fn close(got: &[f32], want: &[f64], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
            assert!(
                (a as f64 - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "{what}[{i}]: {a} vs {b}"
            );
        }
    }

    fn check(s: ConvShape) {
        let [kh, kw] = s.kernel;
        let x = rand(s.batch * s.sample_in(), 1);
        let w = rand(s.out_channels * s.in_channels * kh * kw, 2);
        let bias = rand(s.out_channels, 3);
        let g = rand(s.batch * s.sample_out(), 4);
        let (y, dx, dw, db) = naive(&x, &w, &bias, &g, &s);
        let (fy, cols) = conv2d_forward(&x, &w, &bias, &s, true);
        close(&fy, &y, "y");
        let (gx, gw, gb) = conv2d_backward(&x, &w, &[], &g, &s, (true, true, true));
        close(&gx.unwrap(), &dx, "dx");
        close(&gw.unwrap(), &dw, "dw");
        close(&gb.unwrap(), &db, "db");
        // Only the weight: the same numbers.
        let (nx, gw2, nb) = conv2d_backward(&x, &w, &[], &g, &s, (false, true, false));
        assert!(nx.is_none() && nb.is_none());
        close(&gw2.unwrap(), &dw, "dw alone");
        // From the kept patch matrices: the same numbers, bit for bit.
        let kept = conv2d_backward(&x, &w, &cols, &g, &s, (true, true, true));
        assert!(kept == conv2d_backward(&x, &w, &[], &g, &s, (true, true, true)));
        // Inference (nothing kept): the same output.
        let (y2, none) = conv2d_forward(&x, &w, &bias, &s, false);
        assert!(y2 == fy && none.is_empty());
    }

    #[test]
    fn conv2d_matches_the_definition() {
        // The DP image encoder's 3×3 stride-2 and stride-1 layers and its 1×1 head.
        for (stride, padding, kernel) in [
            ([2, 2], [1, 1, 1, 1], [3, 3]),
            ([1, 1], [1, 1, 1, 1], [3, 3]),
            ([1, 1], [0; 4], [1, 1]),
            ([2, 1], [0, 2, 1, 0], [2, 3]),
            ([3, 3], [0; 4], [3, 3]),
            ([2, 2], [0; 4], [1, 1]),
            ([2, 2], [0, 0, 1, 1], [3, 3]),
        ] {
            check(ConvShape {
                batch: 5,
                in_channels: 3,
                out_channels: 4,
                input: [7, 6],
                kernel,
                stride,
                padding,
            });
        }
    }

    #[test]
    fn conv1d_is_the_one_row_case() {
        // The UNet's kernel-5 "same" convolutions and the stride-2 downsampling.
        for (k, stride, pad) in [(5, 1, 2), (3, 2, 1), (1, 1, 0)] {
            check(ConvShape {
                batch: 9,
                in_channels: 6,
                out_channels: 5,
                input: [1, 8],
                kernel: [1, k],
                stride: [1, stride],
                padding: [0, pad, 0, pad],
            });
        }
    }

    #[test]
    fn im2col_writes_every_element() {
        // The forward pass hands im2col uninitialised memory: a buffer that starts as NaN must
        // come out equal to one that starts as zeros, in every padding layout.
        for (input, kernel, stride, padding) in [
            ([7, 9], [3, 3], [1, 1], [1, 1, 1, 1]),
            ([7, 9], [3, 3], [2, 2], [1, 2, 0, 1]),
            ([5, 5], [5, 5], [3, 1], [4, 4, 4, 4]),
            ([1, 11], [1, 5], [1, 1], [0, 2, 0, 2]),
            ([6, 6], [1, 1], [1, 1], [0, 0, 0, 0]),
        ] {
            let s = ConvShape::new(
                [1, 2, input[0], input[1]],
                [3, 2, kernel[0], kernel[1]],
                stride,
                padding,
            );
            let x = rand(s.sample_in(), 9);
            let n = s.patch() * s.positions();
            let (mut zeros, mut nans) = (vec![0.0f32; n], vec![f32::NAN; n]);
            im2col(&x, &s, as_uninit(&mut zeros));
            im2col(&x, &s, as_uninit(&mut nans));
            assert!(
                nans.iter().all(|v| v.is_finite()),
                "{s:?}: an element left unwritten"
            );
            assert_eq!(zeros, nans, "{s:?}");
        }
    }

    #[test]
    fn big_batches_run_in_parallel_and_agree_with_one_thread() {
        let s = ConvShape {
            batch: 16,
            in_channels: 12,
            out_channels: 16,
            input: [24, 24],
            kernel: [3, 3],
            stride: [2, 2],
            padding: [1, 1, 1, 1],
        };
        assert!(parallel(s.batch * s.patch() * s.positions()));
        let x = rand(s.batch * s.sample_in(), 5);
        let w = rand(16 * 12 * 9, 6);
        let bias = rand(16, 7);
        let g = rand(s.batch * s.sample_out(), 8);
        let run = || {
            let (y, cols) = conv2d_forward(&x, &w, &bias, &s, true);
            let (dx, dw, db) = conv2d_backward(&x, &w, &cols, &g, &s, (true, true, true));
            (y, dx, dw, db)
        };
        let one = with_threads(1, run);
        let three = with_threads(3, run);
        assert!(one == three, "results differ between 1 and 3 threads");
        let (y, dx, dw, db) = naive(&x, &w, &bias, &g, &s);
        close(&one.0, &y, "y");
        close(one.1.as_ref().unwrap(), &dx, "dx");
        close(one.2.as_ref().unwrap(), &dw, "dw");
        close(one.3.as_ref().unwrap(), &db, "db");
    }

    #[test]
    fn shapes_that_do_not_fit_have_no_output() {
        let s = ConvShape {
            batch: 1,
            in_channels: 1,
            out_channels: 1,
            input: [2, 2],
            kernel: [3, 3],
            stride: [1, 1],
            padding: [0; 4],
        };
        assert_eq!(s.output(), None);
        assert_eq!(
            ConvShape {
                stride: [0, 1],
                ..s
            }
            .output(),
            None
        );
        assert_eq!(
            ConvShape {
                padding: [1, 1, 0, 0],
                ..s
            }
            .output(),
            Some([1, 1])
        );
    }
}
