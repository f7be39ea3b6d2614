//! Multi-head self-attention with a fused QKV projection, optional causal mask and optional
//! rotary position encoding ([`super::rope`]).
//!
//! One `Linear(d, 3d)` parameter holds the query, key and value projections (`(q | k | v)`
//! along the output features, heads contiguous inside each); the forward pass applies its three
//! column blocks as three products, so gradients of the split land on the small weight rather
//! than on the activations. On the Flex CPU backend the whole attention (after the packed
//! projection) is one fused op with a hand-written backward ([`crate::fused::qkv_attention`]);
//! elsewhere it is burn's `attention` module op for inference and an explicit differentiable
//! graph ([`explicit_attention`]) for training.

use burn::config::Config;
use burn::module::Module;
use burn::nn::Linear;
use burn::tensor::activation::softmax;
use burn::tensor::module::{attention, linear};
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Bool, Tensor, TensorData};

use super::rope::apply_rope;
use crate::Init;

/// Configuration of [`MultiHeadAttention`].
#[derive(Config, Debug, PartialEq)]
pub struct AttentionConfig {
    /// Model width `d` (divisible by `n_heads`).
    pub d_model: usize,
    /// Number of heads.
    pub n_heads: usize,
    /// Mask future positions (position `i` attends to `j ≤ i` only).
    #[config(default = false)]
    pub causal: bool,
    /// Rotary position encoding on queries and keys.
    #[config(default = false)]
    pub rope: bool,
    /// RoPE base θ.
    #[config(default = 10000.0)]
    pub rope_theta: f64,
}

impl AttentionConfig {
    /// Build with seeded parameters.
    ///
    /// # Panics
    ///
    /// If `d_model` is not a multiple of `n_heads`, or RoPE is on and the head size is odd
    /// (configuration errors, caught at construction, not at run time).
    pub fn init(&self, init: &mut Init) -> MultiHeadAttention {
        assert!(
            self.n_heads > 0 && self.d_model % self.n_heads == 0,
            "d_model {} not divisible by n_heads {}",
            self.d_model,
            self.n_heads
        );
        assert!(
            !self.rope || (self.d_model / self.n_heads) % 2 == 0,
            "RoPE needs an even head size"
        );
        MultiHeadAttention {
            qkv: init.linear(self.d_model, 3 * self.d_model, true),
            out: init.linear(self.d_model, self.d_model, true),
            n_heads: self.n_heads,
            causal: self.causal,
            rope: self.rope,
            rope_theta: self.rope_theta,
        }
    }
}

/// Multi-head self-attention (see the module docs).
#[derive(Module, Debug)]
pub struct MultiHeadAttention {
    /// Fused query/key/value projection `[d, 3d]`.
    pub qkv: Linear,
    /// Output projection `[d, d]`.
    pub out: Linear,
    /// Number of heads.
    pub n_heads: usize,
    /// Causal masking.
    pub causal: bool,
    /// RoPE on queries and keys.
    pub rope: bool,
    /// RoPE base.
    pub rope_theta: f64,
}

impl MultiHeadAttention {
    /// Self-attention.
    ///
    /// Shapes: `x [B, L, D]` → `[B, L, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        if crate::fused::fusable(&x) {
            let ctx = self.fused_context(x);
            return crate::fused::linear(ctx, &self.out);
        }
        self.composed_forward(x)
    }

    /// `residual + self.forward(x)`, with the sum folded into the output projection on Flex.
    ///
    /// Shapes: `x, residual [B, L, D]` → `[B, L, D]`.
    pub fn forward_residual(&self, x: Tensor<3>, residual: Tensor<3>) -> Tensor<3> {
        if crate::fused::fusable(&x) {
            let ctx = self.fused_context(x);
            return crate::fused::linear_residual(ctx, &self.out, residual);
        }
        residual + self.composed_forward(x)
    }

    /// The heads' outputs before the output projection, on Flex: one packed projection and one
    /// fused attention node (its backward writes the packed gradient directly, so nothing is
    /// sliced).
    ///
    /// Shapes: `x [B, L, D]` → `[B, L, D]`.
    fn fused_context(&self, x: Tensor<3>) -> Tensor<3> {
        let qkv = crate::fused::linear(x, &self.qkv);
        let theta = self.rope.then_some(self.rope_theta);
        crate::fused::qkv_attention(qkv, self.n_heads, self.causal, theta)
    }

    /// The forward pass from burn's ops (off Flex).
    fn composed_forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, l, d] = x.dims();
        let h = self.n_heads;
        let hd = d / h;
        // The fused `[d, 3d]` weight is sliced, not the `[B, L, 3d]` output: the backward of a
        // slice writes its gradient into a zero tensor of the full size, which is cheap for a
        // weight and costly for activations.
        let w = self.qkv.weight.val();
        let bias = self.qkv.bias.as_ref().map(|b| b.val());
        let project = |i: usize| {
            let wi = w.clone().narrow(1, i * d, d);
            let bi = bias.clone().map(|b| b.narrow(0, i * d, d));
            linear(x.clone(), wi, bi)
                .reshape([b, l, h, hd])
                .swap_dims(1, 2) // [B, H, L, hd]
        };
        let (mut q, mut k, v) = (project(0), project(1), project(2));
        if self.rope {
            q = apply_rope(q, self.rope_theta);
            k = apply_rope(k, self.rope_theta);
        }
        let ctx = if q.is_require_grad() || k.is_require_grad() || v.is_require_grad() {
            explicit_attention(q, k, v, self.causal)
        } else {
            let options = AttentionModuleOptions {
                is_causal: self.causal,
                ..Default::default()
            };
            attention(q, k, v, None, None, options)
        }; // [B, H, L, hd]
        let ctx = ctx.swap_dims(1, 2).reshape([b, l, d]);
        self.out.forward(ctx)
    }
}

