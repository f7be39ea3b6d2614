//! Diffusion Policy (Chi et al., "Diffusion Policy: Visuomotor Policy Learning via Action
//! Diffusion", RSS 2023), the CNN-based variant, and a flow-matching twin trained with π0's
//! action-expert objective (Black et al. 2024). The base policy of ReSET and of its baselines.
//!
//! ```text
//! images [B, To, 3f², H/f, W/f] ─► keypoint CNN (spatial softmax) ─► [B, To, 2K] ┐
//! state  [B, To, S] (min-max normalised) ─────────────────────────────────┤ concat, flatten
//! instruction id [B] ─► learned embedding [B, E] (multi-task only) ────────┘──► cond [B, C]
//!
//! noisy actions [B, Tp, A], time t ─► conditional 1-D UNet (FiLM on cat(step emb, cond)) ─► [B, Tp, A]
//! ```
//!
//! With [`Vision::EncoderFeatures`] the images are replaced by the frozen image encoder's
//! patch grids `[B, To, C, G, G]` (computed outside this file), and the keypoint CNN reads
//! those: the spatial softmax then places keypoints on per-cell semantic features instead of
//! learning to find a 3-pixel object from pixels.
//!
//! The UNet is Chi's `ConditionalUnet1D`: per level two [`ConditionalResidualBlock1d`] and a
//! stride-2 convolution down; two residual blocks in the middle; on the way up the skip
//! features are concatenated, two residual blocks, a transposed convolution up; a final
//! conv block and a 1×1 convolution to the action width. The time enters as Chi's sinusoidal
//! embedding followed by `Linear → Mish → Linear`.
//!
//! Objectives ([`Objective`]):
//! - `Ddpm`: ε-prediction, 100 training steps, squared-cosine (`squaredcos_cap_v2`) betas,
//!   clipped x̂₀; sampled with DDIM (deterministic, η = 0), 10 steps by default.
//! - `FlowMatching`: velocity prediction on the linear path `x_t = (1 − t)·x₀ + t·ε`,
//!   target `ε − x₀`, training times from π0's Beta(1.5, 1) on `[0.001, 1)`; sampled by
//!   10 Euler steps from t = 1. The network sees `t · 100` so that both objectives use the same
//!   embedding frequencies.
//!
//! All schedule numbers come from `reset-diffusion` ([`NoiseProcess`] wraps its schedulers);
//! this file only applies their scalars to tensors.

use std::fmt;

use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::conv::{Conv1d, Conv1dConfig, Conv2dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, Linear, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};
use reset_diffusion::{
    DdimConfig, DdimScheduler, DdpmConfig, DdpmScheduler, FlowMatching, FlowMatchingConfig,
    NoiseSchedule, SplitMix64, StepCoefficients, TimeSampling,
};
use reset_nn::blocks::cond_res1d::{CondRes1dConfig, ConditionalResidualBlock1d, Conv1dBlock};
use reset_nn::blocks::keypoint_cnn::spatial_softmax;
use reset_nn::fused::{conv1d, conv2d, group_norm, mish};
use reset_nn::Init;
use serde::{Deserialize, Serialize};

/// What the noise model is trained to predict, and how actions are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// DDPM ε-prediction, DDIM sampling (Diffusion Policy).
    #[default]
    Ddpm,
    /// Flow-matching velocity prediction, Euler sampling (π0's action expert).
    FlowMatching,
}

impl Objective {
    /// The method name used everywhere (`dp` / `flow-matching`).
    pub fn method_name(self) -> &'static str {
        match self {
            Objective::Ddpm => "dp",
            Objective::FlowMatching => "flow-matching",
        }
    }
}

impl std::str::FromStr for Objective {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        match s.trim().to_ascii_lowercase().replace('_', "-").as_str() {
            "ddpm" | "dp" | "diffusion" => Ok(Objective::Ddpm),
            "flow-matching" | "flow" | "fm" => Ok(Objective::FlowMatching),
            _ => Err(ConfigError(format!(
                "unknown objective {s:?}: expected `ddpm` or `flow-matching`"
            ))),
        }
    }
}

impl fmt::Display for Objective {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Objective::Ddpm => "ddpm",
            Objective::FlowMatching => "flow-matching",
        })
    }
}

/// A configuration that cannot be built (names the field and why).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError(pub String);

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "diffusion policy config: {}", self.0)
    }
}

impl std::error::Error for ConfigError {}

/// What the keypoint CNN looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Vision {
    /// Pixels, as Chi et al.: the frame resized to `image_size`, a `crop_size` crop (random
    /// at training), pixel-unshuffled; the whole CNN is trained end to end.
    #[default]
    Pixels,
    /// The frozen image encoder's patch grid of the full-resolution frame (`grid × grid`
    /// cells of `channels` features, channels first), the same features the ReSET networks
    /// read. The keypoint CNN on top is trained end to end; the encoder is not, and there
    /// is no crop (a shift of one cell is 11 px of a 224 px frame, far more than a crop's).
    EncoderFeatures {
        /// Feature channels `C` of the encoder.
        channels: usize,
        /// Cells per side of its grid.
        grid: usize,
    },
}

