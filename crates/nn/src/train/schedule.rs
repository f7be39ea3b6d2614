//! Learning-rate schedule: linear warm-up then cosine decay (the ReSET flow generator's
//! schedule).
//!
//! For step `t` (0-based), warm-up `W`, total `N`, peak `η`, floor `η_min`:
//!
//! ```text
//! t < W:       η · (t + 1) / W
//! W ≤ t < N:   η_min + (η − η_min) · ½ (1 + cos(π (t − W) / (N − W)))
//! t ≥ N:       η_min
//! ```

use serde::{Deserialize, Serialize};

/// Linear warm-up + cosine decay (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WarmupCosine {
    /// Peak learning rate η.
    pub peak: f64,
    /// Final learning rate η_min.
    pub floor: f64,
    /// Warm-up steps W.
    pub warmup: u64,
    /// Total steps N.
    pub total: u64,
}

impl WarmupCosine {
    /// A schedule decaying to zero.
    pub fn new(peak: f64, warmup: u64, total: u64) -> Self {
        Self {
            peak,
            floor: 0.0,
            warmup,
            total,
        }
    }

    /// The learning rate of step `t`.
    pub fn lr(&self, t: u64) -> f64 {
        if t < self.warmup {
            return self.peak * (t + 1) as f64 / self.warmup as f64;
        }
        if t >= self.total || self.total <= self.warmup {
            return self.floor;
        }
        let p = (t - self.warmup) as f64 / (self.total - self.warmup) as f64;
        self.floor + (self.peak - self.floor) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warmup_cosine_closed_form() {
        let s = WarmupCosine {
            peak: 1e-3,
            floor: 1e-5,
            warmup: 10,
            total: 110,
        };
        assert!((s.lr(0) - 1e-4).abs() < 1e-15);
        assert!((s.lr(4) - 5e-4).abs() < 1e-15);
        assert!((s.lr(9) - 1e-3).abs() < 1e-15);
        assert!((s.lr(10) - 1e-3).abs() < 1e-15); // cosine starts at the peak
        assert!((s.lr(60) - (1e-5 + (1e-3 - 1e-5) * 0.5)).abs() < 1e-15); // halfway
        let q = 25.0 / 100.0;
        let want = 1e-5 + (1e-3 - 1e-5) * 0.5 * (1.0 + (std::f64::consts::PI * q).cos());
        assert!((s.lr(35) - want).abs() < 1e-15);
        assert_eq!(s.lr(110), 1e-5);
        assert_eq!(s.lr(1000), 1e-5);
        for t in 10..109 {
            assert!(s.lr(t + 1) <= s.lr(t));
        }
    }
}
