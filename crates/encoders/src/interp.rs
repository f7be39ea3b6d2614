//! Bicubic resampling on the host with PyTorch's exact conventions, for DINOv2's position
//! embeddings (Hugging Face interpolates them with `F.interpolate(size=…, mode="bicubic",
//! align_corners=False)`, and with `antialias=True` in the with-registers model).
//!
//! - plain (`antialias = false`): source coordinate `(o + 0.5)·in/out − 0.5`, not clamped;
//!   the four taps clamp to the border; Keys kernel with `a = −0.75`.
//! - antialiased: PyTorch's separable AA kernel (PIL's): for scale `s = in/out`, the support
//!   is `2·max(s, 1)`, taps `filter((j + x_min − centre + 0.5) / max(s, 1))` with `a = −0.5`,
//!   normalised to sum 1; no border clamping (taps outside the input are left out).

/// Keys' cubic convolution kernel.
fn cubic(x: f64, a: f64) -> f64 {
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
    } else {
        0.0
    }
}

/// For one axis, the (input index, weight) taps of every output coordinate.
fn axis_taps(input: usize, output: usize, antialias: bool) -> Vec<Vec<(usize, f64)>> {
    let scale = input as f64 / output as f64;
    (0..output)
        .map(|o| {
            if antialias {
                let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
                let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
                let center = scale * (o as f64 + 0.5);
                // `as i64` truncates toward zero, like PyTorch's static_cast<int64_t>.
                let xmin = ((center - support + 0.5) as i64).max(0) as usize;
                let xmax = ((center + support + 0.5) as i64).min(input as i64).max(0) as usize;
                let mut taps: Vec<(usize, f64)> = (xmin..xmax)
                    .map(|j| (j, cubic((j as f64 - center + 0.5) * invscale, -0.5)))
                    .collect();
                let total: f64 = taps.iter().map(|t| t.1).sum();
                if total != 0.0 {
                    taps.iter_mut().for_each(|t| t.1 /= total);
                }
                taps
            } else {
                let real = scale * (o as f64 + 0.5) - 0.5;
                let base = real.floor();
                let t = real - base;
                let a = -0.75;
                let w = [
                    cubic(t + 1.0, a),
                    cubic(t, a),
                    cubic(1.0 - t, a),
                    cubic(2.0 - t, a),
                ];
                w.iter()
                    .enumerate()
                    .map(|(k, &wk)| {
                        let idx = (base as i64 - 1 + k as i64).clamp(0, input as i64 - 1);
                        (idx as usize, wk)
                    })
                    .collect()
            }
        })
        .collect()
}

/// Resize `channels` planes of `height`×`width` (`data` is `[C, H, W]` row-major) to
/// `out_h`×`out_w`. Returns `[C, out_h, out_w]`.
pub(crate) fn bicubic_chw(
    data: &[f32],
    channels: usize,
    [height, width]: [usize; 2],
    [out_h, out_w]: [usize; 2],
    antialias: bool,
) -> Vec<f32> {
    debug_assert_eq!(data.len(), channels * height * width);
    let ty = axis_taps(height, out_h, antialias);
    let tx = axis_taps(width, out_w, antialias);
    let mut out = vec![0f32; channels * out_h * out_w];
    // Separable: rows (width) first, then columns, accumulating in f64.
    let mut tmp = vec![0f64; height * out_w];
    for c in 0..channels {
        let plane = &data[c * height * width..(c + 1) * height * width];
        for y in 0..height {
            for (ox, taps) in tx.iter().enumerate() {
                tmp[y * out_w + ox] = taps
                    .iter()
                    .map(|&(i, w)| plane[y * width + i] as f64 * w)
                    .sum();
            }
        }
        for (oy, taps) in ty.iter().enumerate() {
            for ox in 0..out_w {
                let v: f64 = taps.iter().map(|&(i, w)| tmp[i * out_w + ox] * w).sum();
                out[c * out_h * out_w + oy * out_w + ox] = v as f32;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_size_is_identity_both_ways() {
        let data: Vec<f32> = (0..20).map(|i| (i * i % 7) as f32).collect();
        for aa in [false, true] {
            assert_eq!(bicubic_chw(&data, 1, [4, 5], [4, 5], aa), data);
        }
    }

    #[test]
    fn matches_pytorch_hand_values() {
        // torch.nn.functional.interpolate(torch.tensor([[[[0., 1., 2., 3.]]]]), size=(1, 2),
        // mode="bicubic", align_corners=False) → [0.40625, 2.59375];
        // with antialias=True → [0.58677685, 2.41322303] (torch 2.10).
        let x = [0.0f32, 1.0, 2.0, 3.0];
        let plain = bicubic_chw(&x, 1, [1, 4], [1, 2], false);
        assert!(
            (plain[0] - 0.40625).abs() < 1e-6 && (plain[1] - 2.59375).abs() < 1e-6,
            "{plain:?}"
        );
        let aa = bicubic_chw(&x, 1, [1, 4], [1, 2], true);
        assert!(
            (aa[0] - 0.586_776_85).abs() < 1e-6 && (aa[1] - 2.413_223).abs() < 1e-6,
            "{aa:?}"
        );
        // Upsampling [0, 1] to 4: plain → [-0.10546875, 0.2265625, 0.7734375, 1.10546875],
        // antialias → [-0.08823530, 0.20714286, 0.79285717, 1.08823526].
        let up = bicubic_chw(&[0.0, 1.0], 1, [1, 2], [1, 4], false);
        let want = [-0.105_468_75, 0.226_562_5, 0.773_437_5, 1.105_468_8];
        assert!(
            up.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
            "{up:?}"
        );
        let up = bicubic_chw(&[0.0, 1.0], 1, [1, 2], [1, 4], true);
        let want = [-0.088_235_3, 0.207_142_86, 0.792_857_2, 1.088_235_3];
        assert!(
            up.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
            "{up:?}"
        );
    }
}
