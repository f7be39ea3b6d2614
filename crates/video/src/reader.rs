//! Probing and decoding MP4 files: [`probe_mp4`], [`read_mp4`], [`read_mp4_range`].
//!
//! 8-bit 4:2:0 H.264 ('avc1') is decoded by the built-in OpenH264; with the `ffmpeg` feature
//! every other codec (AV1 'av01', HEVC, VP9, other H.264 profiles) goes to libavcodec
//! (the `ffmpeg` module), fed the same samples with the same timestamps.
//!
//! The container is parsed with the `mp4` crate; the sample table (offsets, sizes, decode and
//! presentation times, sync samples) is rebuilt here from the 'stbl' boxes and checked against
//! the file size, so a truncated or inconsistent file is an error before any decoding.
//! Presentation times honour 'ctts' and the first non-empty 'elst' edit, as ffmpeg does: a file
//! written by ffmpeg/LeRobot (which shifts composition times by one frame and compensates with
//! an edit list) reads with frame `i` at `i / fps`.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use openh264::decoder::{Decoder, DecoderConfig, Flush};
use openh264::formats::YUVSource;
use openh264::OpenH264API;

use crate::avc;
use crate::yuv::{self, Yuv420};
use crate::{VideoError, VideoInfo};

/// One coded frame of the video track, in decode order.
#[derive(Debug, Clone, Copy)]
struct Sample {
    offset: u64,
    size: u32,
    /// Presentation time in media ticks (may be negative for a badly edited file).
    pts: i64,
    is_sync: bool,
}

/// An opened, validated video track.
struct Track {
    path: PathBuf,
    file: File,
    info: VideoInfo,
    timescale: u32,
    samples: Vec<Sample>,
    /// What the built-in OpenH264 decoder needs; `None` if it cannot decode this track.
    h264: Option<H264Params>,
    /// What libavcodec needs; `None` if the track's sample entry is not one it is given.
    #[cfg(feature = "ffmpeg")]
    libav: Option<crate::ffmpeg::Stream>,
}

/// Parameters of an 8-bit 4:2:0 H.264 'avc1' track for OpenH264.
struct H264Params {
    /// SPS then PPS NAL units from 'avcC'.
    param_sets: Vec<Vec<u8>>,
    length_size: usize,
}

/// Which decoder a read uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Backend {
    /// OpenH264 for the H.264 it can decode, libavcodec (feature `ffmpeg`) for everything else.
    Auto,
    /// libavcodec for every codec, H.264 included.
    #[cfg(feature = "ffmpeg")]
    Libav,
}

/// Reads the container only (no decoding): codec, size, frame rate, frame count, duration.
///
/// `fps` is `frames / duration` (exact for constant-frame-rate files); `duration_s` is the sum
/// of the frame durations.
///
/// # Errors
///
/// [`VideoError::NotFound`] if the file does not exist, [`VideoError::Corrupt`] if it is
/// truncated or not a consistent MP4, [`VideoError::NoVideoTrack`], and
/// [`VideoError::UnsupportedCodec`] for a video track that is not H.264 'avc1' (e.g. AV1
/// `av01`, LeRobot's default codec) or not 8-bit 4:2:0. With the `ffmpeg` feature, AV1
/// ('av01'), HEVC ('hvc1'/'hev1'), VP9 ('vp09'), VP8 ('vp08') and every H.264 ('avc1'/'avc3')
/// are probed too; `pix_fmt` then comes from the codec configuration box ('av1C', 'hvcC',
/// 'vpcC', the SPS in 'avcC').
pub fn probe_mp4(path: &Path) -> Result<VideoInfo, VideoError> {
    Ok(Track::open(path)?.info)
}

/// Decodes every frame to RGB24 (`width * height * 3` bytes each, row-major), in presentation
/// order. Colour conversion: BT.601 limited range (see [`crate::yuv`]).
///
/// With the `ffmpeg` feature, tracks OpenH264 cannot decode (AV1, HEVC, VP9, H.264 other than
/// 8-bit 4:2:0) are decoded by libavcodec and converted by libswscale (see the `ffmpeg` module);
/// 8-bit 4:2:0 H.264 still goes through OpenH264, so its frames are the same in both builds.
///
/// # Errors
///
/// Those of [`probe_mp4`], and [`VideoError::Decode`] if the H.264 stream is corrupt or the
/// decoder's pictures do not match the container (count or size); with libavcodec,
/// [`VideoError::Ffmpeg`] for what it reports.
pub fn read_mp4(path: &Path) -> Result<(VideoInfo, Vec<Vec<u8>>), VideoError> {
    read(path, None, Backend::Auto)
}

/// Decodes the frames whose presentation timestamps lie in `[from_s, to_s)` (seconds), in
/// presentation order; [`VideoInfo`] describes the whole file.
///
/// This is how LeRobot v3 addresses an episode inside a shared MP4 (`from_timestamp`,
/// `to_timestamp` in the episodes table). Both bounds are compared with a tolerance of a
/// quarter frame period, so `f32` timestamps like `1.2` select the frame at exactly 1.2 s and
/// not the one before `to_s`. Decoding starts at the last sync (IDR) frame at or before the
/// first wanted frame; only wanted frames are converted to RGB. An empty range yields no frames.
///
/// # Errors
///
/// Those of [`read_mp4`]; [`VideoError::InvalidArgument`] if a bound is not finite.
pub fn read_mp4_range(
    path: &Path,
    from_s: f32,
    to_s: f32,
) -> Result<(VideoInfo, Vec<Vec<u8>>), VideoError> {
    read(path, Some((from_s, to_s)), Backend::Auto)
}

