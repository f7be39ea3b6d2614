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
}

pub type Result<T> = std::result::Result<T, PolicyError>;
