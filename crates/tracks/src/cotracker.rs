//! Import of CoTracker3 output saved from Python, as [`Tracks`].
//!
//! CoTracker's predictors return `pred_tracks` `[B, T, N, 2]` (float, pixel `x, y`) and
//! `pred_visibility` `[B, T, N]` (bool). Saved with
//!
//! ```python
//! np.savez("tracks.npz", pred_tracks=pred_tracks.cpu().numpy(),
//!          pred_visibility=pred_visibility.cpu().numpy())
//! # or np.savez_compressed(...), or np.save(...) of each array
//! ```
//!
//! they load with [`load_cotracker_npz`] / [`load_cotracker_npy`]. Only one video can be
//! imported (`B = 1`; a 3-D `[T, N, 2]` / 2-D `[T, N]` pair without the batch axis is
//! accepted too).
//!
//! **Coordinates**: CoTracker scales coordinates with `align_corners=True` conventions
//! (`(W - 1) / (w - 1)`), i.e. pixel centres at integers; [`Tracks`] puts them at `+0.5`, so
//! the importer adds [`CoTrackerImport::centre_offset`] (0.5) to both coordinates.
//! **Visibility**: bool, or numbers (`float32`/`float64`/`uint8`) that count as visible when
//! greater than [`CoTrackerImport::visibility_threshold`] (0.5; CoTracker's predictors
//! threshold their probabilities themselves and return bool).
//!
//! The `.npy` reader handles format versions 1–3, little- and big-endian `f4`/`f8`, `b1`,
//! `u1`, C and Fortran order; the `.npz` reader handles stored (`np.savez`) and deflated
//! (`np.savez_compressed`) members, zip64 records as numpy writes them, and checks CRCs.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::{TrackError, Tracks};

/// How CoTracker arrays become [`Tracks`].
#[derive(Debug, Clone, PartialEq)]
pub struct CoTrackerImport {
    /// Numeric visibilities count as visible when strictly greater than this (default 0.5).
    pub visibility_threshold: f32,
    /// Added to both coordinates: CoTracker has pixel centres at integers, [`Tracks`] at
    /// `+0.5` (default 0.5).
    pub centre_offset: f32,
}

impl Default for CoTrackerImport {
    fn default() -> Self {
        CoTrackerImport {
            visibility_threshold: 0.5,
            centre_offset: 0.5,
        }
    }
}

/// [`CoTrackerImport::load_npz`] with the default settings.
pub fn load_cotracker_npz(path: impl AsRef<Path>) -> Result<Tracks, TrackError> {
    CoTrackerImport::default().load_npz(path)
}

/// [`CoTrackerImport::load_npy`] with the default settings.
pub fn load_cotracker_npy(
    tracks: impl AsRef<Path>,
    visibility: impl AsRef<Path>,
) -> Result<Tracks, TrackError> {
    CoTrackerImport::default().load_npy(tracks, visibility)
}

