//! Training utilities shared by every model: seeded batching and splits, the warm-up + cosine
//! schedule, global-norm gradient clipping, weight EMA, early NaN/Inf detection, JSON-lines
//! metrics, loss-curve PNGs and atomic, resumable checkpoints; [`train_step`] puts the
//! per-step pieces together.
//!
//! The optimizer is burn's AdamW (`burn::optim::AdamWConfig`); [`adamw`] builds it from the
//! two numbers the models configure.

pub mod atomic;
pub mod batching;
pub mod checkpoint;
pub mod clip;
pub mod ema;
pub mod metrics;
pub mod plot;
pub mod schedule;
pub mod step;

use std::path::{Path, PathBuf};

pub use batching::{batches, epoch_order, train_val_split, BatchSampler};
pub use checkpoint::{load_weights, save_weights, CheckpointError, Checkpointer, LoadedCheckpoint};
pub use clip::{clip_grad_norm, grad_norm};
pub use ema::{dp_decay, Ema};
pub use metrics::{read_jsonl, MetricsWriter};
pub use plot::{plot_bars, plot_curves, plot_lines, Bars, Curve};
pub use schedule::WarmupCosine;
pub use step::{train_step, StepStats};

/// Errors of the training utilities (checkpoint errors have their own type, wrapped here).
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A loss (or other monitored value) became NaN or infinite.
    #[error("{what} is {value} at step {step}: training diverged (lower the learning rate or check the data)")]
    NonFinite {
        /// Global step (0-based) whose value was not finite.
        step: u64,
        /// What was checked, e.g. `"loss"`.
        what: String,
        /// The value.
        value: f64,
    },
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A JSON file or line could not be written or parsed.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// Drawing a plot failed.
    #[error("{}: plotting failed: {message}", path.display())]
    Plot {
        /// The PNG being drawn.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
}

impl TrainError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        TrainError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Early NaN/Inf detection: `Ok(value)` when finite, else [`TrainError::NonFinite`] naming the
/// step.
pub fn check_finite(what: &str, value: f64, step: u64) -> Result<f64, TrainError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(TrainError::NonFinite {
            step,
            what: what.to_string(),
            value,
        })
    }
}

/// burn's AdamW with the given weight decay (β = (0.9, 0.999), ε = 1e-8 — PyTorch's defaults).
pub fn adamw(weight_decay: f32) -> burn::optim::ModuleOptimizer {
    burn::optim::AdamWConfig::new()
        .with_weight_decay(weight_decay)
        .with_epsilon(1e-8)
        .init()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_loss_is_a_typed_error_with_step() {
        assert_eq!(check_finite("loss", 0.5, 3).unwrap(), 0.5);
        let e = check_finite("loss", f64::NAN, 17).unwrap_err();
        assert!(matches!(e, TrainError::NonFinite { step: 17, .. }));
        assert!(e.to_string().contains("step 17"), "{e}");
        assert!(check_finite("loss", f64::INFINITY, 2).is_err());
    }
}
