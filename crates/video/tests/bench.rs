//! Speed and quality report, run on demand in release mode:
//! `cargo test -p reset-video --release -- --ignored --nocapture`.

#[test]
#[ignore = "timing report; run in release with --ignored --nocapture"]
fn bench_report() {
    for (side, frames) in [(64, 600), (96, 600), (224, 600)] {
        let r = reset_video::bench(side, side, frames).expect("bench");
        println!(
            "{}x{} x {} frames: encode {:.0} fps, decode {:.0} fps, {:.1} KiB/frame, PSNR mean {:.2} dB, min {:.2} dB",
            r.width,
            r.height,
            r.frames,
            r.encode_fps,
            r.decode_fps,
            r.file_bytes as f64 / 1024.0 / r.frames as f64,
            r.mean_psnr_db,
            r.min_psnr_db
        );
    }
}
