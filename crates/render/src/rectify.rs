//! A real camera's frame rectified onto the simulator's view of the table: what a lab needs
//! before its frames reach policies trained on [`crate::Camera`]'s top-down images.
//!
//! Any camera that sees the table plane sees it through a plane-to-plane projective map (a
//! homography), so four pixels — where the table's four corners appear — fix the map from the
//! camera's image to the simulator's, up to what stands above the plane (an object's top is
//! drawn a little off, as the simulator's own pinhole draws a lifted one). [`Homography`]
//! solves for it from four correspondences (the direct linear transform with h₃₃ = 1, an 8×8
//! system), and [`rectify`] resamples the frame bilinearly into the simulator's W×H view.

use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum RectifyError {
    #[error("the four corners are degenerate (three on one line, or two the same): {0}")]
    Degenerate(String),
    #[error("the frame holds {got} bytes; {width}×{height} RGB is {want}")]
    FrameSize {
        got: usize,
        width: u32,
        height: u32,
        want: usize,
    },
    #[error("a corner is not a finite pixel: {0:?}")]
    NotFinite([f64; 2]),
}

/// A projective map of the plane, `p' ~ H·(x, y, 1)`, row-major with `h[8]` = 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    pub h: [f64; 9],
}

impl Homography {
    /// The map carrying each of `from` to the same-index point of `to`.
    pub fn from_points(from: [[f64; 2]; 4], to: [[f64; 2]; 4]) -> Result<Self, RectifyError> {
        for p in from.iter().chain(&to) {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(RectifyError::NotFinite(*p));
            }
        }
        for (name, pts) in [("from", &from), ("to", &to)] {
            if let Some(why) = degenerate(pts) {
                return Err(RectifyError::Degenerate(format!("{name} {pts:?}: {why}")));
            }
        }
        // Each pair gives two rows of A·h = b over h = (h0 … h7), h8 = 1:
        //   x' = (h0 x + h1 y + h2) / (h6 x + h7 y + 1), likewise y' with h3 h4 h5.
        let mut a = [[0f64; 9]; 8];
        for (k, (p, q)) in from.iter().zip(&to).enumerate() {
            let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
            a[2 * k] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, u];
            a[2 * k + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, v];
        }
        let h = solve8(a).ok_or_else(|| {
            RectifyError::Degenerate(format!("no projective map takes {from:?} to {to:?}"))
        })?;
        Ok(Self {
            h: [h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0],
        })
    }

    /// The image of `p`; `None` on the line the map sends to infinity.
    pub fn apply(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let h = &self.h;
        let w = h[6] * p[0] + h[7] * p[1] + h[8];
        (w.abs() > 1e-12).then(|| {
            [
                (h[0] * p[0] + h[1] * p[1] + h[2]) / w,
                (h[3] * p[0] + h[4] * p[1] + h[5]) / w,
            ]
        })
    }
}

/// Why four points cannot fix a homography, if they cannot: two coincide or three are
/// collinear (within a thousandth of a pixel²).
fn degenerate(p: &[[f64; 2]; 4]) -> Option<String> {
    let area2 = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])).abs()
    };
    for (i, j, k) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
        if area2(p[i], p[j], p[k]) < 1e-3 {
            return Some(format!("points {i}, {j}, {k} lie on one line"));
        }
    }
    None
}

/// Solve the 8×8 system whose augmented rows are `a` (Gaussian elimination, partial
/// pivoting); `None` if it is singular.
fn solve8(mut a: [[f64; 9]; 8]) -> Option<[f64; 8]> {
    for col in 0..8 {
        let pivot = (col..8).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        let pivot_row = a[col];
        for (row, r) in a.iter_mut().enumerate() {
            if row != col {
                let f = r[col] / pivot_row[col];
                if f != 0.0 {
                    for (x, p) in r[col..].iter_mut().zip(&pivot_row[col..]) {
                        *x -= f * p;
                    }
                }
            }
        }
    }
    let mut x = [0f64; 8];
    for (i, xi) in x.iter_mut().enumerate() {
        *xi = a[i][8] / a[i][i];
    }
    Some(x)
}

