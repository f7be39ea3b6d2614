//! Integration tests of the scene's logical rules (the ones a planar physics engine cannot
//! express): grasp and release, covers and lids hiding what they cover, grasp alignment of
//! rod-like objects, dragging and pushing with the lowered gripper, the table edges (nothing is
//! carried, pushed or squeezed off the table or into a wall), rejection of non-finite actions,
//! bitwise determinism (including snapshots) and the error messages of name parsing.
//!
//! Every test builds a small scene by hand (or from a protocol scenario) and drives it only with
//! low-level actions, as a policy would. Several are regression tests named after bugs found while
//! writing them (pusher never driven, drags squeezing objects through walls, objects landing
//! in containers they do not fit).

use reset_sim::geometry::heading_error;
use reset_sim::object::{ObjectId, ObjectKind};
use reset_sim::primitive::{MotionStyle, PrimitiveExecutor};
use reset_sim::protocol::{scenarios, ScenarioSet};
use reset_sim::scene::{GRASP_ALIGN_TOL, TABLE};
use reset_sim::{
    Action, Embodiment, Episode, EpisodeSpec, Grip, Hold, Pose, Relation, Scene, Shape, SimRng,
    Start, TaskId,
};
use std::f32::consts::PI;

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

/// A robot scene with the given objects standing on the table, in order.
fn scene_with(objects: &[(ObjectKind, Pose)]) -> (Scene, Vec<ObjectId>) {
    let mut scene = Scene::new(Embodiment::Robot);
    let ids = objects.iter().map(|&(k, p)| scene.add(k, p)).collect();
    (scene, ids)
}

/// A robot scene with two objects at the table's centre, `first` added first.
fn both_at_origin(first: ObjectKind, second: ObjectKind) -> (Scene, ObjectId, ObjectId) {
    let origin = Pose::new(0.0, 0.0, 0.0);
    let (scene, ids) = scene_with(&[(first, origin), (second, origin)]);
    (scene, ids[0], ids[1])
}

/// Step the same action `n` times.
fn repeat(scene: &mut Scene, x: f32, y: f32, theta: f32, grip: Grip, n: usize) {
    let a = Action::new(x, y, theta, grip);
    for _ in 0..n {
        scene.step(&a).expect("finite action");
    }
}

/// Put the (open) hand at a pose and apply `grip` there for one step without moving.
fn grip_at(scene: &mut Scene, x: f32, y: f32, theta: f32, grip: Grip) {
    scene.set_hand_pose(Pose::new(x, y, theta));
    repeat(scene, x, y, theta, grip, 1);
}

/// Command a target with `grip` until the hand has arrived (plus `extra` steps).
fn move_to(scene: &mut Scene, x: f32, y: f32, theta: f32, grip: Grip, extra: usize) {
    for _ in 0..200 {
        let h = scene.hand().pose;
        if h.distance_to(x, y) < 1e-4 && heading_error(h.theta, theta, 1) < 1e-4 {
            break;
        }
        repeat(scene, x, y, theta, grip, 1);
    }
    let h = scene.hand().pose;
    assert!(
        h.distance_to(x, y) < 1e-4,
        "hand stuck at {h:?}, target ({x}, {y})"
    );
    repeat(scene, x, y, theta, grip, extra);
}

fn centre(scene: &Scene, id: ObjectId) -> (f32, f32) {
    let p = scene.object(id).pose;
    (p.x, p.y)
}

fn dist(a: (f32, f32), b: (f32, f32)) -> f32 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

/// Every object pose and the hand pose, as raw bits (for exact comparisons).
fn state_bits(scene: &Scene) -> Vec<[u32; 3]> {
    scene
        .objects()
        .iter()
        .map(|o| o.pose)
        .chain(std::iter::once(scene.hand().pose))
        .map(|p| [p.x.to_bits(), p.y.to_bits(), p.theta.to_bits()])
        .collect()
}

/// A deterministic action sequence for `spec`: the expert's primitives as executed on a fresh
/// build (so that grasps, drags and releases really happen), then random actions held for a
/// few steps each (so that pushes and stray drags happen too).
fn action_sequence(spec: &EpisodeSpec, seed: u64) -> Vec<Action> {
    let mut ep = Episode::build(spec, Embodiment::Robot).expect("builds");
    let task = ep.task();
    let style = MotionStyle::robot();
    let mut actions = Vec::new();
    for _ in 0..6 {
        let Some(p) = task.expert_primitive(&ep.scene, ep.instruction) else {
            break;
        };
        let Ok(mut ex) = PrimitiveExecutor::new(&ep.scene, p, &style) else {
            break;
        };
        while let Some(a) = ex.next_action(&ep.scene) {
            ep.scene.step(&a).expect("finite");
            actions.push(a);
        }
    }
    let mut rng = SimRng::new(seed);
    let grips = [Grip::Open, Grip::Close, Grip::Press];
    while actions.len() < 400 {
        let a = Action::new(
            rng.range(-0.3, 0.3),
            rng.range(-0.3, 0.3),
            rng.range(-PI, PI),
            *rng.pick(&grips),
        );
        for _ in 0..1 + rng.below(8) {
            actions.push(a);
        }
    }
    actions
}