fn read_file(path: &Path) -> Result<Vec<u8>, TrackError> {
    std::fs::read(path).map_err(|source| TrackError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn format_err(path: &Path, message: impl Into<String>) -> TrackError {
    TrackError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl CoTrackerImport {
    /// Reads `pred_tracks` and `pred_visibility` from an `.npz` archive.
    pub fn load_npz(&self, path: impl AsRef<Path>) -> Result<Tracks, TrackError> {
        let path = path.as_ref();
        let bytes = read_file(path)?;
        let members = read_zip(&bytes).map_err(|m| format_err(path, m))?;
        let get = |name: &str| -> Result<NpyArray, TrackError> {
            let file = format!("{name}.npy");
            let (_, data) = members.iter().find(|(n, _)| *n == file).ok_or_else(|| {
                let names: Vec<&str> = members.iter().map(|(n, _)| n.as_str()).collect();
                format_err(
                    path,
                    format!("no array `{name}` in the archive (it holds {names:?})"),
                )
            })?;
            read_npy(data).map_err(|m| format_err(path, format!("{file}: {m}")))
        };
        let (t, v) = (get("pred_tracks")?, get("pred_visibility")?);
        self.convert(&t, &v).map_err(|m| format_err(path, m))
    }

    /// Reads `pred_tracks` and `pred_visibility` from two `.npy` files.
    pub fn load_npy(
        &self,
        tracks: impl AsRef<Path>,
        visibility: impl AsRef<Path>,
    ) -> Result<Tracks, TrackError> {
        let (tp, vp) = (tracks.as_ref(), visibility.as_ref());
        let t = read_npy(&read_file(tp)?).map_err(|m| format_err(tp, m))?;
        let v = read_npy(&read_file(vp)?).map_err(|m| format_err(vp, m))?;
        self.convert(&t, &v).map_err(|m| {
            let both = PathBuf::from(format!("{} + {}", tp.display(), vp.display()));
            format_err(&both, m)
        })
    }

    /// Converts in-memory arrays: `tracks` of shape `[1, T, N, 2]` or `[T, N, 2]`,
    /// `visibility` of shape `[1, T, N]` or `[T, N]`, both C order.
    pub fn from_arrays(
        &self,
        tracks_shape: &[usize],
        tracks: &[f32],
        visibility_shape: &[usize],
        visibility: &[bool],
    ) -> Result<Tracks, TrackError> {
        let t = NpyArray {
            shape: tracks_shape.to_vec(),
            data: NpyData::F32(tracks.to_vec()),
        };
        let v = NpyArray {
            shape: visibility_shape.to_vec(),
            data: NpyData::Bool(visibility.to_vec()),
        };
        self.convert(&t, &v).map_err(TrackError::Shape)
    }

    fn convert(&self, t: &NpyArray, v: &NpyArray) -> Result<Tracks, String> {
        let ts = &t.shape;
        let (frames, points) = match ts.as_slice() {
            [1, f, n, 2] | [f, n, 2] => (*f, *n),
            [b, _, _, 2] => {
                return Err(format!(
                    "pred_tracks has batch size {b} (shape {ts:?}): only one video (B = 1) can be imported"
                ))
            }
            _ => {
                return Err(format!(
                    "pred_tracks has shape {ts:?}, expected [1, T, N, 2] (or [T, N, 2])"
                ))
            }
        };
        let vs = &v.shape;
        match vs.as_slice() {
            [1, f, n] | [f, n] if (*f, *n) == (frames, points) => {}
            [b, _, _] if *b != 1 => {
                return Err(format!(
                    "pred_visibility has batch size {b} (shape {vs:?}): only one video (B = 1) can be imported"
                ))
            }
            _ => {
                return Err(format!(
                    "pred_visibility has shape {vs:?}, expected [1, {frames}, {points}] to match pred_tracks {ts:?}"
                ))
            }
        }
        let off = self.centre_offset;
        let coords: Vec<f32> = match &t.data {
            NpyData::F32(d) => d.iter().map(|&x| x + off).collect(),
            NpyData::F64(d) => d.iter().map(|&x| (x + off as f64) as f32).collect(),
            other => {
                return Err(format!(
                    "pred_tracks has dtype {}, expected float32 or float64",
                    other.name()
                ))
            }
        };
        let xy: Vec<[f32; 2]> = coords.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        let thr = self.visibility_threshold;
        let visible: Vec<bool> = match &v.data {
            NpyData::Bool(d) => d.clone(),
            NpyData::U8(d) => d.iter().map(|&x| x as f32 > thr).collect(),
            NpyData::F32(d) => d.iter().map(|&x| x > thr).collect(),
            NpyData::F64(d) => d.iter().map(|&x| x > thr as f64).collect(),
        };
        Tracks::new(frames, points, xy, visible).map_err(|e| e.to_string())
    }
}

/// A decoded `.npy` array (C order).
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// Shape, outermost axis first.
    pub shape: Vec<usize>,
    /// Elements in C (row-major) order.
    pub data: NpyData,
}

/// The element types the reader understands.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `f4`.
    F32(Vec<f32>),
    /// `f8`.
    F64(Vec<f64>),
    /// `b1`.
    Bool(Vec<bool>),
    /// `u1`.
    U8(Vec<u8>),
}

impl NpyData {
    fn name(&self) -> &'static str {
        match self {
            NpyData::F32(_) => "float32",
            NpyData::F64(_) => "float64",
            NpyData::Bool(_) => "bool",
            NpyData::U8(_) => "uint8",
        }
    }
}

