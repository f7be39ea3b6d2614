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
//! Regression tests of three bugs found by this soak (minimal reproductions in
//! `scene_rules.rs`): pushes that never moved, drags squeezing objects through walls, objects
//! landing in containers they overhang. `soak_ci` also requires that pushes really push.
//!
//! The big one: `cargo test -p reset-sim --test soak -- --ignored --nocapture soak_million`.

use reset_sim::play::play_scene;
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::scene::TABLE;
use reset_sim::{Action, Embodiment, Episode, Grip, Hold, Scene, SimRng, TaskId};
use std::f32::consts::PI;
use std::time::Instant;

/// What a soak run saw, to show that it exercised the rules.
#[derive(Debug, Default)]
struct Coverage {
    steps: u64,
    holding: u64,
    dragging: u64,
    pushing: u64,
    /// Pushing steps on which some free object moved by 1 mm or more (pushes that pushed).
    pushed: u64,
}

/// One scene under soak.
struct Soak<'a> {
    scene: &'a mut Scene,
    what: String,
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

impl Soak<'_> {
    fn new<'a>(scene: &'a mut Scene, what: String) -> Soak<'a> {
        let s = Soak { scene, what };
        for o in s.scene.objects() {
            assert!(
                o.pose.is_finite() && TABLE.contains(o.pose.x, o.pose.y),
                "{}",
                s.what
            );
        }
        s
    }

    /// Step once and check the invariants.
    fn step_and_check(&mut self, action: &Action, cov: &mut Coverage, step: u64) {
        let poses_before: Vec<_> = self.scene.objects().iter().map(|o| o.pose).collect();
        self.scene.step(action).expect("finite action");
        let scene = &*self.scene;
        if scene.hand().hold == Hold::Pushing
            && scene
                .objects()
                .iter()
                .zip(&poses_before)
                .any(|(o, p)| o.parent.is_none() && o.pose.distance_to(p.x, p.y) >= 0.001)
        {
            cov.pushed += 1;
        }
        let ctx = || format!("{}, step {step}, after {action:?}", self.what);
        for o in scene.objects() {
            assert!(
                o.pose.is_finite() && TABLE.contains(o.pose.x, o.pose.y),
                "{}: {} {} at {:?}\n{}",
                ctx(),
                o.kind,
                o.id,
                o.pose,
                describe(scene)
            );
        }
        let safety = scene.safety();
        assert!(
            safety.escapes == 0 && safety.non_finite == 0,
            "{}: safety net fired ({safety:?})\n{}",
            ctx(),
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

    /// Apply `steps` random actions, checking after each one.
    fn run(&mut self, steps: u64, rng: &mut SimRng, cov: &mut Coverage) {
        let mut done = 0;
        while done < steps {
            let (action, hold) = random_action(self.scene, rng);
            for _ in 0..hold.min((steps - done) as usize) {
                done += 1;
                self.step_and_check(&action, cov, done);
            }
        }
    }
}

/// Soak every task (the first OOD and the first ID scenario of the test set, the first with the
/// robot, the second with the human hand) and `n_play` play scenes, `per_scene` steps each.
fn soak_all(per_scene: u64, n_play: u64, seed: u64) -> Coverage {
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
            Soak::new(&mut scene, what).run(per_scene, &mut rng, &mut cov);
        }
    }
    for i in 0..n_play {
        let mut scene_rng = SimRng::new(seed.wrapping_mul(1_000_003) + i);
        let mut scene = play_scene(&mut scene_rng);
        let what = format!("play scene {i} (soak seed {seed})");
        Soak::new(&mut scene, what).run(per_scene, &mut rng, &mut cov);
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

/// Pushes really push: a fair share of the pushing steps moved something. (With a working
/// pusher about a quarter of them do; with a pusher that stays where it was lowered, 2-3 %.)
fn assert_pushes_push(cov: &Coverage) {
    assert!(
        cov.pushed * 10 > cov.pushing,
        "only {} of {} pushing steps moved an object: {cov:?}",
        cov.pushed,
        cov.pushing
    );
}

#[test]
fn soak_ci() {
    // 8 task scenes + 4 play scenes, 1,700 steps each: 20,400 steps.
    let cov = soak_all(1_700, 4, 1);
    assert_eq!(cov.steps, 20_400);
    assert_coverage(&cov);
    assert_pushes_push(&cov);
    eprintln!("soak_ci: {cov:?}");
}

#[test]
#[ignore = "long soak (1,000,000 steps); run with --ignored --nocapture"]
fn soak_million() {
    let t = Instant::now();
    // 8 task scenes + 42 play scenes, 20,000 steps each.
    let cov = soak_all(20_000, 42, 2);
    let secs = t.elapsed().as_secs_f64();
    assert_eq!(cov.steps, 1_000_000);
    assert_coverage(&cov);
    assert_pushes_push(&cov);
    println!(
        "soak: {} steps in {secs:.1} s ({:.0} steps/s); holding {}, dragging {}, pushing {} \
         (moving something: {})",
        cov.steps,
        cov.steps as f64 / secs,
        cov.holding,
        cov.dragging,
        cov.pushing,
        cov.pushed
    );
}
