//! On-disk cache of frozen features.
//!
//! An entry is keyed by the encoder's name, its weight hash and the frame's identity: a
//! content hash of the frame's pixels ([`FrameKey::Pixels`]) or a caller-given key such as
//! `dataset path + episode + frame index + file mtime` ([`FrameKey::Named`]). Changing the
//! weights changes the hash and so misses every old entry.
//!
//! Layout: `ROOT/ENCODER/WEIGHT_HASH/XX/FRAME.feat`, one file per frame. File format (all
//! little-endian): magic `RSETFEAT`, version `u32`, key length `u32` and the full key (checked
//! on read, guarding against file-name collisions), `ndim: u32`, `dims: u64 × ndim`, the values
//! as `f32`, and the first 16 bytes of the SHA-256 of everything before. Writes go to a
//! temporary sibling and are renamed into place. A corrupt entry (bad length, magic, key,
//! shape, checksum, non-finite values) is reported on stderr, deleted and recomputed, never
//! used.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};

use crate::encoder::{frames_from_rgb8, to_host, Encoder};
use crate::error::{EncoderError, Result};
use crate::hash::sha256_hex;

const MAGIC: &[u8; 8] = b"RSETFEAT";
const VERSION: u32 = 1;
const CHECKSUM_LEN: usize = 16;

/// Features of one frame on the host: `shape` (e.g. `[H_p, W_p, C]`) and row-major values.
#[derive(Debug, Clone, PartialEq)]
pub struct Features {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// How a frame is identified in the cache.
#[derive(Debug, Clone, Copy)]
pub enum FrameKey<'a> {
    /// The frame's pixels; the key is their SHA-256.
    Pixels(&'a [u8]),
    /// A caller-given identity (e.g. `"out/data/x|ep 3|frame 17|mtime 1712345678"`).
    Named(&'a str),
}

/// A full cache key.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct CacheKey {
    pub encoder: String,
    pub weight_hash: String,
    /// Hex hash of the frame identity.
    pub frame: String,
}

impl CacheKey {
    /// The key for `frame` under an encoder's name and weight hash.
    pub fn new(encoder: &str, weight_hash: &str, frame: FrameKey) -> Self {
        let frame = match frame {
            FrameKey::Pixels(p) => format!("px-{}", sha256_hex(p, 16)),
            FrameKey::Named(s) => format!("id-{}", sha256_hex(s.as_bytes(), 16)),
        };
        Self {
            encoder: encoder.to_string(),
            weight_hash: weight_hash.to_string(),
            frame,
        }
    }

    /// The key of `frame` for `encoder`.
    pub fn for_encoder(encoder: &dyn Encoder, frame: FrameKey) -> Self {
        Self::new(encoder.name(), encoder.weight_hash(), frame)
    }

    fn text(&self) -> String {
        format!("{}/{}/{}", self.encoder, self.weight_hash, self.frame)
    }
}

/// A caller key for frame `frame` of episode `episode` of the file `path` (a video or a
/// dataset file): the path, the indices, and the file's length and modification time, so a
/// rewritten file misses the old entries.
pub fn file_frame_key(path: &Path, episode: usize, frame: usize) -> Result<String> {
    let meta = std::fs::metadata(path).map_err(|e| EncoderError::io(path, e))?;
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    Ok(format!(
        "{}|episode {episode}|frame {frame}|len {}|mtime {mtime}",
        path.display(),
        meta.len()
    ))
}

/// What a lookup found.
#[derive(Debug, Clone, PartialEq)]
pub enum CacheOutcome {
    Hit,
    Miss,
    /// The entry was corrupt (why), so it was recomputed and rewritten.
    Recomputed(String),
}

/// Counts over a batch of lookups.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CacheStats {
    pub hits: usize,
    pub misses: usize,
    pub recomputed: usize,
}

