//! Ground-truth point tracks from the simulator: each query point is attached, at the query
//! frame, to whatever the camera sees there (the table, an object, or the manipulator) in that
//! thing's own frame, and follows it exactly; it is visible when the object-id buffer shows the
//! same owner at its new position. Used to test trackers and as their upper bound.

use reset_render::{human_forearm, manipulator_links, seen_hand_pose, PixelOwner, Renderer};
use reset_sim::{Embodiment, Scene};
use reset_tracks::{TrackError, Tracks};

#[derive(Debug, Clone, Copy)]
enum Anchor {
    Table {
        x: f32,
        y: f32,
    },
    Object {
        id: usize,
        lx: f32,
        ly: f32,
    },
    /// On the gripper or hand: rigid in the hand frame.
    Manipulator {
        lx: f32,
        ly: f32,
    },
    /// On the robot parked at home while a person acts (human videos): still, seen while the
    /// id buffer shows the manipulator there.
    Parked {
        x: f32,
        y: f32,
    },
    /// On an arm link: `along` its length (fraction) and `across` it (metres), so the point
    /// follows the link as the arm bends.
    Link {
        link: usize,
        along: f32,
        across: f32,
    },
}

/// Points further than this from the hand pose are on an arm link, not the gripper/hand (m).
const HAND_RADIUS: f32 = 0.045;

/// Half the width of the human forearm as drawn, with a margin (m).
const FOREARM_HALF_WIDTH: f32 = 0.035;

/// Whether a manipulator pixel at world `(x, y)` belongs to the robot the renderer draws
/// parked at home in a human's scene: neither the hand nor the forearm is there.
pub(crate) fn on_parked_robot(scene: &Scene, x: f32, y: f32) -> bool {
    let hand = scene.hand();
    let seen = seen_hand_pose(scene);
    if hand.embodiment != Embodiment::Human || seen.distance_to(x, y) <= HAND_RADIUS {
        return false;
    }
    let forearm = human_forearm(seen);
    let (a, _) = link_coords(forearm, x, y);
    let (px, py) = link_point(forearm, a.clamp(0.0, 1.0), 0.0);
    (px - x).hypot(py - y) > FOREARM_HALF_WIDTH
}

/// Coordinates of `(x, y)` along and across the segment `seg`.
fn link_coords(seg: ((f32, f32), (f32, f32)), x: f32, y: f32) -> (f32, f32) {
    let ((ax, ay), (bx, by)) = seg;
    let (dx, dy) = (bx - ax, by - ay);
    let len2 = (dx * dx + dy * dy).max(1e-12);
    let along = ((x - ax) * dx + (y - ay) * dy) / len2;
    let across = ((x - ax) * -dy + (y - ay) * dx) / len2.sqrt();
    (along, across)
}

fn link_point(seg: ((f32, f32), (f32, f32)), along: f32, across: f32) -> (f32, f32) {
    let ((ax, ay), (bx, by)) = seg;
    let (dx, dy) = (bx - ax, by - ay);
    let len = (dx * dx + dy * dy).sqrt().max(1e-6);
    (
        ax + along * dx - across * dy / len,
        ay + along * dy + across * dx / len,
    )
}

/// Feeds on the scenes of an episode, one per frame.
pub struct GroundTruthTracker {
    renderer: Renderer,
    anchors: Vec<Anchor>,
    xy: Vec<[f32; 2]>,
    visible: Vec<bool>,
    frames: usize,
}