// ---------------------------------------------------------------------------------------------
// Grasp and release
// ---------------------------------------------------------------------------------------------

#[test]
fn closing_over_a_graspable_object_grasps_it() {
    let (mut scene, ids) = scene_with(&[(ObjectKind::Block, Pose::new(-0.1, 0.05, 0.3))]);
    grip_at(&mut scene, -0.1, 0.05, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(ids[0]));
    assert!(matches!(scene.hand().hold, Hold::Holding { obj, .. } if obj == ids[0]));
}

#[test]
fn closing_over_bare_table_grasps_nothing() {
    let (mut scene, _) = scene_with(&[(ObjectKind::Block, Pose::new(-0.1, 0.05, 0.0))]);
    grip_at(&mut scene, 0.1, 0.05, 0.0, Grip::Close);
    assert_eq!(scene.held(), None);
    assert_eq!(scene.hand().hold, Hold::ClosedEmpty);
}

#[test]
fn held_object_follows_the_gripper() {
    let (mut scene, ids) = scene_with(&[(ObjectKind::Block, Pose::new(-0.1, 0.05, 0.3))]);
    let block = ids[0];
    // Grasp a little off-centre: the object keeps its offset in the gripper frame.
    grip_at(&mut scene, -0.09, 0.05, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(block));
    let offset = scene.hand().pose.relative(&scene.object(block).pose);
    let a = Action::new(0.15, -0.1, 1.0, Grip::Close);
    for _ in 0..15 {
        scene.step(&a).unwrap();
        let expect = scene.hand().pose.compose(&offset);
        let got = scene.object(block).pose;
        assert!(
            got.distance_to(expect.x, expect.y) < 1e-5,
            "{got:?} vs {expect:?}"
        );
        assert!(heading_error(got.theta, expect.theta, 1) < 1e-5);
    }
    assert!(
        scene.hand().pose.distance_to(0.15, -0.1) < 1e-4,
        "hand arrived"
    );
    assert_eq!(scene.held(), Some(block));
}

#[test]
fn a_held_object_is_up_while_the_hand_carries_it_and_down_when_it_rests() {
    // Up at the lift height (what the camera shows) only in steps in which the hand moved:
    // not while the fingers close, and down again once the hand has come to rest with it.
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Cup, Pose::new(-0.1, 0.05, 0.0)),
        (ObjectKind::Block, Pose::new(0.2, 0.2, 0.0)),
    ]);
    let (cup, block) = (ids[0], ids[1]);
    grip_at(&mut scene, -0.1, 0.05, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(cup));
    assert!(scene.is_carried(cup) && !scene.is_raised(cup) && !scene.hand_raised());
    repeat(&mut scene, 0.1, -0.1, 0.0, Grip::Close, 1);
    assert!(scene.is_raised(cup) && scene.hand_raised());
    assert!(!scene.is_raised(block), "only what is carried is up");
    move_to(&mut scene, 0.1, -0.1, 0.0, Grip::Close, 1);
    assert!(
        scene.is_carried(cup) && !scene.is_raised(cup),
        "at rest: set down"
    );
    repeat(&mut scene, 0.1, -0.1, 0.0, Grip::Open, 1);
    assert!(!scene.is_carried(cup) && !scene.hand_raised());
}

#[test]
fn releasing_over_a_bowl_puts_the_object_inside() {
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Block, Pose::new(-0.1, 0.0, 0.0)),
        (ObjectKind::Bowl, Pose::new(0.1, 0.0, 0.0)),
    ]);
    let (block, bowl) = (ids[0], ids[1]);
    grip_at(&mut scene, -0.1, 0.0, 0.0, Grip::Close);
    move_to(&mut scene, 0.1, 0.0, 0.0, Grip::Close, 1);
    repeat(&mut scene, 0.1, 0.0, 0.0, Grip::Open, 1);
    assert_eq!(scene.held(), None);
    assert_eq!(scene.object(block).parent, Some((bowl, Relation::Inside)));
    assert!(!scene.is_hidden(block), "an open bowl hides nothing");
}

#[test]
fn releasing_on_bare_table_leaves_no_parent() {
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Block, Pose::new(-0.1, 0.0, 0.0)),
        (ObjectKind::Bowl, Pose::new(0.1, 0.0, 0.0)),
    ]);
    let block = ids[0];
    grip_at(&mut scene, -0.1, 0.0, 0.0, Grip::Close);
    move_to(&mut scene, -0.1, -0.15, 0.0, Grip::Close, 1);
    repeat(&mut scene, -0.1, -0.15, 0.0, Grip::Open, 3);
    assert_eq!(scene.held(), None);
    assert_eq!(scene.object(block).parent, None);
    assert!(dist(centre(&scene, block), (-0.1, -0.15)) < 1e-3);
    // It is a free object again: the next close grasps it.
    repeat(&mut scene, -0.1, -0.15, 0.0, Grip::Close, 1);
    assert_eq!(scene.held(), Some(block));
}

