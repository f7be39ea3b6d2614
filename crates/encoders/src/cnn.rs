//! The default encoder: a small CNN trained on simulator frames with a supervised pretext
//! task, so the project needs no downloaded weights.
//!
//! Architecture (for the simulator's 224×224 frames):
//!
//! ```text
//! [B,3,224,224] ─ (x−0.5)/0.25 ─ conv 4×4/4 → 24 ─ ReLU ─ conv 3×3/2 → 48 ─ ReLU
//!   ─ conv 3×3 → 64 ─ ReLU ─ conv 3×3 dilation 2 → 64 ─ ReLU ─ conv 1×1 → C   [B,C,28,28]
//!   ─ bilinear resize to 20×20 ─ LayerNorm(C)                                [B,20,20,C]
//! ```
//!
//! Receptive field 60 px; about 2.5 ms per frame on 2 cores. The pretext task is per-cell
//! classification of what the camera sees in each of the 20×20 cells (the fraction of its
//! pixels showing the table, the manipulator, or each object kind, from the simulator's
//! object-id buffer), through a linear head on the normalised features, so the features are
//! semantic and position-precise; optionally the head also regresses, per cell,
//! the orientation `(cos 2θ, sin 2θ)` of the elongated object covering it. The head is kept in the checkpoint (it doubles as a
//! semantic probe) but is not part of the encoder's output.
//!
//! This module knows nothing of the simulator: [`PretextData`] holds frames and targets as
//! plain arrays; `reset-il encoder train` builds them from the simulator.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::activation::{log_softmax, relu};
use serde::{Deserialize, Serialize};

use crate::encoder::{check_frames, frames_from_rgb8, resize_grid, to_host, Encoder};
use crate::error::{EncoderError, Result};
use crate::hash::tensors_hash;

/// Where the default encoder's weights are cached (its JSON description lies beside it).
pub const DEFAULT_ENCODER_PATH: &str = "out/cache/encoders/sim-cnn-v1.safetensors";

/// The CNN's shape. Serialised next to the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimCnnConfig {
    /// Encoder name (cache key component).
    pub name: String,
    /// Input side the grid is defined for (224).
    pub image_size: usize,
    /// Output grid side for `image_size` inputs (20).
    pub grid: usize,
    /// Widths of the stem, the stride-2 conv and the two stride-1 convs.
    pub widths: [usize; 3],
    /// Output channels `C`.
    pub channels: usize,
    /// Pretext classes (head outputs).
    pub classes: usize,
    /// Whether the head also regresses per-cell object orientation `(cos 2θ, sin 2θ)`.
    #[serde(default)]
    pub orientation: bool,
}

impl Default for SimCnnConfig {
    fn default() -> Self {
        Self {
            name: "sim-cnn-v1".into(),
            image_size: 224,
            grid: 20,
            widths: [24, 48, 64],
            channels: 48,
            classes: 15,
            orientation: false,
        }
    }
}

impl SimCnnConfig {
    /// Head outputs: the classes, plus 2 with orientation.
    pub fn head_outputs(&self) -> usize {
        self.classes + if self.orientation { 2 } else { 0 }
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, message: &str| EncoderError::Config {
            path: path.to_path_buf(),
            field: field.into(),
            message: message.into(),
        };
        if self.image_size < 16 || self.grid == 0 || self.grid > self.image_size {
            return Err(bad(
                "grid",
                "need image_size ≥ 16 and 1 ≤ grid ≤ image_size",
            ));
        }
        if self.widths.contains(&0) || self.channels == 0 || self.classes == 0 {
            return Err(bad(
                "widths",
                "widths, channels and classes must be positive",
            ));
        }
        Ok(())
    }
}

/// Frames and per-cell targets for the pretext task.
#[derive(Debug, Clone)]
pub struct PretextData {
    /// `n` frames of `image_size`² pixels, RGB bytes, row-major.
    pub rgb: Vec<u8>,
    /// `n × grid × grid × classes` class fractions per cell (each cell sums to 1).
    pub targets: Vec<f32>,
    pub n: usize,
    pub image_size: usize,
    pub grid: usize,
    pub classes: usize,
    /// Optional `n × grid × grid × 3` orientation targets per cell: `(cos 2θ, sin 2θ, weight)`
    /// of the elongated object seen there, the weight (in `[0, 1]`, 0 where no elongated
    /// object is seen) scaling its loss.
    pub orientation: Option<Vec<f32>>,
}

