//! Stable hashes: of checkpoint tensors (independent of the file's metadata and key order),
//! of frame pixels, of cache entries.

use sha2::{Digest, Sha256};

/// Hex SHA-256 of `bytes`, truncated to `len` bytes (so `2·len` hex digits).
pub(crate) fn sha256_hex(bytes: &[u8], len: usize) -> String {
    hex(&Sha256::digest(bytes)[..len.min(32)])
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A hash over a set of named tensors, each fed as (name, dtype, shape, raw bytes), in name
/// order. Metadata and the order of the file are ignored, so re-saving the same weights gives
/// the same hash.
pub(crate) fn tensors_hash<'a>(
    tensors: impl IntoIterator<Item = (&'a str, String, &'a [usize], &'a [u8])>,
) -> String {
    let mut items: Vec<_> = tensors.into_iter().collect();
    items.sort_by(|a, b| a.0.cmp(b.0));
    let mut h = Sha256::new();
    for (name, dtype, shape, data) in items {
        h.update((name.len() as u64).to_le_bytes());
        h.update(name.as_bytes());
        h.update((dtype.len() as u64).to_le_bytes());
        h.update(dtype.as_bytes());
        h.update((shape.len() as u64).to_le_bytes());
        for d in shape {
            h.update((*d as u64).to_le_bytes());
        }
        h.update((data.len() as u64).to_le_bytes());
        h.update(data);
    }
    hex(&h.finalize()[..12])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensors_hash_ignores_order_but_not_content() {
        let a = (&[1usize, 2][..], [0u8, 1, 2, 3, 4, 5, 6, 7]);
        let b = (&[2usize][..], [9u8, 9, 9, 9, 9, 9, 9, 9]);
        let h1 = tensors_hash([
            ("a", "F32".into(), a.0, &a.1[..]),
            ("b", "F32".into(), b.0, &b.1[..]),
        ]);
        let h2 = tensors_hash([
            ("b", "F32".into(), b.0, &b.1[..]),
            ("a", "F32".into(), a.0, &a.1[..]),
        ]);
        assert_eq!(h1, h2);
        let c = [0u8, 1, 2, 3, 4, 5, 6, 8];
        let h3 = tensors_hash([
            ("a", "F32".into(), a.0, &c[..]),
            ("b", "F32".into(), b.0, &b.1[..]),
        ]);
        assert_ne!(h1, h3);
        assert_eq!(h1.len(), 24);
        assert_eq!(sha256_hex(b"abc", 4), "ba7816bf");
    }
}
