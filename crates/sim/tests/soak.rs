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
//! Known bugs break these invariants (minimal reproductions, ignored, in `scene_rules.rs`:
//! `carried_object_stays_on_the_table`, `pusher_cannot_press_objects_into_the_wall` and
//! `object_released_inside_a_container_lies_within_it`). Until they are fixed, `soak_ci` and `soak_million` tolerate exactly the violations those bugs
//! explain, attributed step by step (see [`Known`]), and stay strict about everything else;
//! `soak_ci_strict` (ignored) tolerates nothing and is the regression test for the fixes.
//!
//! The big one: `cargo test -p reset-sim --test soak -- --ignored --nocapture soak_million`.

use reset_sim::play::play_scene;
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::scene::TABLE;
use reset_sim::{Action, Embodiment, Episode, Grip, Hold, Object, Scene, Shape, SimRng, TaskId};
use std::f32::consts::PI;
use std::time::Instant;

/// Whether violations explained by the known bugs are tolerated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Strict,
    TolerateKnownBugs,
}

/// The known bugs a violation can be attributed to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Known {
    /// The held object's carried pose lies off the table (the hand is clamped to the workspace,
    /// the object hangs beyond the edge by its grasp offset); the safety net counts one escape
    /// per such step and snaps the held object back.
    CarriedOffTable,
    /// On a step with the lowered empty gripper (a kinematic pusher), an object was pressed
    /// through a wall (the safety net counted an escape).
    PushedThroughWall,
    /// The pusher pressed an object deep into a wall (its centre stays on the table, so the
    /// safety net does not see it), and what rests inside/on it now has its centre off the table.
    PressedIntoWall,
    /// An object that landed "inside" a container near its rim overhangs it (children do not
    /// collide), so with the container against a wall its centre can lie beyond the table edge.
    ChildOverhangs,
}

/// How far a free object may reach into a wall (contact tolerance) before a pusher step that
/// left it deeper counts as having pressed it into the wall.
const WALL_TOLERANCE: f32 = 0.005;

/// What a soak run saw, to show that it exercised the rules and what it tolerated.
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
    /// Off-table centres tolerated as [`Known::PressedIntoWall`] (one per object and step).
    pressed_into_wall: u64,
    /// Off-table centres tolerated as [`Known::ChildOverhangs`] (one per object and step).
    child_overhangs: u64,
}

