//! Reading a robot gripper's position, heading and grip from a frame, for labelling robot play
//! that has video but no end-effector log.
//!
//! A lab knows what its own gripper looks like; ours has two fingers of one colour, parallel
//! bars on either side of its centre, which close on what it holds and close further still when
//! it presses down to push or turn. [`read_gripper`] finds the pair of finger-coloured blobs
//! of a finger's size that lie side by side (parallel, the line between them across their
//! length) and reads the gripper's centre (their midpoint), its axis (the line between them,
//! which gives the heading up to a half turn) and its grip from their separation. A sequence of
//! readings is then an end-effector log, and the play labeller that reads logs applies.
//!
//! The look is given in pixels ([`GripperLook`]); `reset_datagen` builds the simulated
//! gripper's from the renderer's drawing constants and the camera.

use crate::TrackError;

/// How the gripper looks in the frames (a JSON object with these fields, for a lab's own).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperLook {
    /// The fingers' colour.
    pub finger_rgb: [u8; 3],
    /// A pixel is finger-coloured when each channel is within this of `finger_rgb`.
    pub tolerance: u8,
    /// Area of one finger (pixels).
    pub finger_area_px: f32,
    /// Finger centres farther apart than this: the gripper is open.
    pub open_min_separation_px: f32,
    /// Finger centres at most this far apart: it presses down (push, drag, turn); between the
    /// two thresholds it holds something.
    pub press_max_separation_px: f32,
    /// Blobs farther apart than this are not one gripper's fingers.
    pub max_separation_px: f32,
}

impl GripperLook {
    /// Sizes must be positive and finite, and pressing fingers closer than open ones.
    pub fn validate(&self) -> Result<(), TrackError> {
        let sizes = [
            self.finger_area_px,
            self.open_min_separation_px,
            self.press_max_separation_px,
            self.max_separation_px,
        ];
        if sizes.iter().any(|v| !(v.is_finite() && *v > 0.0))
            || self.press_max_separation_px >= self.open_min_separation_px
        {
            return Err(TrackError::InvalidConfig(format!(
                "gripper look needs positive sizes and press < open separations: {self:?}"
            )));
        }
        Ok(())
    }
}

/// The gripper's grip as the fingers show it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripState {
    /// Fingers wide apart.
    Open,
    /// Closed on something.
    Holding,
    /// Closed tight, pressing down.
    Pressing,
}

/// One frame's reading of the gripper.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperReading {
    /// The gripper's centre (pixels, continuous coordinates: pixel centres at +0.5).
    pub centre: [f32; 2],
    /// Distance between the finger centres (pixels).
    pub separation: f32,
    /// Direction of the line from one finger to the other, image axes, in (−π/2, π/2]: the
    /// gripper's heading is this less a quarter turn, up to a half turn.
    pub axis: f32,
    /// What the separation says about the grip.
    pub grip: GripState,
}

/// One connected finger-coloured blob.
#[derive(Debug, Clone, Copy)]
struct Blob {
    area: f32,
    centroid: [f32; 2],
    /// Direction of its long axis (radians, image axes).
    major: f32,
    /// Long-axis to short-axis spread (√ of the covariance's eigenvalue ratio).
    elongation: f32,
}

