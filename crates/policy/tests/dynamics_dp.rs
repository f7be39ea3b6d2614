//! The Dynamics-DP data pipeline end to end on tiny generated data: play → dynamics model →
//! MPPI plans → recovery demos that `LeRobotDataset::open` reads back with the features of
//! the expert demos; and the typed errors on bad inputs.
//!
//! `measure_on_default_data` (ignored) is the measurement behind the report: the default
//! training run on `out/data` and ~20 OOD starts per task
//! (`cargo test --release -p reset-policy --test dynamics_dp -- --ignored --nocapture`).

use std::path::{Path, PathBuf};

use reset_datagen::dynamics_data::{DemoRegion, RegionGroup};
use reset_datagen::{generate_play, generate_task_source, Source};
use reset_dataset::{
    Column, DatasetSpec, Dtype, EpisodeRecord, FeatureInfo, LeRobotDataset, LeRobotWriter,
};
use reset_policy::dynamics_dp::{
    generate_recoveries, generate_recoveries_with, train_dynamics, DynamicsModel, DynamicsSettings,
    Mppi, MppiSettings, RecoveryPlanner, RecoverySettings,
};
use reset_policy::PolicyError;
use reset_sim::{Primitive, Scene, SimRng, TaskId};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("reset-dyn-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A scripted stand-in for the planner: the expert's next primitive while the scene is out
/// of distribution (it guarantees kept recoveries, so the recording path is tested).
struct Oracle(TaskId);

impl RecoveryPlanner for Oracle {
    fn next_primitive(
        &mut self,
        scene: &Scene,
        _region: &RegionGroup,
        _remaining: usize,
        _rng: &mut SimRng,
    ) -> reset_policy::Result<Option<(Primitive, f32)>> {
        let t = self.0.task();
        Ok((!t.in_distribution(scene, 0))
            .then(|| t.expert_primitive(scene, 0))
            .flatten()
            .map(|p| (p, 0.0)))
    }
}

fn small_mppi() -> MppiSettings {
    MppiSettings {
        samples: 24,
        iterations: 2,
        max_horizon: 2,
        ..MppiSettings::default()
    }
}

#[test]
fn tiny_play_trains_plans_and_writes_recoveries() {
    let root = scratch("e2e");
    let data = root.join("data");
    let task = TaskId::CarrotBowl;
    // Two play episodes (one held out), three ID demos for the region.
    generate_play(&data, 2.0, 3, || {}).unwrap();
    generate_task_source(&data, Source::DemosId, task, 3, 3, || {}).unwrap();

    let run = root.join("dynamics");
    let settings = DynamicsSettings {
        steps: 12,
        batch: 16,
        ..DynamicsSettings::default()
    };
    let mut calls = 0;
    let report = train_dynamics(&Source::Play.dir(&data, None), &settings, &run, |_, l| {
        assert!(l.is_finite());
        calls += 1;
    })
    .unwrap();
    assert_eq!(calls, 12);
    assert!(report.transitions >= 10, "{report:?}");
    assert!(report.held_out_transitions > 0 && report.train_transitions > 0);
    assert_eq!(report.train_samples, 8 * report.train_transitions);
    assert!(report.one_step_err_cm.is_finite() && report.train_seconds > 0.0);
    assert!(run.join("metrics.json").is_file() && run.join("latest").is_file());

    let model = DynamicsModel::load(&run).unwrap();
    assert_eq!(
        model.norm.slot_mean.len(),
        reset_datagen::dynamics_data::SLOT_FEATURES
    );
    let region = DemoRegion::open(&Source::DemosId.dir(&data, Some(task))).unwrap();
    assert_eq!(region.groups[0].starts.len(), 3);

    // MPPI is seeded: the same generator state gives the same plan.
    let ep = reset_sim::Episode::build(
        &reset_sim::EpisodeSpec {
            task,
            start: reset_sim::Start::Ood("bowl_far".into()),
            seed: 11,
        },
        reset_sim::Embodiment::Robot,
    )
    .unwrap();
    let mppi = Mppi {
        model: &model,
        settings: small_mppi(),
    };
    let group = &region.groups[0];
    let a = mppi.plan(&ep.scene, group, 2, &mut SimRng::new(5)).unwrap();
    let b = mppi.plan(&ep.scene, group, 2, &mut SimRng::new(5)).unwrap();
    assert_eq!(a, b);
    assert!(!a.primitives.is_empty() && a.primitives.len() <= 2);
    assert!(a.cost.is_finite());

    // The real pipeline (a barely trained model: whatever it keeps, the report is coherent).
    let rec_settings = RecoverySettings {
        n: 1,
        max_attempts: Some(1),
        mppi: small_mppi(),
        ..RecoverySettings::default()
    };
    let out = root.join("recoveries_mppi");
    let r = generate_recoveries(task, &model, &region, &rec_settings, &out, |_, _| {}).unwrap();
    assert_eq!(r.attempts, 1);
    assert!(r.kept <= 1 && (0.0..=1.0).contains(&r.anchor_rate));
    assert_eq!(out.exists(), r.kept > 0);

    // With a planner that knows the way, recoveries are kept and read back.
    let out = data.join(task.name()).join("recoveries");
    let settings = RecoverySettings {
        n: 2,
        max_attempts: Some(3),
        ..RecoverySettings::default()
    };
    let mut progress = Vec::new();
    let r = generate_recoveries_with(task, &mut Oracle(task), &region, &settings, &out, |a, k| {
        progress.push((a, k))
    })
    .unwrap();
    assert_eq!(r.kept, 2, "{r:?}");
    assert_eq!(r.anchor_rate, 1.0);
    assert_eq!(progress, vec![(1, 1), (2, 2)]);
    assert!(out.join("meta/recoveries.json").is_file());
    let ds = LeRobotDataset::open(&out).unwrap();
    let demos = LeRobotDataset::open(&Source::DemosId.dir(&data, Some(task))).unwrap();
    assert_eq!(ds.num_episodes(), 2);
    assert_eq!(ds.num_frames(), r.frames);
    let keys = |d: &LeRobotDataset| d.info.features.keys().cloned().collect::<Vec<_>>();
    assert_eq!(keys(&ds), keys(&demos));
    let rows = ds.episode(0).unwrap();
    assert_eq!(rows.task, "put the carrot in the bowl");
    match rows.get("sim.start_ood") {
        Some(Column::I64 { data, .. }) => assert!(data.iter().all(|&v| v == 1)),
        other => panic!("sim.start_ood: {other:?}"),
    }
    assert_eq!(
        ds.frames(0, reset_datagen::CAMERA).unwrap().len(),
        rows.len()
    );

    // An existing dataset is kept unless asked to replace it.
    let again =
        generate_recoveries_with(task, &mut Oracle(task), &region, &settings, &out, |_, _| {});
    assert!(matches!(again, Err(PolicyError::File { .. })), "{again:?}");
    let replaced = generate_recoveries_with(
        task,
        &mut Oracle(task),
        &region,
        &RecoverySettings {
            n: 1,
            overwrite: true,
            ..settings.clone()
        },
        &out,
        |_, _| {},
    )
    .unwrap();
    assert_eq!(replaced.kept, 1);
    assert_eq!(LeRobotDataset::open(&out).unwrap().num_episodes(), 1);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn bad_inputs_are_typed_errors_naming_the_file() {
    let root = scratch("bad");
    let missing = root.join("no-such-play");
    let e = train_dynamics(
        &missing,
        &DynamicsSettings::default(),
        &root.join("run"),
        |_, _| {},
    )
    .expect_err("missing play data must fail");
    match &e {
        PolicyError::File { path, .. } => assert_eq!(path, &missing),
        other => panic!("{other:?}"),
    }

    // Play-like data without the object states.
    let play = root.join("play");
    let spec = DatasetSpec {
        fps: 10.0,
        robot_type: None,
        features: vec![
            (
                "observation.state".into(),
                FeatureInfo::vector(Dtype::Float32, 5, None),
            ),
            (
                "play.primitive_index".into(),
                FeatureInfo::vector(Dtype::Int64, 1, None),
            ),
        ],
    };
    let mut w = LeRobotWriter::create(&play, spec).unwrap();
    w.add_episode(&EpisodeRecord {
        task: "play".into(),
        length: 4,
        columns: vec![
            (
                "observation.state".into(),
                Column::F32 {
                    width: 5,
                    data: vec![0.0; 20],
                },
            ),
            (
                "play.primitive_index".into(),
                Column::I64 {
                    width: 1,
                    data: vec![0, 0, 1, 1],
                },
            ),
        ],
        videos: vec![],
    })
    .unwrap();
    w.finish().unwrap();
    let e = train_dynamics(
        &play,
        &DynamicsSettings::default(),
        &root.join("run"),
        |_, _| {},
    )
    .expect_err("play without sim.objects must fail");
    assert!(e.to_string().contains("sim.objects"), "{e}");
    assert!(e.to_string().contains(&play.display().to_string()), "{e}");

    // No checkpoint, and a zero-step configuration.
    let e = DynamicsModel::load(&root).err().expect("no checkpoint");
    assert!(e.to_string().contains("no dynamics checkpoint"), "{e}");
    let zero = DynamicsSettings {
        steps: 0,
        ..DynamicsSettings::default()
    };
    assert!(matches!(
        train_dynamics(&play, &zero, &root.join("run"), |_, _| {}),
        Err(PolicyError::Config(_))
    ));
    let _ = std::fs::remove_dir_all(&root);
}

fn default_data() -> PathBuf {
    std::env::var_os("RESET_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../out/data"))
}

/// The measurement: default training on `out/data/play` (into `RESET_DYN_RUN`, default
/// `out/runs/dynamics`; reused when it has a checkpoint unless `RESET_DYN_RETRAIN` is set),
/// then 20 OOD starts per task (recoveries written to a scratch directory).
#[test]
#[ignore]
fn measure_on_default_data() {
    let data = default_data();
    let root = scratch("measure");
    let run = std::env::var_os("RESET_DYN_RUN")
        .map(PathBuf::from)
        .unwrap_or_else(|| data.join("../runs/dynamics"));
    let retrain = std::env::var_os("RESET_DYN_RETRAIN").is_some();
    if retrain || DynamicsModel::load(&run).is_err() {
        let t = std::time::Instant::now();
        let report = train_dynamics(
            &Source::Play.dir(&data, None),
            &DynamicsSettings::default(),
            &run,
            |s, l| {
                if s % 250 == 0 {
                    eprintln!("step {s} loss {l:.4}");
                }
            },
        )
        .unwrap();
        eprintln!("{}", serde_json::to_string_pretty(&report).unwrap());
        eprintln!("training wall {:.1} s", t.elapsed().as_secs_f64());
    }
    let model = DynamicsModel::load(&run).unwrap();
    let only = std::env::var("RESET_DYN_TASK").ok();
    for task in TaskId::ALL {
        if only.as_deref().is_some_and(|t| t != task.name()) {
            continue;
        }
        let region = DemoRegion::open(&Source::DemosId.dir(&data, Some(task))).unwrap();
        let settings = RecoverySettings {
            n: 20,
            max_attempts: Some(20),
            ..RecoverySettings::default()
        };
        let out = root.join(task.name()).join("recoveries");
        let r = generate_recoveries(task, &model, &region, &settings, &out, |_, _| {}).unwrap();
        eprintln!(
            "{task}: attempts {} anchor_rate {:.2} model_reached {:.2} expert_after_anchor {:.2} kept {} prims {:.2} plan {:.1}s total {:.1}s",
            r.attempts,
            r.anchor_rate,
            r.model_reached_rate,
            r.expert_success_rate,
            r.kept,
            r.mean_primitives,
            r.plan_seconds,
            r.seconds
        );
        for a in &r.attempts_detail {
            eprintln!(
                "   {} start {:.1} end {:.1} pred {:?} anchor {} prims {:?}",
                a.variant, a.start_cost, a.end_cost, a.predicted_costs, a.anchor, a.primitives
            );
        }
    }
    let _ = std::fs::remove_dir_all(&root);
}