/// The cache: a directory.
#[derive(Debug, Clone)]
pub struct FeatureCache {
    root: PathBuf,
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

fn safe_component(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl FeatureCache {
    /// A cache rooted at `root` (created on first write).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Where the entry for `key` lives.
    pub fn path(&self, key: &CacheKey) -> PathBuf {
        self.root
            .join(safe_component(&key.encoder))
            .join(safe_component(&key.weight_hash))
            .join(safe_component(key.frame.get(3..5).unwrap_or("00")).replace('.', "_"))
            .join(format!("{}.feat", safe_component(&key.frame)))
    }

    /// Read an entry: `Ok(None)` when absent, `Err(reason)` inside `Ok` when corrupt.
    pub fn get(&self, key: &CacheKey) -> Result<Option<std::result::Result<Features, String>>> {
        let path = self.path(key);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(EncoderError::io(&path, e)),
        };
        Ok(Some(decode(&bytes, &key.text())))
    }

    /// Write an entry atomically.
    pub fn put(&self, key: &CacheKey, features: &Features) -> Result<()> {
        let n: usize = features.shape.iter().product();
        if n != features.data.len() {
            return Err(EncoderError::Cache {
                path: self.path(key),
                message: format!(
                    "shape {:?} does not match {} values",
                    features.shape,
                    features.data.len()
                ),
            });
        }
        let path = self.path(key);
        let dir = path.parent().unwrap_or(&self.root);
        std::fs::create_dir_all(dir).map_err(|e| EncoderError::io(dir, e))?;
        let tmp = dir.join(format!(
            ".{}.{}-{}.tmp",
            safe_component(&key.frame),
            std::process::id(),
            TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::write(&tmp, encode(features, &key.text()))
            .map_err(|e| EncoderError::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            EncoderError::io(&path, e)
        })
    }

    /// The cached features of `key`, or `compute()`'s, which are then stored. A corrupt entry
    /// is reported on stderr, deleted and recomputed.
    pub fn get_or_insert_with(
        &self,
        key: &CacheKey,
        compute: impl FnOnce() -> Result<Features>,
    ) -> Result<(Features, CacheOutcome)> {
        let outcome = match self.get(key)? {
            Some(Ok(f)) => return Ok((f, CacheOutcome::Hit)),
            Some(Err(reason)) => {
                self.discard(key, &reason);
                CacheOutcome::Recomputed(reason)
            }
            None => CacheOutcome::Miss,
        };
        let f = compute()?;
        self.put(key, &f)?;
        Ok((f, outcome))
    }

    fn discard(&self, key: &CacheKey, reason: &str) {
        let path = self.path(key);
        eprintln!(
            "warning: feature cache entry {} is corrupt ({reason}); recomputing it",
            path.display()
        );
        let _ = std::fs::remove_file(&path);
    }

    /// Encode frames through the cache: `rgb` holds `n` frames of `height`×`width`×3 bytes;
    /// `keys` (one per frame) name them, or, when `None`, their pixels do. Missing frames are
    /// encoded in batches of `batch`. Returns one `[H_p, W_p, C]` grid per frame, in order.
    pub fn encode(
        &self,
        encoder: &dyn Encoder,
        rgb: &[u8],
        [n, height, width]: [usize; 3],
        keys: Option<&[String]>,
        batch: usize,
    ) -> Result<(Vec<Features>, CacheStats)> {
        let frame_bytes = height * width * 3;
        if rgb.len() != n * frame_bytes || keys.is_some_and(|k| k.len() != n) {
            return Err(EncoderError::InputShape {
                encoder: encoder.name().to_string(),
                found: vec![rgb.len(), keys.map_or(n, |k| k.len())],
                message: format!(
                    "expected {n} frames of {height}×{width}×3 bytes and as many keys"
                ),
            });
        }
        let frame = |i: usize| &rgb[i * frame_bytes..(i + 1) * frame_bytes];
        let cache_keys: Vec<CacheKey> = (0..n)
            .map(|i| match keys {
                Some(k) => CacheKey::for_encoder(encoder, FrameKey::Named(&k[i])),
                None => CacheKey::for_encoder(encoder, FrameKey::Pixels(frame(i))),
            })
            .collect();
        let mut stats = CacheStats::default();
        let mut out: Vec<Option<Features>> = vec![None; n];
        let mut todo = Vec::new();
        for (i, key) in cache_keys.iter().enumerate() {
            match self.get(key)? {
                Some(Ok(f)) => {
                    stats.hits += 1;
                    out[i] = Some(f);
                }
                Some(Err(reason)) => {
                    self.discard(key, &reason);
                    stats.recomputed += 1;
                    todo.push(i);
                }
                None => {
                    stats.misses += 1;
                    todo.push(i);
                }
            }
        }
        for chunk in todo.chunks(batch.max(1)) {
            let mut bytes = Vec::with_capacity(chunk.len() * frame_bytes);
            for &i in chunk {
                bytes.extend_from_slice(frame(i));
            }
            let x = frames_from_rgb8(&bytes, chunk.len(), height, width, encoder.device())?;
            let (shape, data) = to_host(encoder.encode(x)?);
            let per = data.len() / chunk.len();
            for (k, &i) in chunk.iter().enumerate() {
                let f = Features {
                    shape: shape[1..].to_vec(),
                    data: data[k * per..(k + 1) * per].to_vec(),
                };
                self.put(&cache_keys[i], &f)?;
                out[i] = Some(f);
            }
        }
        Ok((out.into_iter().flatten().collect(), stats))
    }
}

fn encode(f: &Features, key: &str) -> Vec<u8> {
    let mut b = Vec::with_capacity(32 + key.len() + 8 * f.shape.len() + 4 * f.data.len());
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&VERSION.to_le_bytes());
    b.extend_from_slice(&(key.len() as u32).to_le_bytes());
    b.extend_from_slice(key.as_bytes());
    b.extend_from_slice(&(f.shape.len() as u32).to_le_bytes());
    for d in &f.shape {
        b.extend_from_slice(&(*d as u64).to_le_bytes());
    }
    for v in &f.data {
        b.extend_from_slice(&v.to_le_bytes());
    }
    let sum = Sha256::digest(&b);
    b.extend_from_slice(&sum[..CHECKSUM_LEN]);
    b
}

fn decode(b: &[u8], key: &str) -> std::result::Result<Features, String> {
    let mut pos = 0usize;
    let mut take = |n: usize| -> std::result::Result<&[u8], String> {
        let s = b
            .get(pos..pos + n)
            .ok_or_else(|| format!("truncated at byte {pos} of {}", b.len()))?;
        pos += n;
        Ok(s)
    };
    let u32_at = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
    if take(8)? != MAGIC {
        return Err("bad magic".into());
    }
    let version = u32_at(take(4)?);
    if version != VERSION {
        return Err(format!("version {version}, expected {VERSION}"));
    }
    let key_len = u32_at(take(4)?) as usize;
    if take(key_len)? != key.as_bytes() {
        return Err("stored key differs".into());
    }
    let ndim = u32_at(take(4)?) as usize;
    if ndim > 8 {
        return Err(format!("{ndim} dimensions"));
    }
    let mut shape = Vec::with_capacity(ndim);
    for _ in 0..ndim {
        let s = take(8)?;
        let d = u64::from_le_bytes([s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7]]);
        shape.push(usize::try_from(d).map_err(|_| "dimension overflows".to_string())?);
    }
    let n = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or("shape overflows")?;
    let data_start = pos;
    let expected_len = n
        .checked_mul(4)
        .and_then(|x| x.checked_add(data_start + CHECKSUM_LEN))
        .ok_or("shape overflows")?;
    if b.len() != expected_len {
        return Err(format!(
            "{} bytes, shape {shape:?} needs {expected_len}",
            b.len()
        ));
    }
    let body = &b[..b.len() - CHECKSUM_LEN];
    if Sha256::digest(body)[..CHECKSUM_LEN] != b[b.len() - CHECKSUM_LEN..] {
        return Err("checksum mismatch".into());
    }
    let data: Vec<f32> = body[data_start..]
        .chunks_exact(4)
        .map(|s| f32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        .collect();
    if data.iter().any(|v| !v.is_finite()) {
        return Err("non-finite values".into());
    }
    Ok(Features { shape, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("reset-cache-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn feats(seed: f32) -> Features {
        Features {
            shape: vec![2, 3, 4],
            data: (0..24).map(|i| seed + i as f32 * 0.5).collect(),
        }
    }

    #[test]
    fn hit_after_miss_and_key_changes_with_weights() {
        let root = tmp("hit");
        let cache = FeatureCache::new(&root);
        let pixels = [1u8, 2, 3, 4, 5, 6];
        let key = CacheKey::new("enc", "w1", FrameKey::Pixels(&pixels));
        let mut calls = 0;
        let (f, o) = cache
            .get_or_insert_with(&key, || {
                calls += 1;
                Ok(feats(1.0))
            })
            .unwrap();
        assert_eq!((o, &f), (CacheOutcome::Miss, &feats(1.0)));
        let (f, o) = cache
            .get_or_insert_with(&key, || {
                calls += 1;
                Ok(feats(9.0))
            })
            .unwrap();
        assert_eq!((o, f, calls), (CacheOutcome::Hit, feats(1.0), 1));
        // New weights: another key, a miss.
        let key2 = CacheKey::new("enc", "w2", FrameKey::Pixels(&pixels));
        assert_ne!(cache.path(&key), cache.path(&key2));
        assert_eq!(cache.get(&key2).unwrap(), None);
        // Other pixels, other names: other keys.
        assert_ne!(
            key,
            CacheKey::new("enc", "w1", FrameKey::Pixels(&[1, 2, 3, 4, 5, 7]))
        );
        assert_ne!(
            CacheKey::new("enc", "w1", FrameKey::Named("a|0|1")),
            CacheKey::new("enc", "w1", FrameKey::Named("a|0|2"))
        );
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn corrupt_entries_are_detected_and_recomputed() {
        let root = tmp("corrupt");
        let cache = FeatureCache::new(&root);
        let key = CacheKey::new("enc", "w", FrameKey::Named("frame"));
        cache.put(&key, &feats(2.0)).unwrap();
        let path = cache.path(&key);
        let good = std::fs::read(&path).unwrap();
        let flip_value = {
            let mut b = good.clone();
            let i = b.len() - CHECKSUM_LEN - 3;
            b[i] ^= 0x40;
            b
        };
        let mut bad_shape = good.clone();
        // First dimension 2 → 3 (the length no longer matches).
        let dim_at = 8 + 4 + 4 + key.text().len() + 4;
        bad_shape[dim_at] = 3;
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("truncated", good[..good.len() - 5].to_vec()),
            ("checksum", flip_value),
            ("shape", bad_shape),
            ("magic", [b"XXXXXXXX".as_slice(), &good[8..]].concat()),
            ("empty", Vec::new()),
        ];
        for (what, bytes) in cases {
            std::fs::write(&path, &bytes).unwrap();
            assert!(matches!(cache.get(&key).unwrap(), Some(Err(_))), "{what}");
            let (f, o) = cache.get_or_insert_with(&key, || Ok(feats(2.0))).unwrap();
            assert!(matches!(o, CacheOutcome::Recomputed(_)), "{what}: {o:?}");
            assert_eq!(f, feats(2.0));
            assert_eq!(std::fs::read(&path).unwrap(), good, "{what}: rewritten");
        }
        // An entry stored under another key (a file-name collision) is not used either.
        let other = CacheKey::new("enc", "w", FrameKey::Named("other"));
        std::fs::create_dir_all(cache.path(&other).parent().unwrap()).unwrap();
        std::fs::write(cache.path(&other), &good).unwrap();
        assert!(matches!(cache.get(&other).unwrap(), Some(Err(_))));
        // No temporary files are left behind.
        let leftovers = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".tmp")
            })
            .count();
        assert_eq!(leftovers, 0);
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn file_frame_keys_follow_the_file() {
        let root = tmp("filekey");
        std::fs::create_dir_all(&root).unwrap();
        let f = root.join("video.mp4");
        std::fs::write(&f, b"one").unwrap();
        let k1 = file_frame_key(&f, 0, 5).unwrap();
        assert_ne!(k1, file_frame_key(&f, 0, 6).unwrap());
        assert_ne!(k1, file_frame_key(&f, 1, 5).unwrap());
        std::fs::write(&f, b"other").unwrap();
        assert_ne!(k1, file_frame_key(&f, 0, 5).unwrap());
        assert!(file_frame_key(&root.join("missing"), 0, 0).is_err());
        let _ = std::fs::remove_dir_all(root);
    }

    #[test]
    fn put_rejects_inconsistent_shape() {
        let cache = FeatureCache::new(tmp("shape"));
        let key = CacheKey::new("enc", "w", FrameKey::Named("f"));
        let f = Features {
            shape: vec![2, 2],
            data: vec![0.0; 3],
        };
        assert!(cache.put(&key, &f).is_err());
    }
}