/// Configuration of [`DiffusionPolicy`] (and of its [`NoiseProcess`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiffusionPolicyConfig {
    /// Pixels or frozen encoder features (configs written before it existed: pixels).
    #[serde(default)]
    pub vision: Vision,
    /// Observation horizon To (frames of history the policy sees).
    pub obs_horizon: usize,
    /// Prediction horizon Tp (length of the denoised action sequence; a multiple of
    /// 2^(levels − 1)).
    pub pred_horizon: usize,
    /// Action horizon Ta (actions executed per chunk, receding horizon).
    pub act_horizon: usize,
    /// Action width A.
    pub action_dim: usize,
    /// The first this-many action dimensions are predicted relative to the same dimensions
    /// of the last observed state (`a − s_{To}`; for `[x, y, θ, close, press]`, 3 makes the
    /// pose relative and keeps the gripper absolute); 0: absolute actions, as Chi.
    pub relative_action_dims: usize,
    /// Proprioception width S.
    pub state_dim: usize,
    /// Side of the square image the frames are resized to.
    pub image_size: usize,
    /// Side of the crop fed to the CNN (random at training, centred at inference).
    pub crop_size: usize,
    /// Pixel-unshuffle factor in front of the CNN (`[3, H, W] → [3f², H/f, W/f]`; 1: none).
    /// A factor of 2 makes the first convolution see 12 channels at half the resolution:
    /// the same receptive field, but 3-channel convolutions are the slowest on the CPU.
    pub pixel_unshuffle: usize,
    /// Channels of the keypoint CNN's layers.
    pub cnn_channels: usize,
    /// Strides of the keypoint CNN's layers, one per layer. The keypoint maps are
    /// `crop / (pixel_unshuffle · Π strides)` on a side; their resolution bounds how finely
    /// the spatial softmax can place a keypoint, so the CPU preset keeps them at 22×22.
    pub cnn_strides: Vec<usize>,
    /// Kernel side of the keypoint CNN's layers (odd; configs written before it existed: 3).
    /// Encoder features are already semantic per cell, so 1×1 layers suffice there.
    #[serde(default = "three")]
    pub cnn_kernel: usize,
    /// Keypoints K (spatial-softmax maps).
    pub keypoints: usize,
    /// Instructions of a multi-task policy (0: single instruction, no embedding).
    pub n_instructions: usize,
    /// Width of the instruction embedding.
    pub instruction_dim: usize,
    /// Width of the time (diffusion-step) embedding.
    pub step_embed_dim: usize,
    /// Channels of the UNet levels (each divisible by `groups`).
    pub down_dims: Vec<usize>,
    /// Kernel size of the UNet's convolutions (odd).
    pub kernel_size: usize,
    /// GroupNorm groups.
    pub groups: usize,
    /// DDPM or flow matching.
    pub objective: Objective,
    /// DDPM training timesteps (Chi: 100).
    pub train_timesteps: usize,
    /// DDIM steps or Euler steps at inference.
    pub inference_steps: usize,
    /// Flow-matching training-time distribution (π0's Beta or uniform).
    pub flow_time_sampling: TimeSampling,
}

fn three() -> usize {
    3
}

impl Default for DiffusionPolicyConfig {
    fn default() -> Self {
        Self::cpu()
    }
}

impl DiffusionPolicyConfig {
    /// The default, sized for two CPU cores: 5000 steps of batch 32 in about 10 minutes, one
    /// 10-step chunk in about 10 ms. Chi's horizons (To 2, Tp 16, Ta 8); 96×96 frames with
    /// random 92×92 crops (±2 px ≈ ±1.25 cm: Chi's 84-of-96 would shift the image by as
    /// much as the in-distribution starts vary, ±2.5 cm, and with absolute actions hide
    /// what the policy must see); pixel-unshuffled 2× into a 16-channel keypoint CNN with
    /// 12×12 maps and 32 keypoints (24×24 maps cost 1.7× per step and did not do better
    /// in the same time); a two-level UNet 64/128 (the three-level 32/64/128 took 2 ms per
    /// denoising step against 0.8 ms, which breaks the 20 ms chunk budget; 64/128 against
    /// 32/64 at 5000 steps, 2026-12-21: screwdriver_rack 85% against 65% of the extended
    /// set's 20 ID starts, carrot_bowl 95% against 87% of 60 fresh ones, at about 1.5× the
    /// step time).
    pub fn cpu() -> Self {
        Self {
            vision: Vision::Pixels,
            obs_horizon: 2,
            pred_horizon: 16,
            act_horizon: 8,
            action_dim: 5,
            relative_action_dims: 0,
            state_dim: 5,
            image_size: 96,
            crop_size: 92,
            pixel_unshuffle: 2,
            cnn_channels: 16,
            cnn_strides: vec![2, 2, 1],
            cnn_kernel: 3,
            keypoints: 32,
            n_instructions: 0,
            instruction_dim: 32,
            step_embed_dim: 64,
            down_dims: vec![64, 128],
            kernel_size: 5,
            groups: 8,
            objective: Objective::Ddpm,
            train_timesteps: 100,
            inference_steps: 10,
            flow_time_sampling: TimeSampling::Pi0Beta,
        }
    }

    /// Chi et al.'s sizes: To 2, Tp 16, Ta 8, UNet 256/512/1024, step embedding 256, 84 crops
    /// of 96 (their ResNet-18 encoder is replaced by a wider keypoint CNN here).
    pub fn chi() -> Self {
        Self {
            crop_size: 84,
            cnn_channels: 64,
            cnn_strides: vec![2, 2, 1, 1],
            pixel_unshuffle: 1,
            keypoints: 64,
            step_embed_dim: 256,
            down_dims: vec![256, 512, 1024],
            ..Self::cpu()
        }
    }