impl PretextData {
    /// Check the sizes and that every cell's targets form a distribution.
    pub fn new(
        rgb: Vec<u8>,
        targets: Vec<f32>,
        [n, image_size, grid, classes]: [usize; 4],
    ) -> Result<Self> {
        if n == 0 {
            return Err(EncoderError::TrainingData("no frames".into()));
        }
        if rgb.len() != n * image_size * image_size * 3 {
            return Err(EncoderError::TrainingData(format!(
                "{} RGB bytes for {n} frames of {image_size}²×3",
                rgb.len()
            )));
        }
        if targets.len() != n * grid * grid * classes {
            return Err(EncoderError::TrainingData(format!(
                "{} target values for {n}×{grid}×{grid}×{classes}",
                targets.len()
            )));
        }
        for (i, cell) in targets.chunks_exact(classes).enumerate() {
            let s: f32 = cell.iter().sum();
            if cell.iter().any(|v| !v.is_finite() || *v < 0.0) || (s - 1.0).abs() > 1e-3 {
                return Err(EncoderError::TrainingData(format!(
                    "cell {i}: targets {cell:?} are not a distribution"
                )));
            }
        }
        Ok(Self {
            rgb,
            targets,
            n,
            image_size,
            grid,
            classes,
            orientation: None,
        })
    }

    /// Add orientation targets (`n × grid × grid × 3`, see [`PretextData::orientation`]).
    pub fn with_orientation(mut self, orientation: Vec<f32>) -> Result<Self> {
        if orientation.len() != self.n * self.grid * self.grid * 3 {
            return Err(EncoderError::TrainingData(format!(
                "{} orientation values for {}×{}×{}×3",
                orientation.len(),
                self.n,
                self.grid,
                self.grid
            )));
        }
        if orientation
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 1.0 + 1e-4)
        {
            return Err(EncoderError::TrainingData(
                "orientation targets must be finite, in [-1, 1]".into(),
            ));
        }
        self.orientation = Some(orientation);
        Ok(self)
    }

    fn frame_bytes(&self) -> usize {
        self.image_size * self.image_size * 3
    }

    fn cell_values(&self) -> usize {
        self.grid * self.grid * self.classes
    }

    /// Frames `idx` as `[k, 3, S, S]`, their class targets `[k, G, G, K]` and orientation
    /// targets `[k, G, G, 3]` (when present).
    fn batch(&self, idx: &[usize], device: &Device) -> Result<Batch> {
        let (fb, cv) = (self.frame_bytes(), self.cell_values());
        let ov = self.grid * self.grid * 3;
        let mut rgb = Vec::with_capacity(idx.len() * fb);
        let mut t = Vec::with_capacity(idx.len() * cv);
        let mut o = Vec::new();
        for &i in idx {
            rgb.extend_from_slice(&self.rgb[i * fb..(i + 1) * fb]);
            t.extend_from_slice(&self.targets[i * cv..(i + 1) * cv]);
            if let Some(or) = &self.orientation {
                o.extend_from_slice(&or[i * ov..(i + 1) * ov]);
            }
        }
        let orientation = self.orientation.as_ref().map(|_| {
            Tensor::from_data(
                TensorData::new(o, [idx.len(), self.grid, self.grid, 3]),
                device,
            )
        });
        let x = frames_from_rgb8(&rgb, idx.len(), self.image_size, self.image_size, device)?;
        let t = Tensor::from_data(
            TensorData::new(t, [idx.len(), self.grid, self.grid, self.classes]),
            device,
        );
        Ok(Batch { x, t, orientation })
    }
}

struct Batch {
    x: Tensor<4>,
    t: Tensor<4>,
    orientation: Option<Tensor<4>>,
}

