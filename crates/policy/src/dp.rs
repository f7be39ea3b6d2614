//! Diffusion Policy as a [`Policy`]: training from LeRobot demo datasets ([`train_dp`]),
//! acting from a checkpoint ([`DiffusionPolicyRunner`]), and timing one action chunk
//! ([`bench_chunk`]). The network and its objectives live in
//! [`reset_models::diffusion_policy`]; this file owns the data plumbing around it.
//!
//! ## Data
//!
//! Every episode's frames (`observation.images.top`, 224×224) are area-averaged to the
//! config's `image_size` (96) once and kept as bytes; `observation.state` and `action`
//! (`[x, y, θ, close, press]`) are min-max normalised to `[−1, 1]` with the training set's
//! bounds ([`MinMax`], Chi's rule for constant dimensions), stored in the checkpoint's
//! `state.json`. Training windows are Chi's: `pred_horizon` steps padded by
//! `obs_horizon − 1` before and `act_horizon − 1` after the episode; the first `obs_horizon`
//! steps are the observation, all `pred_horizon` actions the target. Each sample gets a random
//! `crop_size` crop (the same for its whole history); inference crops the centre. With
//! `vision: EncoderFeatures` the frames instead go once through the frozen image encoder
//! (`sim-cnn-v1` by default, the ReSET networks' encoder; named in `DpTrainSettings::encoder`
//! and recorded with its weight hash in `state.json`), whose patch grids are kept channels
//! first, uncropped. With
//! `relative_action_dims > 0` the first action dimensions are learned relative to the last
//! observed state (bounds then come from the windows); the CPU preset keeps Chi's absolute
//! actions, which did better here (see `DiffusionPolicyConfig::cpu`).
//!
//! ## Acting
//!
//! The runner keeps the last `obs_horizon` observations (the first one repeated at the start
//! of an episode), samples a chunk when its queue is empty, and executes actions
//! `obs_horizon − 1 .. obs_horizon − 1 + act_horizon` of it — the ones that start at the
//! current step — one per call (receding horizon). Noise is drawn from a seeded generator, so
//! a rollout is reproducible, and scaled by the checkpoint's `state.noise_scale` (chosen on
//! validation rollouts after training, [`crate::noise_scale`]; 1 when absent).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use reset_dataset::{windows, LeRobotDataset, MinMax, Window, WindowSpec};
use reset_diffusion::SplitMix64;
use reset_encoders::cnn::SimCnnEncoder;
use reset_encoders::{frames_from_rgb8, to_host, Encoder};
use reset_models::diffusion_policy::{
    image_input, DiffusionPolicy, DiffusionPolicyConfig, NoiseProcess, Objective, Vision,
};
use reset_nn::train::{
    adamw, dp_decay, load_weights, train_step, BatchSampler, Checkpointer, Ema, MetricsWriter,
    WarmupCosine,
};
use reset_nn::{DeviceSpec, Init};
use reset_sim::{Action, TaskId};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::policy::{Command, Observation, Policy};
use crate::{PolicyError, Result, TaskName};

/// The camera the policy sees.
pub const CAMERA: &str = "observation.images.top";
/// Format tag of the policy state stored in checkpoints.
pub const STATE_FORMAT: &str = "reset-dp-1";

/// A sampling-noise scale must be a finite number ≥ 0.
fn check_noise_scale(s: f32) -> Result<()> {
    if s.is_finite() && s >= 0.0 {
        Ok(())
    } else {
        Err(config_err(format!(
            "noise scale {s}: must be a finite number ≥ 0"
        )))
    }
}

fn config_err(m: impl Into<String>) -> PolicyError {
    PolicyError::Config(m.into())
}

fn file_err(path: &Path, m: impl Into<String>) -> PolicyError {
    PolicyError::File {
        path: path.to_path_buf(),
        message: m.into(),
    }
}

// ---------------------------------------------------------------------------------------------
// Images