    /// The CPU preset reading the frozen encoder's 20×20 grid of 48 features (the default
    /// `sim-cnn-v1`; training overrides the sizes with the encoder's own) through one 1×1
    /// layer of 32 channels: keypoint maps of 20×20 cells. Two 3×3 layers took 2.6× the step
    /// time and did no better (carrot_bowl, 1,500 steps, 60 fresh ID starts: 73% vs 75%).
    /// Its UNet stays at 32/64, what the benchmark's runs were trained with (it widens
    /// screwdriver_rack's DDPM runs itself, see `reset-il bench`).
    pub fn cpu_features() -> Self {
        Self {
            down_dims: vec![32, 64],
            vision: Vision::EncoderFeatures {
                channels: 48,
                grid: 20,
            },
            cnn_channels: 32,
            cnn_strides: vec![1],
            cnn_kernel: 1,
            ..Self::cpu()
        }
    }

    /// The ReSET authors' horizons (To 4, Tp 12, Ta 8) at the CPU size; Tp 12 allows two
    /// levels of halving (12 → 6 → 3).
    pub fn reset_paper() -> Self {
        Self {
            obs_horizon: 4,
            pred_horizon: 12,
            act_horizon: 8,
            ..Self::cpu()
        }
    }

    /// The same with another objective.
    pub fn with_objective(mut self, objective: Objective) -> Self {
        self.objective = objective;
        self
    }

    /// Width of the global condition: `To · (2K + S) + E`.
    pub fn cond_dim(&self) -> usize {
        let e = if self.n_instructions > 0 {
            self.instruction_dim
        } else {
            0
        };
        self.obs_horizon * (2 * self.keypoints + self.state_dim) + e
    }

