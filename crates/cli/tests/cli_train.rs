//! End-to-end tests of `reset-il train …`, `eval`, `rollout`, `policy bench` and `policy
//! serve` on tiny
//! configurations: a tiny dataset, a tiny encoder trained for a few steps, a few training steps
//! of each network; the reports carry the documented keys, the run directories hold a
//! checkpoint and metrics.json, and the controllers built from them run.

mod common;
use common::{bin, copy_dir, ok_json, run, s, tiny_encoder, tmp};

use std::path::{Path, PathBuf};

/// Generate `task`'s data into `data`: `demos` ID demos, `mix` test-mix demos, `human` videos
/// and `play` minutes of play.
fn gen_data(data: &Path, task: &str, demos: &str, mix: &str, human: &str, play: &str) {
    let gen = run(&[
        "data",
        "gen",
        "--out",
        s(data),
        "--tasks",
        task,
        "--demos",
        demos,
        "--mix-demos",
        mix,
        "--human",
        human,
        "--play-minutes",
        play,
    ]);
    assert!(
        gen.status.success(),
        "{}",
        String::from_utf8_lossy(&gen.stderr)
    );
}

/// Tiny data for `task` under `root/data` (3 ID demos, `mix` test-mix demos, `human` videos,
/// a minute of play) and a tiny encoder at `root/enc.safetensors`.
fn tiny_data_and_encoder(root: &Path, task: &str, mix: &str, human: &str) -> (PathBuf, PathBuf) {
    let data = root.join("data");
    gen_data(&data, task, "3", mix, human, "1");
    let enc = root.join("enc.safetensors");
    tiny_encoder(&enc);
    (data, enc)
}