/// Area-average (box-filter) resize of a row-major RGB image `w × h` to `out × out`: every
/// output pixel is the mean of the source area it covers, fractional pixels weighted by their
/// coverage (OpenCV's `INTER_AREA`). The same function prepares training frames and live
/// observations, so both see identical pixels.
pub fn resize_area(rgb: &[u8], w: usize, h: usize, out: usize) -> Result<Vec<u8>> {
    if w == 0 || h == 0 || out == 0 || rgb.len() != w * h * 3 {
        return Err(config_err(format!(
            "image of {} bytes is not {w}×{h} RGB (or the target size {out} is 0)",
            rgb.len()
        )));
    }
    // Per output index: (source index, weight) with weights summing to 1.
    let taps = |n_in: usize| -> Vec<Vec<(usize, f32)>> {
        let s = n_in as f64 / out as f64;
        (0..out)
            .map(|i| {
                let (a, b) = (i as f64 * s, (i + 1) as f64 * s);
                let mut v = Vec::new();
                let mut j = a.floor() as usize;
                while (j as f64) < b && j < n_in {
                    let lo = a.max(j as f64);
                    let hi = b.min((j + 1) as f64);
                    if hi > lo {
                        v.push((j, ((hi - lo) / s) as f32));
                    }
                    j += 1;
                }
                v
            })
            .collect()
    };
    let (tx, ty) = (taps(w), taps(h));
    // Horizontal pass: h × out × 3.
    let mut mid = vec![0f32; h * out * 3];
    for y in 0..h {
        for (xo, t) in tx.iter().enumerate() {
            let mut acc = [0f32; 3];
            for &(xi, wt) in t {
                let p = (y * w + xi) * 3;
                for c in 0..3 {
                    acc[c] += wt * rgb[p + c] as f32;
                }
            }
            mid[(y * out + xo) * 3..(y * out + xo) * 3 + 3].copy_from_slice(&acc);
        }
    }
    let mut res = vec![0u8; out * out * 3];
    for (yo, t) in ty.iter().enumerate() {
        for xo in 0..out {
            let mut acc = [0f32; 3];
            for &(yi, wt) in t {
                let p = (yi * out + xo) * 3;
                for c in 0..3 {
                    acc[c] += wt * mid[p + c];
                }
            }
            for c in 0..3 {
                res[(yo * out + xo) * 3 + c] = acc[c].round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    Ok(res)
}

// ---------------------------------------------------------------------------------------------
// Demonstrations

/// An episode's frames as the policy keeps them.
enum Frames {
    /// Resized frames, `image_size² · 3` bytes each (cropped per sample).
    Pixels(Vec<Vec<u8>>),
    /// Encoder patch grids, `C · grid²` values each, channels first (the network's input).
    Features(Vec<Vec<f32>>),
}

impl Frames {
    fn len(&self) -> usize {
        match self {
            Frames::Pixels(f) => f.len(),
            Frames::Features(f) => f.len(),
        }
    }

    /// Append frame `k` as network input, cropped at `origin` (pixels only).
    fn append_input(
        &self,
        dst: &mut Vec<f32>,
        k: usize,
        c: &DiffusionPolicyConfig,
        origin: (usize, usize),
    ) {
        match self {
            Frames::Pixels(f) => image_input(dst, &f[k], c, origin),
            Frames::Features(f) => dst.extend_from_slice(&f[k]),
        }
    }
}

/// How raw frames become [`Frames`].
enum FrameMaker<'a> {
    /// Area-average to this side.
    Resize(usize),
    /// Through the frozen encoder, whose grids must hold this many values (`C · G²`).
    Encode(&'a SimCnnEncoder, usize),
}

impl FrameMaker<'_> {
    /// `raw`: frames of `w × h` RGB bytes. Errors are plain messages (the caller names the
    /// file).
    fn make(&self, raw: &[Vec<u8>], w: usize, h: usize) -> std::result::Result<Frames, String> {
        match self {
            FrameMaker::Resize(side) => raw
                .iter()
                .map(|f| resize_area(f, w, h, *side).map_err(|e| e.to_string()))
                .collect::<std::result::Result<Vec<_>, _>>()
                .map(Frames::Pixels),
            FrameMaker::Encode(encoder, len) => {
                let raw: Vec<&[u8]> = raw.iter().map(Vec::as_slice).collect();
                encode_checked(encoder, *len, &raw, w, h).map(Frames::Features)
            }
        }
    }
}

/// [`encode_frames`] in slices of 32 (so that a long episode does not hold every activation
/// at once), checking that each grid holds the `len` values the policy reads.
fn encode_checked(
    encoder: &SimCnnEncoder,
    len: usize,
    raw: &[&[u8]],
    w: usize,
    h: usize,
) -> std::result::Result<Vec<Vec<f32>>, String> {
    let mut out = Vec::with_capacity(raw.len());
    for part in raw.chunks(32) {
        out.extend(encode_frames(encoder, part, w, h)?);
    }
    match out.first() {
        Some(g) if g.len() != len => Err(format!(
            "{w}×{h} frames give encoder grids of {} values, the policy reads {len} (frames of \
             another size than the encoder's)",
            g.len()
        )),
        _ => Ok(out),
    }
}

/// Encode `frames` (`w × h` RGB bytes each) into channels-first patch grids `[C · G²]`.
fn encode_frames(
    encoder: &SimCnnEncoder,
    frames: &[&[u8]],
    w: usize,
    h: usize,
) -> std::result::Result<Vec<Vec<f32>>, String> {
    let mut rgb = Vec::with_capacity(frames.len() * w * h * 3);
    for f in frames {
        rgb.extend_from_slice(f);
    }
    let input =
        frames_from_rgb8(&rgb, frames.len(), h, w, encoder.device()).map_err(|e| e.to_string())?;
    let grid = encoder.encode(input).map_err(|e| e.to_string())?; // [N, G, G, C]
    let (shape, values) = to_host(grid);
    let (gh, gw, ch) = (shape[1], shape[2], shape[3]);
    let cells = gh * gw;
    Ok(values
        .chunks_exact(cells * ch)
        .map(|g| {
            let mut t = vec![0f32; cells * ch];
            for (p, feats) in g.chunks_exact(ch).enumerate() {
                for (c, v) in feats.iter().enumerate() {
                    t[c * cells + p] = *v;
                }
            }
            t
        })
        .collect())
}

/// The frozen encoder a feature-reading policy was trained with.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct EncoderRef {
    /// Its weights, as given at training.
    path: PathBuf,
    weight_hash: String,
}

/// Load the encoder at `path`, checking it is the one `expected` names (if any).
fn load_encoder(path: &Path, expected: Option<&str>, device: &Device) -> Result<SimCnnEncoder> {
    let encoder = SimCnnEncoder::load(path, device).map_err(|e| file_err(path, e.to_string()))?;
    if let Some(h) = expected {
        if h != encoder.weight_hash() {
            return Err(file_err(
                path,
                format!(
                    "the policy was trained on encoder weights {h}, these are {} (pass the \
                     encoder it was trained with, or retrain)",
                    encoder.weight_hash()
                ),
            ));
        }
    }
    Ok(encoder)
}

/// One demonstration in memory.
struct Demo {
    frames: Frames,
    /// `[len · S]` raw state.
    state: Vec<f32>,
    /// `[len · A]` raw actions.
    action: Vec<f32>,
    /// Index into the task's instructions.
    instruction: usize,
    /// Which of the datasets it came from.
    source: usize,
}

/// Read the demos of `datasets` whose instruction is one of `instructions` (all of the first `limit` episodes of the
/// first dataset when `limit` is given; every episode of the others).
fn read_demos(
    datasets: &[&Path],
    instructions: &[String],
    limit: Option<usize>,
    maker: &FrameMaker,
    dims: (usize, usize),
) -> Result<(Vec<Demo>, usize)> {
    let mut demos = Vec::new();
    let mut skipped = 0;
    for (d, path) in datasets.iter().enumerate() {
        let ds = LeRobotDataset::open(path)?;
        let info = ds.info.feature(&path.join("meta/info.json"), CAMERA)?;
        let (h, w) = match info.shape.as_slice() {
            [h, w, 3] => (*h, *w),
            s => {
                return Err(file_err(
                    path,
                    format!("camera {CAMERA} has shape {s:?}, expected [H, W, 3]"),
                ))
            }
        };
        let n = match (d, limit) {
            (0, Some(l)) => l.min(ds.num_episodes()),
            _ => ds.num_episodes(),
        };
        for k in 0..n {
            let rows = ds.episode(k)?;
            let Some(instruction) = instructions.iter().position(|t| *t == rows.task) else {
                skipped += 1;
                continue;
            };
            let col = |key: &str, width: usize| -> Result<Vec<f32>> {
                let c = rows.get(key).and_then(|c| c.f32()).ok_or_else(|| {
                    file_err(path, format!("episode {k}: no float column `{key}`"))
                })?;
                if c.len() != rows.len() * width {
                    return Err(file_err(
                        path,
                        format!(
                            "episode {k}: `{key}` has {} values for {} rows, expected width {width}",
                            c.len(),
                            rows.len()
                        ),
                    ));
                }
                if let Some(bad) = c.iter().position(|v| !v.is_finite()) {
                    return Err(file_err(
                        path,
                        format!("episode {k}: `{key}` value {bad} is not finite"),
                    ));
                }
                Ok(c.to_vec())
            };
            let state = col("observation.state", dims.0)?;
            let action = col("action", dims.1)?;
            let frames = maker
                .make(&ds.frames(k, CAMERA)?, w, h)
                .map_err(|e| file_err(path, format!("episode {k}: {e}")))?;
            if frames.len() != rows.len() {
                return Err(file_err(
                    path,
                    format!(
                        "episode {k}: {} frames for {} rows",
                        frames.len(),
                        rows.len()
                    ),
                ));
            }
            if rows.is_empty() {
                continue;
            }
            demos.push(Demo {
                frames,
                state,
                action,
                instruction,
                source: d,
            });
        }
    }
    Ok((demos, skipped))
}

fn min_max(values: impl Iterator<Item = f32>, width: usize) -> Result<MinMax> {
    let (mut lo, mut hi) = (vec![f64::INFINITY; width], vec![f64::NEG_INFINITY; width]);
    for (i, v) in values.enumerate() {
        lo[i % width] = lo[i % width].min(v as f64);
        hi[i % width] = hi[i % width].max(v as f64);
    }
    MinMax::new(&lo, &hi).map_err(|e| config_err(e.to_string()))
}

/// Subtract the reference state (the last observed one) from the first
/// `relative_action_dims` dimensions of every action of a `[Tp][A]` window.
fn make_relative(actions: &mut [f32], reference: &[f32], c: &DiffusionPolicyConfig) {
    let r = c.relative_action_dims;
    for row in actions.chunks_exact_mut(c.action_dim) {
        for (v, s) in row[..r].iter_mut().zip(reference) {
            *v -= s;
        }
    }
}

/// Undo [`make_relative`].
fn make_absolute(actions: &mut [f32], reference: &[f32], c: &DiffusionPolicyConfig) {
    let r = c.relative_action_dims;
    for row in actions.chunks_exact_mut(c.action_dim) {
        for (v, s) in row[..r].iter_mut().zip(reference) {
            *v += s;
        }
    }
}

/// Tensors of a batch of windows.
struct Batch {
    images: Tensor<5>,
    state: Tensor<3>,
    actions: Tensor<3>,
    instruction: Option<Tensor<1, Int>>,
}

struct Normalizers<'a> {
    state: &'a MinMax,
    action: &'a MinMax,
}

