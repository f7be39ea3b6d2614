//! Reading what LeRobot 0.4.4 itself wrote (libx264 via PyAV, High profile, 'moov' first, a
//! one-frame composition offset undone by an edit list): see `/work/shared/fixtures/README.md`.
//! Two episodes x 12 frames at 10 fps, 64x64; a (250, 200, 40) square at rows 20..36,
//! columns 8+3t..24+3t in frame t of each episode, over R = 4x, G = 80, B = 0.

mod common;

use common::yellow_centroid;
use reset_video::{probe_mp4, read_mp4, read_mp4_range};

#[test]
fn probe_matches_the_dataset_metadata() {
    let info = probe_mp4(&common::fixture("lerobot_h264.mp4")).expect("probe");
    assert_eq!(info.codec, "h264");
    assert_eq!(info.pix_fmt, "yuv420p");
    assert_eq!((info.width, info.height, info.frames), (64, 64, 24));
    assert!((info.fps - 10.0).abs() < 1e-4, "fps {}", info.fps);
    assert!(
        (info.duration_s - 2.4).abs() < 1e-4,
        "duration {}",
        info.duration_s
    );
}

#[test]
fn yellow_square_moves_three_pixels_a_frame() {
    let (info, frames) = read_mp4(&common::fixture("lerobot_h264.mp4")).expect("read");
    assert_eq!(frames.len(), 24);
    assert_eq!((info.width, info.height), (64, 64));
    assert!((info.fps - 10.0).abs() < 1e-4);
    for (i, f) in frames.iter().enumerate() {
        let t = i % 12;
        let (x, y, n) = yellow_centroid(f, 64);
        let expect_x = 8.0 + 3.0 * t as f64 + 7.5;
        println!(
            "frame {i:2} (episode {}, t {t:2}): centroid ({x:.2}, {y:.2}) from {n} px",
            i / 12
        );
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
    // Colours come back as written, which checks the BT.601 limited-range conversion: the
    // square's core and a background patch (R = 4x, G = 80, B = 0).
    let f = &frames[0];
    let px = |x: usize, y: usize| &f[(y * 64 + x) * 3..][..3];
    let core = px(16, 28);
    for (got, want) in core.iter().zip([250u8, 200, 40]) {
        assert!(got.abs_diff(want) <= 8, "square core {core:?}");
    }
    let bg = px(40, 50);
    for (got, want) in bg.iter().zip([160u8, 80, 0]) {
        assert!(got.abs_diff(want) <= 8, "background {bg:?}");
    }
}

#[test]
fn episodes_by_timestamp_range() {
    let path = common::fixture("lerobot_h264.mp4");
    let (_, all) = read_mp4(&path).expect("read");
    // The episodes table's from/to timestamps (float32 in the parquet file).
    let (_, ep0) = read_mp4_range(&path, 0.0, 1.2).expect("episode 0");
    let (_, ep1) = read_mp4_range(&path, 1.2, 2.4).expect("episode 1");
    assert_eq!(ep0.len(), 12);
    assert_eq!(ep1.len(), 12);
    assert!(ep0 == all[..12].to_vec() && ep1 == all[12..].to_vec());
    let (x, _, _) = yellow_centroid(&ep1[0], 64);
    assert!(
        (x - 15.5).abs() < 1.0,
        "episode 1 starts with the square back at x = 8: {x:.2}"
    );
}