/// [`read_mp4`] (`range` `None`) or [`read_mp4_range`] with the given decoder.
pub(crate) fn read(
    path: &Path,
    range: Option<(f32, f32)>,
    backend: Backend,
) -> Result<(VideoInfo, Vec<Vec<u8>>), VideoError> {
    let Some((from_s, to_s)) = range else {
        let mut track = Track::open(path)?;
        let n = track.samples.len();
        let frames = track.decode(0, n, |_| true, backend)?;
        return Ok((track.info, frames));
    };
    if !from_s.is_finite() || !to_s.is_finite() {
        return Err(VideoError::InvalidArgument {
            path: path.to_path_buf(),
            reason: format!("time range [{from_s}, {to_s}) is not finite"),
        });
    }
    let mut track = Track::open(path)?;
    let eps = 0.25 / f64::from(track.info.fps.max(f32::MIN_POSITIVE));
    let (from, to) = (f64::from(from_s) - eps, f64::from(to_s) - eps);
    let ts = f64::from(track.timescale);
    let wanted = |pts: i64| {
        let t = pts as f64 / ts;
        t >= from && t < to
    };
    let hits: Vec<usize> = (0..track.samples.len())
        .filter(|&i| wanted(track.samples[i].pts))
        .collect();
    let (Some(&first), Some(&last)) = (hits.first(), hits.last()) else {
        return Ok((track.info, Vec::new()));
    };
    // Start from the last sync sample at or before the first wanted one (decode order).
    let start = (0..=first)
        .rev()
        .find(|&i| track.samples[i].is_sync)
        .unwrap_or(0);
    let frames = track.decode(start, last + 1, wanted, backend)?;
    Ok((track.info, frames))
}