    /// Check that the sizes fit together.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError(m));
        if self.obs_horizon == 0 || self.act_horizon == 0 {
            return bad("obs_horizon and act_horizon must be at least 1".into());
        }
        if self.obs_horizon - 1 + self.act_horizon > self.pred_horizon {
            return bad(format!(
                "pred_horizon {} must cover obs_horizon − 1 + act_horizon = {}",
                self.pred_horizon,
                self.obs_horizon - 1 + self.act_horizon
            ));
        }
        if self.down_dims.is_empty() {
            return bad("down_dims is empty".into());
        }
        let halvings = self.down_dims.len() - 1;
        if self.pred_horizon % (1 << halvings) != 0 {
            return bad(format!(
                "pred_horizon {} is not divisible by 2^{halvings} (one halving per UNet level \
                 but the last)",
                self.pred_horizon
            ));
        }
        if self.groups == 0
            || self
                .down_dims
                .iter()
                .any(|&d| d == 0 || d % self.groups != 0)
        {
            return bad(format!(
                "every UNet width {:?} must be a positive multiple of groups {}",
                self.down_dims, self.groups
            ));
        }
        if self.cnn_kernel % 2 == 0 {
            return bad(format!("cnn_kernel {} must be odd", self.cnn_kernel));
        }
        if self.kernel_size % 2 == 0 {
            return bad(format!("kernel_size {} must be odd", self.kernel_size));
        }
        if self.crop_size == 0 || self.crop_size > self.image_size {
            return bad(format!(
                "crop_size {} must be in 1..={} (image_size)",
                self.crop_size, self.image_size
            ));
        }
        if self.cnn_strides.contains(&0) {
            return bad(format!(
                "cnn_strides {:?} must all be ≥ 1",
                self.cnn_strides
            ));
        }
        if self.cnn_channels % self.groups.min(self.cnn_channels) != 0 {
            return bad(format!(
                "cnn_channels {} must be divisible by groups {}",
                self.cnn_channels, self.groups
            ));
        }
        if let Vision::EncoderFeatures { channels, grid } = self.vision {
            if channels == 0 || grid == 0 {
                return bad(format!(
                    "encoder features of {channels} channels on a {grid}×{grid} grid: both \
                     must be positive"
                ));
            }
        }
        if self.pixel_unshuffle == 0 || self.crop_size % self.pixel_unshuffle != 0 {
            return bad(format!(
                "crop_size {} must be a multiple of pixel_unshuffle {} (≥ 1)",
                self.crop_size, self.pixel_unshuffle
            ));
        }
        if self.step_embed_dim < 4 || self.step_embed_dim % 2 != 0 {
            return bad(format!(
                "step_embed_dim {} must be even and ≥ 4",
                self.step_embed_dim
            ));
        }
        if self.relative_action_dims > self.action_dim.min(self.state_dim) {
            return bad(format!(
                "relative_action_dims {} exceeds the action ({}) or state ({}) width",
                self.relative_action_dims, self.action_dim, self.state_dim
            ));
        }
        if self.action_dim == 0 || self.keypoints == 0 || self.train_timesteps == 0 {
            return bad("action_dim, keypoints and train_timesteps must be positive".into());
        }
        if self.inference_steps == 0 || self.inference_steps > self.train_timesteps {
            return bad(format!(
                "inference_steps {} must be in 1..={}",
                self.inference_steps, self.train_timesteps
            ));
        }
        Ok(())
    }

    /// The schedulers of this config's objective.
    pub fn process(&self) -> Result<NoiseProcess, ConfigError> {
        self.validate()?;
        let err = |e: reset_diffusion::DiffusionError| ConfigError(e.to_string());
        let ddpm = DdpmConfig {
            num_train_timesteps: self.train_timesteps,
            ..DdpmConfig::diffusion_policy()
        };
        let schedule = DdpmScheduler::new(ddpm.clone())
            .map_err(err)?
            .schedule()
            .clone();
        let mut ddim = DdimScheduler::new(DdimConfig::from(&ddpm)).map_err(err)?;
        ddim.set_timesteps(self.inference_steps).map_err(err)?;
        let steps = ddim
            .timesteps()
            .iter()
            .map(|&t| ddim.step_coefficients(t, 0.0))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let flow = FlowMatching::new(FlowMatchingConfig {
            num_inference_steps: self.inference_steps,
            time_sampling: self.flow_time_sampling,
            ..FlowMatchingConfig::default()
        })
        .map_err(err)?;
        Ok(NoiseProcess {
            objective: self.objective,
            schedule,
            ddim_steps: steps,
            flow,
            time_scale: self.train_timesteps as f32,
        })
    }

    /// Build with seeded parameters (panics on an invalid config: call
    /// [`DiffusionPolicyConfig::validate`] first on user input).
    pub fn init(&self, init: &mut Init) -> DiffusionPolicy {
        if let Err(e) = self.validate() {
            panic!("{e}");
        }
        let mut cin = self.image_input_shape()[0];
        let (k, p) = (self.cnn_kernel, self.cnn_kernel / 2);
        let mut convs = Vec::with_capacity(self.cnn_strides.len());
        let mut norms = Vec::with_capacity(self.cnn_strides.len());
        for &s in &self.cnn_strides {
            convs.push(
                init.conv2d(
                    Conv2dConfig::new([cin, self.cnn_channels], [k, k])
                        .with_stride([s, s])
                        .with_padding(PaddingConfig2d::Explicit(p, p, p, p)),
                ),
            );
            norms.push(init.group_norm(self.groups.min(self.cnn_channels), self.cnn_channels));
            cin = self.cnn_channels;
        }
        let cnn = KeypointEncoder {
            convs,
            norms,
            head: init.conv2d(Conv2dConfig::new([cin, self.keypoints], [1, 1])),
            log_gain: init.constant([self.keypoints], KEYPOINT_GAIN_INIT.ln()),
        };
        let instruction = (self.n_instructions > 0)
            .then(|| init.normal([self.n_instructions, self.instruction_dim], 0.02));
        DiffusionPolicy {
            encoder: ObsEncoder {
                cnn,
                instruction,
                keypoints: self.keypoints,
                state_dim: self.state_dim,
            },
            unet: self.init_unet(init),
        }
    }

    fn init_unet(&self, init: &mut Init) -> ConditionalUnet1d {
        let d = self.step_embed_dim;
        let cond = d + self.cond_dim();
        let res = |init: &mut Init, cin: usize, cout: usize| {
            CondRes1dConfig::new(cin, cout, cond)
                .with_kernel_size(self.kernel_size)
                .with_groups(self.groups)
                .init(init)
        };
        let dims = &self.down_dims;
        let n = dims.len();
        let mut down = Vec::with_capacity(n);
        let mut cin = self.action_dim;
        for (i, &c) in dims.iter().enumerate() {
            down.push(DownLevel {
                res1: res(init, cin, c),
                res2: res(init, c, c),
                // Chi: Conv1d(dim, dim, 3, stride 2, padding 1); none at the deepest level.
                down: (i + 1 < n).then(|| {
                    init.conv1d(
                        Conv1dConfig::new(c, c, 3)
                            .with_stride(2)
                            .with_padding(PaddingConfig1d::Explicit(1, 1)),
                    )
                }),
            });
            cin = c;
        }
        let deep = dims[n - 1];
        let mid = vec![res(init, deep, deep), res(init, deep, deep)];
        // Up levels walk the widths back: (d_{i+1} → d_i) for i = n−2 … 0, each doubling the
        // length with ConvTranspose1d(dim, dim, 4, stride 2, padding 1).
        let mut up = Vec::with_capacity(n - 1);
        for i in (0..n - 1).rev() {
            let (lo, hi) = (dims[i], dims[i + 1]);
            up.push(UpLevel {
                res1: res(init, 2 * hi, lo),
                res2: res(init, lo, lo),
                up: conv_transpose1d(init, lo),
            });
        }
        let p = self.kernel_size / 2;
        let d0 = dims[0];
        ConditionalUnet1d {
            step_mlp1: init.linear(d, 4 * d, true),
            step_mlp2: init.linear(4 * d, d, true),
            down,
            mid,
            up,
            final_block: Conv1dBlock {
                conv: init.conv1d(
                    Conv1dConfig::new(d0, d0, self.kernel_size)
                        .with_padding(PaddingConfig1d::Explicit(p, p)),
                ),
                norm: init.group_norm(self.groups, d0),
            },
            final_conv: init.conv1d(Conv1dConfig::new(d0, self.action_dim, 1)),
            step_embed_dim: d,
        }
    }
}

/// `ConvTranspose1d(c, c, 4, stride 2, padding 1)` with PyTorch's default bounds
/// (`±1/sqrt(fan_in)`, fan_in = `c·4` from the weight's second axis), seeded.
fn conv_transpose1d(init: &mut Init, c: usize) -> ConvTranspose1d {
    let mut m = ConvTranspose1dConfig::new([c, c], 4)
        .with_stride(2)
        .with_padding(1)
        .init(&init.device);
    let b = 1.0 / ((c * 4) as f64).sqrt();
    m.weight = init.uniform([c, c, 4], b);
    m.bias = Some(init.uniform([c], b));
    m
}

