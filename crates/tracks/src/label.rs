//! Video-only labelling of a robot-play clip (one primitive): which points the primitive
//! moved, when it interacted with the object, and which primitive it was, from the tracks
//! alone, for play data that lacks an end-effector log.
//!
//! The rules follow the paper (§4.3) where it gives them: a point belongs to the moved object
//! when its largest per-frame displacement exceeds 1.2 px, and the interaction window is where
//! the mean displacement of those points exceeds 0.5 px. Points that move from the very start
//! of the clip belong to the manipulator travelling to its target (an object only moves once
//! it is reached) and are left out. The class comes from a least-squares rigid fit
//! (Kabsch/Umeyama in 2-D) of the object's points from the window's start to its end: a turn
//! about a centre on the object is a rotation; otherwise the object translated, and a carried
//! object travels faster than a pushed one. Positions come from the gripper where it is in
//! view (the manipulator's points that moved rigidly with the object): where it took hold
//! and let go, or for a push where it was set down (the still frame before it slid into the
//! object); a rotation holds at the fitted turn's centre.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::{TrackError, Tracks};

/// The primitive classes, in the order every model uses (push-pull, pick-place, rotate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionClass {
    /// Slide the object along the table.
    PushPull,
    /// Carry it somewhere else.
    PickPlace,
    /// Turn it in place.
    Rotate,
}

impl MotionClass {
    /// Index in the shared class order.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Thresholds of [`label_play_clip`]; the defaults suit 224×224 video at 10 Hz.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LabelConfig {
    /// A point was moved when its largest per-frame displacement exceeds this (px).
    pub moved_px: f32,
    /// Frames whose mean displacement of moved points exceeds this are in the window (px).
    pub window_px: f32,
    /// Points already moving in the first `manipulator_frames` deltas are the manipulator's.
    pub manipulator_frames: usize,
    /// A rotation needs at least this net turn (radians)…
    pub min_turn: f32,
    /// …about a centre no further than this outside the object's extent (px).
    pub centre_margin_px: f32,
    /// Translations whose median speed exceeds this (px per frame) were carried (pick-place).
    pub carry_speed_px: f32,
    /// Points further than this from the rigid fit are not on the moved object (px).
    pub rigid_tolerance_px: f32,
    /// A manipulator slower than this (px per frame) while the object turned was rotating it.
    pub still_speed_px: f32,
    /// A point has set off once it moves by more than this fraction of its own largest
    /// per-frame displacement…
    pub relative_onset: f32,
    /// …and by more than this (px; below it, tracking noise).
    pub still_px: f32,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            moved_px: 1.2,
            window_px: 0.5,
            manipulator_frames: 1,
            min_turn: 0.25,
            centre_margin_px: 6.0,
            carry_speed_px: 9.5,
            rigid_tolerance_px: 3.0,
            still_speed_px: 3.0,
            relative_onset: 0.25,
            still_px: 0.1,
        }
    }
}

/// What the labeller found in one clip (pixel coordinates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlayLabel {
    /// The primitive's class.
    pub class: MotionClass,
    /// Parameters in the shared layout `[start x, start y, end x, end y, angle]` (pixels and
    /// radians, image axes: angle positive from +x toward +y, i.e. clockwise on screen):
    /// where the manipulator took hold of the object (for a push, where it was set down) and
    /// where it let go (a rotation: its centre, twice), and the object's turn.
    pub params: [f32; 5],
    /// Per query point: on the moved object.
    pub moved: Vec<bool>,
    /// Per query point: on the manipulator (excluded).
    pub manipulator: Vec<bool>,
    /// Frames of the interaction (a range of frame indices).
    pub window: Range<usize>,
    /// Bounding box `[x0, y0, x1, y1]` of the moved points at the window's start.
    pub bbox: [f32; 4],
    /// Net rigid motion over the window: rotation (radians) and translation of the centroid.
    pub turn: f32,
    /// Centroid translation (px).
    pub shift: [f32; 2],
    /// Median speed of the object's centroid in the window (px per frame).
    pub speed_px: f32,
    /// Upper-quartile speed of the manipulator's points in the window (px per frame; `None`
    /// when no manipulator point was tracked).
    pub manipulator_speed_px: Option<f32>,
    /// How far the rotation centre lies outside the moved object's extent (px; 0 when inside,
    /// infinite for a pure translation).
    pub centre_distance_px: f32,
}

