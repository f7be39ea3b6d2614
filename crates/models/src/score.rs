//! The scene-score network `f` (paper §4.1): how far a scene is from an anchor state. Trained
//! on human videos with the right-aligned parabolic label `α·(1 − (t/N)²)` (α = 10), so it
//! falls toward 0 as a person rearranges the scene; the controller keeps rearranging while
//! `f(o) > Ĉ`.
//!
//! Architecture: the patch grid is average-pooled 2×2, each token is projected to `d` and
//! given a fixed 2-D sinusoidal position (row and column), one or more pre-LN transformer
//! layers let patches compare (a hidden block is only recognisable by what lies around it),
//! then mean and max pooling feed a two-layer MLP head.
//!
//! Why the position: readiness is often *where* an object is (carrot_bowl's bowl must stand
//! where the demos had it), and neither the encoder (a translation-equivariant CNN whose
//! receptive field is 60 px) nor attention and pooling (permutation-invariant) know where a
//! patch lies. Without it (`grid_position = false`, as every network trained before
//! 2026-12-20 was) the full benchmark's carrot_bowl network scored 17 of its 80 OOD starts —
//! every one with the bowl in the table's far-left quarter — below its threshold.
//!
//! Multi-task: readiness depends on the instruction (a scene whose burger plate is near is
//! ready to serve the burger and not the banana on the far plate), so a learnable embedding
//! of the instruction is added to every patch token, as in the flow generator.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Int, Tensor};
use reset_nn::blocks::pos_encoding::sinusoidal_table_2d;
use reset_nn::blocks::transformer::{TransformerConfig, TransformerStack};
use reset_nn::fused::{layer_norm, linear, linear_gelu};
use reset_nn::Init;

/// The standard deviation of the instruction embeddings at initialisation: the scale of the
/// 2-D position code they are added beside (±1 per channel). At 0.02 (before 2026-12-24)
/// serve's network learnt almost nothing from the instruction in 600 steps: its validation
/// starts scored about the same when told the other instruction (far burger plate: median 5.5
/// as asked, 7.6 told "serve banana"), because either plate off its spot reads as unready in
/// the videos of either instruction. From 1.0, on three held-out splits: AUROC 0.91 / 0.78 /
/// 0.90 → 0.96 / 1.00 / 0.94, and the controller's validation anchors (no base policy)
/// 52.5 / 73.75 / 47.5% → 65 / 58.75 / 66.25% (the 73.75% from a split whose Ĉ fell to 3.7);
/// told the other instruction, a far banana plate now scores a median 4.8 instead of 8.6.
const INSTRUCTION_INIT_STD: f64 = 1.0;

/// Configuration of [`ScoreNet`].
#[derive(Config, Debug, PartialEq)]
pub struct ScoreConfig {
    /// Channels of the encoder's patch grid.
    pub channels: usize,
    /// Token width.
    #[config(default = 64)]
    pub d_model: usize,
    /// Attention heads.
    #[config(default = 4)]
    pub n_heads: usize,
    /// Transformer layers over the patches.
    #[config(default = 1)]
    pub n_layers: usize,
    /// Average-pool the patch grid by this factor first (2: 20×20 → 10×10 tokens, 16× less
    /// attention; the score is a property of the whole scene).
    #[config(default = 2)]
    pub pool: usize,
    /// Instructions to condition on (0: unconditioned).
    #[config(default = 0)]
    pub n_instructions: usize,
    /// Add a fixed 2-D sinusoidal position to every patch token (see the module docs). The
    /// presets turn it on; the field's default is off so that checkpoints written before it
    /// existed load as they were trained.
    #[config(default = false)]
    pub grid_position: bool,
}

impl ScoreConfig {
    /// The default size: trains in a minute or two on two cores.
    pub fn cpu(channels: usize) -> Self {
        Self::new(channels).with_grid_position(true)
    }

