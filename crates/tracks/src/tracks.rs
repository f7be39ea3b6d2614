//! The data type every tracker produces, the tracker interface, and query grids.

use serde::{Deserialize, Serialize};

use crate::TrackError;

/// Point tracks over a video: for each frame and each query point, a pixel position and
/// whether the point is visible.
///
/// Positions are pixel coordinates with pixel centres at `+0.5`: the top-left pixel covers
/// `[0, 1) x [0, 1)` and its centre is `(0.5, 0.5)`. Arrays are stored frame-major:
/// element `frame * points + point`.
///
/// Invariants (checked by [`Tracks::new`] and when deserialising): `xy.len() ==
/// visible.len() == frames * points`, and every coordinate is finite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawTracks")]
pub struct Tracks {
    frames: usize,
    points: usize,
    xy: Vec<[f32; 2]>,
    visible: Vec<bool>,
}

#[derive(Deserialize)]
struct RawTracks {
    frames: usize,
    points: usize,
    xy: Vec<[f32; 2]>,
    visible: Vec<bool>,
}

impl TryFrom<RawTracks> for Tracks {
    type Error = TrackError;
    fn try_from(r: RawTracks) -> Result<Self, TrackError> {
        Tracks::new(r.frames, r.points, r.xy, r.visible)
    }
}

impl Tracks {
    /// Tracks from frame-major arrays (`[frames][points]`), checking sizes and finiteness.
    pub fn new(
        frames: usize,
        points: usize,
        xy: Vec<[f32; 2]>,
        visible: Vec<bool>,
    ) -> Result<Self, TrackError> {
        let n = frames.checked_mul(points).ok_or_else(|| {
            TrackError::Shape(format!("{frames} frames x {points} points overflows"))
        })?;
        if xy.len() != n {
            return Err(TrackError::Shape(format!(
                "xy has {} entries, expected frames*points = {frames}*{points} = {n}",
                xy.len()
            )));
        }
        if visible.len() != n {
            return Err(TrackError::Shape(format!(
                "visible has {} entries, expected frames*points = {frames}*{points} = {n}",
                visible.len()
            )));
        }
        if let Some(i) = xy
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(TrackError::Shape(format!(
                "position of point {} in frame {} is not finite: {:?}",
                i % points,
                i / points,
                xy[i]
            )));
        }
        Ok(Tracks {
            frames,
            points,
            xy,
            visible,
        })
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Number of tracked points.
    pub fn points(&self) -> usize {
        self.points
    }

    /// All positions, frame-major (`[frames][points]`).
    pub fn xy(&self) -> &[[f32; 2]] {
        &self.xy
    }

    /// All visibility flags, frame-major (`[frames][points]`).
    pub fn visible(&self) -> &[bool] {
        &self.visible
    }

    /// Position and visibility of `point` in `frame`. Panics when either is out of range.
    pub fn at(&self, frame: usize, point: usize) -> ([f32; 2], bool) {
        assert!(
            frame < self.frames && point < self.points,
            "Tracks::at({frame}, {point}) out of range: {} frames, {} points",
            self.frames,
            self.points
        );
        let i = frame * self.points + point;
        (self.xy[i], self.visible[i])
    }

    /// Positions of all points in `frame`.
    pub fn frame_xy(&self, frame: usize) -> &[[f32; 2]] {
        &self.xy[frame * self.points..(frame + 1) * self.points]
    }

    /// Visibility of all points in `frame`.
    pub fn frame_visible(&self, frame: usize) -> &[bool] {
        &self.visible[frame * self.points..(frame + 1) * self.points]
    }

    /// The trajectory of one point: its position in every frame.
    pub fn point_xy(&self, point: usize) -> Vec<[f32; 2]> {
        assert!(
            point < self.points,
            "point {point} out of range ({})",
            self.points
        );
        (0..self.frames)
            .map(|f| self.xy[f * self.points + point])
            .collect()
    }

    /// The visibility of one point in every frame.
    pub fn point_visible(&self, point: usize) -> Vec<bool> {
        assert!(
            point < self.points,
            "point {point} out of range ({})",
            self.points
        );
        (0..self.frames)
            .map(|f| self.visible[f * self.points + point])
            .collect()
    }

    /// Fraction of (frame, point) entries that are visible; 0 for empty tracks.
    pub fn visible_fraction(&self) -> f64 {
        if self.visible.is_empty() {
            return 0.0;
        }
        self.visible.iter().filter(|&&v| v).count() as f64 / self.visible.len() as f64
    }

    /// The frame-major arrays: `(frames, points, xy, visible)`.
    pub fn into_parts(self) -> (usize, usize, Vec<[f32; 2]>, Vec<bool>) {
        (self.frames, self.points, self.xy, self.visible)
    }
}

/// A point tracker: follows query points given in frame 0 through a video.
pub trait Tracker {
    /// Short name, e.g. `"klt"` or `"cotracker3"`.
    fn name(&self) -> &str;

    /// Tracks `queries` (pixel positions in frame 0, centres at `+0.5`) through `frames`
    /// (RGB24, `width * height * 3` bytes each, row-major). Frame 0 of the result holds the
    /// queries themselves, all visible.
    fn track(
        &mut self,
        frames: &[&[u8]],
        width: usize,
        height: usize,
        queries: &[[f32; 2]],
    ) -> Result<Tracks, TrackError>;
}

