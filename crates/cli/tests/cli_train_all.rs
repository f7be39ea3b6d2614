//! End to end: `reset-il train all` trains every network of a simulator task with the
//! benchmark's recipe into the layout `eval` reads, reuses what it trained on a second run,
//! keeps the shared reduction policy, and refuses bad input before training anything.

mod common;
use common::{copy_dir, failed, ok_json, run, s, tiny_encoder, tmp};

#[test]
fn trains_a_task_into_the_run_layout_and_reuses_it() {
    let root = tmp("train-all");
    let data = root.join("data");
    ok_json(&run(&[
        "data",
        "gen",
        "--out",
        s(&data),
        "--tasks",
        "screwdriver_rack",
        "--demos",
        "3",
        "--mix-demos",
        "0",
        "--human",
        "4",
        "--play-minutes",
        "1",
        "--json",
    ]));
    let enc = root.join("enc.safetensors");
    tiny_encoder(&enc);
    let (runs, cache) = (root.join("runs"), root.join("cache"));
    // `train all` of screwdriver_rack into `runs_root` at tiny steps, with `extra`.
    let train_into = |runs_root: &std::path::Path, extra: &[&str]| {
        let mut args = vec!["train", "all", "--task", "screwdriver_rack"];
        args.extend([
            "--data",
            s(&data),
            "--runs",
            s(runs_root),
            "--encoder",
            s(&enc),
        ]);
        args.extend([
            "--cache",
            s(&cache),
            "--steps",
            "3",
            "--batch",
            "4",
            "--json",
        ]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let train_all = |extra: &[&str]| {
        let checked = [&["--dp-select-episodes", "0", "--check-starts", "2"], extra].concat();
        train_into(&runs, &checked)
    };
    let r = ok_json(&train_all(&[]));
    let nets = r["networks"].as_object().expect("networks");
    let names: Vec<&str> = nets.keys().map(String::as_str).collect();
    // screwdriver_rack's recipe: two turn members beside the generator.
    for name in ["score", "flow", "flow-2", "flow-3", "reduction", "dp"] {
        assert!(names.contains(&name), "{name} missing: {r}");
        assert_eq!(nets[name]["reused"], false, "{r}");
    }
    assert!(nets["score"]["auroc"].is_number(), "{r}");
    assert!(nets["reduction"]["class_acc"].is_number(), "{r}");
    // The generator trains at twice the steps with the moving points weighed and the videos
    // shifted a cell; the members at the base steps, from the next seeds.
    let key = |name: &str| -> serde_json::Value {
        let p = runs
            .join("screwdriver_rack")
            .join(name)
            .join("train-all-key.json");
        serde_json::from_str(&std::fs::read_to_string(&p).expect("key written")).expect("JSON")
    };
    let (flow, member) = (key("flow"), key("flow-3"));
    assert_eq!(
        (&flow["steps"], &flow["shift"], &flow["balance"]),
        (
            &serde_json::json!(6),
            &serde_json::json!(1),
            &serde_json::json!("full")
        ),
        "{flow}"
    );
    assert_eq!(
        (&member["steps"], &member["seed"]),
        (&serde_json::json!(3), &serde_json::json!(2))
    );
    // The closed-loop check: ReSET without the base policy on two validation OOD starts.
    assert_eq!(r["check"]["n"], 2, "{r}");
    assert!(r["check"]["anchor_rate"].is_number(), "{r}");
    let summary = runs.join("screwdriver_rack").join("train-all.json");
    assert!(summary.is_file());

    // The layout is the one `eval` reads.
    let e = ok_json(&run(&[
        "eval",
        "--method",
        "reset",
        "--task",
        "screwdriver_rack",
        "--runs",
        s(&runs),
        "--encoder",
        s(&enc),
        "--no-base",
        "--limit",
        "1",
        "--json",
    ]));
    assert_eq!(e["n"], 1, "{e}");

    // Again: every network reused.
    let again = ok_json(&train_all(&[]));
    for (name, net) in again["networks"].as_object().expect("networks") {
        assert_eq!(net["reused"], true, "{name}: {again}");
    }
    // The human videos made anew at the same path (here: their stats file rewritten):
    // what learns from them is retrained, the rest reused.
    let stats = data
        .join("screwdriver_rack")
        .join("human")
        .join("meta")
        .join("stats.json");
    let mut text = std::fs::read_to_string(&stats).expect("stats.json");
    text.push('\n');
    std::fs::write(&stats, text).expect("stats rewritten");
    let remade = ok_json(&train_all(&[]));
    for (name, reused) in [
        ("score", false),
        ("flow", false),
        ("flow-2", false),
        ("reduction", true),
        ("dp", true),
    ] {
        assert_eq!(
            remade["networks"][name]["reused"], reused,
            "{name}: {remade}"
        );
    }

    // Two networks side by side give the same weights (into another runs root, the shared
    // reduction policy copied so that it is kept).
    let side = root.join("side-by-side");
    copy_dir(&runs.join("reduction"), &side.join("reduction"));
    let par = ok_json(&train_into(
        &side,
        &["--no-dp", "--check-starts", "0", "--jobs", "2"],
    ));
    let order: Vec<&String> = par["networks"]
        .as_object()
        .expect("networks")
        .keys()
        .collect();
    assert_eq!(
        order,
        ["score", "flow", "flow-2", "flow-3", "reduction"],
        "{par}"
    );
    for name in ["score", "flow", "flow-3"] {
        let weights = |root: &std::path::Path| {
            let dir = root.join("screwdriver_rack").join(name);
            let latest = std::fs::read_to_string(dir.join("latest")).expect("latest");
            std::fs::read(dir.join(latest.trim()).join("model.safetensors")).expect("weights")
        };
        assert!(weights(&runs) == weights(&side), "{name}: weights differ");
    }

    // Another seed retrains the task's networks but keeps the shared reduction policy.
    let other = ok_json(&train_all(&["--seed", "1", "--no-dp"]));
    let nets = other["networks"].as_object().expect("networks");
    assert_eq!(nets["score"]["reused"], false, "{other}");
    assert_eq!(nets["reduction"]["reused"], true, "{other}");
    assert!(!nets.contains_key("dp"), "{other}");

    // Fewer members than are there: the extra one would join the turn readings, so the
    // command refuses before training, naming it.
    let third = runs.join("screwdriver_rack").join("flow-3");
    let err = failed(&train_all(&["--members", "1", "--seed", "2"]));
    assert!(
        err.contains(s(&third)) && err.contains("--members 2"),
        "{err}"
    );
    // Nothing was trained: the score is still the seed-1 run's.
    assert_eq!(key("score")["seed"], 1);

    // Bad input: refused with one message naming it, nothing trained.
    let err = failed(&run(&[
        "train",
        "all",
        "--task",
        "Screwdriver",
        "--runs",
        s(&runs),
    ]));
    assert!(
        err.contains("Screwdriver") && err.contains("lowercase"),
        "{err}"
    );
    let empty = root.join("empty");
    let fresh = root.join("fresh-runs");
    let err = failed(&run(&[
        "train",
        "all",
        "--task",
        "serve",
        "--data",
        s(&empty),
        "--runs",
        s(&fresh),
        "--encoder",
        s(&enc),
        "--steps",
        "2",
    ]));
    assert!(err.contains(s(&empty.join("serve").join("human"))), "{err}");
    assert!(!fresh.join("serve").join("train-all.json").exists());
    let _ = std::fs::remove_dir_all(&root);
}
