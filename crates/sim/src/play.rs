//! Task-agnostic robot play: random scenes built from all tasks' objects and random feasible
//! primitives on them (the paper's teleoperated play data, here scripted).

use crate::geometry::{wrap_angle, Pose};
use crate::object::{ObjectId, ObjectKind, ObjectSpec};
use crate::primitive::{MotionStyle, Primitive, PrimitiveClass, PrimitiveExecutor};
use crate::rng::SimRng;
use crate::scene::{Embodiment, Relation, Scene, WORKSPACE};

const MOVABLE: [ObjectKind; 11] = [
    ObjectKind::Carrot,
    ObjectKind::Bowl,
    ObjectKind::Block,
    ObjectKind::Cup,
    ObjectKind::Box,
    ObjectKind::Lid,
    ObjectKind::Screwdriver,
    ObjectKind::Burger,
    ObjectKind::Banana,
    ObjectKind::BurgerPlate,
    ObjectKind::BananaPlate,
];

/// A random scene of 3–6 objects from every task, some of them stacked (carrot in bowl, block
/// in box, lid on box, food on a plate, cup over the block).
pub fn play_scene(rng: &mut SimRng) -> Scene {
    let mut scene = Scene::new(Embodiment::Robot);
    let mut kinds: Vec<ObjectKind> = MOVABLE.to_vec();
    // Fisher–Yates with our own generator, then keep the first n.
    for i in (1..kinds.len()).rev() {
        kinds.swap(i, rng.below(i + 1));
    }
    let n = 3 + rng.below(4);
    let mut placed: Vec<(ObjectId, f32)> = Vec::new();
    for &kind in kinds.iter().take(n) {
        let r = kind.spec().shape.bounding_radius();
        let area = WORKSPACE.inset(r.min(0.1) + 0.01);
        for _ in 0..100 {
            let (x, y) = (
                rng.range(area.x_min, area.x_max),
                rng.range(area.y_min, area.y_max),
            );
            let clear = placed
                .iter()
                .all(|&(o, ro)| scene.object(o).pose.distance_to(x, y) > r + ro + 0.01);
            if clear {
                let id = scene.add(kind, Pose::new(x, y, rng.sym(std::f32::consts::PI)));
                placed.push((id, r));
                break;
            }
        }
    }
    stack_some(&mut scene, rng);
    scene
}

/// Move some small objects into containers they can sit in.
fn stack_some(scene: &mut Scene, rng: &mut SimRng) {
    let pairs = [
        (ObjectKind::Carrot, ObjectKind::Bowl, Relation::Inside),
        (ObjectKind::Block, ObjectKind::Box, Relation::Inside),
        (
            ObjectKind::Burger,
            ObjectKind::BurgerPlate,
            Relation::Inside,
        ),
        (
            ObjectKind::Banana,
            ObjectKind::BananaPlate,
            Relation::Inside,
        ),
        (ObjectKind::Lid, ObjectKind::Box, Relation::On),
    ];
    for (child, parent, rel) in pairs {
        if let (Some(c), Some(p)) = (scene.find(child), scene.find(parent)) {
            if scene.object(c).parent.is_none() && rng.chance(0.4) {
                let pp = scene.object(p).pose;
                let (x, y) = pp.transform_point(rng.sym(0.01), rng.sym(0.01));
                move_to(scene, c, Pose::new(x, y, scene.object(c).pose.theta));
                let _ = scene.attach(c, p, rel);
            }
        }
    }
    if let (Some(cup), Some(block)) = (scene.find(ObjectKind::Cup), scene.find(ObjectKind::Block)) {
        if scene.object(block).parent.is_none() && rng.chance(0.3) {
            let b = scene.object(block).pose;
            move_to(scene, cup, Pose::new(b.x, b.y, 0.0));
            let _ = scene.attach(block, cup, Relation::Under);
        }
    }
}

fn move_to(scene: &mut Scene, id: ObjectId, pose: Pose) {
    scene.teleport(id, pose);
}

