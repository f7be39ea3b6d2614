//! DINOv2 vision transformers as frozen patch-feature encoders.
//!
//! - M. Oquab et al., "DINOv2: Learning Robust Visual Features without Supervision", TMLR 2024
//!   (arXiv:2304.07193, 2023).
//! - T. Darcet et al., "Vision Transformers Need Registers", ICLR 2024 (arXiv:2309.16588).
//!
//! ViT-S/B/L/G with patch 14, with and without register tokens, loaded from Hugging Face
//! checkpoints (`facebook/dinov2-{small,base,large,giant}` and
//! `facebook/dinov2-with-registers-*`): a directory with `config.json` and `model.safetensors`
//! using the hub's key names (`embeddings.patch_embeddings.projection.weight`,
//! `encoder.layer.N.attention.attention.query.weight`, `…layer_scale1.lambda1`,
//! `…mlp.fc1` or, for the giant's SwiGLU FFN, `…mlp.weights_in` / `…mlp.weights_out`,
//! `layernorm.weight`, …); an optional `dinov2.` prefix (classification checkpoints) is accepted.
//!
//! Numerics follow `transformers` 5.27 (`modeling_dinov2.py`, `modeling_dinov2_with_registers.py`):
//! the input is normalised with ImageNet mean/std; the trained position grid is resized to the
//! input's patch grid bicubically with `size=(H/14, W/14)`, `align_corners=False`, without
//! antialiasing for DINOv2 and with antialiasing for DINOv2-with-registers (HF's current code;
//! the original repository's `+0.1` scale-factor offset is not used). The output is the final
//! LayerNorm's patch tokens with CLS and registers removed (`x_norm_patchtokens`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use burn::prelude::*;
use burn::tensor::activation::{gelu, silu};
use burn::tensor::module::{attention, conv2d, layer_norm, linear};
use burn::tensor::ops::{AttentionModuleOptions, ConvOptions};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use crate::encoder::{check_frames, Encoder};
use crate::error::{EncoderError, Result};
use crate::hash::tensors_hash;
use crate::interp::bicubic_chw;

/// ImageNet RGB mean and standard deviation (the DINOv2 image processor's).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`IMAGENET_MEAN`].
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

fn default_hidden() -> usize {
    768
}
fn default_layers() -> usize {
    12
}
fn default_heads() -> usize {
    12
}
fn default_mlp_ratio() -> f64 {
    4.0
}
fn default_act() -> String {
    "gelu".into()
}
fn default_eps() -> f64 {
    1e-6
}
fn default_image() -> usize {
    224
}
fn default_patch() -> usize {
    14
}
fn default_channels() -> usize {
    3
}
fn default_true() -> bool {
    true
}
fn default_model_type() -> String {
    "dinov2".into()
}

/// The fields of a Hugging Face `Dinov2Config` / `Dinov2WithRegistersConfig` that shape the
/// network (defaults are HF's). Unknown fields are ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dinov2Config {
    #[serde(default = "default_model_type")]
    pub model_type: String,
    #[serde(default = "default_hidden")]
    pub hidden_size: usize,
    #[serde(default = "default_layers")]
    pub num_hidden_layers: usize,
    #[serde(default = "default_heads")]
    pub num_attention_heads: usize,
    #[serde(default = "default_mlp_ratio")]
    pub mlp_ratio: f64,
    #[serde(default = "default_act")]
    pub hidden_act: String,
    #[serde(default = "default_eps")]
    pub layer_norm_eps: f64,
    #[serde(default = "default_image")]
    pub image_size: usize,
    #[serde(default = "default_patch")]
    pub patch_size: usize,
    #[serde(default = "default_channels")]
    pub num_channels: usize,
    #[serde(default = "default_true")]
    pub qkv_bias: bool,
    #[serde(default)]
    pub use_swiglu_ffn: bool,
    /// Register tokens; absent in plain DINOv2 configs (0), HF's default is 4 for
    /// `dinov2_with_registers`.
    #[serde(default)]
    pub num_register_tokens: Option<usize>,
}

