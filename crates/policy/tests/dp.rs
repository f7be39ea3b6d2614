//! Diffusion Policy end to end on a tiny generated dataset: train a few steps (DDPM and flow
//! matching), save, load, act through `run_policy`, time a chunk; and the errors a user meets
//! with a missing, corrupt or mismatched checkpoint; the sampling noise scale chosen on
//! validation rollouts and read back from the checkpoint.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use reset_datagen::{generate_task_source, Source};
use reset_models::diffusion_policy::{DiffusionPolicyConfig, Objective};
use reset_policy::dp::{bench_chunk, train_dp, DiffusionPolicyRunner, DpTrainSettings};
use reset_policy::noise_scale::{best_scale, select_noise_scale, store_noise_scale};
use reset_policy::{run_policy, Policy, PolicyError, RolloutOptions};
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::{Embodiment, Episode, TaskId};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reset-dp-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A small network: trains and samples in milliseconds.
fn tiny() -> DiffusionPolicyConfig {
    DiffusionPolicyConfig {
        image_size: 32,
        crop_size: 28,
        cnn_channels: 8,
        keypoints: 4,
        step_embed_dim: 16,
        down_dims: vec![16, 32],
        pred_horizon: 8,
        act_horizon: 4,
        inference_steps: 4,
        ..DiffusionPolicyConfig::cpu()
    }
}

fn settings(objective: Objective) -> DpTrainSettings {
    DpTrainSettings {
        task: Some(TaskId::CarrotBowl.into()),
        steps: 3,
        batch: 4,
        objective,
        config: tiny(),
        held_out: 1,
        ..DpTrainSettings::default()
    }
}

fn demos(root: &Path) -> PathBuf {
    generate_task_source(root, Source::DemosId, TaskId::CarrotBowl, 3, 0, || {})
        .expect("generate demos")
        .path
}

fn expect_file_error(e: PolicyError, file: &str) -> String {
    let msg = e.to_string();
    assert!(msg.contains(file), "error should name {file}: {msg}");
    msg
}