impl GroundTruthTracker {
    /// Attach `queries` (pixel coordinates in a `size`×`size` image of `first`) to what they
    /// show, and record the first frame.
    pub fn new(first: &Scene, size: u32, queries: &[[f32; 2]]) -> Self {
        let mut renderer = Renderer::new(size, size);
        let ids = renderer.render_ids(first);
        let cam = *renderer.camera();
        let anchors = queries
            .iter()
            .map(|q| {
                let (x, y) = cam.pixel_to_world(q[0], q[1]);
                let (u, v) = (
                    (q[0].max(0.0) as u32).min(size - 1),
                    (q[1].max(0.0) as u32).min(size - 1),
                );
                match ids[(v * size + u) as usize] {
                    PixelOwner::Table => Anchor::Table { x, y },
                    PixelOwner::Object(id) => {
                        // A carried object is seen at its carrying height.
                        let (x, y) = cam.pixel_to_world_at(q[0], q[1], first.object_height(id));
                        let (lx, ly) = first.object(id).pose.inverse_transform_point(x, y);
                        Anchor::Object { id, lx, ly }
                    }
                    PixelOwner::Manipulator if on_parked_robot(first, x, y) => {
                        Anchor::Parked { x, y }
                    }
                    PixelOwner::Manipulator => {
                        let hand = first.hand().pose;
                        let (hx, hy) = cam.pixel_to_world_at(q[0], q[1], first.hand_height());
                        if hand.distance_to(hx, hy) <= HAND_RADIUS {
                            let (lx, ly) = hand.inverse_transform_point(hx, hy);
                            Anchor::Manipulator { lx, ly }
                        } else {
                            // The nearest link (by distance to the segment).
                            let links = manipulator_links(first);
                            let dist = |k: usize| {
                                let (a, _) = link_coords(links[k], x, y);
                                let (px, py) = link_point(links[k], a.clamp(0.0, 1.0), 0.0);
                                (px - x).hypot(py - y)
                            };
                            let link = (0..links.len())
                                .min_by(|&i, &j| dist(i).total_cmp(&dist(j)))
                                .unwrap_or(0);
                            let (along, across) = link_coords(links[link], x, y);
                            Anchor::Link {
                                link,
                                along,
                                across,
                            }
                        }
                    }
                }
            })
            .collect();
        let mut t = Self {
            renderer,
            anchors,
            xy: Vec::new(),
            visible: Vec::new(),
            frames: 0,
        };
        t.push(first);
        t
    }

    /// Record the next frame.
    pub fn push(&mut self, scene: &Scene) {
        let ids = self.renderer.render_ids(scene);
        let cam = *self.renderer.camera();
        let (w, h) = (cam.width, cam.height);
        for a in &self.anchors {
            // Where the point is, at what height, and what owns it.
            let (world, z, owner): ((f32, f32), f32, PixelOwner) = match *a {
                Anchor::Table { x, y } => ((x, y), 0.0, PixelOwner::Table),
                Anchor::Parked { x, y } => ((x, y), 0.0, PixelOwner::Manipulator),
                Anchor::Object { id, lx, ly } => (
                    scene.object(id).pose.transform_point(lx, ly),
                    scene.object_height(id),
                    PixelOwner::Object(id),
                ),
                Anchor::Manipulator { lx, ly } => (
                    scene.hand().pose.transform_point(lx, ly),
                    scene.hand_height(),
                    PixelOwner::Manipulator,
                ),
                Anchor::Link {
                    link,
                    along,
                    across,
                } => {
                    // Links are drawn on the table plane, to where the wrist is seen.
                    let links = manipulator_links(scene);
                    let seg = links.get(link).copied().unwrap_or(links[0]);
                    (link_point(seg, along, across), 0.0, PixelOwner::Manipulator)
                }
            };
            let (u, v) = cam.world_to_pixel_at(world.0, world.1, z);
            let inside = u >= 0.0 && v >= 0.0 && u < w as f32 && v < h as f32;
            let seen = inside && ids[(v as u32 * w + u as u32) as usize] == owner;
            self.xy.push([u, v]);
            self.visible.push(seen);
        }
        self.frames += 1;
    }

    /// Per query point: is it attached to an object (not the table, not the manipulator)?
    pub fn on_objects(&self) -> Vec<bool> {
        self.anchors
            .iter()
            .map(|a| matches!(a, Anchor::Object { .. }))
            .collect()
    }