// ---------------------------------------------------------------------------------------------
// Covers and lids
// ---------------------------------------------------------------------------------------------

/// A block on the table under a cup at the same spot; returns (scene, block, cup).
fn block_under_cup() -> (Scene, ObjectId, ObjectId) {
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Block, Pose::new(0.05, 0.02, 0.2)),
        (ObjectKind::Cup, Pose::new(0.052, 0.021, 0.0)),
    ]);
    scene.attach(ids[0], ids[1], Relation::Under).unwrap();
    (scene, ids[0], ids[1])
}

#[test]
fn block_under_cup_is_hidden_and_not_topmost() {
    let (scene, block, cup) = block_under_cup();
    assert!(scene.is_hidden(block));
    assert!(!scene.is_hidden(cup));
    assert_eq!(scene.topmost_at(0.05, 0.02, 0.0), Some(cup));
    assert_eq!(scene.topmost_at(0.05, 0.02, 0.01), Some(cup));
    assert!(!scene.can_grasp(block, &Pose::new(0.05, 0.02, 0.2)));
}

#[test]
fn closing_over_a_covered_block_grasps_the_cup() {
    let (mut scene, block, cup) = block_under_cup();
    grip_at(&mut scene, 0.05, 0.02, 0.2, Grip::Close);
    assert_eq!(scene.held(), Some(cup));
    assert_ne!(scene.held(), Some(block));
}

#[test]
fn lifting_the_cup_reveals_the_block_on_the_table() {
    let (mut scene, block, cup) = block_under_cup();
    let before = scene.object(block).pose;
    grip_at(&mut scene, 0.05, 0.02, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(cup));
    move_to(&mut scene, -0.15, 0.15, 0.0, Grip::Close, 2);
    assert!(!scene.is_hidden(block));
    assert_eq!(scene.object(block).parent, None, "it stays on the table");
    let after = scene.object(block).pose;
    assert!(
        after.distance_to(before.x, before.y) < 1e-3,
        "{before:?} -> {after:?}"
    );
    assert_eq!(scene.topmost_at(before.x, before.y, 0.0), Some(block));
    // Put the cup down on bare table: the block stays revealed.
    repeat(&mut scene, -0.15, 0.15, 0.0, Grip::Open, 2);
    assert_eq!(scene.object(cup).parent, None);
    assert!(!scene.is_hidden(block));
}

/// A box with a block inside and the lid on; returns (scene, box, block, lid).
fn closed_box_with_block() -> (Scene, ObjectId, ObjectId, ObjectId) {
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Box, Pose::new(0.0, 0.0, 0.05)),
        (ObjectKind::Block, Pose::new(0.02, -0.01, 0.3)),
        (ObjectKind::Lid, Pose::new(0.002, 0.001, 0.05)),
    ]);
    scene.attach(ids[1], ids[0], Relation::Inside).unwrap();
    scene.attach(ids[2], ids[0], Relation::On).unwrap();
    (scene, ids[0], ids[1], ids[2])
}

#[test]
fn lid_on_box_hides_what_is_inside() {
    let (scene, bx, block, lid) = closed_box_with_block();
    assert!(scene.is_closed(bx));
    assert!(scene.is_hidden(block));
    assert!(!scene.is_hidden(lid));
    assert_eq!(scene.topmost_at(0.02, -0.01, 0.0), Some(lid));
}

#[test]
fn lifting_the_lid_reveals_what_is_inside() {
    let (mut scene, bx, block, lid) = closed_box_with_block();
    // Closing over the hidden block takes the lid.
    grip_at(&mut scene, 0.02, -0.01, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(lid));
    move_to(&mut scene, -0.18, 0.18, 0.0, Grip::Close, 1);
    assert!(!scene.is_closed(bx));
    assert!(!scene.is_hidden(block));
    assert_eq!(scene.object(block).parent, Some((bx, Relation::Inside)));
    assert_eq!(scene.topmost_at(0.02, -0.01, 0.0), Some(block));
    repeat(&mut scene, -0.18, 0.18, 0.0, Grip::Open, 1);
    assert_eq!(scene.object(lid).parent, None);
    assert!(!scene.is_hidden(block));
}

// ---------------------------------------------------------------------------------------------
// Grasp alignment of rod-like objects
// ---------------------------------------------------------------------------------------------

/// Try to grasp a screwdriver lying at heading `obj_theta` with the gripper at `hand_theta`.
fn grasps_screwdriver(obj_theta: f32, hand_theta: f32) -> bool {
    let (mut scene, ids) = scene_with(&[(ObjectKind::Screwdriver, Pose::new(0.0, 0.0, obj_theta))]);
    assert_eq!(scene.object(ids[0]).spec.symmetry, 2);
    grip_at(&mut scene, 0.0, 0.0, hand_theta, Grip::Close);
    scene.held() == Some(ids[0])
}

