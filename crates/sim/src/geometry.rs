//! Planar geometry in SI units: poses (metres, radians), object footprints and the queries the
//! simulator needs (point containment, bounding radius). Independent of the physics engine so
//! that rendering and agents can use it without touching rapier.

use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// A planar pose: position in metres, heading in radians (counter-clockwise from +x).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose {
    pub x: f32,
    pub y: f32,
    pub theta: f32,
}

impl Pose {
    pub const fn new(x: f32, y: f32, theta: f32) -> Self {
        Self { x, y, theta }
    }

    /// Compose `self ∘ local`: the pose of a frame given in `self`'s coordinates.
    pub fn compose(&self, local: &Pose) -> Pose {
        let (s, c) = self.theta.sin_cos();
        Pose {
            x: self.x + c * local.x - s * local.y,
            y: self.y + s * local.x + c * local.y,
            theta: wrap_angle(self.theta + local.theta),
        }
    }

    /// The pose of `world` expressed in `self`'s frame (inverse of [`Pose::compose`]).
    pub fn relative(&self, world: &Pose) -> Pose {
        let (s, c) = self.theta.sin_cos();
        let dx = world.x - self.x;
        let dy = world.y - self.y;
        Pose {
            x: c * dx + s * dy,
            y: -s * dx + c * dy,
            theta: wrap_angle(world.theta - self.theta),
        }
    }

    /// Map a point given in this frame to world coordinates.
    pub fn transform_point(&self, px: f32, py: f32) -> (f32, f32) {
        let (s, c) = self.theta.sin_cos();
        (self.x + c * px - s * py, self.y + s * px + c * py)
    }

    /// Map a world point into this frame.
    pub fn inverse_transform_point(&self, wx: f32, wy: f32) -> (f32, f32) {
        let (s, c) = self.theta.sin_cos();
        let dx = wx - self.x;
        let dy = wy - self.y;
        (c * dx + s * dy, -s * dx + c * dy)
    }

    pub fn distance_to(&self, x: f32, y: f32) -> f32 {
        ((self.x - x).powi(2) + (self.y - y).powi(2)).sqrt()
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// Wrap an angle to (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    if !a.is_finite() {
        return a;
    }
    let mut r = a % (2.0 * PI);
    if r > PI {
        r -= 2.0 * PI;
    } else if r <= -PI {
        r += 2.0 * PI;
    }
    r
}

/// Smallest absolute difference between two headings of an object with `symmetry`-fold
/// rotational symmetry (1: none, 2: a rod, 4: a square; 0: round, always 0).
pub fn heading_error(a: f32, b: f32, symmetry: u32) -> f32 {
    if symmetry == 0 {
        return 0.0;
    }
    let period = 2.0 * PI / symmetry as f32;
    let d = (a - b).rem_euclid(period);
    d.min(period - d)
}

/// The footprint of an object seen from above, in its own frame (centred at the origin).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// A disc of radius `r`.
    Disc { r: f32 },
    /// An axis-aligned rectangle with half extents `hx`, `hy`.
    Rect { hx: f32, hy: f32 },
    /// A stadium along local x: segment of half length `half_len`, rounded with radius `r`.
    Capsule { half_len: f32, r: f32 },
}

impl Shape {
    /// Whether the local point lies inside the footprint grown by `margin`.
    pub fn contains_local(&self, px: f32, py: f32, margin: f32) -> bool {
        match *self {
            Shape::Disc { r } => px * px + py * py <= (r + margin).powi(2),
            Shape::Rect { hx, hy } => px.abs() <= hx + margin && py.abs() <= hy + margin,
            Shape::Capsule { half_len, r } => {
                let cx = px.clamp(-half_len, half_len);
                (px - cx).powi(2) + py * py <= (r + margin).powi(2)
            }
        }
    }

    /// Radius of the smallest origin-centred disc containing the footprint.
    pub fn bounding_radius(&self) -> f32 {
        match *self {
            Shape::Disc { r } => r,
            Shape::Rect { hx, hy } => (hx * hx + hy * hy).sqrt(),
            Shape::Capsule { half_len, r } => half_len + r,
        }
    }

    /// Half extents of the footprint's axis-aligned box in the object frame.
    pub fn half_extents(&self) -> (f32, f32) {
        match *self {
            Shape::Disc { r } => (r, r),
            Shape::Rect { hx, hy } => (hx, hy),
            Shape::Capsule { half_len, r } => (half_len + r, r),
        }
    }

