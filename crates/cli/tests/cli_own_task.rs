//! End to end: a task of one's own, which the simulator does not know. A lab's data root holds
//! `NAME/human` (human videos) and `NAME/demos_id` (its demos) as LeRobot datasets; here they
//! are a tiny generated carrot_bowl's, filmed through a skewed camera and rectified back
//! (`data rectify`) under another name. The networks and the base
//! policy train on it by name (`--task NAME`, Lucas–Kanade tracks since a lab's videos carry no
//! object states), `policy serve` drives them with the instructions stored at training, and
//! the commands that need simulated episodes refuse the task with one clear error.

mod common;
use common::{bin, copy_dir, failed, ok_json, run, s, tiny_encoder};

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;

const TASK: &str = "lab_cups";

/// The lab's camera: 320×240, the table skewed in its view.
const CAMERA: &str = r#"{"image_width": 320, "image_height": 240,
    "table_corners_px": [[70, 30], [260, 20], [300, 220], [30, 210]]}"#;

/// `--task TASK` with a few tiny steps, and `extra`.
fn own<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    [&["--task", TASK, "--steps", "3", "--batch", "4"], extra].concat()
}

/// The lab's data root (`NAME/human`, `NAME/demos_id`, rectified from its camera's view; the
/// calibration at `root/camera.json`), the simulator's data (its `play` is task-agnostic, as a
/// lab's play would be) and a tiny encoder.
fn lab_data(root: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let sim = root.join("sim-data");
    let gen = run(&[
        "data",
        "gen",
        "--out",
        s(&sim),
        "--tasks",
        "carrot_bowl",
        "--demos",
        "3",
        "--mix-demos",
        "0",
        "--human",
        "5",
        "--play-minutes",
        "1",
    ]);
    assert!(
        gen.status.success(),
        "{}",
        String::from_utf8_lossy(&gen.stderr)
    );
    // The lab films with its own camera: the videos as that camera sees the table, then
    // rectified onto the table's view (`data rectify`), as a lab would prepare its data.
    let camera = root.join("camera.json");
    std::fs::write(&camera, CAMERA).expect("calibration written");
    let lab = root.join("lab-data");
    for part in ["human", "demos_id"] {
        let filmed = root.join("filmed").join(part);
        let through = |from: &Path, to: &Path, extra: &[&str]| {
            let mut args = vec!["data", "rectify", s(from), "--out", s(to)];
            args.extend(["--camera", s(&camera), "--json"]);
            args.extend_from_slice(extra);
            ok_json(&run(&args))
        };
        through(
            &sim.join("carrot_bowl").join(part),
            &filmed,
            &["--to-camera"],
        );
        let r = through(&filmed, &lab.join(TASK).join(part), &[]);
        assert_eq!(r["frame_size"], serde_json::json!([224, 224]), "{r}");
    }
    let enc = root.join("enc.safetensors");
    tiny_encoder(&enc);
    (lab, sim, enc)
}