#[test]
fn misaligned_gripper_cannot_grasp_a_rod() {
    let tol = GRASP_ALIGN_TOL.to_degrees();
    assert!((tol - 25.0).abs() < 1e-4);
    for obj in [0.0f32, 0.7, -2.0] {
        for off_deg in [26.0f32, 40.0, 90.0, -26.0, -60.0, 180.0 - 26.0] {
            let hand = obj + off_deg.to_radians();
            assert!(
                !grasps_screwdriver(obj, hand),
                "object at {obj}, gripper off by {off_deg} degrees grasped it"
            );
        }
    }
}

#[test]
fn aligned_gripper_grasps_a_rod_also_modulo_pi() {
    for obj in [0.0f32, 0.7, -2.0, 3.0] {
        for off_deg in [
            0.0f32,
            10.0,
            -24.0,
            24.0,
            180.0,
            180.0 - 20.0,
            -180.0 + 20.0,
        ] {
            let hand = obj + off_deg.to_radians();
            assert!(
                grasps_screwdriver(obj, hand),
                "object at {obj}, gripper off by {off_deg} degrees did not grasp it"
            );
        }
    }
}

#[test]
fn failed_grasp_then_aligned_retry_succeeds() {
    let (mut scene, ids) = scene_with(&[(ObjectKind::Screwdriver, Pose::new(0.0, 0.0, 0.0))]);
    grip_at(&mut scene, 0.0, 0.0, 1.0, Grip::Close);
    assert_eq!(scene.held(), None);
    assert_eq!(scene.hand().hold, Hold::ClosedEmpty);
    // Open, turn until aligned modulo pi, close again.
    move_to(&mut scene, 0.0, 0.0, PI, Grip::Open, 0);
    repeat(&mut scene, 0.0, 0.0, PI, Grip::Close, 1);
    assert_eq!(scene.held(), Some(ids[0]));
}

// ---------------------------------------------------------------------------------------------
// Press: drag and push
// ---------------------------------------------------------------------------------------------

#[test]
fn pressing_on_a_bowl_drags_it_and_its_contents() {
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Bowl, Pose::new(0.0, 0.0, 0.4)),
        (ObjectKind::Carrot, Pose::new(0.0, -0.005, 0.0)),
    ]);
    let (bowl, carrot) = (ids[0], ids[1]);
    scene.attach(carrot, bowl, Relation::Inside).unwrap();
    let carrot_local = scene.object(bowl).pose.relative(&scene.object(carrot).pose);
    // Press on the bowl rim, away from the carrot.
    let (px, py) = (0.0, 0.045);
    assert_eq!(scene.topmost_at(px, py, 0.0), Some(bowl));
    grip_at(&mut scene, px, py, 0.0, Grip::Press);
    assert!(matches!(scene.hand().hold, Hold::Dragging { obj, .. } if obj == bowl));
    let (dx, dy) = (0.12, -0.06);
    move_to(&mut scene, px + dx, py + dy, 0.0, Grip::Press, 10);
    assert!(
        matches!(scene.hand().hold, Hold::Dragging { obj, .. } if obj == bowl),
        "the drag slipped: {:?}",
        scene.hand().hold
    );
    let c = centre(&scene, bowl);
    assert!(
        dist(c, (dx, dy)) < 0.004,
        "bowl centre {c:?}, expected ({dx}, {dy})"
    );
    assert!(heading_error(scene.object(bowl).pose.theta, 0.4, 1) < 0.02);
    assert_eq!(scene.object(carrot).parent, Some((bowl, Relation::Inside)));
    let expect = scene.object(bowl).pose.compose(&carrot_local);
    let got = scene.object(carrot).pose;
    assert!(got.distance_to(expect.x, expect.y) < 1e-5);
    assert!(
        dist((got.x, got.y), (dx, dy - 0.005)) < 0.005,
        "carrot at {got:?}"
    );
    // Lifting ends the drag and leaves both where they are.
    repeat(&mut scene, px + dx, py + dy, 0.0, Grip::Open, 5);
    assert_eq!(scene.hand().hold, Hold::Free);
    assert!(dist(centre(&scene, bowl), c) < 0.002);
    assert_eq!(scene.object(carrot).parent, Some((bowl, Relation::Inside)));
}

