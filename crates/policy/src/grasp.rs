//! Grasp refinement on the observation: move a grasp or press point that a predicted flow put
//! beside a thin object onto it.
//!
//! The flow generator's query grid has a cell of 11 px at 224 px (about 2.8 cm of table), and
//! a screwdriver is 2 cm wide: the centroid of the grid points a flow moves can lie off the
//! object, so the gripper closes on the table and the primitive moves nothing (165 of the
//! 235 primitives on screwdriver_rack's OOD starts did, before this). A real robot's grasp
//! pipeline snaps to what the camera sees; this does it with a colour model of the table
//! alone, no object ids: the table is most of the image, so its colour is the image's median,
//! and an object pixel is one far from it. The robot's own arm and gripper, which it knows
//! from its state, are masked out; a turn presses at the object's middle.

use reset_render::{robot_arm_links, Camera, ROBOT_LINK_OUTLINE, ROBOT_LINK_WIDTHS};
use reset_sim::{Pose, Primitive};

use crate::policy::Observation;
use crate::reset::GroupMotion;

/// An object pixel differs from the table's median colour by more than this (L1 over RGB).
/// The simulator's wood texture stays within ~50 of its median; objects are 90 and more.
pub const OBJECT_COLOUR_L1: u32 = 60;

/// Squared distance from the centre of pixel (x, y) to `p`: pixel centres are at +0.5, as
/// in the camera model's continuous coordinates.
fn pixel_dist2(x: isize, y: isize, p: [f32; 2]) -> f32 {
    let (dx, dy) = (x as f32 + 0.5 - p[0], y as f32 + 0.5 - p[1]);
    dx * dx + dy * dy
}

/// A snapped point: where the object is, near the point asked for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snap {
    /// The new point (pixels).
    pub at: [f32; 2],
    /// Object pixels in the component the point was snapped to.
    pub pixels: usize,
}

/// The table's colour model of one observation: the per-channel median of a sparse sample.
pub struct TableModel<'a> {
    rgb: &'a [u8],
    width: usize,
    height: usize,
    median: [u8; 3],
    /// The robot as drawn, in table coordinates, when it is known: its pixels are not objects.
    robot: Option<RobotFootprint>,
    camera: Camera,
}

/// Where the robot's arm and gripper lie on the table (m): the robot knows its own pose, so
/// its perception masks itself out, as a real robot's does with its kinematics. Without the
/// mask, a screwdriver whose tip touches the parked gripper in the image grew into one object
/// with the arm.
#[derive(Debug, Clone, Copy)]
struct RobotFootprint {
    links: [Link; 2],
    wrist: (f32, f32),
}

/// One arm link as drawn: from, to (m) and half-width (m).
type Link = ((f32, f32), (f32, f32), f32);

/// Margin (m) around the robot's drawn outline that the mask also takes (its dark edge).
const ROBOT_MARGIN: f32 = 0.006;
/// The gripper's reach from the wrist (m): open fingers stand 3.6 cm out, 2 cm long.
const GRIPPER_REACH: f32 = 0.046;

impl RobotFootprint {
    fn new(wrist: Pose) -> Self {
        let [(a, b), (c, d)] = robot_arm_links(wrist);
        // Half of each link's drawn width with its outline.
        let half = |w: f32| 0.5 * (w + ROBOT_LINK_OUTLINE);
        Self {
            links: [
                (a, b, half(ROBOT_LINK_WIDTHS[0])),
                (c, d, half(ROBOT_LINK_WIDTHS[1])),
            ],
            wrist: (wrist.x, wrist.y),
        }
    }

    fn covers(&self, x: f32, y: f32) -> bool {
        let near = |(ax, ay): (f32, f32), (bx, by): (f32, f32), r: f32| {
            let (vx, vy) = (bx - ax, by - ay);
            let len2 = (vx * vx + vy * vy).max(1e-12);
            let t = (((x - ax) * vx + (y - ay) * vy) / len2).clamp(0.0, 1.0);
            (x - ax - t * vx).hypot(y - ay - t * vy) <= r + ROBOT_MARGIN
        };
        (x - self.wrist.0).hypot(y - self.wrist.1) <= GRIPPER_REACH + ROBOT_MARGIN
            || self.links.iter().any(|&(a, b, r)| near(a, b, r))
    }
}

impl<'a> TableModel<'a> {
    /// `rgb`: row-major `height × width × 3`. `None` when the buffer has another size.
    pub fn new(rgb: &'a [u8], width: u32, height: u32) -> Option<Self> {
        let (width, height) = (width as usize, height as usize);
        if width == 0 || height == 0 || rgb.len() != width * height * 3 {
            return None;
        }
        // Every third pixel of every third row: ~5,600 samples at 224², plenty for a median.
        let mut channels: [Vec<u8>; 3] = Default::default();
        for y in (0..height).step_by(3) {
            for x in (0..width).step_by(3) {
                let o = (y * width + x) * 3;
                for (c, values) in channels.iter_mut().enumerate() {
                    values.push(rgb[o + c]);
                }
            }
        }
        let median = channels.map(|mut v| {
            let mid = v.len() / 2;
            *v.select_nth_unstable(mid).1
        });
        Some(Self {
            rgb,
            width,
            height,
            median,
            robot: None,
            camera: Camera::new(width as u32, height as u32),
        })
    }