/// Where the table's corners appear in a camera's frame (pixels, continuous coordinates: a
/// pixel's centre at +0.5), in the order of the simulator's image: the far-left corner (its
/// top-left), far-right, near-right, near-left. "Far" is away from the robot, which the
/// simulator's view has at its bottom edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableCorners(pub [[f64; 2]; 4]);

impl TableCorners {
    /// The map from the simulator's `side`×`side` view of the table to the camera's frame
    /// (an error if the corners cannot fix one).
    pub fn view_to_camera(&self, side: u32) -> Result<Homography, RectifyError> {
        Homography::from_points(view_square(side), self.0)
    }

    /// The map from the camera's frame to the simulator's `side`×`side` view.
    pub fn camera_to_view(&self, side: u32) -> Result<Homography, RectifyError> {
        Homography::from_points(self.0, view_square(side))
    }
}

/// The corners of the simulator's `side`×`side` view, in [`TableCorners`]' order.
fn view_square(side: u32) -> [[f64; 2]; 4] {
    let s = side as f64;
    [[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]]
}

/// Resample a camera's RGB frame (`width`×`height`) into the simulator's `out`×`out` view of
/// the table whose corners appear at `corners`. Output pixels whose source lies outside the
/// frame take the nearest edge pixel, so that the table colour stays the frame's majority.
pub fn rectify(
    rgb: &[u8],
    width: u32,
    height: u32,
    corners: &TableCorners,
    out: u32,
) -> Result<Vec<u8>, RectifyError> {
    let want = width as usize * height as usize * 3;
    if rgb.len() != want || width == 0 || height == 0 {
        return Err(RectifyError::FrameSize {
            got: rgb.len(),
            width,
            height,
            want,
        });
    }
    // From the simulator's view to the camera's: each output pixel looks up its source.
    let to_camera = corners.view_to_camera(out)?;
    let mut dst = Vec::with_capacity(out as usize * out as usize * 3);
    for row in 0..out {
        for col in 0..out {
            let centre = [col as f64 + 0.5, row as f64 + 0.5];
            let at = to_camera.apply(centre).unwrap_or([-1.0, -1.0]);
            dst.extend(bilinear(rgb, width as usize, height as usize, at));
        }
    }
    Ok(dst)
}

/// The colour of an RGB image (`w`×`h`) at continuous pixel coordinates `at`: bilinear over
/// the four pixel centres around it, clamped to the image.
fn bilinear(rgb: &[u8], w: usize, h: usize, at: [f64; 2]) -> [u8; 3] {
    let value = |x: usize, y: usize, c: usize| rgb[(y * w + x) * 3 + c] as f64;
    let (fx, fy) = (
        (at[0] - 0.5).clamp(0.0, (w - 1) as f64),
        (at[1] - 0.5).clamp(0.0, (h - 1) as f64),
    );
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
    [0, 1, 2].map(|c| {
        let top = value(x0, y0, c) * (1.0 - tx) + value(x1, y0, c) * tx;
        let bottom = value(x0, y1, c) * (1.0 - tx) + value(x1, y1, c) * tx;
        (top * (1.0 - ty) + bottom * ty).round().clamp(0.0, 255.0) as u8
    })
}