#[test]
fn score_flow_and_reduction_train_end_to_end_on_tiny_data() {
    let root = tmp("e2e");
    let (data, enc) = tiny_data_and_encoder(&root, "carrot_bowl", "1", "5");
    let cache = root.join("cache");
    let runs = root.join("runs");
    let score_dir = runs.join("carrot_bowl").join("score");
    // `train NETWORK` on the tiny data into `out`, with `extra` flags.
    let run_train = |network: &str, out: &Path, extra: &[&str]| {
        let mut args = vec![
            "train",
            network,
            "--data",
            s(&data),
            "--out",
            s(out),
            "--encoder",
            s(&enc),
            "--cache",
            s(&cache),
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    // The same for carrot_bowl, its JSON report (the steps among `extra`).
    let train = |network: &str, out: &Path, extra: &[&str]| {
        let mut args = vec!["--task", "carrot_bowl", "--json"];
        args.extend_from_slice(extra);
        ok_json(&run_train(network, out, &args))
    };
    let r = train("score", &score_dir, &["--steps", "4"]);
    for key in ["auroc", "spearman", "threshold", "train_seconds"] {
        assert!(r[key].is_number(), "{key} missing in {r}");
    }
    let auroc = r["auroc"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&auroc));
    // By default (the paper's) the anchors are only judged: all 3 demos' first frames, against
    // the first frame of each held-out video (1 of 5); the scores are listed.
    assert_eq!(r["anchors_learned"], 0, "{r}");
    assert_eq!(r["anchor_states"], 3, "{r}");
    assert_eq!(r["anchor_scores"].as_array().map(Vec::len), Some(3), "{r}");
    assert_eq!(r["held_out_videos"], 1, "{r}");
    assert_eq!(r["held_out_start_scores"].as_array().map(Vec::len), Some(1));
    // Scoring the saved network afterwards on the same data: every video (5) and every demo,
    // whose first frames score as training scored them, against the stored threshold.
    let score_eval = |task: &str, dir: &Path| {
        run(&[
            "train",
            "score-eval",
            "--task",
            task,
            "--run",
            s(dir),
            "--data",
            s(&data),
            "--encoder",
            s(&enc),
            "--cache",
            s(&cache),
            "--json",
        ])
    };
    let e = ok_json(&score_eval("carrot_bowl", &score_dir));
    assert_eq!(e["eval_videos"], 5, "{e}");
    assert_eq!(
        e["eval_spearman_per_video"].as_array().map(Vec::len),
        Some(5)
    );
    // Each video's frame scores, in order: the first is its start score.
    let frames = e["eval_frame_scores"].as_array().unwrap();
    assert_eq!(frames.len(), 5, "{e}");
    for (video, start) in frames
        .iter()
        .zip(e["eval_start_scores"].as_array().unwrap())
    {
        let video = video.as_array().unwrap();
        assert!(video.len() > 1, "{e}");
        assert_eq!(&video[0], start, "{e}");
    }
    assert_eq!(e["eval_anchor_states"], 3, "{e}");
    assert_eq!(e["threshold"], r["threshold"], "{e} vs {r}");
    let (trained, evaluated) = (
        r["anchor_scores"].as_array().unwrap(),
        e["eval_anchor_scores"].as_array().unwrap(),
    );
    for (a, b) in trained.iter().zip(evaluated) {
        assert!(
            (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-5,
            "{a} vs {b}"
        );
    }
    for key in ["eval_spearman", "eval_auroc", "eval_starts_above_threshold"] {
        assert!(e[key].is_number(), "{key} missing in {e}");
    }
    // Another task's network, or none: one error naming the directory.
    for (task, dir) in [
        ("serve", score_dir.clone()),
        ("carrot_bowl", root.join("no-score")),
    ] {
        let o = score_eval(task, &dir);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(s(&dir)), "{err}");
    }
    // A data root without the task's videos: one error naming the directory it looked in.
    let empty = root.join("no-data");
    let o = run(&[
        "train",
        "score-eval",
        "--task",
        "carrot_bowl",
        "--run",
        s(&score_dir),
        "--data",
        s(&empty),
        "--encoder",
        s(&enc),
        "--cache",
        s(&cache),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let human = empty.join("carrot_bowl").join("human");
    assert!(err.contains(s(&human)), "{err}");
    // --learn-anchors: 2 of the 3 are learned; the held-out anchors are the third demo and the
    // held-out video's last frame.
    let learned = train(
        "score",
        &root.join("score-anchors"),
        &["--steps", "4", "--learn-anchors"],
    );
    // A config file's fields over the preset's, kept in the run's config.
    let narrow = root.join("narrow.toml");
    std::fs::write(&narrow, "d_model = 16\nn_heads = 2\n").unwrap();
    let narrow_dir = root.join("score-narrow");
    train(
        "score",
        &narrow_dir,
        &["--steps", "2", "--config", s(&narrow)],
    );
    let state: serde_json::Value = serde_json::from_slice(
        &std::fs::read(narrow_dir.join("ckpt-00000002").join("state.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        (&state["config"]["d_model"], &state["config"]["n_heads"]),
        (&serde_json::json!(16), &serde_json::json!(2)),
        "{state}"
    );
    assert_eq!(learned["anchors_learned"], 2, "{learned}");
    assert_eq!(learned["anchor_states"], 2, "{learned}");
    assert!(score_dir.join("metrics.json").exists());
    assert!(
        score_dir.join("latest").exists(),
        "a checkpoint was written"
    );
    let flow_dir = runs.join("carrot_bowl").join("flow");
    let r = train(
        "flow",
        &flow_dir,
        &[
            "--steps",
            "3",
            "--batch",
            "4",
            "--eval-data",
            s(&data),
            "--group-places",
            "2",
        ],
    );
    // With the group head choosing between two places (which implies the head), which the
    // controllers below load like any other generator.
    assert_eq!(r["group_head"], true, "{r}");
    assert_eq!(r["group_places"], 2, "{r}");
    assert_eq!(r["group_sharpness"], 4.0, "{r}");
    // Each scored action names its video and where its moved points start and end.
    let per_action = r["eval_per_action"].as_array().expect("eval_per_action");
    assert!(!per_action.is_empty(), "{r}");
    assert!(per_action.len() as u64 <= r["eval_actions"].as_u64().unwrap());
    for a in per_action {
        assert!(a["episode"].is_u64() && a["end_err_cm"].is_number(), "{a}");
        assert_eq!(a["pred_end_px"].as_array().map(Vec::len), Some(2), "{a}");
    }
    for key in [
        "end_within_2cm",
        "right_object",
        "train_seconds",
        "eval_end_within_2cm",
        "eval_right_object",
    ] {
        assert!(r[key].is_number(), "{key} missing in {r}");
    }
    assert!(r["eval_actions"].as_u64().unwrap() > 0, "{r}");
    assert!(flow_dir.join("latest").exists());
    // Scoring the saved run afterwards gives the figures training reported.
    let e = ok_json(&run(&[
        "train",
        "flow-eval",
        "--task",
        "carrot_bowl",
        "--run",
        s(&flow_dir),
        "--data",
        s(&data),
        "--encoder",
        s(&enc),
        "--cache",
        s(&cache),
        "--json",
    ]));
    for key in [
        "eval_end_within_2cm",
        "eval_right_object",
        "eval_mse_px2",
        "eval_actions",
        "eval_per_action",
    ] {
        assert_eq!(e[key], r[key], "{key}: {e} vs {r}");
    }
    // Trained on shifted copies too: the report says so, and the held-out drawings are
    // named by action (not by shifted copy).
    let shifted_dir = root.join("flow-shift");
    let r = train(
        "flow",
        &shifted_dir,
        &["--steps", "2", "--batch", "4", "--shift", "1", "--viz"],
    );
    assert_eq!(r["shift"], 1, "{r}");
    assert_eq!(r["group_head"], false, "{r}");
    let actions = r["train_actions"].as_u64().unwrap() + r["held_out_actions"].as_u64().unwrap();
    let drawn: Vec<u64> = std::fs::read_dir(shifted_dir.join("viz"))
        .expect("viz written")
        .map(|e| {
            let name = e.expect("entry").file_name().to_string_lossy().into_owned();
            name.trim_start_matches("action-")
                .trim_end_matches(".png")
                .parse()
                .expect("action-K.png")
        })
        .collect();
    assert_eq!(drawn.len() as u64, r["held_out_actions"].as_u64().unwrap());
    assert!(drawn.iter().all(|&k| k < actions), "{drawn:?} of {actions}");
    // A run of another task, or no run at all: one error naming the directory.
    for (task, dir) in [
        ("serve", flow_dir.clone()),
        ("carrot_bowl", root.join("nope")),
    ] {
        let o = run(&[
            "train",
            "flow-eval",
            "--task",
            task,
            "--run",
            s(&dir),
            "--data",
            s(&data),
            "--encoder",
            s(&enc),
        ]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(s(&dir)), "{err}");
    }
    assert!(
        score_dir.join("loss.png").exists(),
        "a loss curve was drawn"
    );
    let reduction = |out: &Path, extra: &[&str]| run_train("reduction", out, extra);
    let red_dir = runs.join("reduction");
    let r = ok_json(&reduction(
        &red_dir,
        &["--steps", "4", "--batch", "8", "--json"],
    ));
    for key in ["class_acc", "pos_err_cm", "train_seconds"] {
        assert!(r[key].is_number(), "{key} missing in {r}");
    }
    // The confusion matrix counts every held-out clip once, and its diagonal is the accuracy.
    let confusion = r["class_confusion"].as_object().expect("class_confusion");
    let classes = ["push_pull", "pick_place", "rotate"];
    let (mut total, mut diagonal) = (0u64, 0u64);
    for truth in classes {
        for predicted in classes {
            let n = confusion[truth][predicted].as_u64().expect("a count");
            total += n;
            diagonal += if truth == predicted { n } else { 0 };
        }
    }
    assert_eq!(total, r["held_out_clips"].as_u64().unwrap(), "{r}");
    let acc = r["class_acc"].as_f64().unwrap();
    assert!((acc - diagonal as f64 / total as f64).abs() < 1e-12, "{r}");
    // Every clip off the diagonal is listed, with the class it was taken for.
    let mistaken = r["held_out_mistaken"]
        .as_array()
        .expect("held_out_mistaken");
    assert_eq!(mistaken.len() as u64, total - diagonal, "{r}");
    for m in mistaken {
        assert_ne!(m["truth"], m["predicted"], "{m}");
        assert!(m["episode"].is_u64() && m["frames"].is_array(), "{m}");
    }
    assert!(red_dir.join("latest").exists());
    assert_eq!(r["play_labels"], "log");
    // Labels read from the gripper in the video instead of the log: about as many clips,
    // and they name the primitives the play agent ran.
    let video_dir = runs.join("reduction-video");
    let v = ok_json(&reduction(
        &video_dir,
        &[
            "--steps",
            "4",
            "--batch",
            "8",
            "--play-labels",
            "video",
            "--json",
        ],
    ));
    assert_eq!(v["play_labels"], "video");
    let (logged, read) = (
        r["labelled_clips"].as_u64().unwrap(),
        v["labelled_clips"].as_u64().unwrap(),
    );
    assert!(
        read + 2 >= logged && read <= logged + 2,
        "{logged} vs {read}"
    );
    assert!(
        v["labels_agree_with_executed"].as_f64().unwrap() >= 0.8,
        "{v}"
    );
    // A gripper look describes video: with the log's labels it is refused, and a missing
    // look file is named.
    let o = reduction(&video_dir, &["--gripper", "look.json"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--play-labels video"),
        "{err}"
    );
    let o = reduction(
        &video_dir,
        &[
            "--play-labels",
            "video",
            "--gripper",
            "/nonexistent/look.json",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("/nonexistent/look.json"),
        "{err}"
    );
    let naive_dir = runs.join("carrot_bowl").join("naive");
    let r = train("naive", &naive_dir, &["--steps", "3", "--batch", "4"]);
    for key in ["class_acc", "pos_err_cm", "train_seconds"] {
        assert!(r[key].is_number(), "{key} missing in {r}");
    }
    // The controllers run from those runs (rearrangement only: no base policy trained here).
    let common = [
        "--task",
        "carrot_bowl",
        "--runs",
        s(&runs),
        "--encoder",
        s(&enc),
        "--no-base",
    ];
    for method in ["reset", "reset-naive"] {
        let mut args = vec![
            "eval", "--method", method, "--set", "test", "--limit", "2", "--json",
        ];
        args.extend(common);
        let r = ok_json(&run(&args));
        assert_eq!(r["n"], 2, "{r}");
        // No base policy, so nothing was sampled.
        assert!(r["noise_scale"].is_null(), "{r}");
        let ci = r["ci95"].as_array().expect("ci95 is [lo, hi]");
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        let sr = r["success"].as_f64().unwrap();
        assert!(lo <= sr && sr <= hi, "{r}");
    }
    // A second generator from another seed (`flow-2`) joins the first as a turn member; one
    // that is no flow generator is refused naming its directory.
    let member = runs.join("carrot_bowl").join("flow-2");
    train(
        "flow",
        &member,
        &[
            "--steps",
            "3",
            "--batch",
            "4",
            "--group-places",
            "2",
            "--seed",
            "1",
        ],
    );
    let eval_reset = || {
        let mut args = vec![
            "eval", "--method", "reset", "--set", "test", "--limit", "2", "--json",
        ];
        args.extend(common);
        run(&args)
    };
    assert_eq!(ok_json(&eval_reset())["n"], 2);
    let not_a_generator = runs.join("carrot_bowl").join("flow-3");
    copy_dir(&naive_dir, &not_a_generator);
    let o = eval_reset();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains(s(&not_a_generator)),
        "{err}"
    );
    std::fs::remove_dir_all(&not_a_generator).expect("removed");
    // `--threshold` replaces the stored Ĉ: above every score, nothing is rearranged.
    let mut args = vec![
        "eval",
        "--method",
        "reset",
        "--set",
        "test",
        "--limit",
        "2",
        "--json",
        "--threshold",
        "1e9",
    ];
    args.extend(common);
    let r = ok_json(&run(&args));
    assert_eq!(r["mean_primitives"].as_f64(), Some(0.0), "{r}");
    // Only the ReSET controllers have a threshold, and it must be a number.
    for (method, value, why) in [
        ("dp", "2", "only the ReSET controllers"),
        ("reset", "NaN", "not a finite score"),
    ] {
        let mut args = vec!["eval", "--method", method, "--threshold", value];
        args.extend(common);
        let o = run(&args);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--threshold") && err.contains(why), "{err}");
    }
    // A turn gain must be a positive factor, for ReSET, on turns read from the flow.
    for (method, value, extra, why) in [
        ("reset", "0", None, "not a positive finite factor"),
        ("reset", "NaN", None, "not a positive finite factor"),
        ("dp", "0.95", None, "only ReSET reads turns"),
        ("reset-naive", "0.95", None, "only ReSET reads turns"),
        ("reset", "0.95", Some("network"), "--grounding network"),
    ] {
        let mut args = vec!["eval", "--method", method, "--turn-gain", value];
        if let Some(g) = extra {
            args.extend(["--grounding", g]);
        }
        args.extend(common);
        let o = run(&args);
        assert!(!o.status.success(), "{method} {value} {extra:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--turn-gain") && err.contains(why), "{err}");
    }
    let gif = root.join("roll.gif");
    let sheet = root.join("roll.png");
    let mut args = vec![
        "rollout",
        "--method",
        "reset",
        "--gif",
        s(&gif),
        "--sheet",
        s(&sheet),
        "--json",
    ];
    args.extend(common);
    let r = ok_json(&run(&args));
    assert!(r["steps"].is_number(), "{r}");
    assert!(std::fs::metadata(&gif)
        .map(|m| m.len() > 0)
        .unwrap_or(false));
    assert!(sheet.exists());
    let mut args = vec![
        "policy",
        "bench",
        "--method",
        "reset",
        "--repeats",
        "2",
        "--json",
    ];
    args.extend(common);
    let r = ok_json(&run(&args));
    assert!(r["median_ms"].as_f64().unwrap() > 0.0, "{r}");
    // The host reference timed in the same run, and the decision as a multiple of it.
    let reference = r["host_reference_ms"].as_f64().unwrap();
    assert!(reference > 0.0, "{r}");
    let ratio = r["median_per_reference"].as_f64().unwrap();
    assert!(
        (ratio - r["median_ms"].as_f64().unwrap() / reference).abs() < 1e-9,
        "{r}"
    );
    // A method whose run is missing: one error naming the run directory.
    let o = run(&[
        "eval",
        "--method",
        "dp",
        "--task",
        "carrot_bowl",
        "--runs",
        s(&runs),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("carrot_bowl") && err.contains("dp"), "{err}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn the_multi_task_score_network_is_conditioned_on_the_instruction() {
    // serve's videos carry two instructions: the score network learns one embedding each,
    // stores the texts with its checkpoint, and the controller built from it scores with them.
    let root = tmp("serve");
    let (data, enc) = tiny_data_and_encoder(&root, "serve", "0", "6");
    let cache = root.join("cache");
    let runs = root.join("runs");
    let train = |what: &str, dir: &Path, task: Option<&str>| {
        let mut args = vec!["train", what, "--data", s(&data), "--out", s(dir)];
        if let Some(t) = task {
            args.extend(["--task", t]);
        }
        args.extend(["--encoder", s(&enc), "--cache", s(&cache), "--steps", "3"]);
        args.extend(["--batch", "4", "--json"]);
        ok_json(&run(&args))
    };
    let score_dir = runs.join("serve").join("score");
    let r = train("score", &score_dir, Some("serve"));
    assert_eq!(r["instructions"], 2, "{r}");
    let latest = std::fs::read_to_string(score_dir.join("latest")).expect("latest");
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(score_dir.join(latest.trim()).join("state.json"))
            .expect("state.json"),
    )
    .expect("state is JSON");
    assert_eq!(state["config"]["n_instructions"], 2, "{state}");
    let texts = state["state"]["instructions"].as_array().expect("texts");
    assert!(
        texts.iter().any(|t| t == "serve burger") && texts.iter().any(|t| t == "serve banana"),
        "{state}"
    );
    train("flow", &runs.join("serve").join("flow"), Some("serve"));
    train("reduction", &runs.join("reduction"), None);
    let r = ok_json(&run(&[
        "eval",
        "--method",
        "reset",
        "--task",
        "serve",
        "--runs",
        s(&runs),
        "--encoder",
        s(&enc),
        "--no-base",
        "--limit",
        "2",
        "--json",
    ]));
    assert_eq!(r["n"], 2, "{r}");
    // Anchor states whose instruction no human video has (carrot_bowl's demos under serve):
    // one error naming the demos' directory and the instruction, and no run left behind.
    gen_data(&data, "carrot_bowl", "1", "0", "1", "0");
    let mixed = root.join("mixed");
    copy_dir(
        &data.join("serve").join("human"),
        &mixed.join("serve").join("human"),
    );
    let demos = mixed.join("serve").join("demos_id");
    copy_dir(&data.join("carrot_bowl").join("demos_id"), &demos);
    let bad_run = root.join("bad-score");
    // `train WHAT --task serve` on the data root `data`, which must fail: its stderr.
    let refused = |what: &str, data: &Path, out: &Path| {
        let o = run(&[
            "train",
            what,
            "--data",
            s(data),
            "--task",
            "serve",
            "--out",
            s(out),
            "--encoder",
            s(&enc),
            "--cache",
            s(&cache),
            "--steps",
            "2",
        ]);
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = refused("score", &mixed, &bad_run);
    assert!(
        err.contains(s(&demos)) && err.contains("which no human video of serve has"),
        "{err}"
    );
    assert!(!bad_run.join("latest").exists(), "no run left behind");
    // Another task's videos in serve's directory: refused, naming the directory, the
    // instruction and serve's own.
    let foreign = root.join("foreign");
    let human = foreign.join("serve").join("human");
    copy_dir(&data.join("carrot_bowl").join("human"), &human);
    let flow_out = root.join("foreign-flow");
    let err = refused("flow", &foreign, &flow_out);
    assert!(
        err.contains(s(&human))
            && err.contains("put the carrot in the bowl")
            && err.contains("serve burger; serve banana"),
        "{err}"
    );
    assert!(!flow_out.exists(), "no run left behind");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn unknown_methods_and_bad_shards_list_what_is_valid() {
    let o = run(&["eval", "--method", "pi0", "--task", "carrot_bowl"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    for m in ["reset", "reset-naive", "dp", "dynamics-dp", "flow-matching"] {
        assert!(err.contains(m), "{err}");
    }
    let o = run(&[
        "bench",
        "--methods",
        "reset,nope",
        "--out",
        "/nonexistent/x",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"));
    let o = run(&["bench", "--shard", "3/2", "--out", "/nonexistent/x"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("3/2"));
    // A group head with no place to choose is refused before anything is read.
    let o = run(&[
        "train",
        "flow",
        "--task",
        "serve",
        "--group-places",
        "0",
        "--out",
        "/nonexistent/x",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--group-places") && err.contains("1..=16"),
        "{err}"
    );
}

#[test]
fn missing_data_is_one_clear_error() {
    let root = tmp("missing");
    let o = run(&[
        "train",
        "score",
        "--data",
        s(&root),
        "--task",
        "carrot_bowl",
        "--out",
        s(&root.join("run")),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no human videos") && err.contains("carrot_bowl"),
        "{err}"
    );
    let o = run(&["train", "score", "--task", "nope", "--out", s(&root)]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"));
    // A bad option of `train COMMAND` is refused before any work: one message, no output.
    // (`command` may carry options of its own: "flow --preset paper".)
    let refused = |command: &str, option: &str, value: &str| {
        let run_dir = root.join("run");
        let mut args = vec!["train"];
        args.extend(command.split(' '));
        args.extend([
            "--task",
            "carrot_bowl",
            option,
            value,
            "--data",
            s(&root),
            "--out",
            s(&run_dir),
        ]);
        let o = run(&args);
        assert!(!o.status.success());
        assert!(!run_dir.exists(), "no partial output");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    // A view count a video does not have.
    let err = refused("flow", "--views", "9");
    assert!(err.contains("--views 9") && err.contains("1 to 8"), "{err}");
    // A shift past a quarter of the grid.
    let err = refused("flow", "--shift", "6");
    assert!(
        err.contains("--shift 6") && err.contains("at most 5"),
        "{err}"
    );
    // UNet widths that GroupNorm cannot split, refused before any data is read.
    let err = refused("dp", "--unet-widths", "60,128");
    assert!(
        err.contains("--unet-widths") && err.contains("[60, 128]") && err.contains("groups 8"),
        "{err}"
    );
    // A sampling-noise scale that is not a standard deviation, refused before training.
    let err = refused("dp", "--noise-scales", "1,-0.5");
    assert!(
        err.contains("--noise-scales") && err.contains("-0.5"),
        "{err}"
    );
    // A network config file that names no field of the network, one that sets what the data
    // decides, one that is missing: each refused before any data is read, naming the file.
    let toml = |name: &str, text: &str| {
        std::fs::create_dir_all(&root).unwrap();
        let p = root.join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let typo = toml("typo.toml", "d_modle = 64\n");
    for command in ["score", "flow", "naive"] {
        let err = refused(command, "--config", s(&typo));
        assert!(
            err.contains("typo.toml")
                && err.contains("`d_modle` is not a")
                && err.contains("d_model"),
            "{command}: {err}"
        );
    }
    let channels = toml("channels.toml", "channels = 3\n");
    let err = refused("score", "--config", s(&channels));
    assert!(
        err.contains("channels.toml") && err.contains("set from the data"),
        "{err}"
    );
    // The flow generator's query grid is the encoder's; its tokens must tile it.
    let grid = toml("grid.toml", "grid = 16\n");
    let err = refused("flow", "--config", s(&grid));
    assert!(err.contains("`grid` is set from the data"), "{err}");
    let group = toml("group.toml", "group = 3\n");
    let err = refused("flow", "--config", s(&group));
    assert!(
        err.contains("group.toml") && err.contains("group 3 does not divide"),
        "{err}"
    );
    let err = refused("score", "--config", s(&root.join("absent.toml")));
    assert!(err.contains("absent.toml"), "{err}");
    // The authors' flow generator has no group head to move an object as one.
    let err = refused("flow --preset paper", "--group-places", "2");
    assert!(err.contains("group head"), "{err}");
}

#[test]
fn a_diffusion_policy_on_encoder_features_trains_and_evaluates() {
    let root = tmp("dp-features");
    let (data, enc) = tiny_data_and_encoder(&root, "carrot_bowl", "0", "1");
    let runs = root.join("runs");
    let dir = runs.join("carrot_bowl").join("dp");
    let r = ok_json(&run(&[
        "train",
        "dp",
        "--task",
        "carrot_bowl",
        "--data",
        s(&data),
        "--out",
        s(&dir),
        "--preset",
        "cpu-features",
        "--encoder",
        s(&enc),
        "--steps",
        "2",
        "--batch",
        "4",
        "--noise-scales",
        "1,0.5",
        "--select-episodes",
        "2",
        "--json",
    ]));
    assert_eq!(r["config"]["vision"]["kind"], "encoder_features", "{r}");
    assert_eq!(r["config"]["vision"]["grid"], 20, "{r}");
    assert!(dir.join("metrics.json").is_file());
    // The sampling noise scale was chosen from the two on two validation episodes each and
    // stored with the checkpoint, where the runner reads it.
    let trials = r["noise_scale_selection"]["trials"]
        .as_array()
        .expect("trials");
    assert_eq!(trials.len(), 2, "{r}");
    // The first scale runs both; the second stops once it cannot beat the first.
    assert_eq!(trials[0]["episodes"], 2, "{r}");
    assert!(
        trials
            .iter()
            .all(|t| t["episodes"] == 2 || t["stopped_early"] == true),
        "{r}"
    );
    let chosen = r["noise_scale"].as_f64().expect("chosen");
    assert!(chosen == 1.0 || chosen == 0.5, "{r}");
    let latest = std::fs::read_to_string(dir.join("latest")).expect("latest");
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(latest.trim()).join("state.json")).expect("state"),
    )
    .expect("state is JSON");
    assert_eq!(
        state["state"]["noise_scale"].as_f64(),
        Some(chosen),
        "{state}"
    );
    // Evaluated with the encoder named, and without (the default path does not exist here,
    // so the one it was trained with): the same episode, the same outcome.
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--method",
            "dp",
            "--task",
            "carrot_bowl",
            "--runs",
            s(&runs),
            "--starts",
            "id",
            "--set",
            "test",
            "--limit",
            "1",
            "--json",
        ];
        args.extend_from_slice(extra);
        ok_json(&run(&args))
    };
    let named = eval(&["--encoder", s(&enc)]);
    assert_eq!(named["n"], 1, "{named}");
    // The evaluation reports the scale the checkpoint sampled with.
    assert_eq!(named["noise_scale"].as_f64(), Some(chosen), "{named}");
    let recorded = eval(&[]);
    assert_eq!(named["success"], recorded["success"]);
    assert_eq!(named["mean_steps"], recorded["mean_steps"]);
    // Served to a control loop: a frame rendered by the simulator, a reset, two steps and a
    // request naming a missing file; the same requests again give the same commands.
    // carrot_bowl's seed-3 start drawn into `out`, with more arguments.
    let render = |out: &Path, extra: &[&str]| {
        let mut args = vec!["sim", "render", "--task", "carrot_bowl", "--seed", "3"];
        args.extend_from_slice(extra);
        args.extend(["--out", s(out)]);
        let rendered = run(&args);
        assert!(rendered.status.success(), "{rendered:?}");
    };
    let frame = root.join("frame.png");
    render(&frame, &[]);
    let missing = root.join("no-frame.png");
    let requests = format!(
        "{{\"reset\": {{\"seed\": 5}}}}\n\
         {{\"act\": {{\"image\": \"{f}\", \"state\": [0, -0.25, 0, 0, 0]}}}}\n\
         {{\"act\": {{\"image\": \"{f}\", \"state\": [0, -0.25, 0, 0, 0]}}}}\n\
         {{\"act\": {{\"image\": \"{m}\", \"state\": [0, -0.25, 0, 0, 0]}}}}\n",
        f = s(&frame),
        m = s(&missing),
    );
    let serve = || {
        let mut child = bin()
            .args(["policy", "serve", "--method", "dp", "--task", "carrot_bowl"])
            .args(["--runs", s(&runs), "--encoder", s(&enc)])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("binary runs");
        use std::io::Write;
        child
            .stdin
            .take()
            .expect("stdin")
            .write_all(requests.as_bytes())
            .expect("requests written");
        let out = child
            .wait_with_output()
            .expect("server ends at end of input");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).expect("utf-8 replies")
    };
    let replies = serve();
    let lines: Vec<serde_json::Value> = replies
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON reply per line"))
        .collect();
    assert_eq!(lines.len(), 4, "{replies}");
    assert_eq!(lines[0]["reset"]["method"], "dp", "{replies}");
    for (step, reply) in lines[1..3].iter().enumerate() {
        assert_eq!(reply["step"], step, "{reply}");
        let command = &reply["command"];
        assert_eq!(command["kind"], "action", "{reply}");
        for key in ["x", "y", "theta"] {
            assert!(command[key].as_f64().is_some_and(f64::is_finite), "{reply}");
        }
    }
    let error = lines[3]["error"].as_str().expect("an error reply");
    assert!(error.contains(s(&missing)), "{error}");
    assert_eq!(serve(), replies, "the same requests gave other commands");
    // A camera calibration: the scene drawn as that camera sees it (its frame size), and the
    // policy's first decisions compared with and without it on two starts.
    let camera = root.join("camera.json");
    std::fs::write(
        &camera,
        r#"{"image_width": 320, "image_height": 240,
            "table_corners_px": [[70, 30], [260, 20], [300, 220], [30, 210]]}"#,
    )
    .expect("calibration written");
    let seen = root.join("seen.png");
    render(&seen, &["--camera", s(&camera)]);
    let png = std::fs::read(&seen).expect("camera frame written");
    // The PNG header's width and height (IHDR, big-endian, bytes 16..24).
    assert_eq!(&png[16..24], &[0, 0, 1, 64, 0, 0, 0, 240]);
    // `policy SUB` of the tiny DP with a camera calibration, and more arguments.
    let with_camera = |sub: &str, camera: &Path, extra: &[&str]| {
        let mut args = vec!["policy", sub, "--method", "dp", "--task", "carrot_bowl"];
        args.extend([
            "--runs",
            s(&runs),
            "--encoder",
            s(&enc),
            "--camera",
            s(camera),
        ]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let check = ok_json(&with_camera(
        "camera-check",
        &camera,
        &["--starts", "2", "--json"],
    ));
    assert_eq!(check["starts"], 2, "{check}");
    assert_eq!(
        check["decisions"].as_array().map(Vec::len),
        Some(2),
        "{check}"
    );
    assert!(
        check["same_kind"].as_u64().is_some_and(|n| n <= 2),
        "{check}"
    );
    for d in check["decisions"].as_array().unwrap() {
        assert_eq!(d["direct"]["kind"], "action", "{d}");
        assert_eq!(d["through_camera"]["kind"], "action", "{d}");
    }
    // A calibration whose corners lie on one line: one error naming the file.
    let line = root.join("line.json");
    std::fs::write(
        &line,
        r#"{"image_width": 4, "image_height": 4, "table_corners_px": [[0, 0], [1, 1], [2, 2], [0, 3]]}"#,
    )
    .expect("calibration written");
    let o = with_camera("serve", &line, &[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(s(&line)) && err.contains("one line"), "{err}");
    // A robot frame of two numbers: one error saying what it wants.
    let o = run(&[
        "policy",
        "serve",
        "--method",
        "dp",
        "--task",
        "carrot_bowl",
        "--runs",
        s(&runs),
        "--encoder",
        s(&enc),
        "--table-in-robot",
        "0.5,0",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--table-in-robot") && err.contains("x,y,theta"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