    /// The same model with the robot's pixels (arm and gripper, for the gripper at `wrist`)
    /// counted as table.
    pub fn without_robot(mut self, wrist: Pose) -> Self {
        self.robot = Some(RobotFootprint::new(wrist));
        self
    }

    /// Whether pixel (x, y) shows the robot's own arm or gripper (never, without
    /// [`Self::without_robot`]).
    pub fn is_robot(&self, x: usize, y: usize) -> bool {
        self.robot.as_ref().is_some_and(|robot| {
            let (wx, wy) = self.camera.pixel_to_world(x as f32 + 0.5, y as f32 + 0.5);
            robot.covers(wx, wy)
        })
    }

    /// Whether pixel (x, y) shows something other than the table.
    pub fn is_object(&self, x: usize, y: usize) -> bool {
        !self.is_robot(x, y) && self.differs_from_table(x, y)
    }

    /// Whether pixel (x, y)'s colour is far from the table's, robot or not.
    fn differs_from_table(&self, x: usize, y: usize) -> bool {
        let o = (y * self.width + x) * 3;
        let d: u32 = (0..3)
            .map(|c| (self.rgb[o + c] as i32 - self.median[c] as i32).unsigned_abs())
            .sum();
        d > OBJECT_COLOUR_L1
    }

    /// The centre of the object pixel nearest to `at` within `seek` pixels (`at` itself when
    /// it is on an object); `None` when there is none or `at` is not finite.
    pub fn nearest_object_pixel(&self, at: [f32; 2], seek: f32) -> Option<[f32; 2]> {
        let (x, y) = self.seed(at, seek)?;
        let (ax, ay) = (at[0].floor() as isize, at[1].floor() as isize);
        Some(if (x, y) == (ax, ay) {
            at
        } else {
            [x as f32 + 0.5, y as f32 + 0.5]
        })
    }

    fn seed(&self, at: [f32; 2], seek: f32) -> Option<(isize, isize)> {
        if !(at[0].is_finite() && at[1].is_finite()) {
            return None;
        }
        let (w, h) = (self.width as isize, self.height as isize);
        let r = seek.ceil() as isize;
        let (cx, cy) = (at[0].floor() as isize, at[1].floor() as isize);
        let mut seed: Option<(isize, isize, f32)> = None;
        for y in (cy - r).max(0)..=(cy + r).min(h - 1) {
            for x in (cx - r).max(0)..=(cx + r).min(w - 1) {
                let d = pixel_dist2(x, y, at);
                if d <= seek * seek
                    && self.is_object(x as usize, y as usize)
                    && seed.is_none_or(|s| d < s.2)
                {
                    seed = Some((x, y, d));
                }
            }
        }
        seed.map(|(x, y, _)| (x, y))
    }

