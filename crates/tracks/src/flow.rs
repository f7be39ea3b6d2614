//! From tracks to the flow the ReSET networks learn (paper §4.2): resample a clip to a fixed
//! number of frames (the first, the last and the rest sorted in between: seeded random for
//! training, evenly spaced for evaluation; linear interpolation where the clip is shorter than
//! that) and convert positions to frame-to-frame deltas, zeroing the ones below a pixel, which
//! are tracker jitter rather than motion.

use serde::{Deserialize, Serialize};

use crate::{TrackError, Tracks};

/// Frames per flow sample (the authors' 18: first, last, 16 in between → 17 deltas).
pub const FLOW_FRAMES: usize = 18;
/// Deltas shorter than this (pixels) are set to zero.
pub const ZERO_BELOW_PX: f32 = 1.0;

/// How the in-between frames are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sampling {
    /// Evenly spaced (evaluation).
    Even,
    /// Distinct random frames, sorted (training augmentation); the same seed picks the same.
    Random {
        /// Seed of the draw.
        seed: u64,
    },
}

/// Frame times (possibly fractional) at which to sample a clip of `n_frames` frames so that
/// `k` samples result: always `0` first and `n_frames − 1` last, increasing.
///
/// With at least `k` frames the times are whole frames; with fewer, evenly spaced fractional
/// times (the tracks are then interpolated linearly, see [`resample`]).
pub fn sample_times(n_frames: usize, k: usize, sampling: Sampling) -> Result<Vec<f32>, TrackError> {
    if k < 2 {
        return Err(TrackError::Shape(format!(
            "cannot sample {k} frames: a flow needs at least 2 (first and last)"
        )));
    }
    if n_frames < 2 {
        return Err(TrackError::Shape(format!(
            "a clip of {n_frames} frame(s) has no motion to sample: at least 2 are needed"
        )));
    }
    let last = (n_frames - 1) as f32;
    let even = |k: usize| -> Vec<f32> {
        (0..k)
            .map(|i| {
                if i + 1 == k {
                    last
                } else {
                    last * i as f32 / (k - 1) as f32
                }
            })
            .collect()
    };
    if n_frames < k {
        return Ok(even(k));
    }
    Ok(match sampling {
        Sampling::Even => even(k).into_iter().map(|t| t.round()).collect(),
        Sampling::Random { seed } => {
            // Partial Fisher–Yates over the interior frames 1..n-1.
            let mut interior: Vec<usize> = (1..n_frames - 1).collect();
            let mut rng = SplitMix64(seed);
            for i in 0..k - 2 {
                let j = i + (rng.next() % (interior.len() - i) as u64) as usize;
                interior.swap(i, j);
            }
            let mut picked: Vec<usize> = interior[..k - 2].to_vec();
            picked.sort_unstable();
            std::iter::once(0.0)
                .chain(picked.into_iter().map(|f| f as f32))
                .chain(std::iter::once(last))
                .collect()
        }
    })
}

/// Tracks at the given frame `times` (from [`sample_times`]), interpolating linearly between
/// the two neighbouring frames for fractional times; a point is visible at a fractional time
/// when it is visible in both neighbours.
pub fn resample(tracks: &Tracks, times: &[f32]) -> Result<Tracks, TrackError> {
    let (t, n) = (tracks.frames(), tracks.points());
    let mut xy = Vec::with_capacity(times.len() * n);
    let mut vis = Vec::with_capacity(times.len() * n);
    for &time in times {
        if !(time.is_finite() && time >= 0.0 && time <= (t - 1) as f32) {
            return Err(TrackError::Shape(format!(
                "sample time {time} is outside the clip's frames 0..={}",
                t.saturating_sub(1)
            )));
        }
        let f0 = time.floor() as usize;
        let f1 = (f0 + 1).min(t - 1);
        let w = time - f0 as f32;
        let (a, b) = (tracks.frame_xy(f0), tracks.frame_xy(f1));
        let (va, vb) = (tracks.frame_visible(f0), tracks.frame_visible(f1));
        for p in 0..n {
            xy.push([
                a[p][0] + w * (b[p][0] - a[p][0]),
                a[p][1] + w * (b[p][1] - a[p][1]),
            ]);
            vis.push(if w == 0.0 { va[p] } else { va[p] && vb[p] });
        }
    }
    Tracks::new(times.len(), n, xy, vis)
}

/// Frame-to-frame point motion: `steps` deltas for each of `points` query points, pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Flow {
    /// Number of deltas (frames − 1).
    pub steps: usize,
    /// Number of query points.
    pub points: usize,
    /// Step-major deltas: element `step * points + point`.
    pub dxy: Vec<[f32; 2]>,
    /// Step-major: is the point tracked at both ends of the step? A tracker's positions for a
    /// lost point are guesses, so losses should not count them. Empty means all visible
    /// (flows written before this field existed, or made by hand).
    #[serde(default)]
    pub visible: Vec<bool>,
}

