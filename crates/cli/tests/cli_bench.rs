//! End-to-end test of `reset-il bench` run the way a cluster runs it: each stage (`--stage
//! data|train|eval`) split over two shards, then `bench merge`, on the hidden tiny scale; every
//! evaluated scenario and every figure of the merged results must equal an unsharded run's
//! (the unsharded run with one worker, the shards with two each: `--jobs` changes nothing).

mod common;
use common::{copy_dir, fresh_dir, ok, run_in};

use std::path::{Path, PathBuf};

use serde_json::Value;

/// The scenario result files under `dir/eval`, relative to it, sorted.
fn scenario_files(dir: &Path) -> Vec<PathBuf> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("readable eval dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.extension().is_some_and(|x| x == "json")
                && !p.ends_with("computed-with.json")
            {
                out.push(p.strip_prefix(root).expect("under root").to_path_buf());
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, &dir.join("eval"), &mut out);
    out.sort();
    out
}

/// `results.json` without what differs between any two runs (wall and training times, and
/// paths that name the output directory).
fn figures(v: &Value, out: &str) -> Value {
    match v {
        Value::Object(m) => Value::Object(
            m.iter()
                .filter(|(k, _)| !k.ends_with("seconds"))
                .map(|(k, x)| (k.clone(), figures(x, out)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.iter().map(|x| figures(x, out)).collect()),
        Value::String(s) => Value::String(s.replace(out, "OUT")),
        x => x.clone(),
    }
}

#[test]
fn staged_shards_merge_into_the_unsharded_report() {
    let root = fresh_dir("stages");
    ok(&run_in(
        &root,
        &[
            "encoder",
            "train",
            "--out",
            "enc.safetensors",
            "--frames",
            "40",
            "--steps",
            "3",
        ],
    ));
    let common = [
        "--tiny",
        "--encoder",
        "enc.safetensors",
        "--methods",
        "reset,dp,dynamics-dp",
    ];
    let bench = |extra: &[&str]| {
        let mut args = vec!["bench"];
        args.extend_from_slice(extra);
        args.extend_from_slice(&common);
        run_in(&root, &args)
    };
    // Training before the data is there: one error that says which stage to run first.
    let early = bench(&["--out", "staged", "--stage", "train", "--shard", "0/2"]);
    assert!(!early.status.success());
    let err = String::from_utf8_lossy(&early.stderr);
    assert!(
        err.contains("--stage data") && err.contains("demos_id"),
        "{err}"
    );
    // One worker for the whole run, two per shard: the files must not depend on either.
    ok(&bench(&["--out", "whole", "--json", "--jobs", "1"]));
    for stage in ["data", "train", "eval"] {
        for shard in ["0/2", "1/2"] {
            ok(&bench(&[
                "--out", "staged", "--stage", stage, "--shard", shard, "--jobs", "2",
            ]));
        }
    }
    let mut args = vec!["bench", "merge", "--out", "staged", "--json"];
    args.extend_from_slice(&common);
    let merged = ok(&run_in(&root, &args)).stdout.clone();
    let (whole, staged) = (root.join("whole"), root.join("staged"));
    let files = scenario_files(&whole);
    assert!(files.len() >= 6, "{files:?}");
    assert_eq!(files, scenario_files(&staged));
    for f in &files {
        let a = std::fs::read(whole.join(f)).expect("scenario file");
        let b = std::fs::read(staged.join(f)).expect("scenario file");
        assert!(a == b, "{} differs between the runs", f.display());
    }
    let a: Value = serde_json::from_slice(
        &std::fs::read(whole.join("results.json")).expect("unsharded results"),
    )
    .expect("JSON");
    let b: Value = serde_json::from_slice(&merged).expect("merge prints JSON");
    assert_eq!(figures(&a, "whole"), figures(&b, "staged"));
    assert!(staged.join("report.md").exists());
    // The drawn rollout's outcome is recorded and told, since the episode is not chosen for it.
    let report = std::fs::read_to_string(whole.join("report.md")).expect("report");
    let outcome: Value = serde_json::from_slice(
        &std::fs::read(whole.join("rollouts/carrot_bowl-reset.outcome.json"))
            .expect("the drawn rollout's outcome"),
    )
    .expect("JSON");
    assert!(outcome["success"].is_boolean(), "{outcome}");
    assert!(report.contains("not chosen for its outcome"), "{report}");
    // The unsharded run times each stage; a merge ran none.
    for stage in ["data", "train", "eval"] {
        assert!(
            a["stage_seconds"][stage].as_f64().is_some_and(|t| t >= 0.0),
            "{a}"
        );
    }
    assert_eq!(b["stage_seconds"], serde_json::json!({}), "{b}");
    // The results name the encoder's weights (its description's hash) and the machine.
    let description: Value = serde_json::from_slice(
        &std::fs::read(root.join("enc.json")).expect("the encoder's description"),
    )
    .expect("JSON");
    let hash = description["weight_hash"].as_str().expect("a weight hash");
    assert!(!hash.is_empty());
    assert_eq!(a["encoder"]["weight_hash"], hash, "{}", a["encoder"]);
    assert_eq!(a["encoder"]["path"], "enc.safetensors");
    assert!(
        a["host"]["threads"].as_u64().is_some_and(|n| n >= 1),
        "{}",
        a["host"]
    );
    assert!(a["host"]["cpu"].as_str().is_some_and(|c| !c.is_empty()));
    assert!(report.contains(&format!("weights `{hash}`")), "{report}");
    // ReSET's turn gain was chosen on validation starts, one of the scale's candidates.
    let gain = &a["tasks"]["carrot_bowl"]["reset_turn_gain"];
    assert!(
        gain["chosen"]
            .as_f64()
            .is_some_and(|g| g == 1.0 || (g - 0.95).abs() < 1e-6),
        "{gain}"
    );
    assert_eq!(
        gain["validation_anchors"].as_object().map(|m| m.len()),
        Some(2)
    );
    // The reduction policy's anchor rate comes from ReSET's OOD rollouts.
    let reduction = &b["shared_training"]["reduction"];
    assert!(reduction["anchor_rate_ood"].is_number(), "{reduction}");
    assert!(reduction["anchor_rate_ood_by_task"]["carrot_bowl"].is_number());
    // A copied benchmark directory reuses everything: no network is retrained and no
    // scenario is evaluated again (run keys and fingerprints name paths relative to it).
    let moved = root.join("moved");
    copy_dir(&whole, &moved);
    let stamp = |f: &PathBuf| {
        std::fs::metadata(moved.join(f))
            .and_then(|m| m.modified())
            .expect("scenario file")
    };
    let stamps: Vec<_> = files.iter().map(stamp).collect();
    let again = ok(&bench(&["--out", "moved", "--json", "--jobs", "1"])).clone();
    let log = String::from_utf8_lossy(&again.stderr);
    assert!(log.contains("reusing"), "{log}");
    assert!(!log.contains("trained "), "retrained after a copy: {log}");
    assert!(
        !log.contains("turn gain"),
        "turn gain chosen again after a copy: {log}"
    );
    let c: Value = serde_json::from_slice(&again.stdout).expect("JSON");
    // The reused runs' metrics still name the directory they were trained in.
    assert_eq!(
        figures(&a, "whole"),
        figures(&figures(&c, "moved"), "whole")
    );
    for (f, before) in files.iter().zip(&stamps) {
        assert_eq!(stamp(f), *before, "{} was evaluated again", f.display());
    }
    // Dynamics-DP's recoveries record the dynamics model that planned them (even when, as at
    // this size, MPPI kept none), and its run key names that model too; recoveries planned
    // with another model are planned again.
    let read = |p: PathBuf| -> Value {
        serde_json::from_slice(&std::fs::read(&p).unwrap_or_else(|e| panic!("{p:?}: {e}")))
            .expect("JSON")
    };
    let model_key = read(moved.join("runs/dynamics/bench-key.json"));
    let recoveries = moved.join("data/carrot_bowl/recoveries");
    assert_eq!(read(recoveries.join("made-with.json")), model_key);
    let dp_key = read(moved.join("runs/carrot_bowl/dynamics-dp/bench-key.json"));
    assert_eq!(dp_key["extra"]["made_with"]["dynamics"], model_key);
    std::fs::write(
        recoveries.join("made-with.json"),
        b"{\"an\": \"older model\"}",
    )
    .expect("write");
    ok(&bench(&["--out", "moved", "--json", "--jobs", "1"]));
    assert_eq!(read(recoveries.join("made-with.json")), model_key);
    let _ = std::fs::remove_dir_all(&root);
}