    /// Snap `at` (pixels) onto the nearest object: the object pixel nearest to `at` within
    /// `seek` pixels starts a 4-connected component, grown within `extent` pixels of that
    /// seed (so that an object touching the parked arm does not become one with it); the
    /// result is the component's centroid, or, where that falls off it (a bent or merged
    /// component), its pixel nearest the centroid. `None` when no object pixel is within
    /// `seek`, or `at` is not finite.
    pub fn snap(&self, at: [f32; 2], seek: f32, extent: f32) -> Option<Snap> {
        let (sx, sy) = self.seed(at, seek)?;
        let (w, h) = (self.width as isize, self.height as isize);
        let seed_centre = [sx as f32 + 0.5, sy as f32 + 0.5];
        let mut seen = vec![false; self.width * self.height];
        let mut stack = vec![(sx, sy)];
        let mut members = Vec::new();
        seen[(sy * w + sx) as usize] = true;
        while let Some((x, y)) = stack.pop() {
            members.push((x, y));
            for (nx, ny) in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
                if nx < 0 || ny < 0 || nx >= w || ny >= h {
                    continue;
                }
                let i = (ny * w + nx) as usize;
                if seen[i] || pixel_dist2(nx, ny, seed_centre) > extent * extent {
                    continue;
                }
                seen[i] = true;
                if self.is_object(nx as usize, ny as usize) {
                    stack.push((nx, ny));
                }
            }
        }
        let k = members.len() as f32;
        let (mx, my) = members.iter().fold((0.0f32, 0.0f32), |a, &(x, y)| {
            (a.0 + x as f32 + 0.5, a.1 + y as f32 + 0.5)
        });
        let centroid = [mx / k, my / k];
        let (px, py) = (centroid[0].floor() as isize, centroid[1].floor() as isize);
        // A pixel is a member if the fill reached it and it is an object's.
        let on_it = px >= 0
            && py >= 0
            && px < w
            && py < h
            && seen[(py * w + px) as usize]
            && self.is_object(px as usize, py as usize);
        let at = if on_it {
            centroid
        } else {
            let &(x, y) = members.iter().min_by(|a, b| {
                pixel_dist2(a.0, a.1, centroid).total_cmp(&pixel_dist2(b.0, b.1, centroid))
            })?;
            [x as f32 + 0.5, y as f32 + 0.5]
        };
        Some(Snap {
            at,
            pixels: members.len(),
        })
    }

    /// [`Self::snap`], then the object grown again from each result, at most `rounds` more
    /// times or until the point moves less than a pixel. On an object up to `2 × extent` long,
    /// of which the first growth from near one end sees only that end's half, the point walks
    /// to its middle (each growth halves the remaining offset); on a longer one it stops an
    /// extent in from the end it started at.
    pub fn snap_to_middle(
        &self,
        at: [f32; 2],
        seek: f32,
        extent: f32,
        rounds: usize,
    ) -> Option<Snap> {
        let mut snap = self.snap(at, seek, extent)?;
        for _ in 0..rounds {
            // Seek within a pixel: the point is on the object already.
            let Some(next) = self.snap(snap.at, 1.0, extent) else {
                break;
            };
            let moved = (next.at[0] - snap.at[0]).hypot(next.at[1] - snap.at[1]);
            snap = next;
            if moved < 1.0 {
                break;
            }
        }
        Some(snap)
    }
    /// Where a drag presses the object whose middle is near `centre` (pixels): just inside
    /// the part of its outline nearest to `centre`. Along [`PRESS_RAYS`] rays the outline is
    /// found from outside, walking in from `reach` pixels out to the first object pixel (a
    /// ray that starts on an object, meets none, or crosses the robot or the image's edge
    /// on the way says nothing: neither the robot nor the edge of the view is the object's
    /// outline, the object may go on beneath or beyond them); the press is `inset`
    /// pixels in from the nearest of those outline points (at most half-way back to
    /// `centre`). `None` when fewer than a quarter of the rays found the outline.
    ///
    /// Why from outside: inside an object the colour model can see table (a plate's pale
    /// inner disc, a bun's sesame seeds are table-coloured), outside the first object pixel is
    /// the outline. Why the nearest outline: what rests on an object lies within it or sticks
    /// out beyond it, never nearer, and where two objects overlap in the image (one plate
    /// stacked on another) the one the flow moves is outermost where its own outline is the
    /// nearest to its middle.
    pub fn press_inside_outline(
        &self,
        centre: [f32; 2],
        reach: f32,
        inset: f32,
    ) -> Option<[f32; 2]> {
        if !(centre[0].is_finite() && centre[1].is_finite() && reach > 0.0) {
            return None;
        }
        // Some(true): an object pixel; Some(false): the table's; None: off the image or the
        // robot's own (whatever lies beneath it is hidden).
        let seen = |u: f32, v: f32| {
            if u < 0.0 || v < 0.0 || u >= self.width as f32 || v >= self.height as f32 {
                return None;
            }
            let (x, y) = (u as usize, v as usize);
            (!self.is_robot(x, y)).then(|| self.differs_from_table(x, y))
        };
        let mut nearest: Option<(f32, [f32; 2])> = None;
        let mut found = 0;
        for k in 0..PRESS_RAYS {
            let a = std::f32::consts::TAU * k as f32 / PRESS_RAYS as f32;
            let (du, dv) = (a.cos(), a.sin());
            let at = |d: f32| (centre[0] + d * du, centre[1] + d * dv);
            let (u, v) = at(reach);
            if seen(u, v) != Some(false) {
                continue;
            }
            // Half-pixel steps inward to the first object pixel; a ray that crosses the robot
            // or leaves the image on the way has not seen the outline.
            let Some(Some(edge)) = (1..=(2.0 * reach) as usize)
                .map(|i| reach - 0.5 * i as f32)
                .find_map(|d| {
                    let (u, v) = at(d);
                    match seen(u, v) {
                        Some(false) => None,
                        Some(true) => Some(Some(d)),
                        None => Some(None),
                    }
                })
            else {
                continue;
            };
            found += 1;
            if nearest.is_none_or(|(e, _)| edge < e) {
                let d = edge - inset.min(0.5 * edge);
                let (u, v) = at(d);
                nearest = Some((edge, [u, v]));
            }
        }
        (found * 4 >= PRESS_RAYS).then_some(nearest?.1)
    }
}

/// Rays along which [`TableModel::press_inside_outline`] looks for the outline.
pub const PRESS_RAYS: usize = 32;

/// How far inside the outline a drag presses (m): on a plate's coloured rim (1.5 cm wide,
/// from 5.5 cm out), beyond the food on it (a burger reaches 3.5 cm from the middle, a banana
/// 6.1 cm).
pub const PRESS_INSET_M: f32 = 0.006;

/// How far out from the moved group's centre [`snap_primitive`] looks for a dragged object's
/// outline, in query-grid cells: a plate's radius (7 cm) with the grid centroid's error
/// (up to half a cell) is under 3 cells at 20×20 (3 cm each).
pub const PRESS_REACH_CELLS: f32 = 3.5;

