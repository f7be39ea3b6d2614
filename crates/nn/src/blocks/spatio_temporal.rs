//! The Genie-style spatio-temporal transformer block (Bruce et al. 2024, "Genie: Generative
//! Interactive Environments"; the ST-ViViT factorisation), as the ReSET flow generator uses it.
//!
//! Input `[B, T, S, D]`: T time steps of S spatial tokens. Three pre-LN residual sub-layers:
//!
//! 1. spatial attention: the S tokens of one time step attend to each other (no mask);
//! 2. temporal attention: each spatial token attends over its own T steps, causally, with RoPE
//!    over the time index;
//! 3. a 4× GELU MLP per token.

use crate::fused::{layer_norm, linear_gelu, linear_residual};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::Tensor;

use super::attention::{AttentionConfig, MultiHeadAttention};
use crate::Init;

/// Configuration of [`SpatioTemporalBlock`].
#[derive(Config, Debug, PartialEq)]
pub struct SpatioTemporalConfig {
    /// Token width.
    pub d_model: usize,
    /// Heads in both attentions.
    pub n_heads: usize,
    /// MLP expansion factor.
    #[config(default = 4)]
    pub mlp_ratio: usize,
}

impl SpatioTemporalConfig {
    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> SpatioTemporalBlock {
        let d = self.d_model;
        SpatioTemporalBlock {
            ln_s: init.layer_norm(d),
            spatial: AttentionConfig::new(d, self.n_heads).init(init),
            ln_t: init.layer_norm(d),
            temporal: AttentionConfig::new(d, self.n_heads)
                .with_causal(true)
                .with_rope(true)
                .init(init),
            ln_m: init.layer_norm(d),
            mlp1: init.linear(d, self.mlp_ratio * d, true),
            mlp2: init.linear(self.mlp_ratio * d, d, true),
        }
    }
}

/// Spatial attention, causal temporal attention (RoPE), MLP (see the module docs).
#[derive(Module, Debug)]
pub struct SpatioTemporalBlock {
    /// Norm before spatial attention.
    pub ln_s: LayerNorm,
    /// Attention within a time step.
    pub spatial: MultiHeadAttention,
    /// Norm before temporal attention.
    pub ln_t: LayerNorm,
    /// Causal attention over time per spatial token, RoPE on time.
    pub temporal: MultiHeadAttention,
    /// Norm before the MLP.
    pub ln_m: LayerNorm,
    /// MLP in (`d → ratio·d`).
    pub mlp1: Linear,
    /// MLP out.
    pub mlp2: Linear,
}

impl SpatioTemporalBlock {
    /// Shapes: `x [B, T, S, D]` → `[B, T, S, D]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, t, s, d] = x.dims();
        // Spatial: [B·T, S, D].
        let xs = x.reshape([b * t, s, d]);
        let xs = self
            .spatial
            .forward_residual(layer_norm(xs.clone(), &self.ln_s), xs);
        // Temporal: [B, T, S, D] → [B, S, T, D] → [B·S, T, D].
        let xt = xs
            .reshape([b, t, s, d])
            .swap_dims(1, 2)
            .reshape([b * s, t, d]);
        let xt = self
            .temporal
            .forward_residual(layer_norm(xt.clone(), &self.ln_t), xt);
        let x = xt.reshape([b, s, t, d]).swap_dims(1, 2);
        let h = linear_gelu(layer_norm(x.clone(), &self.ln_m), &self.mlp1);
        linear_residual(h, &self.mlp2, x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn spatio_temporal_matches_naive() {
        let dev = Device::flex();
        let (b, t, s, d, h) = (2, 3, 4, 8, 2);
        let m = SpatioTemporalConfig::new(d, h).init(&mut Init::new(&dev, 21));
        let mut r = crate::NnRng::new(22);
        let xv: Vec<f32> = (0..b * t * s * d).map(|_| r.normal() as f32).collect();
        let got = naive::values(m.forward(Tensor::from_data(
            TensorData::new(xv.clone(), [b, t, s, d]),
            &dev,
        )));

        fn p<const N: usize>(x: &burn::module::Param<Tensor<N>>) -> Vec<f64> {
            naive::pvalues(x)
        }
        let ln = |n: &LayerNorm, v: &[f64]| {
            naive::layer_norm(v, d, &p(&n.gamma), &p(n.beta.as_ref().unwrap()), 1e-5)
        };
        let attn = |a: &MultiHeadAttention, v: &[f64], nb: usize, l: usize| {
            naive::mha(
                v,
                nb,
                l,
                d,
                h,
                &p(&a.qkv.weight),
                &p(a.qkv.bias.as_ref().unwrap()),
                &p(&a.out.weight),
                &p(a.out.bias.as_ref().unwrap()),
                a.causal,
                a.rope.then_some(10_000.0),
            )
        };
        let idx = |bi: usize, ti: usize, si: usize| ((bi * t + ti) * s + si) * d;
        let mut x: Vec<f64> = xv.iter().map(|&a| a as f64).collect();
        // Spatial: rows already grouped as (b, t) blocks of s tokens.
        let a = attn(&m.spatial, &ln(&m.ln_s, &x), b * t, s);
        x.iter_mut().zip(&a).for_each(|(u, v)| *u += v);
        // Temporal: gather each (b, s) sequence over t explicitly.
        for bi in 0..b {
            for si in 0..s {
                let seq: Vec<f64> = (0..t)
                    .flat_map(|ti| x[idx(bi, ti, si)..idx(bi, ti, si) + d].to_vec())
                    .collect();
                let a = attn(&m.temporal, &ln(&m.ln_t, &seq), 1, t);
                for ti in 0..t {
                    for k in 0..d {
                        x[idx(bi, ti, si) + k] = seq[ti * d + k] + a[ti * d + k];
                    }
                }
            }
        }
        let n = b * t * s;
        let hid = naive::linear(
            &ln(&m.ln_m, &x),
            n,
            d,
            &p(&m.mlp1.weight),
            Some(&p(m.mlp1.bias.as_ref().unwrap())),
            4 * d,
        );
        let hid: Vec<f64> = hid.into_iter().map(naive::gelu).collect();
        let y = naive::linear(
            &hid,
            n,
            4 * d,
            &p(&m.mlp2.weight),
            Some(&p(m.mlp2.bias.as_ref().unwrap())),
            d,
        );
        let want: Vec<f64> = x.iter().zip(&y).map(|(u, v)| u + v).collect();
        naive::assert_close(&got, &want, 1e-4, "spatio-temporal");
    }
}
