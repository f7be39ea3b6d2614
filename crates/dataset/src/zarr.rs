//! Reading Diffusion Policy replay buffers (zarr v2 stores with `data/<key>` arrays and
//! `meta/episode_ends`, Chi et al.'s `ReplayBuffer`) as expert demos. Chunks may be raw or
//! Blosc-compressed with LZ4 (Diffusion Policy's default), with or without byte shuffle;
//! other codecs are reported by name.

use crate::error::{io, DatasetError, Result};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Element types found in replay buffers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZDtype {
    F32,
    F64,
    I64,
    I32,
    U8,
}

impl ZDtype {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "<f4" => ZDtype::F32,
            "<f8" => ZDtype::F64,
            "<i8" => ZDtype::I64,
            "<i4" => ZDtype::I32,
            "|u1" | "<u1" => ZDtype::U8,
            _ => return None,
        })
    }
    pub fn size(self) -> usize {
        match self {
            ZDtype::F32 | ZDtype::I32 => 4,
            ZDtype::F64 | ZDtype::I64 => 8,
            ZDtype::U8 => 1,
        }
    }
}

/// One decoded array: its shape, element type and little-endian bytes (C order).
#[derive(Debug, Clone, PartialEq)]
pub struct ZarrArray {
    pub shape: Vec<usize>,
    pub dtype: ZDtype,
    pub bytes: Vec<u8>,
}

impl ZarrArray {
    /// Elements per row (product of all but the first dimension).
    pub fn row_width(&self) -> usize {
        self.shape.iter().skip(1).product::<usize>().max(1)
    }
    /// Values as f64 (any numeric type).
    pub fn to_f64(&self) -> Vec<f64> {
        let b = &self.bytes;
        match self.dtype {
            ZDtype::F32 => b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")) as f64)
                .collect(),
            ZDtype::F64 => b
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            ZDtype::I64 => b
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")) as f64)
                .collect(),
            ZDtype::I32 => b
                .chunks_exact(4)
                .map(|c| i32::from_le_bytes(c.try_into().expect("4 bytes")) as f64)
                .collect(),
            ZDtype::U8 => b.iter().map(|&v| v as f64).collect(),
        }
    }
}

/// A replay buffer: arrays by key and where each episode ends.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    pub root: PathBuf,
    pub data: BTreeMap<String, ZarrArray>,
    pub episode_ends: Vec<usize>,
}

impl ReplayBuffer {
    /// Open a Diffusion Policy replay buffer directory (`*.zarr`).
    pub fn open(root: &Path) -> Result<Self> {
        let ends_dir = root.join("meta/episode_ends");
        let ends = read_array(&ends_dir)?;
        let episode_ends: Vec<usize> = ends.to_f64().into_iter().map(|v| v as usize).collect();
        if episode_ends.is_empty() {
            return Err(DatasetError::Empty { path: ends_dir });
        }
        if episode_ends.windows(2).any(|w| w[1] <= w[0]) || episode_ends[0] == 0 {
            return Err(DatasetError::Invalid {
                path: ends_dir,
                message: format!("episode_ends {episode_ends:?} is not strictly increasing"),
            });
        }
        let data_dir = root.join("data");
        let mut data = BTreeMap::new();
        let rd = std::fs::read_dir(&data_dir).map_err(io(&data_dir))?;
        let mut keys: Vec<_> = rd
            .flatten()
            .filter(|e| e.path().join(".zarray").exists())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        keys.sort();
        let total = *episode_ends.last().expect("non-empty");
        for k in keys {
            let a = read_array(&data_dir.join(&k))?;
            if a.shape.first() != Some(&total) {
                return Err(DatasetError::Shape {
                    path: data_dir.join(&k),
                    feature: k,
                    expected: vec![total],
                    found: a.shape.clone(),
                });
            }
            data.insert(k, a);
        }
        Ok(Self {
            root: root.to_path_buf(),
            data,
            episode_ends,
        })
    }