/// Assemble the windows `ws` into tensors; `crop_at(sample)` gives each sample's crop origin.
fn make_batch(
    demos: &[Demo],
    ws: &[Window],
    c: &DiffusionPolicyConfig,
    norm: &Normalizers,
    mut crop_at: impl FnMut() -> (usize, usize),
    device: &Device,
) -> Batch {
    let (to, tp, s, a) = (c.obs_horizon, c.pred_horizon, c.state_dim, c.action_dim);
    let [ci, hi, wi] = c.image_input_shape();
    let b = ws.len();
    let mut img = Vec::with_capacity(b * to * ci * hi * wi);
    let mut st = Vec::with_capacity(b * to * s);
    let mut act = Vec::with_capacity(b * tp * a);
    let mut ids = Vec::with_capacity(b);
    for w in ws {
        let d = &demos[w.episode];
        let (ox, oy) = crop_at();
        for i in 0..to {
            let k = w.step(i);
            d.frames.append_input(&mut img, k, c, (ox, oy));
            st.extend_from_slice(&d.state[k * s..(k + 1) * s]);
        }
        let first = act.len();
        act.extend(reset_dataset::gather(&d.action, a, w, tp));
        make_relative(&mut act[first..], &d.state[w.step(to - 1) * s..], c);
        ids.push(d.instruction as i64);
    }
    norm.state.normalize(&mut st);
    norm.action.normalize(&mut act);
    Batch {
        images: Tensor::from_data(TensorData::new(img, [b, to, ci, hi, wi]), device),
        state: Tensor::from_data(TensorData::new(st, [b, to, s]), device),
        actions: Tensor::from_data(TensorData::new(act, [b, tp, a]), device),
        instruction: (c.n_instructions > 0)
            .then(|| Tensor::from_data(TensorData::new(ids, [b]), device)),
    }
}

// ---------------------------------------------------------------------------------------------
// Training

/// How to train (the network's sizes are in `config`).
#[derive(Debug, Clone)]
pub struct DpTrainSettings {
    /// The task whose instructions select (and index) the episodes; `None`: the simulator's
    /// task of the first episode. For a task of one's own, the instructions are those of the
    /// first dataset's episodes, in order of first appearance.
    pub task: Option<TaskName>,
    /// Optimiser steps.
    pub steps: u64,
    /// Windows per batch.
    pub batch: usize,
    /// Peak learning rate (linear warm-up, cosine decay to 0).
    pub lr: f64,
    /// Warm-up steps (clamped to a tenth of `steps`).
    pub warmup: u64,
    /// AdamW weight decay.
    pub weight_decay: f32,
    /// Global gradient-norm clip (`None`: no clipping, as Chi).
    pub max_grad_norm: Option<f64>,
    /// Noise draws per window and step (1: Chi's one). With `k` the observation encoder runs
    /// once per window and the noise network on `k` differently noised copies of its action
    /// sequence: more denoising examples per step at the cost of the noise network alone
    /// (4 draws: 1.7× the step time). Measured on carrot_bowl's 20 ID demos at 1,500 steps
    /// (`dp_eval --val --episodes 60`): 55% of fresh ID starts with 4 draws against 52% with
    /// one — not enough to make it the default; the policy fails by not finding the carrot
    /// (its grasps go to where the carrot usually lies), which is the image encoder's part.
    pub noise_draws: usize,
    /// Seed of the parameters, batches, crops and noise.
    pub seed: u64,
    /// Use only the first N episodes of the first dataset (the data-efficiency sweep).
    pub max_demos: Option<usize>,
    /// Episodes held out for the action-error report (the last ones of the first dataset,
    /// after `max_demos`); 0: none.
    pub held_out: usize,
    /// The objective (overrides `config.objective`).
    pub objective: Objective,
    /// The network.
    pub config: DiffusionPolicyConfig,
    /// Training device.
    pub device: DeviceSpec,
    /// The frozen encoder's weights, required when `config.vision` reads encoder features
    /// (its channels and grid then replace the config's).
    pub encoder: Option<PathBuf>,
    /// Write an intermediate checkpoint every this many steps (the last step always gets one).
    pub checkpoint_every: Option<u64>,
}

impl Default for DpTrainSettings {
    /// What the CPU preset was tuned with on carrot_bowl's 20 ID demos: 5000 steps of 32
    /// windows (about 10 minutes on two cores), peak learning rate 1e-3 after 200 warm-up
    /// steps (2e-3 fitted the demos closer and generalised worse), no clipping.
    fn default() -> Self {
        Self {
            task: None,
            steps: 5000,
            batch: 32,
            lr: 1e-3,
            warmup: 200,
            weight_decay: 1e-6,
            max_grad_norm: None,
            noise_draws: 1,
            seed: 0,
            max_demos: None,
            held_out: 0,
            objective: Objective::Ddpm,
            config: DiffusionPolicyConfig::cpu(),
            device: DeviceSpec::Cpu,
            encoder: None,
            checkpoint_every: None,
        }
    }
}

/// What a training run did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DpTrainReport {
    /// `dp` or `flow-matching`.
    pub method: String,
    pub task: String,
    /// Training episodes (after the task filter, without the held-out ones).
    pub episodes: usize,
    /// Episodes skipped because their instruction is not the task's.
    pub skipped_episodes: usize,
    pub held_out_episodes: usize,
    pub frames: usize,
    pub windows: usize,
    pub steps: u64,
    pub batch: usize,
    /// Noise draws per window and step (reports written before it existed: 1).
    #[serde(default = "one")]
    pub noise_draws: usize,
    pub lr: f64,
    pub train_seconds: f64,
    /// Mean loss of the last tenth of the steps.
    pub final_loss: f64,
    /// MSE (normalised units) of the executed part of sampled chunks against the demos, on up
    /// to 64 training windows, with the EMA weights.
    pub train_action_mse: f64,
    /// The same on the held-out episodes, if any.
    pub held_out_action_mse: Option<f64>,
    /// The final checkpoint directory.
    pub checkpoint: PathBuf,
    pub config: DiffusionPolicyConfig,
}

fn one() -> usize {
    1
}

/// The policy's data-derived state, saved in the checkpoint's `state.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PolicyState {
    format: String,
    task: String,
    instructions: Vec<String>,
    state_norm: MinMax,
    action_norm: MinMax,
    episodes: usize,
    /// The frozen encoder of a feature-reading policy (absent for pixels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    encoder: Option<EncoderRef>,
    /// Standard deviation of the initial sampling noise, chosen on validation rollouts after
    /// training ([`crate::noise_scale`]; checkpoints without one sample at 1).
    #[serde(default = "unit_scale")]
    noise_scale: f32,
}

fn unit_scale() -> f32 {
    1.0
}

