//! Typed errors of the dataset crate; every variant names the file it is about.

use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DatasetError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: missing; not a LeRobotDataset v3.0 root (expected meta/info.json)")]
    MissingInfo { path: PathBuf },
    #[error("{path}: invalid JSON: {message}")]
    Json { path: PathBuf, message: String },
    #[error("{path}: unsupported codebase_version '{found}' (this reader handles v3.0)")]
    Version { path: PathBuf, found: String },
    #[error("{path}: cannot read parquet (truncated or corrupt?): {message}")]
    Parquet { path: PathBuf, message: String },
    #[error("{path}: column '{column}': {message}")]
    Column {
        path: PathBuf,
        column: String,
        message: String,
    },
    #[error("{path}: feature '{feature}' has shape {found:?} but info.json declares {expected:?}")]
    Shape {
        path: PathBuf,
        feature: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("{path}: dataset has no episodes")]
    Empty { path: PathBuf },
    #[error("{path}: episode {episode}: {message}")]
    Episode {
        path: PathBuf,
        episode: usize,
        message: String,
    },
    #[error("{path}: no episode {episode} (the dataset has {count})")]
    NoSuchEpisode {
        path: PathBuf,
        episode: usize,
        count: usize,
    },
    #[error("{path}: unknown feature '{feature}'; features: {valid}")]
    NoSuchFeature {
        path: PathBuf,
        feature: String,
        valid: String,
    },
    #[error(transparent)]
    Video(#[from] reset_video::VideoError),
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    /// A bad argument that concerns no file (horizons, normalisation bounds).
    #[error("{0}")]
    Config(String),
}

pub type Result<T> = std::result::Result<T, DatasetError>;

pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}