impl Track {
    fn open(path: &Path) -> Result<Self, VideoError> {
        let file = File::open(path).map_err(|e| VideoError::open(path, e))?;
        let len = file
            .metadata()
            .map_err(|e| VideoError::io(path, "stat", e))?
            .len();
        if len == 0 {
            return Err(VideoError::corrupt(path, "empty file"));
        }
        let header = {
            let reader = BufReader::new(&file);
            // The `mp4` crate indexes into tables with a few `unwrap`s; a malformed file must
            // give an error, not take the caller down.
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
                mp4::Mp4Reader::read_header(reader, len)
            }))
            .map_err(|_| VideoError::corrupt(path, "MP4 parser rejected the box structure"))?
            .map_err(|e| VideoError::corrupt(path, e.to_string()))?
        };
        let moov = &header.moov;
        let trak = moov
            .traks
            .iter()
            .find(|t| t.mdia.hdlr.handler_type.value == *b"vide")
            .ok_or_else(|| VideoError::NoVideoTrack {
                path: path.to_path_buf(),
            })?;
        // The 'avc1' entry as the `mp4` crate parsed it: size, SPS, PPS, NAL length size.
        let avc1 = trak.mdia.minf.stbl.stsd.avc1.as_ref().map(|avc1| {
            let avcc = &avc1.avcc;
            AvcEntry {
                width: u32::from(avc1.width),
                height: u32::from(avc1.height),
                sps: avcc
                    .sequence_parameter_sets
                    .first()
                    .map(|p| p.bytes.clone()),
                pps: avcc.picture_parameter_sets.first().map(|p| p.bytes.clone()),
                length_size: usize::from(avcc.length_size_minus_one & 3) + 1,
            }
        });
        let codec = CodecSetup::new(path, &file, len, avc1)?;
        let timescale = trak.mdia.mdhd.timescale;
        if timescale == 0 {
            return Err(VideoError::corrupt(path, "media timescale is 0"));
        }
        // The `mp4` crate's box types are not nameable outside it: copy the tables out here.
        let tables = {
            let stbl = &trak.mdia.minf.stbl;
            RawTables {
                fixed_size: stbl.stsz.sample_size,
                sizes: stbl.stsz.sample_sizes.clone(),
                count: stbl.stsz.sample_count as usize,
                chunk_offsets: match (&stbl.stco, &stbl.co64) {
                    (Some(stco), _) => stco.entries.iter().map(|&o| u64::from(o)).collect(),
                    (None, Some(co64)) => co64.entries.clone(),
                    (None, None) => Vec::new(),
                },
                stsc: stbl
                    .stsc
                    .entries
                    .iter()
                    .map(|e| (e.first_chunk, e.samples_per_chunk))
                    .collect(),
                stts: stbl
                    .stts
                    .entries
                    .iter()
                    .map(|e| (e.sample_count, e.sample_delta))
                    .collect(),
                ctts: stbl.ctts.as_ref().map_or_else(Vec::new, |c| {
                    c.entries
                        .iter()
                        .map(|e| (e.sample_count, e.sample_offset))
                        .collect()
                }),
                stss: stbl.stss.as_ref().map(|s| s.entries.clone()),
                elst: trak
                    .edts
                    .as_ref()
                    .and_then(|e| e.elst.as_ref())
                    .map_or_else(Vec::new, |l| {
                        l.entries
                            .iter()
                            .map(|e| (e.segment_duration, e.media_time))
                            .collect()
                    }),
                media_timescale: trak.mdia.mdhd.timescale,
                movie_timescale: moov.mvhd.timescale,
            }
        };
        let (samples, total_ticks) =
            sample_table(&tables, len).map_err(|e| VideoError::corrupt(path, e))?;
        let frames = samples.len();
        let duration_s = (total_ticks as f64 / f64::from(timescale)) as f32;
        let fps = if total_ticks > 0 {
            (frames as f64 * f64::from(timescale) / total_ticks as f64) as f32
        } else {
            0.0
        };
        let info = VideoInfo {
            codec: codec.name,
            width: codec.width,
            height: codec.height,
            fps,
            frames,
            pix_fmt: codec.pix_fmt,
            duration_s,
        };
        if info.width == 0 || info.height == 0 || info.width % 2 == 1 || info.height % 2 == 1 {
            return Err(VideoError::corrupt(
                path,
                format!("invalid frame size {}x{}", info.width, info.height),
            ));
        }
        Ok(Self {
            path: path.to_path_buf(),
            file,
            info,
            timescale,
            samples,
            h264: codec.h264,
            #[cfg(feature = "ffmpeg")]
            libav: codec.libav,
        })
    }

    /// Reads sample `i`'s coded bytes into `buf`.
    fn read_sample(&mut self, i: usize, buf: &mut Vec<u8>) -> Result<(), VideoError> {
        let s = self.samples[i];
        buf.resize(s.size as usize, 0);
        self.file
            .seek(SeekFrom::Start(s.offset))
            .and_then(|_| self.file.read_exact(buf))
            .map_err(|e| VideoError::io(&self.path, "read sample", e))
    }

    /// Decodes samples `start..end` (decode order) with `backend` and returns, in presentation
    /// order, the RGB frames whose presentation time satisfies `keep`.
    fn decode(
        &mut self,
        start: usize,
        end: usize,
        keep: impl Fn(i64) -> bool,
        backend: Backend,
    ) -> Result<Vec<Vec<u8>>, VideoError> {
        if backend == Backend::Auto && self.h264.is_some() {
            return self.decode_openh264(start, end, keep);
        }
        #[cfg(feature = "ffmpeg")]
        if let Some(stream) = self.libav.take() {
            let (w, h) = (self.info.width, self.info.height);
            let pts: Vec<i64> = self.samples[start..end].iter().map(|s| s.pts).collect();
            let path = self.path.clone();
            let result = crate::ffmpeg::decode(
                &path,
                &stream,
                (w, h),
                start,
                &pts,
                |k, buf| self.read_sample(start + k, buf),
                &keep,
            );
            self.libav = Some(stream);
            return result;
        }
        Err(VideoError::UnsupportedCodec {
            path: self.path.clone(),
            codec: self.info.codec.clone(),
        })
    }

    /// [`Track::decode`] with OpenH264 (`self.h264` must be set).
    fn decode_openh264(
        &mut self,
        start: usize,
        end: usize,
        keep: impl Fn(i64) -> bool,
    ) -> Result<Vec<Vec<u8>>, VideoError> {
        let path = self.path.clone();
        let decode_error = |reason: String| VideoError::Decode {
            path: path.clone(),
            reason,
        };
        let Some(params) = self.h264.as_ref() else {
            return Err(decode_error("not an 8-bit 4:2:0 H.264 track".into()));
        };
        let (param_sets, length_size) = (params.param_sets.clone(), params.length_size);
        let n = end - start;
        // The decoder emits pictures in presentation order: the k-th picture is the decoded
        // sample with the k-th smallest presentation time.
        let mut order: Vec<i64> = self.samples[start..end].iter().map(|s| s.pts).collect();
        order.sort_unstable();
        let (w, h) = (self.info.width as usize, self.info.height as usize);

        let config = DecoderConfig::new().flush_after_decode(Flush::NoFlush);
        let mut decoder = Decoder::with_api_config(OpenH264API::from_source(), config)
            .map_err(|e| decode_error(format!("cannot create decoder: {e}")))?;
        let mut out = Vec::new();
        let mut emitted = 0usize;
        let mut raw = Vec::new();
        let mut annex_b = Vec::new();
        let mut convert = |pic: &openh264::decoder::DecodedYUV<'_>,
                           emitted: &mut usize|
         -> Result<(), VideoError> {
            let k = *emitted;
            *emitted += 1;
            let Some(&pts) = order.get(k) else {
                return Err(decode_error(format!(
                    "decoder produced more pictures than the {} samples fed",
                    order.len()
                )));
            };
            if !keep(pts) {
                return Ok(());
            }
            let (pw, ph) = pic.dimensions();
            if (pw, ph) != (w, h) {
                return Err(decode_error(format!(
                    "picture is {pw}x{ph}, container says {w}x{h}"
                )));
            }
            let (ys, us, _) = pic.strides();
            let planes = Yuv420 {
                y: pic.y(),
                u: pic.u(),
                v: pic.v(),
                y_stride: ys,
                uv_stride: us,
                width: w,
                height: h,
            };
            if !planes.is_consistent() {
                return Err(decode_error("decoder returned undersized planes".into()));
            }
            let mut rgb = vec![0u8; w * h * 3];
            yuv::yuv420_to_rgb(&planes, &mut rgb);
            out.push(rgb);
            Ok(())
        };
        for k in 0..n {
            self.read_sample(start + k, &mut raw)?;
            annex_b.clear();
            if k == 0 {
                for ps in &param_sets {
                    avc::push_annex_b(ps, &mut annex_b);
                }
            }
            avc::avcc_to_annex_b(&raw, length_size, &mut annex_b).map_err(|e| {
                VideoError::corrupt(&self.path, format!("sample {}: {e}", start + k))
            })?;
            match decoder.decode(&annex_b) {
                Ok(Some(pic)) => convert(&pic, &mut emitted)?,
                Ok(None) => {}
                Err(e) => return Err(decode_error(format!("sample {}: {e}", start + k))),
            }
        }
        let rest = decoder
            .flush_remaining()
            .map_err(|e| decode_error(format!("flush: {e}")))?;
        for pic in &rest {
            convert(pic, &mut emitted)?;
        }
        if emitted != n {
            return Err(decode_error(format!(
                "{n} samples decoded to {emitted} pictures"
            )));
        }
        Ok(out)
    }
}

