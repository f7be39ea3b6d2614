//! The one error type of this crate. Every variant names the file it is about.

use std::path::PathBuf;

/// What went wrong while writing, probing or reading an MP4 file.
///
/// Every variant carries the path of the file concerned, and its message starts with it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VideoError {
    /// The file does not exist.
    #[error("{}: no such file", path.display())]
    NotFound {
        /// The file that was asked for.
        path: PathBuf,
    },
    /// An operating-system I/O error (permissions, disk full, …).
    #[error("{}: {op}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What was being done ("open", "write", "rename", …).
        op: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a readable MP4: truncated (e.g. cut in half), or its boxes or sample
    /// tables are inconsistent.
    #[error("{}: truncated or corrupt MP4: {reason}", path.display())]
    Corrupt {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The file has no video track.
    #[error("{}: no video track", path.display())]
    NoVideoTrack {
        /// The file concerned.
        path: PathBuf,
    },
    /// The video track uses a codec this build cannot decode (only 8-bit 4:2:0 H.264 'avc1' is
    /// built in; the `ffmpeg` feature adds AV1, HEVC, VP9, VP8 and every H.264).
    #[cfg_attr(
        not(feature = "ffmpeg"),
        error("{}: codec {codec} not supported without the `ffmpeg` feature", path.display())
    )]
    #[cfg_attr(
        feature = "ffmpeg",
        error("{}: codec {codec} not supported (not even with the `ffmpeg` feature)", path.display())
    )]
    UnsupportedCodec {
        /// The file concerned.
        path: PathBuf,
        /// The codec's short name ("av1", "hevc", "vp9", …) or the sample entry's four-cc.
        codec: String,
    },
    /// An RGB24 frame does not have `width * height * 3` bytes.
    #[error(
        "{}: frame {index} has {got} bytes, expected {expected} (RGB24, {width}x{height})",
        path.display()
    )]
    FrameLength {
        /// The file being written.
        path: PathBuf,
        /// Index of the offending frame (0-based, counting every frame pushed to the file).
        index: usize,
        /// The expected byte length, `width * height * 3`.
        expected: usize,
        /// The byte length given.
        got: usize,
        /// Frame width in pixels.
        width: u32,
        /// Frame height in pixels.
        height: u32,
    },
    /// Width or height is odd; H.264 4:2:0 needs even dimensions (frames are not padded).
    #[error(
        "{}: width and height must be even for yuv420p H.264, got {width}x{height}",
        path.display()
    )]
    OddDimensions {
        /// The file being written.
        path: PathBuf,
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
    },
    /// Another invalid writer argument: zero or oversized dimensions, a bad frame rate, no frames.
    #[error("{}: invalid argument: {reason}", path.display())]
    InvalidArgument {
        /// The file being written.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The H.264 encoder failed.
    #[error("{}: H.264 encoder failed at frame {index}: {reason}", path.display())]
    Encode {
        /// The file being written.
        path: PathBuf,
        /// Index of the frame being encoded.
        index: usize,
        /// The encoder's message.
        reason: String,
    },
    /// The H.264 decoder failed, or produced pictures that do not match the container.
    #[error("{}: H.264 decoder failed: {reason}", path.display())]
    Decode {
        /// The file being read.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// libavcodec or libswscale (the `ffmpeg` feature) failed: no decoder for the codec, a
    /// corrupt bitstream, or pictures that do not match the container (count or size).
    #[error("{}: ffmpeg {codec} decoding failed: {reason}", path.display())]
    Ffmpeg {
        /// The file being read.
        path: PathBuf,
        /// The codec's short name ("av1", "h264", …).
        codec: String,
        /// What went wrong (libav*'s message where it gave one).
        reason: String,
    },
}

impl VideoError {
    /// The file this error is about.
    #[must_use]
    pub fn path(&self) -> &std::path::Path {
        match self {
            Self::NotFound { path }
            | Self::Io { path, .. }
            | Self::Corrupt { path, .. }
            | Self::NoVideoTrack { path }
            | Self::UnsupportedCodec { path, .. }
            | Self::FrameLength { path, .. }
            | Self::OddDimensions { path, .. }
            | Self::InvalidArgument { path, .. }
            | Self::Encode { path, .. }
            | Self::Decode { path, .. }
            | Self::Ffmpeg { path, .. } => path,
        }
    }

    /// A [`VideoError::Io`] for `path`.
    pub(crate) fn io(path: &std::path::Path, op: &'static str, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            op,
            source,
        }
    }

    /// An error opening `path` for reading: [`VideoError::NotFound`] when it does not exist.
    pub(crate) fn open(path: &std::path::Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound {
            Self::NotFound {
                path: path.to_path_buf(),
            }
        } else {
            Self::io(path, "open", source)
        }
    }

    /// A [`VideoError::Corrupt`] for `path`.
    pub(crate) fn corrupt(path: &std::path::Path, reason: impl Into<String>) -> Self {
        Self::Corrupt {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }
}
