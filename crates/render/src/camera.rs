//! The camera model: an orthographic top-down view of a world rectangle onto a W×H image.
//! Pixel (u, v) has its centre at (u + 0.5, v + 0.5) in continuous pixel coordinates; v grows
//! downward while world y grows away from the robot, so the robot sits at the bottom edge.

use reset_sim::geometry::Rect;
use reset_sim::scene::TABLE;
use tiny_skia::Transform;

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
    fn pixel_size_at_224() {
        // 0.6 m across 224 px: 2.68 mm per pixel, so 2 cm is 7.47 px.
        let cam = Camera::new(224, 224);
        assert!((cam.metres_per_pixel() - 0.6 / 224.0).abs() < 1e-9);
    }
}
