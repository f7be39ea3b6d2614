//! End-to-end tests of `reset-il track …`.

mod common;
use common::{bin, ok_json, run};

fn json(args: &[&str]) -> serde_json::Value {
    ok_json(&run(args))
}

/// `reset-il data gen` of carrot_bowl's human videos and robot play into `dir`, no demos.
fn gen_carrot_bowl(dir: &std::path::Path, human: &str, play_minutes: &str) {
    let g = bin()
        .args(["data", "gen", "--out"])
        .arg(dir)
        .args([
            "--tasks",
            "carrot_bowl",
            "--demos",
            "0",
            "--mix-demos",
            "0",
            "--human",
            human,
            "--play-minutes",
            play_minutes,
        ])
        .output()
        .unwrap();
    assert!(g.status.success(), "{}", String::from_utf8_lossy(&g.stderr));
}

#[test]
fn eval_scores_ground_truth_perfectly_and_klt_sensibly() {
    let gt = json(&["track", "eval", "--method", "gt", "--clips", "1", "--json"]);
    assert_eq!(gt["median_epe_px"], 0.0);
    assert_eq!(gt["visibility_f1"], 1.0);
    // Every human video is split right, or into too many actions, or too few.
    let n = gt["human_videos"].as_u64().unwrap();
    let right = (gt["split_count_acc"].as_f64().unwrap() * n as f64).round() as u64;
    let wrong = gt["split_over"].as_u64().unwrap() + gt["split_under"].as_u64().unwrap();
    assert!(n > 0 && right + wrong == n, "{gt}");
    let right = (gt["track_split_count_acc"].as_f64().unwrap() * n as f64).round() as u64;
    let wrong =
        gt["track_split_over"].as_u64().unwrap() + gt["track_split_under"].as_u64().unwrap();
    assert!(right + wrong == n, "{gt}");
    let klt = json(&["track", "eval", "--method", "klt", "--clips", "1", "--json"]);
    // The frame splitter and the gripper reader read the frames, not the tracks: the same
    // figures either way.
    for key in [
        "split_count_acc",
        "split_over",
        "split_under",
        "play_class_acc",
        "play_pos_err_cm",
    ] {
        assert_eq!(klt[key], gt[key], "{key}");
    }
    // A real tracker is imperfect but finite; the ground truth above is the upper bound.
    let epe = klt["median_epe_px"].as_f64().unwrap();
    let f1 = klt["visibility_f1"].as_f64().unwrap();
    assert!(epe > 0.0 && epe.is_finite(), "{klt}");
    assert!(f1 > 0.0 && f1 < 1.0, "{klt}");
    assert!(klt["counted"].as_u64().unwrap() > 100);
}

#[test]
fn bench_reports_pairs_per_second() {
    let v = json(&["track", "bench", "--pairs", "10", "--json"]);
    assert!(v["pairs_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["points"], 400);
}

#[test]
fn bad_tracker_settings_fail_clearly() {
    let o = bin()
        .args(["track", "eval", "--window", "0", "--clips", "1"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("window"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn tracks_a_dataset_and_reimports_them_as_cotracker_output() {
    let dir = std::env::temp_dir().join(format!("reset-il-track-ds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = |args: &[&str]| bin().args(args).output().unwrap();
    gen_carrot_bowl(&dir, "2", "0");
    let human = dir.join("carrot_bowl/human");
    let h = human.to_str().unwrap();
    let o = run(&["track", h, "--method", "klt"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let klt = human.join("tracks/klt");
    assert!(klt.join("episode_000001.pred_tracks.npy").exists());
    // The files are CoTracker-shaped: importing them as CoTracker output reproduces them.
    let o = run(&[
        "track",
        h,
        "--method",
        "cotracker",
        "--import",
        klt.to_str().unwrap(),
        "--out",
        dir.join("again").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(klt.join("episode_000000.pred_tracks.npy")).unwrap(),
        std::fs::read(dir.join("again/episode_000000.pred_tracks.npy")).unwrap()
    );
    for name in ["viz.png", "viz.gif"] {
        let path = dir.join(name);
        let o = run(&[
            "track",
            "viz",
            h,
            "--episode",
            "1",
            "--tracks",
            "klt",
            "--out",
            path.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }
    let o = run(&[
        "track",
        "viz",
        h,
        "--episode",
        "0",
        "--tracks",
        "nope",
        "--out",
        "/tmp/x.png",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("pred_tracks.npy"));
    // The frame splitter finds carrot_bowl's one action in each video, inside the video.
    let o = run(&["track", "split", h, "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    let episodes = v["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2);
    for e in episodes {
        let actions = e["actions"].as_array().unwrap();
        assert_eq!(actions.len(), 1, "{e}");
        let (a, b) = (
            actions[0][0].as_u64().unwrap(),
            actions[0][1].as_u64().unwrap(),
        );
        assert!(a < b && b <= e["frames"].as_u64().unwrap(), "{e}");
        assert!(e["strokes"].as_array().unwrap().len() >= 2, "{e}");
    }
    assert_eq!(v["actions_total"], 2);
    // A directory that is not a dataset: one message naming it, said once.
    let o = run(&["track", "split", dir.join("nope").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("nope"), "{err}");
    assert_eq!(err.matches("not found").count(), 1, "{err}");
    let o = run(&["track", h, "--method", "gt"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("simulator"));
}

#[test]
fn labels_play_video_from_the_gripper_and_agrees_with_the_log() {
    let dir = std::env::temp_dir().join(format!("reset-il-track-label-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    gen_carrot_bowl(&dir, "0", "0.3");
    let v = json(&[
        "track",
        "label",
        dir.join("play").to_str().unwrap(),
        "--json",
    ]);
    let logged = v["log_primitives"].as_u64().unwrap();
    assert!(logged >= 3, "{v}");
    assert!(v["primitives_total"].as_u64().unwrap() >= logged - 1, "{v}");
    // H.264 blurs the fingers; the reader still agrees with the log on almost every clip.
    assert!(v["log_class_agreement"].as_f64().unwrap() >= 0.8, "{v}");
    assert!(v["log_median_pos_diff_cm"].as_f64().unwrap() < 1.0, "{v}");
    // The look it printed, given back as a file, reads the same; a bad one is refused.
    let look = dir.join("look.json");
    std::fs::write(&look, v["gripper_look"].to_string()).unwrap();
    let play = dir.join("play");
    let again = json(&[
        "track",
        "label",
        play.to_str().unwrap(),
        "--gripper",
        look.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(again["log_class_agreement"], v["log_class_agreement"]);
    let mut bad = v["gripper_look"].clone();
    bad["press_max_separation_px"] = serde_json::json!(99.0);
    std::fs::write(&look, bad.to_string()).unwrap();
    let o = bin()
        .args(["track", "label", play.to_str().unwrap(), "--gripper"])
        .arg(&look)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("look.json"), "{err}");
    let o = bin()
        .args(["track", "label", dir.join("nope").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("nope"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