/// Mean squared error of the executed action slice of chunks sampled for `ws` (batched).
#[allow(clippy::too_many_arguments)]
fn action_mse(
    model: &DiffusionPolicy,
    process: &NoiseProcess,
    demos: &[Demo],
    ws: &[Window],
    c: &DiffusionPolicyConfig,
    norm: &Normalizers,
    seed: u64,
    device: &Device,
) -> f64 {
    if ws.is_empty() {
        return f64::NAN;
    }
    let centre = (
        (c.image_size - c.crop_size) / 2,
        (c.image_size - c.crop_size) / 2,
    );
    let batch = make_batch(demos, ws, c, norm, || centre, device);
    let cond = model.encode(batch.images, batch.state, batch.instruction);
    let (b, tp, a) = (ws.len(), c.pred_horizon, c.action_dim);
    let noise: Vec<f32> = SplitMix64::new(seed).gaussian_vec(b * tp * a);
    let noise = Tensor::<3>::from_data(TensorData::new(noise, [b, tp, a]), device);
    let pred = model.sample(process, cond, noise);
    let start = c.obs_horizon - 1;
    let d = (pred.narrow(1, start, c.act_horizon) - batch.actions.narrow(1, start, c.act_horizon))
        .powf_scalar(2.0)
        .mean();
    d.into_scalar::<f32>() as f64
}

/// Up to `n` windows spread evenly over `ws`.
fn spread(ws: &[Window], n: usize) -> Vec<Window> {
    if ws.len() <= n {
        return ws.to_vec();
    }
    (0..n).map(|i| ws[i * ws.len() / n]).collect()
}

/// Train a Diffusion Policy (or its flow-matching twin) on the episodes of `datasets` and
/// write `out_dir/ckpt-N/` (weights, EMA weights — the ones used to act —, optimizer,
/// `state.json` with the config and normalisation) and `out_dir/metrics.jsonl`.
/// `progress(step, loss)` is called after every step.
pub fn train_dp(
    datasets: &[&Path],
    settings: &DpTrainSettings,
    out_dir: &Path,
    mut progress: impl FnMut(u64, f64),
) -> Result<DpTrainReport> {
    let t0 = Instant::now();
    let mut config = settings.config.clone();
    config.objective = settings.objective;
    if datasets.is_empty() {
        return Err(config_err("no dataset given"));
    }
    if settings.steps == 0 || settings.batch == 0 || settings.noise_draws == 0 {
        return Err(config_err(
            "steps, batch and noise draws must be at least 1",
        ));
    }
    let task = match &settings.task {
        Some(t) => t.clone(),
        None => infer_task(datasets[0])?.into(),
    };
    let instructions = task_instructions(&task, datasets[0])?;
    config.n_instructions = if instructions.len() > 1 {
        instructions.len()
    } else {
        0
    };
    // A feature-reading policy takes its input sizes from the encoder it is given.
    let encoder = match (config.vision, &settings.encoder) {
        (Vision::Pixels, _) => None,
        (Vision::EncoderFeatures { .. }, None) => {
            return Err(config_err(
                "this config reads encoder features: name the encoder's weights",
            ))
        }
        (Vision::EncoderFeatures { .. }, Some(path)) => {
            let dev = settings
                .device
                .device()
                .map_err(|e| config_err(e.to_string()))?;
            let encoder = load_encoder(path, None, &dev)?;
            let [g, _] = encoder
                .grid(encoder.config().image_size, encoder.config().image_size)
                .map_err(|e| file_err(path, e.to_string()))?;
            config.vision = Vision::EncoderFeatures {
                channels: encoder.channels(),
                grid: g,
            };
            Some((path.clone(), encoder))
        }
    };
    config.validate().map_err(|e| config_err(e.to_string()))?;
    let process = config.process().map_err(|e| config_err(e.to_string()))?;

    let [ci, hi, wi] = config.image_input_shape();
    let maker = match &encoder {
        Some((_, e)) => FrameMaker::Encode(e, ci * hi * wi),
        None => FrameMaker::Resize(config.image_size),
    };
    let (mut demos, skipped) = read_demos(
        datasets,
        &instructions,
        settings.max_demos,
        &maker,
        (config.state_dim, config.action_dim),
    )?;
    let primary = demos.iter().filter(|d| d.source == 0).count();
    if demos.is_empty() || primary < settings.held_out || demos.len() == settings.held_out {
        return Err(config_err(format!(
            "{} episode(s) of task {} in {} — need more than the {} held out",
            demos.len(),
            task.name(),
            datasets
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            settings.held_out
        )));
    }
    // The held-out episodes are the last ones of the first dataset (the demos; extras are
    // always trained on).
    let held: Vec<Demo> = demos.drain(primary - settings.held_out..primary).collect();
    let (s, a) = (config.state_dim, config.action_dim);
    let spec =
        WindowSpec::diffusion_policy(config.obs_horizon, config.pred_horizon, config.act_horizon)
            .map_err(|e| config_err(e.to_string()))?;
    let lengths: Vec<usize> = demos.iter().map(|d| d.frames.len()).collect();
    let all = windows(&lengths, &spec);
    let state_norm = min_max(demos.iter().flat_map(|d| d.state.iter().copied()), s)?;
    // Action bounds over what the network predicts: relative actions are only known per
    // window.
    let action_norm = if config.relative_action_dims == 0 {
        min_max(demos.iter().flat_map(|d| d.action.iter().copied()), a)?
    } else {
        let mut v = Vec::with_capacity(all.len() * config.pred_horizon * a);
        for w in &all {
            let d = &demos[w.episode];
            let first = v.len();
            v.extend(reset_dataset::gather(&d.action, a, w, config.pred_horizon));
            let k = w.step(config.obs_horizon - 1);
            make_relative(&mut v[first..], &d.state[k * s..(k + 1) * s], &config);
        }
        min_max(v.into_iter(), a)?
    };
    let norm = Normalizers {
        state: &state_norm,
        action: &action_norm,
    };
    let held_windows = windows(
        &held.iter().map(|d| d.frames.len()).collect::<Vec<_>>(),
        &spec,
    );
    if all.is_empty() {
        return Err(config_err("the episodes are too short for a single window"));
    }

    let device = settings
        .device
        .train_device()
        .map_err(|e| config_err(e.to_string()))?;
    let mut model = config.init(&mut Init::new(&device, settings.seed));
    let mut ema = Ema::new(&model);
    let mut optim = adamw(settings.weight_decay);
    let schedule = WarmupCosine::new(
        settings.lr,
        settings.warmup.min(settings.steps / 10),
        settings.steps,
    );
    let sampler = BatchSampler::new(all.len(), settings.batch, settings.seed);
    let mut rng = SplitMix64::new(settings.seed ^ 0xD1FF_0510_C0DE);
    std::fs::create_dir_all(out_dir)
        .map_err(|e| file_err(out_dir, format!("cannot create the run directory: {e}")))?;
    let mut metrics = MetricsWriter::create(&out_dir.join("metrics.jsonl"))?;
    let config_json =
        serde_json::to_value(&config).map_err(|e| config_err(format!("config: {e}")))?;
    let pstate = PolicyState {
        format: STATE_FORMAT.into(),
        task: task.name().into(),
        instructions: instructions.clone(),
        state_norm: state_norm.clone(),
        action_norm: action_norm.clone(),
        episodes: demos.len(),
        encoder: encoder.as_ref().map(|(path, e)| EncoderRef {
            path: path.clone(),
            weight_hash: e.weight_hash().to_string(),
        }),
        noise_scale: 1.0,
    };
    let state_json = serde_json::to_value(&pstate).map_err(|e| config_err(e.to_string()))?;
    let checkpointer = Checkpointer::new(out_dir);
    let margin = if config.reads_features() {
        0
    } else {
        config.image_size - config.crop_size
    };
    let len = config.pred_horizon * config.action_dim;
    let mut losses = Vec::with_capacity(settings.steps as usize);
    let mut last_ckpt = None;
    for step in 0..settings.steps {
        let ws: Vec<Window> = sampler.batch(step).iter().map(|&i| all[i]).collect();
        let batch = make_batch(
            &demos,
            &ws,
            &config,
            &norm,
            || (rng.below(margin + 1), rng.below(margin + 1)),
            &device,
        );
        let k = settings.noise_draws;
        let draw = process.draw(&mut rng, k * ws.len(), len);
        let mut cond = model.encode(batch.images, batch.state, batch.instruction);
        let mut actions = batch.actions;
        if k > 1 {
            // [B, ·] → [k·B, ·], copy-major: row `j·B + i` is window `i`'s `j`-th draw.
            cond = cond.repeat_dim(0, k);
            actions = actions.repeat_dim(0, k);
        }
        let loss = model.loss(&process, cond, actions, &draw);
        let (next, stats) = train_step(
            model,
            &mut optim,
            loss,
            schedule.lr(step),
            settings.max_grad_norm,
            step,
        )
        .map_err(|e| match e {
            reset_nn::train::TrainError::NonFinite { .. } => PolicyError::NonFinite(e.to_string()),
            e => e.into(),
        })?;
        model = next;
        ema.update(&model, dp_decay(step, 0.75, 0.0, 0.9999));
        losses.push(stats.loss);
        metrics.write(&json!({
            "step": step, "loss": stats.loss, "lr": stats.lr, "grad_norm": stats.grad_norm
        }))?;
        progress(step, stats.loss);
        let done = step + 1;
        let periodic = settings
            .checkpoint_every
            .is_some_and(|k| k > 0 && done % k == 0);
        if periodic || done == settings.steps {
            let st = merge(&state_json, t0.elapsed().as_secs_f64());
            last_ckpt = Some(checkpointer.save(
                done,
                &model.valid(),
                &optim,
                Some(&ema.model),
                &config_json,
                &st,
            )?);
        }
    }
    let train_seconds = t0.elapsed().as_secs_f64();
    let tail = (losses.len() / 10).max(1);
    let final_loss = losses[losses.len() - tail..].iter().sum::<f64>() / tail as f64;
    // The EMA copy already lives on the plain (inference) device.
    let eval_dev = settings
        .device
        .device()
        .map_err(|e| config_err(e.to_string()))?;
    let eval_model = ema.model.clone();
    let train_action_mse = action_mse(
        &eval_model,
        &process,
        &demos,
        &spread(&all, 64),
        &config,
        &norm,
        settings.seed,
        &eval_dev,
    );
    let held_out_action_mse = (!held.is_empty()).then(|| {
        action_mse(
            &eval_model,
            &process,
            &held,
            &spread(&held_windows, 64),
            &config,
            &norm,
            settings.seed,
            &eval_dev,
        )
    });
    Ok(DpTrainReport {
        method: config.objective.method_name().into(),
        task: task.name().into(),
        episodes: demos.len(),
        skipped_episodes: skipped,
        held_out_episodes: held.len(),
        frames: lengths.iter().sum(),
        windows: all.len(),
        steps: settings.steps,
        batch: settings.batch,
        noise_draws: settings.noise_draws,
        lr: settings.lr,
        train_seconds,
        final_loss,
        train_action_mse,
        held_out_action_mse,
        checkpoint: last_ckpt.unwrap_or_else(|| out_dir.join(Checkpointer::name(settings.steps))),
        config,
    })
}

