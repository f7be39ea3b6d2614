//! Encoding RGB24 frames to an H.264 MP4 file: [`Mp4Writer`] (streaming) and [`write_mp4`].

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use openh264::encoder::{
    Complexity, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, QpRange,
    RateControlMode, SpsPpsStrategy, UsageType, VuiConfig,
};
use openh264::formats::YUVSlices;
use openh264::{OpenH264API, Timestamp};

use crate::avc::{self, NAL_IDR, NAL_PPS, NAL_SPS};
use crate::{yuv, VideoError, VideoInfo};

/// Largest frame OpenH264 encodes (level 5.2): 3840×2160 in either orientation.
const MAX_LONG_SIDE: u32 = 3840;
const MAX_SHORT_SIDE: u32 = 2160;
/// Media time units per frame: the timescale is `round(1000 * fps)`, so frame `i` starts at
/// `1000 * i` ticks = `i / fps` seconds exactly for any fps with three decimals (29.97 too).
pub(crate) const TICKS_PER_FRAME: u32 = 1000;

/// Encoder settings. [`EncodeSettings::default`] is what [`write_mp4`] and
/// [`Mp4Writer::create`] use.
///
/// Quality is a **constant quantiser**: OpenH264's buffer-based rate control with the QP clamped
/// to `[qp, qp]`, scene-change detection and adaptive quantisation off, so every macroblock of
/// every frame is coded at `qp` whatever the content (no rate-control drift, and this mode never
/// skips a frame). One encoder thread: output is byte-for-byte deterministic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncodeSettings {
    /// H.264 quantiser, clamped by OpenH264 to 12..=51 (lower = better, larger files). Each
    /// step of 6 halves the quantiser step size.
    pub qp: u8,
    /// An IDR (key) frame every this many frames; 1 = every frame is an IDR ("all-intra").
    /// Random access to a timestamp decodes at most `keyframe_interval` frames.
    pub keyframe_interval: u32,
}

impl Default for EncodeSettings {
    /// `qp = 20`, `keyframe_interval = 2`.
    ///
    /// A GOP of 2 is LeRobot's own choice (`g=2` in `encode_video_frames`): a random frame costs
    /// at most two decodes, so random access by timestamp stays cheap, while every other frame
    /// is a P-frame. Measured at 224×224 on textured test frames, QP 20: GOP 2 files are ~45 %
    /// smaller than all-intra (GOP 1) and encode ~1.6× faster; GOP 10 would be another ~65 %
    /// smaller and ~2× faster again, at up to 10 decodes per random access. At QP 20 the codec
    /// costs about 1 dB of RGB PSNR; the rest of the loss is 4:2:0 chroma subsampling.
    fn default() -> Self {
        Self {
            qp: 20,
            keyframe_interval: 2,
        }
    }
}

/// Streams RGB24 frames into an H.264 MP4 file, one frame at a time.
///
/// The file is written under a temporary name in the destination directory and renamed onto
/// `path` by [`Mp4Writer::finish`]; dropping the writer before then (or any error in `finish`)
/// removes the temporary file, so a reader never sees a partial MP4.
///
/// Several episodes may go into one file (LeRobot v3 does this): call
/// [`Mp4Writer::start_episode`] before an episode's first frame to make it an IDR frame, so the
/// episode decodes without any frame of the previous one; its frames then start at
/// `frames_written() / fps` seconds.
pub struct Mp4Writer {
    path: PathBuf,
    tmp: TempFile,
    mux: Option<mp4::Mp4Writer<BufWriter<File>>>,
    encoder: Encoder,
    width: u32,
    height: u32,
    fps: f32,
    timescale: u32,
    frames: usize,
    /// SPS and PPS of the first IDR frame (go into the 'avcC' box).
    params: Option<(Vec<u8>, Vec<u8>)>,
    y: Vec<u8>,
    u: Vec<u8>,
    v: Vec<u8>,
    annex_b: Vec<u8>,
    force_idr: bool,
}