    pub fn num_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    /// Rows `from..to` of episode `k`.
    pub fn episode_range(&self, k: usize) -> Result<(usize, usize)> {
        let to = *self
            .episode_ends
            .get(k)
            .ok_or(DatasetError::NoSuchEpisode {
                path: self.root.clone(),
                episode: k,
                count: self.num_episodes(),
            })?;
        let from = if k == 0 { 0 } else { self.episode_ends[k - 1] };
        Ok((from, to))
    }

    /// Episode `k` of array `key` as f32 rows (row-major).
    pub fn episode_f32(&self, k: usize, key: &str) -> Result<(usize, Vec<f32>)> {
        let a = self
            .data
            .get(key)
            .ok_or_else(|| DatasetError::NoSuchFeature {
                path: self.root.join("data"),
                feature: key.to_string(),
                valid: self.data.keys().cloned().collect::<Vec<_>>().join(", "),
            })?;
        let (from, to) = self.episode_range(k)?;
        let w = a.row_width();
        let all = a.to_f64();
        Ok((w, all[from * w..to * w].iter().map(|&v| v as f32).collect()))
    }
}

fn json_err(path: &Path, m: impl std::fmt::Display) -> DatasetError {
    DatasetError::Json {
        path: path.to_path_buf(),
        message: m.to_string(),
    }
}

/// Read a whole zarr v2 array directory.
pub fn read_array(dir: &Path) -> Result<ZarrArray> {
    let meta_path = dir.join(".zarray");
    let text = std::fs::read_to_string(&meta_path).map_err(io(&meta_path))?;
    let meta: Value = serde_json::from_str(&text).map_err(|e| json_err(&meta_path, e))?;
    let dims = |k: &str| -> Result<Vec<usize>> {
        meta.get(k)
            .and_then(Value::as_array)
            .map(|a| {
                a.iter()
                    .filter_map(Value::as_u64)
                    .map(|v| v as usize)
                    .collect()
            })
            .ok_or_else(|| json_err(&meta_path, format!("missing '{k}'")))
    };
    let (shape, chunks) = (dims("shape")?, dims("chunks")?);
    if shape.len() != chunks.len() || chunks.contains(&0) {
        return Err(json_err(&meta_path, "shape and chunks disagree"));
    }
    let dtype_s = meta.get("dtype").and_then(Value::as_str).unwrap_or("");
    let dtype = ZDtype::parse(dtype_s)
        .ok_or_else(|| json_err(&meta_path, format!("unsupported dtype '{dtype_s}'")))?;
    if meta.get("order").and_then(Value::as_str) != Some("C") {
        return Err(json_err(&meta_path, "only C order is supported"));
    }
    if meta.get("filters").is_some_and(|f| !f.is_null()) {
        return Err(json_err(&meta_path, "filters are not supported"));
    }
    let compressor = meta.get("compressor").cloned().unwrap_or(Value::Null);
    let sep = meta
        .get("dimension_separator")
        .and_then(Value::as_str)
        .unwrap_or(".")
        .to_string();
    let es = dtype.size();
    let n: usize = shape.iter().product();
    let mut out = vec![0u8; n * es];
    let grid: Vec<usize> = shape
        .iter()
        .zip(&chunks)
        .map(|(s, c)| s.div_ceil(*c))
        .collect();
    let chunk_elems: usize = chunks.iter().product();
    let n_chunks: usize = grid.iter().product();
    for ci in 0..n_chunks {
        // Chunk coordinates, last dimension fastest.
        let mut coord = vec![0; grid.len()];
        let mut r = ci;
        for d in (0..grid.len()).rev() {
            coord[d] = r % grid[d];
            r /= grid[d];
        }
        let name = coord
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(&sep);
        let path = dir.join(&name);
        let raw = match std::fs::read(&path) {
            Ok(b) => decompress(&path, &compressor, &b, chunk_elems * es)?,
            // A missing chunk is all fill value (we use zero, zarr's default for numbers).
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => vec![0; chunk_elems * es],
            Err(source) => return Err(DatasetError::Io { path, source }),
        };
        if raw.len() != chunk_elems * es {
            return Err(DatasetError::Invalid {
                path,
                message: format!(
                    "chunk has {} bytes, expected {}",
                    raw.len(),
                    chunk_elems * es
                ),
            });
        }
        copy_chunk(&raw, &mut out, &shape, &chunks, &coord, es);
    }
    Ok(ZarrArray {
        shape,
        dtype,
        bytes: out,
    })
}