/// Label one play clip from its tracks, or `None` when nothing moved.
pub fn label_play_clip(
    tracks: &Tracks,
    cfg: &LabelConfig,
) -> Result<Option<PlayLabel>, TrackError> {
    if tracks.frames() < 3 {
        return Err(TrackError::Shape(format!(
            "a play clip needs at least 3 frames to be labelled, this one has {}",
            tracks.frames()
        )));
    }
    let (t, n) = (tracks.frames(), tracks.points());
    let delta = |f: usize, p: usize| -> Option<f32> {
        let (a, va) = tracks.at(f - 1, p);
        let (b, vb) = tracks.at(f, p);
        (va && vb).then(|| (b[0] - a[0]).hypot(b[1] - a[1]))
    };
    let max_delta: Vec<f32> = (0..n)
        .map(|p| (1..t).filter_map(|f| delta(f, p)).fold(0.0, f32::max))
        .collect();
    // Onset: the first frame a point moves by more than window_px.
    let onset: Vec<Option<usize>> = (0..n)
        .map(|p| (1..t).find(|&f| delta(f, p).is_some_and(|d| d > cfg.window_px)))
        .collect();
    // Onset relative to each point's own top speed: a link near the robot's base moves a
    // fraction of a pixel per frame from the first frame on, as fast relative to its top
    // speed as the gripper is; an object is still until the manipulator reaches it.
    let relative_onset: Vec<Option<usize>> = (0..n)
        .map(|p| {
            let at = (cfg.relative_onset * max_delta[p]).max(cfg.still_px);
            (1..t).find(|&f| delta(f, p).is_some_and(|d| d > at))
        })
        .collect();
    let candidate = |p: usize| max_delta[p] > cfg.moved_px;
    // The object starts moving when the manipulator reaches it: the first onset (after the
    // first frames) among the points that moved fast, at least half as fast as the fastest
    // point that did not start with the manipulator. Slow points that started earlier are
    // the manipulator's far links, whose onsets straggle as the arm speeds up.
    // An object is seen standing still before it moves: a point hidden in the first frames
    // (a part of the gripper under another) that shows up moving is the manipulator's.
    let seen_still =
        |p: usize| (0..=cfg.manipulator_frames + 1).all(|f| tracks.at(f.min(t - 1), p).1);
    let late: Vec<usize> = (0..n)
        .filter(|&p| {
            candidate(p) && seen_still(p) && onset[p].is_some_and(|o| o > cfg.manipulator_frames)
        })
        .collect();
    let fastest = late.iter().map(|&p| max_delta[p]).fold(0.0f32, f32::max);
    let object_onset = late
        .iter()
        .filter(|&&p| max_delta[p] >= 0.5 * fastest)
        .filter_map(|&p| onset[p])
        .min()
        .unwrap_or(t);
    let manipulator: Vec<bool> = (0..n)
        .map(|p| {
            relative_onset[p].is_some_and(|o| o <= cfg.manipulator_frames)
                || (candidate(p) && !seen_still(p))
                || onset[p].is_some_and(|o| o <= cfg.manipulator_frames || o + 1 < object_onset)
        })
        .collect();
    let mut moved: Vec<bool> = (0..n).map(|p| !manipulator[p] && candidate(p)).collect();
    let mut idx: Vec<usize> = (0..n).filter(|&p| moved[p]).collect();
    if idx.is_empty() {
        return Ok(None);
    }
    // Interaction window: frames where the moved points' mean displacement exceeds window_px.
    let mean_delta = |f: usize| -> f32 {
        let d: Vec<f32> = idx.iter().filter_map(|&p| delta(f, p)).collect();
        if d.is_empty() {
            0.0
        } else {
            d.iter().sum::<f32>() / d.len() as f32
        }
    };
    // Nothing before the object onset is interaction (the manipulator was still on its way).
    let active: Vec<usize> = (object_onset.max(1)..t)
        .filter(|&f| mean_delta(f) > cfg.window_px)
        .collect();
    let (Some(&first), Some(&last)) = (active.first(), active.last()) else {
        return Ok(None);
    };
    let window = first - 1..last + 1;
    let (f0, f1) = (window.start, window.end - 1);
    // Rigid fit on the object's points visible at both ends of the window.
    let pairs: Vec<([f32; 2], [f32; 2])> = idx
        .iter()
        .filter_map(|&p| {
            let (a, va) = tracks.at(f0, p);
            let (b, vb) = tracks.at(f1, p);
            (va && vb).then_some((a, b))
        })
        .collect();
    let Some(mut fit) = RigidFit::fit(&pairs) else {
        return Ok(None);
    };
    // Points that do not move rigidly with the rest (the arm sweeping past after contact,
    // a neighbour nudged aside) leave the object set; refit on the others.
    let outlier = |fit: &RigidFit, a: [f32; 2], b: [f32; 2]| {
        let q = fit.apply(a);
        (q[0] - b[0]).hypot(q[1] - b[1]) > cfg.rigid_tolerance_px
    };
    let inliers: Vec<([f32; 2], [f32; 2])> = pairs
        .iter()
        .copied()
        .filter(|&(a, b)| !outlier(&fit, a, b))
        .collect();
    if !inliers.is_empty() && inliers.len() < pairs.len() {
        if let Some(refit) = RigidFit::fit(&inliers) {
            fit = refit;
        }
        for &p in &idx {
            let (a, va) = tracks.at(f0, p);
            let (b, vb) = tracks.at(f1, p);
            if va && vb && outlier(&fit, a, b) {
                moved[p] = false;
            }
        }
        idx.retain(|&p| moved[p]);
    }
    let start_pts: Vec<[f32; 2]> = idx.iter().map(|&p| tracks.at(f0, p).0).collect();
    let bbox = start_pts.iter().fold(
        [
            f32::INFINITY,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NEG_INFINITY,
        ],
        |b, p| {
            [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ]
        },
    );
    let centre = fit.centre();
    // How far the rotation centre lies outside the object: its distance from the centroid
    // beyond the object's radius (points near the centre of a turn barely move, so the moved
    // points need not surround it).
    let radius = start_pts
        .iter()
        .map(|p| (p[0] - fit.c0[0]).hypot(p[1] - fit.c0[1]))
        .fold(0.0f32, f32::max);
    let centre_distance_px = centre.map_or(f32::INFINITY, |c| {
        ((c[0] - fit.c0[0]).hypot(c[1] - fit.c0[1]) - radius).max(0.0)
    });
    // Speed of the object's centroid, frame to frame inside the window.
    let mut speeds: Vec<f32> = (f0 + 1..=f1)
        .filter_map(|f| {
            let (mut s, mut k) = ([0.0f32; 2], 0);
            for &p in &idx {
                let (a, va) = tracks.at(f - 1, p);
                let (b, vb) = tracks.at(f, p);
                if va && vb {
                    s = [s[0] + b[0] - a[0], s[1] + b[1] - a[1]];
                    k += 1;
                }
            }
            (k > 0).then(|| s[0].hypot(s[1]) / k as f32)
        })
        .collect();
    speeds.sort_by(f32::total_cmp);
    // The upper half of the window's speeds: acceleration and the last, partial frame would
    // pull a plain median down.
    let speed_px = speeds.get(speeds.len() * 3 / 4).copied().unwrap_or(0.0);
    // How fast the manipulator itself travelled during the interaction: still while it
    // turns an object, at pushing speed while it slides one, faster while it carries one.
    let mut manip_speeds: Vec<f32> = (f0 + 1..=f1)
        .flat_map(|f| {
            (0..n)
                .filter(|&p| manipulator[p])
                .filter_map(move |p| delta(f, p))
        })
        .collect();
    manip_speeds.sort_by(f32::total_cmp);
    let manipulator_speed_px = manip_speeds.get(manip_speeds.len() * 3 / 4).copied();
    let rotated = fit.turn.abs() >= cfg.min_turn;
    // A manipulator that stays put while the object moves is turning it; without one in view
    // the object's own motion must show a turn about a centre on it.
    let turned = match manipulator_speed_px {
        Some(v) => v < cfg.still_speed_px,
        None => rotated && centre_distance_px <= cfg.centre_margin_px,
    };
    let class = if turned {
        MotionClass::Rotate
    } else if speed_px > cfg.carry_speed_px {
        MotionClass::PickPlace
    } else {
        MotionClass::PushPull
    };
    // Without the gripper in view, where the manipulator took hold: the centre of the
    // object's points it covered as it arrived (visible at the clip's start, hidden just
    // before the window); the centroid when none was covered. A rotation holds at its centre.
    // The gripper: manipulator points that moved rigidly with the object over the window.
    let gripper: Vec<usize> = (0..n)
        .filter(|&p| manipulator[p])
        .filter(|&p| {
            let (a, va) = tracks.at(f0, p);
            let (b, vb) = tracks.at(f1, p);
            va && vb && !outlier(&fit, a, b)
        })
        .collect();
    let centroid_at = |f: usize| -> Option<[f32; 2]> {
        let pts: Vec<[f32; 2]> = gripper
            .iter()
            .filter_map(|&p| {
                let (q, v) = tracks.at(f, p);
                v.then_some(q)
            })
            .collect();
        mean_point(&pts)
    };
    // Where the gripper set down: back from the window's start while it was still sliding.
    let set_down = || -> Option<[f32; 2]> {
        let mut f = f0;
        let mut at = centroid_at(f)?;
        while f > 0 {
            let Some(prev) = centroid_at(f - 1) else {
                break;
            };
            if (at[0] - prev[0]).hypot(at[1] - prev[1]) <= cfg.window_px {
                break;
            }
            at = prev;
            f -= 1;
        }
        Some(at)
    };
    let held = match class {
        MotionClass::Rotate => None,
        MotionClass::PickPlace => centroid_at(f0).zip(centroid_at(f1)),
        MotionClass::PushPull => set_down().zip(centroid_at(f1)),
    };
    let [start, end] = match held {
        Some((s0, s1)) => [s0, s1],
        None => {
            let start = match class {
                MotionClass::Rotate => centre.unwrap_or(fit.c0),
                _ => {
                    let covered: Vec<[f32; 2]> = idx
                        .iter()
                        .filter(|&&p| tracks.at(0, p).1 && !tracks.at(f0, p).1)
                        .map(|&p| tracks.at(0, p).0)
                        .collect();
                    mean_point(&covered).unwrap_or(fit.c0)
                }
            };
            [start, fit.apply(start)]
        }
    };
    Ok(Some(PlayLabel {
        class,
        params: [start[0], start[1], end[0], end[1], fit.turn],
        moved,
        manipulator,
        window,
        bbox,
        turn: fit.turn,
        shift: [fit.c1[0] - fit.c0[0], fit.c1[1] - fit.c0[1]],
        speed_px,
        manipulator_speed_px,
        centre_distance_px,
    }))
}

