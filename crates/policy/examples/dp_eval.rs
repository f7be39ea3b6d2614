//! Train (unless a checkpoint exists) and evaluate a Diffusion Policy on a task's ID starts
//! of the extended protocol set — the measurement loop behind the DP tuning (`reset-il eval`
//! is the benchmark's own evaluation).
//!
//! ```text
//! cargo run --release -p reset-policy --example dp_eval -- \
//!     --task carrot_bowl --data out/data --out out/runs/dp-carrot [--steps 5000] [--batch 32]
//!     [--lr 1e-3] [--draws K] [--objective ddpm|flow-matching] [--demos N] [--crop 92] [--ch 16]
//!     [--strides 2,2,1] [--kernel 3] [--relative 3] [--down 32,64] [--episodes 20] [--seed S]
//!     [--train-seed S] [--retrain] [--val] [--train-starts] [--why] [--trace SEEDHEX]
//!     [--features ENCODER.safetensors] [--ddim N] [--exec K] [--obs To] [--pred Tp] [--keypoints K]
//!     [--image SIDE] [--temp S]
//! ```
//!
//! `--down` sets the noise UNet's widths; `--ddim` samples with N denoising steps and
//! `--exec` executes K actions of each chunk (both at evaluation only, overriding the trained
//! config).
//! `--temp` scales the initial sampling noise (evaluation only).
//! `--features` trains the CPU preset that reads the frozen encoder's patch grid
//! (`DiffusionPolicyConfig::cpu_features`) instead of pixels.
//! `--seed` seeds the sampling noise (`--train-seed` the parameters, batches and crops); `--val` evaluates on fresh ID starts of another seed
//! stream instead of the protocol's (model selection), `--train-starts` on the demos' own
//! starts (a fit check); `--why` prints where the gripper first closed and the end state of
//! failures, `--trace` every step of one episode. Prints one JSON object: the training report
//! (if it trained), success over the episodes, and the chunk latency.

use std::path::PathBuf;