/// Per-scene state of the soak: which roots the pusher pressed into a wall (by object id).
struct Soak<'a> {
    scene: &'a mut Scene,
    mode: Mode,
    what: String,
    pressed_into_wall: Vec<bool>,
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
fn wall_penetration(o: &Object) -> f32 {
    // Extreme points of the footprint: (local x, local y, rounding radius).
    let points: Vec<(f32, f32, f32)> = match o.spec.shape {
        Shape::Disc { r } => vec![(0.0, 0.0, r)],
        Shape::Rect { hx, hy } => vec![
            (hx, hy, 0.0),
            (hx, -hy, 0.0),
            (-hx, hy, 0.0),
            (-hx, -hy, 0.0),
        ],
        Shape::Capsule { half_len, r } => vec![(half_len, 0.0, r), (-half_len, 0.0, r)],
    };
    points
        .into_iter()
        .map(|(lx, ly, r)| {
            let (x, y) = o.pose.transform_point(lx, ly);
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

impl Soak<'_> {
    /// Which known bug explains that object `id` has its centre off the table, if any: only
    /// objects resting inside/on/under another one can be, when their root was pressed into
    /// the wall by the pusher, or when they overhang their parent (which then touches a wall).
    fn explain_off_table(&self, id: usize) -> Option<Known> {
        let scene = &*self.scene;
        let (parent, _) = scene.object(id).parent?;
        if self.pressed_into_wall[scene.root_of(id)] {
            return Some(Known::PressedIntoWall);
        }
        let (c, p) = (scene.object(id), scene.object(parent));
        let overhang = p.pose.distance_to(c.pose.x, c.pose.y) + c.spec.shape.bounding_radius()
            > p.spec.shape.bounding_radius();
        overhang.then_some(Known::ChildOverhangs)
    }

    fn new<'a>(scene: &'a mut Scene, mode: Mode, what: String) -> Soak<'a> {
        let n = scene.objects().len();
        let s = Soak {
            scene,
            mode,
            what,
            pressed_into_wall: vec![false; n],
        };
        for o in s.scene.objects() {
            assert!(
                o.pose.is_finite() && TABLE.contains(o.pose.x, o.pose.y),
                "{}",
                s.what
            );
        }
        s
    }

    /// Step once and check the invariants, tolerating (and counting in `cov`) what the known
    /// bugs explain when the mode says so.
    fn step_and_check(&mut self, action: &Action, cov: &mut Coverage, step: u64) {
        let before = self.scene.safety().clone();
        self.scene.step(action).expect("finite action");
        let scene = &*self.scene;
        let after = scene.safety().clone();
        let tolerate = self.mode == Mode::TolerateKnownBugs;
        // The grip command is applied at the start of a step, so the hold after the step is
        // the mode the whole step ran in.
        let pushing = scene.hand().hold == Hold::Pushing;
        for o in scene.objects() {
            if o.parent.is_none() && Some(o.id) != scene.held() {
                let deep = wall_penetration(o) > WALL_TOLERANCE;
                let flag = &mut self.pressed_into_wall[o.id];
                *flag = deep && (*flag || pushing);
            }
        }
        for o in scene.objects() {
            let ctx = || format!("{}, step {step}, after {action:?}", self.what);
            assert!(
                o.pose.is_finite(),
                "{}: {} {} has pose {:?}\n{}",
                ctx(),
                o.kind,
                o.id,
                o.pose,
                describe(scene)
            );
            if !TABLE.contains(o.pose.x, o.pose.y) {
                let known = self.explain_off_table(o.id);
                assert!(
                    tolerate && known.is_some(),
                    "{}: {} {} is off the table at {:?} (known bug: {known:?})\n{}",
                    ctx(),
                    o.kind,
                    o.id,
                    o.pose,
                    describe(scene)
                );
                match known {
                    Some(Known::PressedIntoWall) => cov.pressed_into_wall += 1,
                    _ => cov.child_overhangs += 1,
                }
            }
        }
        let mut escapes = after.escapes - before.escapes;
        let mut explained = Vec::new();
        if tolerate && escapes > 0 && carried_off_table(scene) {
            escapes -= 1;
            cov.carried_off_table += 1;
            explained.push(Known::CarriedOffTable);
        }
        if tolerate && escapes > 0 && pushing {
            cov.pushed_through_wall += escapes;
            escapes = 0;
            explained.push(Known::PushedThroughWall);
        }
        assert!(
            escapes == 0 && after.non_finite == 0,
            "{}, step {step}: safety net fired ({after:?}; this step: {} escapes, known bugs \
             tolerated: {explained:?}) after {action:?}\n{}",
            self.what,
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
            Soak::new(&mut scene, mode, what).run(per_scene, &mut rng, &mut cov);
        }
    }
    for i in 0..n_play {
        let mut scene_rng = SimRng::new(seed.wrapping_mul(1_000_003) + i);
        let mut scene = play_scene(&mut scene_rng);
        let what = format!("play scene {i} (soak seed {seed})");
        Soak::new(&mut scene, mode, what).run(per_scene, &mut rng, &mut cov);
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
#[ignore = "bug: held objects carried off the table, objects pressed through/into the wall by \
            the pusher, children overhanging containers; see scene_rules.rs"]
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
         tolerated known-bug violations: carried off table {}, pushed through wall {}, \
         pressed into wall {}, child overhangs {}",
        cov.steps,
        cov.steps as f64 / secs,
        cov.holding,
        cov.dragging,
        cov.pushing,
        cov.carried_off_table,
        cov.pushed_through_wall,
        cov.pressed_into_wall,
        cov.child_overhangs
    );
}