/// The 'avc1' sample entry as the `mp4` crate parsed it.
struct AvcEntry {
    width: u32,
    height: u32,
    sps: Option<Vec<u8>>,
    pps: Option<Vec<u8>>,
    length_size: usize,
}

/// What the video track's sample entry says: codec, pixel format, frame size, and how to
/// decode it.
struct CodecSetup {
    name: String,
    pix_fmt: String,
    width: u32,
    height: u32,
    h264: Option<H264Params>,
    #[cfg(feature = "ffmpeg")]
    libav: Option<crate::ffmpeg::Stream>,
}

impl CodecSetup {
    /// Checks that this build can decode the track: 8-bit 4:2:0 H.264 always (OpenH264);
    /// with the `ffmpeg` feature, whatever sample entry libavcodec is given.
    fn new(path: &Path, file: &File, len: u64, avc1: Option<AvcEntry>) -> Result<Self, VideoError> {
        #[cfg(feature = "ffmpeg")]
        let entry = video_sample_entry(file, len);
        #[cfg(feature = "ffmpeg")]
        let libav = entry.as_ref().and_then(crate::ffmpeg::Stream::for_entry);
        if let Some(avc1) = avc1 {
            let (Some(sps), Some(pps)) = (avc1.sps, avc1.pps) else {
                return Err(VideoError::corrupt(path, "avcC box lacks an SPS or PPS"));
            };
            let pix_fmt = sps_pix_fmt(&sps)
                .ok_or_else(|| VideoError::corrupt(path, "unreadable SPS in avcC"))?;
            let h264 = (pix_fmt == "yuv420p").then(|| H264Params {
                param_sets: vec![sps, pps],
                length_size: avc1.length_size,
            });
            #[cfg(feature = "ffmpeg")]
            let decodable = h264.is_some() || libav.is_some();
            #[cfg(not(feature = "ffmpeg"))]
            let decodable = h264.is_some();
            if !decodable {
                return Err(VideoError::UnsupportedCodec {
                    path: path.to_path_buf(),
                    codec: format!("h264 ({pix_fmt})"),
                });
            }
            return Ok(Self {
                name: "h264".into(),
                pix_fmt: pix_fmt.into(),
                width: avc1.width,
                height: avc1.height,
                h264,
                #[cfg(feature = "ffmpeg")]
                libav,
            });
        }
        #[cfg(feature = "ffmpeg")]
        if let (Some(entry), Some(libav)) = (&entry, libav) {
            let (width, height) = entry
                .dimensions()
                .ok_or_else(|| VideoError::corrupt(path, "video sample entry is too short"))?;
            return Ok(Self {
                name: libav.name().into(),
                pix_fmt: entry.pix_fmt(),
                width,
                height,
                h264: None,
                libav: Some(libav),
            });
        }
        Err(VideoError::UnsupportedCodec {
            path: path.to_path_buf(),
            codec: codec_name(video_sample_entry(file, len).map(|e| e.fourcc)),
        })
    }
}

/// The first sample entry of the first video track, as stored in the file.
#[derive(Debug, Clone)]
pub(crate) struct SampleEntry {
    /// The entry's box type ('avc1', 'av01', 'hvc1', …).
    pub(crate) fourcc: [u8; 4],
    /// The entry's body (after its 8-byte box header).
    body: Vec<u8>,
}

/// Bytes of a visual sample entry's fixed fields (ISO/IEC 14496-12 `VisualSampleEntry`),
/// after which its child boxes ('avcC', 'av1C', 'colr', …) follow.
const VISUAL_ENTRY_FIELDS: usize = 78;

#[cfg_attr(not(feature = "ffmpeg"), allow(dead_code))]
impl SampleEntry {
    /// Width and height from the visual sample entry's fixed fields.
    pub(crate) fn dimensions(&self) -> Option<(u32, u32)> {
        let w = u16::from_be_bytes(self.body.get(24..26)?.try_into().ok()?);
        let h = u16::from_be_bytes(self.body.get(26..28)?.try_into().ok()?);
        Some((u32::from(w), u32::from(h)))
    }

    /// The body of the child box `t` (e.g. the codec configuration record 'av1C').
    pub(crate) fn child(&self, t: &[u8; 4]) -> Option<&[u8]> {
        child(self.body.get(VISUAL_ENTRY_FIELDS..)?, t)
    }

    /// The pixel format the codec configuration box declares, as ffmpeg spells it, or
    /// `"unknown"`.
    pub(crate) fn pix_fmt(&self) -> String {
        let fmt = match &self.fourcc {
            b"av01" => self.child(b"av1C").and_then(av1c_pix_fmt),
            b"hvc1" | b"hev1" => self.child(b"hvcC").and_then(hvcc_pix_fmt),
            b"vp09" => self.child(b"vpcC").and_then(vpcc_pix_fmt),
            b"avc1" | b"avc3" => self
                .child(b"avcC")
                .and_then(avcc_first_sps)
                .and_then(sps_pix_fmt)
                .map(str::to_owned),
            b"vp08" => Some("yuv420p".to_owned()),
            _ => None,
        };
        fmt.unwrap_or_else(|| "unknown".into())
    }
}