    pub fn finish(self) -> Result<Tracks, TrackError> {
        Tracks::new(self.frames, self.anchors.len(), self.xy, self.visible)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reset_agents::{run_episode, RunOptions, ScriptedAgent};
    use reset_sim::{Embodiment, Episode, EpisodeSpec, ObjectKind, Start, TaskId};

    /// Run the scripted human on `ep` (to the end of its rearrangement), feeding `gt` every
    /// frame, and return the tracks.
    fn track_human(ep: &mut Episode, spec: &EpisodeSpec, mut gt: GroundTruthTracker) -> Tracks {
        let mut human = ScriptedAgent::human_for(spec);
        let opts = RunOptions {
            stop_on_success: false,
            max_steps: None,
        };
        run_episode(ep, &mut human, opts, |e, _| gt.push(&e.scene)).unwrap();
        gt.finish().unwrap()
    }

    #[test]
    fn points_on_a_dragged_bowl_follow_it_and_table_points_get_covered() {
        let spec = EpisodeSpec {
            task: TaskId::CarrotBowl,
            start: Start::Ood("bowl_far".into()),
            seed: 3,
        };
        let mut ep = Episode::build(&spec, Embodiment::Human).unwrap();
        let bowl = ep.scene.find(ObjectKind::Bowl).unwrap();
        let cam = *Renderer::new(224, 224).camera();
        let b0 = ep.scene.object(bowl).pose;
        let (u, v) = cam.world_to_pixel(b0.x + 0.03, b0.y);
        // A table point on the bowl's way back: half way between its start and the demos' spot.
        let (mx, my) = ((b0.x + 0.08) / 2.0, (b0.y + 0.02) / 2.0);
        let (tu, tv) = cam.world_to_pixel(mx, my);
        let gt = GroundTruthTracker::new(&ep.scene, 224, &[[u, v], [tu, tv]]);
        let t = track_human(&mut ep, &spec, gt);
        let last = t.frames() - 1;
        let b1 = ep.scene.object(bowl).pose;
        let (lx, ly) = b0.inverse_transform_point(b0.x + 0.03, b0.y);
        let (ex, ey) = b1.transform_point(lx, ly);
        let (eu, ev) = cam.world_to_pixel(ex, ey);
        let ([x, y], vis) = t.at(last, 0);
        assert!(
            (x - eu).abs() < 0.01 && (y - ev).abs() < 0.01,
            "bowl point at {x},{y}, bowl says {eu},{ev}"
        );
        assert!(vis, "the bowl point is visible once the hand has withdrawn");
        assert!(t.point_visible(1)[0], "table point visible at the start");
        assert!(
            t.point_visible(1).iter().any(|v| !v),
            "the bowl (or the hand) passes over the table point"
        );
        assert!(b0.distance_to(b1.x, b1.y) > 0.1, "the bowl really moved");
    }

    /// In a human video the robot stands parked at home: a point on its gripper stays where
    /// it is, seen, while the person's hand moves.
    #[test]
    fn points_on_the_parked_robot_stay_still() {
        let spec = EpisodeSpec {
            task: TaskId::ScrewdriverRack,
            start: Start::Ood("rotated".into()),
            seed: 3,
        };
        let mut ep = Episode::build(&spec, Embodiment::Human).unwrap();
        let home = reset_sim::scene::Manipulator::new(Embodiment::Robot).pose;
        let mut renderer = Renderer::new(224, 224);
        let cam = *renderer.camera();
        // The gripper's centre disc, and a point on the arm behind it.
        let (gu, gv) = cam.world_to_pixel(home.x, home.y);
        let (au, av) = cam.world_to_pixel(home.x + 0.1, home.y - 0.02);
        let ids = renderer.render_ids(&ep.scene);
        for (u, v) in [(gu, gv), (au, av)] {
            assert_eq!(
                ids[(v as usize) * 224 + u as usize],
                PixelOwner::Manipulator
            );
        }
        let gt = GroundTruthTracker::new(&ep.scene, 224, &[[gu, gv], [au, av]]);
        let t = track_human(&mut ep, &spec, gt);
        for f in 0..t.frames() {
            for (p, (u, v)) in [(gu, gv), (au, av)].into_iter().enumerate() {
                let ([x, y], _) = t.at(f, p);
                assert!(
                    (x - u).abs() < 1e-3 && (y - v).abs() < 1e-3,
                    "frame {f}: moved"
                );
            }
        }
        assert!(t.point_visible(1).iter().filter(|&&v| v).count() > t.frames() / 2);
    }
}
