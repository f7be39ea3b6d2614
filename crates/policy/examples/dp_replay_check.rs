//! Diagnostic of a Diffusion Policy's inputs and first decision: replay one demo's actions in
//! the simulator, comparing what the dataset recorded (decoded video frames, states) with what
//! the simulator shows at evaluation; then, with `--run`, the chunk the policy predicts from
//! each (a mismatch between the two would be a train/eval gap); or, with `--draws N`, how often
//! the first chunk, sampled with N noise draws (and the episode's own seed), grasps the object.
//!
//! ```text
//! cargo run --release -p reset-policy --example dp_replay_check -- \
//!     --task screwdriver_rack --data out/bench/full/data [--episode K] [--run DIR [--draws N]]
//! ```
//!
//! On screwdriver_rack's benchmark DP (2026-12-21): frames differ from the render by a mean
//! 1.6 grey levels (the H.264 coding), states not at all, and the predicted chunks from either
//! agree to a few millimetres, so the policy sees at evaluation what it trained on.

use std::path::PathBuf;

use reset_dataset::LeRobotDataset;
use reset_policy::dp::DiffusionPolicyRunner;
use reset_policy::harness::robot_state;
use reset_policy::{Command, Observation, Policy};
use reset_render::Renderer;
use reset_sim::{Action, Embodiment, Episode, TaskId};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let get = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let task: TaskId = get("--task").unwrap_or("screwdriver_rack".into()).parse()?;
    let data = PathBuf::from(get("--data").unwrap_or("out/bench/full/data".into()));
    let run = get("--run").map(PathBuf::from);
    let k: usize = get("--episode").map_or(Ok(0), |s| s.parse())?;
    let ds = LeRobotDataset::open(&data.join(task.name()).join("demos_id"))?;
    let rows = ds.episode(k)?;
    let frames = ds.frames(k, "observation.images.top")?;
    let state = rows
        .get("observation.state")
        .and_then(|c| c.f32())
        .ok_or("state")?
        .to_vec();
    let action = rows
        .get("action")
        .and_then(|c| c.f32())
        .ok_or("action")?
        .to_vec();
    let n = rows.len();
    // Find the spec whose first rendered frame matches the dataset's.
    let specs = reset_datagen::episode_specs(reset_datagen::Source::DemosId, task, 40, 0);
    let mut renderer = Renderer::new(224, 224);
    let mae = |a: &[u8], b: &[u8]| {
        a.iter()
            .zip(b)
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .sum::<f64>()
            / a.len() as f64
    };
    let mut best = (f64::MAX, 0);
    for (i, s) in specs.iter().enumerate() {
        let ep = Episode::build(s, Embodiment::Robot)?;
        let d = mae(&renderer.render(&ep.scene).rgb, &frames[0]);
        if d < best.0 {
            best = (d, i);
        }
    }
    eprintln!(
        "episode {k}: {n} rows; spec {} matches frame 0 at MAE {:.3}",
        best.1, best.0
    );
    let spec = &specs[best.1];
    let mut ep = Episode::build(spec, Embodiment::Robot)?;
    let mut rendered = Vec::new();
    let mut states = Vec::new();
    for t in 0..n {
        let f = renderer.render(&ep.scene).rgb;
        let s = robot_state(&ep.scene);
        let ds_s = &state[t * 5..t * 5 + 5];
        let ds_err: f32 = s.iter().zip(ds_s).map(|(a, b)| (a - b).abs()).sum();
        eprintln!(
            "t {t:2} frame MAE {:.3} state err {:.5} action {:?}",
            mae(&f, &frames[t]),
            ds_err,
            &action[t * 5..t * 5 + 5]
        );
        rendered.push(f);
        states.push(s);
        let a = Action::from_slice(&action[t * 5..t * 5 + 5])?;
        ep.scene.step(&a)?;
    }
    eprintln!("success after replay: {}", ep.success());
    // What the policy is shown at step `step` (a 224×224 frame and the robot's state).
    let observe = |rgb: Vec<u8>, state, step| Observation {
        rgb,
        width: 224,
        height: 224,
        state,
        instruction: 0,
        task: task.name().to_string(),
        step,
    };
    if let (Some(run), Some(draws)) = (&run, get("--draws")) {
        // How often the first chunk, sampled with different noise, grasps the object.
        let device = burn::tensor::Device::flex();
        let mut runner = DiffusionPolicyRunner::load(run, &device)?.with_seed(0);
        let draws: u64 = draws.parse()?;
        let mut held = 0;
        eprintln!("spec seed {:x}", spec.seed);
        for s in std::iter::once(spec.seed).chain(0..draws) {
            let mut ep = Episode::build(spec, Embodiment::Robot)?;
            runner.seed_episode(s);
            runner.reset(task.name(), 0);
            let mut closed_at = None;
            for t in 0..8 {
                let obs = observe(renderer.render(&ep.scene).rgb, robot_state(&ep.scene), t);
                if let Command::Action(a) = runner.act(&obs)? {
                    if closed_at.is_none() && a.grip != reset_sim::Grip::Open {
                        let h = ep.scene.hand().pose;
                        closed_at = Some((t, a.grip, h.x, h.y, h.theta));
                    }
                    ep.scene.step(&a)?;
                }
            }
            held += ep.scene.held().is_some() as usize;
            eprintln!(
                "draw {s:x}: held {:?} first close {closed_at:?}",
                ep.scene.held()
            );
        }
        // The episode's own seed is drawn too.
        eprintln!("first chunk grasps on {held} of {} draws", draws + 1);
        return Ok(());
    }
    if let Some(run) = run {
        let device = burn::tensor::Device::flex();
        for (name, use_ds) in [("dataset frames", true), ("rendered frames", false)] {
            let mut runner = DiffusionPolicyRunner::load(&run, &device)?.with_seed(0);
            runner.seed_episode(7);
            runner.reset(task.name(), 0);
            let mut out = Vec::new();
            for t in 0..n.min(16) {
                let rgb = if use_ds { &frames[t] } else { &rendered[t] };
                let obs = observe(rgb.clone(), states[t], t as u64);
                if let Command::Action(a) = runner.act(&obs)? {
                    out.push(a);
                }
            }
            eprintln!("{name}:");
            for (t, a) in out.iter().enumerate() {
                eprintln!(
                    "  t {t:2} ({:.3}, {:.3}, {:.2}) {:?}   demo ({:.3}, {:.3}, {:.2}) close {}",
                    a.x,
                    a.y,
                    a.theta,
                    a.grip,
                    action[t * 5],
                    action[t * 5 + 1],
                    action[t * 5 + 2],
                    action[t * 5 + 3]
                );
            }
        }
    }
    Ok(())
}