/// ffmpeg's name of a planar YUV (or gray) format of `depth` bits with the given chroma
/// subsampling.
#[cfg_attr(not(feature = "ffmpeg"), allow(dead_code))]
fn yuv_pix_fmt(monochrome: bool, sub_x: bool, sub_y: bool, depth: u8) -> Option<String> {
    let base = match (monochrome, sub_x, sub_y) {
        (true, _, _) => "gray",
        (false, true, true) => "yuv420p",
        (false, true, false) => "yuv422p",
        (false, false, false) => "yuv444p",
        (false, false, true) => "yuv440p",
    };
    Some(match depth {
        8 => base.to_owned(),
        10 | 12 => format!("{base}{depth}le"),
        _ => return None,
    })
}

/// Pixel format from an 'av1C' record (AV1 codec configuration, AV1-ISOBMFF §2.3).
#[cfg_attr(not(feature = "ffmpeg"), allow(dead_code))]
fn av1c_pix_fmt(av1c: &[u8]) -> Option<String> {
    let &[marker, _profile_level, b, ..] = av1c else {
        return None;
    };
    if marker != 0x81 {
        return None;
    }
    let bit = |n: u8| b & (1 << n) != 0;
    let depth = match (bit(6), bit(5)) {
        (false, _) => 8,
        (true, false) => 10,
        (true, true) => 12,
    };
    yuv_pix_fmt(bit(4), bit(3), bit(2), depth)
}

/// Pixel format from an 'hvcC' record (HEVC decoder configuration, ISO/IEC 14496-15 §8.3.3).
#[cfg_attr(not(feature = "ffmpeg"), allow(dead_code))]
fn hvcc_pix_fmt(hvcc: &[u8]) -> Option<String> {
    let chroma = hvcc.get(16)? & 3;
    let depth = (hvcc.get(17)? & 7) + 8;
    let (mono, sx, sy) = match chroma {
        0 => (true, true, true),
        1 => (false, true, true),
        2 => (false, true, false),
        _ => (false, false, false),
    };
    yuv_pix_fmt(mono, sx, sy, depth)
}

/// Pixel format from a 'vpcC' box (VP codec configuration, version 1: a full box).
#[cfg_attr(not(feature = "ffmpeg"), allow(dead_code))]
fn vpcc_pix_fmt(vpcc: &[u8]) -> Option<String> {
    let b = *vpcc.get(6)?;
    let (depth, chroma) = (b >> 4, (b >> 1) & 7);
    let (sx, sy) = match chroma {
        0 | 1 => (true, true),
        2 => (true, false),
        _ => (false, false),
    };
    yuv_pix_fmt(false, sx, sy, depth)
}

/// The first SPS NAL unit of an 'avcC' record.
#[cfg_attr(not(feature = "ffmpeg"), allow(dead_code))]
fn avcc_first_sps(avcc: &[u8]) -> Option<&[u8]> {
    if avcc.get(5)? & 0x1f == 0 {
        return None;
    }
    let n = usize::from(u16::from_be_bytes(avcc.get(6..8)?.try_into().ok()?));
    avcc.get(8..8 + n)
}

/// The sample-table boxes of a track, copied out of the `mp4` crate's (unnameable) box types.
#[derive(Debug, Default, Clone)]
struct RawTables {
    /// stsz: the common sample size (0 if sizes vary) and the per-sample sizes.
    fixed_size: u32,
    sizes: Vec<u32>,
    count: usize,
    /// stco/co64 chunk offsets.
    chunk_offsets: Vec<u64>,
    /// stsc: (first_chunk, samples_per_chunk).
    stsc: Vec<(u32, u32)>,
    /// stts: (sample_count, sample_delta).
    stts: Vec<(u32, u32)>,
    /// ctts: (sample_count, sample_offset).
    ctts: Vec<(u32, i32)>,
    /// stss: 1-based sync sample numbers; `None` means every sample is a sync sample.
    stss: Option<Vec<u32>>,
    /// elst: (segment_duration in movie ticks, media_time in media ticks).
    elst: Vec<(u64, u64)>,
    media_timescale: u32,
    movie_timescale: u32,
}