impl Dinov2Config {
    /// Read and check a `config.json`.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| EncoderError::io(path, e))?;
        let config: Self = serde_json::from_str(&text).map_err(|source| EncoderError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        config.validate(path)?;
        Ok(config)
    }

    /// Whether this is the with-registers architecture.
    pub fn with_registers(&self) -> bool {
        self.model_type == "dinov2_with_registers"
    }

    /// Number of register tokens (0 for plain DINOv2).
    pub fn registers(&self) -> usize {
        if self.with_registers() {
            self.num_register_tokens.unwrap_or(4)
        } else {
            0
        }
    }

    /// Hidden width of the MLP: `hidden·mlp_ratio`, or for SwiGLU two thirds of it rounded
    /// up to a multiple of 8 (4096 for ViT-g).
    pub fn mlp_hidden(&self) -> usize {
        let h = (self.hidden_size as f64 * self.mlp_ratio) as usize;
        if self.use_swiglu_ffn {
            (h * 2 / 3).div_ceil(8) * 8
        } else {
            h
        }
    }

    fn validate(&self, path: &Path) -> Result<()> {
        let bad = |field: &str, message: String| EncoderError::Config {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        if !matches!(self.model_type.as_str(), "dinov2" | "dinov2_with_registers") {
            return Err(bad(
                "model_type",
                format!(
                    "`{}` is not dinov2 or dinov2_with_registers",
                    self.model_type
                ),
            ));
        }
        if self.hidden_size == 0 || self.num_attention_heads == 0 {
            return Err(bad("hidden_size", "must be positive".into()));
        }
        if self.hidden_size % self.num_attention_heads != 0 {
            return Err(bad(
                "num_attention_heads",
                format!(
                    "{} does not divide hidden_size {}",
                    self.num_attention_heads, self.hidden_size
                ),
            ));
        }
        if self.hidden_act != "gelu" {
            return Err(bad(
                "hidden_act",
                format!("`{}` is not supported (only `gelu`)", self.hidden_act),
            ));
        }
        if self.num_channels != 3 {
            return Err(bad(
                "num_channels",
                format!("{} (RGB only)", self.num_channels),
            ));
        }
        if self.patch_size == 0 || self.image_size < self.patch_size {
            return Err(bad("patch_size", "must be in 1..=image_size".into()));
        }
        if self.mlp_ratio.is_nan()
            || self.mlp_ratio <= 0.0
            || self.layer_norm_eps.is_nan()
            || self.layer_norm_eps <= 0.0
        {
            return Err(bad(
                "mlp_ratio",
                "mlp_ratio and layer_norm_eps must be > 0".into(),
            ));
        }
        Ok(())
    }

    /// The short name of this size: `dinov2-vitb14`, `dinov2-vitg14-reg`, …
    pub fn short_name(&self) -> String {
        let size = match self.hidden_size {
            384 => "vits".to_string(),
            768 => "vitb".to_string(),
            1024 => "vitl".to_string(),
            1536 => "vitg".to_string(),
            d => format!("d{d}-l{}-", self.num_hidden_layers),
        };
        let reg = if self.with_registers() { "-reg" } else { "" };
        format!("dinov2-{size}{}{reg}", self.patch_size)
    }
}

/// Reads tensors of one checkpoint, with errors naming the file and the tensor.
struct Reader<'a> {
    path: &'a Path,
    config_path: &'a Path,
    st: SafeTensors<'a>,
    prefix: &'static str,
    device: &'a Device,
}