fn merge(state: &Value, train_seconds: f64) -> Value {
    let mut s = state.clone();
    if let Some(o) = s.as_object_mut() {
        o.insert("train_seconds".into(), json!(train_seconds));
    }
    s
}

/// `task`'s instructions: the simulator's list, or for a task of one's own the distinct
/// instructions of `dataset`'s episodes in order of first appearance.
fn task_instructions(task: &TaskName, dataset: &Path) -> Result<Vec<String>> {
    if let Some(list) = task.sim_instructions() {
        return Ok(list);
    }
    Ok(LeRobotDataset::open(dataset)?.episode_instructions()?.texts)
}

/// The task whose instructions contain the first episode's.
fn infer_task(dataset: &Path) -> Result<TaskId> {
    let ds = LeRobotDataset::open(dataset)?;
    let rows = ds.episode(0)?;
    TaskId::ALL
        .into_iter()
        .find(|t| t.task().instructions().contains(&rows.task.as_str()))
        .ok_or_else(|| {
            file_err(
                dataset,
                format!(
                    "episode 0's instruction {:?} is no task's; name the task",
                    rows.task
                ),
            )
        })
}

// ---------------------------------------------------------------------------------------------
// Acting

/// One observation in the runner's history.
struct Seen {
    /// Normalised state.
    state: Vec<f32>,
    image: SeenImage,
}

/// An observation's image, made network input only when a chunk is sampled: with an action
/// horizon of 8 and an observation horizon of 2, six of every eight observations are never
/// read, and through the encoder each costs 3–9 ms.
enum SeenImage {
    Raw {
        rgb: Vec<u8>,
        width: usize,
        height: usize,
    },
    /// Network input (see [`image_input`], or the encoder's grid).
    Input(Vec<f32>),
}

/// A trained Diffusion Policy acting through the [`Policy`] interface (see the module docs).
pub struct DiffusionPolicyRunner {
    model: DiffusionPolicy,
    process: NoiseProcess,
    config: DiffusionPolicyConfig,
    state_norm: MinMax,
    action_norm: MinMax,
    /// The task it was trained for (`None`: any, e.g. an untrained benchmark model).
    task: Option<String>,
    /// The task's instructions it was trained with, in the order `instruction` indexes (empty:
    /// not known, e.g. an untrained benchmark model).
    instructions: Vec<String>,
    /// The frozen encoder of a feature-reading policy.
    encoder: Option<SimCnnEncoder>,
    device: Device,
    /// The last `obs_horizon` observations, newest last (fewer at the start of an episode:
    /// the oldest then stands in for the missing ones).
    history: VecDeque<Seen>,
    /// The newest raw state (the reference of relative actions).
    last_state: Vec<f32>,
    queue: VecDeque<[f32; 5]>,
    instruction: usize,
    seed: u64,
    rng: SplitMix64,
    episodes: u64,
    /// The next episode's seed, from [`Policy::seed_episode`].
    episode_seed: Option<u64>,
    /// Actions executed from each sampled chunk (the config's `act_horizon` unless overridden
    /// with [`DiffusionPolicyRunner::with_exec_horizon`]).
    exec_horizon: usize,
    /// Standard deviation of the initial sampling noise (1: the trained distribution; see
    /// [`DiffusionPolicyRunner::with_noise_scale`]).
    noise_scale: f32,
}

/// Resolve a run directory (with `latest`) or a checkpoint directory (with `state.json`).
pub(crate) fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.join("state.json").is_file() {
        return Ok(path.to_path_buf());
    }
    if path.join("latest").is_file() {
        if let Some(p) = Checkpointer::new(path).latest()? {
            if p.join("state.json").is_file() {
                return Ok(p);
            }
            return Err(file_err(
                &p.join("state.json"),
                "named by `latest` but missing (incomplete or deleted checkpoint)",
            ));
        }
    }
    Err(file_err(
        path,
        "no Diffusion Policy checkpoint here (neither a `latest` file nor a `state.json`); \
         train one with `reset-il train dp`",
    ))
}

