//! Nearest-flow pairing (the ReSET-Naive baseline's data): each human clip is paired with the
//! robot-play clip whose flow is nearest in L2 over all steps and points, so the baseline can
//! learn image → primitive from human first frames labelled with that play clip's primitive.

use crate::flow::Flow;
use crate::TrackError;

/// A pairing result: index of the nearest candidate and its squared L2 distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// Index into the candidates.
    pub index: usize,
    /// Squared L2 distance (px²).
    pub distance_sq: f64,
}

/// Candidate flows packed into one contiguous array for a fast scan.
pub struct FlowIndex {
    len: usize,
    data: Vec<f32>,
}

impl FlowIndex {
    /// Pack `candidates`; all must have the same shape.
    pub fn new(candidates: &[Flow]) -> Result<Self, TrackError> {
        let Some(first) = candidates.first() else {
            return Err(TrackError::Shape("no candidate flows to pair with".into()));
        };
        let len = first.dxy.len() * 2;
        let mut data = Vec::with_capacity(len * candidates.len());
        for (i, c) in candidates.iter().enumerate() {
            if (c.steps, c.points) != (first.steps, first.points) {
                return Err(TrackError::Shape(format!(
                    "candidate flow {i} is {}×{} (steps×points), the first is {}×{}",
                    c.steps, c.points, first.steps, first.points
                )));
            }
            data.extend(c.dxy.iter().flat_map(|d| *d));
        }
        Ok(Self { len, data })
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.data.len() / self.len.max(1)
    }

    /// Whether there are no candidates.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The nearest candidate to `query` (ties: the lowest index).
    pub fn nearest(&self, query: &Flow) -> Result<Nearest, TrackError> {
        if query.dxy.len() * 2 != self.len {
            return Err(TrackError::Shape(format!(
                "query flow has {} values, the candidates {}",
                query.dxy.len() * 2,
                self.len
            )));
        }
        let q: Vec<f32> = query.dxy.iter().flat_map(|d| *d).collect();
        let mut best = Nearest {
            index: 0,
            distance_sq: f64::INFINITY,
        };
        for (i, c) in self.data.chunks_exact(self.len).enumerate() {
            // f32 lanes accumulate in blocks of 8 so the compiler vectorises the loop; each
            // block is summed in f64 to keep long flows exact enough.
            let mut d = 0.0f64;
            for (a, b) in c.chunks(256).zip(q.chunks(256)) {
                let s: f32 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
                d += s as f64;
            }
            if d < best.distance_sq {
                best = Nearest {
                    index: i,
                    distance_sq: d,
                };
            }
        }
        Ok(best)
    }
}

/// Pair every query with its nearest candidate.
pub fn nearest_flows(queries: &[Flow], candidates: &[Flow]) -> Result<Vec<Nearest>, TrackError> {
    let index = FlowIndex::new(candidates)?;
    queries.iter().map(|q| index.nearest(q)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flow(v: [f32; 2]) -> Flow {
        Flow {
            steps: 2,
            points: 3,
            dxy: vec![v; 6],
            visible: Vec::new(),
        }
    }

    #[test]
    fn nearest_is_the_brute_force_minimum() {
        let cands: Vec<Flow> = (0..20)
            .map(|i| flow([i as f32, -(i as f32) * 0.5]))
            .collect();
        let q = flow([7.2, -3.4]);
        let got = nearest_flows(std::slice::from_ref(&q), &cands).unwrap()[0];
        let brute = cands
            .iter()
            .enumerate()
            .map(|(i, c)| (i, q.distance_sq(c).unwrap()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert_eq!(got.index, brute.0);
        assert!((got.distance_sq - brute.1).abs() < 1e-4);
        assert_eq!(got.index, 7);
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let mut odd = flow([0.0, 0.0]);
        odd.points = 2;
        odd.dxy.truncate(4);
        assert!(nearest_flows(&[flow([0.0, 0.0])], &[flow([1.0, 1.0]), odd.clone()]).is_err());
        assert!(nearest_flows(&[odd], &[flow([1.0, 1.0])]).is_err());
        assert!(nearest_flows(&[flow([0.0, 0.0])], &[]).is_err());
    }
}