/// Append one frame as the network's image input: the `crop × crop` window at `(ox, oy)` of
/// the square RGB (HWC) image `img` of side `image_size`, scaled to `[−1, 1]` and
/// pixel-unshuffled by `f`: channel `(c·f + dy)·f + dx` at `(y, x)` holds pixel
/// `(y·f + dy, x·f + dx)` of colour `c` — a `[3·f², crop/f, crop/f]` block (CHW). Done on the
/// host because the tensor permute that would do it costs a third of the encoder's forward on
/// the CPU.
pub fn image_input(
    dst: &mut Vec<f32>,
    img: &[u8],
    c: &DiffusionPolicyConfig,
    (ox, oy): (usize, usize),
) {
    let (size, f) = (c.image_size, c.pixel_unshuffle.max(1));
    let side = c.crop_size / f;
    for ch in 0..3 {
        for dy in 0..f {
            for dx in 0..f {
                for y in 0..side {
                    let row = (oy + y * f + dy) * size + ox + dx;
                    for x in 0..side {
                        let v = img[(row + x * f) * 3 + ch];
                        dst.push(v as f32 * (2.0 / 255.0) - 1.0);
                    }
                }
            }
        }
    }
}

impl DiffusionPolicyConfig {
    /// The shape of one frame of network input: `[3·f², crop/f, crop/f]` for pixels (see
    /// [`image_input`]), `[C, grid, grid]` for encoder features.
    pub fn image_input_shape(&self) -> [usize; 3] {
        match self.vision {
            Vision::Pixels => {
                let f = self.pixel_unshuffle.max(1);
                [3 * f * f, self.crop_size / f, self.crop_size / f]
            }
            Vision::EncoderFeatures { channels, grid } => [channels, grid, grid],
        }
    }

    /// Whether the frames go through the frozen encoder (then [`image_input`] is not used).
    pub fn reads_features(&self) -> bool {
        matches!(self.vision, Vision::EncoderFeatures { .. })
    }
}

/// Initial inverse temperature of the spatial softmax (see [`KeypointEncoder`]).
pub const KEYPOINT_GAIN_INIT: f32 = 4.0;

/// The keypoint CNN of Levine et al. (2016) as Diffusion Policy's encoders use it: 3×3
/// convolutions, each followed by GroupNorm (Chi replaces BatchNorm by GroupNorm) and ReLU,
/// a 1×1 convolution to K maps, each map scaled by a learned inverse temperature
/// (robomimic's `SpatialSoftmax`), then the spatial softmax (expected `(x, y)` in `[−1, 1]`).
///
/// `reset_nn`'s plain [`reset_nn::blocks::KeypointCnn`] has neither the norms nor the
/// temperature; with PyTorch's default initialisation its activations shrink layer by layer,
/// so its softmax starts uniform — the keypoints of 20 different frames agreed to 10⁻³ at
/// initialisation and still moved under 1 cm after training, and the policy could not see
/// where the carrot was. Normalised features and a temperature of 4 give informative
/// keypoints from the first step.
#[derive(Module, Debug)]
pub struct KeypointEncoder {
    /// `cnn_kernel`² convolutions (strides from the config).
    pub convs: Vec<Conv2d>,
    /// One GroupNorm after each convolution.
    pub norms: Vec<GroupNorm>,
    /// 1×1 convolution to K maps.
    pub head: Conv2d,
    /// `ln` of each map's inverse temperature, `[K]`.
    pub log_gain: Param<Tensor<1>>,
}

impl KeypointEncoder {
    /// Shapes: `img [N, C, H, W]` → keypoints `[N, K, 2]` in `[−1, 1]`.
    pub fn forward(&self, img: Tensor<4>) -> Tensor<3> {
        let mut x = img;
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            x = relu(group_norm(conv2d(x, conv), norm));
        }
        let maps = conv2d(x, &self.head);
        let k = maps.dims()[1];
        let gain = self.log_gain.val().exp().reshape([1, k, 1, 1]);
        spatial_softmax(maps * gain)
    }
}

/// The observation encoder: keypoints of every frame, the normalised state, and the
/// instruction embedding, flattened into one global condition.
#[derive(Module, Debug)]
pub struct ObsEncoder {
    /// Image → K keypoints (spatial softmax), shared over the history.
    pub cnn: KeypointEncoder,
    /// One learned embedding per instruction (multi-task), `[n, E]`.
    pub instruction: Option<Param<Tensor<2>>>,
    keypoints: usize,
    state_dim: usize,
}

impl ObsEncoder {
    /// Shapes: `images [B, To, 3·f², H/f, W/f]` (frames laid out by [`image_input`]: in
    /// `[−1, 1]`, pixel-unshuffled by `f = pixel_unshuffle`; with [`Vision::EncoderFeatures`]
    /// the encoder's grids `[B, To, C, G, G]` instead), `state [B, To, S]`
    /// (normalised), `instruction [B]` (ids; required when the encoder has an embedding) →
    /// `[B, cond_dim]`.
    pub fn forward(
        &self,
        images: Tensor<5>,
        state: Tensor<3>,
        instruction: Option<Tensor<1, Int>>,
    ) -> Tensor<2> {
        let [b, t, c, h, w] = images.dims();
        let k = self.keypoints;
        let x = images.reshape([b * t, c, h, w]);
        let kp = self.cnn.forward(x).reshape([b, t, 2 * k]);
        let per_step = Tensor::cat(vec![kp, state], 2); // [B, To, 2K + S]
        let flat = per_step.reshape([b, t * (2 * k + self.state_dim)]);
        match (&self.instruction, instruction) {
            (Some(table), Some(ids)) => Tensor::cat(vec![flat, table.val().select(0, ids)], 1),
            (Some(table), None) => {
                // Unknown instruction: the mean embedding (never reached from the policy
                // runner, which always passes one; keeps the width right).
                let e = table.val().mean_dim(0).repeat_dim(0, b);
                Tensor::cat(vec![flat, e], 1)
            }
            (None, _) => flat,
        }
    }
}