/// Copy a (padded) chunk into its place in the C-order output.
fn copy_chunk(
    raw: &[u8],
    out: &mut [u8],
    shape: &[usize],
    chunks: &[usize],
    coord: &[usize],
    es: usize,
) {
    let d = shape.len();
    let last = chunks[d - 1];
    let rows: usize = chunks[..d - 1].iter().product();
    for row in 0..rows {
        // Index of this row within the chunk, then in the array.
        let mut rem = row;
        let mut idx = vec![0; d];
        for k in (0..d - 1).rev() {
            idx[k] = rem % chunks[k];
            rem /= chunks[k];
        }
        let mut global = vec![0; d];
        let mut inside = true;
        for k in 0..d - 1 {
            global[k] = coord[k] * chunks[k] + idx[k];
            inside &= global[k] < shape[k];
        }
        if !inside {
            continue;
        }
        let x0 = coord[d - 1] * last;
        let len = last.min(shape[d - 1].saturating_sub(x0));
        let mut off = 0;
        for k in 0..d - 1 {
            off = off * shape[k] + global[k];
        }
        let dst = (off * shape[d - 1] + x0) * es;
        let src = row * last * es;
        out[dst..dst + len * es].copy_from_slice(&raw[src..src + len * es]);
    }
}

fn decompress(path: &Path, compressor: &Value, bytes: &[u8], expected: usize) -> Result<Vec<u8>> {
    let bad = |m: String| DatasetError::Invalid {
        path: path.to_path_buf(),
        message: m,
    };
    match compressor.get("id").and_then(Value::as_str) {
        None if compressor.is_null() => Ok(bytes.to_vec()),
        Some("blosc") => blosc_decompress(bytes, expected).map_err(bad),
        Some(other) => Err(bad(format!(
            "compressor '{other}' is not supported (raw and blosc/lz4 are)"
        ))),
        None => Err(bad("compressor without an id".into())),
    }
}

/// Decode one Blosc (v1 format) frame: 16-byte header, block offsets, per-block (optionally
/// split per byte of the type) LZ4 streams, then undo the byte shuffle.
pub fn blosc_decompress(b: &[u8], expected: usize) -> std::result::Result<Vec<u8>, String> {
    if b.len() < 16 {
        return Err("truncated blosc header".into());
    }
    let flags = b[2];
    let typesize = b[3].max(1) as usize;
    let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]) as usize;
    let (nbytes, blocksize, cbytes) = (u32_at(4), u32_at(8), u32_at(12));
    if nbytes != expected {
        return Err(format!(
            "blosc frame holds {nbytes} bytes, the chunk needs {expected}"
        ));
    }
    if cbytes > b.len() {
        return Err(format!(
            "truncated blosc frame ({} of {cbytes} bytes)",
            b.len()
        ));
    }
    let shuffle = flags & 0x1 != 0;
    let memcpyed = flags & 0x2 != 0;
    if flags & 0x4 != 0 {
        return Err("bit-shuffled blosc chunks are not supported".into());
    }
    if memcpyed {
        return b
            .get(16..16 + nbytes)
            .map(<[u8]>::to_vec)
            .ok_or_else(|| "truncated blosc frame".into());
    }
    let codec = (flags >> 5) & 0x7;
    if codec != 1 {
        let name = ["blosclz", "lz4", "snappy", "zlib", "zstd"]
            .get(codec as usize)
            .copied()
            .unwrap_or("unknown");
        return Err(format!("blosc codec {name} is not supported (lz4 is)"));
    }
    let dont_split = flags & 0x10 != 0;
    let blocksize = blocksize.max(1);
    let nblocks = nbytes.div_ceil(blocksize);
    let mut out = vec![0u8; nbytes];
    for bi in 0..nblocks {
        let start = u32_at(16 + 4 * bi);
        let bsize = blocksize.min(nbytes - bi * blocksize);
        let nsplits = if !dont_split && typesize <= 16 && bsize % typesize == 0 {
            typesize
        } else {
            1
        };
        let split = bsize / nsplits;
        let mut pos = start;
        let mut block = Vec::with_capacity(bsize);
        for _ in 0..nsplits {
            if pos + 4 > b.len() {
                return Err("truncated blosc block".into());
            }
            let cs = i32::from_le_bytes([b[pos], b[pos + 1], b[pos + 2], b[pos + 3]]) as usize;
            pos += 4;
            let data = b.get(pos..pos + cs).ok_or("truncated blosc block")?;
            if cs == split {
                block.extend_from_slice(data);
            } else {
                let d =
                    lz4_flex::block::decompress(data, split).map_err(|e| format!("lz4: {e}"))?;
                block.extend_from_slice(&d);
            }
            pos += cs;
        }
        let dst = &mut out[bi * blocksize..bi * blocksize + bsize];
        if shuffle && typesize > 1 {
            // Byte shuffle: the block holds byte 0 of every element, then byte 1, …
            let n = bsize / typesize;
            for i in 0..n {
                for j in 0..typesize {
                    dst[i * typesize + j] = block[j * n + i];
                }
            }
            let tail = n * typesize;
            dst[tail..].copy_from_slice(&block[tail..bsize]);
        } else {
            dst.copy_from_slice(&block[..bsize]);
        }
    }
    Ok(out)
}

