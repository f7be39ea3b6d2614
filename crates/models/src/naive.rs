//! The ReSET-Naive baseline's network (paper §5): image → primitive directly, with no flow in
//! between. It is trained on human videos' first frames (the frame where each action starts),
//! each paired with the robot-play primitive whose flow is nearest to the human's flow, so it
//! learns the same mapping as ReSET's flow generator + reduction policy in one step.
//!
//! Architecture: the patch grid is average-pooled 2×2 (20×20 → 10×10 tokens), projected to
//! `d` with a learned position per token; a learnable action token and a pre-LN transformer
//! read it out into class logits and normalised parameters (the reduction policy's heads and
//! loss, so the two are comparable).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::pool::{AvgPool2d, AvgPool2dConfig};
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Int, Tensor};
use reset_nn::blocks::pos_encoding::{LearnedPositionConfig, LearnedPositionEncoding};
use reset_nn::blocks::transformer::{TransformerConfig, TransformerStack};
use reset_nn::fused::{layer_norm, linear};
use reset_nn::Init;

use crate::reduction::{primitive_loss, ReductionOutput, CLASSES, PARAMS};

/// Configuration of [`NaivePolicy`].
#[derive(Config, Debug, PartialEq)]
pub struct NaiveConfig {
    /// Channels of the encoder's patch grid.
    pub channels: usize,
    /// Side of the patch grid.
    #[config(default = 20)]
    pub grid: usize,
    /// Average-pool factor before the tokens.
    #[config(default = 2)]
    pub pool: usize,
    #[config(default = 128)]
    pub d_model: usize,
    #[config(default = 4)]
    pub n_heads: usize,
    #[config(default = 2)]
    pub n_layers: usize,
    /// Weight of the parameter regression against the classification loss.
    #[config(default = 1.0)]
    pub lambda_reg: f32,
}

impl NaiveConfig {
    /// The default size (the reduction policy's transformer).
    pub fn cpu(channels: usize) -> Self {
        Self::new(channels)
    }

    /// A larger size for GPU users.
    pub fn paper(channels: usize) -> Self {
        Self::new(channels).with_d_model(256).with_n_layers(4)
    }

    pub fn tokens(&self) -> usize {
        let side = self.grid / self.pool.max(1);
        side * side
    }

    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> NaivePolicy {
        let d = self.d_model;
        let p = self.pool.max(1);
        NaivePolicy {
            pool: AvgPool2dConfig::new([p, p]).with_strides([p, p]).init(),
            in_norm: init.layer_norm(self.channels),
            proj: init.linear(self.channels, d, true),
            action_token: init.normal([1, 1, d], 0.02),
            position: LearnedPositionConfig::new(self.tokens() + 1, d).init(init),
            layers: TransformerConfig::new(d, self.n_heads, 4 * d)
                .with_n_layers(self.n_layers)
                .init_stack(init),
            class_head: init.linear(d, CLASSES, true),
            param_head: init.linear(d, PARAMS, true),
            lambda_reg: self.lambda_reg,
        }
    }
}

/// Image → primitive (see the module docs).
#[derive(Module, Debug)]
pub struct NaivePolicy {
    pub pool: AvgPool2d,
    pub in_norm: LayerNorm,
    /// C → d.
    pub proj: Linear,
    /// The learnable token whose output is read.
    pub action_token: Param<Tensor<3>>,
    pub position: LearnedPositionEncoding,
    pub layers: TransformerStack,
    pub class_head: Linear,
    pub param_head: Linear,
    lambda_reg: f32,
}

impl NaivePolicy {
    /// Shapes: `grid [B, G, G, C]` → logits `[B, 3]`, normalised params `[B, 5]` (as
    /// [`crate::reduction::ReductionPolicy::normalize_params`]).
    pub fn forward(&self, grid: Tensor<4>) -> ReductionOutput {
        let [b, _, _, c] = grid.dims();
        let pooled = self.pool.forward(grid.permute([0, 3, 1, 2])); // [B, C, g, g]
        let [_, _, gh, gw] = pooled.dims();
        let tokens = pooled.reshape([b, c, gh * gw]).swap_dims(1, 2); // [B, S, C]
        let x = linear(layer_norm(tokens, &self.in_norm), &self.proj); // [B, S, d]
        let d = x.dims()[2];
        let action = self.action_token.val().repeat_dim(0, b);
        let x = self
            .layers
            .forward(self.position.forward(Tensor::cat(vec![action, x], 1)));
        let a = x.narrow(1, 0, 1).reshape([b, d]);
        ReductionOutput {
            logits: self.class_head.forward(a.clone()),
            params: self.param_head.forward(a),
            absolute: None,
        }
    }

    /// Cross-entropy on `classes [B]` + λ·MSE on normalised `params [B, 5]`.
    pub fn loss(
        &self,
        out: &ReductionOutput,
        classes: Tensor<1, Int>,
        params: Tensor<2>,
    ) -> Tensor<1> {
        primitive_loss(out, classes, params, self.lambda_reg)
    }
}
