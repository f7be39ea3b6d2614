//! Every failure mode gives a typed error that names the file, and leaves no file behind.

mod common;

use reset_video::{probe_mp4, read_mp4, read_mp4_range, write_mp4, Mp4Writer, VideoError};

fn good_file(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("good.mp4");
    let src = common::frames(64, 64, 10);
    let refs: Vec<&[u8]> = src.iter().map(Vec::as_slice).collect();
    write_mp4(&path, 64, 64, 10.0, &refs).expect("write");
    path
}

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
fn missing_file_is_not_found() {
    let dir = common::test_dir("missing");
    let path = dir.join("nope.mp4");
    for err in [
        probe_mp4(&path).expect_err("probe"),
        read_mp4(&path).expect_err("read"),
        read_mp4_range(&path, 0.0, 1.0).expect_err("range"),
    ] {
        assert!(matches!(err, VideoError::NotFound { .. }), "{err:?}");
        assert_names_path(&err, &path);
    }
}

#[test]
fn truncated_files_are_corrupt() {
    let dir = common::test_dir("truncated");
    let ours = std::fs::read(good_file(&dir)).expect("read ours");
    let lerobot = std::fs::read(common::fixture("lerobot_h264.mp4")).expect("read fixture");
    // Ours has 'moov' after 'mdat', LeRobot's (ffmpeg +faststart) before it: cut both in half,
    // and cut ours just before its last byte and inside its first box.
    let cases = [
        ("ours_half.mp4", &ours[..ours.len() / 2]),
        ("ours_minus_one.mp4", &ours[..ours.len() - 1]),
        ("ours_header.mp4", &ours[..10]),
        ("lerobot_half.mp4", &lerobot[..lerobot.len() / 2]),
        ("empty.mp4", &ours[..0]),
    ];
    for (name, bytes) in cases {
        let path = dir.join(name);
        std::fs::write(&path, bytes).expect("write truncated copy");
        for err in [
            probe_mp4(&path).expect_err(name),
            read_mp4(&path).expect_err(name),
        ] {
            assert!(matches!(err, VideoError::Corrupt { .. }), "{name}: {err:?}");
            assert!(
                err.to_string().contains("truncated or corrupt MP4"),
                "{err}"
            );
            assert_names_path(&err, &path);
        }
    }
}