    /// A larger size for GPU users (the authors do not publish theirs; this matches the
    /// reduction policy's transformer).
    pub fn paper(channels: usize) -> Self {
        Self::new(channels)
            .with_grid_position(true)
            .with_d_model(256)
            .with_n_heads(8)
            .with_n_layers(4)
    }

    /// Build with seeded parameters.
    pub fn init(&self, init: &mut Init) -> ScoreNet {
        let d = self.d_model;
        ScoreNet {
            proj: init.linear(self.channels, d, true),
            instruction: (self.n_instructions > 0)
                .then(|| init.normal([self.n_instructions, d], INSTRUCTION_INIT_STD)),
            layers: TransformerConfig::new(d, self.n_heads, 4 * d)
                .with_n_layers(self.n_layers)
                .init_stack(init),
            norm: init.layer_norm(2 * d),
            hidden: init.linear(2 * d, d, true),
            out: init.linear(d, 1, true),
            pool: self.pool.max(1),
            grid_position: self.grid_position,
        }
    }
}

/// Patch grid → scene score (see the module docs).
#[derive(Module, Debug)]
pub struct ScoreNet {
    /// Patch channels → `d`.
    pub proj: Linear,
    /// One embedding per instruction (multi-task).
    pub instruction: Option<Param<Tensor<2>>>,
    /// Pre-LN transformer over the patch tokens.
    pub layers: TransformerStack,
    /// Norm of the pooled features.
    pub norm: LayerNorm,
    /// MLP hidden layer.
    pub hidden: Linear,
    /// MLP output (one score).
    pub out: Linear,
    /// Average-pooling factor applied to the grid first (1: none).
    pub pool: usize,
    /// Whether tokens get their 2-D position.
    pub grid_position: bool,
}

impl ScoreNet {
    /// Shapes: `grid [B, H_p, W_p, C]` (`H_p`, `W_p` multiples of `pool`), `instruction [B]`
    /// (ids, if conditioned; ignored otherwise) → scores `[B]`.
    pub fn forward(&self, grid: Tensor<4>, instruction: Option<Tensor<1, Int>>) -> Tensor<1> {
        let [b, h, w, c] = grid.dims();
        let k = self.pool;
        let (grid, h, w) = if k > 1 && h % k == 0 && w % k == 0 {
            // [B, H/k, k, W/k, k, C] → mean over the two k axes.
            let g = grid
                .reshape([b, h / k, k, w / k, k, c])
                .mean_dim(4)
                .mean_dim(2)
                .reshape([b, h / k, w / k, c]);
            (g, h / k, w / k)
        } else {
            (grid, h, w)
        };
        let mut x = linear(grid.reshape([b, h * w, c]), &self.proj); // [B, P, d]
        if self.grid_position {
            let d = x.dims()[2];
            let pe = sinusoidal_table_2d(h, w, d, &x.device()).unsqueeze_dim::<3>(0);
            x = x + pe;
        }
        if let (Some(table), Some(ids)) = (&self.instruction, instruction) {
            let d = x.dims()[2];
            x = x + table.val().select(0, ids).reshape([b, 1, d]);
        }
        let x = self.layers.forward(x);
        let d = x.dims()[2];
        // Mean and max over the patches: [B, 1, 2d] → [B, 2d].
        let pooled = Tensor::cat(vec![x.clone().mean_dim(1), x.max_dim(1)], 2).reshape([b, 2 * d]);
        let y = linear(
            linear_gelu(layer_norm(pooled, &self.norm), &self.hidden),
            &self.out,
        );
        y.reshape([b])
    }

    /// Mean squared error against `labels [B]` (`instruction` as in [`Self::forward`]).
    pub fn loss(
        &self,
        grid: Tensor<4>,
        instruction: Option<Tensor<1, Int>>,
        labels: Tensor<1>,
    ) -> Tensor<1> {
        (self.forward(grid, instruction) - labels)
            .powf_scalar(2.0)
            .mean()
    }
}