/// SplitMix64: the seeded generator of initial weights and shuffles.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x5EED_CAFE_F00D_D00D)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            v.swap(i, self.below(i + 1));
        }
    }
}

/// The network (features and pretext head).
#[derive(Module, Debug)]
pub struct SimCnn {
    stem: Conv2d,
    down: Conv2d,
    mid: Conv2d,
    wide: Conv2d,
    proj: Conv2d,
    norm: LayerNorm,
    head: Linear,
}

fn uniform(rng: &mut SplitMix64, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| (2.0 * rng.unit() - 1.0) * bound).collect()
}

/// A conv with Kaiming-uniform weights from `rng` (bias 0): deterministic whatever burn's RNG.
fn conv(
    rng: &mut SplitMix64,
    [cin, cout]: [usize; 2],
    k: usize,
    stride: usize,
    dilation: usize,
    gain: f32,
    device: &Device,
) -> Conv2d {
    let pad = dilation * (k - 1) / 2;
    let pad = if stride == k { 0 } else { pad };
    let mut c = Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .init(device);
    let fan_in = cin * k * k;
    let w = uniform(rng, cout * fan_in, gain * (3.0 / fan_in as f32).sqrt());
    c.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(w, [cout, cin, k, k]),
        device,
    ));
    c.bias = Some(Param::from_tensor(Tensor::zeros([cout], device)));
    c
}

impl SimCnn {
    /// A freshly initialised network; same `seed` ⇒ same weights.
    pub fn new(config: &SimCnnConfig, seed: u64, device: &Device) -> Self {
        let mut rng = SplitMix64::new(seed);
        let [w1, w2, w3] = config.widths;
        let relu_gain = 2f32.sqrt();
        let outputs = config.head_outputs();
        let mut head = LinearConfig::new(config.channels, outputs).init(device);
        let hw = uniform(
            &mut rng,
            config.channels * outputs,
            (3.0 / config.channels as f32).sqrt(),
        );
        head.weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(hw, [config.channels, outputs]),
            device,
        ));
        head.bias = Some(Param::from_tensor(Tensor::zeros([outputs], device)));
        Self {
            stem: conv(&mut rng, [3, w1], 4, 4, 1, relu_gain, device),
            down: conv(&mut rng, [w1, w2], 3, 2, 1, relu_gain, device),
            mid: conv(&mut rng, [w2, w3], 3, 1, 1, relu_gain, device),
            wide: conv(&mut rng, [w3, w3], 3, 1, 2, relu_gain, device),
            proj: conv(&mut rng, [w3, config.channels], 1, 1, 1, 1.0, device),
            norm: LayerNormConfig::new(config.channels).init(device),
            head,
        }
    }

    /// Normalised features.
    ///
    /// - `frames`: `[B, 3, H, W]` RGB in `[0, 1]` (H, W ≥ 16)
    /// - returns: `[B, grid[0], grid[1], C]`
    pub fn features(&self, frames: Tensor<4>, grid: [usize; 2]) -> Tensor<4> {
        let x = (frames - 0.5) * 4.0;
        let x = relu(self.stem.forward(x));
        let x = relu(self.down.forward(x));
        let x = relu(self.mid.forward(x));
        let x = relu(self.wide.forward(x));
        let x = self.proj.forward(x).permute([0, 2, 3, 1]);
        self.norm.forward(resize_grid(x, grid))
    }

    /// Pretext head per cell: class logits, then (with orientation) `(cos 2θ, sin 2θ)`.
    ///
    /// - `features`: `[B, G_h, G_w, C]` (from [`SimCnn::features`])
    /// - returns: `[B, G_h, G_w, classes (+ 2)]`
    pub fn logits(&self, features: Tensor<4>) -> Tensor<4> {
        self.head.forward(features)
    }
}

/// Training settings of the pretext task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub seed: u64,
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Linear warm-up steps before the cosine decay.
    pub warmup: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            steps: 260,
            batch: 24,
            lr: 3e-3,
            weight_decay: 1e-4,
            warmup: 20,
        }
    }
}