/// Rebuilds and validates the sample table. Returns the samples in decode order and the track
/// duration in media ticks, or what is wrong.
fn sample_table(t: &RawTables, file_len: u64) -> Result<(Vec<Sample>, u64), String> {
    let count = t.count;
    if count == 0 {
        return Err("video track has no samples".into());
    }
    if t.chunk_offsets.is_empty() {
        return Err("no chunk offset table (stco/co64)".into());
    }
    if t.stsc.first().is_none_or(|e| e.0 != 1) {
        return Err("sample-to-chunk table (stsc) is empty or does not start at chunk 1".into());
    }
    let size_of = |i: usize| -> Option<u32> {
        if t.fixed_size > 0 {
            Some(t.fixed_size)
        } else {
            t.sizes.get(i).copied()
        }
    };
    // Offsets and sizes.
    let mut samples = Vec::with_capacity(count);
    'chunks: for (c, &chunk_offset) in t.chunk_offsets.iter().enumerate() {
        let chunk = c as u64 + 1;
        let per_chunk = t
            .stsc
            .iter()
            .rev()
            .find(|e| u64::from(e.0) <= chunk)
            .map_or(0, |e| e.1);
        let mut offset = chunk_offset;
        for _ in 0..per_chunk {
            let i = samples.len();
            if i == count {
                break 'chunks;
            }
            let size = size_of(i).ok_or_else(|| format!("sample {i} has no size in stsz"))?;
            let end = offset.checked_add(u64::from(size)).filter(|&e| e <= file_len).ok_or_else(|| {
                format!("sample {i} ({size} bytes at offset {offset}) lies beyond the end of the file ({file_len} bytes)")
            })?;
            samples.push(Sample {
                offset,
                size,
                pts: 0,
                is_sync: false,
            });
            offset = end;
        }
    }
    if samples.len() != count {
        return Err(format!(
            "chunk tables place {} of {count} samples",
            samples.len()
        ));
    }
    // Presentation time = decode time (stts) + composition offset (ctts) + edit-list shift.
    let mut dts = Vec::with_capacity(count);
    let mut ticks: u64 = 0;
    for &(n, delta) in &t.stts {
        for _ in 0..n {
            if dts.len() == count {
                break;
            }
            dts.push(ticks);
            ticks += u64::from(delta);
        }
    }
    if dts.len() != count {
        return Err(format!(
            "time-to-sample table (stts) covers {} of {count} samples",
            dts.len()
        ));
    }
    let mut cts_offsets = vec![0i64; count];
    let mut i = 0;
    for &(n, off) in &t.ctts {
        for _ in 0..n {
            if let Some(slot) = cts_offsets.get_mut(i) {
                *slot = i64::from(off);
            }
            i += 1;
        }
    }
    let shift = edit_shift(t);
    for (s, (&d, &o)) in samples.iter_mut().zip(dts.iter().zip(&cts_offsets)) {
        s.pts = i64::try_from(d)
            .unwrap_or(i64::MAX)
            .saturating_add(o)
            .saturating_add(shift);
    }
    match &t.stss {
        None => samples.iter_mut().for_each(|s| s.is_sync = true),
        Some(stss) => {
            for &n in stss {
                if let Some(s) = (n as usize).checked_sub(1).and_then(|i| samples.get_mut(i)) {
                    s.is_sync = true;
                }
            }
        }
    }
    Ok((samples, ticks))
}

/// Ticks to add to `dts + ctts` to get the presentation time: leading empty edits delay the
/// track, the first real edit's `media_time` is the media time shown at that point.
fn edit_shift(t: &RawTables) -> i64 {
    let mut delay: i64 = 0;
    for &(segment_duration, media_time) in &t.elst {
        // media_time -1 (u32::MAX in version 0, u64::MAX in version 1) marks an empty edit.
        if media_time == u64::from(u32::MAX) || media_time == u64::MAX {
            if t.movie_timescale > 0 {
                let ticks = u128::from(segment_duration) * u128::from(t.media_timescale)
                    / u128::from(t.movie_timescale);
                delay = delay.saturating_add(i64::try_from(ticks).unwrap_or(i64::MAX));
            }
            continue;
        }
        return delay.saturating_sub(i64::try_from(media_time).unwrap_or(i64::MAX));
    }
    delay
}

/// Short codec name for a sample entry four-cc.
fn codec_name(fourcc: Option<[u8; 4]>) -> String {
    match fourcc.as_ref().map(|f| &f[..]) {
        Some(b"av01") => "av1".into(),
        Some(b"hvc1" | b"hev1") => "hevc".into(),
        Some(b"vp09") => "vp9".into(),
        Some(b"vp08") => "vp8".into(),
        Some(b"avc3" | b"avc2" | b"avc4") => "h264 (avc3-style in-band parameter sets)".into(),
        Some(b"mp4v") => "mpeg4".into(),
        Some(f) => format!("'{}'", String::from_utf8_lossy(f)),
        None => "unknown".into(),
    }
}

/// The first sample entry of the first video track (moov/trak/mdia/minf/stbl/stsd), read
/// directly, since the `mp4` crate keeps only the entries it understands.
fn video_sample_entry(mut file: &File, len: u64) -> Option<SampleEntry> {
    file.seek(SeekFrom::Start(0)).ok()?;
    let mut pos = 0u64;
    while pos + 8 <= len {
        let mut h = [0u8; 16];
        file.seek(SeekFrom::Start(pos)).ok()?;
        file.read_exact(&mut h[..8]).ok()?;
        let mut size = u64::from(u32::from_be_bytes([h[0], h[1], h[2], h[3]]));
        let mut header = 8;
        if size == 1 {
            file.read_exact(&mut h[8..]).ok()?;
            size = u64::from_be_bytes([h[8], h[9], h[10], h[11], h[12], h[13], h[14], h[15]]);
            header = 16;
        } else if size == 0 {
            size = len - pos;
        }
        if size < header || pos + size > len {
            return None;
        }
        if &h[4..8] == b"moov" {
            let mut body = vec![0u8; usize::try_from(size - header).ok()?];
            file.read_exact(&mut body).ok()?;
            return boxes(&body)
                .filter(|(t, _)| t == b"trak")
                .find_map(|(_, trak)| {
                    let mdia = child(trak, b"mdia")?;
                    let hdlr = child(mdia, b"hdlr")?;
                    if hdlr.get(8..12)? != b"vide" {
                        return None;
                    }
                    let stsd = child(child(child(mdia, b"minf")?, b"stbl")?, b"stsd")?;
                    // Full-box header and entry count, then the first entry.
                    let (fourcc, body) = boxes(stsd.get(8..)?).next()?;
                    Some(SampleEntry {
                        fourcc,
                        body: body.to_vec(),
                    })
                });
        }
        pos += size;
    }
    None
}

/// The body of the first child box of type `t`.
fn child<'a>(body: &'a [u8], t: &[u8; 4]) -> Option<&'a [u8]> {
    boxes(body).find(|(ty, _)| ty == t).map(|(_, b)| b)
}