/// One down level: two conditional residual blocks, then a stride-2 convolution.
#[derive(Module, Debug)]
pub struct DownLevel {
    /// `[B, Cin, L] → [B, C, L]`.
    pub res1: ConditionalResidualBlock1d,
    /// `[B, C, L] → [B, C, L]`.
    pub res2: ConditionalResidualBlock1d,
    /// `[B, C, L] → [B, C, L/2]` (absent at the deepest level).
    pub down: Option<Conv1d>,
}

/// One up level: skip concatenation, two conditional residual blocks, a transposed
/// convolution.
#[derive(Module, Debug)]
pub struct UpLevel {
    /// `[B, 2·C_hi, L] → [B, C_lo, L]`.
    pub res1: ConditionalResidualBlock1d,
    /// `[B, C_lo, L] → [B, C_lo, L]`.
    pub res2: ConditionalResidualBlock1d,
    /// `[B, C_lo, L] → [B, C_lo, 2L]`.
    pub up: ConvTranspose1d,
}

/// Chi et al.'s conditional 1-D UNet (see the module docs).
#[derive(Module, Debug)]
pub struct ConditionalUnet1d {
    /// Time embedding MLP, `d → 4d`.
    pub step_mlp1: Linear,
    /// `4d → d`.
    pub step_mlp2: Linear,
    /// Down levels, shallow to deep.
    pub down: Vec<DownLevel>,
    /// Two residual blocks at the deepest width.
    pub mid: Vec<ConditionalResidualBlock1d>,
    /// Up levels, deep to shallow.
    pub up: Vec<UpLevel>,
    /// Conv → GroupNorm → Mish at the first width.
    pub final_block: Conv1dBlock,
    /// 1×1 convolution to the action width.
    pub final_conv: Conv1d,
    step_embed_dim: usize,
}

/// Chi's `SinusoidalPosEmb`: `[sin(t·f_0..f_{h−1}), cos(t·f_0..f_{h−1})]` with
/// `f_j = exp(−ln(10⁴)·j/(h − 1))`, `h = dim/2`. Computed on the host (time is data, never a
/// parameter). Shapes: `times [B]` → `[B, dim]`.
pub fn time_embedding(times: &[f32], dim: usize, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let scale = (10_000f64).ln() / (half.max(2) - 1) as f64;
    let mut v = Vec::with_capacity(times.len() * dim);
    for &t in times {
        let row: Vec<f64> = (0..half)
            .map(|j| t as f64 * (-(j as f64) * scale).exp())
            .collect();
        v.extend(row.iter().map(|a| a.sin() as f32));
        v.extend(row.iter().map(|a| a.cos() as f32));
    }
    Tensor::from_data(TensorData::new(v, [times.len(), 2 * half]), device)
}

impl ConditionalUnet1d {
    /// Shapes: `x [B, Tp, A]`, `times [B]` (model time: the DDPM step, or flow time × 100),
    /// `cond [B, C]` → `[B, Tp, A]` (ε or velocity).
    pub fn forward(&self, x: Tensor<3>, times: &[f32], cond: Tensor<2>) -> Tensor<3> {
        let dev = x.device();
        let emb = time_embedding(times, self.step_embed_dim, &dev);
        let emb = self.step_mlp2.forward(mish(self.step_mlp1.forward(emb)));
        let g = Tensor::cat(vec![emb, cond], 1); // [B, d + C]
        let mut x = x.swap_dims(1, 2); // [B, A, Tp]: channels first for the convolutions
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.res1.forward(x, g.clone());
            x = level.res2.forward(x, g.clone());
            skips.push(x.clone());
            if let Some(down) = &level.down {
                x = conv1d(x, down);
            }
        }
        for block in &self.mid {
            x = block.forward(x, g.clone());
        }
        for level in &self.up {
            // The deepest skip first; the shallowest one is never used (as in Chi's code).
            let skip = skips.pop().unwrap_or_else(|| x.clone());
            x = Tensor::cat(vec![x, skip], 1);
            x = level.res1.forward(x, g.clone());
            x = level.res2.forward(x, g.clone());
            x = level.up.forward(x);
        }
        let y = conv1d(self.final_block.forward(x), &self.final_conv);
        y.swap_dims(1, 2)
    }
}

/// The observation encoder and the noise model, trained end to end.
#[derive(Module, Debug)]
pub struct DiffusionPolicy {
    /// Observations → global condition.
    pub encoder: ObsEncoder,
    /// Noise (or velocity) model.
    pub unet: ConditionalUnet1d,
}

/// The random draws of one training batch: noise, times and the path coefficients.
#[derive(Debug, Clone)]
pub struct TrainingDraw {
    /// ε, `[B · Tp · A]` row-major.
    pub noise: Vec<f32>,
    /// The network's time input per sample (DDPM step, or flow time × 100).
    pub model_times: Vec<f32>,
    /// `x_t = a·x₀ + b·ε` per sample.
    pub a: Vec<f32>,
    /// See `a`.
    pub b: Vec<f32>,
}

/// The objective's schedulers (all numbers from `reset-diffusion`).
#[derive(Debug, Clone)]
pub struct NoiseProcess {
    /// DDPM or flow matching.
    pub objective: Objective,
    /// DDPM training schedule.
    pub schedule: NoiseSchedule,
    /// The DDIM steps at inference, in order (η = 0).
    pub ddim_steps: Vec<StepCoefficients>,
    /// Flow matching (time sampling, Euler steps).
    pub flow: FlowMatching,
    /// Flow time → network time.
    pub time_scale: f32,
}