#[test]
fn food_pressed_after_its_plate_was_dragged_is_dragged_too() {
    // Regression: an object put in a container has its body disabled; once the physics had
    // stepped with it disabled (the plate dragged), its collider stayed disabled until the
    // next step, so when it was pressed out of the plate its mass was 0 for one substep, the
    // drive's velocity NaN, and the food never moved again (a robot pressing on a burger in a
    // plate it had just dragged home moved nothing).
    let (mut scene, plate, burger) = both_at_origin(ObjectKind::BurgerPlate, ObjectKind::Burger);
    scene.attach(burger, plate, Relation::Inside).unwrap();
    // Drag the plate by its rim 6 cm to the left.
    grip_at(&mut scene, 0.055, 0.0, 0.0, Grip::Press);
    assert!(matches!(scene.hand().hold, Hold::Dragging { obj, .. } if obj == plate));
    move_to(&mut scene, -0.005, 0.0, 0.0, Grip::Press, 3);
    repeat(&mut scene, -0.005, 0.0, 0.0, Grip::Open, 3);
    let (bx, by) = centre(&scene, burger);
    assert!(
        dist((bx, by), (-0.06, 0.0)) < 0.005,
        "burger at ({bx}, {by})"
    );
    // Press on the burger and drag it 4 cm up.
    grip_at(&mut scene, bx + 0.02, by, 0.0, Grip::Press);
    assert!(matches!(scene.hand().hold, Hold::Dragging { obj, .. } if obj == burger));
    move_to(&mut scene, bx + 0.02, by + 0.04, 0.0, Grip::Press, 3);
    let got = centre(&scene, burger);
    assert!(
        dist(got, (bx, by + 0.04)) < 0.005,
        "burger at {got:?}, expected ({bx}, {})",
        by + 0.04
    );
    assert_eq!(scene.safety().non_finite, 0, "a pose went non-finite");
}

#[test]
fn a_plate_dragged_off_a_stack_stays_above_the_plate_below() {
    // The burger plate is added first (a lower id) and stacked on the banana plate, as in
    // serve's blocked start. Slid off, it must still be drawn (and found) above the plate
    // it rested on while they overlap, not slip under it by id.
    let (mut scene, top, bottom) = both_at_origin(ObjectKind::BurgerPlate, ObjectKind::BananaPlate);
    scene.attach(top, bottom, Relation::On).unwrap();
    let above = |scene: &Scene| {
        let order = scene.draw_order();
        let at = |id| order.iter().position(|&o| o == id).unwrap();
        at(top) > at(bottom)
    };
    assert!(above(&scene));
    grip_at(&mut scene, 0.0, 0.0, 0.0, Grip::Press);
    assert!(matches!(scene.hand().hold, Hold::Dragging { obj, .. } if obj == top));
    move_to(&mut scene, 0.04, 0.0, 0.0, Grip::Press, 2);
    assert_eq!(scene.object(top).parent, None);
    assert!(dist(centre(&scene, top), (0.04, 0.0)) < 0.01);
    assert!(above(&scene), "{:?}", scene.draw_order());
    // Where the two overlap, the slid plate is the one on top.
    assert_eq!(scene.topmost_at(0.02, 0.0, 0.0), Some(top));
    // Let go: it stays above.
    repeat(&mut scene, 0.04, 0.0, 0.0, Grip::Open, 2);
    assert!(above(&scene));
}

#[test]
fn pressing_on_bare_table_pushes_a_block() {
    let (mut scene, ids) = scene_with(&[(ObjectKind::Block, Pose::new(0.0, 0.0, 0.0))]);
    let block = ids[0];
    grip_at(&mut scene, -0.08, 0.0, 0.0, Grip::Press);
    assert_eq!(scene.hand().hold, Hold::Pushing);
    move_to(&mut scene, 0.1, 0.0, 0.0, Grip::Press, 5);
    assert_eq!(scene.hand().hold, Hold::Pushing);
    let (x, y) = centre(&scene, block);
    // The pusher disc (r 1.2 cm) ends at x = 0.1; the block (half 2 cm) is in front of it.
    assert!(x > 0.1, "block only reached x = {x}");
    assert!(y.abs() < 0.02, "block drifted sideways to y = {y}");
    assert_eq!(scene.object(block).parent, None, "it stays on the table");
    assert!(TABLE.contains(x, y));
    assert_eq!(scene.safety().escapes, 0);
}

// ---------------------------------------------------------------------------------------------
// Table edges: nothing leaves the table, nothing is pressed into a wall
// ---------------------------------------------------------------------------------------------

