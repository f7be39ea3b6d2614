//! Plain-loop reference computations over `Vec<f64>` for the block tests (test-only).
//!
//! Every function here is written for clarity, not speed, directly from the textbook
//! definition, and shares no code with the burn implementations it checks.

#![allow(clippy::needless_range_loop)]

use burn::module::Param;
use burn::tensor::Tensor;

/// Tensor values as `f64`, row-major.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 data")
        .into_iter()
        .map(f64::from)
        .collect()
}

/// A parameter's values as `f64`.
pub fn pvalues<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f64> {
    values(p.val())
}

/// Maximum absolute difference; panics with context when above `tol`.
pub fn assert_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = 0.0f64;
    for (g, w) in got.iter().zip(want) {
        worst = worst.max((g - w).abs());
    }
    assert!(worst <= tol, "{what}: max |diff| {worst} > {tol}");
}

/// `x [n, din] · w [din, dout] + b`.
pub fn linear(
    x: &[f64],
    n: usize,
    din: usize,
    w: &[f64],
    b: Option<&[f64]>,
    dout: usize,
) -> Vec<f64> {
    let mut y = vec![0.0; n * dout];
    for i in 0..n {
        for o in 0..dout {
            let mut s = b.map_or(0.0, |b| b[o]);
            for k in 0..din {
                s += x[i * din + k] * w[k * dout + o];
            }
            y[i * dout + o] = s;
        }
    }
    y
}

/// Layer norm over the last `d` features (biased variance), then `γ·x̂ + β`.
pub fn layer_norm(x: &[f64], d: usize, gamma: &[f64], beta: &[f64], eps: f64) -> Vec<f64> {
    let mut y = vec![0.0; x.len()];
    for r in 0..x.len() / d {
        let row = &x[r * d..(r + 1) * d];
        let m = row.iter().sum::<f64>() / d as f64;
        let v = row.iter().map(|a| (a - m) * (a - m)).sum::<f64>() / d as f64;
        for j in 0..d {
            y[r * d + j] = (row[j] - m) / (v + eps).sqrt() * gamma[j] + beta[j];
        }
    }
    y
}

/// Complementary error function (Numerical Recipes' Chebyshev fit, |ε| < 1.2e-7).
pub fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let p = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * p.exp();
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
}

/// Exact (erf) GELU.
pub fn gelu(x: f64) -> f64 {
    0.5 * x * (1.0 + erf(x / std::f64::consts::SQRT_2))
}

/// Mish: `x · tanh(ln(1 + eˣ))`.
pub fn mish(x: f64) -> f64 {
    x * (x.exp().ln_1p()).tanh()
}

/// Rotate-half RoPE applied in place to one head vector at position `pos`.
pub fn rope(v: &mut [f64], pos: usize, theta: f64) {
    let hd = v.len();
    let half = hd / 2;
    for i in 0..half {
        let freq = theta.powf(-(2.0 * i as f64) / hd as f64);
        let (s, c) = (pos as f64 * freq).sin_cos();
        let (a, b) = (v[i], v[i + half]);
        v[i] = a * c - b * s;
        v[i + half] = b * c + a * s;
    }
}

/// Multi-head self-attention over `x [b, l, d]` with a fused `[d, 3d]` QKV projection laid out
/// `(q | k | v)`, each split into `h` heads of `d/h`; optional causal mask and RoPE on q, k.
#[allow(clippy::too_many_arguments)]
pub fn mha(
    x: &[f64],
    b: usize,
    l: usize,
    d: usize,
    h: usize,
    wqkv: &[f64],
    bqkv: &[f64],
    wo: &[f64],
    bo: &[f64],
    causal: bool,
    rope_theta: Option<f64>,
) -> Vec<f64> {
    let hd = d / h;
    let qkv = linear(x, b * l, d, wqkv, Some(bqkv), 3 * d);
    let mut ctx = vec![0.0; b * l * d];
    for bi in 0..b {
        for hi in 0..h {
            let get = |which: usize, t: usize| -> Vec<f64> {
                let base = (bi * l + t) * 3 * d + which * d + hi * hd;
                qkv[base..base + hd].to_vec()
            };
            let mut qs: Vec<Vec<f64>> = (0..l).map(|t| get(0, t)).collect();
            let mut ks: Vec<Vec<f64>> = (0..l).map(|t| get(1, t)).collect();
            let vs: Vec<Vec<f64>> = (0..l).map(|t| get(2, t)).collect();
            if let Some(theta) = rope_theta {
                for t in 0..l {
                    rope(&mut qs[t], t, theta);
                    rope(&mut ks[t], t, theta);
                }
            }
            for i in 0..l {
                let n = if causal { i + 1 } else { l };
                let scores: Vec<f64> = (0..n)
                    .map(|j| {
                        qs[i].iter().zip(&ks[j]).map(|(a, c)| a * c).sum::<f64>()
                            / (hd as f64).sqrt()
                    })
                    .collect();
                let m = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = scores.iter().map(|s| (s - m).exp()).collect();
                let z: f64 = e.iter().sum();
                for j in 0..n {
                    for k in 0..hd {
                        ctx[(bi * l + i) * d + hi * hd + k] += e[j] / z * vs[j][k];
                    }
                }
            }
        }
    }
    linear(&ctx, b * l, d, wo, Some(bo), d)
}