    /// Points on the footprint's outline (object frame), for containment tests.
    pub fn outline_points(&self) -> Vec<(f32, f32)> {
        match *self {
            Shape::Disc { r } => (0..8)
                .map(|k| {
                    let a = k as f32 * std::f32::consts::FRAC_PI_4;
                    (r * a.cos(), r * a.sin())
                })
                .collect(),
            Shape::Rect { hx, hy } => vec![(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)],
            Shape::Capsule { half_len, r } => vec![
                (half_len + r, 0.0),
                (-half_len - r, 0.0),
                (half_len, r),
                (half_len, -r),
                (-half_len, r),
                (-half_len, -r),
            ],
        }
    }

    /// Area in m², used for masses.
    pub fn area(&self) -> f32 {
        match *self {
            Shape::Disc { r } => PI * r * r,
            Shape::Rect { hx, hy } => 4.0 * hx * hy,
            Shape::Capsule { half_len, r } => 4.0 * half_len * r + PI * r * r,
        }
    }
}

/// An axis-aligned rectangle in world coordinates (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    pub x_min: f32,
    pub y_min: f32,
    pub x_max: f32,
    pub y_max: f32,
}

impl Rect {
    pub const fn new(x_min: f32, y_min: f32, x_max: f32, y_max: f32) -> Self {
        Self {
            x_min,
            y_min,
            x_max,
            y_max,
        }
    }
    pub fn centered(cx: f32, cy: f32, hx: f32, hy: f32) -> Self {
        Self::new(cx - hx, cy - hy, cx + hx, cy + hy)
    }
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x_min && x <= self.x_max && y >= self.y_min && y <= self.y_max
    }
    pub fn width(&self) -> f32 {
        self.x_max - self.x_min
    }
    pub fn height(&self) -> f32 {
        self.y_max - self.y_min
    }
    pub fn center(&self) -> (f32, f32) {
        (
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        )
    }
    /// Shrink by `m` on every side.
    pub fn inset(&self, m: f32) -> Rect {
        Rect::new(
            self.x_min + m,
            self.y_min + m,
            self.x_max - m,
            self.y_max - m,
        )
    }
    pub fn clamp(&self, x: f32, y: f32) -> (f32, f32) {
        (
            x.clamp(self.x_min, self.x_max),
            y.clamp(self.y_min, self.y_max),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_and_relative_are_inverse() {
        let a = Pose::new(0.1, -0.2, 0.7);
        let b = Pose::new(-0.05, 0.3, -2.5);
        let r = a.relative(&b);
        let back = a.compose(&r);
        assert!((back.x - b.x).abs() < 1e-6);
        assert!((back.y - b.y).abs() < 1e-6);
        assert!(heading_error(back.theta, b.theta, 1) < 1e-6);
    }

    #[test]
    fn compose_hand_derived() {
        // Frame at (1, 0) rotated +90°: local (1, 0) lands at (1, 1).
        let f = Pose::new(1.0, 0.0, PI / 2.0);
        let p = f.compose(&Pose::new(1.0, 0.0, 0.0));
        assert!((p.x - 1.0).abs() < 1e-6 && (p.y - 1.0).abs() < 1e-6);
        assert!((p.theta - PI / 2.0).abs() < 1e-6);
    }

    #[test]
    fn wrap_angle_range() {
        for k in -20..20 {
            let a = wrap_angle(k as f32 * 0.9);
            assert!(a > -PI - 1e-6 && a <= PI + 1e-6, "{a}");
        }
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-5);
    }

    #[test]
    fn heading_error_symmetries() {
        assert!(heading_error(0.0, PI, 2) < 1e-6);
        assert!((heading_error(0.0, PI, 1) - PI).abs() < 1e-6);
        assert!(heading_error(0.1, PI / 2.0 + 0.1, 4) < 1e-6);
        assert_eq!(heading_error(0.3, 2.0, 0), 0.0);
    }

    #[test]
    fn capsule_containment() {
        let s = Shape::Capsule {
            half_len: 0.05,
            r: 0.01,
        };
        assert!(s.contains_local(0.055, 0.0, 0.0));
        assert!(!s.contains_local(0.065, 0.0, 0.0));
        assert!(s.contains_local(0.0, 0.0099, 0.0));
        assert!(!s.contains_local(0.0, 0.02, 0.0));
        assert!(s.contains_local(0.0, 0.02, 0.011));
    }
}
