//! MP4 video for LeRobotDataset v3.0, with no system libraries.
//!
//! - **Codec**: H.264 through Cisco's OpenH264 2.7, compiled from the source bundled with the
//!   `openh264` crate (a C++ compiler is all it needs; without `nasm` it uses plain C++).
//!   Written files are H.264 Constrained Baseline, `yuv420p`, in an MP4 'avc1' track; the
//!   decoder also reads the High-profile files that LeRobot/ffmpeg write with libx264.
//!   **Licence note**: a source build of OpenH264 carries no H.264 patent licence (Cisco's
//!   licence covers only its prebuilt binaries); projects distributing binaries must consider
//!   this.
//! - **Container**: the `mp4` crate (pure Rust); Annex-B ⇄ AVCC framing and the sample table are
//!   handled here.
//! - **Colour**: RGB24 ⇄ YUV 4:2:0 in BT.601 limited range, what ffmpeg and LeRobot assume for
//!   `yuv420p` ([`yuv`]).
//! - **Quality / GOP**: constant QP 20 and an IDR frame every 2 frames by default (LeRobot's own
//!   `g=2`): random access by timestamp decodes at most two frames; see [`EncodeSettings`].
//! - **Timestamps**: frame `i` is at `i / fps` seconds; the media timescale is
//!   `round(1000 * fps)` ticks per second, 1000 ticks per frame.
//! - **Atomic writes**: files are written under a temporary name in the target directory and
//!   renamed when complete; no partial file is ever left at the destination.
//!
//! LeRobot v3 keeps several episodes in one MP4 per camera and addresses an episode by
//! `[from_timestamp, to_timestamp)`: [`read_mp4_range`] decodes exactly those frames, and
//! [`Mp4Writer`] streams episodes into one file ([`Mp4Writer::start_episode`]).
//!
//! ```no_run
//! # fn main() -> Result<(), reset_video::VideoError> {
//! use std::path::Path;
//! let frame = vec![128u8; 64 * 64 * 3];
//! let info = reset_video::write_mp4(Path::new("x.mp4"), 64, 64, 10.0, &[&frame, &frame])?;
//! assert_eq!(info.frames, 2);
//! let (info, frames) = reset_video::read_mp4(Path::new("x.mp4"))?;
//! assert_eq!(frames.len(), 2);
//! # Ok(()) }
//! ```
//!
//! **Other codecs** (cargo feature `ffmpeg`, off by default): decodes AV1 (LeRobot's default
//! codec, 'av01' sample entries), HEVC, VP9, VP8 and H.264 of any profile through the system's
//! libavcodec and libswscale (`ffmpeg-next`; Debian: `libavcodec-dev`, `libavformat-dev`,
//! `libavutil-dev`, `libswscale-dev`, `pkg-config`, `libclang-dev`), with the same container
//! parsing, timestamps and errors; see the `ffmpeg` module (only in builds with the feature). Without
//! it, such files give [`VideoError::UnsupportedCodec`] ("codec av1 not supported without the
//! `ffmpeg` feature").

#![warn(missing_docs)]

mod avc;
mod error;
#[cfg(feature = "ffmpeg")]
pub mod ffmpeg;
mod reader;
mod writer;
pub mod yuv;

use std::time::Instant;

pub use error::VideoError;
pub use reader::{probe_mp4, read_mp4, read_mp4_range};
pub use writer::{write_mp4, EncodeSettings, Mp4Writer};

/// What a video file holds, as `ffprobe` would describe it.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    /// Codec short name as ffmpeg spells it: `"h264"`, and with the `ffmpeg` feature also
    /// `"av1"`, `"hevc"`, `"vp9"` or `"vp8"`.
    pub codec: String,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Frames per second (`frames / duration_s`; exact for constant-rate files).
    pub fps: f32,
    /// Number of frames.
    pub frames: usize,
    /// Pixel format as ffmpeg spells it: `"yuv420p"` (with the `ffmpeg` feature also e.g.
    /// `"yuv420p10le"`, `"yuv444p"`, or `"unknown"` when the sample entry does not say).
    pub pix_fmt: String,
    /// Duration in seconds (sum of the frame durations, `frames / fps`).
    pub duration_s: f32,
}