/// Read the gripper from one `width`×`height` RGB frame; `None` when no pair of fingers shows.
pub fn read_gripper(
    frame: &[u8],
    width: usize,
    height: usize,
    look: &GripperLook,
) -> Result<Option<GripperReading>, TrackError> {
    if frame.len() != width * height * 3 {
        return Err(TrackError::Shape(format!(
            "frame has {} bytes, expected {} ({width}×{height} RGB)",
            frame.len(),
            width * height * 3
        )));
    }
    look.validate()?;
    let is_finger =
        |p: usize| (0..3).all(|c| frame[3 * p + c].abs_diff(look.finger_rgb[c]) <= look.tolerance);
    let blobs: Vec<Blob> = blobs(width, height, is_finger)
        .into_iter()
        .filter(|b| {
            b.area >= 0.4 * look.finger_area_px
                && b.area <= 1.6 * look.finger_area_px
                && b.elongation >= 1.8
        })
        .collect();
    // The best pair: parallel blobs side by side, of about the same size.
    let mut best: Option<(f32, usize, usize)> = None;
    for i in 0..blobs.len() {
        for j in i + 1..blobs.len() {
            let (a, b) = (blobs[i], blobs[j]);
            let (du, dv) = (b.centroid[0] - a.centroid[0], b.centroid[1] - a.centroid[1]);
            let d = du.hypot(dv);
            if d > look.max_separation_px || d < 0.5 * look.press_max_separation_px {
                continue;
            }
            let joining = dv.atan2(du);
            let parallel = half_turn_gap(a.major, b.major);
            // The line between the fingers runs across them.
            let across = (std::f32::consts::FRAC_PI_2 - half_turn_gap(joining, a.major)).abs();
            let sizes = (a.area - b.area).abs() / a.area.max(b.area);
            let cost = parallel + across + sizes;
            if cost < 0.8 && best.is_none_or(|(c, ..)| cost < c) {
                best = Some((cost, i, j));
            }
        }
    }
    let Some((_, i, j)) = best else {
        return Ok(None);
    };
    let (a, b) = (blobs[i].centroid, blobs[j].centroid);
    let (du, dv) = (b[0] - a[0], b[1] - a[1]);
    let separation = du.hypot(dv);
    let mut axis = dv.atan2(du);
    if axis <= -std::f32::consts::FRAC_PI_2 {
        axis += std::f32::consts::PI;
    } else if axis > std::f32::consts::FRAC_PI_2 {
        axis -= std::f32::consts::PI;
    }
    let grip = if separation > look.open_min_separation_px {
        GripState::Open
    } else if separation <= look.press_max_separation_px {
        GripState::Pressing
    } else {
        GripState::Holding
    };
    Ok(Some(GripperReading {
        centre: [(a[0] + b[0]) / 2.0 + 0.5, (a[1] + b[1]) / 2.0 + 0.5],
        separation,
        axis,
        grip,
    }))
}

/// The angle between two undirected lines (radians, 0 ..= π/2).
fn half_turn_gap(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(std::f32::consts::PI);
    d.min(std::f32::consts::PI - d)
}