/// How often a teleoperator at play uses each primitive class on an object (push-pull,
/// pick-and-place, rotate, as [`PrimitiveClass::ALL`]): covers (cups, lids) are mostly
/// lifted, since sliding one drags what is under it; other graspable things are lifted,
/// slid or turned; what cannot be grasped (plates, bowls, boxes) is slid or turned. Play is
/// still task-agnostic (no task's goal is in it), but not uniform over classes: from a
/// top-down flow a lift and a slide look alike, and these habits are what tells them apart.
///
/// Covers were lifted 70% of the time (slid 20%) until the simulator's press fix (play
/// generator 7): before it, a lid pressed on a box that had moved did not slide, so few of
/// play's cover slides moved anything. With the slides real, the reduction policy trained on
/// play read people lifting the cup off the block as drags (which take the block along):
/// reveal_block's anchors at hand-over fell from 97.5% to 85 / 91 / 61% over three reduction
/// splits (validation set). A teleoperator who knows that a slid cover drags what is under it
/// slides one rarely: at 80% lifts and 10% slides (play generator 8) the same splits anchored
/// 97.5 / 96 / 96%.
pub fn class_weights(spec: &ObjectSpec) -> [f32; 3] {
    match (spec.graspable, spec.cover || spec.lid) {
        (true, true) => [0.1, 0.8, 0.1],
        (true, false) => [0.3, 0.45, 0.25],
        (false, _) => [0.7, 0.0, 0.3],
    }
}

/// How often a play pick-and-place sets the object down at the heading it had, as people
/// and robots mostly do; the others turn it by up to ±1.2 rad. When every placement turned,
/// a flow that only translated an object was always a push in play, and the reduction policy
/// reduced a human lifting a cup off a block to a drag that took the block along
/// (reveal_block: 0 of 20 such drags succeeded; see the README).
pub const PLACE_KEEPS_HEADING: f32 = 0.5;

/// How far (metres, each axis) from an object's middle play takes hold of it or presses on
/// it, where nothing rests there ([`act_point`]). An object carried or slid moves the same wherever it is held, so its flow cannot say
/// where the gripper was; when play acted anywhere on the object (up to 0.8 of its half
/// extents), positions on held-out play were off by a median 4.5 cm. The controller takes a
/// lift's and a turn's point from the flow's moved group's centre (a drag's from its rim),
/// which is where play now acts. (A turn's point could be read from the flow instead — the
/// fixed point of the motion — had play turned objects about any point; pressing there cost
/// screwdriver_rack's controller 5 points of anchors, 43.75% → 38.75%, so play presses the
/// middle for turns too.)
pub const GRASP_SPREAD: f32 = 0.01;

fn play_class(spec: &ObjectSpec, rng: &mut SimRng) -> PrimitiveClass {
    let w = class_weights(spec);
    let mut u = rng.uniform() * w.iter().sum::<f32>();
    for (class, weight) in PrimitiveClass::ALL.into_iter().zip(w) {
        if u < weight {
            return class;
        }
        u -= weight;
    }
    PrimitiveClass::Rotate
}

/// Where play's gripper acts on object `id`: on the object itself, near its middle
/// ([`GRASP_SPREAD`]) as a teleoperator takes hold of a thing; where something rests on the
/// middle (food on a plate, a lid on a box), at a free point of it (up to 0.8 of its half
/// extents, by rejection). `None` where no free point was found.
///
/// Why the object itself: the gripper takes whatever is on top, and pressing on a banana in its
/// plate to drag or turn the plate moves nothing (the food stays in its container). Pressing
/// the middle of a plate with food on it made 5 of one play episode's 6 primitives on that
/// plate change nothing; such clips teach the reduction policy that a still flow is a push.
fn act_point(scene: &Scene, id: ObjectId, rng: &mut SimRng) -> Option<(f32, f32)> {
    let o = scene.object(id);
    let (hx, hy) = o.spec.shape.half_extents();
    let middle = o.pose.transform_point(
        rng.sym((hx * 0.8).min(GRASP_SPREAD)),
        rng.sym((hy * 0.8).min(GRASP_SPREAD)),
    );
    let on_it = |(x, y): (f32, f32)| scene.topmost_at(x, y, 0.0) == Some(id);
    if on_it(middle) {
        return Some(middle);
    }
    (0..20)
        .map(|_| o.pose.transform_point(rng.sym(hx * 0.8), rng.sym(hy * 0.8)))
        .find(|&p| on_it(p))
}

