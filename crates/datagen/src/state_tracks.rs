//! Object-state tracks: point tracks of a simulated dataset's episode made from the object
//! poses it records (`sim.objects`), not from its pixels.
//!
//! Each query point is attached, on the query frame, to the topmost visible object whose
//! footprint contains it (or to the table) and follows that object's recorded pose exactly;
//! it is visible while its object is not hidden. The manipulator (hand or robot arm) carries
//! no points: these are the flows of the manipulated objects, which is what the paper records
//! with CoTracker3 (§4.2) and what the flow generator learns to predict. They are exact for
//! simulated data and need no rendering, so they serve as the training tracker where a
//! dataset carries its object states; Lucas–Kanade (`reset_tracks::klt`) is the tracker for
//! video without them, and `reset-il track eval` measures how far it is from these.

use std::ops::Range;

use reset_dataset::{Column, EpisodeRows, LeRobotDataset};
use reset_render::Camera;
use reset_sim::geometry::Pose;
use reset_sim::scene::LIFT_HEIGHT;
use reset_sim::{Embodiment, Scene};
use reset_tracks::{TrackError, Tracks};

use crate::dynamics_data::ObjectState;
use crate::{GenError, OBJECT_SLOTS, OBJECT_VALUES};

/// Slot values: `[kind, x, y, θ, hidden, held]`.
const X: usize = 1;
const HIDDEN: usize = 4;
const HELD: usize = 5;

/// What a query point is attached to.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Attachment {
    /// The table: it never moves.
    Table,
    /// Object slot `slot`, at `(lx, ly)` in the object's frame.
    Object { slot: usize, lx: f32, ly: f32 },
}

fn pose_of(state: &ObjectState, slot: usize) -> Pose {
    let s = state.slots[slot];
    Pose::new(s[X], s[X + 1], s[X + 2])
}

/// How high `slot`'s object is above the table: [`LIFT_HEIGHT`] while it is carried up there
/// (the `held` flag, `reset_sim::Scene::is_raised`, covers what rests on the held object
/// too), else on the table.
fn height_of(state: &ObjectState, slot: usize) -> f32 {
    if state.slots[slot][HELD] > 0.5 {
        LIFT_HEIGHT
    } else {
        0.0
    }
}

/// The topmost visible object of `state` under world point `(x, y)`, if any. With the
/// frame's drawing order (`ranks`, `sim.draw_rank`), the renderer's own; without (datasets
/// recorded before it), a held object above all, then by drawing layer (a lid above its
/// taller box, a cup above what it covers), then by slot, which is wrong where a plate is
/// stacked on a plate added after it.
fn object_under(
    state: &ObjectState,
    ranks: Option<&[f32]>,
    camera: &Camera,
    pixel: [f32; 2],
) -> Option<(usize, f32, f32)> {
    (0..state.slots.len())
        .filter_map(|slot| {
            let kind = state.kind(slot)?;
            if state.slots[slot][HIDDEN] > 0.5 {
                return None;
            }
            let spec = kind.spec();
            // A carried object is seen at its carrying height: the pixel shows another point
            // of it than of what lies on the table there.
            let (x, y) = camera.pixel_to_world_at(pixel[0], pixel[1], height_of(state, slot));
            let (lx, ly) = pose_of(state, slot).inverse_transform_point(x, y);
            let held = state.slots[slot][HELD] > 0.5;
            // Sorted by (held, rank or layer, slot): the drawing order puts held objects last.
            let order = match ranks.and_then(|r| r.get(slot)) {
                Some(&rank) => (false, rank as i64, slot),
                None => (held, spec.layer as i64, slot),
            };
            spec.shape
                .contains_local(lx, ly, 0.0)
                .then_some((order, lx, ly))
        })
        .max_by_key(|c| c.0)
        .map(|((_, _, slot), lx, ly)| (slot, lx, ly))
}

/// Tracks of `queries` (pixels of a `size`×`size` top-down image) over `states`, one per
/// frame, queried on the first.
pub fn state_tracks(
    states: &[ObjectState],
    size: u32,
    queries: &[[f32; 2]],
) -> Result<Tracks, TrackError> {
    state_tracks_with_still(states, None, size, queries, &[])
}