/// The reverse of [`rectify`]: the simulator's `side`×`side` view of the table as a camera
/// whose `width`×`height` frame shows the table's corners at `corners` would see it
/// (bilinear), `background` where the camera sees beyond the table. For trying a lab's
/// calibration on simulated scenes (`reset-il sim render --camera`) before a robot is there.
pub fn project_view(
    view: &[u8],
    side: u32,
    corners: &TableCorners,
    width: u32,
    height: u32,
    background: [u8; 3],
) -> Result<Vec<u8>, RectifyError> {
    let want = side as usize * side as usize * 3;
    if view.len() != want || side == 0 {
        return Err(RectifyError::FrameSize {
            got: view.len(),
            width: side,
            height: side,
            want,
        });
    }
    let s = side as f64;
    let to_view = corners.camera_to_view(side)?;
    let n = side as usize;
    let mut out = Vec::with_capacity(width as usize * height as usize * 3);
    for v in 0..height {
        for u in 0..width {
            let p = to_view.apply([u as f64 + 0.5, v as f64 + 0.5]);
            match p.filter(|p| (0.0..=s).contains(&p[0]) && (0.0..=s).contains(&p[1])) {
                None => out.extend_from_slice(&background),
                Some(at) => out.extend(bilinear(view, n, n, at)),
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    #[test]
    fn a_square_scaled_and_shifted_gives_the_affine_map() {
        // Unit square → [10, 12] × [5, 8]: x' = 2x + 10, y' = 3y + 5 (worked by hand).
        let unit = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let moved = [[10.0, 5.0], [12.0, 5.0], [12.0, 8.0], [10.0, 8.0]];
        let h = Homography::from_points(unit, moved).unwrap();
        let want = [2.0, 0.0, 10.0, 0.0, 3.0, 5.0, 0.0, 0.0, 1.0];
        for (a, b) in h.h.iter().zip(want) {
            assert!((a - b).abs() < 1e-9, "{:?}", h.h);
        }
        assert!(close(h.apply([0.25, 0.5]).unwrap(), [10.5, 6.5], 1e-9));
    }

    #[test]
    fn a_perspective_map_is_recovered_from_four_of_its_points() {
        // H = [[1, 0.2, 3], [0.1, 1.5, -2], [0.001, 0.002, 1]] by its formula; the fit from
        // four corners must agree at other points.
        let truth = Homography {
            h: [1.0, 0.2, 3.0, 0.1, 1.5, -2.0, 0.001, 0.002, 1.0],
        };
        let from = [[0.0, 0.0], [200.0, 0.0], [200.0, 150.0], [0.0, 150.0]];
        let to = from.map(|p| truth.apply(p).unwrap());
        let fit = Homography::from_points(from, to).unwrap();
        for p in [[50.0, 70.0], [199.0, 1.0], [123.4, 99.9]] {
            let (a, b) = (fit.apply(p).unwrap(), truth.apply(p).unwrap());
            assert!(close(a, b, 1e-6), "{p:?}: {a:?} vs {b:?}");
        }
        // By hand at the origin: (h2, h5) / h8 = (3, −2).
        assert!(close(fit.apply([0.0, 0.0]).unwrap(), [3.0, -2.0], 1e-9));
    }

    #[test]
    fn collinear_or_repeated_corners_are_refused_by_name() {
        let line = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 5.0]];
        let square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let err = Homography::from_points(square, line).unwrap_err();
        assert!(
            err.to_string().contains("points 0, 1, 2 lie on one line"),
            "{err}"
        );
        let twice = [[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        assert!(matches!(
            Homography::from_points(twice, square),
            Err(RectifyError::Degenerate(_))
        ));
        let nan = [[f64::NAN, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        assert!(matches!(
            Homography::from_points(nan, square),
            Err(RectifyError::NotFinite(_))
        ));
    }

    /// A frame whose colour encodes where it is: red = column, green = row, blue = 7.
    fn gradient(w: u32, h: u32) -> Vec<u8> {
        (0..h)
            .flat_map(|y| (0..w).flat_map(move |x| [x as u8, y as u8, 7]))
            .collect()
    }

    #[test]
    fn a_frame_of_the_view_itself_comes_back_unchanged() {
        let side = 32u32;
        let frame = gradient(side, side);
        let s = side as f64;
        let corners = TableCorners([[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]]);
        assert_eq!(rectify(&frame, side, side, &corners, side).unwrap(), frame);
    }

    #[test]
    fn a_camera_seeing_the_table_smaller_and_offset_is_undone() {
        // The camera's 100×80 frame shows the 40×40 view at half scale from (20, 10): camera
        // pixel (u, v) ↔ view (2(u − 20), 2(v − 10)). Each view pixel's centre (c + 0.5)
        // falls at camera 20 + (c + 0.5)/2, whose bilinear red is that position − 0.5.
        let (w, h) = (100u32, 80u32);
        let frame = gradient(w, h);
        let corners = TableCorners([[20.0, 10.0], [40.0, 10.0], [40.0, 30.0], [20.0, 30.0]]);
        let view = rectify(&frame, w, h, &corners, 40).unwrap();
        for (c, r) in [(0usize, 0usize), (13, 7), (39, 39)] {
            let px = &view[(r * 40 + c) * 3..(r * 40 + c) * 3 + 3];
            let red = 20.0 + (c as f64 + 0.5) / 2.0 - 0.5;
            let green = 10.0 + (r as f64 + 0.5) / 2.0 - 0.5;
            assert_eq!(px[0], red.round() as u8, "({c}, {r}) {px:?}");
            assert_eq!(px[1], green.round() as u8, "({c}, {r}) {px:?}");
            assert_eq!(px[2], 7);
        }
    }

    #[test]
    fn a_perspective_camera_frame_is_rectified_to_the_view_it_saw() {
        // A smooth pattern over the 64×64 view, and a 160×120 camera that sees the view's
        // corners at a skewed quadrilateral: each camera pixel shows the pattern where the
        // camera → view map sends its centre. Rectified, each view pixel must show the
        // pattern at its own centre, up to bilinear interpolation.
        let pattern = |x: f64, y: f64| {
            [
                128.0 + 100.0 * (x / 7.0).sin() * (y / 9.0).cos(),
                128.0 + 90.0 * ((x + y) / 11.0).cos(),
                60.0 + 0.5 * x,
            ]
        };
        let side = 64u32;
        let s = side as f64;
        let seen = [[30.0, 20.0], [130.0, 25.0], [140.0, 110.0], [20.0, 100.0]];
        let view = [[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]];
        let camera_to_view = Homography::from_points(seen, view).unwrap();
        let (w, h) = (160u32, 120u32);
        let mut frame = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let p = camera_to_view
                    .apply([u as f64 + 0.5, v as f64 + 0.5])
                    .unwrap();
                frame.extend(pattern(p[0], p[1]).map(|c| c.round().clamp(0.0, 255.0) as u8));
            }
        }
        let out = rectify(&frame, w, h, &TableCorners(seen), side).unwrap();
        let (mut sum, mut worst) = (0.0f64, 0.0f64);
        for r in 0..side as usize {
            for c in 0..side as usize {
                let want = pattern(c as f64 + 0.5, r as f64 + 0.5);
                for k in 0..3 {
                    let e = (out[(r * side as usize + c) * 3 + k] as f64 - want[k]).abs();
                    sum += e;
                    worst = worst.max(e);
                }
            }
        }
        let mean = sum / (side * side * 3) as f64;
        assert!(mean < 2.0 && worst < 12.0, "mean {mean}, worst {worst}");
    }

    #[test]
    fn a_view_projected_into_a_camera_and_rectified_back_is_nearly_itself() {
        let side = 48u32;
        let view: Vec<u8> = (0..side)
            .flat_map(|y| {
                (0..side).flat_map(move |x| {
                    let v = 128.0 + 90.0 * (x as f64 / 6.0).sin() * (y as f64 / 8.0).cos();
                    [v as u8, (2 * x) as u8, (3 * y) as u8]
                })
            })
            .collect();
        let corners = TableCorners([[30.0, 12.0], [120.0, 20.0], [130.0, 100.0], [18.0, 90.0]]);
        let camera = project_view(&view, side, &corners, 150, 110, [0, 0, 0]).unwrap();
        // Beyond the table: the background.
        assert_eq!(&camera[..3], &[0, 0, 0]);
        let back = rectify(&camera, 150, 110, &corners, side).unwrap();
        let mean = back
            .iter()
            .zip(&view)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / view.len() as f64;
        assert!(mean < 3.0, "mean {mean}");
    }

    #[test]
    fn a_frame_of_the_wrong_size_is_refused() {
        let corners = TableCorners([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]);
        let err = rectify(&[0; 10], 4, 4, &corners, 4).unwrap_err();
        assert_eq!(err.to_string(), "the frame holds 10 bytes; 4×4 RGB is 48");
    }
}