/// The mean of `pts` (`None` when there are none).
fn mean_point(pts: &[[f32; 2]]) -> Option<[f32; 2]> {
    (!pts.is_empty()).then(|| {
        let s = pts
            .iter()
            .fold([0.0, 0.0], |a, q| [a[0] + q[0], a[1] + q[1]]);
        [s[0] / pts.len() as f32, s[1] / pts.len() as f32]
    })
}

/// A point at the start and at the end of a motion.
type PointPair = ([f32; 2], [f32; 2]);

/// Least-squares 2-D rigid motion `b ≈ R(turn)·(a − c0) + c1`.
#[derive(Debug, Clone, Copy)]
struct RigidFit {
    turn: f32,
    c0: [f32; 2],
    c1: [f32; 2],
}

impl RigidFit {
    fn fit(pairs: &[([f32; 2], [f32; 2])]) -> Option<Self> {
        if pairs.is_empty() {
            return None;
        }
        let k = pairs.len() as f64;
        let mean = |sel: fn(&PointPair) -> [f32; 2]| {
            let s = pairs
                .iter()
                .map(sel)
                .fold([0.0f64; 2], |a, p| [a[0] + p[0] as f64, a[1] + p[1] as f64]);
            [s[0] / k, s[1] / k]
        };
        let c0 = mean(|p| p.0);
        let c1 = mean(|p| p.1);
        // The optimal angle maximises Σ (b'·R a'): atan2(Σ a'×b', Σ a'·b').
        let (mut dot, mut cross) = (0.0f64, 0.0f64);
        for (a, b) in pairs {
            let (ax, ay) = (a[0] as f64 - c0[0], a[1] as f64 - c0[1]);
            let (bx, by) = (b[0] as f64 - c1[0], b[1] as f64 - c1[1]);
            dot += ax * bx + ay * by;
            cross += ax * by - ay * bx;
        }
        // A single point (or all coincident) carries no rotation.
        let turn = if dot.abs() + cross.abs() < 1e-9 {
            0.0
        } else {
            cross.atan2(dot)
        };
        Some(Self {
            turn: turn as f32,
            c0: [c0[0] as f32, c0[1] as f32],
            c1: [c1[0] as f32, c1[1] as f32],
        })
    }

    fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.turn.sin_cos();
        let (x, y) = (p[0] - self.c0[0], p[1] - self.c0[1]);
        [self.c1[0] + c * x - s * y, self.c1[1] + s * x + c * y]
    }

    /// The fixed point of the motion (`None` for a near-pure translation).
    fn centre(&self) -> Option<[f32; 2]> {
        // p = R(p − c0) + c1  ⇔  (I − R) p = c1 − R c0.
        let (s, c) = self.turn.sin_cos();
        let det = (1.0 - c) * (1.0 - c) + s * s;
        if det < 1e-6 {
            return None;
        }
        let rc0 = [
            c * self.c0[0] - s * self.c0[1],
            s * self.c0[0] + c * self.c0[1],
        ];
        let r = [self.c1[0] - rc0[0], self.c1[1] - rc0[1]];
        // (I − R)⁻¹ = [[1−c, −s], [s, 1−c]] / det.
        Some([
            ((1.0 - c) * r[0] - s * r[1]) / det,
            (s * r[0] + (1.0 - c) * r[1]) / det,
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 5×5 block of points at 4 px spacing around (100, 100), still for 3 frames, then moved
    /// by `motion(k)` (k = 1..=steps, the fraction done), then still again; plus 4 table points.
    fn clip(steps: usize, motion: impl Fn(f32, [f32; 2]) -> [f32; 2]) -> Tracks {
        let base: Vec<[f32; 2]> = (0..25)
            .map(|i| [92.0 + 4.0 * (i % 5) as f32, 92.0 + 4.0 * (i / 5) as f32])
            .chain([[10.0, 10.0], [200.0, 10.0], [10.0, 200.0], [200.0, 200.0]])
            .collect();
        let frames = steps + 6;
        let mut xy = Vec::new();
        for f in 0..frames {
            let k = (f.saturating_sub(3)).min(steps) as f32 / steps as f32;
            for (i, &p) in base.iter().enumerate() {
                xy.push(if i < 25 { motion(k, p) } else { p });
            }
        }
        Tracks::new(frames, base.len(), xy, vec![true; frames * base.len()]).unwrap()
    }

    /// `tracks` with extra points appended, at `arm(f)` in frame `f` (always visible).
    fn with_arm(tracks: &Tracks, arm: impl Fn(usize) -> Vec<[f32; 2]>) -> Tracks {
        let extra = arm(0).len();
        let n = tracks.points() + extra;
        let mut xy = Vec::new();
        for f in 0..tracks.frames() {
            xy.extend_from_slice(tracks.frame_xy(f));
            xy.extend(arm(f));
        }
        Tracks::new(tracks.frames(), n, xy, vec![true; tracks.frames() * n]).unwrap()
    }

    #[test]
    fn the_object_speed_tells_a_carry_and_slow_arm_links_are_not_the_object() {
        // The object is carried 60 px in 5 frames (12 px/frame) from frame 3. The gripper
        // arrives at 13 px/frame over frames 1–3 and then moves with the object; a link near
        // the robot's base moves 0.4 px/frame on the way and 1.5 px/frame during the carry, so
        // it passes 0.5 px only when the object sets off.
        let object = clip(5, |k, p| [p[0] + 60.0 * k, p[1]]);
        let carried = |f: usize| 60.0 * (f.saturating_sub(3)).min(5) as f32 / 5.0;
        let tr = with_arm(&object, |f| {
            let approach = 13.0 * f.min(3) as f32;
            let link = 0.4 * f.min(3) as f32 + 0.125 * carried(f);
            vec![
                [100.0 - 39.0 + approach + carried(f), 100.0],
                [20.0 + link, 220.0],
            ]
        });
        let l = label_play_clip(&tr, &LabelConfig::default())
            .unwrap()
            .unwrap();
        assert_eq!(l.class, MotionClass::PickPlace, "{l:?}");
        assert!(l.manipulator[29] && l.manipulator[30], "{l:?}");
        assert!(!l.moved[30], "the slow link is not part of the object");
        assert!((l.shift[0] - 60.0).abs() < 1e-3, "{l:?}");
        // Picked and placed where the gripper, which moved with the object, was then.
        let near = |a: f32, b: f32| (a - b).abs() < 1e-3;
        assert!(
            near(l.params[0], 100.0) && near(l.params[1], 100.0),
            "{l:?}"
        );
        assert!(
            near(l.params[2], 160.0) && near(l.params[3], 100.0),
            "{l:?}"
        );
        // The same motion at 6 px/frame is a push, by a gripper set down at x = 87 (it
        // stands still over frames 2–3) that then slides it.
        let object = clip(10, |k, p| [p[0] + 60.0 * k, p[1]]);
        let tr = with_arm(&object, |f| {
            let pushed = 60.0 * (f.saturating_sub(3)).min(10) as f32 / 10.0;
            vec![[61.0 + 13.0 * f.min(2) as f32 + pushed, 100.0]]
        });
        let l = label_play_clip(&tr, &LabelConfig::default())
            .unwrap()
            .unwrap();
        assert_eq!(l.class, MotionClass::PushPull, "{l:?}");
        assert!(near(l.params[0], 87.0) && near(l.params[2], 147.0), "{l:?}");
    }

    #[test]
    fn rigid_fit_recovers_a_known_motion() {
        let (turn, c) = (0.7f32, [3.0f32, -2.0f32]);
        let pts = [[0.0, 0.0], [4.0, 1.0], [-2.0, 5.0], [1.0, -3.0]];
        let pairs: Vec<_> = pts
            .iter()
            .map(|&a: &[f32; 2]| {
                let (s, co) = turn.sin_cos();
                (
                    a,
                    [co * a[0] - s * a[1] + c[0], s * a[0] + co * a[1] + c[1]],
                )
            })
            .collect();
        let fit = RigidFit::fit(&pairs).unwrap();
        assert!((fit.turn - turn).abs() < 1e-5);
        for (a, b) in &pairs {
            let q = fit.apply(*a);
            assert!((q[0] - b[0]).abs() < 1e-4 && (q[1] - b[1]).abs() < 1e-4);
        }
        // The fixed point of x ↦ R x + c maps to itself.
        let p = fit.centre().unwrap();
        let q = fit.apply(p);
        assert!(
            (q[0] - p[0]).abs() < 1e-3 && (q[1] - p[1]).abs() < 1e-3,
            "{p:?} {q:?}"
        );
    }

    #[test]
    fn a_turn_about_a_point_on_the_object_is_a_rotation() {
        let (cx, cy, turn) = (96.0, 100.0, 1.0f32);
        let tr = clip(8, |k, p| {
            let (s, c) = (turn * k).sin_cos();
            let (x, y) = (p[0] - cx, p[1] - cy);
            [cx + c * x - s * y, cy + s * x + c * y]
        });
        let l = label_play_clip(&tr, &LabelConfig::default())
            .unwrap()
            .unwrap();
        assert_eq!(l.class, MotionClass::Rotate, "{l:?}");
        assert!((l.turn - turn).abs() < 1e-3, "{l:?}");
        assert!((l.params[0] - cx).abs() < 0.05 && (l.params[1] - cy).abs() < 0.05);
        // 1/8 rad per frame: only points more than 1.2 / (1/8) = 9.6 px from the centre move
        // more than 1.2 px in a frame.
        for (i, &m) in l.moved.iter().enumerate().take(25) {
            let (x, y) = (92.0 + 4.0 * (i % 5) as f32, 92.0 + 4.0 * (i / 5) as f32);
            let r = (x - cx).hypot(y - cy);
            assert_eq!(m, r * (turn / 8.0) > 1.2 * 1.0001, "point {i} at r = {r}");
        }
        assert!(l.moved[25..].iter().all(|&m| !m), "table points never move");
        assert_eq!(l.window, 3..12);
    }

    #[test]
    fn fast_translation_is_carried_slow_is_pushed() {
        // 60 px in 4 frames = 15 px/frame: carried; in 10 frames = 6 px/frame: pushed.
        let fast = clip(4, |k, p| [p[0] + 60.0 * k, p[1]]);
        let l = label_play_clip(&fast, &LabelConfig::default())
            .unwrap()
            .unwrap();
        assert_eq!(l.class, MotionClass::PickPlace, "{l:?}");
        assert!((l.params[2] - l.params[0] - 60.0).abs() < 1e-3);
        let slow = clip(10, |k, p| [p[0], p[1] + 60.0 * k]);
        let l = label_play_clip(&slow, &LabelConfig::default())
            .unwrap()
            .unwrap();
        assert_eq!(l.class, MotionClass::PushPull, "{l:?}");
        assert!((l.shift[1] - 60.0).abs() < 1e-3 && l.shift[0].abs() < 1e-3);
        assert_eq!(l.bbox, [92.0, 92.0, 108.0, 108.0]);
    }

    #[test]
    fn nothing_moving_gives_no_label_and_short_clips_are_rejected() {
        let still = clip(5, |_, p| p);
        assert_eq!(
            label_play_clip(&still, &LabelConfig::default()).unwrap(),
            None
        );
        let tiny = Tracks::new(2, 1, vec![[1.0, 1.0]; 2], vec![true; 2]).unwrap();
        assert!(label_play_clip(&tiny, &LabelConfig::default()).is_err());
    }
}
