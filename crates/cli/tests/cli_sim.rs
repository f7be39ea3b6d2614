//! End-to-end tests of `reset-il sim …` on tiny configurations: outputs exist and parse, JSON
//! has the documented keys, and bad input fails with one clear message and no partial output.

mod common;
use common::{fresh_dir, ok_json, run};

#[test]
fn tasks_lists_the_four_tasks() {
    let v = ok_json(&run(&["sim", "tasks", "--json"]));
    let names: Vec<&str> = v["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["carrot_bowl", "reveal_block", "screwdriver_rack", "serve"]
    );
    let reveal = &v["tasks"][1];
    assert_eq!(
        reveal["variants"],
        serde_json::json!(["under_cup", "in_box", "both"])
    );
}

#[test]
fn render_writes_a_png_of_the_requested_size() {
    let d = fresh_dir("render");
    let out = d.join("x.png");
    let o = run(&[
        "sim",
        "render",
        "--task",
        "serve",
        "--seed",
        "3",
        "--variant",
        "plate_blocked",
        "--size",
        "96",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // IHDR width and height (big-endian) at bytes 16..24.
    assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 96);
    assert_eq!(u32::from_be_bytes(bytes[20..24].try_into().unwrap()), 96);
}

#[test]
fn same_seed_same_png() {
    let d = fresh_dir("determinism");
    let (a, b) = (d.join("a.png"), d.join("b.png"));
    for p in [&a, &b] {
        let o = run(&[
            "sim",
            "render",
            "--task",
            "reveal_block",
            "--seed",
            "9",
            "--variant",
            "both",
            "--jitter",
            "1",
            "--out",
            p.to_str().unwrap(),
        ]);
        assert!(o.status.success());
    }
    assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
}

#[test]
fn rollout_expert_succeeds_and_writes_gif() {
    let d = fresh_dir("rollout");
    let gif = d.join("r.gif");
    let v = ok_json(&run(&[
        "sim",
        "rollout",
        "--task",
        "screwdriver_rack",
        "--seed",
        "2",
        "--agent",
        "expert",
        "--size",
        "64",
        "--gif",
        gif.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["success"], true);
    assert!(v["primitives"]
        .as_array()
        .unwrap()
        .iter()
        .any(|p| p["primitive"]["class"] == "rotate"));
    assert_eq!(&std::fs::read(&gif).unwrap()[..6], b"GIF89a");
}

#[test]
fn rollout_human_reaches_anchor() {
    let d = fresh_dir("human");
    let gif = d.join("h.gif");
    let v = ok_json(&run(&[
        "sim",
        "rollout",
        "--task",
        "reveal_block",
        "--variant",
        "both",
        "--seed",
        "4",
        "--agent",
        "human",
        "--size",
        "48",
        "--gif",
        gif.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(v["in_distribution"], true);
    // Two rearrangements in a row: the lid, then the cup.
    assert_eq!(v["primitives"].as_array().unwrap().len(), 2);
}

#[test]
fn agents_json_has_the_documented_keys() {
    let v = ok_json(&run(&[
        "sim",
        "agents",
        "--set",
        "test",
        "--tasks",
        "carrot_bowl",
        "--demos",
        "5",
        "--json",
    ]));
    let t = &v["tasks"]["carrot_bowl"];
    for k in [
        "expert_id",
        "expert_ood",
        "human_anchor_ood",
        "replay_id",
        "replay_ood",
        "n_id",
        "n_ood",
    ] {
        assert!(t.get(k).is_some(), "missing {k}");
    }
    assert_eq!(t["n_id"], 3);
    assert_eq!(t["n_ood"], 12);
}

#[test]
fn bench_json_has_every_task() {
    let v = ok_json(&run(&["sim", "bench", "--repeats", "1", "--json"]));
    for task in ["carrot_bowl", "reveal_block", "screwdriver_rack", "serve"] {
        for k in ["state_steps_per_s", "image96_steps_per_s", "render224_fps"] {
            assert!(v["tasks"][task][k].as_f64().unwrap() > 0.0, "{task}.{k}");
        }
    }
}

#[test]
fn small_soak_is_clean() {
    let v = ok_json(&run(&["sim", "soak", "--actions", "5000", "--json"]));
    assert_eq!(v["clean"], true);
    assert_eq!(v["steps"], 5000);
}

#[test]
fn unknown_task_lists_valid_names_and_writes_nothing() {
    let d = fresh_dir("badtask");
    let out = d.join("x.png");
    let o = run(&[
        "sim",
        "render",
        "--task",
        "carrots",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("unknown task 'carrots'"), "{err}");
    for t in ["carrot_bowl", "reveal_block", "screwdriver_rack", "serve"] {
        assert!(err.contains(t), "{err}");
    }
    assert!(!out.exists());
    assert_eq!(
        std::fs::read_dir(&d).unwrap().count(),
        0,
        "no partial output"
    );
}

#[test]
fn unknown_variant_lists_valid_ones() {
    let o = run(&[
        "sim",
        "render",
        "--task",
        "reveal_block",
        "--variant",
        "under_box",
        "--out",
        "/dev/null",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("under_box") && err.contains("id, under_cup, in_box, both"),
        "{err}"
    );
}

#[test]
fn bad_size_is_rejected() {
    let o = run(&[
        "sim",
        "render",
        "--task",
        "serve",
        "--size",
        "0",
        "--out",
        "/tmp/never.png",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--size 0"));
}

#[test]
fn unwritable_output_names_the_file() {
    let o = run(&[
        "sim",
        "render",
        "--task",
        "serve",
        "--out",
        "/proc/definitely/not/here.png",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/proc/definitely/not/here.png"));
}

#[test]
fn demo_writes_every_task() {
    let d = fresh_dir("demo");
    let o = run(&["sim", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for task in ["carrot_bowl", "reveal_block", "screwdriver_rack", "serve"] {
        for f in [
            "start_id.png",
            "expert.gif",
            "human.gif",
            "expert_sheet.png",
        ] {
            assert!(d.join(task).join(f).exists(), "{task}/{f}");
        }
    }
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.matches("expert success true").count(), 4, "{text}");
}