/// Convert a replay buffer into a LeRobotDataset at `out`, so its demos are used like ours:
/// `action` → `action`, `state` → `observation.state`, other numeric arrays →
/// `observation.<key>`, 8-bit arrays of shape [N, H, W, 3] → videos `observation.images.<key>`.
pub fn to_lerobot(
    rb: &ReplayBuffer,
    out: &Path,
    task: &str,
    fps: f32,
) -> Result<crate::WriteSummary> {
    use crate::meta::{Dtype, FeatureInfo};
    use crate::table::Column;
    use crate::writer::{DatasetSpec, EpisodeRecord, LeRobotWriter};
    let mut features = Vec::new();
    // (dataset key, zarr key, is_video)
    let mut plan = Vec::new();
    for (k, a) in &rb.data {
        let image = a.dtype == ZDtype::U8 && a.shape.len() == 4 && a.shape[3] == 3;
        if image {
            let (h, w) = (a.shape[1] as u32, a.shape[2] as u32);
            let key = format!("observation.images.{k}");
            features.push((key.clone(), FeatureInfo::video(h, w, fps)));
            plan.push((key, k.clone(), true));
        } else {
            let key = match k.as_str() {
                "action" => "action".to_string(),
                "state" => "observation.state".to_string(),
                other => format!("observation.{other}"),
            };
            features.push((
                key.clone(),
                FeatureInfo::vector(Dtype::Float32, a.row_width(), None),
            ));
            plan.push((key, k.clone(), false));
        }
    }
    let spec = DatasetSpec {
        fps,
        robot_type: None,
        features,
    };
    let mut w = LeRobotWriter::create(out, spec)?;
    for e in 0..rb.num_episodes() {
        let (from, to) = rb.episode_range(e)?;
        let mut rec = EpisodeRecord {
            task: task.to_string(),
            length: to - from,
            ..Default::default()
        };
        for (key, zkey, video) in &plan {
            let a = &rb.data[zkey];
            if *video {
                let px = a.row_width();
                let frames = (from..to)
                    .map(|t| a.bytes[t * px..(t + 1) * px].to_vec())
                    .collect();
                rec.videos.push((key.clone(), frames));
            } else {
                let (width, data) = rb.episode_f32(e, zkey)?;
                rec.columns.push((key.clone(), Column::F32 { width, data }));
            }
        }
        w.add_episode(&rec)?;
    }
    w.finish()
}
