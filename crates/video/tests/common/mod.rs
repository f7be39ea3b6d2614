//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A fresh, empty directory for one test under Cargo's per-target temporary directory.
pub fn test_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("reset-video")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create test directory");
    dir
}

/// Names of the entries in `dir`, sorted.
pub fn dir_entries(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("read test directory")
        .map(|e| {
            e.expect("directory entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    names.sort();
    names
}

/// A fixture file shipped in `tests/fixtures/`.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("fixtures")
        .join(name)
}

/// `n` synthetic RGB24 frames of `w x h`.
pub fn frames(w: u32, h: u32, n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|i| reset_video::synthetic_frame(w, h, i))
        .collect()
}

/// Centroid (x, y) of the yellow pixels of the LeRobot fixtures' square, and their count.
pub fn yellow_centroid(rgb: &[u8], w: usize) -> (f64, f64, usize) {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for (i, p) in rgb.chunks_exact(3).enumerate() {
        if p[0] > 170 && p[1] > 140 && p[2] < 110 {
            sx += (i % w) as f64;
            sy += (i / w) as f64;
            n += 1;
        }
    }
    (sx / n.max(1) as f64, sy / n.max(1) as f64, n)
}

/// The LeRobot fixtures' picture (`make_lerobot_fixtures.py`): 2 episodes × 12 frames, 64×64, a
/// 16×16 yellow square moving 3 px a frame to the right over a red ramp on green 80. Checks the
/// square's size, position and motion in every frame and the colours of frame 0 within `tol`.
pub fn check_lerobot_square(frames: &[Vec<u8>], tol: u8) {
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.len(), 64 * 64 * 3);
        let t = i % 12;
        let (x, y, n) = yellow_centroid(f, 64);
        let expect_x = 8.0 + 3.0 * t as f64 + 7.5;
        assert!(
            (200..=300).contains(&n),
            "frame {i}: {n} yellow pixels, expected ~256"
        );
        assert!(
            (x - expect_x).abs() < 1.0,
            "frame {i}: centroid x {x:.2}, expected {expect_x}"
        );
        assert!((y - 27.5).abs() < 1.0, "frame {i}: centroid y {y:.2}");
        if t > 0 {
            let (prev_x, _, _) = yellow_centroid(&frames[i - 1], 64);
            assert!(
                (x - prev_x - 3.0).abs() < 0.75,
                "frame {i}: moved {:.2} px",
                x - prev_x
            );
        }
    }
    // Colours come back as written (BT.601 limited range): the square's core and a background
    // patch (R = 4x, G = 80, B = 0).
    let f = &frames[0];
    let px = |x: usize, y: usize| &f[(y * 64 + x) * 3..][..3];
    let core = px(16, 28);
    for (got, want) in core.iter().zip([250u8, 200, 40]) {
        assert!(got.abs_diff(want) <= tol, "square core {core:?}");
    }
    let bg = px(40, 50);
    for (got, want) in bg.iter().zip([160u8, 80, 0]) {
        assert!(got.abs_diff(want) <= tol, "background {bg:?}");
    }
}