/// Scaled dot-product attention from differentiable tensor ops, for training.
///
/// burn's `attention` op is fused on the Flex backend, but under autodiff it falls back to a
/// decomposition that also differentiates through the softmax's running maximum and two
/// clamps. Here the scale is applied to the (smaller) query tensor and the softmax is burn's,
/// whose maximum is detached, which gives a shorter backward pass.
///
/// Shapes: `q [B, H, Lq, hd]`, `k [B, H, Lk, hd]`, `v [B, H, Lk, hv]` → `[B, H, Lq, hv]`.
pub fn explicit_attention(q: Tensor<4>, k: Tensor<4>, v: Tensor<4>, causal: bool) -> Tensor<4> {
    let [b, h, lq, hd] = q.dims();
    let lk = k.dims()[2];
    let scores = q
        .mul_scalar((hd as f64).powf(-0.5))
        .matmul(k.swap_dims(2, 3));
    let scores = if causal {
        let mask: Vec<bool> = (0..lq).flat_map(|i| (0..lk).map(move |j| j > i)).collect();
        let mask = Tensor::<2, Bool>::from_data(TensorData::new(mask, [lq, lk]), &scores.device())
            .reshape([1, 1, lq, lk])
            .expand([b, h, lq, lk]);
        scores.mask_fill(mask, f32::NEG_INFINITY)
    } else {
        scores
    };
    softmax(scores, 3).matmul(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;
    use burn::tensor::Device;

    fn check(causal: bool, rope: bool) {
        check_on(&Device::flex(), causal, rope); // fused inference op
        check_on(&Device::flex().autodiff(), causal, rope); // explicit training path
    }

    fn check_on(dev: &Device, causal: bool, rope: bool) {
        let dev = dev.clone();
        let (b, l, d, h) = (2, 5, 8, 2);
        let mut init = Init::new(&dev, 11);
        let m = AttentionConfig::new(d, h)
            .with_causal(causal)
            .with_rope(rope)
            .init(&mut init);
        let mut r = crate::NnRng::new(5);
        let xv: Vec<f32> = (0..b * l * d).map(|_| r.normal() as f32).collect();
        let x = Tensor::<3>::from_data(TensorData::new(xv.clone(), [b, l, d]), &dev);
        let got = naive::values(m.forward(x));
        let x64: Vec<f64> = xv.iter().map(|&a| a as f64).collect();
        let want = naive::mha(
            &x64,
            b,
            l,
            d,
            h,
            &naive::pvalues(&m.qkv.weight),
            &naive::pvalues(m.qkv.bias.as_ref().unwrap()),
            &naive::pvalues(&m.out.weight),
            &naive::pvalues(m.out.bias.as_ref().unwrap()),
            causal,
            rope.then_some(10_000.0),
        );
        naive::assert_close(&got, &want, 1e-4, "mha");
    }

    #[test]
    fn attention_matches_naive() {
        check(false, false);
    }

    #[test]
    fn causal_attention_matches_naive() {
        check(true, false);
    }

    #[test]
    fn causal_rope_attention_matches_naive() {
        check(true, true);
        check(false, true);
    }

    #[test]
    fn causal_output_ignores_the_future() {
        let dev = Device::flex();
        let m = AttentionConfig::new(8, 2)
            .with_causal(true)
            .init(&mut Init::new(&dev, 1));
        let mut r = crate::NnRng::new(2);
        let mut xv: Vec<f32> = (0..6 * 8).map(|_| r.normal() as f32).collect();
        let a = naive::values(m.forward(Tensor::from_data(
            TensorData::new(xv.clone(), [1, 6, 8]),
            &dev,
        )));
        for v in &mut xv[5 * 8..] {
            *v += 3.0; // change only the last token
        }
        let bv = naive::values(m.forward(Tensor::from_data(TensorData::new(xv, [1, 6, 8]), &dev)));
        naive::assert_close(&a[..5 * 8], &bv[..5 * 8], 1e-6, "prefix");
        assert!((a[5 * 8] - bv[5 * 8]).abs() > 1e-4);
    }
}
