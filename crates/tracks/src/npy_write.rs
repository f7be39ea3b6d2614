//! Writing `.npy` files (NumPy format 1.0, little-endian, C order), so that tracks we compute
//! are stored the way CoTracker's users save theirs and load with `numpy.load`.

/// The bytes of an `.npy` file holding `data` with `shape` and NumPy type `descr` (`<f4`, `|b1`).
fn npy_bytes(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_s = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// An `.npy` file of 32-bit floats.
pub fn npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    npy_bytes("<f4", shape, &bytes)
}

/// An `.npy` file of booleans.
pub fn npy_bool(shape: &[usize], data: &[bool]) -> Vec<u8> {
    let bytes: Vec<u8> = data.iter().map(|&b| b as u8).collect();
    npy_bytes("|b1", shape, &bytes)
}

/// `pred_tracks` [1, T, N, 2] and `pred_visibility` [1, T, N] in CoTracker's conventions
/// (pixel centres at integer coordinates), ready to save as two `.npy` files.
pub fn cotracker_npy(tracks: &crate::Tracks) -> (Vec<u8>, Vec<u8>) {
    let (t, n) = (tracks.frames(), tracks.points());
    let xy: Vec<f32> = tracks
        .xy()
        .iter()
        .flat_map(|p| [p[0] - 0.5, p[1] - 0.5])
        .collect();
    (
        npy_f32(&[1, t, n, 2], &xy),
        npy_bool(&[1, t, n], tracks.visible()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cotracker::read_npy;

    #[test]
    fn header_is_aligned_and_round_trips() {
        let b = npy_f32(&[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.5]);
        assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0, "data starts on a 64-byte boundary");
        let a = read_npy(&b).unwrap();
        assert_eq!(a.shape, vec![2, 3]);
        let v = npy_bool(&[4], &[true, false, true, true]);
        assert_eq!(read_npy(&v).unwrap().shape, vec![4]);
    }

    #[test]
    fn cotracker_files_import_back_to_the_same_tracks() {
        let t = crate::Tracks::new(
            2,
            2,
            vec![[1.5, 2.5], [3.0, 4.0], [1.75, 2.5], [3.0, 4.25]],
            vec![true, true, false, true],
        )
        .unwrap();
        let (xy, vis) = cotracker_npy(&t);
        let dir = std::env::temp_dir().join(format!("reset-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("t.npy"), xy).unwrap();
        std::fs::write(dir.join("v.npy"), vis).unwrap();
        let back = crate::load_cotracker_npy(dir.join("t.npy"), dir.join("v.npy")).unwrap();
        assert_eq!(back, t);
    }
}
