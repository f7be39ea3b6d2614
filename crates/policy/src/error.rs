//! Typed errors of the policy crate.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A checkpoint or data file that cannot be used; names the file and the problem.
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    /// A configuration that cannot work (wrong sizes, unknown names).
    #[error("{0}")]
    Config(String),
    /// The network produced a non-finite output (diverged or mismatched weights).
    #[error("{0}")]
    NonFinite(String),
    #[error("simulator: {0}")]
    Sim(#[from] reset_sim::SimError),
    /// A dataset that cannot be read (the error names the file).
    #[error(transparent)]
    Dataset(#[from] reset_dataset::DatasetError),
    /// A checkpoint that cannot be written or read (the error names the file and tensor).
    #[error(transparent)]
    Checkpoint(#[from] reset_nn::train::CheckpointError),
    /// Training failed (metrics file, divergence).
    #[error(transparent)]
    Train(#[from] reset_nn::train::TrainError),
}

pub type Result<T> = std::result::Result<T, PolicyError>;