/// [`state_tracks`], with the first frame's drawing order `ranks` (`sim.draw_rank`, which
/// object is on top where two overlap; `None`: by layer and slot) and the queries marked in
/// `still` held where they are, as a tracker sees a point on something that does not move in
/// front of the objects (the robot parked over the bowl in a human video: a point there shows
/// the gripper, not the bowl).
pub fn state_tracks_with_still(
    states: &[ObjectState],
    ranks: Option<&[f32]>,
    size: u32,
    queries: &[[f32; 2]],
    still: &[bool],
) -> Result<Tracks, TrackError> {
    let Some(first) = states.first() else {
        return Err(TrackError::Shape(
            "object-state tracks need at least one frame".into(),
        ));
    };
    let camera = Camera::new(size, size);
    let attached: Vec<Attachment> = queries
        .iter()
        .enumerate()
        .map(|(i, q)| {
            if still.get(i).copied().unwrap_or(false) {
                return Attachment::Table;
            }
            match object_under(first, ranks, &camera, *q) {
                Some((slot, lx, ly)) => Attachment::Object { slot, lx, ly },
                None => Attachment::Table,
            }
        })
        .collect();
    let mut xy = Vec::with_capacity(states.len() * queries.len());
    let mut visible = Vec::with_capacity(states.len() * queries.len());
    for state in states {
        for (q, a) in queries.iter().zip(&attached) {
            match *a {
                Attachment::Table => {
                    xy.push(*q);
                    visible.push(true);
                }
                Attachment::Object { slot, lx, ly } => {
                    let (x, y) = pose_of(state, slot).transform_point(lx, ly);
                    let (u, v) = camera.world_to_pixel_at(x, y, height_of(state, slot));
                    xy.push([u, v]);
                    visible.push(state.slots[slot][HIDDEN] <= 0.5);
                }
            }
        }
    }
    Tracks::new(states.len(), queries.len(), xy, visible)
}

/// The recorded object states of every frame of one episode (`sim.objects`).
pub fn episode_states(ds: &LeRobotDataset, episode: usize) -> Result<Vec<ObjectState>, GenError> {
    states_in(ds, episode, &ds.episode(episode)?)
}

/// Every frame's drawing order (`sim.draw_rank`: one rank per object slot, −1 empty).
pub type DrawRanks = Vec<Vec<f32>>;

/// [`episode_states`] and the recorded drawing order of every frame (`sim.draw_rank`, one
/// rank per object slot; `None` for a dataset recorded before the column existed), from one
/// read of the episode's rows.
pub fn episode_states_and_draw_ranks(
    ds: &LeRobotDataset,
    episode: usize,
) -> Result<(Vec<ObjectState>, Option<DrawRanks>), GenError> {
    let rows = ds.episode(episode)?;
    Ok((
        states_in(ds, episode, &rows)?,
        draw_ranks_in(ds, episode, &rows)?,
    ))
}

/// The `sim.objects` states of `rows`, episode `episode` of `ds` (named in errors).
fn states_in(
    ds: &LeRobotDataset,
    episode: usize,
    rows: &EpisodeRows,
) -> Result<Vec<ObjectState>, GenError> {
    let width = OBJECT_SLOTS * OBJECT_VALUES;
    let Some(Column::F32 { width: w, data }) = rows.get("sim.objects") else {
        return Err(GenError::Invalid(format!(
            "{}: episode {episode} has no `sim.objects` column: object-state tracks need a \
             simulated dataset that records its object poses (use the Lucas–Kanade tracker \
             for other video)",
            ds.root().display()
        )));
    };
    if *w != width {
        return Err(GenError::Invalid(format!(
            "{}: episode {episode}: `sim.objects` has width {w}, expected {width}",
            ds.root().display()
        )));
    }
    data.chunks_exact(width)
        .enumerate()
        .map(|(f, row)| {
            ObjectState::from_row(
                row,
                &format!("{} episode {episode} frame {f}", ds.root().display()),
            )
        })
        .collect()
}