#[test]
fn non_mp4_file_is_corrupt() {
    let dir = common::test_dir("not_mp4");
    let path = dir.join("noise.mp4");
    std::fs::write(
        &path,
        (0..5000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect::<Vec<_>>(),
    )
    .expect("write");
    let err = read_mp4(&path).expect_err("noise is not an MP4");
    assert!(matches!(err, VideoError::Corrupt { .. }), "{err:?}");
    assert_names_path(&err, &path);
}

#[test]
fn corrupt_sample_data_is_a_decode_error_not_a_panic() {
    let dir = common::test_dir("bad_samples");
    let path = good_file(&dir);
    let mut bytes = std::fs::read(&path).expect("read");
    // Overwrite the middle of 'mdat' (samples start after ftyp + mdat header at byte ~48).
    for b in &mut bytes[60..400] {
        *b = 0xff;
    }
    std::fs::write(&path, &bytes).expect("write");
    match read_mp4(&path) {
        // OpenH264 may conceal some damage; either way no panic, and an error names the file.
        Ok((_, frames)) => assert_eq!(frames.len(), 10),
        Err(err) => assert_names_path(&err, &path),
    }
}

/// Without the `ffmpeg` feature AV1 is refused by name; with it, see `tests/ffmpeg.rs`.
#[cfg(not(feature = "ffmpeg"))]
#[test]
fn av1_is_an_unsupported_codec() {
    let path = common::fixture("lerobot_av1.mp4");
    for err in [
        probe_mp4(&path).expect_err("probe"),
        read_mp4(&path).expect_err("read"),
    ] {
        assert!(
            matches!(&err, VideoError::UnsupportedCodec { codec, .. } if codec == "av1"),
            "{err:?}"
        );
        assert!(
            err.to_string()
                .contains("codec av1 not supported without the `ffmpeg` feature"),
            "{err}"
        );
        assert_names_path(&err, &path);
    }
}

#[test]
fn wrong_frame_length_leaves_no_file() {
    let dir = common::test_dir("wrong_length");
    let path = dir.join("out.mp4");
    let good = vec![0u8; 64 * 64 * 3];
    let short = vec![0u8; 64 * 64 * 3 - 1];
    let err =
        write_mp4(&path, 64, 64, 10.0, &[&good, &good, &short, &good]).expect_err("short frame");
    match &err {
        VideoError::FrameLength {
            index,
            expected,
            got,
            ..
        } => {
            assert_eq!((*index, *expected, *got), (2, 12288, 12287));
        }
        other => panic!("expected FrameLength, got {other:?}"),
    }
    assert_names_path(&err, &path);
    assert!(
        common::dir_entries(&dir).is_empty(),
        "left behind: {:?}",
        common::dir_entries(&dir)
    );

    // The streaming writer rejects the frame and stays usable.
    let mut writer = Mp4Writer::create(&path, 64, 64, 10.0).expect("create");
    writer.push_frame(&good).expect("good frame");
    assert!(matches!(
        writer.push_frame(&short),
        Err(VideoError::FrameLength { index: 1, .. })
    ));
    writer.push_frame(&good).expect("good frame");
    assert_eq!(writer.finish().expect("finish").frames, 2);
    assert_eq!(common::dir_entries(&dir), ["out.mp4"]);
}

#[test]
fn failed_write_keeps_the_previous_file() {
    let dir = common::test_dir("atomic");
    let path = good_file(&dir);
    let before = std::fs::read(&path).expect("read");
    let bad = vec![0u8; 10];
    write_mp4(&path, 64, 64, 10.0, &[&bad]).expect_err("bad frame");
    assert_eq!(
        std::fs::read(&path).expect("read"),
        before,
        "old file untouched"
    );
    assert_eq!(common::dir_entries(&dir), ["good.mp4"]);
    // Dropping an unfinished writer leaves nothing either.
    let other = dir.join("unfinished.mp4");
    let mut writer = Mp4Writer::create(&other, 64, 64, 10.0).expect("create");
    writer.push_frame(&vec![0u8; 64 * 64 * 3]).expect("push");
    drop(writer);
    assert_eq!(common::dir_entries(&dir), ["good.mp4"]);
}

#[test]
fn odd_dimensions_are_rejected() {
    let dir = common::test_dir("odd");
    let path = dir.join("odd.mp4");
    let frame = vec![0u8; 63 * 64 * 3];
    let err = write_mp4(&path, 63, 64, 10.0, &[&frame]).expect_err("odd width");
    assert!(
        matches!(
            err,
            VideoError::OddDimensions {
                width: 63,
                height: 64,
                ..
            }
        ),
        "{err:?}"
    );
    assert_names_path(&err, &path);
    assert!(matches!(
        Mp4Writer::create(&path, 64, 5, 10.0),
        Err(VideoError::OddDimensions { .. })
    ));
    assert!(common::dir_entries(&dir).is_empty());
}

#[test]
fn invalid_arguments_are_rejected() {
    let dir = common::test_dir("invalid");
    let path = dir.join("x.mp4");
    let frame = vec![0u8; 16 * 16 * 3];
    for (w, h, fps) in [
        (0, 16, 10.0),
        (16, 16, 0.0),
        (16, 16, f32::NAN),
        (16, 16, -5.0),
        (4000, 2000, 10.0),
    ] {
        let err = write_mp4(&path, w, h, fps, &[&frame]).expect_err("invalid");
        assert!(
            matches!(err, VideoError::InvalidArgument { .. }),
            "{w}x{h}@{fps}: {err:?}"
        );
        assert_names_path(&err, &path);
    }
    let err = write_mp4(&path, 16, 16, 10.0, &[]).expect_err("no frames");
    assert!(matches!(err, VideoError::InvalidArgument { .. }), "{err:?}");
    let good = good_file(&dir);
    let err = read_mp4_range(&good, f32::NAN, 1.0).expect_err("NaN bound");
    assert!(matches!(err, VideoError::InvalidArgument { .. }), "{err:?}");
    assert_eq!(common::dir_entries(&dir), ["good.mp4"]);
}

#[test]
fn missing_output_directory_is_an_io_error() {
    let dir = common::test_dir("no_dir");
    let path = dir.join("missing").join("x.mp4");
    let frame = vec![0u8; 16 * 16 * 3];
    let err = write_mp4(&path, 16, 16, 10.0, &[&frame]).expect_err("no directory");
    assert!(matches!(err, VideoError::Io { .. }), "{err:?}");
    assert_names_path(&err, &path);
}

#[test]
fn frames_below_one_macroblock_are_refused_clearly() {
    let dir = common::test_dir("tiny");
    let path = dir.join("tiny.mp4");
    let frame = vec![0u8; 8 * 8 * 3];
    let err = reset_video::write_mp4(&path, 8, 8, 10.0, &[&frame])
        .unwrap_err()
        .to_string();
    assert!(err.contains("16x16") && err.contains("tiny.mp4"), "{err}");
    assert!(!path.exists());
}