/// Encode and decode speed measured by [`bench()`].
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Frames encoded and decoded.
    pub frames: usize,
    /// Frames per second through [`write_mp4`] (RGB→YUV, encode, mux, write, rename).
    pub encode_fps: f64,
    /// Frames per second through [`read_mp4`] (read, demux, decode, YUV→RGB).
    pub decode_fps: f64,
    /// Size of the MP4 file in bytes.
    pub file_bytes: u64,
    /// Mean RGB PSNR over all frames, in dB.
    pub mean_psnr_db: f64,
    /// Lowest per-frame RGB PSNR, in dB.
    pub min_psnr_db: f64,
}

/// Encodes `frames` synthetic frames (a textured square moving over a textured background)
/// of `width × height` to a temporary MP4, decodes them back and reports the speed of each
/// direction (one thread) and the quality. Used by the CLI; the file is removed afterwards.
///
/// # Errors
///
/// Those of [`write_mp4`] and [`read_mp4`] (e.g. odd dimensions), and [`VideoError::Io`] if
/// the temporary directory cannot be used.
pub fn bench(width: u32, height: u32, frames: usize) -> Result<BenchReport, VideoError> {
    let dir = std::env::temp_dir();
    let path = dir.join(format!(
        "reset-video-bench-{}-{width}x{height}.mp4",
        std::process::id()
    ));
    let source: Vec<Vec<u8>> = (0..frames)
        .map(|i| synthetic_frame(width, height, i))
        .collect();
    let refs: Vec<&[u8]> = source.iter().map(Vec::as_slice).collect();
    let t0 = Instant::now();
    write_mp4(&path, width, height, 30.0, &refs)?;
    let encode_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let result = read_mp4(&path);
    let decode_s = t1.elapsed().as_secs_f64();
    let file_bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    let _ = std::fs::remove_file(&path);
    let (_, decoded) = result?;
    let psnrs: Vec<f64> = source
        .iter()
        .zip(&decoded)
        .map(|(a, b)| psnr(a, b))
        .collect();
    let n = frames as f64;
    Ok(BenchReport {
        width,
        height,
        frames,
        encode_fps: n / encode_s.max(1e-9),
        decode_fps: n / decode_s.max(1e-9),
        file_bytes,
        mean_psnr_db: psnrs.iter().sum::<f64>() / psnrs.len().max(1) as f64,
        min_psnr_db: psnrs.iter().copied().fold(f64::INFINITY, f64::min),
    })
}

/// A deterministic test frame: smooth coloured gradients with fine luma texture in the
/// (amplitude 12) and a striped, textured orange square moving 3 px right and 2 px down per frame.
#[must_use]
pub fn synthetic_frame(width: u32, height: u32, index: usize) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    let side = (w.min(h) / 4).max(2);
    let sx = (8 + 3 * index) % w.saturating_sub(side).max(1);
    let sy = (4 + 2 * index) % h.saturating_sub(side).max(1);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let p = &mut rgb[(y * w + x) * 3..][..3];
            // Cheap deterministic hash for a fine texture of amplitude 12.
            let noise = ((x * 7 + y * 13) ^ (x * y)) % 13;
            if (sx..sx + side).contains(&x) && (sy..sy + side).contains(&y) {
                let (u, v) = (x - sx, y - sy);
                let stripe = if (u / 3 + v / 3) % 2 == 0 { 40 } else { 0 };
                p[0] = (230 + noise) as u8;
                p[1] = (100 + stripe + noise) as u8;
                p[2] = (30 + noise) as u8;
            } else {
                p[0] = (60 + 100 * x / w + noise) as u8;
                p[1] = (80 + 80 * y / h + noise) as u8;
                p[2] = (120 + 60 * (x + y) / (w + h) + noise) as u8;
            }
        }
    }
    rgb
}

/// Peak signal-to-noise ratio of two equally long 8-bit buffers, in dB (infinite if equal).
///
/// # Panics
///
/// If the lengths differ.
#[must_use]
pub fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len(), "PSNR of buffers of different length");
    let se: u64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| u64::from(x.abs_diff(y)).pow(2))
        .sum();
    if se == 0 {
        return f64::INFINITY;
    }
    let mse = se as f64 / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse).log10()
}