impl Reader<'_> {
    fn has(&self, name: &str) -> bool {
        self.st.tensor(&format!("{}{name}", self.prefix)).is_ok()
    }

    fn shape(&self, name: &str) -> Result<Vec<usize>> {
        let full = format!("{}{name}", self.prefix);
        let view = self
            .st
            .tensor(&full)
            .map_err(|_| EncoderError::MissingTensor {
                path: self.path.to_path_buf(),
                name: full.clone(),
            })?;
        Ok(view.shape().to_vec())
    }

    /// The tensor's values as f32, checked against `shape`.
    fn values(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let full = format!("{}{name}", self.prefix);
        let view = self
            .st
            .tensor(&full)
            .map_err(|_| EncoderError::MissingTensor {
                path: self.path.to_path_buf(),
                name: full.clone(),
            })?;
        if view.shape() != shape {
            return Err(EncoderError::TensorShape {
                path: self.path.to_path_buf(),
                name: full,
                expected: shape.to_vec(),
                found: view.shape().to_vec(),
            });
        }
        let bytes = view.data();
        let values: Vec<f32> = match view.dtype() {
            safetensors::Dtype::F32 => bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            safetensors::Dtype::F16 => bytes
                .chunks_exact(2)
                .map(|b| burn::tensor::f16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            safetensors::Dtype::BF16 => bytes
                .chunks_exact(2)
                .map(|b| burn::tensor::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                .collect(),
            other => {
                return Err(EncoderError::TensorDtype {
                    path: self.path.to_path_buf(),
                    name: full,
                    dtype: format!("{other:?}"),
                })
            }
        };
        if values.iter().any(|v| !v.is_finite()) {
            return Err(EncoderError::NonFiniteTensor {
                path: self.path.to_path_buf(),
                name: full,
            });
        }
        Ok(values)
    }

    fn tensor<const D: usize>(&self, name: &str, shape: [usize; D]) -> Result<Tensor<D>> {
        let v = self.values(name, &shape)?;
        Ok(Tensor::from_data(TensorData::new(v, shape), self.device))
    }

    /// A PyTorch `nn.Linear` weight `[out, in]` as burn's `[in, out]`.
    fn linear_weight(&self, name: &str, out: usize, inp: usize) -> Result<Vec<f32>> {
        let v = self.values(name, &[out, inp])?;
        let mut t = vec![0f32; v.len()];
        for o in 0..out {
            for i in 0..inp {
                t[i * out + o] = v[o * inp + i];
            }
        }
        Ok(t)
    }

    fn linear(&self, prefix: &str, out: usize, inp: usize) -> Result<(Tensor<2>, Tensor<1>)> {
        let w = self.linear_weight(&format!("{prefix}.weight"), out, inp)?;
        let w = Tensor::from_data(TensorData::new(w, [inp, out]), self.device);
        let b = self.tensor(&format!("{prefix}.bias"), [out])?;
        Ok((w, b))
    }

    fn config_error(&self, field: &str, message: String) -> EncoderError {
        EncoderError::Config {
            path: self.config_path.to_path_buf(),
            field: field.into(),
            message,
        }
    }
}

#[derive(Debug)]
struct Norm {
    gamma: Tensor<1>,
    beta: Tensor<1>,
}

#[derive(Debug)]
enum Mlp {
    Gelu {
        fc1: (Tensor<2>, Tensor<1>),
        fc2: (Tensor<2>, Tensor<1>),
    },
    /// `weights_in` holds gate and up projections stacked (`[2·hidden, C]` in PyTorch layout).
    SwiGlu {
        hidden: usize,
        w_in: (Tensor<2>, Tensor<1>),
        w_out: (Tensor<2>, Tensor<1>),
    },
}

#[derive(Debug)]
struct Layer {
    norm1: Norm,
    /// Query, key and value fused: `[C, 3C]`.
    qkv: (Tensor<2>, Tensor<1>),
    out: (Tensor<2>, Tensor<1>),
    ls1: Tensor<1>,
    norm2: Norm,
    mlp: Mlp,
    ls2: Tensor<1>,
}

/// A loaded DINOv2 encoder (inference only).
#[derive(Debug)]
pub struct Dinov2 {
    config: Dinov2Config,
    name: String,
    hash: String,
    device: Device,
    patch_w: Tensor<4>,
    patch_b: Tensor<1>,
    cls: Tensor<3>,
    registers: Option<Tensor<3>>,
    /// Trained position embeddings of the patches, `[C, n, n]` on the host (CLS's apart).
    pos_patches: Vec<f32>,
    pos_side: usize,
    pos_cls: Tensor<3>,
    pos_cache: Mutex<HashMap<[usize; 2], Tensor<3>>>,
    layers: Vec<Layer>,
    final_norm: Norm,
    mean: Tensor<4>,
    std: Tensor<4>,
}

impl Dinov2 {
    /// Load from a Hugging Face model directory (`config.json` + `model.safetensors`), or from
    /// a `.safetensors` file with its `config.json` beside it.
    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        if let Err(e) = std::fs::metadata(path) {
            return Err(EncoderError::io(path, e));
        }
        let (config, weights) = if path.is_dir() {
            (path.join("config.json"), path.join("model.safetensors"))
        } else {
            let dir = path.parent().unwrap_or(Path::new("."));
            (dir.join("config.json"), path.to_path_buf())
        };
        Self::load_files(&config, &weights, device)
    }

    /// Load from an explicit `config.json` and safetensors file.
    pub fn load_files(config_path: &Path, weights_path: &Path, device: &Device) -> Result<Self> {
        let config = Dinov2Config::from_file(config_path)?;
        let bytes = std::fs::read(weights_path).map_err(|e| EncoderError::io(weights_path, e))?;
        Self::from_bytes(config, config_path, &bytes, weights_path, device)
    }

    /// Build from a parsed configuration and the bytes of a safetensors checkpoint (the paths
    /// only name the sources in errors).
    pub fn from_bytes(
        config: Dinov2Config,
        config_path: &Path,
        bytes: &[u8],
        weights_path: &Path,
        device: &Device,
    ) -> Result<Self> {
        config.validate(config_path)?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| EncoderError::Safetensors {
            path: weights_path.to_path_buf(),
            message: e.to_string(),
        })?;
        let prefix = if st.tensor("embeddings.cls_token").is_err()
            && st.tensor("dinov2.embeddings.cls_token").is_ok()
        {
            "dinov2."
        } else {
            ""
        };
        let hash = tensors_hash(st.tensors().iter().map(|(name, view)| {
            (
                name.as_str(),
                format!("{:?}", view.dtype()),
                view.shape(),
                view.data(),
            )
        }));
        // `tensors()` borrows the views; the hash needs them only here.
        let r = Reader {
            path: weights_path,
            config_path,
            st,
            prefix,
            device,
        };
        Self::build(config, &r, hash, device)
    }

    fn build(config: Dinov2Config, r: &Reader, hash: String, device: &Device) -> Result<Self> {
        let c = config.hidden_size;
        let p = config.patch_size;
        // Check the configuration against the weights before reading them, so that a
        // mismatching config.json is reported as such rather than as a bad tensor.
        let cls_shape = r.shape("embeddings.cls_token")?;
        if cls_shape.len() != 3 || cls_shape[2] != c {
            return Err(r.config_error(
                "hidden_size",
                format!(
                    "{c}, but the weights are {:?} wide (embeddings.cls_token {cls_shape:?} in {})",
                    cls_shape.last(),
                    r.path.display()
                ),
            ));
        }
        let side = config.image_size / p;
        let pos_shape = r.shape("embeddings.position_embeddings")?;
        if pos_shape != [1, side * side + 1, c] {
            return Err(r.config_error(
                "image_size",
                format!(
                    "{} / patch {p} implies {} position embeddings, the weights hold {pos_shape:?} \
                     (embeddings.position_embeddings in {})",
                    config.image_size,
                    side * side + 1,
                    r.path.display()
                ),
            ));
        }
        let n_layers = config.num_hidden_layers;
        let layer_key = |i: usize| format!("encoder.layer.{i}.norm1.weight");
        if !r.has(&layer_key(n_layers.saturating_sub(1))) || r.has(&layer_key(n_layers)) {
            let mut found = 0;
            while r.has(&layer_key(found)) {
                found += 1;
            }
            return Err(r.config_error(
                "num_hidden_layers",
                format!("{n_layers}, but {} holds {found} layers", r.path.display()),
            ));
        }
        let regs = config.registers();
        let has_regs = r.has("embeddings.register_tokens");
        if (regs > 0) != has_regs {
            return Err(r.config_error(
                "model_type",
                format!(
                    "`{}` with {regs} registers, but {} {} `embeddings.register_tokens`",
                    config.model_type,
                    r.path.display(),
                    if has_regs { "has" } else { "lacks" }
                ),
            ));
        }
        let swiglu_in_weights = r.has("encoder.layer.0.mlp.weights_in.weight");
        if swiglu_in_weights != config.use_swiglu_ffn {
            return Err(r.config_error(
                "use_swiglu_ffn",
                format!(
                    "{}, but {} {} SwiGLU weights (`mlp.weights_in`)",
                    config.use_swiglu_ffn,
                    r.path.display(),
                    if swiglu_in_weights { "has" } else { "has no" }
                ),
            ));
        }

        let patch_w = r.tensor(
            "embeddings.patch_embeddings.projection.weight",
            [c, 3, p, p],
        )?;
        let patch_b = r.tensor("embeddings.patch_embeddings.projection.bias", [c])?;
        let cls = r.tensor("embeddings.cls_token", [1, 1, c])?;
        let registers = if regs > 0 {
            Some(r.tensor("embeddings.register_tokens", [1, regs, c])?)
        } else {
            None
        };
        let pos = r.values("embeddings.position_embeddings", &[1, side * side + 1, c])?;
        let pos_cls = Tensor::from_data(TensorData::new(pos[..c].to_vec(), [1, 1, c]), device);
        // [N, C] → [C, n, n] for the resampler.
        let mut pos_patches = vec![0f32; side * side * c];
        for t in 0..side * side {
            for ch in 0..c {
                pos_patches[ch * side * side + t] = pos[(t + 1) * c + ch];
            }
        }
        let hidden = config.mlp_hidden();
        let norm = |name: &str| -> Result<Norm> {
            Ok(Norm {
                gamma: r.tensor(&format!("{name}.weight"), [c])?,
                beta: r.tensor(&format!("{name}.bias"), [c])?,
            })
        };
        let mut layers = Vec::with_capacity(n_layers);
        for i in 0..n_layers {
            let l = format!("encoder.layer.{i}");
            let mut qkv_w = vec![0f32; c * 3 * c];
            let mut qkv_b = Vec::with_capacity(3 * c);
            for (k, part) in ["query", "key", "value"].iter().enumerate() {
                let name = format!("{l}.attention.attention.{part}");
                let w = r.linear_weight(&format!("{name}.weight"), c, c)?;
                for row in 0..c {
                    qkv_w[row * 3 * c + k * c..row * 3 * c + (k + 1) * c]
                        .copy_from_slice(&w[row * c..(row + 1) * c]);
                }
                if config.qkv_bias {
                    qkv_b.extend(r.values(&format!("{name}.bias"), &[c])?);
                } else {
                    qkv_b.extend(std::iter::repeat_n(0.0, c));
                }
            }
            let qkv = (
                Tensor::from_data(TensorData::new(qkv_w, [c, 3 * c]), device),
                Tensor::from_data(TensorData::new(qkv_b, [3 * c]), device),
            );
            let mlp = if config.use_swiglu_ffn {
                let found = r.shape(&format!("{l}.mlp.weights_out.weight"))?;
                if found != [c, hidden] {
                    return Err(EncoderError::TensorShape {
                        path: r.path.to_path_buf(),
                        name: format!("{}{l}.mlp.weights_out.weight", r.prefix),
                        expected: vec![c, hidden],
                        found,
                    });
                }
                Mlp::SwiGlu {
                    hidden,
                    w_in: r.linear(&format!("{l}.mlp.weights_in"), 2 * hidden, c)?,
                    w_out: r.linear(&format!("{l}.mlp.weights_out"), c, hidden)?,
                }
            } else {
                Mlp::Gelu {
                    fc1: r.linear(&format!("{l}.mlp.fc1"), hidden, c)?,
                    fc2: r.linear(&format!("{l}.mlp.fc2"), c, hidden)?,
                }
            };
            layers.push(Layer {
                norm1: norm(&format!("{l}.norm1"))?,
                qkv,
                out: r.linear(&format!("{l}.attention.output.dense"), c, c)?,
                ls1: r.tensor(&format!("{l}.layer_scale1.lambda1"), [c])?,
                norm2: norm(&format!("{l}.norm2"))?,
                mlp,
                ls2: r.tensor(&format!("{l}.layer_scale2.lambda1"), [c])?,
            });
        }
        let final_norm = norm("layernorm")?;
        let stat =
            |v: [f32; 3]| Tensor::from_data(TensorData::new(v.to_vec(), [1, 3, 1, 1]), device);
        Ok(Self {
            name: config.short_name(),
            config,
            hash,
            device: device.clone(),
            patch_w,
            patch_b,
            cls,
            registers,
            pos_patches,
            pos_side: side,
            pos_cls,
            pos_cache: Mutex::new(HashMap::new()),
            layers,
            final_norm,
            mean: stat(IMAGENET_MEAN),
            std: stat(IMAGENET_STD),
        })
    }

    /// The configuration it was loaded with.
    pub fn config(&self) -> &Dinov2Config {
        &self.config
    }

    /// Position embeddings for a `gh`×`gw` patch grid: `[1, 1 + gh·gw, C]`.
    fn position_embeddings(&self, gh: usize, gw: usize) -> Tensor<3> {
        if let Ok(cache) = self.pos_cache.lock() {
            if let Some(t) = cache.get(&[gh, gw]) {
                return t.clone();
            }
        }
        let c = self.config.hidden_size;
        let n = self.pos_side;
        let resized = bicubic_chw(
            &self.pos_patches,
            c,
            [n, n],
            [gh, gw],
            self.config.with_registers(),
        );
        let patches =
            Tensor::<3>::from_data(TensorData::new(resized, [c, gh * gw, 1]), &self.device)
                .reshape([1, c, gh * gw])
                .swap_dims(1, 2);
        let t = Tensor::cat(vec![self.pos_cls.clone(), patches], 1);
        if let Ok(mut cache) = self.pos_cache.lock() {
            cache.insert([gh, gw], t.clone());
        }
        t
    }

    /// All final-LayerNorm tokens.
    ///
    /// - `frames`: `[B, 3, H, W]` RGB in `[0, 1]`
    /// - returns: `[B, 1 + R + H_p·W_p, C]` (CLS, R registers, patches in row-major order)
    pub fn forward_tokens(&self, frames: Tensor<4>) -> Result<Tensor<3>> {
        let p = self.config.patch_size;
        let [b, h, w] = check_frames(&self.name, &frames, p)?;
        let (gh, gw) = (h / p, w / p);
        let c = self.config.hidden_size;
        let x = (frames - self.mean.clone()) / self.std.clone();
        let options = ConvOptions::new([p, p], [0, 0], [1, 1], 1);
        let patches = conv2d(x, self.patch_w.clone(), Some(self.patch_b.clone()), options);
        let patches = patches.reshape([b, c, gh * gw]).swap_dims(1, 2);
        let cls = self.cls.clone().expand([b, 1, c]);
        let mut x = Tensor::cat(vec![cls, patches], 1) + self.position_embeddings(gh, gw);
        if let Some(regs) = &self.registers {
            let r = regs.dims()[1];
            let head = x.clone().narrow(1, 0, 1);
            let tail = x.narrow(1, 1, gh * gw);
            x = Tensor::cat(vec![head, regs.clone().expand([b, r, c]), tail], 1);
        }
        let eps = self.config.layer_norm_eps;
        let heads = self.config.num_attention_heads;
        let hd = c / heads;
        let t = x.dims()[1];
        for layer in &self.layers {
            let y = layer_norm(
                x.clone(),
                layer.norm1.gamma.clone(),
                Some(layer.norm1.beta.clone()),
                eps,
            );
            let qkv = linear(y, layer.qkv.0.clone(), Some(layer.qkv.1.clone()));
            let qkv = qkv.reshape([b, t, 3, heads, hd]).permute([2, 0, 3, 1, 4]);
            let part = |k: usize| qkv.clone().narrow(0, k, 1).reshape([b, heads, t, hd]);
            let a = attention(
                part(0),
                part(1),
                part(2),
                None,
                None,
                AttentionModuleOptions::default(),
            );
            let a = a.swap_dims(1, 2).reshape([b, t, c]);
            let a = linear(a, layer.out.0.clone(), Some(layer.out.1.clone()));
            x = x + a * layer.ls1.clone().reshape([1, 1, c]);
            let y = layer_norm(
                x.clone(),
                layer.norm2.gamma.clone(),
                Some(layer.norm2.beta.clone()),
                eps,
            );
            let m = match &layer.mlp {
                Mlp::Gelu { fc1, fc2 } => {
                    let hmid = gelu(linear(y, fc1.0.clone(), Some(fc1.1.clone())));
                    linear(hmid, fc2.0.clone(), Some(fc2.1.clone()))
                }
                Mlp::SwiGlu {
                    hidden,
                    w_in,
                    w_out,
                } => {
                    let x12 = linear(y, w_in.0.clone(), Some(w_in.1.clone()));
                    let gate = x12.clone().narrow(2, 0, *hidden);
                    let up = x12.narrow(2, *hidden, *hidden);
                    linear(silu(gate) * up, w_out.0.clone(), Some(w_out.1.clone()))
                }
            };
            x = x + m * layer.ls2.clone().reshape([1, 1, c]);
        }
        Ok(layer_norm(
            x,
            self.final_norm.gamma.clone(),
            Some(self.final_norm.beta.clone()),
            eps,
        ))
    }
}

