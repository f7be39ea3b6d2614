//! End-to-end tests of `reset-il data …` on tiny configurations.

mod common;
use common::{ok_json, run, tmp};

use std::path::PathBuf;

/// `data gen` of a tiny budget: 2 + 2 demos and 1 human video of one task, 18 s of play.
fn tiny_gen(out: &str) -> [&str; 17] {
    [
        "data",
        "gen",
        "--out",
        out,
        "--tasks",
        "screwdriver_rack",
        "--demos",
        "2",
        "--mix-demos",
        "2",
        "--human",
        "1",
        "--play-minutes",
        "0.3",
        "--json",
        "--seed",
        "0",
    ]
}

#[test]
fn gen_info_viz_round_trip() {
    let out = tmp("gen");
    let o = out.to_str().unwrap();
    let v = ok_json(&run(&tiny_gen(o)));
    assert_eq!(v["episodes"], 2 + 2 + 1 + 1);
    assert!(v["bytes"].as_u64().unwrap() > 0);
    let info = ok_json(&run(&[
        "data",
        "info",
        out.join("screwdriver_rack/demos_id").to_str().unwrap(),
        "--json",
    ]));
    for k in ["episodes", "frames", "seconds", "bytes"] {
        assert!(info.get(k).is_some(), "missing {k}");
    }
    assert_eq!(info["episodes"], 2);
    assert!(info["stats"]["action"]["mean"].is_array());
    for f in ["sheet.png", "anim.gif"] {
        let path = out.join(f);
        let r = run(&[
            "data",
            "viz",
            out.join("play").to_str().unwrap(),
            "--episode",
            "0",
            "--out",
            path.to_str().unwrap(),
        ]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }
    // A second run reuses everything.
    let again = ok_json(&run(&tiny_gen(o)));
    assert!(again["datasets"]
        .as_array()
        .unwrap()
        .iter()
        .all(|d| d["reused"] == true));
}

#[test]
fn info_on_a_missing_or_foreign_directory_fails_clearly() {
    let o = run(&["data", "info", "/definitely/not/here"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/definitely/not/here"));
    let d = tmp("foreign");
    std::fs::create_dir_all(&d).unwrap();
    let o = run(&["data", "info", d.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("meta/info.json") && err.contains("missing"),
        "{err}"
    );
}

#[test]
fn viz_rejects_bad_episode_and_extension() {
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../dataset/tests/fixtures/lerobot_v3_h264"
    );
    let o = run(&[
        "data",
        "viz",
        fixture,
        "--episode",
        "5",
        "--out",
        "/tmp/never.png",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("no episode 5") && err.contains("has 2"),
        "{err}"
    );
    let o = run(&[
        "data",
        "viz",
        fixture,
        "--episode",
        "0",
        "--out",
        "/tmp/never.bmp",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains(".png"));
    // A dataset written by LeRobot renders.
    let d = tmp("lerobot-viz");
    let out = d.join("x.png");
    let o = run(&[
        "data",
        "viz",
        fixture,
        "--episode",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Part of an episode: a range inside it draws; past its end, or backwards, is refused.
    let part = d.join("part.gif");
    let viz_frames = |range: &str, out: &std::path::Path| {
        run(&[
            "data",
            "viz",
            fixture,
            "--episode",
            "1",
            "--frames",
            range,
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let o = viz_frames("1:3", &part);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && err.contains("from frame 1"), "{err}");
    assert!(std::fs::metadata(&part).unwrap().len() > 100);
    let never = d.join("never.png");
    let o = viz_frames("0:100000", &never);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--frames 0:100000") && err.contains("frames"),
        "{err}"
    );
    let o = viz_frames("5:2", &never);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("comes after"));
    assert!(!never.exists());
}

#[test]
fn gen_rejects_unknown_tasks() {
    let out = tmp("badtask");
    let o = run(&[
        "data",
        "gen",
        "--out",
        out.to_str().unwrap(),
        "--tasks",
        "carrot",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("valid tasks: carrot_bowl"));
    assert!(!out.exists(), "nothing written");
}

#[test]
fn info_reads_a_diffusion_policy_zarr_buffer() {
    let zarr = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../dataset/tests/fixtures/dp_zarr/noshuffle.zarr"
    );
    let v = ok_json(&run(&["data", "info", zarr, "--json"]));
    assert_eq!(v["episodes"], 3);
    assert_eq!(v["frames"], 15);
    assert_eq!(
        v["arrays"]["img"]["shape"],
        serde_json::json!([15, 16, 16, 3])
    );
}

#[test]
fn import_converts_a_zarr_buffer_and_refuses_to_overwrite() {
    let zarr = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../dataset/tests/fixtures/dp_zarr/shuffle.zarr"
    );
    let out = tmp("import");
    let o = out.to_str().unwrap();
    let r = run(&["data", "import", zarr, "--out", o, "--task", "push the T"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v = ok_json(&run(&["data", "info", o, "--json"]));
    assert_eq!(v["episodes"], 3);
    let again = run(&["data", "import", zarr, "--out", o]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
}

#[test]
fn rectify_carries_a_dataset_through_a_camera_and_back() {
    let out = tmp("rectify");
    ok_json(&run(&tiny_gen(out.to_str().unwrap())));
    let demos = out.join("screwdriver_rack").join("demos_id");
    let camera = out.join("camera.json");
    std::fs::write(
        &camera,
        r#"{"image_width": 320, "image_height": 240,
            "table_corners_px": [[70, 30], [260, 20], [300, 220], [30, 210]]}"#,
    )
    .unwrap();
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    let rectify = |from: &PathBuf, to: &PathBuf, extra: &[&str]| {
        let mut args = vec!["data".to_string(), "rectify".into(), p(from)];
        args.extend(["--out".into(), p(to), "--camera".into(), p(&camera)]);
        args.extend(extra.iter().map(|s| s.to_string()));
        args.push("--json".into());
        run(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    // The demos as the camera films them, then rectified back onto the table's view.
    let filmed = out.join("filmed");
    let r = ok_json(&rectify(&demos, &filmed, &["--to-camera"]));
    assert_eq!(r["frame_size"], serde_json::json!([320, 240]), "{r}");
    assert_eq!(r["episodes"], 2, "{r}");
    let back = out.join("back");
    let r = ok_json(&rectify(&filmed, &back, &[]));
    assert_eq!(r["frame_size"], serde_json::json!([224, 224]), "{r}");
    let key = "observation.images.top";
    let open = |d: &PathBuf| reset_dataset::LeRobotDataset::open(d).expect("a dataset");
    let (orig, cam, back_ds) = (open(&demos), open(&filmed), open(&back));
    assert_eq!(cam.frames(0, key).unwrap()[0].len(), 320 * 240 * 3);
    // Every numeric feature and the instruction are carried over exactly.
    for k in 0..2 {
        let (a, b) = (orig.episode(k).unwrap(), back_ds.episode(k).unwrap());
        assert_eq!(a.task, b.task);
        for name in ["observation.state", "action", "sim.objects"] {
            assert_eq!(
                a.get(name).unwrap().as_f64(),
                b.get(name).unwrap().as_f64(),
                "{name} of episode {k}"
            );
        }
    }
    // The frames come back close to the originals (two resamplings and two H.264 passes
    // blur them), and where they were: the original moved by 3 px is further off.
    let mad = |x: &[u8], y: &[u8]| {
        x.iter()
            .zip(y)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / x.len() as f64
    };
    let (o0, b0) = (
        orig.frames(0, key).unwrap(),
        back_ds.frames(0, key).unwrap(),
    );
    // Rows 0..221 of one frame against rows 3..224 of another (224 px rows of 3 bytes).
    let row = 224 * 3;
    let shifted = mad(&o0[0][3 * row..], &b0[0][..221 * row]);
    let round_trip = mad(&o0[0][..221 * row], &b0[0][..221 * row]);
    assert!(round_trip < 6.0, "round trip mean |Δ| {round_trip}");
    assert!(
        round_trip < shifted / 1.5,
        "{round_trip} vs shifted by 3 px {shifted}"
    );
    // Frames of the wrong size for the calibration, a missing key and an existing --out: one
    // error naming the file, and nothing written.
    let wrong = out.join("wrong");
    let o = rectify(&demos, &wrong, &[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("224×224") && err.contains("320×240"), "{err}");
    assert!(err.contains("info.json"), "{err}");
    assert!(!wrong.exists());
    let o = rectify(&filmed, &wrong, &["--key", "observation.images.wrist"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("observation.images.wrist"),
        "{err}"
    );
    assert!(!wrong.exists());
    let o = rectify(&filmed, &back, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("already exists"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
