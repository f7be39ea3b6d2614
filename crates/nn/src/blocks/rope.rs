//! Rotary position encoding (RoPE; Su et al. 2021, "RoFormer"), rotate-half convention.
//!
//! For a head vector `v` of even size `hd` at position `p`, the pairs `(v[i], v[i + hd/2])` are
//! rotated by the angle `p · θ^(-2i/hd)`. Applied to queries and keys, the dot product then
//! depends on the positions only through their difference. The tables are computed per call
//! (`L × hd/2` values), so a module carrying RoPE holds no extra state and any length works.

use burn::tensor::{Device, Tensor, TensorData};

/// The `cos` and `sin` tables, each `[len, hd/2]`.
pub fn rope_tables(
    len: usize,
    head_dim: usize,
    theta: f64,
    device: &Device,
) -> (Tensor<2>, Tensor<2>) {
    let half = head_dim / 2;
    let mut c = Vec::with_capacity(len * half);
    let mut s = Vec::with_capacity(len * half);
    for p in 0..len {
        for i in 0..half {
            let freq = theta.powf(-(2.0 * i as f64) / head_dim as f64);
            let (si, co) = (p as f64 * freq).sin_cos();
            c.push(co as f32);
            s.push(si as f32);
        }
    }
    (
        Tensor::from_data(TensorData::new(c, [len, half]), device),
        Tensor::from_data(TensorData::new(s, [len, half]), device),
    )
}

/// Apply RoPE along the sequence axis of `x`.
///
/// Shapes: `x [B, H, L, hd]` (any batch and head counts, `hd` even) → `[B, H, L, hd]`;
/// position `p` is the index along `L`.
pub fn apply_rope(x: Tensor<4>, theta: f64) -> Tensor<4> {
    let [_, _, l, hd] = x.dims();
    let half = hd / 2;
    let (cos, sin) = rope_tables(l, hd, theta, &x.device());
    let cos = cos.reshape([1, 1, l, half]);
    let sin = sin.reshape([1, 1, l, half]);
    let x1 = x.clone().narrow(3, 0, half);
    let x2 = x.narrow(3, half, half);
    let r1 = x1.clone() * cos.clone() - x2.clone() * sin.clone();
    let r2 = x2 * cos + x1 * sin;
    Tensor::cat(vec![r1, r2], 3)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;

    #[test]
    fn rope_matches_naive_rotation() {
        let dev = Device::flex();
        let (b, h, l, hd) = (2, 3, 5, 8);
        let mut r = crate::NnRng::new(4);
        let v: Vec<f32> = (0..b * h * l * hd).map(|_| r.normal() as f32).collect();
        let x = Tensor::<4>::from_data(TensorData::new(v.clone(), [b, h, l, hd]), &dev);
        let got = naive::values(apply_rope(x, 10_000.0));
        let mut want: Vec<f64> = v.iter().map(|&a| a as f64).collect();
        for (row, chunk) in want.chunks_mut(hd).enumerate() {
            naive::rope(chunk, row % l, 10_000.0);
        }
        naive::assert_close(&got, &want, 1e-5, "rope");
    }
}
