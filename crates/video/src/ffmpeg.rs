//! Decoding through the system's FFmpeg libraries (cargo feature `ffmpeg`, `ffmpeg-next`):
//! libavcodec for every codec LeRobot writes (AV1, its default, H.264 and HEVC; VP9 and VP8
//! too), libswscale for the conversion to RGB24.
//!
//! - **Container**: still this crate's own MP4 parser, so the sample table, its validation
//!   against the file size (a truncated file is [`VideoError::Corrupt`] before any decoding),
//!   presentation times ('ctts' and 'elst'), frame counts and [`crate::read_mp4_range`]'s
//!   timestamp selection are exactly those of the built-in H.264 path. Each sample goes to
//!   libavcodec as one packet, with the sample entry's codec configuration record ('av1C',
//!   'avcC', 'hvcC') as extradata, as libavformat would pass it.
//! - **Decoders**: AV1 by `libdav1d` (else `libaom-av1`, else whatever libavcodec registers for
//!   AV1); the others by libavcodec's decoder for the codec. One thread each (libavcodec's
//!   default), so the caller decides about parallelism; AV1, H.264 and HEVC decoding is
//!   bit-exact by specification.
//! - **Colour**: libswscale (bicubic chroma upsampling at full resolution, accurate rounding,
//!   bit-exact C code so every CPU gives the same bytes), honouring the stream's matrix
//!   (BT.601, BT.709, BT.2020, …) and range tags; untagged streams get BT.601 limited range,
//!   like [`crate::yuv`] and like ffmpeg/PyAV/torchcodec. The frames are byte-identical to
//!   `ffmpeg -i x.mp4 -sws_flags bicubic+full_chroma_int+accurate_rnd+bitexact -pix_fmt rgb24`.
//!   Against OpenH264 + [`crate::yuv`] on the same H.264 file (identical YUV; only the chroma
//!   upsampling differs) the PSNR is 44–49 dB on the test videos, lower (about 36 dB) on
//!   saturated one-pixel colour edges such as ffmpeg's `testsrc2`.
//! - **Which decoder a read uses**: [`crate::read_mp4`] and [`crate::read_mp4_range`] keep
//!   OpenH264 for 8-bit 4:2:0 H.264 (so those frames do not depend on the feature) and use
//!   libavcodec for everything else; [`read_mp4`] and [`read_mp4_range`] here use libavcodec
//!   for every codec.
//!
//! The first decode lowers libav*'s log level from its default (info) to errors, unless the
//! application changed it before.
//!
//! Building needs `pkg-config`, the FFmpeg development files (Debian: `libavcodec-dev`,
//! `libavformat-dev`, `libavutil-dev`, `libswscale-dev`) and libclang (`libclang-dev`, for
//! bindgen). Supported FFmpeg versions are those of `ffmpeg-next` (3.4 to 8.0); developed
//! against Debian bookworm's 5.1.

use std::path::Path;

use ff::codec::Id;
use ff::format::Pixel;
use ff::software::scaling;
use ff::{color, ffi};
use ffmpeg_next as ff;

use crate::reader::{self, Backend, SampleEntry};
use crate::{VideoError, VideoInfo};

/// [`crate::read_mp4`] with libavcodec for every codec, H.264 included (it never uses
/// OpenH264).
///
/// # Errors
///
/// Those of [`crate::read_mp4`]; [`VideoError::UnsupportedCodec`] for a sample entry that is
/// not one of 'av01', 'avc1', 'avc3', 'hvc1', 'hev1', 'vp09', 'vp08'; [`VideoError::Ffmpeg`]
/// if libavcodec has no decoder for it, rejects the stream or yields pictures that do not
/// match the container.
pub fn read_mp4(path: &Path) -> Result<(VideoInfo, Vec<Vec<u8>>), VideoError> {
    reader::read(path, None, Backend::Libav)
}

/// [`crate::read_mp4_range`] with libavcodec for every codec, H.264 included.
///
/// # Errors
///
/// Those of [`read_mp4`]; [`VideoError::InvalidArgument`] if a bound is not finite.
pub fn read_mp4_range(
    path: &Path,
    from_s: f32,
    to_s: f32,
) -> Result<(VideoInfo, Vec<Vec<u8>>), VideoError> {
    reader::read(path, Some((from_s, to_s)), Backend::Libav)
}

