//! The camera model: a top-down pinhole camera [`CAMERA_HEIGHT`] above the centre of a world
//! rectangle, imaging the table plane onto a W×H image. Pixel (u, v) has its centre at
//! (u + 0.5, v + 0.5) in continuous pixel coordinates; v grows downward while world y grows
//! away from the robot, so the robot sits at the bottom edge.
//!
//! On the table plane (height 0) the map is affine and exact both ways
//! ([`Camera::world_to_pixel`], [`Camera::pixel_to_world`]). A point at height z is nearer the
//! lens and projects further from the image's centre, by `H / (H − z)`
//! ([`Camera::world_to_pixel_at`]). The simulator's heights are logical except one: a held
//! object is carried at `reset_sim::scene::LIFT_HEIGHT`, and drawing it there is what makes a
//! lift visible from above (its points move outward when it is picked up and back when it is
//! set down), where an orthographic view showed a lift and a slide alike; the hand carrying
//! it is drawn up there with it. Everything else — objects at rest, the arm's links, a hand
//! that holds nothing up — is drawn at the table plane.

use reset_sim::geometry::Rect;
use reset_sim::scene::TABLE;
use tiny_skia::Transform;

/// Height of the lens above the table (metres): with the 0.6 m table filling the image, a
/// 33° field of view.
pub const CAMERA_HEIGHT: f32 = 1.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// World rectangle seen by the image (metres).
    pub view: Rect,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A camera that sees the whole table at `width`×`height` pixels.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            view: TABLE,
            width,
            height,
        }
    }

    /// Pixels per metre along x and y.
    pub fn scale(&self) -> (f32, f32) {
        (
            self.width as f32 / self.view.width(),
            self.height as f32 / self.view.height(),
        )
    }

    /// World point → continuous pixel coordinates (exact inverse of [`Camera::pixel_to_world`]).
    pub fn world_to_pixel(&self, x: f32, y: f32) -> (f32, f32) {
        let (sx, sy) = self.scale();
        ((x - self.view.x_min) * sx, (self.view.y_max - y) * sy)
    }

    /// Continuous pixel coordinates → world point on the table plane.
    pub fn pixel_to_world(&self, u: f32, v: f32) -> (f32, f32) {
        let (sx, sy) = self.scale();
        (self.view.x_min + u / sx, self.view.y_max - v / sy)
    }

    /// World position of the centre of pixel (col, row).
    pub fn pixel_center(&self, col: u32, row: u32) -> (f32, f32) {
        self.pixel_to_world(col as f32 + 0.5, row as f32 + 0.5)
    }

    /// How much larger a point at height `z` projects than one on the table below it, measured
    /// from the image's centre: `H / (H − z)`. `z` must be below the lens.
    pub fn magnification(z: f32) -> f32 {
        CAMERA_HEIGHT / (CAMERA_HEIGHT - z)
    }

    /// The table point that projects where world point `(x, y)` at height `z` does.
    pub fn seen_on_table(&self, x: f32, y: f32, z: f32) -> (f32, f32) {
        let k = Self::magnification(z);
        let (cx, cy) = self.view.center();
        (cx + (x - cx) * k, cy + (y - cy) * k)
    }

    /// World point `(x, y)` at height `z` above the table → continuous pixel coordinates.
    /// At `z = 0` this is [`Camera::world_to_pixel`].
    pub fn world_to_pixel_at(&self, x: f32, y: f32, z: f32) -> (f32, f32) {
        let (tx, ty) = self.seen_on_table(x, y, z);
        self.world_to_pixel(tx, ty)
    }

    /// Continuous pixel coordinates → the world point at height `z` seen there (the exact
    /// inverse of [`Camera::world_to_pixel_at`]).
    pub fn pixel_to_world_at(&self, u: f32, v: f32, z: f32) -> (f32, f32) {
        let (tx, ty) = self.pixel_to_world(u, v);
        let k = Self::magnification(z);
        let (cx, cy) = self.view.center();
        (cx + (tx - cx) / k, cy + (ty - cy) / k)
    }

    /// Metres per pixel along x.
    pub fn metres_per_pixel(&self) -> f32 {
        self.view.width() / self.width as f32
    }

    /// The world → pixel affine map for tiny-skia.
    pub fn transform(&self) -> Transform {
        let (sx, sy) = self.scale();
        Transform::from_row(
            sx,
            0.0,
            0.0,
            -sy,
            -self.view.x_min * sx,
            self.view.y_max * sy,
        )
    }

    /// The world → pixel map for tiny-skia of what lies at height `z` (see the module's doc).
    pub fn transform_at(&self, z: f32) -> Transform {
        let k = Self::magnification(z);
        let (cx, cy) = self.view.center();
        self.transform()
            .pre_translate(cx, cy)
            .pre_scale(k, k)
            .pre_translate(-cx, -cy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_and_round_trip() {
        let cam = Camera::new(224, 224);
        assert_eq!(cam.world_to_pixel(-0.3, 0.3), (0.0, 0.0));
        let (u, v) = cam.world_to_pixel(0.3, -0.3);
        assert!((u - 224.0).abs() < 1e-4 && (v - 224.0).abs() < 1e-4);
        let (u, v) = cam.world_to_pixel(0.0, 0.0);
        assert!((u - 112.0).abs() < 1e-4 && (v - 112.0).abs() < 1e-4);
        for &(x, y) in &[(0.1f32, -0.2f32), (-0.27, 0.05), (0.0, 0.29)] {
            let (u, v) = cam.world_to_pixel(x, y);
            let (x2, y2) = cam.pixel_to_world(u, v);
            assert!((x - x2).abs() < 1e-6 && (y - y2).abs() < 1e-6);
        }
    }

    #[test]
    fn transform_matches_world_to_pixel() {
        let cam = Camera::new(96, 96);
        let t = cam.transform();
        let mut p = [tiny_skia::Point::from_xy(0.12, -0.07)];
        t.map_points(&mut p);
        let (u, v) = cam.world_to_pixel(0.12, -0.07);
        assert!((p[0].x - u).abs() < 1e-4 && (p[0].y - v).abs() < 1e-4);
    }

    #[test]
    fn a_lifted_point_projects_away_from_the_centre_by_the_pinhole_ratio() {
        // Lens 1 m above the table's centre, point 0.1 m up and 0.2 m right: the ray from the
        // lens through it meets the table at 0.2 · 1 / 0.9 = 0.2222 m, which is 0.3 + 0.2222
        // = 0.5222 m from the left edge, 0.5222 / 0.6 · 224 = 194.96 px.
        let cam = Camera::new(224, 224);
        let (u, v) = cam.world_to_pixel_at(0.2, 0.0, 0.1);
        assert!((u - 194.963).abs() < 1e-2, "{u}");
        assert!((v - 112.0).abs() < 1e-4);
        // The centre stays; the table plane is the affine map; the inverse is exact.
        assert_eq!(cam.world_to_pixel_at(0.0, 0.0, 0.1), (112.0, 112.0));
        assert_eq!(
            cam.world_to_pixel_at(0.1, -0.2, 0.0),
            cam.world_to_pixel(0.1, -0.2)
        );
        let (x, y) = cam.pixel_to_world_at(u, v, 0.1);
        assert!((x - 0.2).abs() < 1e-5 && y.abs() < 1e-5);
        // tiny-skia's map agrees.
        let mut p = [tiny_skia::Point::from_xy(0.2, 0.0)];
        cam.transform_at(0.1).map_points(&mut p);
        assert!((p[0].x - u).abs() < 1e-3 && (p[0].y - v).abs() < 1e-3);
    }

    #[test]
    fn pixel_size_at_224() {
        // 0.6 m across 224 px: 2.68 mm per pixel, so 2 cm is 7.47 px.
        let cam = Camera::new(224, 224);
        assert!((cam.metres_per_pixel() - 0.6 / 224.0).abs() < 1e-9);
    }
}