impl NoiseProcess {
    /// Draw noise and times for `batch` sequences of `len` values each.
    pub fn draw(&self, rng: &mut SplitMix64, batch: usize, len: usize) -> TrainingDraw {
        let noise: Vec<f32> = rng.gaussian_vec(batch * len);
        let (mut model_times, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..batch {
            match self.objective {
                Objective::Ddpm => {
                    let t = reset_diffusion::uniform_timestep(
                        rng.next_f64(),
                        self.schedule.num_train_timesteps(),
                    );
                    // In range by construction.
                    let (ca, cb) = self
                        .schedule
                        .add_noise_coefficients(t)
                        .unwrap_or((1.0, 0.0));
                    model_times.push(t as f32);
                    a.push(ca as f32);
                    b.push(cb as f32);
                }
                Objective::FlowMatching => {
                    let t = self.flow.time_from_uniform(rng.next_f64());
                    let (ca, cb) =
                        FlowMatching::interpolation_coefficients(t).unwrap_or((1.0, 0.0));
                    model_times.push(t as f32 * self.time_scale);
                    a.push(ca as f32);
                    b.push(cb as f32);
                }
            }
        }
        TrainingDraw {
            noise,
            model_times,
            a,
            b,
        }
    }
}

fn per_sample(v: &[f32], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len(), 1, 1]), device)
}

impl DiffusionPolicy {
    /// Shapes: see [`ObsEncoder::forward`] → `[B, cond_dim]`.
    pub fn encode(
        &self,
        images: Tensor<5>,
        state: Tensor<3>,
        instruction: Option<Tensor<1, Int>>,
    ) -> Tensor<2> {
        self.encoder.forward(images, state, instruction)
    }

    /// The training loss: MSE between the network's output on the noised actions and the
    /// objective's target (ε for DDPM, `ε − x₀` for flow matching).
    ///
    /// Shapes: `cond [B, C]`, `actions [B, Tp, A]` (normalised) → `[1]`.
    pub fn loss(
        &self,
        process: &NoiseProcess,
        cond: Tensor<2>,
        actions: Tensor<3>,
        draw: &TrainingDraw,
    ) -> Tensor<1> {
        let dev = actions.device();
        let shape = actions.dims();
        let noise = Tensor::<3>::from_data(TensorData::new(draw.noise.clone(), shape), &dev);
        let a = per_sample(&draw.a, &dev);
        let b = per_sample(&draw.b, &dev);
        let x_t = actions.clone() * a + noise.clone() * b;
        let out = self.unet.forward(x_t, &draw.model_times, cond);
        let target = match process.objective {
            Objective::Ddpm => noise,
            Objective::FlowMatching => noise - actions,
        };
        (out - target).powf_scalar(2.0).mean()
    }

