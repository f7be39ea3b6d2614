//! Fixed-length training windows over episodes, and min-max normalisation, for imitation
//! learning on any LeRobot dataset (Chi et al. 2023, Diffusion Policy's sequence sampling).
//!
//! A window is `horizon` consecutive steps of one episode. So that the first steps of an
//! episode can be predicted from a full observation history and the last actions can be
//! learned, windows may start up to `pad_before` steps before the episode and end up to
//! `pad_after` steps after it; positions outside the episode repeat its first or last step.
//! With observation horizon `To` and action horizon `Ta`, Diffusion Policy uses
//! `pad_before = To − 1` and `pad_after = Ta − 1`.

use crate::error::DatasetError;
use crate::meta::FeatureStats;

/// Which windows to cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowSpec {
    /// Steps per window (the prediction horizon).
    pub horizon: usize,
    /// How far a window may start before the episode.
    pub pad_before: usize,
    /// How far a window may end after the episode.
    pub pad_after: usize,
}

impl WindowSpec {
    /// Diffusion Policy's windows for observation horizon `obs`, prediction horizon `pred`
    /// and action horizon `act`.
    pub fn diffusion_policy(obs: usize, pred: usize, act: usize) -> Result<Self, DatasetError> {
        if obs == 0 || act == 0 || pred < obs || pred < act {
            return Err(DatasetError::Config(format!(
                "horizons obs {obs}, prediction {pred}, action {act}: need obs ≥ 1, action ≥ 1 \
                 and prediction ≥ both"
            )));
        }
        Ok(Self {
            horizon: pred,
            pad_before: obs - 1,
            pad_after: act - 1,
        })
    }
}

/// One window: episode `episode`, steps `start .. start + horizon` (may lie partly outside
/// `0..len`; see [`Window::step`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub episode: usize,
    pub start: isize,
    /// The episode's length.
    pub len: usize,
}

impl Window {
    /// The episode step shown at window position `i` (clamped into the episode: the edges
    /// repeat).
    pub fn step(&self, i: usize) -> usize {
        (self.start + i as isize).clamp(0, self.len as isize - 1) as usize
    }
}

/// Every window of every episode (`lengths[k]` steps in episode `k`), in order. Empty
/// episodes give none.
pub fn windows(lengths: &[usize], spec: &WindowSpec) -> Vec<Window> {
    let mut out = Vec::new();
    for (episode, &len) in lengths.iter().enumerate() {
        if len == 0 {
            continue;
        }
        let first = -(spec.pad_before as isize);
        let last = len as isize + spec.pad_after as isize - spec.horizon as isize;
        for start in first..=last {
            out.push(Window {
                episode,
                start,
                len,
            });
        }
    }
    out
}

/// Gather a window of a row-major `[len][width]` episode column into `[horizon][width]`.
pub fn gather(column: &[f32], width: usize, w: &Window, horizon: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(horizon * width);
    for i in 0..horizon {
        let s = w.step(i);
        out.extend_from_slice(&column[s * width..(s + 1) * width]);
    }
    out
}

/// Per-dimension affine map of `[min, max]` onto `[-1, 1]`, as Diffusion Policy normalises
/// actions and low-dimensional observations. A dimension whose range is under `1e-4` (a
/// constant) is only shifted so that its value maps to 0.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MinMax {
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
}

impl MinMax {
    /// The map for the given per-dimension bounds.
    pub fn new(min: &[f64], max: &[f64]) -> Result<Self, DatasetError> {
        if min.len() != max.len() || min.is_empty() {
            return Err(DatasetError::Config(format!(
                "min has {} values and max {}: need the same, non-zero number",
                min.len(),
                max.len()
            )));
        }
        let (mut scale, mut offset) = (Vec::new(), Vec::new());
        for (d, (&lo, &hi)) in min.iter().zip(max).enumerate() {
            if !(lo.is_finite() && hi.is_finite() && hi >= lo) {
                return Err(DatasetError::Config(format!(
                    "dimension {d}: bounds [{lo}, {hi}] are not finite and ordered"
                )));
            }
            if hi - lo < 1e-4 {
                scale.push(1.0);
                offset.push(-lo as f32);
            } else {
                let s = 2.0 / (hi - lo);
                scale.push(s as f32);
                offset.push((-1.0 - s * lo) as f32);
            }
        }
        Ok(Self { scale, offset })
    }

    /// The map for a feature's dataset statistics.
    pub fn from_stats(stats: &FeatureStats) -> Result<Self, DatasetError> {
        Self::new(&stats.min, &stats.max)
    }

    /// Number of dimensions.
    pub fn width(&self) -> usize {
        self.scale.len()
    }

    /// Normalise row-major `[n][width]` values in place.
    pub fn normalize(&self, values: &mut [f32]) {
        let w = self.width();
        for (i, v) in values.iter_mut().enumerate() {
            *v = *v * self.scale[i % w] + self.offset[i % w];
        }
    }

    /// Undo [`MinMax::normalize`] in place.
    pub fn denormalize(&self, values: &mut [f32]) {
        let w = self.width();
        for (i, v) in values.iter_mut().enumerate() {
            *v = (*v - self.offset[i % w]) / self.scale[i % w];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diffusion_policy_windows_pad_both_ends() {
        // To = 2, Tp = 4, Ta = 2 on an episode of 5 steps: starts −1 ..= 5 + 1 − 4 = 2.
        let spec = WindowSpec::diffusion_policy(2, 4, 2).unwrap();
        let w = windows(&[5, 0, 3], &spec);
        let starts: Vec<(usize, isize)> = w.iter().map(|w| (w.episode, w.start)).collect();
        assert_eq!(
            starts,
            vec![(0, -1), (0, 0), (0, 1), (0, 2), (2, -1), (2, 0)]
        );
        // The first window repeats step 0; the last of episode 0 repeats step 4.
        assert_eq!(
            (0..4).map(|i| w[0].step(i)).collect::<Vec<_>>(),
            [0, 0, 1, 2]
        );
        assert_eq!(
            (0..4).map(|i| w[3].step(i)).collect::<Vec<_>>(),
            [2, 3, 4, 4]
        );
        let col: Vec<f32> = (0..10).map(|x| x as f32).collect(); // 5 steps × 2
        assert_eq!(gather(&col, 2, &w[0], 4), [0., 1., 0., 1., 2., 3., 4., 5.]);
        assert!(WindowSpec::diffusion_policy(4, 2, 1).is_err());
        assert!(WindowSpec::diffusion_policy(0, 4, 1).is_err());
    }

    #[test]
    fn min_max_maps_onto_minus_one_one_and_back() {
        let m = MinMax::new(&[0.0, -2.0, 3.0], &[10.0, 2.0, 3.0]).unwrap();
        let mut v = vec![0.0, -2.0, 3.0, 10.0, 2.0, 3.0, 5.0, 0.0, 3.0];
        m.normalize(&mut v);
        assert_eq!(v, [-1.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        m.denormalize(&mut v);
        let back = [0.0, -2.0, 3.0, 10.0, 2.0, 3.0, 5.0, 0.0, 3.0];
        assert!(v.iter().zip(back).all(|(a, b)| (a - b).abs() < 1e-5));
        assert!(MinMax::new(&[1.0], &[0.0]).is_err());
        assert!(MinMax::new(&[f64::NAN], &[0.0]).is_err());
        assert!(MinMax::new(&[0.0], &[1.0, 2.0]).is_err());
    }
}
