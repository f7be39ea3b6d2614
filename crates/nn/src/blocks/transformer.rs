//! Pre-LN transformer encoder layer and stack (Xiong et al. 2020, "On Layer Normalization in
//! the Transformer Architecture"):
//!
//! ```text
//! x ← x + Attn(LN₁(x))
//! x ← x + W₂ · GELU(W₁ · LN₂(x))
//! ```
//!
//! No dropout (the ReSET networks train without it); GELU is the exact (erf) form. The norms,
//! the attention and the GELU run as fused ops on the Flex CPU backend ([`crate::fused`]).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::Tensor;

use super::attention::{AttentionConfig, MultiHeadAttention};
use crate::fused::{layer_norm, linear_gelu, linear_residual};
use crate::Init;

/// Configuration of [`TransformerLayer`] / [`TransformerStack`].
#[derive(Config, Debug, PartialEq)]
pub struct TransformerConfig {
    /// Model width.
    pub d_model: usize,
    /// Attention heads.
    pub n_heads: usize,
    /// Feed-forward hidden width.
    pub d_ff: usize,
    /// Number of layers (for [`TransformerStack`]).
    #[config(default = 1)]
    pub n_layers: usize,
    /// Causal self-attention.
    #[config(default = false)]
    pub causal: bool,
    /// RoPE in self-attention.
    #[config(default = false)]
    pub rope: bool,
}

impl TransformerConfig {
    fn attention(&self) -> AttentionConfig {
        AttentionConfig::new(self.d_model, self.n_heads)
            .with_causal(self.causal)
            .with_rope(self.rope)
    }

    /// One layer with seeded parameters.
    pub fn init_layer(&self, init: &mut Init) -> TransformerLayer {
        TransformerLayer {
            ln1: init.layer_norm(self.d_model),
            attn: self.attention().init(init),
            ln2: init.layer_norm(self.d_model),
            ff1: init.linear(self.d_model, self.d_ff, true),
            ff2: init.linear(self.d_ff, self.d_model, true),
        }
    }

    /// `n_layers` layers and a final LayerNorm.
    pub fn init_stack(&self, init: &mut Init) -> TransformerStack {
        TransformerStack {
            layers: (0..self.n_layers).map(|_| self.init_layer(init)).collect(),
            ln_out: init.layer_norm(self.d_model),
        }
    }
}

/// One pre-LN transformer layer.
#[derive(Module, Debug)]
pub struct TransformerLayer {
    /// Norm before attention.
    pub ln1: LayerNorm,
    /// Self-attention.
    pub attn: MultiHeadAttention,
    /// Norm before the MLP.
    pub ln2: LayerNorm,
    /// MLP in.
    pub ff1: Linear,
    /// MLP out.
    pub ff2: Linear,
}

impl TransformerLayer {
    /// Shapes: `x [B, L, D]` → `[B, L, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = self
            .attn
            .forward_residual(layer_norm(x.clone(), &self.ln1), x);
        let h = linear_gelu(layer_norm(x.clone(), &self.ln2), &self.ff1);
        linear_residual(h, &self.ff2, x)
    }
}

/// A stack of pre-LN layers followed by a final LayerNorm (pre-LN stacks need one).
#[derive(Module, Debug)]
pub struct TransformerStack {
    /// The layers.
    pub layers: Vec<TransformerLayer>,
    /// Final norm.
    pub ln_out: LayerNorm,
}

impl TransformerStack {
    /// Shapes: `x [B, L, D]` → `[B, L, D]`.
    pub fn forward(&self, mut x: Tensor<3>) -> Tensor<3> {
        for layer in &self.layers {
            x = layer.forward(x);
        }
        layer_norm(x, &self.ln_out)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::blocks::naive;
    use burn::tensor::{Device, TensorData};

    /// Naive pre-LN layer on `x [b, l, d]` with the weights of `m`.
    pub fn naive_layer(
        m: &TransformerLayer,
        x: &[f64],
        b: usize,
        l: usize,
        causal: bool,
        rope: bool,
    ) -> Vec<f64> {
        let d = m.ff1.weight.val().dims()[0];
        let ff = m.ff1.weight.val().dims()[1];
        let ln = |n: &LayerNorm, v: &[f64]| {
            naive::layer_norm(
                v,
                d,
                &naive::pvalues(&n.gamma),
                &naive::pvalues(n.beta.as_ref().unwrap()),
                1e-5,
            )
        };
        let a = naive::mha(
            &ln(&m.ln1, x),
            b,
            l,
            d,
            m.attn.n_heads,
            &naive::pvalues(&m.attn.qkv.weight),
            &naive::pvalues(m.attn.qkv.bias.as_ref().unwrap()),
            &naive::pvalues(&m.attn.out.weight),
            &naive::pvalues(m.attn.out.bias.as_ref().unwrap()),
            causal,
            rope.then_some(10_000.0),
        );
        let x1: Vec<f64> = x.iter().zip(&a).map(|(p, q)| p + q).collect();
        let h = naive::linear(
            &ln(&m.ln2, &x1),
            b * l,
            d,
            &naive::pvalues(&m.ff1.weight),
            Some(&naive::pvalues(m.ff1.bias.as_ref().unwrap())),
            ff,
        );
        let h: Vec<f64> = h.into_iter().map(naive::gelu).collect();
        let h = naive::linear(
            &h,
            b * l,
            ff,
            &naive::pvalues(&m.ff2.weight),
            Some(&naive::pvalues(m.ff2.bias.as_ref().unwrap())),
            d,
        );
        x1.iter().zip(&h).map(|(p, q)| p + q).collect()
    }

    #[test]
    fn pre_ln_layer_matches_naive() {
        let dev = Device::flex();
        let (b, l, d) = (2, 4, 8);
        let cfg = TransformerConfig::new(d, 2, 16)
            .with_causal(true)
            .with_rope(true);
        let m = cfg.init_layer(&mut Init::new(&dev, 3));
        let mut r = crate::NnRng::new(9);
        let xv: Vec<f32> = (0..b * l * d).map(|_| r.normal() as f32).collect();
        let got = naive::values(m.forward(Tensor::from_data(
            TensorData::new(xv.clone(), [b, l, d]),
            &dev,
        )));
        let x64: Vec<f64> = xv.iter().map(|&a| a as f64).collect();
        naive::assert_close(
            &got,
            &naive_layer(&m, &x64, b, l, true, true),
            1e-4,
            "layer",
        );
    }

    #[test]
    fn stack_has_layers_and_final_norm() {
        let dev = Device::flex();
        let s = TransformerConfig::new(8, 2, 16)
            .with_n_layers(3)
            .init_stack(&mut Init::new(&dev, 3));
        assert_eq!(s.layers.len(), 3);
        let y = s.forward(Tensor::zeros([1, 4, 8], &dev).add_scalar(1.0));
        assert_eq!(y.dims(), [1, 4, 8]);
        // A final LayerNorm gives each token zero mean over its features.
        let v = naive::values(y);
        for tok in v.chunks(8) {
            assert!(tok.iter().sum::<f64>().abs() < 1e-4);
        }
    }
}