/// How far the footprint of object `id` reaches beyond the table edge (0 if on the table).
fn wall_penetration(scene: &Scene, id: ObjectId) -> f32 {
    let o = scene.object(id);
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

/// Contact tolerance: how far an object may reach into a wall.
const WALL_TOLERANCE: f32 = 0.005;

#[test]
fn carried_object_stays_on_the_table() {
    // Grasp the lid 7 cm from its centre and carry it toward the far side of the table: the
    // hand may reach the workspace edge, the lid's centre would then hang 7 cm beyond it.
    let (mut scene, ids) = scene_with(&[(ObjectKind::Lid, Pose::new(0.1, 0.0, 0.0))]);
    let lid = ids[0];
    grip_at(&mut scene, 0.03, 0.0, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(lid));
    let offset = scene.hand().pose.relative(&scene.object(lid).pose);
    for t in 0..15 {
        scene
            .step(&Action::new(0.35, 0.0, 0.0, Grip::Close))
            .unwrap();
        let p = scene.object(lid).pose;
        let expect = scene.hand().pose.compose(&offset);
        assert!(
            TABLE.contains(p.x, p.y),
            "step {t}: lid centre off the table at {p:?}"
        );
        assert!(
            p.distance_to(expect.x, expect.y) < 1e-5,
            "step {t}: the lid at {p:?} is not where the gripper carries it ({expect:?})"
        );
        assert_eq!(
            scene.safety().escapes,
            0,
            "step {t}: safety net fired, lid at {p:?}"
        );
    }
    // Released at the edge, it lands on the table.
    repeat(&mut scene, 0.35, 0.0, 0.0, Grip::Open, 2);
    let p = scene.object(lid).pose;
    assert!(
        TABLE.contains(p.x, p.y) && scene.safety().escapes == 0,
        "{p:?}"
    );
}

#[test]
fn pusher_cannot_press_objects_into_the_wall() {
    let mut failures = Vec::new();
    for kind in [
        ObjectKind::Banana,
        ObjectKind::Carrot,
        ObjectKind::Screwdriver,
        ObjectKind::Block,
        ObjectKind::Burger,
        ObjectKind::Cup,
    ] {
        // The object lies along the near wall, 2 mm from it; the pusher comes straight at it
        // and is commanded beyond the wall (the scene clamps the target to the workspace).
        let (_, hy) = kind.spec().shape.half_extents();
        let (mut scene, ids) = scene_with(&[(kind, Pose::new(0.0, TABLE.y_min + hy + 0.002, 0.0))]);
        let id = ids[0];
        grip_at(&mut scene, 0.0, -0.15, 0.0, Grip::Press);
        assert_eq!(scene.hand().hold, Hold::Pushing);
        for t in 0..15 {
            scene
                .step(&Action::new(0.0, -0.35, 0.0, Grip::Press))
                .unwrap();
            let (p, hand) = (scene.object(id).pose, scene.hand().pose);
            let pen = wall_penetration(&scene, id);
            let problem = if scene.safety().escapes > 0 {
                Some("pushed through the wall (safety net fired)".to_string())
            } else if pen > WALL_TOLERANCE {
                Some(format!("pressed {:.1} mm into the wall", pen * 1000.0))
            } else {
                None
            };
            if let Some(problem) = problem {
                failures.push(format!(
                    "{kind}, step {t}: {problem}; object {p:?}, hand {hand:?}"
                ));
                break;
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn dragged_object_cannot_squeeze_another_through_the_wall() {
    // A screwdriver lies at an angle 2 mm from the right wall; the box is dragged into it,
    // toward the wall.
    let theta = 0.3f32;
    let reach = 0.07 * theta.cos() + 0.012; // half length along x, plus the radius
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Box, Pose::new(0.0, 0.0, 0.0)),
        (
            ObjectKind::Screwdriver,
            Pose::new(TABLE.x_max - reach - 0.002, 0.0, theta),
        ),
    ]);
    assert!(wall_penetration(&scene, ids[1]) == 0.0);
    let (bx, driver) = (ids[0], ids[1]);
    grip_at(&mut scene, 0.0, 0.0, 0.0, Grip::Press);
    assert!(matches!(scene.hand().hold, Hold::Dragging { obj, .. } if obj == bx));
    for t in 0..15 {
        scene
            .step(&Action::new(0.35, 0.0, 0.0, Grip::Press))
            .unwrap();
        let p = scene.object(driver).pose;
        assert_eq!(
            scene.safety().escapes,
            0,
            "step {t}: the screwdriver escaped, now {p:?}"
        );
        let pen = wall_penetration(&scene, driver);
        assert!(
            pen <= WALL_TOLERANCE,
            "step {t}: screwdriver {:.1} mm in the wall",
            pen * 1e3
        );
    }
}

#[test]
fn object_released_inside_a_container_lies_within_it() {
    // Release the burger with its centre just inside the bowl's rim.
    let (mut scene, ids) = scene_with(&[
        (ObjectKind::Bowl, Pose::new(0.1, 0.0, 0.0)),
        (ObjectKind::Burger, Pose::new(0.1, -0.15, 0.0)),
    ]);
    let (bowl, burger) = (ids[0], ids[1]);
    grip_at(&mut scene, 0.1, -0.15, 0.0, Grip::Close);
    assert_eq!(scene.held(), Some(burger));
    move_to(&mut scene, 0.1 + 0.06, 0.0, 0.0, Grip::Close, 0);
    repeat(&mut scene, 0.16, 0.0, 0.0, Grip::Open, 1);
    let r_bowl = scene.object(bowl).spec.shape.bounding_radius();
    let r_burger = scene.object(burger).spec.shape.bounding_radius();
    let d = dist(centre(&scene, burger), centre(&scene, bowl));
    if scene.object(burger).parent == Some((bowl, Relation::Inside)) {
        assert!(
            d + r_burger <= r_bowl + 0.002,
            "the burger (r {r_burger}) is inside the bowl (r {r_bowl}) with its centre {d:.3} m \
             from the bowl's: it hangs {:.1} cm outside the bowl",
            (d + r_burger - r_bowl) * 100.0
        );
    }
    // Wherever it went, dragging the bowl against the wall keeps the burger on the table.
    grip_at(&mut scene, 0.07, 0.0, 0.0, Grip::Press);
    for t in 0..12 {
        scene
            .step(&Action::new(0.35, 0.0, 0.0, Grip::Press))
            .unwrap();
        let (x, y) = centre(&scene, burger);
        assert!(
            TABLE.contains(x, y),
            "step {t}: burger centre off the table at ({x}, {y})"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Invalid actions
// ---------------------------------------------------------------------------------------------

#[test]
fn non_finite_actions_are_rejected_and_change_nothing() {
    let spec = scenarios(TaskId::CarrotBowl, ScenarioSet::Test)[0].clone();
    let mut scene = Episode::build(&spec, Embodiment::Robot).unwrap().scene;
    // Get something in motion: press on the bowl and start dragging it.
    let bowl = scene.find(ObjectKind::Bowl).unwrap();
    let b = scene.object(bowl).pose;
    grip_at(&mut scene, b.x, b.y, 0.0, Grip::Press);
    repeat(&mut scene, b.x + 0.1, b.y, 0.0, Grip::Press, 1);
    assert!(matches!(scene.hand().hold, Hold::Dragging { .. }));
    let before = state_bits(&scene);
    let hold = scene.hand().hold;
    let steps = scene.steps();
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
    for v in bad {
        for grip in [Grip::Open, Grip::Close, Grip::Press] {
            for a in [
                Action::new(v, 0.0, 0.0, grip),
                Action::new(0.0, v, 0.0, grip),
                Action::new(0.0, 0.0, v, grip),
            ] {
                assert!(scene.step(&a).is_err(), "{a:?} accepted");
                assert!(a.validate().is_err());
            }
        }
    }
    assert_eq!(state_bits(&scene), before);
    assert_eq!(scene.hand().hold, hold);
    assert_eq!(scene.steps(), steps);
    // The scene still steps normally afterwards.
    scene.step(&Action::new(0.0, 0.0, 0.0, Grip::Open)).unwrap();
    assert_eq!(scene.steps(), steps + 1);
}

#[test]
fn action_from_slice_rejects_wrong_lengths_and_non_finite_values() {
    for len in [0, 1, 4, 6, 10] {
        let v = vec![0.0f32; len];
        let err = Action::from_slice(&v).unwrap_err().to_string();
        assert!(err.contains(&len.to_string()) && err.contains('5'), "{err}");
    }
    for i in 0..Action::DIM {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut v = [0.1f32, -0.1, 0.5, 0.0, 0.0];
            v[i] = bad;
            assert!(Action::from_slice(&v).is_err(), "accepted {v:?}");
        }
    }
    let a = Action::from_slice(&[0.1, -0.1, 0.5, 0.0, 0.0]).unwrap();
    assert_eq!(a, Action::new(0.1, -0.1, 0.5, Grip::Open));
    assert_eq!(
        Action::from_slice(&[0.0, 0.0, 0.0, 1.0, 1.0]).unwrap().grip,
        Grip::Close
    );
    assert_eq!(
        Action::from_slice(&[0.0, 0.0, 0.0, 0.2, 0.7]).unwrap().grip,
        Grip::Press
    );
    for grip in [Grip::Open, Grip::Close, Grip::Press] {
        let a = Action::new(0.01, 0.02, -1.0, grip);
        assert_eq!(Action::from_slice(&a.to_vec()).unwrap(), a);
    }
}

// ---------------------------------------------------------------------------------------------
// Determinism
// ---------------------------------------------------------------------------------------------

#[test]
fn same_spec_and_actions_give_bitwise_identical_scenes() {
    for task in TaskId::ALL {
        let set = scenarios(task, ScenarioSet::Test);
        for spec in [&set[0], &set[set.len() - 1]] {
            let actions = action_sequence(spec, 11);
            let mut a = Episode::build(spec, Embodiment::Robot).unwrap().scene;
            let mut b = Episode::build(spec, Embodiment::Robot).unwrap().scene;
            assert_eq!(state_bits(&a), state_bits(&b), "{task} start differs");
            for (t, act) in actions.iter().enumerate() {
                a.step(act).unwrap();
                b.step(act).unwrap();
                assert_eq!(
                    state_bits(&a),
                    state_bits(&b),
                    "{task} diverged at step {t}"
                );
                assert_eq!(a.held(), b.held());
            }
        }
    }
}

#[test]
fn snapshot_continues_bitwise_identically() {
    for task in TaskId::ALL {
        let spec = &scenarios(task, ScenarioSet::Test)[1];
        let actions = action_sequence(spec, 23);
        for cut in [actions.len() / 5, actions.len() / 2, actions.len() - 50] {
            let mut original = Episode::build(spec, Embodiment::Robot).unwrap().scene;
            for act in &actions[..cut] {
                original.step(act).unwrap();
            }
            let mut snapshot = original.clone();
            for act in &actions[cut..] {
                original.step(act).unwrap();
                snapshot.step(act).unwrap();
            }
            assert_eq!(
                state_bits(&original),
                state_bits(&snapshot),
                "{task}: snapshot at step {cut} diverged"
            );
            assert_eq!(original.held(), snapshot.held());
            let parents = |s: &Scene| s.objects().iter().map(|o| o.parent).collect::<Vec<_>>();
            assert_eq!(parents(&original), parents(&snapshot));
        }
    }
}

#[test]
fn restore_rewinds_a_scene_to_its_snapshot() {
    let spec = &scenarios(TaskId::RevealBlock, ScenarioSet::Test)[2];
    let actions = action_sequence(spec, 5);
    let mut scene = Episode::build(spec, Embodiment::Robot).unwrap().scene;
    let cut = actions.len() / 3;
    for act in &actions[..cut] {
        scene.step(act).unwrap();
    }
    let snap = scene.snapshot();
    for act in &actions[cut..] {
        scene.step(act).unwrap();
    }
    let first = state_bits(&scene);
    // Rewind the same scene and replay the rest: identical bits again.
    scene.restore(&snap);
    assert_eq!(scene.steps(), cut as u64);
    for act in &actions[cut..] {
        scene.step(act).unwrap();
    }
    assert_eq!(state_bits(&scene), first);
}

// ---------------------------------------------------------------------------------------------
// Names
// ---------------------------------------------------------------------------------------------

#[test]
fn unknown_task_name_lists_the_valid_ones() {
    let err = "nope".parse::<TaskId>().unwrap_err().to_string();
    assert!(err.contains("nope"), "{err}");
    for name in ["carrot_bowl", "reveal_block", "screwdriver_rack", "serve"] {
        assert!(err.contains(name), "'{err}' does not list {name}");
    }
    for task in TaskId::ALL {
        assert_eq!(task.name().parse::<TaskId>().unwrap(), task);
    }
}

#[test]
fn unknown_start_variant_lists_the_valid_ones() {
    let err = Start::parse(TaskId::RevealBlock, "bogus")
        .unwrap_err()
        .to_string();
    assert!(err.contains("bogus"), "{err}");
    for name in ["id", "under_cup", "in_box", "both"] {
        assert!(err.contains(name), "'{err}' does not list {name}");
    }
    assert_eq!(Start::parse(TaskId::RevealBlock, "id").unwrap(), Start::Id);
    assert_eq!(
        Start::parse(TaskId::RevealBlock, "in_box").unwrap(),
        Start::Ood("in_box".into())
    );
}

// ---------------------------------------------------------------------------------------------
// Human rearrangers
// ---------------------------------------------------------------------------------------------

/// Run a task's human rearranger on `scene` until it stops (at most `max` primitives); the
/// primitives' classes in order.
fn human_rearranges(task: TaskId, scene: &mut Scene, seed: u64, max: usize) -> Vec<&'static str> {
    let mut rng = SimRng::new(seed);
    let style = MotionStyle::human(&mut rng);
    let mut classes = Vec::new();
    while let Some(p) = task.task().human_primitive(scene, 0, &mut rng) {
        assert!(
            classes.len() < max,
            "{task}: still rearranging after {classes:?}"
        );
        classes.push(p.class().name());
        let mut ex = PrimitiveExecutor::new(scene, p, &style).expect("executable");
        while let Some(a) = ex.next_action(scene) {
            scene.step(&a).expect("finite");
        }
    }
    classes
}

#[test]
fn a_person_slides_a_straight_but_displaced_screwdriver_back_to_its_spot() {
    // Straight, but 5.5 cm from where the demos start it (tolerance 5 cm): another turn
    // would change nothing, so the person slides it back, once.
    let mut scene = Scene::new(Embodiment::Human);
    scene.add(ObjectKind::Rack, Pose::new(0.0, 0.19, 0.0));
    scene.add(ObjectKind::Screwdriver, Pose::new(-0.019, -0.156, 0.07));
    let task = TaskId::ScrewdriverRack;
    assert!(!task.task().in_distribution(&scene, 0));
    for seed in 0..5 {
        let mut s = scene.clone();
        let classes = human_rearranges(task, &mut s, seed, 3);
        assert_eq!(classes, ["push_pull"], "seed {seed}");
        assert!(task.task().in_distribution(&s, 0), "seed {seed}");
    }
    // Turned far off, the person turns it first.
    let mut turned = Scene::new(Embodiment::Human);
    turned.add(ObjectKind::Rack, Pose::new(0.0, 0.19, 0.0));
    turned.add(ObjectKind::Screwdriver, Pose::new(0.0, -0.12, 1.8));
    let classes = human_rearranges(task, &mut turned, 0, 3);
    assert_eq!(classes.first(), Some(&"rotate"));
    assert!(task.task().in_distribution(&turned, 0));
}