/// Which of `queries` (pixels of a `size`×`size` image) fall on the robot the renderer draws
/// parked at home in a person's scene (see `reset_render`): in a human video those points
/// show the robot, which stays where it is.
pub fn on_parked_robot(size: u32, queries: &[[f32; 2]]) -> Vec<bool> {
    let scene = Scene::new(Embodiment::Human);
    let mut renderer = reset_render::Renderer::new(size, size);
    let ids = renderer.render_ids(&scene);
    let camera = *renderer.camera();
    queries
        .iter()
        .map(|q| {
            let (u, v) = (
                (q[0].max(0.0) as u32).min(size - 1),
                (q[1].max(0.0) as u32).min(size - 1),
            );
            let (x, y) = camera.pixel_to_world(q[0], q[1]);
            ids[(v * size + u) as usize] == reset_render::PixelOwner::Manipulator
                && crate::gt_tracks::on_parked_robot(&scene, x, y)
        })
        .collect()
}

/// Object-state tracks of `frames` of an episode whose states are `states` (see
/// [`episode_states`]), queried on the first of them, whose drawing order is taken from
/// `ranks` (every frame's, [`episode_states_and_draw_ranks`]) when the dataset records it; queries
/// marked in `still` stay put ([`state_tracks_with_still`]).
pub fn clip_tracks(
    states: &[ObjectState],
    ranks: Option<&[Vec<f32>]>,
    frames: Range<usize>,
    size: u32,
    queries: &[[f32; 2]],
    still: &[bool],
) -> Result<Tracks, TrackError> {
    let clip = states.get(frames.clone()).ok_or_else(|| {
        TrackError::Shape(format!(
            "frames {frames:?} are outside the episode's {} frames",
            states.len()
        ))
    })?;
    let first_ranks = match ranks {
        Some(r) => Some(r.get(frames.start).map(Vec::as_slice).ok_or_else(|| {
            TrackError::Shape(format!(
                "frame {} has no drawing order (the episode records {} frames of it)",
                frames.start,
                r.len()
            ))
        })?),
        None => None,
    };
    state_tracks_with_still(clip, first_ranks, size, queries, still)
}

