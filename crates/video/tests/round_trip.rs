//! Encode → decode round trips through real MP4 files.

mod common;

use reset_video::{probe_mp4, psnr, read_mp4, read_mp4_range, write_mp4, Mp4Writer};

/// Writes `n` frames, reads them back, checks metadata, per-frame PSNR and range reads.
fn round_trip(w: u32, h: u32, fps: f32, n: usize) {
    let dir = common::test_dir(&format!("round_trip_{w}x{h}"));
    let path = dir.join("video.mp4");
    let src = common::frames(w, h, n);
    let refs: Vec<&[u8]> = src.iter().map(Vec::as_slice).collect();

    let written = write_mp4(&path, w, h, fps, &refs).expect("write");
    assert_eq!((written.width, written.height, written.frames), (w, h, n));
    assert_eq!(
        common::dir_entries(&dir),
        ["video.mp4"],
        "no temporary file left behind"
    );

    let probed = probe_mp4(&path).expect("probe");
    assert_eq!(
        probed, written,
        "probe agrees with what the writer reported"
    );
    assert_eq!(
        (probed.codec.as_str(), probed.pix_fmt.as_str()),
        ("h264", "yuv420p")
    );
    assert!((probed.fps - fps).abs() < 1e-4, "fps {}", probed.fps);
    assert!(
        (probed.duration_s - n as f32 / fps).abs() < 1e-4,
        "duration {}",
        probed.duration_s
    );

    let (info, decoded) = read_mp4(&path).expect("read");
    assert_eq!(info, probed);
    assert_eq!(decoded.len(), n);
    let mut worst = f64::INFINITY;
    for (i, (a, b)) in src.iter().zip(&decoded).enumerate() {
        assert_eq!(b.len(), (w * h * 3) as usize);
        let p = psnr(a, b);
        println!("{w}x{h} frame {i:2}: PSNR {p:.2} dB");
        assert!(p >= 30.0, "frame {i}: PSNR {p:.2} dB < 30 dB");
        worst = worst.min(p);
    }
    println!("{w}x{h}: worst PSNR {worst:.2} dB over {n} frames");

    // Ranges: exactly the frames with i/fps in [from, to), identical to the full decode.
    let dt = 1.0 / fps;
    let ranges = [(0, n), (10, 20), (7, 13), (3, 4), (n - 1, n), (5, 5)];
    for (a, b) in ranges {
        let (from, to) = (a as f32 * dt, b as f32 * dt);
        let (info, got) = read_mp4_range(&path, from, to).expect("range read");
        assert_eq!(info, probed);
        assert_eq!(
            got.len(),
            b - a,
            "[{from}, {to}) should hold frames {a}..{b}"
        );
        for (k, frame) in got.iter().enumerate() {
            assert!(
                frame == &decoded[a + k],
                "[{from}, {to}): frame {} differs from the full decode",
                a + k
            );
        }
    }
    // Bounds between frame times, and outside the video.
    let (_, got) = read_mp4_range(&path, 2.5 * dt, 4.5 * dt).expect("range read");
    assert_eq!(got, decoded[3..5].to_vec());
    let (_, got) = read_mp4_range(&path, n as f32 * dt, (n + 10) as f32 * dt).expect("range read");
    assert!(got.is_empty());
    let (_, got) = read_mp4_range(&path, -1.0, 0.5 * dt).expect("range read");
    assert_eq!(got, decoded[..1].to_vec());
}

#[test]
fn round_trip_64x64() {
    round_trip(64, 64, 10.0, 30);
}

#[test]
fn round_trip_224x224() {
    round_trip(224, 224, 15.0, 24);
}

#[test]
fn fractional_frame_rate_keeps_exact_timestamps() {
    let dir = common::test_dir("fractional_fps");
    let path = dir.join("ntsc.mp4");
    let src = common::frames(32, 16, 9);
    let refs: Vec<&[u8]> = src.iter().map(Vec::as_slice).collect();
    let fps = 29.97;
    let written = write_mp4(&path, 32, 16, fps, &refs).expect("write");
    let info = probe_mp4(&path).expect("probe");
    assert_eq!(info, written);
    assert!((info.fps - fps).abs() < 1e-4, "fps {}", info.fps);
    let (_, got) = read_mp4_range(&path, 3.0 / fps, 6.0 / fps).expect("range");
    assert_eq!(got.len(), 3);
}

/// Two episodes streamed into one file, as a LeRobot v3 dataset writer does.
#[test]
fn streaming_writer_appends_episodes() {
    let dir = common::test_dir("streaming");
    let path = dir.join("episodes.mp4");
    let (w, h, fps) = (64, 48, 10.0);
    let ep_len = [7, 9];
    let src = common::frames(w, h, ep_len[0] + ep_len[1]);
    let mut writer = Mp4Writer::create(&path, w, h, fps).expect("create");
    writer.start_episode();
    for f in &src[..ep_len[0]] {
        writer.push_frame(f).expect("push");
    }
    // The second episode starts at frame 7, which a GOP of 2 would code as a P-frame.
    assert_eq!(writer.frames_written(), 7);
    writer.start_episode();
    for f in &src[ep_len[0]..] {
        writer.push_frame(f).expect("push");
    }
    assert!(!path.exists(), "nothing at the destination before finish");
    let info = writer.finish().expect("finish");
    assert_eq!(info.frames, 16);
    assert_eq!(common::dir_entries(&dir), ["episodes.mp4"]);

    // Frame 7 (sample 8) is a sync sample, so episode 2 decodes on its own.
    let file = std::fs::File::open(&path).expect("open");
    let size = file.metadata().expect("stat").len();
    let mp4 = mp4::Mp4Reader::read_header(std::io::BufReader::new(file), size).expect("parse");
    let stss = mp4.moov.traks[0]
        .mdia
        .minf
        .stbl
        .stss
        .as_ref()
        .expect("stss")
        .entries
        .clone();
    assert!(
        stss.contains(&1) && stss.contains(&8),
        "sync samples {stss:?}"
    );
    assert!(
        stss.contains(&3) && !stss.contains(&2),
        "GOP of 2 within an episode: {stss:?}"
    );

    let (_, all) = read_mp4(&path).expect("read");
    let (_, ep1) = read_mp4_range(&path, 0.0, 0.7).expect("episode 1");
    let (_, ep2) = read_mp4_range(&path, 0.7, 1.6).expect("episode 2");
    assert_eq!(ep1, all[..7].to_vec());
    assert_eq!(ep2, all[7..].to_vec());
    for (a, b) in src.iter().zip(&all) {
        assert!(psnr(a, b) >= 30.0);
    }
}

#[test]
fn writes_are_deterministic() {
    let dir = common::test_dir("deterministic");
    let src = common::frames(64, 64, 6);
    let refs: Vec<&[u8]> = src.iter().map(Vec::as_slice).collect();
    write_mp4(&dir.join("a.mp4"), 64, 64, 10.0, &refs).expect("write a");
    write_mp4(&dir.join("b.mp4"), 64, 64, 10.0, &refs).expect("write b");
    let a = std::fs::read(dir.join("a.mp4")).expect("read a");
    let b = std::fs::read(dir.join("b.mp4")).expect("read b");
    assert!(a == b, "same frames, same settings: byte-identical files");
}
