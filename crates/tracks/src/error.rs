//! The crate's one error type.

use std::path::PathBuf;

/// Everything a tracker or a track importer can reject, with a message that names the culprit.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// `track` was given an empty frame slice.
    #[error("no frames given: tracking needs at least one frame (the query frame)")]
    NoFrames,
    /// Width or height is zero.
    #[error("frame size {width}x{height} is empty: width and height must both be at least 1")]
    EmptyFrame {
        /// Frame width in pixels.
        width: usize,
        /// Frame height in pixels.
        height: usize,
    },
    /// A frame's byte length does not match `width * height * 3`.
    #[error(
        "frame {index} has {actual} bytes, expected {expected} ({width}x{height} RGB24 = width*height*3)"
    )]
    FrameLength {
        /// Index of the offending frame.
        index: usize,
        /// Its byte length.
        actual: usize,
        /// `width * height * 3`.
        expected: usize,
        /// Frame width in pixels.
        width: usize,
        /// Frame height in pixels.
        height: usize,
    },
    /// A query point is not finite or not inside `[0, width) x [0, height)`.
    #[error(
        "query {index} at ({x}, {y}) is outside the {width}x{height} frame (valid: 0 <= x < {width}, 0 <= y < {height}, pixel centres at +0.5)"
    )]
    QueryOutside {
        /// Index of the offending query.
        index: usize,
        /// Its x coordinate.
        x: f32,
        /// Its y coordinate.
        y: f32,
        /// Frame width in pixels.
        width: usize,
        /// Frame height in pixels.
        height: usize,
    },
    /// A tracker configuration value is out of range.
    #[error("invalid KLT configuration: {0}")]
    InvalidConfig(String),
    /// Track arrays whose sizes or values do not fit together.
    #[error("invalid tracks: {0}")]
    Shape(String),
    /// A file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file was read but its content is not what was expected.
    #[error("{}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
}