impl std::fmt::Debug for Mp4Writer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mp4Writer")
            .field("path", &self.path)
            .field("width", &self.width)
            .field("height", &self.height)
            .field("fps", &self.fps)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl Mp4Writer {
    /// Starts a new MP4 at `path` (replaced on [`finish`](Self::finish) if it exists) with the
    /// [default settings](EncodeSettings::default).
    ///
    /// # Errors
    ///
    /// [`VideoError::OddDimensions`] if `width` or `height` is odd (frames are not padded:
    /// padding would change the stored size and what a reader returns);
    /// [`VideoError::InvalidArgument`] for a zero or oversized (beyond 3840×2160) frame or an
    /// `fps` that is not finite and in 0.001..=1000; [`VideoError::Io`] if the temporary file
    /// cannot be created; [`VideoError::Encode`] if OpenH264 cannot be initialised.
    pub fn create(path: &Path, width: u32, height: u32, fps: f32) -> Result<Self, VideoError> {
        Self::create_with(path, width, height, fps, EncodeSettings::default())
    }

    /// As [`create`](Self::create), with explicit encoder settings.
    ///
    /// # Errors
    ///
    /// As [`create`](Self::create); also [`VideoError::InvalidArgument`] if
    /// `settings.keyframe_interval` is 0 or `settings.qp` exceeds 51.
    pub fn create_with(
        path: &Path,
        width: u32,
        height: u32,
        fps: f32,
        settings: EncodeSettings,
    ) -> Result<Self, VideoError> {
        let invalid = |reason: String| VideoError::InvalidArgument {
            path: path.to_path_buf(),
            reason,
        };
        if width == 0 || height == 0 {
            return Err(invalid(format!("frame size {width}x{height} is empty")));
        }
        if width % 2 == 1 || height % 2 == 1 {
            return Err(VideoError::OddDimensions {
                path: path.to_path_buf(),
                width,
                height,
            });
        }
        // OpenH264 rejects frames smaller than one 16×16 macroblock (with an opaque error).
        if width < 16 || height < 16 {
            return Err(invalid(format!(
                "frame size {width}x{height} is below the H.264 minimum of 16x16"
            )));
        }
        if width.max(height) > MAX_LONG_SIDE || width.min(height) > MAX_SHORT_SIDE {
            return Err(invalid(format!(
                "frame size {width}x{height} exceeds H.264 level 5.2 (3840x2160)"
            )));
        }
        if !fps.is_finite() || !(0.001..=1000.0).contains(&fps) {
            return Err(invalid(format!("fps {fps} is not in 0.001..=1000")));
        }
        if settings.keyframe_interval == 0 || settings.qp > 51 {
            return Err(invalid(format!(
                "encoder settings {settings:?}: keyframe_interval must be >= 1 and qp <= 51"
            )));
        }
        // 1..=1_000_000 by the fps check above, so the cast is exact.
        let timescale = (f64::from(fps) * f64::from(TICKS_PER_FRAME)).round() as u32;

        let config = EncoderConfig::new()
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(RateControlMode::Bufferbased)
            // Unused for the QP in this mode (the clamp decides); must merely be valid.
            .bitrate(openh264::encoder::BitRate::from_bps(50_000_000))
            .qp(QpRange::new(settings.qp, settings.qp))
            .max_frame_rate(FrameRate::from_hz(fps))
            .skip_frames(false)
            .intra_frame_period(IntraFramePeriod::from_num_frames(
                settings.keyframe_interval,
            ))
            .scene_change_detect(false)
            .adaptive_quantization(false)
            .background_detection(false)
            .complexity(Complexity::Medium)
            .sps_pps_strategy(SpsPpsStrategy::ConstantId)
            .num_threads(1)
            .vui(VuiConfig::bt601());
        let encoder =
            Encoder::with_api_config(OpenH264API::from_source(), config).map_err(|e| {
                VideoError::Encode {
                    path: path.to_path_buf(),
                    index: 0,
                    reason: e.to_string(),
                }
            })?;

        let tmp = TempFile::create(path)?;
        let file = tmp
            .file
            .try_clone()
            .map_err(|e| VideoError::io(path, "open temporary file", e))?;
        let mux_config = mp4::Mp4Config {
            major_brand: mp4::FourCC { value: *b"isom" },
            minor_version: 512,
            compatible_brands: [*b"isom", *b"iso2", *b"avc1", *b"mp41"]
                .into_iter()
                .map(|value| mp4::FourCC { value })
                .collect(),
            timescale,
        };
        let mux = mp4::Mp4Writer::write_start(BufWriter::new(file), &mux_config)
            .map_err(|e| mux_error(path, &e))?;

        let (w, h) = (width as usize, height as usize);
        Ok(Self {
            path: path.to_path_buf(),
            tmp,
            mux: Some(mux),
            encoder,
            width,
            height,
            fps,
            timescale,
            frames: 0,
            params: None,
            y: vec![0; w * h],
            u: vec![0; w * h / 4],
            v: vec![0; w * h / 4],
            annex_b: Vec::new(),
            force_idr: false,
        })
    }

    /// Makes the next frame an IDR frame, so an episode starting there decodes on its own.
    /// (The first frame of the file always is one.)
    pub fn start_episode(&mut self) {
        self.force_idr = self.frames > 0;
    }

    /// Frames pushed so far; the next frame's timestamp is `frames_written() / fps` seconds.
    #[must_use]
    pub const fn frames_written(&self) -> usize {
        self.frames
    }

    /// Encodes one RGB24 frame (row-major, `width * height * 3` bytes) and appends it.
    ///
    /// # Errors
    ///
    /// [`VideoError::FrameLength`] if `rgb` has the wrong length (nothing is written; the writer
    /// stays usable); [`VideoError::Encode`] / [`VideoError::Io`] if encoding or writing fails
    /// (the writer should then be dropped, which removes the temporary file).
    pub fn push_frame(&mut self, rgb: &[u8]) -> Result<(), VideoError> {
        let (w, h) = (self.width as usize, self.height as usize);
        let index = self.frames;
        if rgb.len() != w * h * 3 {
            return Err(VideoError::FrameLength {
                path: self.path.clone(),
                index,
                expected: w * h * 3,
                got: rgb.len(),
                width: self.width,
                height: self.height,
            });
        }
        let path = self.path.clone();
        let encode_error = |reason: String| VideoError::Encode {
            path: path.clone(),
            index,
            reason,
        };
        yuv::rgb_to_yuv420(rgb, w, h, &mut self.y, &mut self.u, &mut self.v);
        let source = YUVSlices::new((&self.y, &self.u, &self.v), (w, h), (w, w / 2, w / 2));
        if self.force_idr {
            self.encoder.force_intra_frame();
            self.force_idr = false;
        }
        let millis = (index as f64 * 1000.0 / f64::from(self.fps)) as u64;
        let bitstream = self
            .encoder
            .encode_at(&source, Timestamp::from_millis(millis))
            .map_err(|e| encode_error(e.to_string()))?;
        if matches!(bitstream.frame_type(), FrameType::Skip | FrameType::Invalid) {
            return Err(encode_error(format!(
                "encoder returned a {:?} frame",
                bitstream.frame_type()
            )));
        }
        let mut annex_b = std::mem::take(&mut self.annex_b);
        annex_b.clear();
        bitstream.write_vec(&mut annex_b);
        let result = self.mux_frame(&annex_b, index);
        self.annex_b = annex_b;
        result
    }

    /// Moves the parameter sets of one encoded frame into 'avcC' and writes its slices as one
    /// AVCC sample at frame `index`.
    fn mux_frame(&mut self, annex_b: &[u8], index: usize) -> Result<(), VideoError> {
        let path = self.path.clone();
        let encode_error = |reason: String| VideoError::Encode {
            path: path.clone(),
            index,
            reason,
        };

        // Parameter sets go into 'avcC' once; the sample keeps the slices (and SEI, if any).
        let mut sample_nals = Vec::new();
        let mut sps = None;
        let mut pps = None;
        let mut is_sync = false;
        for nal in avc::split_annex_b(annex_b) {
            match avc::nal_type(nal) {
                Some(NAL_SPS) => sps = Some(nal),
                Some(NAL_PPS) => pps = Some(nal),
                Some(t) => {
                    is_sync |= t == NAL_IDR;
                    sample_nals.push(nal);
                }
                None => {}
            }
        }
        if sample_nals.is_empty() {
            return Err(encode_error("encoder produced no slice NAL units".into()));
        }
        match (&self.params, sps, pps) {
            (None, Some(sps), Some(pps)) => {
                if sps.len() < 4 {
                    return Err(encode_error(format!(
                        "SPS of {} bytes is too short",
                        sps.len()
                    )));
                }
                self.params = Some((sps.to_vec(), pps.to_vec()));
                self.add_track()?;
            }
            (None, _, _) => return Err(encode_error("first frame carries no SPS/PPS".into())),
            (Some((s0, p0)), s, p) => {
                // ConstantId: repeated parameter sets must equal the ones in 'avcC'.
                if s.is_some_and(|s| s != s0.as_slice()) || p.is_some_and(|p| p != p0.as_slice()) {
                    return Err(encode_error(
                        "encoder changed its SPS/PPS mid-stream".into(),
                    ));
                }
            }
        }
        let mut data = Vec::with_capacity(annex_b.len());
        avc::write_avcc(&sample_nals, &mut data)
            .ok_or_else(|| encode_error("NAL unit over 4 GiB".into()))?;
        let sample = mp4::Mp4Sample {
            start_time: index as u64 * u64::from(TICKS_PER_FRAME),
            duration: TICKS_PER_FRAME,
            rendering_offset: 0,
            is_sync,
            bytes: bytes::Bytes::from(data),
        };
        let mux = self
            .mux
            .as_mut()
            .ok_or_else(|| encode_error("writer already finished".into()))?;
        mux.write_sample(1, &sample)
            .map_err(|e| mux_error(&self.path, &e))?;
        self.frames += 1;
        Ok(())
    }

    fn add_track(&mut self) -> Result<(), VideoError> {
        let Some((sps, pps)) = &self.params else {
            return Ok(());
        };
        let track = mp4::TrackConfig {
            track_type: mp4::TrackType::Video,
            timescale: self.timescale,
            language: "und".into(),
            media_conf: mp4::MediaConfig::AvcConfig(mp4::AvcConfig {
                // Both at most 3840 by the checks in `create_with`.
                width: self.width as u16,
                height: self.height as u16,
                seq_param_set: sps.clone(),
                pic_param_set: pps.clone(),
            }),
        };
        let mux = self.mux.as_mut().ok_or_else(|| VideoError::Encode {
            path: self.path.clone(),
            index: self.frames,
            reason: "writer already finished".into(),
        })?;
        mux.add_track(&track).map_err(|e| mux_error(&self.path, &e))
    }

    /// Writes the index ('moov'), flushes and syncs the file and renames it onto the destination
    /// path. Returns what [`crate::probe_mp4`] will report for it.
    ///
    /// # Errors
    ///
    /// [`VideoError::InvalidArgument`] if no frame was pushed (an MP4 without frames is
    /// useless to every reader); [`VideoError::Io`] if writing or renaming fails. In every error
    /// case no file is left at the destination or under the temporary name.
    pub fn finish(mut self) -> Result<VideoInfo, VideoError> {
        if self.frames == 0 {
            return Err(VideoError::InvalidArgument {
                path: self.path.clone(),
                reason: "no frames to write".into(),
            });
        }
        let Some(mut mux) = self.mux.take() else {
            return Err(VideoError::Encode {
                path: self.path.clone(),
                index: self.frames,
                reason: "writer already finished".into(),
            });
        };
        mux.write_end().map_err(|e| mux_error(&self.path, &e))?;
        let mut buffered = mux.into_writer();
        buffered
            .flush()
            .map_err(|e| VideoError::io(&self.path, "write temporary file", e))?;
        drop(buffered);
        self.tmp
            .file
            .sync_all()
            .map_err(|e| VideoError::io(&self.path, "sync temporary file", e))?;
        self.tmp.persist(&self.path)?;
        // Exactly what `probe_mp4` computes from the written tables.
        let ticks = self.frames as f64 * f64::from(TICKS_PER_FRAME);
        let timescale = f64::from(self.timescale);
        Ok(VideoInfo {
            codec: "h264".into(),
            width: self.width,
            height: self.height,
            fps: (self.frames as f64 * timescale / ticks) as f32,
            frames: self.frames,
            pix_fmt: "yuv420p".into(),
            duration_s: (ticks / timescale) as f32,
        })
    }
}