#[test]
fn trains_saves_loads_and_acts_and_reports_bad_checkpoints() {
    let root = tmp("e2e");
    let data = demos(&root.join("data"));
    let dev = Device::flex();
    let spec = scenarios(TaskId::CarrotBowl, ScenarioSet::Extended)
        .into_iter()
        .find(|s| !s.start.is_ood())
        .expect("an ID scenario");

    for (objective, name) in [
        (Objective::Ddpm, "dp"),
        (Objective::FlowMatching, "flow-matching"),
    ] {
        let out = root.join(name);
        let mut seen = Vec::new();
        let report = train_dp(
            &[data.as_path()],
            &settings(objective),
            &out,
            |step, loss| seen.push((step, loss)),
        )
        .expect("train");
        assert_eq!(seen.len(), 3, "progress once per step");
        assert!(seen.iter().all(|(_, l)| l.is_finite()));
        assert_eq!((report.episodes, report.held_out_episodes), (2, 1));
        assert_eq!(report.method, name);
        assert!(report.held_out_action_mse.is_some_and(f64::is_finite));
        assert!(report.train_seconds > 0.0 && report.steps == 3);
        assert!(out.join("latest").is_file() && out.join("metrics.jsonl").is_file());
        assert!(report.checkpoint.join("ema.safetensors").is_file());

        // Load from the run directory (via `latest`) and from the checkpoint itself.
        let mut runner = DiffusionPolicyRunner::load(&out, &dev).expect("load run dir");
        DiffusionPolicyRunner::load(&report.checkpoint, &dev).expect("load ckpt dir");
        assert_eq!(runner.name(), name);
        assert_eq!(runner.task(), Some("carrot_bowl"));
        let mut ep = Episode::build(&spec, Embodiment::Robot).expect("episode");
        let opts = RolloutOptions {
            max_steps: Some(6),
            ..RolloutOptions::default()
        };
        let r = run_policy(&mut ep, &mut runner, opts, |_, _| {}).expect("rollout");
        assert!(r.steps <= 6 && r.method == name);
        // Same seed, same episode: the same actions (sampling is seeded per episode).
        let replay = |runner: DiffusionPolicyRunner| {
            let mut runner = runner.with_seed(5);
            let mut ep = Episode::build(&spec, Embodiment::Robot).expect("episode");
            run_policy(&mut ep, &mut runner, opts, |_, _| {}).expect("rollout");
            ep.scene.hand().pose
        };
        let a = replay(DiffusionPolicyRunner::load(&out, &dev).expect("load"));
        let b = replay(DiffusionPolicyRunner::load(&out, &dev).expect("load"));
        assert_eq!((a.x, a.y, a.theta), (b.x, b.y, b.theta));
        let bench = bench_chunk(&mut runner, 2).expect("bench");
        assert!(bench.median_ms > 0.0 && bench.inference_steps == 4);
    }

    // The sampling noise scale: chosen on validation rollouts, stored in the checkpoint's
    // state.json, read back by the runner.
    let runner = DiffusionPolicyRunner::load(&root.join("dp"), &dev).expect("load");
    assert_eq!(
        runner.noise_scale(),
        1.0,
        "no selection yet: the trained distribution"
    );
    let mut calls = 0;
    let sel = select_noise_scale(
        runner,
        TaskId::CarrotBowl,
        &[1.0, 0.0],
        1,
        3,
        None,
        |d, t| {
            calls += 1;
            assert!(d <= t && t == 2);
        },
    )
    .expect("select");
    assert_eq!(sel.trials.len(), 2);
    // Progress after every episode run; the second scale runs unless the first won its one
    // start (then it could not beat it and stops before starting).
    assert_eq!(calls, sel.trials.iter().map(|t| t.episodes).sum::<usize>());
    assert!(sel
        .trials
        .iter()
        .all(|t| t.successes <= t.episodes
            && (t.episodes == 1 || (t.stopped_early && t.episodes == 0))));
    assert_eq!(sel.trials[0].episodes, 1);
    assert_eq!(sel.chosen, best_scale(&sel.trials));
    store_noise_scale(&root.join("dp"), &sel).expect("store");
    let runner = DiffusionPolicyRunner::load(&root.join("dp"), &dev).expect("reload");
    assert_eq!(runner.noise_scale(), sel.chosen);
    assert!(select_noise_scale(runner, TaskId::CarrotBowl, &[], 1, 0, None, |_, _| {}).is_err());

    // A directory with no checkpoint.
    let e = DiffusionPolicyRunner::load(&root.join("nothing-here"), &dev).err();
    expect_file_error(e.expect("missing run dir fails"), "nothing-here");

    let ckpt = DiffusionPolicyRunner::load(&root.join("dp"), &dev)
        .map(|_| {
            let latest = std::fs::read_to_string(root.join("dp/latest")).expect("latest");
            root.join("dp").join(latest.trim())
        })
        .expect("checkpoint dir");
    let bad = root.join("bad");
    let copy = |to: &Path| {
        std::fs::create_dir_all(to).expect("mkdir");
        for f in ["ema.safetensors", "model.safetensors", "state.json"] {
            std::fs::copy(ckpt.join(f), to.join(f)).expect("copy");
        }
    };

    // Truncated weights.
    copy(&bad);
    let w = std::fs::read(bad.join("ema.safetensors")).expect("read");
    std::fs::write(bad.join("ema.safetensors"), &w[..w.len() / 2]).expect("truncate");
    let msg = expect_file_error(
        DiffusionPolicyRunner::load(&bad, &dev)
            .err()
            .expect("corrupt fails"),
        "ema.safetensors",
    );
    assert!(
        msg.contains("truncated") || msg.contains("corrupt"),
        "{msg}"
    );

    // A corrupt state.json.
    copy(&bad);
    std::fs::write(bad.join("state.json"), b"{ not json").expect("write");
    expect_file_error(
        DiffusionPolicyRunner::load(&bad, &dev)
            .err()
            .expect("bad json fails"),
        "state.json",
    );

    // A config that does not match the weights (another UNet width).
    copy(&bad);
    let text = std::fs::read_to_string(bad.join("state.json")).expect("read");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["config"]["down_dims"] = serde_json::json!([16, 48]);
    std::fs::write(bad.join("state.json"), v.to_string()).expect("write");
    let msg = expect_file_error(
        DiffusionPolicyRunner::load(&bad, &dev)
            .err()
            .expect("mismatch fails"),
        "ema.safetensors",
    );
    assert!(msg.contains("config") || msg.contains("shape"), "{msg}");

    // A config that is not a Diffusion Policy config at all.
    copy(&bad);
    v["config"] = serde_json::json!({"d_model": 64});
    std::fs::write(bad.join("state.json"), v.to_string()).expect("write");
    expect_file_error(
        DiffusionPolicyRunner::load(&bad, &dev)
            .err()
            .expect("foreign config fails"),
        "state.json",
    );

    // A stored noise scale that is not a standard deviation.
    copy(&bad);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("state.json")).expect("read"))
            .expect("json");
    v["state"]["noise_scale"] = serde_json::json!(-1.0);
    std::fs::write(bad.join("state.json"), v.to_string()).expect("write");
    let msg = expect_file_error(
        DiffusionPolicyRunner::load(&bad, &dev)
            .err()
            .expect("negative scale fails"),
        "state.json",
    );
    assert!(msg.contains("noise_scale"), "{msg}");

    // Missing weights.
    copy(&bad);
    std::fs::remove_file(bad.join("ema.safetensors")).expect("rm");
    std::fs::remove_file(bad.join("model.safetensors")).expect("rm");
    expect_file_error(
        DiffusionPolicyRunner::load(&bad, &dev)
            .err()
            .expect("no weights fails"),
        "ema.safetensors",
    );

    // Training on a task none of whose episodes are in the data.
    let e = train_dp(
        &[data.as_path()],
        &DpTrainSettings {
            task: Some(TaskId::Serve.into()),
            ..settings(Objective::Ddpm)
        },
        &root.join("wrong-task"),
        |_, _| {},
    )
    .expect_err("no serve episodes");
    assert!(e.to_string().contains("serve"), "{e}");

    // Several noise draws per window train (and say so); none is refused.
    let draws = |k: usize| DpTrainSettings {
        noise_draws: k,
        ..settings(Objective::Ddpm)
    };
    let report = train_dp(&[data.as_path()], &draws(3), &root.join("draws"), |_, l| {
        assert!(l.is_finite())
    })
    .expect("three draws train");
    assert_eq!(report.noise_draws, 3);
    let e = train_dp(
        &[data.as_path()],
        &draws(0),
        &root.join("no-draws"),
        |_, _| {},
    )
    .expect_err("zero draws");
    assert!(e.to_string().contains("noise draws"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

/// A tiny randomly initialised encoder saved at `path` (seed picks the weights).
fn tiny_encoder(path: &Path, seed: u64, dev: &Device) {
    use reset_encoders::cnn::{SimCnn, SimCnnConfig, SimCnnEncoder};
    let config = SimCnnConfig {
        widths: [4, 4, 4],
        channels: 6,
        grid: 8,
        ..SimCnnConfig::default()
    };
    let encoder =
        SimCnnEncoder::new(SimCnn::new(&config, seed, dev), config, dev).expect("encoder");
    encoder.save(path, None).expect("save encoder");
}

#[test]
fn reads_frozen_encoder_features_and_checks_the_encoder() {
    use reset_models::diffusion_policy::Vision;
    let root = tmp("features");
    let data = demos(&root.join("data"));
    let dev = Device::flex();
    std::fs::create_dir_all(&root).expect("mkdir");
    let (enc, other) = (root.join("enc.safetensors"), root.join("other.safetensors"));
    tiny_encoder(&enc, 1, &dev);
    tiny_encoder(&other, 2, &dev);
    let features = DpTrainSettings {
        config: DiffusionPolicyConfig {
            cnn_kernel: 1,
            cnn_strides: vec![1],
            ..DiffusionPolicyConfig {
                vision: Vision::EncoderFeatures {
                    channels: 48,
                    grid: 20,
                },
                ..tiny()
            }
        },
        held_out: 0,
        ..settings(Objective::Ddpm)
    };

    // A feature-reading config without an encoder is refused before any work.
    let e = train_dp(
        &[data.as_path()],
        &features,
        &root.join("no-enc"),
        |_, _| {},
    )
    .expect_err("needs an encoder");
    assert!(e.to_string().contains("encoder"), "{e}");

    // Trained with one, the input sizes are the encoder's (6 channels on an 8×8 grid, not
    // the 48 × 20×20 the config was written with).
    let out = root.join("dp");
    let report = train_dp(
        &[data.as_path()],
        &DpTrainSettings {
            encoder: Some(enc.clone()),
            ..features.clone()
        },
        &out,
        |_, l| assert!(l.is_finite()),
    )
    .expect("train on features");
    let channels_grid = Vision::EncoderFeatures {
        channels: 6,
        grid: 8,
    };
    assert_eq!(report.config.vision, channels_grid);
    assert_eq!(report.config.image_input_shape(), [6, 8, 8]);

    // It loads its encoder from the recorded path and acts.
    let spec = scenarios(TaskId::CarrotBowl, ScenarioSet::Extended)
        .into_iter()
        .find(|s| !s.start.is_ood())
        .expect("an ID scenario");
    let opts = RolloutOptions {
        max_steps: Some(5),
        ..RolloutOptions::default()
    };
    let rollout = |runner: DiffusionPolicyRunner| {
        let mut runner = runner.with_seed(3);
        let mut ep = Episode::build(&spec, Embodiment::Robot).expect("episode");
        run_policy(&mut ep, &mut runner, opts, |_, _| {}).expect("rollout");
        let h = ep.scene.hand().pose;
        (h.x, h.y, h.theta)
    };
    let a = rollout(DiffusionPolicyRunner::load(&out, &dev).expect("load"));
    // The same encoder given explicitly acts the same.
    let b = rollout(
        DiffusionPolicyRunner::load_with_encoder(&out, Some(&enc), &dev).expect("load with"),
    );
    assert_eq!(a, b);

    // Another encoder's weights are refused, naming its file and the mismatch.
    let msg = expect_file_error(
        DiffusionPolicyRunner::load_with_encoder(&out, Some(&other), &dev)
            .err()
            .expect("other encoder fails"),
        "other.safetensors",
    );
    assert!(msg.contains("encoder weights"), "{msg}");

    // A missing recorded encoder names the path.
    std::fs::rename(&enc, root.join("moved.safetensors")).expect("move");
    expect_file_error(
        DiffusionPolicyRunner::load(&out, &dev)
            .err()
            .expect("missing encoder fails"),
        "enc.safetensors",
    );
    let _ = std::fs::remove_dir_all(&root);
}