impl DiffusionPolicyRunner {
    /// Load the EMA weights of the checkpoint at `checkpoint` (a run directory, whose `latest`
    /// names the checkpoint, or a `ckpt-N` directory) onto `device`. Fails naming the file for
    /// a missing, corrupt or mismatched checkpoint.
    pub fn load(checkpoint: &Path, device: &Device) -> Result<Self> {
        Self::load_with_encoder(checkpoint, None, device)
    }

    /// [`DiffusionPolicyRunner::load`], taking a feature-reading policy's encoder from
    /// `encoder` (checked against the weight hash it was trained with) instead of the path
    /// recorded at training; a pixel policy ignores it.
    pub fn load_with_encoder(
        checkpoint: &Path,
        encoder: Option<&Path>,
        device: &Device,
    ) -> Result<Self> {
        let dir = resolve_checkpoint(checkpoint)?;
        let info = Checkpointer::read_state(&dir)?;
        let state_path = dir.join("state.json");
        let config: DiffusionPolicyConfig =
            serde_json::from_value(info.config.clone()).map_err(|e| {
                file_err(
                    &state_path,
                    format!("`config` is not a Diffusion Policy config: {e}"),
                )
            })?;
        config
            .validate()
            .map_err(|e| file_err(&state_path, e.to_string()))?;
        let pstate: PolicyState = serde_json::from_value(info.state.clone()).map_err(|e| {
            file_err(
                &state_path,
                format!("`state` is not a Diffusion Policy state: {e}"),
            )
        })?;
        if pstate.format != STATE_FORMAT {
            return Err(file_err(
                &state_path,
                format!(
                    "state format {:?}, this build reads {STATE_FORMAT:?}",
                    pstate.format
                ),
            ));
        }
        if pstate.state_norm.width() != config.state_dim
            || pstate.action_norm.width() != config.action_dim
        {
            return Err(file_err(
                &state_path,
                format!(
                    "normalisation widths {}/{} do not match the config's state {} / action {}",
                    pstate.state_norm.width(),
                    pstate.action_norm.width(),
                    config.state_dim,
                    config.action_dim
                ),
            ));
        }
        let weights = ["ema.safetensors", "model.safetensors"]
            .iter()
            .map(|f| dir.join(f))
            .find(|p| p.is_file())
            .ok_or_else(|| file_err(&dir.join("ema.safetensors"), "missing (no weights)"))?;
        let mut model = config.init(&mut Init::new(device, 0));
        load_weights(&weights, &mut model, Some(&info.config))?;
        let process = config
            .process()
            .map_err(|e| file_err(&state_path, e.to_string()))?;
        let frozen = match (config.reads_features(), &pstate.encoder) {
            (false, _) => None,
            (true, None) => {
                return Err(file_err(
                    &state_path,
                    "the config reads encoder features but `state.encoder` names no encoder",
                ))
            }
            (true, Some(r)) => Some(load_encoder(
                encoder.unwrap_or(&r.path),
                Some(&r.weight_hash),
                device,
            )?),
        };
        let mut runner = Self::from_parts(
            model,
            process,
            config,
            (pstate.state_norm, pstate.action_norm),
            Some(pstate.task),
            device,
        );
        runner.encoder = frozen;
        runner.instructions = pstate.instructions;
        runner
            .with_noise_scale(pstate.noise_scale)
            .map_err(|e| file_err(&state_path, format!("`state.noise_scale`: {e}")))
    }

    /// An untrained runner (identity normalisation) of `config`, for timing.
    pub fn untrained(config: &DiffusionPolicyConfig, device: &Device, seed: u64) -> Result<Self> {
        config.validate().map_err(|e| config_err(e.to_string()))?;
        let process = config.process().map_err(|e| config_err(e.to_string()))?;
        let model = config.init(&mut Init::new(device, seed));
        let id = |w: usize| MinMax::new(&vec![-1.0; w], &vec![1.0; w]);
        let norms = (
            id(config.state_dim).map_err(|e| config_err(e.to_string()))?,
            id(config.action_dim).map_err(|e| config_err(e.to_string()))?,
        );
        Ok(Self::from_parts(
            model,
            process,
            config.clone(),
            norms,
            None,
            device,
        ))
    }

    fn from_parts(
        model: DiffusionPolicy,
        process: NoiseProcess,
        config: DiffusionPolicyConfig,
        (state_norm, action_norm): (MinMax, MinMax),
        task: Option<String>,
        device: &Device,
    ) -> Self {
        Self {
            model,
            process,
            exec_horizon: config.act_horizon,
            noise_scale: 1.0,
            config,
            state_norm,
            action_norm,
            task,
            instructions: Vec::new(),
            encoder: None,
            device: device.clone(),
            history: VecDeque::new(),
            last_state: Vec::new(),
            queue: VecDeque::new(),
            instruction: 0,
            seed: 0,
            rng: SplitMix64::new(0),
            episodes: 0,
            episode_seed: None,
        }
    }

    /// Give a feature-reading runner (e.g. an untrained one, for timing) its frozen encoder.
    pub fn with_encoder(mut self, encoder: SimCnnEncoder) -> Self {
        self.encoder = Some(encoder);
        self
    }

    /// Execute `k` actions of each sampled chunk before sampling the next (receding horizon;
    /// the trained `act_horizon` by default). At most the `pred_horizon − obs_horizon + 1`
    /// actions a chunk holds from the current step on. Measured on screwdriver_rack's
    /// benchmark DP (60 fresh ID starts, `dp_eval --val --exec K`): 48% with the trained 8,
    /// 3% with 4 and 0% with 2 — replanning mid-chunk from an observation the chunk was not
    /// sampled for sends the hand back, so shorten it only when training with that horizon.
    pub fn with_exec_horizon(mut self, k: usize) -> Result<Self> {
        let most = self.config.pred_horizon + 1 - self.config.obs_horizon;
        if k == 0 || k > most {
            return Err(config_err(format!(
                "execution horizon {k}: must be 1 to {most} (a chunk holds {most} actions from \
                 the current step on)"
            )));
        }
        self.exec_horizon = k;
        Ok(self)
    }

    /// Sample with `n` denoising steps instead of the trained config's `inference_steps`
    /// (screwdriver_rack's benchmark DP, 60 fresh ID starts: 48% with 10, 27% with 50).
    pub fn with_inference_steps(mut self, n: usize) -> Result<Self> {
        let mut c = self.config.clone();
        c.inference_steps = n;
        self.process = c.process().map_err(|e| config_err(e.to_string()))?;
        self.config = c;
        Ok(self)
    }

    /// Start sampling from noise of standard deviation `s` instead of 1 (a temperature:
    /// below 1 the chunks gather towards the likeliest, above it they spread).
    pub fn with_noise_scale(mut self, s: f32) -> Result<Self> {
        check_noise_scale(s)?;
        self.noise_scale = s;
        Ok(self)
    }