/// Encodes `frames` (RGB24, row-major, `width * height * 3` bytes each) into an H.264 MP4 at
/// `path`, frame `i` at `i / fps` seconds, with the [default settings](EncodeSettings::default).
///
/// The file appears atomically (temporary file in the same directory, then rename); on any
/// error nothing is left behind.
///
/// # Errors
///
/// Those of [`Mp4Writer::create`], [`Mp4Writer::push_frame`] and [`Mp4Writer::finish`]: odd
/// dimensions, a frame of the wrong byte length, no frames, I/O and encoder failures.
pub fn write_mp4(
    path: &Path,
    width: u32,
    height: u32,
    fps: f32,
    frames: &[&[u8]],
) -> Result<VideoInfo, VideoError> {
    let mut writer = Mp4Writer::create(path, width, height, fps)?;
    for frame in frames {
        writer.push_frame(frame)?;
    }
    writer.finish()
}

fn mux_error(path: &Path, e: &mp4::Error) -> VideoError {
    VideoError::Io {
        path: path.to_path_buf(),
        op: "write MP4 (temporary file)",
        source: std::io::Error::other(e.to_string()),
    }
}

/// A file under a unique temporary name beside its destination, removed on drop unless
/// [persisted](TempFile::persist).
struct TempFile {
    path: PathBuf,
    file: File,
    persisted: bool,
}

impl TempFile {
    fn create(dest: &Path) -> Result<Self, VideoError> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let name = dest
            .file_name()
            .ok_or_else(|| VideoError::InvalidArgument {
                path: dest.to_path_buf(),
                reason: "not a file path".into(),
            })?;
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let path = dir.join(format!(
            ".{}.{}-{n}.tmp",
            name.to_string_lossy(),
            std::process::id()
        ));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| VideoError::io(dest, "create temporary file", e))?;
        Ok(Self {
            path,
            file,
            persisted: false,
        })
    }

    fn persist(&mut self, dest: &Path) -> Result<(), VideoError> {
        std::fs::rename(&self.path, dest)
            .map_err(|e| VideoError::io(dest, "rename temporary file", e))?;
        self.persisted = true;
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.persisted {
            // Best effort: the file may already be gone.
            let _ = std::fs::remove_file(&self.path);
        }
    }
}
