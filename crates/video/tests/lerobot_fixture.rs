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
    common::check_lerobot_square(&frames, 8);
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
