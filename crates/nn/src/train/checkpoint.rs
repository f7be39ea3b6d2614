//! Checkpoints: weights as safetensors (with the model's JSON config in the file's metadata),
//! burn's AdamW state, an optional EMA copy, and a `state.json` with the step, the full
//! config and the caller's RNG/loop state.
//!
//! ## Layout and atomicity
//!
//! ```text
//! RUN/ckpt-00000040/model.safetensors   weights, metadata {"config": …, "format": …}
//!                   optimizer.bpk       burn's optimizer record (burnpack)
//!                   ema.safetensors     optional
//!                   state.json          {"format", "step", "config", "state"}
//! RUN/latest                            "ckpt-00000040"
//! ```
//!
//! A checkpoint is first written to `RUN/ckpt-N.tmp/` (every file written and `fsync`ed), the
//! directory is renamed to `RUN/ckpt-N`, and only then is `RUN/latest` replaced atomically
//! ([`super::atomic`]). A crash at any point leaves `latest` naming a complete checkpoint.
//! The previous `keep − 1` checkpoints are kept, older ones removed.
//!
//! Fault injection (for the crash test): with `RESET_NN_ABORT_DURING_CHECKPOINT=S` in the
//! environment, the process aborts while `model.safetensors` of the first checkpoint with
//! step ≥ S is half written.
//!
//! ## Loading
//!
//! [`load_weights`] checks the file before touching the model and reports one typed error that
//! names the file and the tensor or config field: unreadable or truncated file, missing tensor,
//! wrong shape, unexpected tensor, config mismatch.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Bytes;
use serde_json::{json, Value};

use super::atomic::{atomic_write, atomic_write_with, sync_dir};

/// Format tag written into checkpoints.
pub const FORMAT: &str = "reset-nn-checkpoint-1";
/// Environment variable of the crash-test hook (see the module docs).
pub const ABORT_ENV: &str = "RESET_NN_ABORT_DURING_CHECKPOINT";

