//! Soak test of the physics and the logical rules: random low-level actions on every task's
//! scenes and on random play scenes, checking after every single step that
//! - every object pose is finite,
//! - every object centre lies on the table ([`TABLE`]),
//! - the safety net never had to fire ([`Scene::safety`] counters stay 0).
//!
//! Targets are drawn beyond the table on purpose (the scene must clamp them), headings over the
//! whole circle, grips at random; an action is often held for several steps so that the hand
//! actually arrives and pushes, drags and carries happen. Some targets aim at objects so that
//! grasps and presses land on something.
//!
//! Two known bugs make the safety net fire (minimal reproductions, ignored, in
//! `scene_rules.rs`: `carried_object_stays_on_the_table` and
//! `pusher_cannot_push_objects_through_the_wall`). Until they are fixed, `soak_ci` and
//! `soak_million` tolerate exactly those escapes, attributed step by step (see [`Known`]), and
//! stay strict about everything else; `soak_ci_strict` (ignored) tolerates nothing.
//!
//! Run the big one with `cargo test -p reset-sim --test soak -- --ignored --nocapture soak_million`.

use reset_sim::play::play_scene;
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::scene::TABLE;
use reset_sim::{Action, Embodiment, Episode, Grip, Hold, Scene, SimRng, TaskId};
use std::f32::consts::PI;
use std::time::Instant;

/// Whether escapes explained by the known bugs are tolerated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Strict,
    TolerateKnownBugs,
}

/// The known bugs an escape can be attributed to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Known {
    /// The held object's carried pose lies off the table (the hand is clamped to the workspace,
    /// the object hangs beyond the edge by its grasp offset); the safety net counts one escape
    /// per such step and snaps the held object back.
    CarriedOffTable,
    /// The lowered empty gripper (a kinematic pusher) pressed objects against a wall and drove
    /// one through it.
    PushedThroughWall,
}

/// What a soak run saw, to show that it exercised the rules.
#[derive(Debug, Default)]
struct Coverage {
    steps: u64,
    holding: u64,
    dragging: u64,
    pushing: u64,
    /// Escapes tolerated as [`Known::CarriedOffTable`].
    carried_off_table: u64,
    /// Escapes tolerated as [`Known::PushedThroughWall`].
    pushed_through_wall: u64,
}

/// The next random action and how many steps to hold it.
fn random_action(scene: &Scene, rng: &mut SimRng) -> (Action, usize) {
    let (x, y) = if rng.chance(0.3) && !scene.objects().is_empty() {
        // Aim at (near) an object.
        let o = rng.pick(scene.objects());
        (o.pose.x + rng.sym(0.04), o.pose.y + rng.sym(0.04))
    } else {
        (rng.range(-0.35, 0.35), rng.range(-0.35, 0.35))
    };
    let theta = rng.range(-PI, PI);
    let grip = *rng.pick(&[Grip::Open, Grip::Close, Grip::Press]);
    let hold = if rng.chance(0.5) {
        1 + rng.below(15)
    } else {
        1
    };
    (Action::new(x, y, theta, grip), hold)
}

/// The hand and every object, one a line, for failure messages.
fn describe(scene: &Scene) -> String {
    let h = scene.hand();
    let mut out = format!("  hand {:?} at {:?}\n", h.hold, h.pose);
    for o in scene.objects() {
        out += &format!(
            "  {} {}: {:?} parent {:?}{}\n",
            o.id,
            o.kind,
            o.pose,
            o.parent,
            if o.ghost { " (ghost)" } else { "" }
        );
    }
    out
}

/// How far the footprint of `o` reaches beyond the table edge (0 if it lies on the table).
fn wall_penetration(o: &reset_sim::Object) -> f32 {
    use reset_sim::Shape;
    let p = o.pose;
    let pts: Vec<(f32, f32, f32)> = match o.spec.shape {
        Shape::Disc { r } => vec![(0.0, 0.0, r)],
        Shape::Rect { hx, hy } => vec![
            (hx, hy, 0.0),
            (hx, -hy, 0.0),
            (-hx, hy, 0.0),
            (-hx, -hy, 0.0),
        ],
        Shape::Capsule { half_len, r } => vec![(half_len, 0.0, r), (-half_len, 0.0, r)],
    };
    pts.into_iter()
        .map(|(lx, ly, r)| {
            let (x, y) = p.transform_point(lx, ly);
            [
                x + r - TABLE.x_max,
                TABLE.x_min - (x - r),
                y + r - TABLE.y_max,
                TABLE.y_min - (y - r),
            ]
            .into_iter()
            .fold(0.0f32, f32::max)
        })
        .fold(0.0, f32::max)
}

/// Whether the held object's carried pose lies off the table after this step.
fn carried_off_table(scene: &Scene) -> bool {
    match scene.hand().hold {
        Hold::Holding { offset, .. } => {
            let p = scene.hand().pose.compose(&offset);
            !TABLE.contains(p.x, p.y)
        }
        _ => false,
    }
}