/// Iterates `(type, body)` over the boxes packed in `buf`; stops at the first malformed one.
fn boxes(buf: &[u8]) -> impl Iterator<Item = ([u8; 4], &[u8])> {
    let mut rest = buf;
    std::iter::from_fn(move || {
        let size = u32::from_be_bytes(rest.get(0..4)?.try_into().ok()?) as usize;
        let ty: [u8; 4] = rest.get(4..8)?.try_into().ok()?;
        let (header, size) = match size {
            0 => (8, rest.len()),
            1 => (
                16,
                usize::try_from(u64::from_be_bytes(rest.get(8..16)?.try_into().ok()?)).ok()?,
            ),
            s => (8, s),
        };
        if size < header || size > rest.len() {
            return None;
        }
        let body = &rest[header..size];
        rest = &rest[size..];
        Some((ty, body))
    })
}

/// The pixel format an SPS declares ("yuv420p", "yuv422p", "gray", "yuv420p10le", …), or `None`
/// if it cannot be parsed.
fn sps_pix_fmt(sps: &[u8]) -> Option<&'static str> {
    // Header byte, profile_idc, constraint flags, level_idc, then exp-Golomb fields.
    let profile = *sps.get(1)?;
    let rbsp = unescape(sps.get(4..)?);
    let mut bits = BitReader {
        data: &rbsp,
        pos: 0,
    };
    let _sps_id = bits.ue()?;
    let (chroma, depth) = if matches!(
        profile,
        100 | 110 | 122 | 244 | 44 | 83 | 86 | 118 | 128 | 138 | 139 | 134 | 135
    ) {
        let chroma = bits.ue()?;
        if chroma == 3 {
            bits.bit()?; // separate_colour_plane_flag
        }
        let luma_depth = bits.ue()? + 8;
        let _chroma_depth = bits.ue()? + 8;
        (chroma, luma_depth)
    } else {
        (1, 8)
    };
    Some(match (chroma, depth) {
        (0, 8) => "gray",
        (1, 8) => "yuv420p",
        (2, 8) => "yuv422p",
        (3, 8) => "yuv444p",
        (1, 10) => "yuv420p10le",
        (2, 10) => "yuv422p10le",
        (3, 10) => "yuv444p10le",
        _ => "other",
    })
}

/// Removes emulation-prevention bytes (`00 00 03` → `00 00`).
fn unescape(nal: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(nal.len());
    let mut zeros = 0;
    for &b in nal {
        if zeros >= 2 && b == 3 {
            zeros = 0;
            continue;
        }
        zeros = if b == 0 { zeros + 1 } else { 0 };
        out.push(b);
    }
    out
}