impl Flow {
    /// Deltas of `tracks` between consecutive frames; deltas shorter than `zero_below` pixels
    /// are set to zero.
    pub fn from_tracks(tracks: &Tracks, zero_below: f32) -> Result<Flow, TrackError> {
        if tracks.frames() < 2 {
            return Err(TrackError::Shape(format!(
                "flow needs at least 2 frames, the tracks have {}",
                tracks.frames()
            )));
        }
        let n = tracks.points();
        let mut dxy = Vec::with_capacity((tracks.frames() - 1) * n);
        let mut visible = Vec::with_capacity((tracks.frames() - 1) * n);
        for f in 1..tracks.frames() {
            let (a, b) = (tracks.frame_xy(f - 1), tracks.frame_xy(f));
            let (va, vb) = (tracks.frame_visible(f - 1), tracks.frame_visible(f));
            for p in 0..n {
                visible.push(va[p] && vb[p]);
                let d = [b[p][0] - a[p][0], b[p][1] - a[p][1]];
                dxy.push(if d[0].hypot(d[1]) < zero_below {
                    [0.0, 0.0]
                } else {
                    d
                });
            }
        }
        Ok(Flow {
            steps: tracks.frames() - 1,
            points: n,
            dxy,
            visible,
        })
    }

    /// Is `point` tracked at both ends of `step`? (Always, when the flow has no visibility.)
    pub fn step_visible(&self, step: usize, point: usize) -> bool {
        self.visible
            .get(step * self.points + point)
            .copied()
            .unwrap_or(true)
    }

    /// Is `point` tracked through every step (its total displacement is then trustworthy)?
    pub fn always_visible(&self, point: usize) -> bool {
        (0..self.steps).all(|s| self.step_visible(s, point))
    }

    /// Per step and point (step-major), 1 where the point has been tracked through every
    /// step up to and including this one, else 0: where its position relative to the start
    /// is known. Once a tracker loses a point, what follows is not its motion.
    pub fn tracked_prefix(&self) -> Vec<f32> {
        let n = self.points;
        let mut out = vec![0.0f32; self.steps * n];
        for p in 0..n {
            for s in 0..self.steps {
                if !self.step_visible(s, p) {
                    break;
                }
                out[s * n + p] = 1.0;
            }
        }
        out
    }

    /// The same flow with the points in `still` (e.g. the hand's) made motionless and
    /// visible: a rearrangement is what the objects do, not the manipulator.
    pub fn with_still(mut self, still: &[bool]) -> Flow {
        let n = self.points;
        if self.visible.is_empty() {
            self.visible = vec![true; self.dxy.len()];
        }
        for (p, _) in still.iter().take(n).enumerate().filter(|(_, &s)| s) {
            for s in 0..self.steps {
                self.dxy[s * n + p] = [0.0, 0.0];
                self.visible[s * n + p] = true;
            }
        }
        self
    }

    /// The flow of a clip as the networks see it: [`FLOW_FRAMES`] frames sampled with
    /// `sampling`, deltas below [`ZERO_BELOW_PX`] zeroed.
    pub fn of_clip(tracks: &Tracks, sampling: Sampling) -> Result<Flow, TrackError> {
        let times = sample_times(tracks.frames(), FLOW_FRAMES, sampling)?;
        Flow::from_tracks(&resample(tracks, &times)?, ZERO_BELOW_PX)
    }

    /// Total displacement of `point` over the flow (sum of its deltas).
    pub fn total(&self, point: usize) -> [f32; 2] {
        (0..self.steps).fold([0.0, 0.0], |acc, s| {
            let d = self.dxy[s * self.points + point];
            [acc[0] + d[0], acc[1] + d[1]]
        })
    }

    /// Squared L2 distance to another flow of the same shape (`None` if shapes differ).
    pub fn distance_sq(&self, other: &Flow) -> Option<f64> {
        if (self.steps, self.points) != (other.steps, other.points) {
            return None;
        }
        Some(
            self.dxy
                .iter()
                .zip(&other.dxy)
                .map(|(a, b)| {
                    let (dx, dy) = ((a[0] - b[0]) as f64, (a[1] - b[1]) as f64);
                    dx * dx + dy * dy
                })
                .sum(),
        )
    }
}