    /// Sample action sequences from `noise` (standard normal, `[B, Tp, A]`) given the
    /// condition `cond [B, C]`: DDIM (η = 0) for DDPM, Euler for flow matching. Returns the
    /// normalised actions `[B, Tp, A]` (DDPM's x̂₀ is clipped to `[−1, 1]` at every step).
    pub fn sample(&self, process: &NoiseProcess, cond: Tensor<2>, noise: Tensor<3>) -> Tensor<3> {
        let b = noise.dims()[0];
        let mut x = noise;
        match process.objective {
            Objective::Ddpm => {
                for c in &process.ddim_steps {
                    let m = self
                        .unet
                        .forward(x.clone(), &vec![c.timestep as f32; b], cond.clone());
                    let p = &c.prediction;
                    let mut x0 = x.clone().mul_scalar(p.x0_from_sample)
                        + m.clone().mul_scalar(p.x0_from_model);
                    let eps =
                        x.clone().mul_scalar(p.eps_from_sample) + m.mul_scalar(p.eps_from_model);
                    if let Some(r) = c.clip {
                        x0 = x0.clamp(-r, r);
                    }
                    x = x0.mul_scalar(c.prev_from_x0)
                        + x.mul_scalar(c.prev_from_sample)
                        + eps.mul_scalar(c.prev_from_eps);
                }
                x
            }
            Objective::FlowMatching => {
                let dt = process.flow.dt();
                for t in process.flow.timesteps() {
                    let tm = vec![t as f32 * process.time_scale; b];
                    let v = self.unet.forward(x.clone(), &tm, cond.clone());
                    x = x + v.mul_scalar(dt);
                }
                x
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> DiffusionPolicyConfig {
        DiffusionPolicyConfig {
            image_size: 24,
            crop_size: 20,
            cnn_channels: 8,
            cnn_strides: vec![2, 1],
            keypoints: 4,
            step_embed_dim: 16,
            down_dims: vec![16, 32],
            pred_horizon: 8,
            act_horizon: 4,
            ..DiffusionPolicyConfig::cpu()
        }
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap_or_default()
    }

    fn inputs(c: &DiffusionPolicyConfig, b: usize, dev: &Device) -> (Tensor<5>, Tensor<3>) {
        let mut r = SplitMix64::new(3);
        let [ci, h, w] = c.image_input_shape();
        let n = b * c.obs_horizon * ci * h * w;
        let img: Vec<f32> = (0..n).map(|_| 2.0 * r.next_f64() as f32 - 1.0).collect();
        let st: Vec<f32> = r.gaussian_vec(b * c.obs_horizon * c.state_dim);
        (
            Tensor::from_data(TensorData::new(img, [b, c.obs_horizon, ci, h, w]), dev),
            Tensor::from_data(TensorData::new(st, [b, c.obs_horizon, c.state_dim]), dev),
        )
    }

    #[test]
    fn presets_validate_and_shapes_hold() {
        for c in [
            DiffusionPolicyConfig::cpu(),
            DiffusionPolicyConfig::chi(),
            DiffusionPolicyConfig::reset_paper(),
            DiffusionPolicyConfig::cpu_features(),
        ] {
            c.validate().unwrap();
            c.process().unwrap();
        }
        // An odd horizon cannot be halved by the UNet's one down-sampling level.
        let bad = DiffusionPolicyConfig {
            pred_horizon: 9,
            ..DiffusionPolicyConfig::cpu()
        };
        assert!(bad.validate().unwrap_err().0.contains("divisible"));
        // A zero-width UNet level is refused (0 is a multiple of every group count).
        for widths in [vec![0, 64], vec![60, 128]] {
            let bad = DiffusionPolicyConfig {
                down_dims: widths,
                ..DiffusionPolicyConfig::cpu_features()
            };
            assert!(bad.validate().unwrap_err().0.contains("positive multiple"));
        }

        let dev = Device::flex();
        for (c, n_instr) in [(tiny(), 0), (DiffusionPolicyConfig::reset_paper(), 3)] {
            let c = DiffusionPolicyConfig {
                n_instructions: n_instr,
                ..c
            };
            let m = c.init(&mut Init::new(&dev, 1));
            let b = 2;
            let (img, st) = inputs(&c, b, &dev);
            let ids = (n_instr > 0)
                .then(|| Tensor::<1, Int>::from_data(TensorData::new(vec![0i64, 2], [2]), &dev));
            let cond = m.encode(img, st, ids);
            assert_eq!(cond.dims(), [b, c.cond_dim()]);
            let x = Tensor::<3>::zeros([b, c.pred_horizon, c.action_dim], &dev);
            let y = m.unet.forward(x, &[3.0, 50.0], cond);
            assert_eq!(y.dims(), [b, c.pred_horizon, c.action_dim]);
        }
    }

    #[test]
    fn time_embedding_is_chis_formula() {
        let dev = Device::flex();
        let e = values(time_embedding(&[0.0, 7.0], 8, &dev));
        assert_eq!(&e[..8], &[0., 0., 0., 0., 1., 1., 1., 1.]);
        let f2 = (-(10_000f64.ln()) * 2.0 / 3.0).exp();
        assert!((e[8 + 2] as f64 - (7.0 * f2).sin()).abs() < 1e-6);
        assert!((e[8 + 6] as f64 - (7.0 * f2).cos()).abs() < 1e-6);
    }

    fn overfit(objective: Objective) {
        let dev = Device::flex().autodiff();
        let c = tiny().with_objective(objective);
        let process = c.process().unwrap();
        let mut m = c.init(&mut Init::new(&dev, 2));
        let b = 8;
        let (img, st) = inputs(&c, b, &dev);
        let mut r = SplitMix64::new(9);
        // Smooth target trajectories in [−1, 1].
        let acts: Vec<f32> = (0..b * c.pred_horizon * c.action_dim)
            .map(|i| ((i as f32) * 0.37).sin() * 0.8)
            .collect();
        let acts = Tensor::<3>::from_data(
            TensorData::new(acts, [b, c.pred_horizon, c.action_dim]),
            &dev,
        );
        let mut optim = reset_nn::train::adamw(0.0);
        let len = c.pred_horizon * c.action_dim;
        // The same draw every step isolates fitting from the noise of the objective.
        let draw = process.draw(&mut r, b, len);
        let loss_of = |m: &DiffusionPolicy| {
            let cond = m.encode(img.clone(), st.clone(), None);
            m.loss(&process, cond, acts.clone(), &draw)
        };
        let first: f32 = loss_of(&m).into_scalar();
        for step in 0..40 {
            let loss = loss_of(&m);
            m = reset_nn::train::train_step(m, &mut optim, loss, 3e-3, Some(1.0), step)
                .unwrap()
                .0;
        }
        let last: f32 = loss_of(&m).into_scalar();
        assert!(last < 0.3 * first, "{objective}: {first} → {last}");
    }

    #[test]
    fn ddpm_overfits_a_fixed_batch() {
        overfit(Objective::Ddpm);
    }

    #[test]
    fn flow_matching_overfits_a_fixed_batch() {
        overfit(Objective::FlowMatching);
    }

    #[test]
    fn sampling_is_deterministic_given_the_noise_seed() {
        let dev = Device::flex();
        for objective in [Objective::Ddpm, Objective::FlowMatching] {
            let c = tiny().with_objective(objective);
            let process = c.process().unwrap();
            let m = c.init(&mut Init::new(&dev, 4));
            let (img, st) = inputs(&c, 1, &dev);
            let run = |seed: u64| {
                let cond = m.encode(img.clone(), st.clone(), None);
                let n: Vec<f32> = SplitMix64::new(seed).gaussian_vec(c.pred_horizon * c.action_dim);
                let noise = Tensor::<3>::from_data(
                    TensorData::new(n, [1, c.pred_horizon, c.action_dim]),
                    &dev,
                );
                values(m.sample(&process, cond, noise))
            };
            let (a, b, other) = (run(11), run(11), run(12));
            assert_eq!(a, b, "{objective}: same seed, same actions");
            assert_ne!(a, other, "{objective}: another seed, other actions");
            assert!(a.iter().all(|v| v.is_finite()));
            if objective == Objective::Ddpm {
                // DDIM's last step lands on the clipped x̂₀.
                assert!(a.iter().all(|v| v.abs() <= 1.0 + 1e-5));
            }
        }
    }
}
