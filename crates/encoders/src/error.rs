//! The crate's one error type. Every variant that concerns a file names it; loading errors
//! also name the tensor or configuration field at fault.

use std::path::PathBuf;

/// Errors of `reset-encoders`.
#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A JSON file (a model `config.json`, an encoder description) does not parse.
    #[error("{}: invalid JSON: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A safetensors file is corrupt or truncated (its header or data do not parse).
    #[error("{}: not a valid safetensors file: {message}", path.display())]
    Safetensors { path: PathBuf, message: String },
    /// A tensor the model needs is not in the checkpoint.
    #[error("{}: tensor `{name}` is missing", path.display())]
    MissingTensor { path: PathBuf, name: String },
    /// A tensor has another shape than the configuration implies.
    #[error("{}: tensor `{name}` has shape {found:?}, expected {expected:?}", path.display())]
    TensorShape {
        path: PathBuf,
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    /// A tensor has a data type we do not read (only F32, F16 and BF16 are read).
    #[error("{}: tensor `{name}` has unsupported dtype {dtype}", path.display())]
    TensorDtype {
        path: PathBuf,
        name: String,
        dtype: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("{}: tensor `{name}` holds non-finite values", path.display())]
    NonFiniteTensor { path: PathBuf, name: String },
    /// A configuration field is missing, unsupported, or contradicts the weights.
    #[error("{}: config field `{field}`: {message}", path.display())]
    Config {
        path: PathBuf,
        field: String,
        message: String,
    },
    /// Loading a burn module from its checkpoint failed.
    #[error("{}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// The input frames have a shape the encoder cannot take.
    #[error("encoder {encoder}: input of shape {found:?}: {message}")]
    InputShape {
        encoder: String,
        found: Vec<usize>,
        message: String,
    },
    /// Training data is inconsistent (lengths, shapes, empty sets).
    #[error("training data: {0}")]
    TrainingData(String),
    /// A training loss became NaN or infinite.
    #[error("training diverged: loss {loss} at step {step}")]
    NonFiniteLoss { step: usize, loss: f32 },
    /// A feature-cache entry could not be used or written.
    #[error("feature cache {}: {message}", path.display())]
    Cache { path: PathBuf, message: String },
}

impl EncoderError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

/// Result with [`EncoderError`].
pub type Result<T, E = EncoderError> = std::result::Result<T, E>;
