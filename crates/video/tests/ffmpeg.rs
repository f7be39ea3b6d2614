//! The `ffmpeg` feature: AV1 (LeRobot's default codec) and H.264 through libavcodec.
//! Run with `cargo test -p reset-video --features ffmpeg`.
//!
//! Fixtures (see `lerobot_fixture.rs`): two episodes x 12 frames at 10 fps, 64x64; a
//! (250, 200, 40) square at rows 20..36, columns 8+3t..24+3t in frame t of each episode, over
//! R = 4x, G = 80, B = 0. The AV1 one was written by LeRobot 0.4.4 with libsvtav1.
#![cfg(feature = "ffmpeg")]

mod common;

use common::yellow_centroid;
use reset_video::{probe_mp4, psnr, read_mp4, read_mp4_range, write_mp4, VideoError};

fn assert_names_path(err: &VideoError, path: &std::path::Path) {
    let msg = err.to_string();
    assert!(
        msg.contains(&path.display().to_string()),
        "message {msg:?} should name {}",
        path.display()
    );
    assert_eq!(err.path(), path);
}

#[test]
fn av1_probe_matches_the_dataset_metadata() {
    println!("{}", reset_video::ffmpeg::library_versions());
    let info = probe_mp4(&common::fixture("lerobot_av1.mp4")).expect("probe");
    assert_eq!(info.codec, "av1");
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
fn av1_yellow_square_moves_three_pixels_a_frame() {
    let path = common::fixture("lerobot_av1.mp4");
    let (info, frames) = read_mp4(&path).expect("read");
    assert_eq!(info, probe_mp4(&path).expect("probe"));
    assert_eq!(frames.len(), 24);
    assert_eq!((info.width, info.height), (64, 64));
    common::check_lerobot_square(&frames, 10);
}

#[test]
fn av1_episodes_by_timestamp_range() {
    let path = common::fixture("lerobot_av1.mp4");
    let (_, all) = read_mp4(&path).expect("read");
    let (_, ep0) = read_mp4_range(&path, 0.0, 1.2).expect("episode 0");
    let (_, ep1) = read_mp4_range(&path, 1.2, 2.4).expect("episode 1");
    assert_eq!(ep0.len(), 12);
    assert_eq!(ep1.len(), 12);
    assert!(ep0 == all[..12] && ep1 == all[12..]);
    let (x, _, _) = yellow_centroid(&ep1[0], 64);
    assert!(
        (x - 15.5).abs() < 1.0,
        "episode 1 starts with the square back at x = 8: {x:.2}"
    );
    // Ranges inside an episode start decoding at the preceding key frame and give the same
    // pictures as the full decode.
    for (a, b) in [(0, 24), (3, 7), (13, 14), (23, 24), (5, 5)] {
        let (_, got) = read_mp4_range(&path, a as f32 / 10.0, b as f32 / 10.0).expect("range");
        assert_eq!(got.len(), b - a, "[{a}, {b})");
        assert!(got == all[a..b], "[{a}, {b}) differs from the full decode");
    }
    // The libav-only entry points agree for AV1 (which is always decoded by libavcodec).
    let (_, forced) = reset_video::ffmpeg::read_mp4_range(&path, 1.2, 2.4).expect("forced");
    assert!(forced == ep1);
}

#[test]
fn h264_through_ffmpeg_matches_openh264() {
    // LeRobot's High-profile file and one of ours (Constrained Baseline).
    let dir = common::test_dir("ffmpeg_h264");
    let ours = dir.join("ours.mp4");
    let src = common::frames(96, 64, 20);
    let refs: Vec<&[u8]> = src.iter().map(Vec::as_slice).collect();
    write_mp4(&ours, 96, 64, 30.0, &refs).expect("write");
    for path in [common::fixture("lerobot_h264.mp4"), ours] {
        let (info, openh264) = read_mp4(&path).expect("OpenH264 read");
        let (info_ff, ffmpeg) = reset_video::ffmpeg::read_mp4(&path).expect("ffmpeg read");
        assert_eq!(info, info_ff);
        assert_eq!(ffmpeg.len(), openh264.len());
        let mut worst = f64::INFINITY;
        for (i, (a, b)) in openh264.iter().zip(&ffmpeg).enumerate() {
            let p = psnr(a, b);
            assert!(p >= 40.0, "{}: frame {i}: PSNR {p:.2} dB", path.display());
            worst = worst.min(p);
        }
        println!(
            "{}: ffmpeg vs OpenH264 decode, worst PSNR {worst:.2} dB over {} frames",
            path.display(),
            ffmpeg.len()
        );
        // Ranges select the same frames through either decoder.
        let n = ffmpeg.len();
        let fps = f64::from(info.fps);
        let (from, to) = ((n / 3) as f64 / fps, (2 * n / 3) as f64 / fps);
        let (_, a) = read_mp4_range(&path, from as f32, to as f32).expect("OpenH264 range");
        let (_, b) =
            reset_video::ffmpeg::read_mp4_range(&path, from as f32, to as f32).expect("ffmpeg");
        assert_eq!(a.len(), 2 * n / 3 - n / 3);
        assert!(
            b == ffmpeg[n / 3..2 * n / 3],
            "range equals the full decode"
        );
        assert_eq!(a.len(), b.len());
    }
    // The LeRobot file's frames still show the square where it was drawn.
    let (_, frames) =
        reset_video::ffmpeg::read_mp4(&common::fixture("lerobot_h264.mp4")).expect("read");
    for (i, f) in frames.iter().enumerate() {
        let (x, _, _) = yellow_centroid(f, 64);
        let expect_x = 8.0 + 3.0 * (i % 12) as f64 + 7.5;
        assert!((x - expect_x).abs() < 1.0, "frame {i}: centroid x {x:.2}");
    }
}

#[test]
fn truncated_av1_is_an_error_naming_the_file() {
    let dir = common::test_dir("ffmpeg_truncated");
    let bytes = std::fs::read(common::fixture("lerobot_av1.mp4")).expect("read fixture");
    let cases = [
        ("half.mp4", &bytes[..bytes.len() / 2]),
        ("minus_one.mp4", &bytes[..bytes.len() - 1]),
        ("header.mp4", &bytes[..10]),
        ("moov_only.mp4", &bytes[..bytes.len() * 3 / 10]),
    ];
    for (name, cut) in cases {
        let path = dir.join(name);
        std::fs::write(&path, cut).expect("write truncated copy");
        for err in [
            probe_mp4(&path).expect_err(name),
            read_mp4(&path).expect_err(name),
            read_mp4_range(&path, 0.0, 1.2).expect_err(name),
            reset_video::ffmpeg::read_mp4(&path).expect_err(name),
        ] {
            println!("{name}: {err}");
            assert!(matches!(err, VideoError::Corrupt { .. }), "{name}: {err:?}");
            assert_names_path(&err, &path);
        }
    }
}

#[test]
fn corrupt_av1_samples_are_an_error_not_a_panic() {
    let dir = common::test_dir("ffmpeg_bad_samples");
    let mut bytes = std::fs::read(common::fixture("lerobot_av1.mp4")).expect("read fixture");
    // LeRobot writes 'moov' first ("+faststart"): the samples are in the second half.
    let mdat = bytes
        .windows(4)
        .position(|w| w == b"mdat")
        .expect("mdat box");
    for b in &mut bytes[mdat + 8..] {
        *b ^= 0x5a;
    }
    let path = dir.join("scrambled.mp4");
    std::fs::write(&path, &bytes).expect("write");
    probe_mp4(&path).expect("the container is intact");
    match read_mp4(&path) {
        Ok((_, frames)) => assert_eq!(frames.len(), 24),
        Err(err) => {
            println!("{err}");
            assert!(matches!(err, VideoError::Ffmpeg { .. }), "{err:?}");
            assert!(err.to_string().contains("ffmpeg av1"), "{err}");
            assert_names_path(&err, &path);
        }
    }
}

#[test]
fn unknown_codec_is_still_unsupported() {
    let dir = common::test_dir("ffmpeg_unknown_codec");
    let mut bytes = std::fs::read(common::fixture("lerobot_av1.mp4")).expect("read fixture");
    // stsd: size, type, version/flags, entry count, then the first entry's size and type.
    let at = bytes
        .windows(4)
        .position(|w| w == b"stsd")
        .expect("stsd box")
        + 16;
    assert_eq!(&bytes[at..at + 4], b"av01");
    bytes[at..at + 4].copy_from_slice(b"zzzz");
    let path = dir.join("zzzz.mp4");
    std::fs::write(&path, &bytes).expect("write");
    let err = read_mp4(&path).expect_err("unknown codec");
    assert!(
        matches!(&err, VideoError::UnsupportedCodec { codec, .. } if codec == "'zzzz'"),
        "{err:?}"
    );
    assert_names_path(&err, &path);
}
