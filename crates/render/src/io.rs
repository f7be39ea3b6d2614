//! Writing frames: PNG stills and GIF animations, always atomically (a temporary file in the
//! destination directory, renamed into place), so an interrupted run never leaves a partial file.

use crate::renderer::Frame;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum RenderIoError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode {path}: {message}")]
    Encode { path: PathBuf, message: String },
    #[error("no frames to write to {0}")]
    Empty(PathBuf),
    #[error("frame size {width}x{height} is too large for GIF (max 65535) in {path}")]
    TooLarge {
        path: PathBuf,
        width: u32,
        height: u32,
    },
}

/// Write through `f` into a temporary sibling of `path`, then rename it into place.
pub fn atomic_write(
    path: &Path,
    f: impl FnOnce(&mut BufWriter<File>) -> Result<(), String>,
) -> Result<(), RenderIoError> {
    let io = |source| RenderIoError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut w = BufWriter::new(File::create(&tmp).map_err(io)?);
        f(&mut w).map_err(|message| RenderIoError::Encode {
            path: path.to_path_buf(),
            message,
        })?;
        w.flush().map_err(io)?;
        w.into_inner()
            .map_err(|e| io(e.into_error()))?
            .sync_all()
            .map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Save one frame as an 8-bit RGB PNG.
pub fn save_png(path: &Path, frame: &Frame) -> Result<(), RenderIoError> {
    atomic_write(path, |w| {
        let mut enc = png::Encoder::new(w, frame.width, frame.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| e.to_string())?;
        writer
            .write_image_data(&frame.rgb)
            .map_err(|e| e.to_string())
    })
}

/// Frames of an animation and their playback rate.
pub struct GifFrames<'a> {
    pub frames: &'a [Frame],
    /// Frames per second of playback.
    pub fps: f32,
}

/// Save an animation as a looping GIF (each frame gets its own palette).
pub fn save_gif(path: &Path, anim: &GifFrames) -> Result<(), RenderIoError> {
    let first = anim
        .frames
        .first()
        .ok_or_else(|| RenderIoError::Empty(path.to_path_buf()))?;
    if first.width > u16::MAX as u32 || first.height > u16::MAX as u32 {
        return Err(RenderIoError::TooLarge {
            path: path.to_path_buf(),
            width: first.width,
            height: first.height,
        });
    }
    let delay = (100.0 / anim.fps.max(0.1)).round() as u16;
    atomic_write(path, |w| {
        let mut enc = gif::Encoder::new(w, first.width as u16, first.height as u16, &[])
            .map_err(|e| e.to_string())?;
        enc.set_repeat(gif::Repeat::Infinite)
            .map_err(|e| e.to_string())?;
        for f in anim.frames {
            let mut g = gif::Frame::from_rgb_speed(f.width as u16, f.height as u16, &f.rgb, 10);
            g.delay = delay;
            enc.write_frame(&g).map_err(|e| e.to_string())?;
        }
        Ok(())
    })
}