/// The versions of the FFmpeg libraries this build runs with, e.g.
/// `"libavcodec 59.37.100, libswscale 6.7.100"`.
#[must_use]
pub fn library_versions() -> String {
    let v = |n: u32| format!("{}.{}.{}", n >> 16, (n >> 8) & 0xff, n & 0xff);
    format!(
        "libavcodec {}, libswscale {}",
        v(ff::codec::version()),
        v(ff::software::scaling::version())
    )
}

/// How libavcodec decodes a track: the codec and its configuration record.
#[derive(Debug, Clone)]
pub(crate) struct Stream {
    id: Id,
    /// ffmpeg's short name of the codec ("av1", "h264", …).
    name: &'static str,
    /// Decoder names to try before libavcodec's default for `id`.
    preferred: &'static [&'static str],
    /// The configuration record (body of 'av1C', 'avcC' or 'hvcC'), passed as extradata.
    extradata: Option<Vec<u8>>,
}

impl Stream {
    /// The stream for a sample entry, or `None` for a sample entry libavcodec is not given.
    pub(crate) fn for_entry(entry: &SampleEntry) -> Option<Self> {
        let (id, name, config, preferred): (_, _, Option<&[u8; 4]>, &'static [&'static str]) =
            match &entry.fourcc {
                b"av01" => (Id::AV1, "av1", Some(b"av1C"), &["libdav1d", "libaom-av1"]),
                b"avc1" | b"avc3" => (Id::H264, "h264", Some(b"avcC"), &[]),
                b"hvc1" | b"hev1" => (Id::HEVC, "hevc", Some(b"hvcC"), &[]),
                b"vp09" => (Id::VP9, "vp9", None, &[]),
                b"vp08" => (Id::VP8, "vp8", None, &[]),
                _ => return None,
            };
        Some(Self {
            id,
            name,
            preferred,
            extradata: config.and_then(|t| entry.child(t)).map(<[u8]>::to_vec),
        })
    }

    /// ffmpeg's short name of the codec.
    pub(crate) fn name(&self) -> &'static str {
        self.name
    }

    /// The decoder to use: the first preferred one this libavcodec has, else its default.
    fn decoder(&self) -> Option<ff::Codec> {
        self.preferred
            .iter()
            .find_map(|&n| ff::decoder::find_by_name(n))
            .filter(|c| c.is_decoder() && c.id() == self.id)
            .or_else(|| ff::decoder::find(self.id))
    }
}

/// Decodes `pts.len()` consecutive samples of a track, from sample number `first` on (decode
/// order; `read(k, buf)` fills `buf` with the k-th one, whose presentation time is `pts[k]`),
/// and returns, in presentation order, the RGB24 frames (`size.0 * size.1 * 3` bytes each)
/// whose presentation time satisfies `keep`.
pub(crate) fn decode(
    path: &Path,
    stream: &Stream,
    size: (u32, u32),
    first: usize,
    pts: &[i64],
    mut read: impl FnMut(usize, &mut Vec<u8>) -> Result<(), VideoError>,
    keep: &dyn Fn(i64) -> bool,
) -> Result<Vec<Vec<u8>>, VideoError> {
    let err = |reason: String| VideoError::Ffmpeg {
        path: path.to_path_buf(),
        codec: stream.name.into(),
        reason,
    };
    init().map_err(|e| err(format!("cannot initialise FFmpeg: {e}")))?;
    let codec = stream
        .decoder()
        .ok_or_else(|| err("this libavcodec has no decoder for it".into()))?;
    let mut context = ff::codec::Context::new_with_codec(codec);
    if let Some(extradata) = &stream.extradata {
        set_extradata(&mut context, extradata).map_err(&err)?;
    }
    let mut decoder = context
        .decoder()
        .open_as(codec)
        .and_then(ff::decoder::Opened::video)
        .map_err(|e| err(format!("cannot open decoder {}: {e}", codec.name())))?;

    let mut sink = Sink {
        size,
        order: {
            let mut order = pts.to_vec();
            order.sort_unstable();
            order
        },
        keep,
        emitted: 0,
        frames: Vec::new(),
        scaler: None,
        decoded: ff::frame::Video::empty(),
    };
    let mut buf = Vec::new();
    for (k, &t) in pts.iter().enumerate() {
        read(k, &mut buf)?;
        let mut packet = ff::Packet::copy(&buf);
        packet.set_pts(Some(t));
        packet.set_dts(None);
        let mut sent = decoder.send_packet(&packet);
        if sent
            == Err(ff::Error::Other {
                errno: ff::error::EAGAIN,
            })
        {
            // The decoder wants its output read before it takes more input.
            sink.drain(&mut decoder).map_err(&err)?;
            sent = decoder.send_packet(&packet);
        }
        sent.map_err(|e| err(format!("sample {}: {e}", first + k)))?;
        sink.drain(&mut decoder).map_err(&err)?;
    }
    decoder
        .send_eof()
        .map_err(|e| err(format!("end of stream: {e}")))?;
    sink.drain(&mut decoder).map_err(&err)?;
    if sink.emitted != pts.len() {
        return Err(err(format!(
            "{} samples decoded to {} pictures",
            pts.len(),
            sink.emitted
        )));
    }
    // Decoders emit in presentation order already; sorting by time makes sure of it.
    sink.frames.sort_by_key(|(t, _)| *t);
    Ok(sink.frames.into_iter().map(|(_, rgb)| rgb).collect())
}