use reset_models::diffusion_policy::Objective;
use reset_policy::dp::{bench_chunk, train_dp, DiffusionPolicyRunner, DpTrainSettings};
use reset_policy::{run_policy, RolloutOptions};
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::{Embodiment, Episode, TaskId};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let task: TaskId = get("--task").unwrap_or("carrot_bowl".into()).parse()?;
    let data = PathBuf::from(get("--data").unwrap_or("out/data".into()));
    let out = PathBuf::from(get("--out").unwrap_or("out/runs/dp-eval".into()));
    let n_eval: usize = get("--episodes").map_or(Ok(20), |s| s.parse())?;
    let mut settings = DpTrainSettings {
        task: Some(task.into()),
        ..DpTrainSettings::default()
    };
    if let Some(s) = get("--features") {
        settings.config = reset_models::diffusion_policy::DiffusionPolicyConfig::cpu_features();
        settings.encoder = Some(PathBuf::from(s));
    }
    if let Some(s) = get("--steps") {
        settings.steps = s.parse()?;
    }
    if let Some(s) = get("--batch") {
        settings.batch = s.parse()?;
    }
    if let Some(s) = get("--draws") {
        settings.noise_draws = s.parse()?;
    }
    if let Some(s) = get("--lr") {
        settings.lr = s.parse()?;
    }
    if let Some(s) = get("--demos") {
        settings.max_demos = Some(s.parse()?);
    }
    if let Some(s) = get("--objective") {
        settings.objective = s.parse::<Objective>()?;
    }
    if let Some(s) = get("--crop") {
        settings.config.crop_size = s.parse()?;
    }
    if let Some(s) = get("--strides") {
        settings.config.cnn_strides = s.split(',').map(str::parse).collect::<Result<_, _>>()?;
    }
    if let Some(s) = get("--train-seed") {
        settings.seed = s.parse()?;
    }
    if let Some(s) = get("--kernel") {
        settings.config.cnn_kernel = s.parse()?;
    }
    if let Some(s) = get("--down") {
        settings.config.down_dims = s.split(',').map(str::parse).collect::<Result<_, _>>()?;
    }
    if let Some(s) = get("--obs") {
        settings.config.obs_horizon = s.parse()?;
    }
    if let Some(s) = get("--pred") {
        settings.config.pred_horizon = s.parse()?;
    }
    if let Some(s) = get("--image") {
        settings.config.image_size = s.parse()?;
    }
    if let Some(s) = get("--keypoints") {
        settings.config.keypoints = s.parse()?;
    }
    if let Some(s) = get("--ch") {
        settings.config.cnn_channels = s.parse()?;
    }
    if let Some(s) = get("--relative") {
        settings.config.relative_action_dims = s.parse()?;
    }
    let retrain = args.iter().any(|a| a == "--retrain");
    let mut report = serde_json::Map::new();
    if retrain || !out.join("latest").is_file() {
        let demos = data.join(task.name()).join("demos_id");
        let t = std::time::Instant::now();
        let r = train_dp(&[demos.as_path()], &settings, &out, |step, loss| {
            if step % 100 == 0 {
                eprintln!(
                    "step {step:5} loss {loss:.4} ({:.0} s)",
                    t.elapsed().as_secs_f64()
                );
            }
        })?;
        report.insert("train".into(), serde_json::to_value(&r)?);
    }
    let device = burn::tensor::Device::flex();
    let mut runner = DiffusionPolicyRunner::load(&out, &device)?
        .with_seed(get("--seed").map_or(Ok(0), |s| s.parse())?);
    if let Some(s) = get("--ddim") {
        runner = runner.with_inference_steps(s.parse()?)?;
    }
    if let Some(s) = get("--exec") {
        runner = runner.with_exec_horizon(s.parse()?)?;
    }
    if let Some(s) = get("--temp") {
        runner = runner.with_noise_scale(s.parse()?)?;
    }
    // `--train-starts`: the training demos' own starts (a fit check), else the protocol's.
    // `--val`: fresh ID starts from another seed stream (model selection without touching
    // the protocol's scenarios).
    let specs = if args.iter().any(|a| a == "--train-starts") {
        reset_datagen::episode_specs(reset_datagen::Source::DemosId, task, n_eval, 0)
    } else if args.iter().any(|a| a == "--val") {
        reset_datagen::episode_specs(reset_datagen::Source::DemosId, task, n_eval, 12_345)
    } else {
        scenarios(task, ScenarioSet::Extended)
    };
    let id: Vec<_> = specs
        .iter()
        .filter(|s| !s.start.is_ood())
        .take(n_eval)
        .collect();
    let mut successes = 0;
    let mut steps = Vec::new();
    for spec in &id {
        let mut ep = Episode::build(spec, Embodiment::Robot)?;
        // The hand and the objects when the gripper first closes (diagnostics of a missed grasp).
        let mut at_close: Option<String> = None;
        let trace =
            get("--trace").is_some_and(|t| u64::from_str_radix(&t, 16).ok() == Some(spec.seed));
        let r = run_policy(&mut ep, &mut runner, RolloutOptions::default(), |e, _| {
            if trace && e.scene.steps() < 40 {
                let h = e.scene.hand();
                let c = e.scene.objects()[1].pose;
                eprintln!(
                    "  t {:2} hand ({:.3}, {:.3}, {:.2}) target ({:.3}, {:.3}) {:?} held {:?} carrot ({:.3}, {:.3})",
                    e.scene.steps(), h.pose.x, h.pose.y, h.pose.theta, h.target.x, h.target.y, h.grip(), e.scene.held(), c.x, c.y
                );
            }
            if at_close.is_none() && e.scene.hand().grip() != reset_sim::Grip::Open {
                let h = e.scene.hand().pose;
                let o: Vec<String> = e
                    .scene
                    .objects()
                    .iter()
                    .map(|o| format!("({:.3}, {:.3}, {:.2})", o.pose.x, o.pose.y, o.pose.theta))
                    .collect();
                at_close = Some(format!(
                    "step {} hand ({:.3}, {:.3}, {:.2}) held {:?} objects {o:?}",
                    e.scene.steps(),
                    h.x,
                    h.y,
                    h.theta,
                    e.scene.held()
                ));
            }
        })?;
        if args.iter().any(|a| a == "--why") {
            eprintln!("   first close: {}", at_close.unwrap_or_default());
        }
        successes += r.success as usize;
        steps.push(r.steps);
        eprintln!(
            "seed {:x}: success {} in {} steps",
            spec.seed, r.success, r.steps
        );
        if !r.success && args.iter().any(|a| a == "--why") {
            let h = ep.scene.hand();
            let objs: Vec<String> = ep
                .scene
                .objects()
                .iter()
                .map(|o| {
                    format!(
                        "{:?} ({:.3}, {:.3}, {:.2}) parent {:?}",
                        o.kind, o.pose.x, o.pose.y, o.pose.theta, o.parent
                    )
                })
                .collect();
            let start: Vec<String> = r
                .start_poses
                .iter()
                .map(|p| format!("({:.3}, {:.3}, {:.2})", p[0], p[1], p[2]))
                .collect();
            eprintln!(
                "   hand ({:.3}, {:.3}, {:.2}) {:?} held {:?}; objects {objs:?}; start {start:?}",
                h.pose.x,
                h.pose.y,
                h.pose.theta,
                h.grip(),
                ep.scene.held()
            );
        }
    }
    report.insert("episodes".into(), id.len().into());
    report.insert("successes".into(), successes.into());
    report.insert(
        "success_rate".into(),
        (successes as f64 / id.len().max(1) as f64).into(),
    );
    report.insert("steps".into(), serde_json::to_value(&steps)?);
    let bench = bench_chunk(&mut runner, 30)?;
    report.insert("chunk".into(), serde_json::to_value(&bench)?);
    println!("{}", serde_json::Value::Object(report));
    Ok(())
}