/// Pretext scores on a data set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PretextScores {
    /// Mean soft cross-entropy per cell.
    pub loss: f32,
    /// Cells whose predicted majority class is the true majority class.
    pub accuracy: f32,
    /// The same over cells whose true majority is not class 0 (the table).
    pub object_accuracy: f32,
    /// Mean orientation error (degrees, modulo 180°) over cells at least half covered by an
    /// elongated object, when the head regresses orientation.
    pub orientation_error_deg: Option<f32>,
    pub orientation_cells: usize,
    pub cells: usize,
}

/// What training did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub options: TrainOptions,
    pub train_frames: usize,
    pub held_out_frames: usize,
    pub first_loss: f32,
    pub final_loss: f32,
    pub held_out: PretextScores,
    pub seconds: f32,
}

/// The trained CNN as an [`Encoder`].
#[derive(Debug)]
pub struct SimCnnEncoder {
    model: SimCnn,
    config: SimCnnConfig,
    hash: String,
    /// [`pretext_fingerprint`] of the frames it was trained on, when known.
    pretext: Option<String>,
    /// The pretext training's seed, when known (from its training report).
    training_seed: Option<u64>,
    device: Device,
}

/// What is written beside the weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Description {
    config: SimCnnConfig,
    weight_hash: String,
    #[serde(default)]
    training: Option<TrainReport>,
    /// [`pretext_fingerprint`] of the training frames (absent in files written before it
    /// was recorded, 2026-12-24).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pretext: Option<String>,
}

fn sidecar(path: &Path) -> PathBuf {
    path.with_extension("json")
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| EncoderError::io(dir, e))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}.tmp", std::process::id()));
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| EncoderError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        EncoderError::io(path, e)
    })
}

