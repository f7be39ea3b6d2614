//! Loading a trained network from a run directory written by `reset-il train …`: the latest
//! checkpoint's config (rebuilt into the model), its weights (every tensor name and shape
//! checked) and the run's state JSON (threshold, instructions, encoder hash …).

use std::path::{Path, PathBuf};

use burn::module::Module;
use reset_nn::train::{load_weights, Checkpointer, LoadedCheckpoint};

use crate::error::{PolicyError, Result};

/// The latest checkpoint of `run_dir`, with a message naming the directory when there is none.
pub fn latest(run_dir: &Path, what: &str) -> Result<(PathBuf, LoadedCheckpoint)> {
    let file = |message: String| PolicyError::File {
        path: run_dir.to_path_buf(),
        message,
    };
    let ckpt = Checkpointer::new(run_dir)
        .latest()
        .map_err(|e| file(e.to_string()))?
        .ok_or_else(|| file(format!("no {what} checkpoint (train it first)")))?;
    let info = Checkpointer::read_state(&ckpt).map_err(|e| file(e.to_string()))?;
    Ok((ckpt, info))
}

/// Rebuild a network from the latest checkpoint of `run_dir`: `build` turns the stored config
/// into an (untrained) model, whose weights are then loaded and checked.
pub fn load_model<C, M>(
    run_dir: &Path,
    what: &str,
    build: impl FnOnce(&C) -> M,
) -> Result<(M, C, LoadedCheckpoint)>
where
    C: serde::de::DeserializeOwned,
    M: Module,
{
    let (ckpt, info) = latest(run_dir, what)?;
    let config: C = serde_json::from_value(info.config.clone()).map_err(|e| PolicyError::File {
        path: ckpt.join("state.json"),
        message: format!("not a {what} config: {e}"),
    })?;
    let mut model = build(&config);
    load_weights(
        &ckpt.join("model.safetensors"),
        &mut model,
        Some(&info.config),
    )
    .map_err(|e| PolicyError::File {
        path: ckpt.clone(),
        message: e.to_string(),
    })?;
    Ok((model, config, info))
}

/// The instruction texts a run's state records (`state["instructions"]`, in id order; empty
/// when it records none).
pub fn stored_instructions(state: &serde_json::Value) -> Vec<String> {
    stored_strings(state, "instructions")
}

/// The list of strings a run's state records under `key` (empty when it records none).
pub fn stored_strings(state: &serde_json::Value, key: &str) -> Vec<String> {
    state[key]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}
