//! Synthetic test sequences with exactly known motion: a smooth random texture (a sum of
//! random plane waves) sampled at pixel centres after any warp. Used by the tests and by
//! [`crate::klt::bench`].

/// A smooth, random, band-limited texture defined everywhere in the plane, so that warped
/// frames can be rendered without resampling error. Values lie in `[0, 255]`.
#[derive(Debug, Clone)]
pub struct Texture {
    /// `(kx, ky, phase, amplitude)` of each plane wave; `k` in radians per pixel.
    waves: Vec<[f32; 4]>,
}

/// splitmix64: a tiny, seedable generator (no dependency on the simulator's RNG).
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl Texture {
    /// A texture of `waves` plane waves with wavelengths between 6 and 30 px in random
    /// directions, from `seed`. 32 waves give a noise-like texture with structure everywhere.
    pub fn new(seed: u64, waves: usize) -> Self {
        let mut rng = SplitMix(seed ^ 0x5EED_7EC5);
        let amp = 40.0 / (waves.max(1) as f64 / 2.0).sqrt();
        let waves = (0..waves)
            .map(|_| {
                let wavelength = 6.0 + 24.0 * rng.unit();
                let dir = std::f64::consts::TAU * rng.unit();
                let k = std::f64::consts::TAU / wavelength;
                let phase = std::f64::consts::TAU * rng.unit();
                [
                    (k * dir.cos()) as f32,
                    (k * dir.sin()) as f32,
                    phase as f32,
                    amp as f32,
                ]
            })
            .collect();
        Texture { waves }
    }

    /// The texture's value at `(x, y)`, in `[0, 255]`.
    pub fn value(&self, x: f32, y: f32) -> f32 {
        let mut v = 128.0f32;
        for w in &self.waves {
            v += w[3] * (w[0] * x + w[1] * y + w[2]).sin();
        }
        v.clamp(0.0, 255.0)
    }

    /// Renders a `width x height` RGB24 frame: pixel `(i, j)` shows the texture at
    /// `inverse_warp(j + 0.5, i + 0.5)`, where `inverse_warp` maps frame coordinates to
    /// texture coordinates. The three channels are affine functions of the value.
    pub fn render(
        &self,
        width: usize,
        height: usize,
        inverse_warp: impl Fn(f32, f32) -> [f32; 2],
    ) -> Vec<u8> {
        let mut out = Vec::with_capacity(width * height * 3);
        for i in 0..height {
            for j in 0..width {
                let [u, v] = inverse_warp(j as f32 + 0.5, i as f32 + 0.5);
                let t = self.value(u, v);
                out.push(t.round() as u8);
                out.push((0.7 * t + 40.0).round() as u8);
                out.push((255.0 - 0.5 * t).round() as u8);
            }
        }
        out
    }
}

/// Frames of `texture` translated by `t * velocity` in frame `t` (content moves by
/// `velocity` px per frame), and the matching ground-truth positions of `queries`.
pub fn translating(
    texture: &Texture,
    width: usize,
    height: usize,
    frames: usize,
    velocity: [f32; 2],
    queries: &[[f32; 2]],
) -> (Vec<Vec<u8>>, Vec<Vec<[f32; 2]>>) {
    let imgs = (0..frames)
        .map(|t| {
            let (dx, dy) = (velocity[0] * t as f32, velocity[1] * t as f32);
            texture.render(width, height, |x, y| [x - dx, y - dy])
        })
        .collect();
    let truth = (0..frames)
        .map(|t| {
            queries
                .iter()
                .map(|q| [q[0] + velocity[0] * t as f32, q[1] + velocity[1] * t as f32])
                .collect()
        })
        .collect();
    (imgs, truth)
}

/// Frames of `texture` rotated by `t * degrees_per_frame` about the frame centre in frame
/// `t` (positive = counter-clockwise on screen, i.e. from +x towards -y), and the matching
/// ground-truth positions of `queries`.
pub fn rotating(
    texture: &Texture,
    width: usize,
    height: usize,
    frames: usize,
    degrees_per_frame: f32,
    queries: &[[f32; 2]],
) -> (Vec<Vec<u8>>, Vec<Vec<[f32; 2]>>) {
    let (cx, cy) = (width as f32 / 2.0, height as f32 / 2.0);
    // Rotation by angle a (y down): (x, y) -> (c*x + s*y, -s*x + c*y) about the centre.
    let rot = move |a: f32, x: f32, y: f32| {
        let (s, c) = a.sin_cos();
        let (dx, dy) = (x - cx, y - cy);
        [cx + c * dx + s * dy, cy - s * dx + c * dy]
    };
    let imgs = (0..frames)
        .map(|t| {
            let a = (degrees_per_frame * t as f32).to_radians();
            texture.render(width, height, |x, y| rot(-a, x, y))
        })
        .collect();
    let truth = (0..frames)
        .map(|t| {
            let a = (degrees_per_frame * t as f32).to_radians();
            queries.iter().map(|q| rot(a, q[0], q[1])).collect()
        })
        .collect();
    (imgs, truth)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn texture_is_deterministic_and_textured() {
        let a = Texture::new(3, 32).render(32, 32, |x, y| [x, y]);
        let b = Texture::new(3, 32).render(32, 32, |x, y| [x, y]);
        assert_eq!(a, b);
        assert_ne!(a, Texture::new(4, 32).render(32, 32, |x, y| [x, y]));
        let r: Vec<u8> = a.iter().step_by(3).copied().collect();
        let (lo, hi) = (r.iter().min().unwrap(), r.iter().max().unwrap());
        assert!(hi - lo > 100, "texture range {lo}..{hi} too flat");
    }

    #[test]
    fn warps_match_their_ground_truth() {
        let tex = Texture::new(1, 32);
        let q = [[40.5f32, 30.5]];
        let (imgs, truth) = translating(&tex, 64, 64, 3, [2.0, -1.0], &q);
        // An integer shift moves pixel values exactly.
        let at = |img: &[u8], p: [f32; 2]| img[(p[1] as usize * 64 + p[0] as usize) * 3];
        assert_eq!(at(&imgs[0], truth[0][0]), at(&imgs[2], truth[2][0]));
        assert_eq!(truth[2][0], [44.5, 28.5]);
        let (_, truth) = rotating(&tex, 64, 64, 2, 90.0, &[[42.0, 32.0]]);
        // Counter-clockwise on screen: a point right of the centre moves up.
        assert!((truth[1][0][0] - 32.0).abs() < 1e-4 && (truth[1][0][1] - 22.0).abs() < 1e-4);
        let (imgs, truth) = rotating(&tex, 64, 64, 2, 90.0, &[[42.5, 32.5]]);
        let (a, b) = (at(&imgs[0], [42.5, 32.5]), at(&imgs[1], truth[1][0]));
        assert!(a.abs_diff(b) <= 1, "{a} vs {b}");
    }
}