/// How many times [`TableModel::snap_to_middle`] grows the object again from the last
/// centroid: each growth halves a long object's remaining offset, so five bring a press at
/// one end of a screwdriver (8 cm from its middle) to within half a centimetre of it.
pub const MIDDLE_ROUNDS: usize = 5;

/// Snap a grounded primitive's grasp (pick-and-place) or press point (rotate) onto the object
/// the observation shows there: sought within two query-grid cells (`cell_px`; the flow's
/// moved group can sit two cells off a thin object: with one, 101 of screwdriver_rack's 334
/// grasps and presses on its OOD starts found nothing), the object's extent taken within three
/// (a screwdriver's half-length at 224 px). A pick-and-place keeps its displacement: the
/// place moves with the pick. Given the flow's moved `group`, a push-pull presses just inside
/// the object's outline nearest to the group's centre ([`TableModel::press_inside_outline`])
/// and ends where the object's middle, found in the image from the press point, lands at the
/// group's [`crate::reset::GroupMotion::lands`]; without the group, or where no outline is
/// found, its start only moves onto the object's nearest pixel within one cell and it keeps
/// its displacement. A point with no object near it is left alone.
///
/// Why the outline: a drag takes whatever is on top where it presses, and the flow's grid
/// (3 cm cells) cannot say where on a plate its food lies. Pressed at a rim cell of the moved
/// group (a quarter cell in), serve's far plates were pressed 2.4–5.6 cm from their middle,
/// and 4 of the 11 misses on the extended set (`out/bench/v21`'s runs, no base policy)
/// dragged the burger or banana out of its plate; pressed inside the outline, serve's anchors
/// at hand-over rose from 86.25% to 91.25% there (validation 93.75% → 96.25%), the other
/// tasks within a start.
///
/// Why a drag lands the object's middle and a lift does not: on `out/bench/v20`'s runs
/// (validation OOD starts, no base policy) landing drags took serve's anchors at hand-over
/// from 81.25% to 93.75% and carrot_bowl's from 100% to 98.75% (one bowl 4.3 cm from its
/// spot, against 3.8 cm); landing lifts too cost screwdriver_rack 2.5 points and helped no
/// task.
pub fn snap_primitive(
    primitive: Primitive,
    obs: &Observation,
    cell_px: f32,
    group: Option<GroupMotion>,
) -> Primitive {
    let Some(table) = TableModel::new(&obs.rgb, obs.width, obs.height) else {
        return primitive;
    };
    let table = table.without_robot(Pose::new(obs.state[0], obs.state[1], obs.state[2]));
    let camera = table.camera;
    // A table point → the snapped table point, through the image.
    let through_image = |p: [f32; 2], on_image: &dyn Fn([f32; 2]) -> Option<[f32; 2]>| {
        let (u, v) = camera.world_to_pixel(p[0], p[1]);
        let q = on_image([u, v])?;
        let (x, y) = camera.pixel_to_world(q[0], q[1]);
        Some([x, y])
    };
    let to_centre = |p| {
        through_image(p, &|q| {
            Some(table.snap(q, 2.0 * cell_px, 3.0 * cell_px)?.at)
        })
    };
    // A turn's press goes to the object's middle, found by growing the object from the
    // snapped point again until the point stops moving: the first growth, from a point near
    // one end of a long object, reaches only half of it (a screwdriver is 16.4 cm, the extent
    // 8.4 cm), and a turn about a point 4 cm off the middle carries the object 6 cm across the
    // table for a 100° turn (people turn it about a point within 2 cm of its middle).
    let to_middle = |p| {
        through_image(p, &|q| {
            Some(
                table
                    .snap_to_middle(q, 2.0 * cell_px, 3.0 * cell_px, MIDDLE_ROUNDS)?
                    .at,
            )
        })
    };
    let to_nearest = |p| through_image(p, &|q| table.nearest_object_pixel(q, cell_px));
    // The other end of a primitive follows its snapped start.
    let shifted = |end: [f32; 2], from: [f32; 2], to: [f32; 2]| {
        [end[0] + to[0] - from[0], end[1] + to[1] - from[1]]
    };
    // A drag pressed at `s` carries the object rigidly: to land its middle (as the image
    // shows it) at the group's landing, the gripper moves by `lands − middle`.
    let landing = |s: [f32; 2], fallback: [f32; 2]| -> [f32; 2] {
        let Some(land) = group.map(|g| g.lands) else {
            return fallback;
        };
        match to_middle(s) {
            Some(c) => [s[0] + land[0] - c[0], s[1] + land[1] - c[1]],
            None => fallback,
        }
    };
    match primitive {
        Primitive::PickPlace { pick, place, theta } => match to_centre(pick) {
            Some(s) => Primitive::PickPlace {
                pick: s,
                place: shifted(place, pick, s),
                theta,
            },
            None => primitive,
        },
        Primitive::Rotate { at, delta } => Primitive::Rotate {
            at: to_middle(at).unwrap_or(at),
            delta,
        },
        // Not at the middle: at the middle of a plate a drag would press on the food.
        Primitive::PushPull { start, end } => match group
            .and_then(|g| {
                let inset = PRESS_INSET_M / camera.metres_per_pixel();
                through_image(g.start, &|q| {
                    table.press_inside_outline(q, PRESS_REACH_CELLS * cell_px, inset)
                })
            })
            .or_else(|| to_nearest(start))
        {
            Some(s) => Primitive::PushPull {
                start: s,
                end: landing(s, shifted(end, start, s)),
            },
            None => primitive,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 40×30 table of colour (180, 145, 108) with a little texture, and rectangles of
    /// another colour.
    fn image(rects: &[(usize, usize, usize, usize)]) -> Vec<u8> {
        let (w, h) = (40, 30);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let t = ((x * 7 + y * 13) % 11) as u8; // texture within ±11
                let inside = rects
                    .iter()
                    .any(|&(x0, y0, x1, y1)| (x0..x1).contains(&x) && (y0..y1).contains(&y));
                if inside {
                    rgb.extend_from_slice(&[30, 30, 35]);
                } else {
                    rgb.extend_from_slice(&[175 + t, 140 + t, 103 + t]);
                }
            }
        }
        rgb
    }

    #[test]
    fn a_point_beside_a_bar_moves_onto_its_middle() {
        // A horizontal bar 2 px high, x 10..30, y 14..16: its centroid is (20, 15).
        let rgb = image(&[(10, 14, 30, 16)]);
        let table = TableModel::new(&rgb, 40, 30).expect("sizes match");
        assert!(table.is_object(12, 14) && !table.is_object(12, 13));
        // Asked for (14.5, 18.5): 3 px below the bar, near its left end; the whole bar is
        // within the extent, so the grasp goes to its centroid.
        let s = table
            .snap([14.5, 18.5], 5.0, 30.0)
            .expect("bar within reach");
        assert_eq!(s.pixels, 40);
        assert!(
            (s.at[0] - 20.0).abs() < 1e-4 && (s.at[1] - 15.0).abs() < 1e-4,
            "{s:?}"
        );
        // With a short extent only the bar's part near the seed (14, 15) counts (x 10..=20):
        // the centroid stays on the bar, left of its middle.
        let short = table
            .snap([14.5, 18.5], 5.0, 6.0)
            .expect("bar within reach");
        assert!(
            short.at[0] < 20.0 && (14.0..=16.0).contains(&short.at[1]),
            "{short:?}"
        );
        // Nothing within reach: no snap.
        assert_eq!(table.snap([35.0, 3.0], 5.0, 30.0), None);
        assert_eq!(table.snap([f32::NAN, 3.0], 5.0, 30.0), None);
        // The nearest object pixel: the bar's pixel (14, 15) below the point; a point on the
        // bar stays where it is.
        assert_eq!(
            table.nearest_object_pixel([14.5, 18.5], 5.0),
            Some([14.5, 15.5])
        );
        assert_eq!(
            table.nearest_object_pixel([20.2, 14.7], 5.0),
            Some([20.2, 14.7])
        );
    }

    #[test]
    fn a_grasp_two_cells_off_a_bar_is_snapped_and_three_cells_off_is_not() {
        // A 224² table with a vertical bar 6 px wide (x 100..106, y 60..160); cell 11.2 px.
        let (w, h) = (224usize, 224usize);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            for x in 0..w {
                let bar = (100..106).contains(&x) && (60..160).contains(&y);
                rgb.extend_from_slice(if bar { &[30, 30, 35] } else { &[180, 145, 108] });
            }
        }
        let obs = parked_observation(rgb, w as u32, h as u32, "screwdriver_rack");
        let camera = Camera::new(w as u32, h as u32);
        let cell = 11.2;
        let world = |u: f32, v: f32| {
            let (x, y) = camera.pixel_to_world(u, v);
            [x, y]
        };
        let pixel = |p: [f32; 2]| camera.world_to_pixel(p[0], p[1]);
        // 1.8 cells right of the bar's edge: onto the bar's centre line, x 103, y 110.
        let pick = world(106.0 + 1.8 * cell, 110.0);
        let place = world(106.0 + 1.8 * cell, 60.0);
        let snapped = snap_primitive(
            Primitive::PickPlace {
                pick,
                place,
                theta: 0.0,
            },
            &obs,
            cell,
            None,
        );
        let Primitive::PickPlace {
            pick: p, place: q, ..
        } = snapped
        else {
            panic!("{snapped:?}")
        };
        let (u, v) = pixel(p);
        assert!(
            (u - 103.0).abs() < 0.6 && (v - 110.0).abs() < 0.6,
            "{u} {v}"
        );
        // The place moved with the pick.
        let (du, _) = pixel(q);
        assert!((du - 103.0).abs() < 0.6, "{du}");
        // 3 cells off: nothing in reach, the press stays where it was.
        let far = world(106.0 + 3.0 * cell, 110.0);
        let rotate = Primitive::Rotate {
            at: far,
            delta: 0.5,
        };
        assert_eq!(snap_primitive(rotate, &obs, cell, None), rotate);
    }

    /// An observation of `rgb` with the robot parked at its home, below the image's bottom
    /// edge (so that its mask covers none of the image's objects).
    fn parked_observation(rgb: Vec<u8>, width: u32, height: u32, task: &str) -> Observation {
        Observation {
            rgb,
            width,
            height,
            state: [0.0, -0.25, 0.0, 0.0, 0.0],
            instruction: 0,
            task: task.into(),
            step: 0,
        }
    }

    #[test]
    fn a_drag_lands_the_objects_middle_where_the_flow_sends_it() {
        // A square object x 10..20, y 10..20 (middle (15, 15) px); the robot parked below the
        // image. A drag of the group centred on (15, 15) whose flow sends the object to
        // (30, 22) px presses just inside its outline and moves by (30, 22) − (15, 15),
        // whatever the drag's own end was.
        let rgb = image(&[(10, 10, 20, 20)]);
        let (w, h) = (40u32, 30u32);
        let obs = parked_observation(rgb, w, h, "serve");
        let camera = Camera::new(w, h);
        let world = |u: f32, v: f32| {
            let (x, y) = camera.pixel_to_world(u, v);
            [x, y]
        };
        let pixel = |p: [f32; 2]| camera.world_to_pixel(p[0], p[1]);
        let drag = Primitive::PushPull {
            start: world(18.5, 15.5),
            end: world(25.0, 15.5),
        };
        let group = GroupMotion {
            start: world(15.0, 15.0),
            end: world(25.0, 15.0),
            lands: world(30.0, 22.0),
        };
        let cell = 4.0;
        let Primitive::PushPull { start, end } = snap_primitive(drag, &obs, cell, Some(group))
        else {
            panic!("a drag stays a drag");
        };
        // The outline nearest the middle: the right edge's last pixel (column 19, 4.5 px
        // out), pressed the inset in from it.
        let inset = PRESS_INSET_M / camera.metres_per_pixel();
        let (su, sv) = pixel(start);
        assert!(
            (su - (19.5 - inset)).abs() < 1e-3 && (sv - 15.0).abs() < 1e-3,
            "pressed at ({su}, {sv}) px"
        );
        let (eu, ev) = pixel(end);
        assert!(
            (eu - (su + 15.0)).abs() < 0.6 && (ev - (sv + 7.0)).abs() < 0.6,
            "end at ({eu}, {ev}) px"
        );
        // Without the group the drag keeps its press (on the object) and its displacement.
        let Primitive::PushPull { start, end } = snap_primitive(drag, &obs, cell, None) else {
            panic!("a drag stays a drag");
        };
        let ((su, sv), (eu, ev)) = (pixel(start), pixel(end));
        assert!((su - 18.5).abs() < 1e-3 && (sv - 15.5).abs() < 1e-3);
        assert!((eu - 25.0).abs() < 1e-3 && (ev - 15.5).abs() < 1e-3);
    }

    #[test]
    fn a_drag_presses_inside_the_outline_nearest_the_middle_not_on_what_rests_there() {
        // A "plate" x 8..32, y 5..25 (middle (20, 15)), with table-coloured pixels inside it
        // (its pale inner part) and a long yellow "banana" along x from 10 to 30, which a
        // press at the plate's rim cells (left and right, 8–10 px out) would hit. The outline
        // nearest the middle is the top or bottom edge, 10 px out, not crossed by the banana.
        let mut rgb = image(&[(8, 5, 32, 25)]);
        let (w, h) = (40usize, 30usize);
        let paint = |rgb: &mut Vec<u8>, x0: usize, y0: usize, x1: usize, y1: usize, c: [u8; 3]| {
            for y in y0..y1 {
                for x in x0..x1 {
                    rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
                }
            }
        };
        paint(&mut rgb, 12, 8, 28, 12, [180, 145, 108]);
        paint(&mut rgb, 10, 13, 30, 17, [245, 210, 50]);
        let table = TableModel::new(&rgb, w as u32, h as u32).expect("sizes match");
        let press = table
            .press_inside_outline([20.0, 15.0], 14.0, 2.0)
            .expect("the outline is all round");
        // Top edge: first object row 5 (v in [5, 6)), found at 9.5 px from v = 15.
        let top = (press[1] - (5.5 + 2.0)).abs() < 1e-3;
        // Bottom edge: last object row 24, found at v = 24.5 (9.5 px).
        let bottom = (press[1] - (24.5 - 2.0)).abs() < 1e-3;
        assert!(
            (top || bottom) && (press[0] - 20.0).abs() < 1e-3,
            "pressed at {press:?}"
        );
        let (x, y) = (press[0] as usize, press[1] as usize);
        assert!(table.is_object(x, y), "on the plate");
        assert!(!(13..17).contains(&y), "not on the banana");
        // A middle with nothing around it within reach: no outline, no press.
        let empty = image(&[]);
        let table = TableModel::new(&empty, w as u32, h as u32).expect("sizes match");
        assert_eq!(table.press_inside_outline([20.0, 15.0], 10.0, 2.0), None);
    }

    /// The observation of scenario `index` of `task`'s extended set, the episode, and the pose
    /// and id of its first object of `kind`.
    fn extended_start(
        task: reset_sim::TaskId,
        index: usize,
        kind: reset_sim::ObjectKind,
    ) -> (Observation, reset_sim::Episode, Pose, reset_sim::ObjectId) {
        let spec = &reset_sim::protocol::scenarios(task, reset_sim::ScenarioSet::Extended)[index];
        let ep = reset_sim::Episode::build(spec, reset_sim::Embodiment::Robot).expect("builds");
        let obs = crate::harness::observe(&mut reset_render::Renderer::new(224, 224), &ep, 224);
        let id = ep.scene.find(kind).expect("the object");
        let pose = ep.scene.object(id).pose;
        (obs, ep, pose, id)
    }

    /// `drag` snapped on `obs` with the flow's moved `group`: its start and end, after checking
    /// that the press lands on object `target` of `ep`, whose middle is at `middle`.
    fn snapped_press_on(
        drag: Primitive,
        obs: &Observation,
        group: GroupMotion,
        ep: &reset_sim::Episode,
        target: reset_sim::ObjectId,
        middle: Pose,
    ) -> ([f32; 2], [f32; 2]) {
        let Primitive::PushPull { start, end } =
            snap_primitive(drag, obs, 224.0 / 20.0, Some(group))
        else {
            panic!("a drag stays a drag");
        };
        assert_eq!(
            ep.scene.topmost_at(start[0], start[1], 0.0),
            Some(target),
            "pressed at {start:?}, its middle at ({}, {})",
            middle.x,
            middle.y
        );
        (start, end)
    }

    #[test]
    fn a_far_plates_drag_presses_the_plate_not_the_banana_on_it() {
        // serve's extended OOD start 2: the banana's plate far, at the table's far edge. The
        // drag the controller made of its flow before 2026-12-25 pressed at the rim cell of
        // the moved group, 3.5 cm from the plate's middle, on the banana, and pulled it out.
        use reset_sim::ObjectKind::{Banana, BananaPlate};
        let (obs, ep, plate, plate_id) = extended_start(reset_sim::TaskId::Serve, 2, BananaPlate);
        let rim_press = [0.0079, 0.2226];
        let banana = ep.scene.find(Banana).expect("a banana");
        assert_eq!(
            ep.scene.topmost_at(rim_press[0], rim_press[1], 0.0),
            Some(banana),
            "the scenario still has the banana under the old press"
        );
        let spot = [0.12, 0.08];
        let drag = Primitive::PushPull {
            start: rim_press,
            end: [
                rim_press[0] + spot[0] - plate.x,
                rim_press[1] + spot[1] - plate.y,
            ],
        };
        // The flow's moved group is centred a grid cell's fraction off the plate's middle.
        let group = GroupMotion {
            start: [plate.x - 0.006, plate.y + 0.002],
            end: spot,
            lands: spot,
        };
        let (start, end) = snapped_press_on(drag, &obs, group, &ep, plate_id, plate);
        // The plate's middle lands on its spot: the press moves by spot − middle.
        let carried = [end[0] - start[0], end[1] - start[1]];
        let landed = [plate.x + carried[0], plate.y + carried[1]];
        assert!(
            (landed[0] - spot[0]).hypot(landed[1] - spot[1]) < 0.01,
            "lands at {landed:?}"
        );
    }

    #[test]
    fn a_bowl_beside_the_parked_robot_and_cut_by_the_view_is_pressed_on_itself() {
        // carrot_bowl's extended OOD start 17: the bowl (radius 9 cm) by the parked gripper at
        // the table's near edge, the image's edge cutting it. Neither the masked robot nor the
        // image's edge is the bowl's outline: counted as outline, the press went on the
        // robot's side or off the workspace.
        use reset_sim::ObjectKind::Bowl;
        let (obs, ep, bowl, bowl_id) = extended_start(reset_sim::TaskId::CarrotBowl, 17, Bowl);
        assert!(
            bowl.y - 0.09 < -0.3 && (bowl.x - obs.state[0]).hypot(bowl.y - obs.state[1]) < 0.12,
            "the scenario still has the bowl cut by the view, by the gripper: {bowl:?}"
        );
        let home = [0.08, 0.02];
        let drag = Primitive::PushPull {
            start: [bowl.x, bowl.y + 0.06],
            end: [home[0], home[1] + 0.06],
        };
        let group = GroupMotion {
            start: [bowl.x, bowl.y],
            end: home,
            lands: home,
        };
        let (start, _) = snapped_press_on(drag, &obs, group, &ep, bowl_id, bowl);
        assert!(reset_sim::scene::WORKSPACE.contains(start[0], start[1]));
        let out = (start[0] - bowl.x).hypot(start[1] - bowl.y);
        assert!(
            out > 0.06,
            "{out} m from the middle: near its rim, off the carrot"
        );
    }

    #[test]
    fn a_press_near_one_end_of_a_long_bar_walks_to_its_middle() {
        // A bar x 2..18 (middle 10), y 14..16, twice the extent (8 px) long: one growth from
        // its end sees half of it.
        let rgb = image(&[(2, 14, 18, 16)]);
        let table = TableModel::new(&rgb, 40, 30).expect("sizes match");
        let once = table.snap([3.0, 15.0], 2.0, 8.0).expect("on the bar");
        // One growth from x 2.5 reaches x 10 at most: its centroid is near x 6.
        assert!((once.at[0] - 6.5).abs() < 1.0, "{once:?}");
        let middle = table
            .snap_to_middle([3.0, 15.0], 2.0, 8.0, 10)
            .expect("on the bar");
        assert!((middle.at[0] - 10.0).abs() < 1.0, "{middle:?}");
        assert!((middle.at[1] - 15.0).abs() < 0.6, "{middle:?}");
        // Started at the middle, it stays there.
        let still = table
            .snap_to_middle([10.0, 15.0], 2.0, 8.0, 10)
            .expect("on the bar");
        assert!((still.at[0] - 10.0).abs() < 0.6, "{still:?}");
        // A bar longer than twice the extent: the point stops where the growth reaches the
        // near end, an extent in from it.
        let rgb = image(&[(2, 14, 38, 16)]);
        let table = TableModel::new(&rgb, 40, 30).expect("sizes match");
        let long = table
            .snap_to_middle([3.0, 15.0], 2.0, 8.0, 10)
            .expect("on the bar");
        assert!((long.at[0] - 10.0).abs() < 1.0, "{long:?}");
    }

    #[test]
    fn a_turn_pressed_at_a_screwdrivers_tip_by_the_gripper_goes_to_its_middle() {
        // Validation start 0 of screwdriver_rack: the screwdriver points at the parked
        // gripper, and in the image its tip touches it.
        let spec = &reset_sim::protocol::scenarios(
            reset_sim::TaskId::ScrewdriverRack,
            reset_sim::ScenarioSet::Validation,
        )[0];
        let ep = reset_sim::Episode::build(spec, reset_sim::Embodiment::Robot).expect("builds");
        let obs = crate::harness::observe(&mut reset_render::Renderer::new(224, 224), &ep, 224);
        let driver = ep
            .scene
            .objects()
            .iter()
            .find(|o| o.kind == reset_sim::ObjectKind::Screwdriver)
            .expect("a screwdriver")
            .pose;
        // 6 cm from its middle, towards the gripper (7 cm is its end).
        let tip = driver.transform_point(0.06, 0.0);
        let (tu, tv) = Camera::new(224, 224).world_to_pixel(tip.0, tip.1);
        let to_gripper = (tip.0 - obs.state[0]).hypot(tip.1 - obs.state[1]);
        assert!(to_gripper < 0.08, "{to_gripper} m from the gripper");
        let cell = 224.0 / 20.0;
        let rotate = Primitive::Rotate {
            at: [tip.0, tip.1],
            delta: 1.0,
        };
        let Primitive::Rotate { at, .. } = snap_primitive(rotate, &obs, cell, None) else {
            panic!("still a turn")
        };
        let off = (at[0] - driver.x).hypot(at[1] - driver.y);
        assert!(off < 0.01, "{off} m from the middle");
        assert!(ep.scene.topmost_at(at[0], at[1], 0.0).is_some());
        // Without the mask, the screwdriver and the arm are one object, and its middle is
        // off the screwdriver.
        let table = TableModel::new(&obs.rgb, 224, 224).expect("sizes match");
        let merged = table
            .snap_to_middle([tu, tv], 2.0 * cell, 3.0 * cell, MIDDLE_ROUNDS)
            .expect("an object");
        let masked = table
            .without_robot(Pose::new(obs.state[0], obs.state[1], obs.state[2]))
            .snap_to_middle([tu, tv], 2.0 * cell, 3.0 * cell, MIDDLE_ROUNDS)
            .expect("an object");
        assert!(
            merged.pixels > masked.pixels * 3 / 2,
            "{merged:?} {masked:?}"
        );
    }

    #[test]
    fn an_l_shaped_component_snaps_onto_itself() {
        // An L: its centroid (inside the bend) is off it; the snap is the member nearest it.
        let rgb = image(&[(5, 5, 25, 7), (5, 5, 7, 25)]);
        let table = TableModel::new(&rgb, 40, 30).expect("sizes match");
        let s = table.snap([8.0, 8.0], 4.0, 40.0).expect("L within reach");
        let (x, y) = (s.at[0].floor() as usize, s.at[1].floor() as usize);
        assert!(table.is_object(x, y), "{s:?}");
        // A buffer of the wrong size is refused.
        assert!(TableModel::new(&rgb, 41, 30).is_none());
    }
}