    /// Seed of the sampling noise (episode `k` after this call uses `seed + k`).
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self.rng = SplitMix64::new(seed);
        self
    }

    /// [`Self::with_noise_scale`] then [`Self::with_seed`], in place.
    pub fn set_sampling(&mut self, noise_scale: f32, seed: u64) -> Result<()> {
        check_noise_scale(noise_scale)?;
        self.noise_scale = noise_scale;
        self.seed = seed;
        self.rng = SplitMix64::new(seed);
        Ok(())
    }

    /// Standard deviation of the initial sampling noise (the checkpoint's chosen scale, 1 if
    /// it has none, unless overridden).
    pub fn noise_scale(&self) -> f32 {
        self.noise_scale
    }

    /// The network's configuration.
    pub fn config(&self) -> &DiffusionPolicyConfig {
        &self.config
    }

    /// The task it was trained for.
    pub fn task(&self) -> Option<&str> {
        self.task.as_deref()
    }

    /// An observed frame as network input: resized and centre-cropped, or encoded.
    fn image_input_of(&self, rgb: &[u8], w: usize, h: usize) -> Result<Vec<f32>> {
        let c = &self.config;
        let [ci, hi, wi] = c.image_input_shape();
        Ok(match (&self.encoder, c.reads_features()) {
            (Some(encoder), _) => encode_checked(encoder, ci * hi * wi, &[rgb], w, h)
                .map_err(|e| config_err(format!("observation: {e}")))?
                .pop()
                .unwrap_or_default(),
            (None, true) => {
                return Err(config_err(
                    "this policy reads encoder features and has no encoder",
                ))
            }
            (None, false) => {
                let small = resize_area(rgb, w, h, c.image_size)?;
                let m = (c.image_size - c.crop_size) / 2;
                let mut img = Vec::with_capacity(ci * hi * wi);
                image_input(&mut img, &small, c, (m, m));
                img
            }
        })
    }

    /// Check an observation and keep it for the history (its image still raw, see
    /// [`SeenImage`]), with the state normalised.
    fn observe(&self, obs: &Observation) -> Result<Seen> {
        let (w, h) = (obs.width as usize, obs.height as usize);
        let c = &self.config;
        if w == 0 || h == 0 || obs.rgb.len() != w * h * 3 {
            return Err(config_err(format!(
                "observation image of {} bytes is not {w}×{h} RGB",
                obs.rgb.len()
            )));
        }
        if obs.state.len() != c.state_dim {
            return Err(config_err(format!(
                "observation state has {} values, the policy was trained on {}",
                obs.state.len(),
                c.state_dim
            )));
        }
        let mut state = obs.state.to_vec();
        self.state_norm.normalize(&mut state);
        Ok(Seen {
            state,
            image: SeenImage::Raw {
                rgb: obs.rgb.clone(),
                width: w,
                height: h,
            },
        })
    }

    /// Sample one chunk from the current history: `[Tp][A]` denormalised actions.
    fn sample_chunk(&mut self) -> Result<Vec<[f32; 5]>> {
        // The images of the history that no chunk has read yet.
        for k in 0..self.history.len() {
            let input = match &self.history[k].image {
                SeenImage::Raw { rgb, width, height } => {
                    Some(self.image_input_of(rgb, *width, *height)?)
                }
                SeenImage::Input(_) => None,
            };
            if let Some(v) = input {
                self.history[k].image = SeenImage::Input(v);
            }
        }
        let c = &self.config;
        let (to, tp, a) = (c.obs_horizon, c.pred_horizon, c.action_dim);
        let [ci, hi, wi] = c.image_input_shape();
        let mut img = Vec::with_capacity(to * ci * hi * wi);
        let mut st = Vec::with_capacity(to * c.state_dim);
        // Oldest first; at the start of an episode the first observation repeated (Chi's
        // padding), encoded once.
        let len = self.history.len();
        if len == 0 {
            return Err(config_err("no observation to act on"));
        }
        for i in 0..to {
            let seen = &self.history[(i + len).saturating_sub(to)];
            if let SeenImage::Input(input) = &seen.image {
                img.extend_from_slice(input);
            }
            st.extend_from_slice(&seen.state);
        }
        let dev = &self.device;
        let images = Tensor::<5>::from_data(TensorData::new(img, [1, to, ci, hi, wi]), dev);
        let state = Tensor::<3>::from_data(TensorData::new(st, [1, to, c.state_dim]), dev);
        let ids = (c.n_instructions > 0).then(|| {
            Tensor::<1, Int>::from_data(TensorData::new(vec![self.instruction as i64], [1]), dev)
        });
        let cond = self.model.encode(images, state, ids);
        let mut noise: Vec<f32> = self.rng.gaussian_vec(tp * a);
        noise.iter_mut().for_each(|v| *v *= self.noise_scale);
        let noise = Tensor::<3>::from_data(TensorData::new(noise, [1, tp, a]), dev);
        let mut out = self
            .model
            .sample(&self.process, cond, noise)
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| PolicyError::NonFinite(format!("reading the sampled actions: {e:?}")))?;
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFinite(format!(
                "sampled action value {i} is {} (diverged or mismatched weights)",
                out[i]
            )));
        }
        self.action_norm.denormalize(&mut out);
        make_absolute(&mut out, &self.last_state, &self.config);
        if a != Action::DIM {
            return Err(config_err(format!(
                "the policy predicts {a}-dimensional actions, the robot takes {}",
                Action::DIM
            )));
        }
        Ok(out
            .chunks_exact(a)
            .map(|r| [r[0], r[1], r[2], r[3], r[4]])
            .collect())
    }

    /// Push an observation into the history.
    fn push(&mut self, obs: &Observation) -> Result<()> {
        let item = self.observe(obs)?;
        self.last_state = obs.state.to_vec();
        let to = self.config.obs_horizon;
        self.history.push_back(item);
        while self.history.len() > to {
            self.history.pop_front();
        }
        Ok(())
    }
}

impl Policy for DiffusionPolicyRunner {
    fn name(&self) -> &str {
        self.config.objective.method_name()
    }

    fn instructions(&self) -> Option<Vec<String>> {
        (!self.instructions.is_empty()).then(|| self.instructions.clone())
    }

    fn sampling_noise_scale(&self) -> Option<f32> {
        Some(self.noise_scale)
    }

    fn seed_episode(&mut self, episode_seed: u64) {
        self.episode_seed = Some(episode_seed);
    }

    fn reset(&mut self, _task: &str, instruction: usize) {
        self.history.clear();
        self.queue.clear();
        self.instruction = instruction;
        // The episode's own seed when the harness gave one (then the samples do not depend on
        // the episodes run before), else the count of episodes so far.
        let stream = match self.episode_seed.take() {
            Some(s) => SplitMix64::new(s).next_u64(),
            None => self.episodes,
        };
        self.rng = SplitMix64::new(self.seed.wrapping_add(stream));
        self.episodes += 1;
    }

    fn act(&mut self, obs: &Observation) -> Result<Command> {
        if let Some(t) = &self.task {
            if *t != obs.task {
                return Err(config_err(format!(
                    "this Diffusion Policy was trained for task {t}, asked to act in {}",
                    obs.task
                )));
            }
        }
        let n = self.config.n_instructions;
        if n > 0 && obs.instruction >= n {
            return Err(config_err(format!(
                "instruction {} out of range: the policy knows {n}",
                obs.instruction
            )));
        }
        self.instruction = obs.instruction;
        self.push(obs)?;
        if self.queue.is_empty() {
            let chunk = self.sample_chunk()?;
            let start = self.config.obs_horizon - 1;
            self.queue
                .extend(chunk[start..start + self.exec_horizon].iter().copied());
        }
        let a = self
            .queue
            .pop_front()
            .ok_or_else(|| config_err("empty action chunk"))?;
        Ok(Command::Action(Action::from_slice(&a)?))
    }
}