impl Encoder for Dinov2 {
    fn name(&self) -> &str {
        &self.name
    }

    fn weight_hash(&self) -> &str {
        &self.hash
    }

    fn grid(&self, height: usize, width: usize) -> Result<[usize; 2]> {
        let p = self.config.patch_size;
        if height < p || width < p {
            return Err(EncoderError::InputShape {
                encoder: self.name.clone(),
                found: vec![height, width],
                message: format!("frames must be at least {p}×{p} pixels"),
            });
        }
        Ok([height / p, width / p])
    }

    fn channels(&self) -> usize {
        self.config.hidden_size
    }

    fn device(&self) -> &Device {
        &self.device
    }

    /// - `frames`: `[B, 3, H, W]` RGB in `[0, 1]`
    /// - returns: `[B, H/14, W/14, C]`, the final-LayerNorm patch tokens (`x_norm_patchtokens`)
    fn encode(&self, frames: Tensor<4>) -> Result<Tensor<4>> {
        let [b, _, h, w] = frames.dims();
        let [gh, gw] = self.grid(h, w)?;
        let tokens = self.forward_tokens(frames)?;
        let skip = 1 + self.config.registers();
        let c = self.config.hidden_size;
        Ok(tokens.narrow(1, skip, gh * gw).reshape([b, gh, gw, c]))
    }
}

/// The paths a Hugging Face model directory is expected to hold.
pub fn model_files(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join("config.json"), dir.join("model.safetensors"))
}