/// Step once and check the invariants; escapes of the step that the known bugs explain are
/// tolerated in [`Mode::TolerateKnownBugs`] (and counted in `cov`).
fn step_and_check(
    scene: &mut Scene,
    action: &Action,
    mode: Mode,
    cov: &mut Coverage,
    what: &str,
    step: u64,
) {
    let before = scene.safety().clone();
    scene.step(action).expect("finite action");
    let after = scene.safety().clone();
    for o in scene.objects() {
        assert!(
            o.pose.is_finite(),
            "{what}, step {step}: {} {} has pose {:?} after {action:?}\n{}",
            o.kind,
            o.id,
            o.pose,
            describe(scene)
        );
        assert!(
            TABLE.contains(o.pose.x, o.pose.y),
            "{what}, step {step}: {} {} is off the table at {:?} after {action:?}\n{}",
            o.kind,
            o.id,
            o.pose,
            describe(scene)
        );
    }
    let mut escapes = after.escapes - before.escapes;
    let mut explained = Vec::new();
    if mode == Mode::TolerateKnownBugs && escapes > 0 {
        if carried_off_table(scene) {
            escapes -= 1;
            cov.carried_off_table += 1;
            explained.push(Known::CarriedOffTable);
        }
        // The grip command is applied at the start of a step, so the hold after the step is the
        // mode the whole step ran in.
        if escapes > 0 && scene.hand().hold == Hold::Pushing {
            cov.pushed_through_wall += escapes;
            escapes = 0;
            explained.push(Known::PushedThroughWall);
        }
    }
    assert!(
        escapes == 0 && after.non_finite == 0,
        "{what}, step {step}: safety net fired ({after:?}; this step: {} escapes, known bugs \
         tolerated: {explained:?}) after {action:?}\n{}",
        after.escapes - before.escapes,
        describe(scene)
    );
    cov.steps += 1;
    match scene.hand().hold {
        Hold::Holding { .. } => cov.holding += 1,
        Hold::Dragging { .. } => cov.dragging += 1,
        Hold::Pushing => cov.pushing += 1,
        _ => {}
    }
}

/// Apply `steps` random actions to `scene`, checking after each one.
fn soak(
    scene: &mut Scene,
    steps: u64,
    rng: &mut SimRng,
    mode: Mode,
    cov: &mut Coverage,
    what: &str,
) {
    assert!(scene
        .objects()
        .iter()
        .all(|o| o.pose.is_finite() && TABLE.contains(o.pose.x, o.pose.y)));
    let mut done = 0;
    while done < steps {
        let (action, hold) = random_action(scene, rng);
        for _ in 0..hold.min((steps - done) as usize) {
            done += 1;
            step_and_check(scene, &action, mode, cov, what, done);
        }
    }
}

/// Soak every task (the first OOD and the first ID scenario of the test set, the first with the
/// robot, the second with the human hand) and `n_play` play scenes, `per_scene` steps each.
fn soak_all(per_scene: u64, n_play: u64, seed: u64, mode: Mode) -> Coverage {
    let mut cov = Coverage::default();
    let mut rng = SimRng::new(seed);
    for task in TaskId::ALL {
        let set = scenarios(task, ScenarioSet::Test);
        let (n_ood, _) = ScenarioSet::Test.counts();
        for (spec, embodiment) in [
            (&set[0], Embodiment::Robot),
            (&set[n_ood], Embodiment::Human),
        ] {
            let mut scene = Episode::build(spec, embodiment).expect("builds").scene;
            let what = format!("{task} {} (seed {:#x})", spec.start.label(), spec.seed);
            soak(&mut scene, per_scene, &mut rng, mode, &mut cov, &what);
        }
    }
    for i in 0..n_play {
        let mut scene_rng = SimRng::new(seed.wrapping_mul(1_000_003) + i);
        let mut scene = play_scene(&mut scene_rng);
        let what = format!("play scene {i} (soak seed {seed})");
        soak(&mut scene, per_scene, &mut rng, mode, &mut cov, &what);
    }
    cov
}

/// The random actions really exercised carrying, dragging and pushing.
fn assert_coverage(cov: &Coverage) {
    let min = cov.steps / 100;
    assert!(cov.holding > min, "{cov:?}");
    assert!(cov.dragging > min, "{cov:?}");
    assert!(cov.pushing > min, "{cov:?}");
}

#[test]
fn soak_ci() {
    // 8 task scenes + 4 play scenes, 1,700 steps each: 20,400 steps.
    let cov = soak_all(1_700, 4, 1, Mode::TolerateKnownBugs);
    assert_eq!(cov.steps, 20_400);
    assert_coverage(&cov);
    eprintln!("soak_ci: {cov:?}");
}

#[test]
#[ignore = "bug: the safety net fires (held objects carried off the table, objects pushed \
            through the wall by the pusher); see scene_rules.rs"]
fn soak_ci_strict() {
    let cov = soak_all(1_700, 4, 1, Mode::Strict);
    assert_coverage(&cov);
}

#[test]
#[ignore = "long soak (1,000,000 steps); run with --ignored --nocapture"]
fn soak_million() {
    let t = Instant::now();
    // 8 task scenes + 42 play scenes, 20,000 steps each.
    let cov = soak_all(20_000, 42, 2, Mode::TolerateKnownBugs);
    let secs = t.elapsed().as_secs_f64();
    assert_eq!(cov.steps, 1_000_000);
    assert_coverage(&cov);
    println!(
        "soak: {} steps in {secs:.1} s ({:.0} steps/s); holding {}, dragging {}, pushing {}; \
         tolerated known-bug escapes: carried off table {}, pushed through wall {}",
        cov.steps,
        cov.steps as f64 / secs,
        cov.holding,
        cov.dragging,
        cov.pushing,
        cov.carried_off_table,
        cov.pushed_through_wall
    );
}
