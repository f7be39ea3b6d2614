//! Position encodings: the fixed sinusoidal table of Vaswani et al. (2017) and a learnable
//! table.
//!
//! Sinusoidal: `PE[p, 2i] = sin(p / 10000^(2i/D))`, `PE[p, 2i+1] = cos(p / 10000^(2i/D))`
//! (for odd `D` the last column is a sine).

use burn::config::Config;
use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};

use crate::Init;

/// The sinusoidal table's values, row-major `[len, d]`.
fn sinusoidal_values(len: usize, d: usize) -> Vec<f32> {
    let mut v = vec![0.0f32; len * d];
    for p in 0..len {
        for j in 0..d {
            let i2 = (j - j % 2) as f64;
            let angle = p as f64 / 10_000f64.powf(i2 / d as f64);
            v[p * d + j] = if j % 2 == 0 { angle.sin() } else { angle.cos() } as f32;
        }
    }
    v
}

/// The sinusoidal table, shape `[len, d]`.
pub fn sinusoidal_table(len: usize, d: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(sinusoidal_values(len, d), [len, d]), device)
}

/// A two-dimensional sinusoidal table for an `h × w` grid of tokens in row-major order, shape
/// `[h·w, d]`: the first `d/2` channels are [`sinusoidal_table`]'s encoding of the row, the
/// rest its encoding of the column (with `d/2` channels each; an odd `d` gives the column
/// the extra one). Two tokens that share a row share its half, so a network can read
/// where a patch lies along each axis separately.
pub fn sinusoidal_table_2d(h: usize, w: usize, d: usize, device: &Device) -> Tensor<2> {
    let (dr, dc) = (d / 2, d - d / 2);
    let (rows, cols) = (sinusoidal_values(h, dr), sinusoidal_values(w, dc));
    let mut v = Vec::with_capacity(h * w * d);
    for r in 0..h {
        for c in 0..w {
            v.extend_from_slice(&rows[r * dr..(r + 1) * dr]);
            v.extend_from_slice(&cols[c * dc..(c + 1) * dc]);
        }
    }
    Tensor::from_data(TensorData::new(v, [h * w, d]), device)
}

/// Add the sinusoidal table to a token sequence.
///
/// Shapes: `x [B, L, D]` → `[B, L, D]`.
pub fn add_sinusoidal(x: Tensor<3>) -> Tensor<3> {
    let [_, l, d] = x.dims();
    let pe = sinusoidal_table(l, d, &x.device()).unsqueeze_dim::<3>(0);
    x + pe
}

/// Configuration of [`LearnedPositionEncoding`].
#[derive(Config, Debug, PartialEq)]
pub struct LearnedPositionConfig {
    /// Longest sequence.
    pub max_len: usize,
    /// Token width.
    pub d_model: usize,
    /// Standard deviation of the initial values.
    #[config(default = 0.02)]
    pub init_std: f64,
}

impl LearnedPositionConfig {
    /// Build with a seeded `N(0, init_std²)` table.
    pub fn init(&self, init: &mut Init) -> LearnedPositionEncoding {
        LearnedPositionEncoding {
            table: init.normal([self.max_len, self.d_model], self.init_std),
        }
    }
}

/// A learnable `[max_len, D]` table added to the first `L` positions.
#[derive(Module, Debug)]
pub struct LearnedPositionEncoding {
    /// The table `[max_len, D]`.
    pub table: Param<Tensor<2>>,
}

impl LearnedPositionEncoding {
    /// Shapes: `x [B, L, D]` (`L ≤ max_len`) → `[B, L, D]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [_, l, _] = x.dims();
        let pe = self.table.val().narrow(0, 0, l).unsqueeze_dim::<3>(0);
        x + pe
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::naive;

    #[test]
    fn sinusoidal_matches_formula() {
        let dev = Device::flex();
        let (l, d) = (7, 6);
        let got = naive::values(add_sinusoidal(Tensor::zeros([2, l, d], &dev)));
        let mut want = Vec::new();
        for _ in 0..2 {
            for p in 0..l {
                for i in 0..d / 2 {
                    let w = 1.0 / 10_000f64.powf(2.0 * i as f64 / d as f64);
                    want.push((p as f64 * w).sin());
                    want.push((p as f64 * w).cos());
                }
            }
        }
        naive::assert_close(&got, &want, 1e-6, "sinusoidal");
    }

    #[test]
    fn sinusoidal_2d_encodes_row_then_column() {
        let dev = Device::flex();
        // A 2×3 grid, 4 channels: two for the row, two for the column, each (sin p, cos p)
        // at frequency 1 (the first pair of a 2-channel table).
        let got = naive::values(sinusoidal_table_2d(2, 3, 4, &dev).unsqueeze_dim::<3>(0));
        let mut want = Vec::new();
        for r in 0..2 {
            for c in 0..3 {
                let (r, c) = (r as f64, c as f64);
                want.extend([r.sin(), r.cos(), c.sin(), c.cos()]);
            }
        }
        naive::assert_close(&got, &want, 1e-6, "sinusoidal 2-d");
        // Odd width: the column takes the extra channel (a sine at frequency 10000^(-2/3)).
        let odd = naive::values(sinusoidal_table_2d(1, 2, 5, &dev).unsqueeze_dim::<3>(0));
        let f = 10_000f64.powf(-2.0 / 3.0);
        let want = [
            0.0,
            1.0,
            0.0,
            1.0,
            0.0,
            0.0,
            1.0,
            1f64.sin(),
            1f64.cos(),
            f.sin(),
        ];
        naive::assert_close(&odd, &want, 1e-6, "sinusoidal 2-d, odd width");
    }

    #[test]
    fn learned_adds_table_prefix() {
        let dev = Device::flex();
        let m = LearnedPositionConfig::new(10, 4).init(&mut Init::new(&dev, 2));
        let table = naive::pvalues(&m.table);
        let x = Tensor::<3>::ones([1, 3, 4], &dev);
        let got = naive::values(m.forward(x));
        let want: Vec<f64> = table[..12].iter().map(|t| t + 1.0).collect();
        naive::assert_close(&got, &want, 1e-6, "learned");
    }
}