/// Hash of a safetensors buffer's tensors (metadata ignored).
fn safetensors_hash(bytes: &[u8], path: &Path) -> Result<String> {
    let st =
        safetensors::SafeTensors::deserialize(bytes).map_err(|e| EncoderError::Safetensors {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(tensors_hash(st.tensors().iter().map(|(n, v)| {
        (n.as_str(), format!("{:?}", v.dtype()), v.shape(), v.data())
    })))
}

fn module_bytes(model: &SimCnn, path: &Path) -> Result<Vec<u8>> {
    let mut store = SafetensorsStore::from_bytes(None);
    model
        .save_into(&mut store)
        .map_err(|e| EncoderError::Checkpoint {
            path: path.to_path_buf(),
            message: format!("serialising: {e}"),
        })?;
    store.get_bytes().map_err(|e| EncoderError::Checkpoint {
        path: path.to_path_buf(),
        message: format!("serialising: {e}"),
    })
}

impl SimCnnEncoder {
    /// Wrap a (trained) network.
    pub fn new(model: SimCnn, config: SimCnnConfig, device: &Device) -> Result<Self> {
        let model = model.valid();
        let bytes = module_bytes(&model, Path::new("<memory>"))?;
        let hash = safetensors_hash(&bytes, Path::new("<memory>"))?;
        Ok(Self {
            model,
            config,
            hash,
            pretext: None,
            training_seed: None,
            device: device.clone(),
        })
    }

    /// The same encoder, recorded as trained on frames of this [`pretext_fingerprint`].
    pub fn with_pretext_fingerprint(mut self, fingerprint: impl Into<String>) -> Self {
        self.pretext = Some(fingerprint.into());
        self
    }

    /// The [`pretext_fingerprint`] of the frames it was trained on, when recorded.
    pub fn pretext_fingerprint(&self) -> Option<&str> {
        self.pretext.as_deref()
    }

    /// The seed its pretext training ran with, when known (trained here, or loaded with its
    /// training report).
    pub fn training_seed(&self) -> Option<u64> {
        self.training_seed
    }

    /// Load weights (`path`, safetensors) and their description (`path` with `.json`).
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        let json_path = sidecar(path);
        let text =
            std::fs::read_to_string(&json_path).map_err(|e| EncoderError::io(&json_path, e))?;
        let desc: Description =
            serde_json::from_str(&text).map_err(|source| EncoderError::Json {
                path: json_path.clone(),
                source,
            })?;
        desc.config.validate(&json_path)?;
        let bytes = std::fs::read(path).map_err(|e| EncoderError::io(path, e))?;
        let hash = safetensors_hash(&bytes, path)?;
        if hash != desc.weight_hash {
            return Err(EncoderError::Checkpoint {
                path: path.to_path_buf(),
                message: format!(
                    "weight hash {hash} differs from {} recorded in {}",
                    desc.weight_hash,
                    json_path.display()
                ),
            });
        }
        let mut model = SimCnn::new(&desc.config, 0, device);
        let mut store = SafetensorsStore::from_bytes(Some(bytes)).validate(true);
        let result = model
            .load_from(&mut store)
            .map_err(|e| EncoderError::Checkpoint {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        if !result.errors.is_empty() || !result.missing.is_empty() {
            return Err(EncoderError::Checkpoint {
                path: path.to_path_buf(),
                message: format!(
                    "does not fit {}: missing {:?}, errors {:?}",
                    desc.config.name, result.missing, result.errors
                ),
            });
        }
        Ok(Self {
            model,
            config: desc.config,
            hash,
            pretext: desc.pretext,
            training_seed: desc.training.map(|t| t.options.seed),
            device: device.clone(),
        })
    }

    /// Write weights and description atomically (each via a temporary file and a rename).
    pub fn save(&self, path: &Path, training: Option<&TrainReport>) -> Result<()> {
        let bytes = module_bytes(&self.model, path)?;
        write_atomic(path, &bytes)?;
        let desc = Description {
            config: self.config.clone(),
            weight_hash: self.hash.clone(),
            training: training.cloned(),
            pretext: self.pretext.clone(),
        };
        let json = serde_json::to_string_pretty(&desc).map_err(|source| EncoderError::Json {
            path: sidecar(path),
            source,
        })?;
        write_atomic(&sidecar(path), json.as_bytes())
    }

    pub fn config(&self) -> &SimCnnConfig {
        &self.config
    }

    pub fn model(&self) -> &SimCnn {
        &self.model
    }

    /// Pretext class probabilities per cell.
    ///
    /// - `frames`: `[B, 3, H, W]` RGB in `[0, 1]`
    /// - returns: `[B, G_h, G_w, classes]`
    pub fn class_probabilities(&self, frames: Tensor<4>) -> Result<Tensor<4>> {
        let f = self.encode(frames)?;
        let logits = self.model.logits(f).narrow(3, 0, self.config.classes);
        Ok(burn::tensor::activation::softmax(logits, 3))
    }

    /// Scores on held-out data.
    pub fn evaluate(&self, data: &PretextData) -> Result<PretextScores> {
        evaluate(&self.model, &self.config, data, &self.device)
    }
}

impl Encoder for SimCnnEncoder {
    fn name(&self) -> &str {
        &self.config.name
    }

    fn weight_hash(&self) -> &str {
        &self.hash
    }

    fn grid(&self, height: usize, width: usize) -> Result<[usize; 2]> {
        if height < 16 || width < 16 {
            return Err(EncoderError::InputShape {
                encoder: self.config.name.clone(),
                found: vec![height, width],
                message: "frames must be at least 16×16 pixels".into(),
            });
        }
        let g = |s: usize| {
            ((s * self.config.grid) as f64 / self.config.image_size as f64)
                .round()
                .max(1.0) as usize
        };
        Ok([g(height), g(width)])
    }

    fn channels(&self) -> usize {
        self.config.channels
    }

    fn device(&self) -> &Device {
        &self.device
    }

    /// - `frames`: `[B, 3, H, W]` RGB in `[0, 1]`
    /// - returns: `[B, G_h, G_w, C]` (20×20×C for 224×224 frames), LayerNorm-normalised
    fn encode(&self, frames: Tensor<4>) -> Result<Tensor<4>> {
        let [_, h, w] = check_frames(&self.config.name, &frames, 16)?;
        let grid = self.grid(h, w)?;
        Ok(self.model.features(frames, grid))
    }
}

/// Mean soft cross-entropy of `logits` `[B,G,G,K]` against `targets` (same shape).
fn soft_ce(logits: Tensor<4>, targets: Tensor<4>) -> Tensor<1> {
    let [b, g1, g2, _] = logits.dims();
    let per_cell = (targets * log_softmax(logits, 3)).sum_dim(3).neg();
    per_cell.sum().div_scalar((b * g1 * g2) as f32)
}

/// Weight of the orientation term in the pretext loss.
const ORIENTATION_WEIGHT: f32 = 0.2;

/// The pretext loss of a batch: soft cross-entropy over the classes, plus (with orientation)
/// the weighted squared error of `(cos 2θ, sin 2θ)` over the cells that show an elongated
/// object (normalised by their total weight).
fn pretext_loss(model: &SimCnn, config: &SimCnnConfig, batch: Batch) -> Tensor<1> {
    let out = model.logits(model.features(batch.x, [config.grid, config.grid]));
    let [b, g1, g2, _] = out.dims();
    let k = config.classes;
    let ce = soft_ce(out.clone().narrow(3, 0, k), batch.t);
    match (config.orientation, batch.orientation) {
        (true, Some(o)) => {
            let pred = out.narrow(3, k, 2);
            let target = o.clone().narrow(3, 0, 2);
            let w = o.narrow(3, 2, 1);
            let se = (pred - target).powf_scalar(2.0).sum_dim(3) * w.clone();
            let total = w.sum().add_scalar(1e-3 * (b * g1 * g2) as f32);
            ce + (se.sum() / total).mul_scalar(ORIENTATION_WEIGHT)
        }
        _ => ce,
    }
}

fn evaluate(
    model: &SimCnn,
    config: &SimCnnConfig,
    data: &PretextData,
    device: &Device,
) -> Result<PretextScores> {
    check_data(config, data)?;
    let k = config.classes;
    let outputs = config.head_outputs();
    let (mut loss, mut correct, mut obj_correct, mut obj_cells) = (0f64, 0usize, 0usize, 0usize);
    let (mut angle_err, mut angle_cells) = (0f64, 0usize);
    let idx: Vec<usize> = (0..data.n).collect();
    for chunk in idx.chunks(32) {
        let batch = data.batch(chunk, device)?;
        let out = model.logits(model.features(batch.x, [config.grid, config.grid]));
        let (_, ov) = to_host(out);
        let (_, tv) = to_host(batch.t);
        if let (true, Some(o)) = (config.orientation, batch.orientation) {
            let (_, o) = to_host(o);
            for (p, t) in ov.chunks_exact(outputs).zip(o.chunks_exact(3)) {
                // Cells mostly covered by an elongated object.
                if t[2] >= 0.5 {
                    let half = |c: f32, s: f32| 0.5 * s.atan2(c);
                    let d = (half(p[k], p[k + 1]) - half(t[0], t[1])).abs();
                    let d = d.min(std::f32::consts::PI - d);
                    angle_err += d.to_degrees() as f64;
                    angle_cells += 1;
                }
            }
        }
        for (l, t) in ov.chunks_exact(outputs).zip(tv.chunks_exact(k)) {
            let l = &l[..k];
            let m = l.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            let lse = m + l.iter().map(|v| (v - m).exp()).sum::<f32>().ln();
            loss += t
                .iter()
                .zip(l)
                .map(|(t, l)| -(t * (l - lse)) as f64)
                .sum::<f64>();
            let arg = |v: &[f32]| {
                v.iter()
                    .enumerate()
                    .fold(
                        (0, f32::NEG_INFINITY),
                        |a, (i, &x)| if x > a.1 { (i, x) } else { a },
                    )
                    .0
            };
            let (pi, ti) = (arg(l), arg(t));
            correct += (pi == ti) as usize;
            if ti != 0 {
                obj_cells += 1;
                obj_correct += (pi == ti) as usize;
            }
        }
    }
    let cells = data.n * config.grid * config.grid;
    Ok(PretextScores {
        loss: (loss / cells as f64) as f32,
        accuracy: correct as f32 / cells as f32,
        object_accuracy: if obj_cells == 0 {
            0.0
        } else {
            obj_correct as f32 / obj_cells as f32
        },
        orientation_error_deg: (angle_cells > 0).then(|| (angle_err / angle_cells as f64) as f32),
        orientation_cells: angle_cells,
        cells,
    })
}

fn check_data(config: &SimCnnConfig, data: &PretextData) -> Result<()> {
    if data.image_size != config.image_size
        || data.grid != config.grid
        || data.classes != config.classes
    {
        return Err(EncoderError::TrainingData(format!(
            "data is {}² px / grid {} / {} classes, the network {}² / {} / {}",
            data.image_size,
            data.grid,
            data.classes,
            config.image_size,
            config.grid,
            config.classes
        )));
    }
    Ok(())
}

/// Progress of training, reported every step.
#[derive(Debug, Clone, Copy)]
pub struct TrainProgress {
    pub step: usize,
    pub steps: usize,
    pub loss: f32,
}

/// Train the CNN on the pretext task (AdamW, linear warm-up then cosine decay, seeded
/// shuffles and initialisation: the same seed gives the same weights on CPU).
pub fn train_sim_cnn(
    config: &SimCnnConfig,
    train: &PretextData,
    held_out: &PretextData,
    options: &TrainOptions,
    device: &Device,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<(SimCnnEncoder, TrainReport)> {
    config.validate(Path::new("<config>"))?;
    check_data(config, train)?;
    check_data(config, held_out)?;
    if options.steps == 0 || options.batch == 0 {
        return Err(EncoderError::TrainingData(
            "steps and batch must be positive".into(),
        ));
    }
    let start = Instant::now();
    let ad = device.clone().autodiff();
    let mut model = SimCnn::new(config, options.seed, &ad);
    let mut opt = AdamWConfig::new()
        .with_weight_decay(options.weight_decay as f32)
        .init();
    let mut rng = SplitMix64::new(options.seed.wrapping_add(1));
    let mut order: Vec<usize> = Vec::new();
    let mut first_loss = f32::NAN;
    let mut final_loss = f32::NAN;
    for step in 0..options.steps {
        let mut idx = Vec::with_capacity(options.batch);
        while idx.len() < options.batch.min(train.n) {
            if order.is_empty() {
                order = (0..train.n).collect();
                rng.shuffle(&mut order);
            }
            if let Some(i) = order.pop() {
                idx.push(i);
            }
        }
        let loss = pretext_loss(&model, config, train.batch(&idx, &ad)?);
        let value: f32 = loss.clone().into_scalar::<f32>();
        if !value.is_finite() {
            return Err(EncoderError::NonFiniteLoss { step, loss: value });
        }
        if step == 0 {
            first_loss = value;
        }
        final_loss = value;
        let lr = if step < options.warmup {
            options.lr * (step + 1) as f64 / options.warmup as f64
        } else {
            let p = (step - options.warmup) as f64 / (options.steps - options.warmup).max(1) as f64;
            options.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
        };
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = opt.step(lr, model, grads);
        progress(TrainProgress {
            step: step + 1,
            steps: options.steps,
            loss: value,
        });
    }
    let mut encoder = SimCnnEncoder::new(model, config.clone(), device)?;
    encoder.training_seed = Some(options.seed);
    let scores = encoder.evaluate(held_out)?;
    let report = TrainReport {
        options: options.clone(),
        train_frames: train.n,
        held_out_frames: held_out.n,
        first_loss,
        final_loss,
        held_out: scores,
        seconds: start.elapsed().as_secs_f32(),
    };
    Ok((encoder, report))
}

/// A short hash of pretext frames and their targets: what the simulator and renderer make
/// for one seed. Recorded beside the default encoder, so that a cached encoder trained on
/// frames the current code no longer makes is noticed and retrained instead of reused (the
/// benchmark of 2026-12-24 ran on such a cache: the simulator had changed since).
pub fn pretext_fingerprint(sample: &PretextData) -> String {
    let dims = [sample.n, sample.image_size, sample.grid, sample.classes];
    let targets: Vec<u8> = sample
        .targets
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let orientation: Vec<u8> = sample
        .orientation
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    tensors_hash([
        ("rgb", "U8".to_string(), &dims[..2], &sample.rgb[..]),
        ("targets", "F32".to_string(), &dims[..], &targets[..]),
        (
            "orientation",
            "F32".to_string(),
            &dims[..3],
            &orientation[..],
        ),
    ])
}

/// What [`ensure_default_encoder`] does with a stale encoder (trained on frames the current
/// code no longer makes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnStale {
    /// Keep it beside as `<stem>.<weight hash>.safetensors` (runs trained on it can still
    /// name it) and train a new one in its place: for the cache's own default encoder.
    Retrain,
    /// Warn and use it: for an encoder a user named, which they may mean to reuse.
    Use,
}

/// The default encoder at `path`: loaded when it is there, valid and trained on the frames
/// the current code makes; otherwise trained (deterministically from `options.seed`) on the
/// data `make_data` returns (train, held-out) and saved. Returns the training report when it
/// trained.
///
/// `fingerprint(seed)` is the [`pretext_fingerprint`] of a sample of the training frames for
/// `seed`; a loaded encoder whose recorded fingerprint (for its own recorded seed) differs, or
/// that has none, is stale, and `on_stale` says what then happens.
pub fn ensure_default_encoder(
    path: &Path,
    device: &Device,
    options: &TrainOptions,
    on_stale: OnStale,
    fingerprint: &dyn Fn(u64) -> Result<String>,
    make_data: impl FnOnce() -> Result<(PretextData, PretextData)>,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<(SimCnnEncoder, Option<TrainReport>)> {
    if path.exists() {
        match SimCnnEncoder::load(path, device) {
            Ok(enc) => {
                let current = fingerprint(enc.training_seed().unwrap_or(options.seed))?;
                if enc.pretext_fingerprint() == Some(current.as_str()) {
                    return Ok((enc, None));
                }
                if on_stale == OnStale::Use {
                    eprintln!(
                        "warning: {} was trained on pretext frames the current simulator and \
                         renderer no longer make (fingerprint {} against {current}); using it \
                         as named",
                        path.display(),
                        enc.pretext_fingerprint().unwrap_or("not recorded"),
                    );
                    return Ok((enc, None));
                }
                let aside = keep_aside(path, enc.weight_hash())?;
                eprintln!(
                    "warning: {} was trained on pretext frames the current simulator and \
                     renderer no longer make (fingerprint {} against {current}); kept as {}, \
                     retraining the default encoder",
                    path.display(),
                    enc.pretext_fingerprint().unwrap_or("not recorded"),
                    aside.display()
                );
            }
            Err(e) => eprintln!("warning: {e}; retraining the default encoder"),
        }
    }
    let current = fingerprint(options.seed)?;
    let (train, held_out) = make_data()?;
    let config = SimCnnConfig {
        orientation: train.orientation.is_some(),
        classes: train.classes,
        grid: train.grid,
        image_size: train.image_size,
        ..SimCnnConfig::default()
    };
    let (enc, report) = train_sim_cnn(&config, &train, &held_out, options, device, progress)?;
    let enc = enc.with_pretext_fingerprint(current);
    enc.save(path, Some(&report))?;
    Ok((enc, Some(report)))
}

/// Rename a stale encoder and its description to `<stem>.<hash>.<ext>`; returns the new path
/// of the weights.
fn keep_aside(path: &Path, hash: &str) -> Result<PathBuf> {
    let stem = path.file_stem().map_or_else(
        || "encoder".to_string(),
        |s| s.to_string_lossy().into_owned(),
    );
    let aside = path.with_file_name(format!("{stem}.{hash}.safetensors"));
    std::fs::rename(path, &aside).map_err(|e| EncoderError::io(path, e))?;
    let json = sidecar(path);
    if json.exists() {
        std::fs::rename(&json, sidecar(&aside)).map_err(|e| EncoderError::io(&json, e))?;
    }
    Ok(aside)
}