/// Why a checkpoint or weights file could not be written or used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading or writing failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a valid safetensors / optimizer / JSON file (corrupt or truncated).
    #[error("{}: corrupt or truncated: {reason}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The model has a tensor the file lacks.
    #[error("{}: tensor `{tensor}` is missing from the file", path.display())]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor's path in the model, e.g. `layers.0.attn.qkv.weight`.
        tensor: String,
    },
    /// A tensor's shape in the file differs from the model's.
    #[error("{}: tensor `{tensor}` has shape {found:?} in the file, the model expects {expected:?}", path.display())]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// The tensor.
        tensor: String,
        /// The model's shape.
        expected: Vec<usize>,
        /// The file's shape.
        found: Vec<usize>,
    },
    /// The file has a tensor the model does not.
    #[error("{}: tensor `{tensor}` in the file is not part of the model (was it saved from another configuration?)", path.display())]
    UnexpectedTensor {
        /// The file.
        path: PathBuf,
        /// The tensor.
        tensor: String,
    },
    /// The config stored with the weights differs from the one the model was built from.
    #[error("{}: config field `{field}` is {found} in the file but {expected} in the model's config", path.display())]
    ConfigMismatch {
        /// The file.
        path: PathBuf,
        /// Dotted path of the first differing field (`<config>` when the file has none).
        field: String,
        /// The model's value.
        expected: String,
        /// The file's value.
        found: String,
    },
    /// No complete checkpoint exists in the run directory.
    #[error("{}: no checkpoint to resume from (no `latest` file)", dir.display())]
    NoCheckpoint {
        /// The run directory.
        dir: PathBuf,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn corrupt(path: &Path, reason: impl Into<String>) -> CheckpointError {
    CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// One tensor entry of a safetensors header.
#[derive(Debug, Clone, PartialEq)]
pub struct HeaderTensor {
    /// Data type string (`F32`, …).
    pub dtype: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Byte range of the data, relative to the end of the header.
    pub offsets: (usize, usize),
}

/// A parsed safetensors header: tensors and string metadata.
#[derive(Debug, Clone, Default)]
pub struct Header {
    /// Tensors by name.
    pub tensors: BTreeMap<String, HeaderTensor>,
    /// `__metadata__`.
    pub metadata: BTreeMap<String, String>,
}

/// Parse and check the header of the safetensors bytes of `path` (every tensor's data range
/// must lie inside the file).
pub fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header, CheckpointError> {
    if bytes.len() < 8 {
        return Err(corrupt(
            path,
            format!(
                "{} bytes, shorter than the 8-byte header length",
                bytes.len()
            ),
        ));
    }
    let mut n8 = [0u8; 8];
    n8.copy_from_slice(&bytes[..8]);
    let n = u64::from_le_bytes(n8);
    let data_len = (bytes.len() - 8) as u64;
    if n > data_len {
        return Err(corrupt(
            path,
            format!("header claims {n} bytes, file has {data_len} after the length"),
        ));
    }
    let n = n as usize;
    let head: Value = serde_json::from_slice(&bytes[8..8 + n])
        .map_err(|e| corrupt(path, format!("header is not JSON: {e}")))?;
    let obj = head
        .as_object()
        .ok_or_else(|| corrupt(path, "header is not a JSON object"))?;
    let payload = (bytes.len() - 8 - n) as u64;
    let mut out = Header::default();
    for (name, v) in obj {
        if name == "__metadata__" {
            if let Some(m) = v.as_object() {
                for (k, s) in m {
                    out.metadata
                        .insert(k.clone(), s.as_str().unwrap_or_default().to_string());
                }
            }
            continue;
        }
        let bad = || corrupt(path, format!("tensor `{name}`: malformed header entry"));
        let dtype = v
            .get("dtype")
            .and_then(Value::as_str)
            .ok_or_else(bad)?
            .to_string();
        let shape: Vec<usize> = v
            .get("shape")
            .and_then(Value::as_array)
            .ok_or_else(bad)?
            .iter()
            .map(|d| d.as_u64().map(|d| d as usize))
            .collect::<Option<_>>()
            .ok_or_else(bad)?;
        let offs = v
            .get("data_offsets")
            .and_then(Value::as_array)
            .ok_or_else(bad)?;
        let start = offs.first().and_then(Value::as_u64).ok_or_else(bad)?;
        let end = offs.get(1).and_then(Value::as_u64).ok_or_else(bad)?;
        if start > end {
            return Err(bad());
        }
        if end > payload {
            return Err(corrupt(
                path,
                format!("tensor `{name}` needs data up to byte {end}, the file holds {payload} (truncated)"),
            ));
        }
        out.tensors.insert(
            name.clone(),
            HeaderTensor {
                dtype,
                shape,
                offsets: (start as usize, end as usize),
            },
        );
    }
    Ok(out)
}

/// Every `F32` tensor of a safetensors file, by name (for comparing weights bit for bit).
pub fn read_f32_tensors(path: &Path) -> Result<BTreeMap<String, Vec<f32>>, CheckpointError> {
    let bytes = fs::read(path).map_err(io(path))?;
    let header = parse_header(path, &bytes)?;
    let mut n8 = [0u8; 8];
    n8.copy_from_slice(&bytes[..8]);
    let base = 8 + u64::from_le_bytes(n8) as usize;
    let mut out = BTreeMap::new();
    for (name, t) in header.tensors {
        if t.dtype != "F32" {
            continue;
        }
        let data = &bytes[base + t.offsets.0..base + t.offsets.1];
        let v = data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.insert(name, v);
    }
    Ok(out)
}

/// The first differing field of two JSON values, as `(dotted path, expected, found)`.
pub fn first_difference(expected: &Value, found: &Value) -> Option<(String, String, String)> {
    fn walk(prefix: &str, e: &Value, f: &Value) -> Option<(String, String, String)> {
        match (e, f) {
            (Value::Object(a), Value::Object(b)) => {
                for (k, va) in a {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    match b.get(k) {
                        Some(vb) => {
                            if let Some(d) = walk(&p, va, vb) {
                                return Some(d);
                            }
                        }
                        None => return Some((p, va.to_string(), "absent".into())),
                    }
                }
                b.keys().find(|k| !a.contains_key(*k)).map(|k| {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    (p, "absent".into(), b[k].to_string())
                })
            }
            _ if e == f => None,
            (Value::Number(a), Value::Number(b)) if a.as_f64() == b.as_f64() => None,
            _ => Some((
                if prefix.is_empty() {
                    "<config>".into()
                } else {
                    prefix.into()
                },
                e.to_string(),
                f.to_string(),
            )),
        }
    }
    walk("", expected, found)
}

fn abort_requested(step: u64) -> bool {
    std::env::var(ABORT_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .is_some_and(|s| step >= s)
}

fn weights_bytes<M: Module>(
    path: &Path,
    module: &M,
    config: &Value,
) -> Result<Vec<u8>, CheckpointError> {
    let mut store = SafetensorsStore::from_bytes(None)
        .metadata("format", FORMAT)
        .metadata("config", config.to_string());
    module
        .save_into(&mut store)
        .map_err(|e| corrupt(path, format!("serialising the weights: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| corrupt(path, format!("serialising the weights: {e}")))?;
    canonical_header(path, &bytes)
}

/// The same safetensors bytes with the header's JSON keys in sorted order (every object's, the
/// metadata's too), padded with spaces to a multiple of 8 bytes so that the data stays
/// aligned; the data section is unchanged (its offsets are relative to it). Why: the store
/// writes its metadata from a hash map, so the same weights saved twice came out in different
/// bytes (the benchmark's carrot_bowl and serve flow generators, retrained to identical
/// tensors, differed at byte 27), and a checksum could not tell a retrained run from the
/// same one.
fn canonical_header(path: &Path, bytes: &[u8]) -> Result<Vec<u8>, CheckpointError> {
    parse_header(path, bytes)?;
    let mut n8 = [0u8; 8];
    n8.copy_from_slice(&bytes[..8]);
    let n = u64::from_le_bytes(n8) as usize;
    let head: Value = serde_json::from_slice(&bytes[8..8 + n])
        .map_err(|e| corrupt(path, format!("header is not JSON: {e}")))?;
    let mut text = serde_json::to_string(&sorted(head))
        .map_err(|e| corrupt(path, format!("serialising the header: {e}")))?;
    while text.len() % 8 != 0 {
        text.push(' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(&bytes[8 + n..]);
    Ok(out)
}

/// `v` with every object's keys in sorted order (the workspace's JSON maps keep insertion
/// order).
fn sorted(v: Value) -> Value {
    match v {
        Value::Object(map) => {
            let mut entries: Vec<(String, Value)> = map.into_iter().collect();
            entries.sort_by(|a, b| a.0.cmp(&b.0));
            Value::Object(entries.into_iter().map(|(k, v)| (k, sorted(v))).collect())
        }
        Value::Array(items) => Value::Array(items.into_iter().map(sorted).collect()),
        other => other,
    }
}

/// Save `module`'s weights with `config` as a safetensors file, atomically.
pub fn save_weights<M: Module>(
    path: &Path,
    module: &M,
    config: &Value,
) -> Result<(), CheckpointError> {
    let bytes = weights_bytes(path, module, config)?;
    atomic_write(path, &bytes).map_err(io(path))
}

/// Load weights saved by [`save_weights`] into `module`, checking every tensor name and shape
/// and, when `expected_config` is given, the stored config (see the module docs).
pub fn load_weights<M: Module>(
    path: &Path,
    module: &mut M,
    expected_config: Option<&Value>,
) -> Result<(), CheckpointError> {
    let bytes = fs::read(path).map_err(io(path))?;
    let header = parse_header(path, &bytes)?;
    if let Some(expected) = expected_config {
        let found = match header.metadata.get("config") {
            Some(s) => serde_json::from_str::<Value>(s)
                .map_err(|e| corrupt(path, format!("stored config is not JSON: {e}")))?,
            None => Value::Null,
        };
        if let Some((field, e, f)) = first_difference(expected, &found) {
            return Err(CheckpointError::ConfigMismatch {
                path: path.to_path_buf(),
                field,
                expected: e,
                found: f,
            });
        }
    }
    let wanted = module.collect(None, None, false);
    let mut names = std::collections::BTreeSet::new();
    for t in &wanted {
        let expected: Vec<usize> = t.shape.iter().copied().collect();
        names.insert(t.name.clone());
        match header.tensors.get(&t.name) {
            None => {
                return Err(CheckpointError::MissingTensor {
                    path: path.to_path_buf(),
                    tensor: t.name.clone(),
                })
            }
            Some(h) if h.shape != expected => {
                return Err(CheckpointError::ShapeMismatch {
                    path: path.to_path_buf(),
                    tensor: t.name.clone(),
                    expected,
                    found: h.shape.clone(),
                })
            }
            Some(_) => {}
        }
    }
    if let Some(extra) = header.tensors.keys().find(|k| !names.contains(*k)) {
        return Err(CheckpointError::UnexpectedTensor {
            path: path.to_path_buf(),
            tensor: extra.clone(),
        });
    }
    let mut store = SafetensorsStore::from_bytes(Some(bytes))
        .validate(false)
        .allow_partial(true);
    let result = module
        .load_from(&mut store)
        .map_err(|e| corrupt(path, e.to_string()))?;
    if let Some(e) = result.errors.first() {
        return Err(corrupt(path, e.to_string()));
    }
    if let Some((name, _)) = result.missing.first() {
        return Err(CheckpointError::MissingTensor {
            path: path.to_path_buf(),
            tensor: name.clone(),
        });
    }
    Ok(())
}

/// What [`Checkpointer::load`] read besides the tensors.
#[derive(Debug, Clone)]
pub struct LoadedCheckpoint {
    /// The checkpoint directory.
    pub dir: PathBuf,
    /// The step it was saved at (the number of optimisation steps done).
    pub step: u64,
    /// The full config saved with it.
    pub config: Value,
    /// The caller's state (RNG, loop counters …).
    pub state: Value,
}

/// Writes and finds the checkpoints of one run directory (see the module docs).
#[derive(Debug, Clone)]
pub struct Checkpointer {
    /// The run directory.
    pub dir: PathBuf,
    /// Complete checkpoints to keep (≥ 1; default 2).
    pub keep: usize,
}

impl Checkpointer {
    /// Checkpoints in `dir`, keeping the last two.
    pub fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            keep: 2,
        }
    }

    /// The directory name of step `step`.
    pub fn name(step: u64) -> String {
        format!("ckpt-{step:08}")
    }

    /// Write a checkpoint of `step` and make it the latest. `ema` is an optional second set of
    /// weights (pass `None::<&M>` for none).
    #[allow(clippy::too_many_arguments)]
    pub fn save<M: Module, E: Module>(
        &self,
        step: u64,
        model: &M,
        optimizer: &ModuleOptimizer,
        ema: Option<&E>,
        config: &Value,
        state: &Value,
    ) -> Result<PathBuf, CheckpointError> {
        fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
        let name = Self::name(step);
        let tmp = self.dir.join(format!("{name}.tmp"));
        let fin = self.dir.join(&name);
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
        }
        fs::create_dir_all(&tmp).map_err(io(&tmp))?;

        let p = tmp.join("model.safetensors");
        let bytes = weights_bytes(&p, model, config)?;
        atomic_write_with(&p, &bytes, abort_requested(step).then_some(())).map_err(io(&p))?;

        let p = tmp.join("optimizer.bpk");
        let ob = optimizer
            .into_bytes()
            .map_err(|e| corrupt(&p, format!("serialising the optimizer: {e}")))?;
        atomic_write(&p, &ob).map_err(io(&p))?;

        if let Some(ema) = ema {
            let p = tmp.join("ema.safetensors");
            let bytes = weights_bytes(&p, ema, config)?;
            atomic_write(&p, &bytes).map_err(io(&p))?;
        }
        let p = tmp.join("state.json");
        let doc = json!({"format": FORMAT, "step": step, "config": config, "state": state});
        let text = serde_json::to_vec_pretty(&doc).map_err(|e| corrupt(&p, e.to_string()))?;
        atomic_write(&p, &text).map_err(io(&p))?;
        sync_dir(&tmp).map_err(io(&tmp))?;

        if fin.exists() {
            fs::remove_dir_all(&fin).map_err(io(&fin))?;
        }
        fs::rename(&tmp, &fin).map_err(io(&fin))?;
        sync_dir(&self.dir).map_err(io(&self.dir))?;
        let latest = self.dir.join("latest");
        atomic_write(&latest, name.as_bytes()).map_err(io(&latest))?;
        self.prune(step)?;
        Ok(fin)
    }

    fn prune(&self, newest: u64) -> Result<(), CheckpointError> {
        let mut steps: Vec<(u64, PathBuf)> = Vec::new();
        for e in fs::read_dir(&self.dir).map_err(io(&self.dir))? {
            let e = e.map_err(io(&self.dir))?;
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(rest) = name.strip_prefix("ckpt-") {
                if rest.ends_with(".tmp") {
                    let _ = fs::remove_dir_all(e.path());
                } else if let Ok(s) = rest.parse::<u64>() {
                    steps.push((s, e.path()));
                }
            }
        }
        steps.sort();
        let keep = self.keep.max(1);
        let older: Vec<_> = steps.iter().filter(|(s, _)| *s <= newest).collect();
        for (_, p) in older.iter().take(older.len().saturating_sub(keep)) {
            fs::remove_dir_all(p).map_err(io(p))?;
        }
        // Checkpoints past the newest are from an abandoned future (a resume from earlier).
        for (_, p) in steps.iter().filter(|(s, _)| *s > newest) {
            fs::remove_dir_all(p).map_err(io(p))?;
        }
        Ok(())
    }

    /// The latest complete checkpoint, if any.
    pub fn latest(&self) -> Result<Option<PathBuf>, CheckpointError> {
        let latest = self.dir.join("latest");
        match fs::read_to_string(&latest) {
            Ok(s) => Ok(Some(self.dir.join(s.trim()))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io(&latest)(e)),
        }
    }

    /// Read `ckpt/state.json`.
    pub fn read_state(ckpt: &Path) -> Result<LoadedCheckpoint, CheckpointError> {
        let p = ckpt.join("state.json");
        let text = fs::read(&p).map_err(io(&p))?;
        let v: Value = serde_json::from_slice(&text).map_err(|e| corrupt(&p, e.to_string()))?;
        let step = v
            .get("step")
            .and_then(Value::as_u64)
            .ok_or_else(|| corrupt(&p, "field `step` missing"))?;
        Ok(LoadedCheckpoint {
            dir: ckpt.to_path_buf(),
            step,
            config: v.get("config").cloned().unwrap_or(Value::Null),
            state: v.get("state").cloned().unwrap_or(Value::Null),
        })
    }

    /// Load the checkpoint in `ckpt` into `model` (and `ema`), returning its state and the
    /// optimizer with its saved state. `expected_config` is checked against the saved one.
    pub fn load<M: Module, E: Module>(
        ckpt: &Path,
        model: &mut M,
        optimizer: ModuleOptimizer,
        ema: Option<&mut E>,
        expected_config: Option<&Value>,
    ) -> Result<(LoadedCheckpoint, ModuleOptimizer), CheckpointError> {
        let info = Self::read_state(ckpt)?;
        if let Some(expected) = expected_config {
            if let Some((field, e, f)) = first_difference(expected, &info.config) {
                return Err(CheckpointError::ConfigMismatch {
                    path: ckpt.join("state.json"),
                    field,
                    expected: e,
                    found: f,
                });
            }
        }
        load_weights(&ckpt.join("model.safetensors"), model, expected_config)?;
        if let Some(ema) = ema {
            load_weights(&ckpt.join("ema.safetensors"), ema, expected_config)?;
        }
        let p = ckpt.join("optimizer.bpk");
        let bytes = fs::read(&p).map_err(io(&p))?;
        let optimizer = optimizer
            .from_bytes(Bytes::from_bytes_vec(bytes))
            .map_err(|e| corrupt(&p, e.to_string()))?;
        Ok((info, optimizer))
    }

    /// Load the latest checkpoint of this run (see [`Checkpointer::load`]).
    pub fn load_latest<M: Module, E: Module>(
        &self,
        model: &mut M,
        optimizer: ModuleOptimizer,
        ema: Option<&mut E>,
        expected_config: Option<&Value>,
    ) -> Result<(LoadedCheckpoint, ModuleOptimizer), CheckpointError> {
        let ckpt = self
            .latest()?
            .ok_or_else(|| CheckpointError::NoCheckpoint {
                dir: self.dir.clone(),
            })?;
        Self::load(&ckpt, model, optimizer, ema, expected_config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Init;
    use burn::nn::Linear;
    use burn::tensor::Device;

    #[derive(Module, Debug)]
    struct Two {
        a: Linear,
        b: Linear,
    }

    #[derive(Module, Debug)]
    struct One {
        a: Linear,
    }

    fn two(d: usize, seed: u64) -> Two {
        let mut i = Init::new(&Device::flex(), seed);
        Two {
            a: i.linear(3, d, true),
            b: i.linear(d, 2, true),
        }
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reset-nn-ckpt-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn weights_roundtrip_exactly() {
        let dir = tmp("roundtrip");
        let p = dir.join("w.safetensors");
        let cfg = json!({"d": 4});
        let src = two(4, 1);
        save_weights(&p, &src, &cfg).unwrap();
        let mut dst = two(4, 2);
        load_weights(&p, &mut dst, Some(&cfg)).unwrap();
        assert_eq!(
            src.b.weight.val().into_data().try_to_vec::<f32>().unwrap(),
            dst.b.weight.val().into_data().try_to_vec::<f32>().unwrap()
        );
        let t = read_f32_tensors(&p).unwrap();
        assert_eq!(
            t.keys().cloned().collect::<Vec<_>>(),
            ["a.bias", "a.weight", "b.bias", "b.weight"]
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_same_weights_save_to_the_same_bytes() {
        let dir = tmp("same-bytes");
        let cfg = json!({"d": 4, "name": "x"});
        let src = two(4, 1);
        let files: Vec<Vec<u8>> = (0..6)
            .map(|k| {
                let p = dir.join(format!("w{k}.safetensors"));
                save_weights(&p, &src, &cfg).unwrap();
                fs::read(&p).unwrap()
            })
            .collect();
        assert!(files.iter().all(|f| f == &files[0]));
        // The header stays 8-byte aligned and the file loads.
        let n = u64::from_le_bytes(files[0][..8].try_into().unwrap());
        assert_eq!(n % 8, 0);
        let mut dst = two(4, 2);
        load_weights(&dir.join("w0.safetensors"), &mut dst, Some(&cfg)).unwrap();
        assert_eq!(
            src.a.weight.val().into_data().try_to_vec::<f32>().unwrap(),
            dst.a.weight.val().into_data().try_to_vec::<f32>().unwrap()
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_weights_files_give_typed_errors_naming_file_and_tensor() {
        let dir = tmp("bad");
        let p = dir.join("w.safetensors");
        save_weights(&p, &two(4, 1), &json!({"d": 4, "name": "x"})).unwrap();

        // Mis-shaped tensor: the model has d = 5.
        let e = load_weights(&p, &mut two(5, 1), None).unwrap_err();
        match &e {
            CheckpointError::ShapeMismatch {
                path,
                tensor,
                expected,
                found,
            } => {
                assert_eq!(path, &p);
                assert_eq!(tensor, "a.weight");
                assert_eq!((expected.clone(), found.clone()), (vec![3, 5], vec![3, 4]));
            }
            other => panic!("{other}"),
        }
        assert!(
            e.to_string().contains("w.safetensors") && e.to_string().contains("a.weight"),
            "{e}"
        );

        // Missing tensor: the file has only `a`.
        let q = dir.join("one.safetensors");
        save_weights(&q, &One { a: two(4, 1).a }, &json!({})).unwrap();
        let e = load_weights(&q, &mut two(4, 1), None).unwrap_err();
        assert!(
            matches!(&e, CheckpointError::MissingTensor { tensor, .. } if tensor.starts_with("b.")),
            "{e}"
        );

        // Unexpected tensor: the model has only `a`.
        let e = load_weights(&p, &mut One { a: two(4, 1).a }, None).unwrap_err();
        assert!(
            matches!(&e, CheckpointError::UnexpectedTensor { tensor, .. } if tensor.starts_with("b.")),
            "{e}"
        );

        // Config that does not match the weights.
        let e = load_weights(&p, &mut two(4, 1), Some(&json!({"d": 8, "name": "x"}))).unwrap_err();
        match &e {
            CheckpointError::ConfigMismatch {
                field,
                expected,
                found,
                ..
            } => {
                assert_eq!(
                    (field.as_str(), expected.as_str(), found.as_str()),
                    ("d", "8", "4")
                );
            }
            other => panic!("{other}"),
        }

        // Truncated and corrupt files.
        let bytes = fs::read(&p).unwrap();
        let r = dir.join("trunc.safetensors");
        fs::write(&r, &bytes[..bytes.len() - 10]).unwrap();
        let e = load_weights(&r, &mut two(4, 1), None).unwrap_err();
        assert!(
            matches!(&e, CheckpointError::Corrupt { path, reason } if path == &r && reason.contains("truncated")),
            "{e}"
        );
        fs::write(&r, &bytes[..5]).unwrap();
        assert!(matches!(
            load_weights(&r, &mut two(4, 1), None),
            Err(CheckpointError::Corrupt { .. })
        ));
        let mut junk = bytes.clone();
        junk[8..20].copy_from_slice(b"not json at ");
        fs::write(&r, &junk).unwrap();
        let e = load_weights(&r, &mut two(4, 1), None).unwrap_err();
        assert!(
            matches!(&e, CheckpointError::Corrupt { reason, .. } if reason.contains("JSON")),
            "{e}"
        );
        let e = load_weights(&dir.join("absent.safetensors"), &mut two(4, 1), None).unwrap_err();
        assert!(matches!(e, CheckpointError::Io { .. }));
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn checkpointer_keeps_last_two_and_latest_loads() {
        let dir = tmp("keep");
        let c = Checkpointer::new(&dir);
        assert!(c.latest().unwrap().is_none());
        let m = two(4, 1);
        let o = crate::train::adamw(0.0);
        for s in [2, 4, 6] {
            c.save(
                s,
                &m,
                &o,
                None::<&Two>,
                &json!({"d": 4}),
                &json!({"rng": s}),
            )
            .unwrap();
        }
        let names: std::collections::BTreeSet<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            ["ckpt-00000004", "ckpt-00000006", "latest"]
                .map(String::from)
                .into()
        );
        let mut dst = two(4, 3);
        let (info, _) = c
            .load_latest(
                &mut dst,
                crate::train::adamw(0.0),
                None::<&mut Two>,
                Some(&json!({"d": 4})),
            )
            .unwrap();
        assert_eq!((info.step, info.state["rng"].as_u64()), (6, Some(6)));
        let e = c
            .load_latest(
                &mut two(4, 3),
                crate::train::adamw(0.0),
                None::<&mut Two>,
                Some(&json!({"d": 5})),
            )
            .err()
            .unwrap();
        assert!(
            matches!(&e, CheckpointError::ConfigMismatch { path, field, .. } if field == "d" && path.ends_with("state.json")),
            "{e}"
        );
        let e = Checkpointer::new(&dir.join("none"))
            .load_latest(&mut dst, crate::train::adamw(0.0), None::<&mut Two>, None)
            .err()
            .unwrap();
        assert!(matches!(e, CheckpointError::NoCheckpoint { .. }));
        fs::remove_dir_all(&dir).unwrap();
    }
}