struct BitReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl BitReader<'_> {
    fn bit(&mut self) -> Option<u32> {
        let byte = *self.data.get(self.pos / 8)?;
        let b = (byte >> (7 - self.pos % 8)) & 1;
        self.pos += 1;
        Some(u32::from(b))
    }

    /// Unsigned exp-Golomb code.
    fn ue(&mut self) -> Option<u32> {
        let mut zeros = 0;
        while self.bit()? == 0 {
            zeros += 1;
            if zeros > 31 {
                return None;
            }
        }
        let mut v = 0u32;
        for _ in 0..zeros {
            v = (v << 1) | self.bit()?;
        }
        Some((1u32 << zeros) - 1 + v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two chunks of 3 and 2 samples, sizes 10..14, GOP 2, the ffmpeg-style one-frame
    /// composition delay compensated by the edit list.
    fn tables() -> RawTables {
        RawTables {
            fixed_size: 0,
            sizes: vec![10, 11, 12, 13, 14],
            count: 5,
            chunk_offsets: vec![100, 1000],
            stsc: vec![(1, 3), (2, 2)],
            stts: vec![(5, 1024)],
            ctts: vec![(5, 1024)],
            stss: Some(vec![1, 3, 5]),
            elst: vec![(500, 1024)],
            media_timescale: 10240,
            movie_timescale: 1000,
        }
    }

    #[test]
    fn sample_table_offsets_times_and_sync() {
        let (samples, ticks) = sample_table(&tables(), 2000).expect("valid tables");
        assert_eq!(ticks, 5 * 1024);
        let offsets: Vec<u64> = samples.iter().map(|s| s.offset).collect();
        assert_eq!(offsets, [100, 110, 121, 1000, 1013]);
        let pts: Vec<i64> = samples.iter().map(|s| s.pts).collect();
        assert_eq!(pts, [0, 1024, 2048, 3072, 4096]);
        let sync: Vec<bool> = samples.iter().map(|s| s.is_sync).collect();
        assert_eq!(sync, [true, false, true, false, true]);
    }

    #[test]
    fn sample_table_rejects_truncation_and_gaps() {
        // The last sample ends at 1027 > 1020 bytes.
        assert!(sample_table(&tables(), 1020)
            .expect_err("truncated")
            .contains("beyond the end"));
        let mut t = tables();
        t.stts = vec![(4, 1024)];
        assert!(sample_table(&t, 2000)
            .expect_err("short stts")
            .contains("stts"));
        let mut t = tables();
        t.chunk_offsets.pop();
        assert!(sample_table(&t, 2000)
            .expect_err("missing chunk")
            .contains("place 3 of 5"));
        let mut t = tables();
        t.count = 0;
        assert!(sample_table(&t, 2000).is_err());
    }

    #[test]
    fn empty_edit_delays_the_track() {
        let mut t = tables();
        // 100 ms empty edit (movie timescale 1000) = 1024 media ticks, then media from 0.
        t.elst = vec![(100, u64::from(u32::MAX)), (500, 0)];
        t.ctts.clear();
        assert_eq!(edit_shift(&t), 1024);
    }

    #[test]
    fn sps_pixel_formats() {
        // From the LeRobot fixture (High profile, 4:2:0, 8-bit).
        let high = [0x67, 0x64, 0x00, 0x0a, 0xac, 0xe4, 0x10, 0x9a, 0x10];
        assert_eq!(sps_pix_fmt(&high), Some("yuv420p"));
        // Baseline profile carries no chroma_format_idc: always 4:2:0 8-bit.
        assert_eq!(
            sps_pix_fmt(&[0x67, 0x42, 0xc0, 0x1e, 0xf4]),
            Some("yuv420p")
        );
        // High 4:2:2 (profile 122): sps_id ue=0 ('1'), chroma ue=2 ('011'), depths ue=0 ('1','1').
        assert_eq!(
            sps_pix_fmt(&[0x67, 122, 0, 0x1e, 0b1011_1100]),
            Some("yuv422p")
        );
        assert_eq!(sps_pix_fmt(&[0x67, 0x64]), None);
    }

    #[test]
    fn emulation_prevention_is_removed() {
        assert_eq!(
            unescape(&[0, 0, 3, 1, 0, 0, 3, 0, 3]),
            vec![0, 0, 1, 0, 0, 0, 3]
        );
    }

    #[test]
    fn box_walker_stops_on_malformed_sizes() {
        let mut buf = Vec::new();
        buf.extend_from_slice(&[0, 0, 0, 12]);
        buf.extend_from_slice(b"free");
        buf.extend_from_slice(&[1, 2, 3, 4]);
        buf.extend_from_slice(&[0, 0, 1, 0]); // claims 256 bytes, has 8
        buf.extend_from_slice(b"moov");
        let found: Vec<_> = boxes(&buf).map(|(t, b)| (t, b.len())).collect();
        assert_eq!(found, vec![(*b"free", 4)]);
    }

    #[test]
    fn sample_entries_of_the_fixtures() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
        for (name, fourcc, config) in [
            ("lerobot_av1.mp4", b"av01", b"av1C"),
            ("lerobot_h264.mp4", b"avc1", b"avcC"),
        ] {
            let file = File::open(dir.join(name)).expect("fixture");
            let len = file.metadata().expect("stat").len();
            let entry = video_sample_entry(&file, len).expect("sample entry");
            assert_eq!(&entry.fourcc, fourcc);
            assert_eq!(entry.dimensions(), Some((64, 64)));
            assert!(entry.child(config).is_some(), "{name}: no config box");
            assert_eq!(entry.pix_fmt(), "yuv420p");
        }
    }

    #[test]
    fn configuration_record_pixel_formats() {
        // av1C: marker/version, profile/level, then tier, high_bitdepth, twelve_bit,
        // monochrome, subsampling x, y, chroma position (the LeRobot fixture's: 0x0c).
        let av1 = |b: u8| av1c_pix_fmt(&[0x81, 0x00, b, 0x00]);
        assert_eq!(av1(0x0c).as_deref(), Some("yuv420p"));
        assert_eq!(av1(0x4c).as_deref(), Some("yuv420p10le"));
        assert_eq!(av1(0x6c).as_deref(), Some("yuv420p12le"));
        assert_eq!(av1(0x08).as_deref(), Some("yuv422p"));
        assert_eq!(av1(0x00).as_deref(), Some("yuv444p"));
        assert_eq!(av1(0x1c).as_deref(), Some("gray"));
        assert_eq!(av1c_pix_fmt(&[0x01, 0, 0x0c, 0]), None, "bad marker");
        // hvcC: chromaFormat in byte 16, bitDepthLumaMinus8 in byte 17.
        let mut hvcc = [0u8; 23];
        hvcc[16] = 0xfc | 1;
        hvcc[17] = 0xf8 | 2;
        assert_eq!(hvcc_pix_fmt(&hvcc).as_deref(), Some("yuv420p10le"));
        hvcc[16] = 0xfc | 3;
        hvcc[17] = 0xf8;
        assert_eq!(hvcc_pix_fmt(&hvcc).as_deref(), Some("yuv444p"));
        assert_eq!(hvcc_pix_fmt(&hvcc[..10]), None);
        // vpcC (full box): profile, level, bitDepth(4) chromaSubsampling(3) fullRange(1).
        assert_eq!(
            vpcc_pix_fmt(&[1, 0, 0, 0, 0, 10, 0x82]).as_deref(),
            Some("yuv420p")
        );
        assert_eq!(
            vpcc_pix_fmt(&[1, 0, 0, 0, 2, 10, 0xa4]).as_deref(),
            Some("yuv422p10le")
        );
        // avcC: version, profile, compatibility, level, length size, SPS count, SPS.
        let sps = [0x67, 0x42, 0xc0, 0x1e, 0xf4];
        let mut avcc = vec![1, 0x42, 0xc0, 0x1e, 0xff, 0xe1, 0, 5];
        avcc.extend_from_slice(&sps);
        assert_eq!(avcc_first_sps(&avcc), Some(&sps[..]));
        avcc[5] = 0xe0;
        assert_eq!(avcc_first_sps(&avcc), None);
    }

    #[test]
    fn codec_names() {
        assert_eq!(codec_name(Some(*b"av01")), "av1");
        assert_eq!(codec_name(Some(*b"hev1")), "hevc");
        assert_eq!(codec_name(Some(*b"zzzz")), "'zzzz'");
        assert_eq!(codec_name(None), "unknown");
    }
}