/// 1-D convolution, `x [b, ci, l]`, `w [co, ci, k]`, zero padding `pad` both sides, stride 1.
#[allow(clippy::too_many_arguments)]
pub fn conv1d(
    x: &[f64],
    b: usize,
    ci: usize,
    l: usize,
    w: &[f64],
    bias: &[f64],
    co: usize,
    k: usize,
    pad: usize,
) -> Vec<f64> {
    let lo = l + 2 * pad - k + 1;
    let mut y = vec![0.0; b * co * lo];
    for bi in 0..b {
        for o in 0..co {
            for t in 0..lo {
                let mut s = bias[o];
                for c in 0..ci {
                    for j in 0..k {
                        let src = t as isize + j as isize - pad as isize;
                        if src >= 0 && (src as usize) < l {
                            s += w[(o * ci + c) * k + j] * x[(bi * ci + c) * l + src as usize];
                        }
                    }
                }
                y[(bi * co + o) * lo + t] = s;
            }
        }
    }
    y
}

/// Group norm over `x [b, c, l]` with `g` groups, affine.
#[allow(clippy::too_many_arguments)]
pub fn group_norm(
    x: &[f64],
    b: usize,
    c: usize,
    l: usize,
    g: usize,
    gamma: &[f64],
    beta: &[f64],
    eps: f64,
) -> Vec<f64> {
    let cg = c / g;
    let mut y = vec![0.0; x.len()];
    for bi in 0..b {
        for gi in 0..g {
            let idx: Vec<usize> = (gi * cg..(gi + 1) * cg)
                .flat_map(|ch| (0..l).map(move |t| (bi * c + ch) * l + t))
                .collect();
            let m = idx.iter().map(|&i| x[i]).sum::<f64>() / idx.len() as f64;
            let v = idx.iter().map(|&i| (x[i] - m) * (x[i] - m)).sum::<f64>() / idx.len() as f64;
            for &i in &idx {
                let ch = (i / l) % c;
                y[i] = (x[i] - m) / (v + eps).sqrt() * gamma[ch] + beta[ch];
            }
        }
    }
    y
}

/// 2-D convolution, `x [b, ci, h, w]`, `wt [co, ci, kh, kw]`, stride `s`, zero padding `p`.
#[allow(clippy::too_many_arguments)]
pub fn conv2d(
    x: &[f64],
    (b, ci, h, w): (usize, usize, usize, usize),
    wt: &[f64],
    bias: &[f64],
    (co, k): (usize, usize),
    s: usize,
    p: usize,
) -> (Vec<f64>, usize, usize) {
    let ho = (h + 2 * p - k) / s + 1;
    let wo = (w + 2 * p - k) / s + 1;
    let mut y = vec![0.0; b * co * ho * wo];
    for bi in 0..b {
        for o in 0..co {
            for yi in 0..ho {
                for xi in 0..wo {
                    let mut acc = bias[o];
                    for c in 0..ci {
                        for ky in 0..k {
                            for kx in 0..k {
                                let sy = (yi * s + ky) as isize - p as isize;
                                let sx = (xi * s + kx) as isize - p as isize;
                                if sy >= 0 && sx >= 0 && (sy as usize) < h && (sx as usize) < w {
                                    acc += wt[((o * ci + c) * k + ky) * k + kx]
                                        * x[((bi * ci + c) * h + sy as usize) * w + sx as usize];
                                }
                            }
                        }
                    }
                    y[((bi * co + o) * ho + yi) * wo + xi] = acc;
                }
            }
        }
    }
    (y, ho, wo)
}