// ---------------------------------------------------------------------------------------------
// Timing

/// The latency of one action chunk.
#[derive(Debug, Clone, Serialize)]
pub struct ChunkBench {
    /// `dp` or `flow-matching`.
    pub method: String,
    /// Median milliseconds of one chunk: resize + crop of the frame, encoding the history,
    /// `inference_steps` denoising steps, denormalisation.
    pub median_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    pub repeats: usize,
    pub inference_steps: usize,
}

/// Time `repeats` chunks (after two warm-up chunks) of `runner` on a synthetic 224×224
/// observation.
pub fn bench_chunk(runner: &mut DiffusionPolicyRunner, repeats: usize) -> Result<ChunkBench> {
    let size = 224u32;
    let mut rgb = vec![0u8; (size * size * 3) as usize];
    let mut r = SplitMix64::new(1);
    for p in rgb.iter_mut() {
        *p = r.below(256) as u8;
    }
    let obs = Observation {
        rgb,
        width: size,
        height: size,
        state: [0.0, -0.1, 0.2, 0.0, 0.0],
        instruction: 0,
        task: runner.task.clone().unwrap_or_default(),
        step: 0,
    };
    runner.reset(&obs.task, 0);
    let repeats = repeats.max(1);
    let mut ms = Vec::with_capacity(repeats);
    for i in 0..repeats + 2 {
        let t = Instant::now();
        runner.push(&obs)?;
        let chunk = runner.sample_chunk()?;
        std::hint::black_box(chunk);
        if i >= 2 {
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    ms.sort_by(f64::total_cmp);
    Ok(ChunkBench {
        method: runner.name().to_string(),
        median_ms: ms[ms.len() / 2],
        min_ms: ms[0],
        max_ms: ms[ms.len() - 1],
        repeats,
        inference_steps: runner.config.inference_steps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoder_grids_are_kept_channels_first() {
        use reset_encoders::cnn::{SimCnn, SimCnnConfig};
        let dev = Device::flex();
        let config = SimCnnConfig {
            widths: [4, 4, 4],
            channels: 5,
            grid: 6,
            ..SimCnnConfig::default()
        };
        let encoder =
            SimCnnEncoder::new(SimCnn::new(&config, 7, &dev), config, &dev).expect("encoder");
        let (w, h) = (64, 48);
        let frames: Vec<Vec<u8>> = (0..2)
            .map(|f| {
                (0..w * h * 3)
                    .map(|i| ((i * 7 + f * 13) % 251) as u8)
                    .collect()
            })
            .collect();
        let views: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
        let ours = encode_frames(&encoder, &views, w, h).expect("encode");
        // The encoder's own layout is [N, G_h, G_w, C].
        let mut rgb = frames.concat();
        let direct = encoder
            .encode(frames_from_rgb8(&rgb, 2, h, w, &dev).expect("frames"))
            .expect("direct");
        let [_, gh, gw, c] = direct.dims();
        let (_, values) = to_host(direct);
        assert_eq!(ours.len(), 2);
        for (n, grid) in ours.iter().enumerate() {
            assert_eq!(grid.len(), c * gh * gw);
            for p in 0..gh * gw {
                for ch in 0..c {
                    assert_eq!(grid[ch * gh * gw + p], values[(n * gh * gw + p) * c + ch]);
                }
            }
        }
        // A frame of the wrong size is a message, not a panic.
        rgb.truncate(10);
        assert!(encode_frames(&encoder, &[&rgb], w, h).is_err());
    }

    #[test]
    fn execution_horizon_and_sampling_steps_can_be_overridden_within_bounds() {
        let config = DiffusionPolicyConfig::cpu(); // To 2, Tp 16, Ta 8
        let dev = Device::flex();
        let runner = || DiffusionPolicyRunner::untrained(&config, &dev, 0).expect("runner");
        assert_eq!(runner().exec_horizon, 8);
        // A chunk holds Tp − To + 1 = 15 actions from the current step on.
        assert_eq!(runner().with_exec_horizon(15).expect("15").exec_horizon, 15);
        for bad in [0, 16] {
            let e = runner().with_exec_horizon(bad).err().expect("out of range");
            assert!(e.to_string().contains("1 to 15"), "{e}");
        }
        let r = runner().with_inference_steps(25).expect("25 steps");
        assert_eq!(r.config.inference_steps, 25);
        assert!(runner().with_inference_steps(0).is_err());
        assert!(runner().with_inference_steps(101).is_err());
    }

    #[test]
    fn noise_scale_zero_makes_the_chunk_independent_of_the_seed() {
        let config = DiffusionPolicyConfig {
            down_dims: vec![16, 32],
            ..DiffusionPolicyConfig::cpu()
        };
        let dev = Device::flex();
        let obs = Observation {
            rgb: (0..224 * 224 * 3).map(|i| (i % 251) as u8).collect(),
            width: 224,
            height: 224,
            state: [0.0, -0.1, 0.2, 0.0, 0.0],
            instruction: 0,
            task: String::new(),
            step: 0,
        };
        let chunk = |scale: f32, seed: u64| {
            let mut r = DiffusionPolicyRunner::untrained(&config, &dev, 0)
                .expect("runner")
                .with_noise_scale(scale)
                .expect("scale")
                .with_seed(seed);
            r.reset("", 0);
            r.push(&obs).expect("push");
            r.sample_chunk().expect("chunk")
        };
        assert_eq!(chunk(0.0, 1), chunk(0.0, 2));
        assert_ne!(chunk(1.0, 1), chunk(1.0, 2));
        assert_ne!(chunk(0.5, 1), chunk(1.0, 1));
        let runner = || DiffusionPolicyRunner::untrained(&config, &dev, 0).expect("runner");
        for bad in [-0.5, f32::NAN, f32::INFINITY] {
            let e = runner().with_noise_scale(bad).err().expect("refused");
            assert!(e.to_string().contains("noise scale"), "{e}");
        }
    }

    #[test]
    fn area_resize_averages_and_keeps_constants() {
        // A constant image stays constant at any ratio.
        let img = vec![77u8; 224 * 224 * 3];
        let out = resize_area(&img, 224, 224, 96).unwrap();
        assert_eq!(out.len(), 96 * 96 * 3);
        assert!(out.iter().all(|&v| v == 77));
        // 4×4 → 2×2 is the mean of each 2×2 block.
        let mut img = vec![0u8; 4 * 4 * 3];
        for y in 0..4 {
            for x in 0..4 {
                img[(y * 4 + x) * 3] = (10 * (y * 4 + x)) as u8;
            }
        }
        let out = resize_area(&img, 4, 4, 2).unwrap();
        assert_eq!(out[0], 25); // (0 + 10 + 40 + 50) / 4
        assert_eq!(out[3], 45); // (20 + 30 + 60 + 70) / 4
                                // 3 → 2: the middle pixel is shared half and half.
        let row = [0u8, 0, 0, 90, 0, 0, 180, 0, 0];
        let out = resize_area(&[row, row, row].concat(), 3, 3, 2).unwrap();
        assert_eq!(out[0], 30); // (0·1 + 90·0.5) / 1.5
        assert_eq!(out[3], 150); // (90·0.5 + 180·1) / 1.5
        assert!(resize_area(&[0u8; 5], 2, 2, 1).is_err());
    }
}