/// The value of `key` in a numpy header dict (`{'descr': '<f4', 'fortran_order': False,
/// 'shape': (1, 2), }`), as its source text.
fn header_value<'a>(header: &'a str, key: &str) -> Result<&'a str, String> {
    let pat = format!("'{key}':");
    let start = header
        .find(&pat)
        .ok_or_else(|| format!("header {header:?} has no '{key}'"))?
        + pat.len();
    let rest = header[start..].trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')').map(|i| i + 1)
    } else if let Some(q) = rest.strip_prefix('\'') {
        q.find('\'').map(|i| i + 2)
    } else {
        rest.find([',', '}'])
    }
    .ok_or_else(|| format!("header {header:?}: cannot read '{key}'"))?;
    Ok(rest[..end].trim())
}

/// Decodes a `.npy` file's bytes.
pub fn read_npy(bytes: &[u8]) -> Result<NpyArray, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (no \\x93NUMPY magic)".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (hlen, hstart) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => {
            return Err(format!(
                ".npy format version {major}.{minor} is not supported"
            ))
        }
    };
    let header = bytes
        .get(hstart..hstart + hlen)
        .ok_or("truncated .npy header")?;
    let header = std::str::from_utf8(header).map_err(|_| "the .npy header is not text")?;
    let descr = header_value(header, "descr")?.trim_matches('\'');
    let fortran = match header_value(header, "fortran_order")? {
        "True" => true,
        "False" => false,
        v => return Err(format!("fortran_order = {v}?")),
    };
    let shape_src = header_value(header, "shape")?;
    let shape: Vec<usize> = shape_src
        .trim_start_matches('(')
        .trim_end_matches(')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape {shape_src}"))
        })
        .collect::<Result<_, _>>()?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let body = &bytes[hstart + hlen..];
    let (big, kind) = match descr.as_bytes() {
        [e @ (b'<' | b'>' | b'|' | b'='), rest @ ..] => (*e == b'>', rest),
        _ => return Err(format!("unsupported dtype {descr:?}")),
    };
    let need = |size: usize| -> Result<&[u8], String> {
        body.get(..count * size).ok_or_else(|| {
            format!(
                "data too short: shape {shape:?} of {descr} needs {} bytes, the file has {}",
                count * size,
                body.len()
            )
        })
    };
    let mut data = match kind {
        b"f4" => NpyData::F32(
            need(4)?
                .chunks_exact(4)
                .map(|c| {
                    let b = [c[0], c[1], c[2], c[3]];
                    if big {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        b"f8" => NpyData::F64(
            need(8)?
                .chunks_exact(8)
                .map(|c| {
                    let b: [u8; 8] = c.try_into().unwrap();
                    if big {
                        f64::from_be_bytes(b)
                    } else {
                        f64::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        b"b1" => NpyData::Bool(need(1)?.iter().map(|&b| b != 0).collect()),
        b"u1" => NpyData::U8(need(1)?.to_vec()),
        _ => {
            return Err(format!(
                "unsupported dtype {descr:?} (float32, float64, bool and uint8 are)"
            ))
        }
    };
    if fortran && shape.len() > 1 {
        data = match data {
            NpyData::F32(d) => NpyData::F32(fortran_to_c(&d, &shape)),
            NpyData::F64(d) => NpyData::F64(fortran_to_c(&d, &shape)),
            NpyData::Bool(d) => NpyData::Bool(fortran_to_c(&d, &shape)),
            NpyData::U8(d) => NpyData::U8(fortran_to_c(&d, &shape)),
        };
    }
    Ok(NpyArray { shape, data })
}

/// Reorders column-major (Fortran) elements into row-major (C) order.
fn fortran_to_c<T: Copy>(d: &[T], shape: &[usize]) -> Vec<T> {
    let mut out = Vec::with_capacity(d.len());
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..d.len() {
        // Fortran offset of the current C-order multi-index.
        let (mut off, mut stride) = (0, 1);
        for (i, &n) in idx.iter().zip(shape) {
            off += i * stride;
            stride *= n;
        }
        out.push(d[off]);
        for k in (0..shape.len()).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                break;
            }
            idx[k] = 0;
        }
    }
    out
}

fn u16_at(b: &[u8], o: usize) -> Result<u16, String> {
    b.get(o..o + 2)
        .map(|s| u16::from_le_bytes([s[0], s[1]]))
        .ok_or_else(|| "truncated zip record".to_string())
}

fn u32_at(b: &[u8], o: usize) -> Result<u32, String> {
    b.get(o..o + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        .ok_or_else(|| "truncated zip record".to_string())
}

fn u64_at(b: &[u8], o: usize) -> Result<u64, String> {
    b.get(o..o + 8)
        .map(|s| u64::from_le_bytes(s.try_into().unwrap()))
        .ok_or_else(|| "truncated zip record".to_string())
}

/// The members of a zip archive (as `np.savez` / `np.savez_compressed` write them): name and
/// uncompressed bytes, CRC-checked.
pub fn read_zip(b: &[u8]) -> Result<Vec<(String, Vec<u8>)>, String> {
    // End of central directory: the last PK\5\6 within the final 64 KiB + 22 bytes.
    let lo = b.len().saturating_sub(22 + 65535);
    let eocd = (lo..=b.len().saturating_sub(22))
        .rev()
        .find(|&i| b[i..i + 4] == [0x50, 0x4b, 0x05, 0x06])
        .ok_or("not a zip archive (no end-of-central-directory record)")?;
    let mut entries = u16_at(b, eocd + 10)? as u64;
    let mut cd = u32_at(b, eocd + 16)? as u64;
    if entries == 0xFFFF || cd == 0xFFFF_FFFF {
        // zip64: locator just before the EOCD points at the zip64 EOCD record.
        let loc = eocd.checked_sub(20).ok_or("truncated zip64 locator")?;
        if u32_at(b, loc)? != 0x0706_4b50 {
            return Err("missing zip64 end-of-central-directory locator".into());
        }
        let rec = u64_at(b, loc + 8)? as usize;
        if u32_at(b, rec)? != 0x0606_4b50 {
            return Err("bad zip64 end-of-central-directory record".into());
        }
        entries = u64_at(b, rec + 32)?;
        cd = u64_at(b, rec + 48)?;
    }
    let mut out = Vec::new();
    let mut p = cd as usize;
    for _ in 0..entries {
        if u32_at(b, p)? != 0x0201_4b50 {
            return Err(format!("bad central directory entry at byte {p}"));
        }
        let flags = u16_at(b, p + 8)?;
        let method = u16_at(b, p + 10)?;
        let crc = u32_at(b, p + 16)?;
        let mut csize = u32_at(b, p + 20)? as u64;
        let mut usize_ = u32_at(b, p + 24)? as u64;
        let (nlen, xlen, clen) = (
            u16_at(b, p + 28)? as usize,
            u16_at(b, p + 30)? as usize,
            u16_at(b, p + 32)? as usize,
        );
        let mut local = u32_at(b, p + 42)? as u64;
        let name = b
            .get(p + 46..p + 46 + nlen)
            .ok_or("truncated zip entry name")?;
        let name = String::from_utf8_lossy(name).into_owned();
        // zip64 extra field: the 0xFFFFFFFF fields, in order, as u64.
        let extra = b
            .get(p + 46 + nlen..p + 46 + nlen + xlen)
            .ok_or("truncated zip extra field")?;
        let mut e = 0;
        while e + 4 <= extra.len() {
            let (id, len) = (u16_at(extra, e)?, u16_at(extra, e + 2)? as usize);
            if id == 0x0001 {
                let mut q = e + 4;
                for field in [&mut usize_, &mut csize, &mut local] {
                    if *field == 0xFFFF_FFFF {
                        *field = u64_at(extra, q)?;
                        q += 8;
                    }
                }
            }
            e += 4 + len;
        }
        p += 46 + nlen + xlen + clen;
        if flags & 1 != 0 {
            return Err(format!("{name}: encrypted zip members are not supported"));
        }
        let l = local as usize;
        if u32_at(b, l)? != 0x0403_4b50 {
            return Err(format!("{name}: bad local header at byte {l}"));
        }
        let start = l + 30 + u16_at(b, l + 26)? as usize + u16_at(b, l + 28)? as usize;
        let raw = b
            .get(start..start + csize as usize)
            .ok_or_else(|| format!("{name}: member data truncated"))?;
        let data = match method {
            0 => raw.to_vec(),
            8 => {
                let mut d = Vec::with_capacity(usize_ as usize);
                flate2::read::DeflateDecoder::new(raw)
                    .read_to_end(&mut d)
                    .map_err(|e| format!("{name}: bad deflate data: {e}"))?;
                d
            }
            m => {
                return Err(format!(
                    "{name}: zip compression method {m} is not supported (stored and deflate are)"
                ))
            }
        };
        if data.len() as u64 != usize_ {
            return Err(format!(
                "{name}: {} bytes after decompression, the directory says {usize_}",
                data.len()
            ));
        }
        let mut c = flate2::Crc::new();
        c.update(&data);
        if c.sum() != crc {
            return Err(format!("{name}: CRC mismatch (corrupt archive)"));
        }
        out.push((name, data));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `.npy` file (format 1.0) from a dtype, shape and raw little-endian data.
    fn npy(descr: &str, fortran: bool, shape: &[usize], data: &[u8]) -> Vec<u8> {
        let shape_s = match shape {
            [n] => format!("({n},)"),
            s => format!(
                "({})",
                s.iter()
                    .map(|d| d.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let f = if fortran { "True" } else { "False" };
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': {f}, 'shape': {shape_s}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(data);
        out
    }

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// A stored (uncompressed) zip of `members`.
    fn zip_stored(members: &[(&str, &[u8])]) -> Vec<u8> {
        let (mut out, mut cd) = (Vec::new(), Vec::new());
        for (name, data) in members {
            let mut c = flate2::Crc::new();
            c.update(data);
            let off = out.len() as u32;
            let common = |v: &mut Vec<u8>| {
                v.extend_from_slice(&[20, 0, 0, 0, 0, 0, 0, 0, 0, 0]); // version, flags, method, time, date
                v.extend_from_slice(&c.sum().to_le_bytes());
                v.extend_from_slice(&(data.len() as u32).to_le_bytes());
                v.extend_from_slice(&(data.len() as u32).to_le_bytes());
                v.extend_from_slice(&(name.len() as u16).to_le_bytes());
                v.extend_from_slice(&0u16.to_le_bytes());
            };
            out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
            common(&mut out);
            out.extend_from_slice(name.as_bytes());
            out.extend_from_slice(data);
            cd.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
            cd.extend_from_slice(&[20, 0]);
            common(&mut cd);
            cd.extend_from_slice(&[0; 8]); // comment len, disk, internal, external attrs (part)
            cd.extend_from_slice(&[0; 2]);
            cd.extend_from_slice(&off.to_le_bytes());
            cd.extend_from_slice(name.as_bytes());
        }
        let cd_off = out.len() as u32;
        out.extend_from_slice(&cd);
        out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        out.extend_from_slice(&[0; 4]);
        let n = (members.len() as u16).to_le_bytes();
        out.extend_from_slice(&n);
        out.extend_from_slice(&n);
        out.extend_from_slice(&(cd.len() as u32).to_le_bytes());
        out.extend_from_slice(&cd_off.to_le_bytes());
        out.extend_from_slice(&[0; 2]);
        out
    }

    #[test]
    fn npy_reader_handles_dtypes_orders_and_errors() {
        let a = read_npy(&npy("<f4", false, &[2, 2], &f32s(&[1.0, 2.0, 3.0, 4.0]))).unwrap();
        assert_eq!(a.shape, vec![2, 2]);
        assert_eq!(a.data, NpyData::F32(vec![1.0, 2.0, 3.0, 4.0]));
        // Fortran order: stored column by column.
        let a = read_npy(&npy(
            "<f4",
            true,
            &[2, 3],
            &f32s(&[1.0, 4.0, 2.0, 5.0, 3.0, 6.0]),
        ))
        .unwrap();
        assert_eq!(a.data, NpyData::F32(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        let be: Vec<u8> = [1.5f64, -2.0]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        assert_eq!(
            read_npy(&npy(">f8", false, &[2], &be)).unwrap().data,
            NpyData::F64(vec![1.5, -2.0])
        );
        assert_eq!(
            read_npy(&npy("|b1", false, &[3], &[1, 0, 1])).unwrap().data,
            NpyData::Bool(vec![true, false, true])
        );
        let e = read_npy(&npy("<i8", false, &[1], &[0; 8])).unwrap_err();
        assert!(e.contains("unsupported dtype \"<i8\""), "{e}");
        let e = read_npy(&npy("<f4", false, &[3], &f32s(&[1.0]))).unwrap_err();
        assert!(e.contains("needs 12 bytes, the file has 4"), "{e}");
        assert!(read_npy(b"PK\x03\x04 not npy")
            .unwrap_err()
            .contains("magic"));
    }

    #[test]
    fn hand_built_npz_round_trip_and_errors() {
        let tracks = f32s(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]); // [1, 2, 2, 2]
        let t = npy("<f4", false, &[1, 2, 2, 2], &tracks);
        let v = npy("|b1", false, &[1, 2, 2], &[1, 1, 0, 1]);
        let z = zip_stored(&[("pred_tracks.npy", &t), ("pred_visibility.npy", &v)]);
        let dir = std::env::temp_dir().join(format!("reset-tracks-npz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("hand.npz");
        std::fs::write(&path, &z).unwrap();
        let tr = load_cotracker_npz(&path).unwrap();
        assert_eq!((tr.frames(), tr.points()), (2, 2));
        assert_eq!(tr.at(0, 1), ([2.5, 3.5], true));
        assert_eq!(tr.at(1, 0), ([4.5, 5.5], false));
        // A corrupted byte is caught by the CRC.
        let mut bad = z.clone();
        let i = bad
            .windows(4)
            .position(|w| w == 1f32.to_le_bytes())
            .unwrap();
        bad[i + 3] ^= 1;
        std::fs::write(&path, &bad).unwrap();
        let e = load_cotracker_npz(&path).unwrap_err().to_string();
        assert!(e.contains("hand.npz") && e.contains("CRC mismatch"), "{e}");
        // A missing array is named, with what the archive holds.
        std::fs::write(&path, zip_stored(&[("pred_tracks.npy", &t)])).unwrap();
        let e = load_cotracker_npz(&path).unwrap_err().to_string();
        assert!(
            e.contains("no array `pred_visibility`") && e.contains("pred_tracks.npy"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn from_arrays_checks_shapes() {
        let imp = CoTrackerImport::default();
        let t = imp
            .from_arrays(&[2, 1, 2], &[0.0, 0.0, 1.0, 1.0], &[2, 1], &[true, false])
            .unwrap();
        assert_eq!(t.at(1, 0), ([1.5, 1.5], false));
        let e = imp
            .from_arrays(&[2, 1, 1, 2], &[0.0; 4], &[2, 1, 1], &[true; 2])
            .unwrap_err();
        assert!(e.to_string().contains("batch size 2"), "{e}");
        let e = imp
            .from_arrays(&[1, 2, 1, 2], &[0.0; 4], &[1, 3, 1], &[true; 3])
            .unwrap_err();
        assert!(
            e.to_string()
                .contains("pred_visibility has shape [1, 3, 1], expected [1, 2, 1]"),
            "{e}"
        );
        let e = imp
            .from_arrays(&[1, 2, 3], &[0.0; 6], &[1, 2], &[true; 2])
            .unwrap_err();
        assert!(e.to_string().contains("expected [1, T, N, 2]"), "{e}");
    }
}