/// SplitMix64 (Steele, Lea & Flood 2014): a tiny seeded generator, enough for frame picks.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(frames: usize, v: [f32; 2]) -> Tracks {
        // Two points: one moving at constant velocity `v`, one still.
        let xy = (0..frames)
            .flat_map(|f| [[10.0 + v[0] * f as f32, 20.0 + v[1] * f as f32], [5.0, 5.0]])
            .collect();
        Tracks::new(frames, 2, xy, vec![true; frames * 2]).unwrap()
    }

    #[test]
    fn even_times_include_both_ends_and_are_whole_frames() {
        let t = sample_times(35, 18, Sampling::Even).unwrap();
        assert_eq!(t.len(), 18);
        assert_eq!((t[0], t[17]), (0.0, 34.0));
        assert!(t.windows(2).all(|w| w[1] > w[0]));
        assert!(t.iter().all(|x| x.fract() == 0.0));
        // 34 / 17 = 2 exactly: every other frame.
        assert_eq!(t[5], 10.0);
    }

    #[test]
    fn random_times_are_distinct_sorted_seeded() {
        let a = sample_times(60, 18, Sampling::Random { seed: 3 }).unwrap();
        let b = sample_times(60, 18, Sampling::Random { seed: 3 }).unwrap();
        let c = sample_times(60, 18, Sampling::Random { seed: 4 }).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!((a[0], a[17]), (0.0, 59.0));
        assert!(a.windows(2).all(|w| w[1] > w[0]), "{a:?}");
        // Exactly 18 frames: nothing to choose.
        let all = sample_times(18, 18, Sampling::Random { seed: 9 }).unwrap();
        assert_eq!(all, (0..18).map(|f| f as f32).collect::<Vec<_>>());
    }

    #[test]
    fn short_clips_are_interpolated_linearly() {
        // 4 frames, constant velocity: resampled to 18, each delta is 3/17 of a frame's motion.
        let tr = line(4, [17.0, 0.0]);
        let times = sample_times(4, 18, Sampling::Random { seed: 1 }).unwrap();
        let r = resample(&tr, &times).unwrap();
        assert_eq!(r.frames(), 18);
        for f in 0..18 {
            let x = r.at(f, 0).0[0];
            assert!((x - (10.0 + 3.0 * f as f32)).abs() < 1e-4, "frame {f}: {x}");
        }
        let flow = Flow::from_tracks(&r, ZERO_BELOW_PX).unwrap();
        assert_eq!((flow.steps, flow.points), (17, 2));
        assert!((flow.total(0)[0] - 51.0).abs() < 1e-3);
        assert_eq!(flow.total(1), [0.0, 0.0]);
    }

    #[test]
    fn sub_pixel_deltas_are_zeroed_by_length() {
        // (0.8, 0.5) has length 0.94 < 1: zeroed; (0.8, 0.7) has 1.06: kept.
        let f = Flow::from_tracks(&line(3, [0.8, 0.5]), 1.0).unwrap();
        assert_eq!(f.total(0), [0.0, 0.0]);
        let f = Flow::from_tracks(&line(3, [0.8, 0.7]), 1.0).unwrap();
        assert!((f.total(0)[0] - 1.6).abs() < 1e-5);
    }

    #[test]
    fn distance_is_squared_l2_and_checks_shapes() {
        let a = Flow::from_tracks(&line(3, [2.0, 0.0]), 1.0).unwrap();
        let b = Flow::from_tracks(&line(3, [0.0, 0.0]), 1.0).unwrap();
        assert_eq!(a.distance_sq(&b), Some(8.0));
        let c = Flow::from_tracks(&line(4, [0.0, 0.0]), 1.0).unwrap();
        assert_eq!(a.distance_sq(&c), None);
    }

    #[test]
    fn bad_requests_are_rejected() {
        assert!(sample_times(1, 18, Sampling::Even).is_err());
        assert!(sample_times(10, 1, Sampling::Even).is_err());
        let tr = line(3, [1.0, 1.0]);
        assert!(resample(&tr, &[0.0, 2.5]).is_err());
        assert!(resample(&tr, &[f32::NAN]).is_err());
    }

    #[test]
    fn visibility_prefix_and_still_points() {
        // Point 0 moves and is lost at frame 2 of 4; point 1 is still and always seen.
        let xy = (0..4)
            .flat_map(|f| [[10.0 + 2.0 * f as f32, 0.0], [5.0, 5.0]])
            .collect();
        let vis = vec![true, true, true, true, false, true, false, true];
        let flow = Flow::from_tracks(&Tracks::new(4, 2, xy, vis).unwrap(), 1.0).unwrap();
        // Step 1 ends on frame 2, where point 0 is lost.
        assert_eq!(flow.visible, vec![true, true, false, true, false, true]);
        assert!(!flow.always_visible(0) && flow.always_visible(1));
        assert_eq!(flow.tracked_prefix(), vec![1.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        // Making point 0 still zeroes its motion and trusts it again.
        let still = flow.with_still(&[true, false]);
        assert_eq!(still.total(0), [0.0, 0.0]);
        assert!(still.always_visible(0));
        // A flow without visibility counts every point as seen.
        let bare = Flow {
            steps: 1,
            points: 1,
            dxy: vec![[1.0, 0.0]],
            visible: Vec::new(),
        };
        assert!(bare.step_visible(0, 0));
        assert_eq!(bare.tracked_prefix(), vec![1.0]);
    }
}