/// The 8-connected blobs of the pixels `inside` says belong (centroids at pixel indices).
fn blobs(width: usize, height: usize, inside: impl Fn(usize) -> bool) -> Vec<Blob> {
    let mut seen = vec![false; width * height];
    let mut out = Vec::new();
    let mut stack = Vec::new();
    for start in 0..width * height {
        if seen[start] || !inside(start) {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) =
            (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
        while let Some(p) = stack.pop() {
            let (x, y) = ((p % width) as f64, (p / width) as f64);
            n += 1.0;
            sx += x;
            sy += y;
            sxx += x * x;
            syy += y * y;
            sxy += x * y;
            let (px, py) = (p % width, p / width);
            for ny in py.saturating_sub(1)..=(py + 1).min(height - 1) {
                for nx in px.saturating_sub(1)..=(px + 1).min(width - 1) {
                    let q = ny * width + nx;
                    if !seen[q] && inside(q) {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
        }
        let (mx, my) = (sx / n, sy / n);
        // A pixel is a unit square: its own spread (1/12) keeps one-pixel-wide bars finite.
        let (cxx, cyy, cxy) = (
            sxx / n - mx * mx + 1.0 / 12.0,
            syy / n - my * my + 1.0 / 12.0,
            sxy / n - mx * my,
        );
        let mean = (cxx + cyy) / 2.0;
        let spread = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
        out.push(Blob {
            area: n as f32,
            centroid: [mx as f32, my as f32],
            major: (0.5 * (2.0 * cxy).atan2(cxx - cyy)) as f32,
            elongation: ((mean + spread) / (mean - spread).max(1e-9)).sqrt() as f32,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 80;
    const H: usize = 60;
    const ORANGE: [u8; 3] = [230, 120, 20];

    fn look() -> GripperLook {
        GripperLook {
            finger_rgb: ORANGE,
            tolerance: 10,
            finger_area_px: 45.0,
            open_min_separation_px: 20.0,
            press_max_separation_px: 9.0,
            max_separation_px: 30.0,
        }
    }

    /// A grey frame with two 15×3 finger bars centred at `centre`, `offset` px either side
    /// along the direction `axis` (radians, image axes), plus any `extra` pixels painted orange.
    fn frame(centre: [f32; 2], offset: f32, axis: f32, extra: &[(usize, usize)]) -> Vec<u8> {
        let mut f = vec![128u8; W * H * 3];
        let (ax, ay) = (axis.cos(), axis.sin());
        for y in 0..H {
            for x in 0..W {
                let (u, v) = (x as f32 + 0.5 - centre[0], y as f32 + 0.5 - centre[1]);
                // Coordinates along the axis (across the fingers) and along the fingers.
                let (across, along) = (u * ax + v * ay, -u * ay + v * ax);
                let on = [-offset, offset]
                    .iter()
                    .any(|o| (across - o).abs() < 1.5 && along.abs() < 7.5);
                if on || extra.contains(&(x, y)) {
                    f[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&ORANGE);
                }
            }
        }
        f
    }

    #[test]
    fn reads_centre_axis_and_grip_of_drawn_fingers() {
        for (offset, grip) in [
            (12.0, GripState::Open),
            (7.0, GripState::Holding),
            (4.0, GripState::Pressing),
        ] {
            for axis in [0.0f32, 0.5, -1.2, 1.5707964] {
                // Off the pixel grid's half-pixel lines, so that no pixel centre sits on a
                // bar's edge.
                let f = frame([40.2, 30.3], offset, axis, &[]);
                let r = read_gripper(&f, W, H, &look()).unwrap().expect("found");
                assert!(
                    (r.centre[0] - 40.2).abs() < 0.3 && (r.centre[1] - 30.3).abs() < 0.3,
                    "{r:?}"
                );
                assert!((r.separation - 2.0 * offset).abs() < 0.6, "{r:?}");
                assert!(half_turn_gap(r.axis, axis) < 0.08, "axis {axis}: {r:?}");
                assert_eq!(r.grip, grip, "offset {offset}");
            }
        }
    }

    #[test]
    fn a_single_bar_or_a_big_blob_is_no_gripper() {
        // One finger only (the other far off-frame), and a 10×10 orange square.
        let f = frame([40.0, 30.0], 50.0, 0.0, &[]);
        assert_eq!(read_gripper(&f, W, H, &look()).unwrap(), None);
        let square: Vec<(usize, usize)> =
            (5..15).flat_map(|y| (5..15).map(move |x| (x, y))).collect();
        let f = frame([-50.0, -50.0], 4.0, 0.0, &square);
        assert_eq!(read_gripper(&f, W, H, &look()).unwrap(), None);
        // A square beside a real gripper does not confuse it.
        let f = frame([50.0, 35.0], 7.0, 0.3, &square);
        let r = read_gripper(&f, W, H, &look()).unwrap().expect("found");
        assert!((r.centre[0] - 50.0).abs() < 0.3, "{r:?}");
    }

    #[test]
    fn bad_frames_and_looks_are_refused() {
        assert!(read_gripper(&[0u8; 10], W, H, &look()).is_err());
        let f = frame([40.0, 30.0], 7.0, 0.0, &[]);
        let bad = GripperLook {
            press_max_separation_px: 25.0,
            ..look()
        };
        assert!(read_gripper(&f, W, H, &bad).is_err());
        let nan = GripperLook {
            finger_area_px: f32::NAN,
            ..look()
        };
        assert!(read_gripper(&f, W, H, &nan).is_err());
    }
}