/// A random primitive that is feasible in `scene` (up to 50 draws; `None` if none was).
pub fn random_primitive(scene: &Scene, rng: &mut SimRng) -> Option<Primitive> {
    let style = MotionStyle::robot();
    let movable: Vec<ObjectId> = scene
        .objects()
        .iter()
        .filter(|o| !o.spec.fixed && !scene.is_hidden(o.id))
        .map(|o| o.id)
        .collect();
    if movable.is_empty() {
        return None;
    }
    let area = WORKSPACE.inset(0.05);
    for _ in 0..50 {
        let id = *rng.pick(&movable);
        let o = scene.object(id);
        let class = play_class(&o.spec, rng);
        let Some((px, py)) = act_point(scene, id, rng) else {
            continue;
        };
        let p = match class {
            PrimitiveClass::PickPlace => {
                let to = (
                    rng.range(area.x_min, area.x_max),
                    rng.range(area.y_min, area.y_max),
                );
                let turn = if rng.chance(PLACE_KEEPS_HEADING) {
                    0.0
                } else {
                    rng.sym(1.2)
                };
                Primitive::PickPlace {
                    pick: [px, py],
                    place: [to.0, to.1],
                    theta: wrap_angle(o.pose.theta + turn),
                }
            }
            PrimitiveClass::PushPull => {
                let len = rng.range(0.04, 0.18);
                let dir = rng.sym(std::f32::consts::PI);
                let (ex, ey) = WORKSPACE.clamp(px + len * dir.cos(), py + len * dir.sin());
                Primitive::PushPull {
                    start: [px, py],
                    end: [ex, ey],
                }
            }
            PrimitiveClass::Rotate => {
                let mag = rng.range(0.3, 2.0);
                Primitive::Rotate {
                    at: [px, py],
                    delta: if rng.chance(0.5) { mag } else { -mag },
                }
            }
        };
        if PrimitiveExecutor::new(scene, p, &style).is_ok() {
            return Some(p);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn about_half_the_play_placements_keep_the_objects_heading() {
        let mut rng = SimRng::new(11);
        let (mut kept, mut turned) = (0usize, 0usize);
        for _ in 0..300 {
            let scene = play_scene(&mut rng);
            let Some(Primitive::PickPlace { pick, theta, .. }) = random_primitive(&scene, &mut rng)
            else {
                continue;
            };
            let o = scene
                .topmost_at(pick[0], pick[1], 0.0)
                .map(|id| scene.object(id).pose.theta)
                .expect("a pick lands on an object");
            if (wrap_angle(theta - o)).abs() < 1e-6 {
                kept += 1;
            } else {
                turned += 1;
            }
        }
        let n = (kept + turned) as f32;
        assert!(n > 60.0, "only {n} pick-and-places drawn");
        let share = kept as f32 / n;
        assert!(
            (share - PLACE_KEEPS_HEADING).abs() < 0.12,
            "{kept} of {n} kept their heading"
        );
    }

    #[test]
    fn play_acts_on_the_object_near_its_middle_where_that_is_free() {
        let mut rng = SimRng::new(3);
        let (mut per_class, mut off_middle, mut strays) = ([0usize; 3], 0usize, 0usize);
        for _ in 0..300 {
            let scene = play_scene(&mut rng);
            let Some(p) = random_primitive(&scene, &mut rng) else {
                continue;
            };
            per_class[p.class().index()] += 1;
            let at = [p.params()[0], p.params()[1]];
            let top = scene
                .topmost_at(at[0], at[1], 0.0)
                .expect("play acts on an object");
            let o = scene.object(top);
            let off = o.pose.distance_to(at[0], at[1]);
            if scene.topmost_at(o.pose.x, o.pose.y, 0.0) == Some(top) {
                // The middle is free: play takes hold there (a point a centimetre off it
                // may be covered, and then another free point is taken).
                strays += usize::from(off > GRASP_SPREAD * 1.5);
            } else {
                off_middle += 1;
            }
        }
        assert!(per_class.iter().all(|&n| n > 30), "{per_class:?}");
        assert!(strays <= 3, "{strays} acted off a free middle");
        assert!(off_middle > 0, "no covered middle was met");
    }

    #[test]
    fn play_classes_follow_each_objects_habits() {
        let mut rng = SimRng::new(5);
        let count = |kind: ObjectKind, rng: &mut SimRng| {
            let spec = kind.spec();
            let mut n = [0usize; 3];
            for _ in 0..4000 {
                n[play_class(&spec, rng).index()] += 1;
            }
            n.map(|c| c as f32 / 4000.0)
        };
        let cup = count(ObjectKind::Cup, &mut rng);
        assert!((cup[1] - 0.8).abs() < 0.03, "cup {cup:?}");
        let plate = count(ObjectKind::BurgerPlate, &mut rng);
        assert_eq!(plate[1], 0.0, "a plate is never lifted");
        assert!((plate[0] - 0.7).abs() < 0.03, "plate {plate:?}");
        let carrot = count(ObjectKind::Carrot, &mut rng);
        assert!(carrot.iter().all(|&f| f > 0.2), "carrot {carrot:?}");
    }
}