/// Initialises FFmpeg once and, if the application has not changed libav*'s log level from
/// its default (info), lowers it to errors: decoders would otherwise print a banner
/// ("libdav1d 1.0.0") on stderr each time one is opened. Failures are reported as errors.
fn init() -> Result<(), ff::Error> {
    static INIT: std::sync::OnceLock<Result<(), ff::Error>> = std::sync::OnceLock::new();
    *INIT.get_or_init(|| {
        ff::init()?;
        if ff::log::get_level() == Ok(ff::log::Level::Info) {
            ff::log::set_level(ff::log::Level::Error);
        }
        Ok(())
    })
}

/// Gives `context` a copy of `data` as extradata (libavcodec frees it with the context).
fn set_extradata(context: &mut ff::codec::Context, data: &[u8]) -> Result<(), String> {
    let size = i32::try_from(data.len()).map_err(|_| "codec configuration too large")?;
    let padding = ffi::AV_INPUT_BUFFER_PADDING_SIZE as usize;
    // SAFETY: the context is a valid, not yet opened AVCodecContext owned by `context`; the
    // buffer comes from av_mallocz with the zeroed padding libavcodec requires, `data.len()`
    // bytes are copied into it, and from here on it belongs to the context, which frees it in
    // avcodec_free_context. Any previous extradata is freed first.
    unsafe {
        let ctx = context.as_mut_ptr();
        if ctx.is_null() {
            return Err("cannot allocate a codec context".into());
        }
        let buf = ffi::av_mallocz(data.len() + padding).cast::<u8>();
        if buf.is_null() {
            return Err("cannot allocate extradata".into());
        }
        std::ptr::copy_nonoverlapping(data.as_ptr(), buf, data.len());
        ffi::av_freep(std::ptr::addr_of_mut!((*ctx).extradata).cast());
        (*ctx).extradata = buf;
        (*ctx).extradata_size = size;
    }
    Ok(())
}

/// Receives decoded pictures and keeps the wanted ones as RGB24.
struct Sink<'a> {
    size: (u32, u32),
    /// The presentation times of the samples fed, sorted: the k-th picture's time if the
    /// decoder does not pass it on.
    order: Vec<i64>,
    keep: &'a dyn Fn(i64) -> bool,
    emitted: usize,
    frames: Vec<(i64, Vec<u8>)>,
    /// The conversion context and the source it was made for (format, colour space, range).
    scaler: Option<(ScalerKey, scaling::Context)>,
    decoded: ff::frame::Video,
}

/// What a swscale context is set up for.
type ScalerKey = (Pixel, color::Space, color::Range);