#[test]
fn a_task_of_ones_own_trains_by_name_and_is_served_with_its_own_instructions() {
    let root = std::env::temp_dir().join(format!("reset-il-own-task-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let (lab, sim, enc) = lab_data(&root);
    let (cache, runs) = (root.join("cache"), root.join("runs"));
    let train = |network: &str, data: &Path, out: &Path, extra: &[&str]| {
        let mut args = vec!["train", network, "--data", s(data), "--out", s(out)];
        args.extend(["--encoder", s(&enc), "--cache", s(&cache), "--json"]);
        args.extend_from_slice(extra);
        run(&args)
    };

    // `policy serve` of the runs, given no requests: it loads the networks and ends.
    let serve_no_requests = || {
        bin()
            .args(["policy", "serve", "--method", "reset", "--task", TASK])
            .args(["--runs", s(&runs), "--encoder", s(&enc)])
            .stdin(Stdio::null())
            .output()
            .expect("binary runs")
    };

    let score_dir = runs.join(TASK).join("score");
    let r = ok_json(&train("score", &lab, &score_dir, &own(&[])));
    assert_eq!(r["task"], TASK, "{r}");
    assert!(r["auroc"].is_number() && r["threshold"].is_number(), "{r}");
    // The checkpoint names the task and keeps the instruction list of its videos.
    let latest = std::fs::read_to_string(score_dir.join("latest")).expect("latest");
    let state: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(score_dir.join(latest.trim()).join("state.json"))
            .expect("state.json"),
    )
    .expect("state is JSON");
    assert_eq!(state["state"]["task"], TASK, "{state}");
    let instructions = state["state"]["task_instructions"].clone();
    assert_eq!(
        instructions,
        serde_json::json!(["put the carrot in the bowl"]),
        "{state}"
    );

    // A lab's videos carry no simulated object states (`sim.objects`, the default tracks),
    // so its flows are tracked from the pixels.
    let flow_dir = runs.join(TASK).join("flow");
    let r = ok_json(&train("flow", &lab, &flow_dir, &own(&["--tracks", "klt"])));
    assert_eq!(r["task"], TASK, "{r}");
    assert!(r["end_within_2cm"].is_number(), "{r}");
    let r = ok_json(&train(
        "reduction",
        &sim,
        &runs.join("reduction"),
        &["--steps", "3", "--batch", "4"],
    ));
    assert!(r["class_acc"].is_number(), "{r}");

    // The base policy: no noise-scale selection by default (it runs simulated rollouts),
    // and asking for one is refused before anything is trained.
    let dp_dir = runs.join(TASK).join("dp");
    let dp = |extra: &[&str]| {
        let mut args = vec!["train", "dp", "--task", TASK, "--data", s(&lab)];
        args.extend([
            "--out",
            s(&dp_dir),
            "--steps",
            "2",
            "--batch",
            "4",
            "--json",
        ]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let err = failed(&dp(&["--select-episodes", "2"]));
    assert!(
        err.contains("--select-episodes 2") && err.contains(TASK) && err.contains("simulator"),
        "{err}"
    );
    assert!(!dp_dir.exists(), "a refused run left {}", dp_dir.display());
    let r = ok_json(&dp(&[]));
    assert_eq!(r["task"], TASK, "{r}");
    assert!(r.get("noise_scale_selection").is_none(), "{r}");

    // Served with the camera's own frames: the reset lists the stored instructions, and a
    // frame gets a command.
    let frame = root.join("frame.png");
    let camera = root.join("camera.json");
    let rendered = run(&[
        "sim",
        "render",
        "--task",
        "carrot_bowl",
        "--seed",
        "3",
        "--camera",
        s(&camera),
        "--out",
        s(&frame),
    ]);
    assert!(rendered.status.success(), "{rendered:?}");
    let requests = format!(
        "{{\"reset\": {{\"instruction\": \"put the carrot in the bowl\"}}}}\n\
         {{\"act\": {{\"image\": \"{f}\", \"state\": [0, -0.25, 0, 0, 0]}}}}\n\
         {{\"reset\": {{\"instruction\": 1}}}}\n",
        f = s(&frame),
    );
    let mut child = bin()
        .args(["policy", "serve", "--method", "reset", "--task", TASK])
        .args([
            "--runs",
            s(&runs),
            "--encoder",
            s(&enc),
            "--camera",
            s(&camera),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("binary runs");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(requests.as_bytes())
        .expect("requests written");
    let out = child.wait_with_output().expect("server ends");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let replies: Vec<serde_json::Value> = String::from_utf8(out.stdout)
        .expect("utf-8")
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON reply per line"))
        .collect();
    assert_eq!(replies.len(), 3, "{replies:?}");
    assert_eq!(replies[0]["reset"]["task"], TASK, "{replies:?}");
    assert_eq!(replies[0]["reset"]["instructions"], instructions);
    let kind = replies[1]["command"]["kind"].as_str().expect("a command");
    assert!(
        ["action", "primitive", "pick_place_turn", "done"].contains(&kind),
        "{replies:?}"
    );
    // Its one instruction is index 0; index 1 is an error naming the task's list.
    let error = replies[2]["error"].as_str().expect("an error reply");
    assert!(error.contains("put the carrot in the bowl"), "{error}");

    // A score network of a task of one's own that stores no instruction list (as one saved
    // before the list was stored) is refused, naming its directory and what it lacks.
    let state_path = score_dir.join(latest.trim()).join("state.json");
    let saved = std::fs::read_to_string(&state_path).expect("state.json");
    let mut stripped: serde_json::Value = serde_json::from_str(&saved).expect("state is JSON");
    stripped["state"]
        .as_object_mut()
        .expect("a state object")
        .remove("task_instructions");
    std::fs::write(&state_path, stripped.to_string()).expect("state written");
    let err = failed(&serve_no_requests());
    assert!(
        err.contains("task_instructions") && err.contains(s(&score_dir)),
        "{err}"
    );
    std::fs::write(&state_path, saved).expect("state restored");

    // A turn member (`flow-2`) trained on other videos of the task, with other instructions
    // (serve's, copied under the lab's name): the controller would feed it the generator's
    // instruction ids, so it is refused, naming the member and both lists.
    let other_sim = root.join("other-sim");
    let gen = run(&[
        "data",
        "gen",
        "--out",
        s(&other_sim),
        "--tasks",
        "serve",
        "--demos",
        "0",
        "--mix-demos",
        "0",
        "--human",
        "3",
        "--play-minutes",
        "0",
    ]);
    assert!(gen.status.success(), "{gen:?}");
    let other = root.join("other-data");
    copy_dir(
        &other_sim.join("serve").join("human"),
        &other.join(TASK).join("human"),
    );
    let member = runs.join(TASK).join("flow-2");
    ok_json(&train("flow", &other, &member, &own(&[])));
    let err = failed(&serve_no_requests());
    assert!(
        err.contains(s(&member))
            && err.contains("trained with the instructions")
            && err.contains("serve burger")
            && err.contains("put the carrot in the bowl"),
        "{err}"
    );
    std::fs::remove_dir_all(&member).expect("member removed");

    // `train all` trains the same set in one command: plain recipe, Lucas–Kanade flows (the
    // lab's videos carry no object states), the reduction policy from the play of another
    // root, and no closed-loop check (there is no simulated scene to check in).
    let all_runs = root.join("all-runs");
    let r = ok_json(&run(&[
        "train",
        "all",
        "--task",
        TASK,
        "--data",
        s(&lab),
        "--play",
        s(&sim),
        "--runs",
        s(&all_runs),
        "--encoder",
        s(&enc),
        "--cache",
        s(&cache),
        "--steps",
        "3",
        "--batch",
        "4",
        "--json",
    ]));
    let nets = r["networks"].as_object().expect("networks");
    let names: Vec<&str> = nets.keys().map(String::as_str).collect();
    assert_eq!(names, ["score", "flow", "reduction", "dp"], "{r}");
    assert!(r["check"].is_null(), "{r}");
    let flow_key: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(all_runs.join(TASK).join("flow").join("train-all-key.json"))
            .expect("key"),
    )
    .expect("JSON");
    assert_eq!(
        (&flow_key["tracks"], &flow_key["shift"], &flow_key["group"]),
        (
            &serde_json::json!("Klt"),
            &serde_json::json!(0),
            &serde_json::json!("Off")
        ),
        "{flow_key}"
    );

    // What runs simulated episodes says the task is not the simulator's.
    let eval = run(&[
        "eval",
        "--method",
        "reset",
        "--task",
        TASK,
        "--runs",
        s(&runs),
        "--encoder",
        s(&enc),
    ]);
    let err = failed(&eval);
    assert!(err.contains(TASK) && err.contains("carrot_bowl"), "{err}");
    // A name that cannot be a directory is refused, saying what a name may be.
    let bad = train("score", &lab, &root.join("bad"), &["--task", "Lab Cups"]);
    let err = failed(&bad);
    assert!(
        err.contains("Lab Cups") && err.contains("lowercase"),
        "{err}"
    );
    // A name with no data is the usual missing-data error, naming the directory.
    let none = train("score", &lab, &root.join("none"), &["--task", "lab_plates"]);
    let err = failed(&none);
    assert!(
        err.contains(s(&lab.join("lab_plates").join("human"))),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