/// An `n x n` grid of query points at the centres of an `n x n` partition of the frame,
/// row-major (y outer, x inner): point `(i, j)` is at `((j + 0.5) * width / n, (i + 0.5) *
/// height / n)`. The paper tracks a 20 x 20 grid (400 points) on 224 x 224 frames.
pub fn grid_queries(width: usize, height: usize, n: usize) -> Vec<[f32; 2]> {
    let mut out = Vec::with_capacity(n * n);
    for i in 0..n {
        let y = ((i as f64 + 0.5) * height as f64 / n as f64) as f32;
        for j in 0..n {
            let x = ((j as f64 + 0.5) * width as f64 / n as f64) as f32;
            out.push([x, y]);
        }
    }
    out
}

/// Checks the common `track` arguments; `Ok` means every frame has the right size and every
/// query lies inside the frame.
pub fn check_input(
    frames: &[&[u8]],
    width: usize,
    height: usize,
    queries: &[[f32; 2]],
) -> Result<(), TrackError> {
    if width == 0 || height == 0 {
        return Err(TrackError::EmptyFrame { width, height });
    }
    if frames.is_empty() {
        return Err(TrackError::NoFrames);
    }
    let expected = width * height * 3;
    if let Some((index, f)) = frames.iter().enumerate().find(|(_, f)| f.len() != expected) {
        return Err(TrackError::FrameLength {
            index,
            actual: f.len(),
            expected,
            width,
            height,
        });
    }
    for (index, q) in queries.iter().enumerate() {
        let inside = q[0] >= 0.0 && q[0] < width as f32 && q[1] >= 0.0 && q[1] < height as f32;
        if !inside {
            return Err(TrackError::QueryOutside {
                index,
                x: q[0],
                y: q[1],
                width,
                height,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_2x2_on_4x4() {
        assert_eq!(
            grid_queries(4, 4, 2),
            vec![[1.0, 1.0], [3.0, 1.0], [1.0, 3.0], [3.0, 3.0]]
        );
    }

    #[test]
    fn grid_non_square_and_paper_size() {
        assert_eq!(
            grid_queries(6, 3, 3)[..3],
            [[1.0, 0.5], [3.0, 0.5], [5.0, 0.5]]
        );
        assert_eq!(grid_queries(6, 3, 3)[8], [5.0, 2.5]);
        let g = grid_queries(224, 224, 20);
        assert_eq!(g.len(), 400);
        assert_eq!(g[0], [5.6, 5.6]);
        assert_eq!(g[399], [218.4, 218.4]);
        assert!(grid_queries(10, 10, 0).is_empty());
    }

    #[test]
    fn tracks_accessors_and_shape_checks() {
        let xy = vec![[0.5, 0.5], [1.5, 0.5], [0.6, 0.7], [1.6, 0.9]];
        let t = Tracks::new(2, 2, xy, vec![true, true, true, false]).unwrap();
        assert_eq!(t.at(1, 1), ([1.6, 0.9], false));
        assert_eq!(t.frame_xy(1), &[[0.6, 0.7], [1.6, 0.9]]);
        assert_eq!(t.frame_visible(0), &[true, true]);
        assert_eq!(t.point_xy(0), vec![[0.5, 0.5], [0.6, 0.7]]);
        assert_eq!(t.point_visible(1), vec![true, false]);
        assert_eq!(t.visible_fraction(), 0.75);
        let e = Tracks::new(2, 2, vec![[0.0; 2]; 3], vec![true; 4]).unwrap_err();
        assert!(e.to_string().contains("xy has 3 entries, expected"), "{e}");
        let e = Tracks::new(1, 2, vec![[0.0; 2]; 2], vec![true; 1]).unwrap_err();
        assert!(e.to_string().contains("visible has 1 entries"), "{e}");
        let e = Tracks::new(1, 2, vec![[0.0, 0.0], [f32::NAN, 1.0]], vec![true; 2]).unwrap_err();
        assert!(
            e.to_string().contains("point 1 in frame 0 is not finite"),
            "{e}"
        );
    }

    #[test]
    fn tracks_json_round_trip_validates() {
        let t = Tracks::new(1, 2, vec![[1.0, 2.0], [3.0, 4.0]], vec![true, false]).unwrap();
        let s = serde_json::to_string(&t).unwrap();
        assert_eq!(serde_json::from_str::<Tracks>(&s).unwrap(), t);
        let bad = r#"{"frames":2,"points":2,"xy":[[1,2]],"visible":[true]}"#;
        let e = serde_json::from_str::<Tracks>(bad).unwrap_err();
        assert!(e.to_string().contains("xy has 1 entries"), "{e}");
    }

    #[test]
    fn input_checks() {
        let f = vec![0u8; 4 * 3 * 3];
        assert!(check_input(&[&f], 4, 3, &[[0.0, 0.0], [3.99, 2.99]]).is_ok());
        assert!(matches!(
            check_input(&[], 4, 3, &[]),
            Err(TrackError::NoFrames)
        ));
        assert!(matches!(
            check_input(&[&f], 0, 3, &[]),
            Err(TrackError::EmptyFrame { .. })
        ));
        let e = check_input(&[&f, &f[1..]], 4, 3, &[]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "frame 1 has 35 bytes, expected 36 (4x3 RGB24 = width*height*3)"
        );
        for q in [[4.0, 1.0], [-0.01, 1.0], [1.0, 3.0], [f32::NAN, 1.0]] {
            let e = check_input(&[&f], 4, 3, &[[1.0, 1.0], q]).unwrap_err();
            assert!(
                matches!(e, TrackError::QueryOutside { index: 1, .. }),
                "{q:?}: {e}"
            );
            assert!(e.to_string().contains("query 1 at"), "{e}");
        }
    }
}