impl Sink<'_> {
    /// Takes every picture the decoder has ready.
    fn drain(&mut self, decoder: &mut ff::decoder::Video) -> Result<(), String> {
        loop {
            match decoder.receive_frame(&mut self.decoded) {
                Ok(()) => self.picture()?,
                Err(ff::Error::Other { errno }) if errno == ff::error::EAGAIN => return Ok(()),
                Err(ff::Error::Eof) => return Ok(()),
                Err(e) => return Err(format!("picture {}: {e}", self.emitted)),
            }
        }
    }

    /// Handles the picture in `self.decoded`.
    fn picture(&mut self) -> Result<(), String> {
        let k = self.emitted;
        self.emitted += 1;
        let Some(&nth) = self.order.get(k) else {
            return Err(format!(
                "decoder produced more pictures than the {} samples fed",
                self.order.len()
            ));
        };
        let pts = self.decoded.pts().unwrap_or(nth);
        if !(self.keep)(pts) {
            return Ok(());
        }
        let (w, h) = self.size;
        let frame = &self.decoded;
        if (frame.width(), frame.height()) != (w, h) {
            return Err(format!(
                "picture is {}x{}, container says {w}x{h}",
                frame.width(),
                frame.height()
            ));
        }
        let key = (frame.format(), frame.color_space(), frame.color_range());
        let scaler = match &mut self.scaler {
            Some((k, scaler)) if *k == key => scaler,
            slot => &mut slot.insert((key, scaler(key, w, h)?)).1,
        };
        let mut rgb_frame = ff::frame::Video::empty();
        scaler
            .run(frame, &mut rgb_frame)
            .map_err(|e| format!("conversion to RGB24: {e}"))?;
        let row = w as usize * 3;
        let stride = rgb_frame.stride(0);
        let data = rgb_frame.data(0);
        let mut rgb = Vec::with_capacity(row * h as usize);
        for y in 0..h as usize {
            let line = data
                .get(y * stride..y * stride + row)
                .ok_or("libswscale returned an undersized picture")?;
            rgb.extend_from_slice(line);
        }
        self.frames.push((pts, rgb));
        Ok(())
    }
}

/// A libswscale context from `key`'s pixel format to RGB24 at the same size, using the colour
/// matrix and range `key` declares (libswscale's defaults where they are unspecified: BT.601,
/// limited range for YUV).
fn scaler(key: ScalerKey, w: u32, h: u32) -> Result<scaling::Context, String> {
    let (format, space, range) = key;
    // Full-resolution chroma interpolation with accurate rounding; of libswscale's filters,
    // bicubic comes closest to crate::yuv's upsampling (H.264 decoded by both paths: PSNR
    // 44-49 dB, against 39-48 dB with bilinear). BITEXACT: the same bytes on every CPU.
    let flags = scaling::Flags::BICUBIC
        | scaling::Flags::FULL_CHR_H_INT
        | scaling::Flags::ACCURATE_RND
        | scaling::Flags::BITEXACT;
    let mut context = scaling::Context::get(format, w, h, Pixel::RGB24, w, h, flags)
        .map_err(|e| format!("libswscale cannot convert {format:?} to RGB24: {e}"))?;
    let matrix = match space {
        color::Space::BT709 => Some(ffi::SWS_CS_ITU709),
        color::Space::FCC => Some(ffi::SWS_CS_FCC),
        color::Space::BT470BG | color::Space::SMPTE170M => Some(ffi::SWS_CS_ITU601),
        color::Space::SMPTE240M => Some(ffi::SWS_CS_SMPTE240M),
        color::Space::BT2020NCL | color::Space::BT2020CL => Some(ffi::SWS_CS_BT2020),
        _ => None,
    };
    let full_range = match range {
        color::Range::JPEG => Some(1),
        color::Range::MPEG => Some(0),
        _ => None,
    };
    if matrix.is_none() && full_range.is_none() {
        return Ok(context);
    }
    // SAFETY: `context` owns a valid, initialised SwsContext; the get/set pair reads and
    // writes its colour settings through pointers to locals (the tables returned by
    // sws_getColorspaceDetails and sws_getCoefficients are static or owned by the context and
    // outlive the call).
    unsafe {
        let sws = context.as_mut_ptr();
        let (mut inv_table, mut table) = (std::ptr::null_mut(), std::ptr::null_mut());
        let (mut src_range, mut dst_range) = (0, 0);
        let (mut brightness, mut contrast, mut saturation) = (0, 0, 0);
        let got = ffi::sws_getColorspaceDetails(
            sws,
            &mut inv_table,
            &mut src_range,
            &mut table,
            &mut dst_range,
            &mut brightness,
            &mut contrast,
            &mut saturation,
        );
        if got < 0 {
            // Not a YUV source (RGB, palette): nothing to set.
            return Ok(context);
        }
        let inv_table = matrix.map_or(inv_table.cast_const(), |m| ffi::sws_getCoefficients(m));
        let src_range = full_range.unwrap_or(src_range);
        ffi::sws_setColorspaceDetails(
            sws, inv_table, src_range, table, dst_range, brightness, contrast, saturation,
        );
    }
    Ok(context)
}