/// The `sim.draw_rank` drawing orders of `rows`, episode `episode` of `ds` (named in
/// errors), or `None` where the column is absent.
fn draw_ranks_in(
    ds: &LeRobotDataset,
    episode: usize,
    rows: &EpisodeRows,
) -> Result<Option<DrawRanks>, GenError> {
    let Some(column) = rows.get("sim.draw_rank") else {
        return Ok(None);
    };
    let Column::F32 { width, data } = column else {
        return Err(GenError::Invalid(format!(
            "{}: episode {episode}: `sim.draw_rank` is not float32",
            ds.root().display()
        )));
    };
    if *width != OBJECT_SLOTS {
        return Err(GenError::Invalid(format!(
            "{}: episode {episode}: `sim.draw_rank` has width {width}, expected {OBJECT_SLOTS}",
            ds.root().display()
        )));
    }
    if let Some(f) = data
        .chunks_exact(*width)
        .position(|r| r.iter().any(|v| !v.is_finite()))
    {
        return Err(GenError::Invalid(format!(
            "{}: episode {episode} frame {f}: `sim.draw_rank` has a non-finite value",
            ds.root().display()
        )));
    }
    Ok(Some(
        data.chunks_exact(*width).map(<[f32]>::to_vec).collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_sim::{Embodiment, ObjectKind, Scene};

    #[test]
    fn points_follow_their_object_and_the_table_stays() {
        // A bowl at the table centre, moved 0.1 m in +x and turned a quarter in the next frame.
        let mut scene = Scene::new(Embodiment::Human);
        let bowl = scene.add(ObjectKind::Bowl, Pose::new(0.0, 0.0, 0.0));
        let before = ObjectState::of_scene(&scene);
        let mut after = before.clone();
        after.slots[bowl][X] = 0.1;
        after.slots[bowl][X + 2] = std::f32::consts::FRAC_PI_2;
        let cam = Camera::new(224, 224);
        let (cu, cv) = cam.world_to_pixel(0.0, 0.0);
        let (ou, ov) = cam.world_to_pixel(0.01, 0.0);
        // Bowl centre, a point 1 cm off centre, and a far table corner.
        let queries = [[cu, cv], [ou, ov], [5.0, 5.0]];
        let t = state_tracks(&[before, after], 224, &queries).unwrap();
        let (mu, mv) = cam.world_to_pixel(0.1, 0.0);
        let near = |a: [f32; 2], b: (f32, f32)| (a[0] - b.0).hypot(a[1] - b.1) < 1e-3;
        assert!(near(t.at(1, 0).0, (mu, mv)), "{:?}", t.at(1, 0));
        // The off-centre point turned with the bowl: now 1 cm along +y.
        assert!(
            near(t.at(1, 1).0, cam.world_to_pixel(0.1, 0.01)),
            "{:?}",
            t.at(1, 1)
        );
        assert_eq!(t.at(1, 2).0, [5.0, 5.0]);
        assert!(t.at(1, 0).1 && t.at(1, 2).1);
    }

    #[test]
    fn the_drawing_order_says_which_stacked_plate_a_point_is_on() {
        // serve's blocked start: the burger plate (slot 0) stacked on the banana plate added
        // after it (slot 1); the person slides the burger plate 0.1 m away.
        let mut scene = Scene::new(Embodiment::Human);
        let top = scene.add(ObjectKind::BurgerPlate, Pose::new(0.0, 0.0, 0.0));
        let bottom = scene.add(ObjectKind::BananaPlate, Pose::new(0.0, 0.0, 0.0));
        scene
            .attach(top, bottom, reset_sim::scene::Relation::On)
            .unwrap();
        let before = ObjectState::of_scene(&scene);
        let ranks = crate::draw_rank_row(&scene);
        assert!(ranks[top] > ranks[bottom], "{ranks:?}");
        let mut after = before.clone();
        after.slots[top][X] = 0.1;
        let cam = Camera::new(224, 224);
        let (cu, cv) = cam.world_to_pixel(0.0, 0.0);
        let states = [before, after];
        let all = [ranks.clone(), ranks];
        // With the drawing order the centre point is on the top plate and goes with it.
        let t = clip_tracks(&states, Some(&all), 0..2, 224, &[[cu, cv]], &[]).unwrap();
        let (mu, _) = cam.world_to_pixel(0.1, 0.0);
        assert!((t.at(1, 0).0[0] - mu).abs() < 1e-3, "{:?}", t.at(1, 0));
        // Without it (datasets recorded before the column) the higher slot wins: it stays.
        let t = clip_tracks(&states, None, 0..2, 224, &[[cu, cv]], &[]).unwrap();
        assert!((t.at(1, 0).0[0] - cu).abs() < 1e-3, "{:?}", t.at(1, 0));
    }

    #[test]
    fn a_bad_draw_rank_column_is_one_clear_error() {
        use reset_dataset::{DatasetSpec, Dtype, EpisodeRecord, FeatureInfo, LeRobotWriter};
        // A one-frame dataset whose `sim.draw_rank` is `rank` (declared as `dtype`). Our
        // writer refuses non-finite values, so that check is for data written elsewhere.
        let write = |name: &str, dtype: Dtype, rank: Column| {
            let dir =
                std::env::temp_dir().join(format!("reset-draw-rank-{}-{name}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let state = ObjectState::of_scene(&Scene::new(Embodiment::Human)).to_row();
            let spec = DatasetSpec {
                fps: 10.0,
                robot_type: None,
                features: vec![
                    (
                        "sim.objects".into(),
                        FeatureInfo::vector(Dtype::Float32, state.len(), None),
                    ),
                    (
                        "sim.draw_rank".into(),
                        FeatureInfo::vector(dtype, rank.width(), None),
                    ),
                ],
            };
            let mut w = LeRobotWriter::create(&dir, spec).unwrap();
            w.add_episode(&EpisodeRecord {
                task: "t".into(),
                length: 1,
                columns: vec![
                    (
                        "sim.objects".into(),
                        Column::F32 {
                            width: state.len(),
                            data: state,
                        },
                    ),
                    ("sim.draw_rank".into(), rank),
                ],
                videos: vec![],
            })
            .unwrap();
            w.finish().unwrap();
            (LeRobotDataset::open(&dir).unwrap(), dir)
        };
        let narrow = Column::F32 {
            width: 3,
            data: vec![0.0; 3],
        };
        let (ds, dir) = write("narrow", Dtype::Float32, narrow);
        let err = episode_states_and_draw_ranks(&ds, 0)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("sim.draw_rank")
                && err.contains("width 3")
                && err.contains("reset-draw-rank"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
        let ints = Column::I64 {
            width: OBJECT_SLOTS,
            data: vec![0; OBJECT_SLOTS],
        };
        let (ds, dir) = write("int", Dtype::Int64, ints);
        let err = episode_states_and_draw_ranks(&ds, 0)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("sim.draw_rank") && err.contains("float32"),
            "{err}"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_dataset_without_object_states_is_one_clear_error() {
        // A dataset written by the `lerobot` package itself: video and state, no `sim.objects`.
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../dataset/tests/fixtures/lerobot_v3_h264");
        let ds = LeRobotDataset::open(&dir).unwrap();
        let err = episode_states(&ds, 0).unwrap_err().to_string();
        assert!(
            err.contains("sim.objects") && err.contains("lerobot_v3_h264") && err.contains("Lucas"),
            "{err}"
        );
        // Frames outside the episode are refused, not clipped.
        let state = ObjectState::of_scene(&Scene::new(Embodiment::Human));
        assert!(clip_tracks(
            std::slice::from_ref(&state),
            None,
            0..3,
            224,
            &[[1.0, 1.0]],
            &[]
        )
        .is_err());
        // And so is a drawing order shorter than the clip's start.
        let err = clip_tracks(
            &[state.clone(), state],
            Some(&[]),
            1..2,
            224,
            &[[1.0, 1.0]],
            &[],
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("drawing order"), "{err}");
    }

    /// A lift as the camera sees it: while the robot carries the cup, its points stand
    /// further from the image's centre than the cup's footprint on the table (nearer the
    /// lens), exactly where the renderer draws it (the ground-truth tracker reads the
    /// renderer's id buffer), and back on the table once it is set down.
    #[test]
    fn points_on_a_lifted_object_show_the_lift_where_the_renderer_draws_it() {
        use crate::gt_tracks::GroundTruthTracker;
        use reset_sim::primitive::{execute, MotionStyle, Primitive};
        let mut scene = Scene::new(Embodiment::Robot);
        let cup = scene.add(ObjectKind::Cup, Pose::new(0.15, 0.1, 0.0));
        let cam = Camera::new(224, 224);
        let centre = cam.world_to_pixel(0.15, 0.1);
        let rim = cam.world_to_pixel(0.18, 0.1);
        let queries = [[centre.0, centre.1], [rim.0, rim.1]];
        let mut states = vec![ObjectState::of_scene(&scene)];
        let mut gt = GroundTruthTracker::new(&scene, 224, &queries);
        let mut raised = Vec::new();
        let place = Primitive::PickPlace {
            pick: [0.15, 0.1],
            place: [-0.12, -0.05],
            theta: 0.0,
        };
        let out = execute(&mut scene, place, &MotionStyle::robot(), |s, _| {
            states.push(ObjectState::of_scene(s));
            gt.push(s);
            raised.push(s.is_raised(cup));
        })
        .unwrap();
        assert!(out.completed, "{out:?}");
        let st = state_tracks(&states, 224, &queries).unwrap();
        let gt = gt.finish().unwrap();
        let mut lifted_frames = 0;
        for f in 1..states.len() {
            let pose = pose_of(&states[f], cup);
            for (q, local) in [(0, (0.0, 0.0)), (1, (0.03, 0.0))] {
                let (x, y) = pose.transform_point(local.0, local.1);
                let on_table = cam.world_to_pixel(x, y);
                let ([u, v], _) = st.at(f, q);
                let ([gu, gv], _) = gt.at(f, q);
                assert!((u - gu).abs() < 1e-3 && (v - gv).abs() < 1e-3, "frame {f}");
                let off = (u - on_table.0).hypot(v - on_table.1);
                if raised[f - 1] {
                    // The pinhole's 1 / 0.9: at 0.1–0.2 m from the centre, 4–8 px out.
                    let r = x.hypot(y) / cam.metres_per_pixel();
                    assert!(
                        (off - r / 9.0).abs() < 0.05,
                        "frame {f}: {off} px, {r} px out"
                    );
                    lifted_frames += 1;
                } else {
                    assert!(off < 1e-3, "frame {f}: a cup on the table is seen there");
                }
            }
        }
        assert!(lifted_frames >= 8, "{lifted_frames}");
        assert!(
            !raised[raised.len() - 1] && !raised[0],
            "it closes and opens at the table"
        );
    }

    #[test]
    fn hidden_objects_carry_no_visible_points_and_covers_win() {
        // A cup over a block: the point goes to the cup (the block is hidden).
        let mut scene = Scene::new(Embodiment::Human);
        let block = scene.add(ObjectKind::Block, Pose::new(0.0, 0.0, 0.0));
        let cup = scene.add(ObjectKind::Cup, Pose::new(0.0, 0.0, 0.0));
        let mut s = ObjectState::of_scene(&scene);
        s.slots[block][HIDDEN] = 1.0;
        let cam = Camera::new(224, 224);
        let (u, v) = cam.world_to_pixel(0.0, 0.0);
        assert_eq!(object_under(&s, None, &cam, [u, v]).map(|o| o.0), Some(cup));
        // A lid on a box (the box is taller, the lid is drawn over it): the lid.
        let mut boxed = Scene::new(Embodiment::Human);
        boxed.add(ObjectKind::Box, Pose::new(0.0, 0.0, 0.0));
        let lid = boxed.add(ObjectKind::Lid, Pose::new(0.0, 0.0, 0.0));
        let b = ObjectState::of_scene(&boxed);
        assert_eq!(object_under(&b, None, &cam, [u, v]).map(|o| o.0), Some(lid));
        // When the cup is hidden too (say, in a box), its points are not visible.
        let mut hidden = s.clone();
        hidden.slots[cup][HIDDEN] = 1.0;
        let t = state_tracks(&[s, hidden], 224, &[[u, v]]).unwrap();
        assert!(t.at(0, 0).1 && !t.at(1, 0).1);
        assert!(state_tracks(&[], 224, &[[u, v]]).is_err());
    }

    #[test]
    fn points_on_the_parked_robot_are_held_still() {
        let camera = Camera::new(224, 224);
        let home = reset_sim::scene::Manipulator::new(Embodiment::Robot).pose;
        let hand = reset_sim::scene::Manipulator::new(Embodiment::Human).pose;
        let on_robot = camera.world_to_pixel(home.x, home.y);
        let on_hand = camera.world_to_pixel(hand.x, hand.y);
        let on_table = camera.world_to_pixel(0.15, 0.0);
        let q = [
            [on_robot.0, on_robot.1],
            [on_hand.0, on_hand.1],
            [on_table.0, on_table.1],
        ];
        assert_eq!(on_parked_robot(224, &q), vec![true, false, false]);
        // An object under the parked gripper moves, but the point there stays.
        let mut scene = Scene::new(Embodiment::Human);
        scene.add(ObjectKind::Bowl, Pose::new(home.x, home.y, 0.0));
        let start = ObjectState::of_scene(&scene);
        scene.teleport(0, Pose::new(home.x + 0.1, home.y + 0.1, 0.0));
        let end = ObjectState::of_scene(&scene);
        let states = [start, end];
        let moved = state_tracks(&states, 224, &q[..1]).unwrap();
        let held = state_tracks_with_still(&states, None, 224, &q[..1], &[true]).unwrap();
        assert!((moved.at(1, 0).0[0] - q[0][0]).abs() > 10.0);
        assert_eq!(held.at(1, 0).0, q[0]);
    }
}
