//! Procedural textures. Every object kind and the table carry a pattern fixed to the body (the
//! pattern is mapped through the object's pose), so a point tracker sees texture move inside an
//! object, not only at its edges. Patterns are tileable value noise plus kind-specific marks.

use reset_sim::ObjectKind;
use tiny_skia::{Pixmap, PremultipliedColorU8};

/// Texture side in texels; textures repeat.
pub const TEX_SIZE: u32 = 32;
/// Object-space size of one texel (metres).
pub const TEXEL: f32 = 0.0015;

fn hash(x: i32, y: i32, salt: u32) -> f32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ salt.wrapping_mul(0xcb1a_b31f);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0xffff) as f32 / 65535.0
}

/// Tileable value noise in [0, 1] with `cells` lattice cells across the texture.
pub fn tile_noise(u: f32, v: f32, cells: i32, salt: u32) -> f32 {
    let (fx, fy) = (u * cells as f32, v * cells as f32);
    let (x0, y0) = (fx.floor() as i32, fy.floor() as i32);
    let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
    let s = |t: f32| t * t * (3.0 - 2.0 * t);
    let g = |x: i32, y: i32| hash(x.rem_euclid(cells), y.rem_euclid(cells), salt);
    let a = g(x0, y0) + (g(x0 + 1, y0) - g(x0, y0)) * s(tx);
    let b = g(x0, y0 + 1) + (g(x0 + 1, y0 + 1) - g(x0, y0 + 1)) * s(tx);
    a + (b - a) * s(ty)
}

fn shade(c: [u8; 3], k: f32) -> [u8; 3] {
    c.map(|v| (v as f32 * k).clamp(0.0, 255.0) as u8)
}

/// The texture of `kind`, coloured with its base colour.
pub fn object_texture(kind: ObjectKind) -> Pixmap {
    let base = kind.spec().color;
    let salt = kind as u32 + 1;
    make(|u, v| {
        let n = 0.6 * tile_noise(u, v, 4, salt) + 0.4 * tile_noise(u, v, 8, salt + 99);
        // Darken only, so bright objects (bowl, plates, zone) keep their texture unclipped.
        let mut k = 1.02 - 0.42 * n;
        match kind {
            // Sesame seeds on the bun, flecks on the carrot, grain on cardboard and wood.
            ObjectKind::Burger if tile_noise(u, v, 8, 7) > 0.78 => return [245, 235, 200],
            ObjectKind::Box | ObjectKind::Lid => {
                k *= 0.92 + 0.16 * ((v * 6.0 * std::f32::consts::TAU).sin() * 0.5 + 0.5)
            }
            ObjectKind::Carrot => {
                k *= 0.9 + 0.2 * ((u * 4.0 * std::f32::consts::TAU).sin() * 0.5 + 0.5)
            }
            ObjectKind::Block if (u * 4.0).fract() < 0.12 || (v * 4.0).fract() < 0.12 => k *= 0.7,
            ObjectKind::BurgerPlate
            | ObjectKind::BananaPlate
            | ObjectKind::Bowl
            | ObjectKind::Cup
                if tile_noise(u, v, 8, salt + 5) > 0.75 =>
            {
                k *= 0.8
            }
            _ => {}
        }
        shade(base, k)
    })
}

/// The table's wood texture (its own coordinates are the world's).
pub fn table_texture() -> Pixmap {
    make(|u, v| {
        let grain =
            (v * 3.0 * std::f32::consts::TAU + 2.5 * tile_noise(u, v, 4, 501)).sin() * 0.5 + 0.5;
        let n = tile_noise(u, v, 8, 502);
        shade([186, 150, 112], 0.86 + 0.1 * grain + 0.1 * n)
    })
}

fn make(f: impl Fn(f32, f32) -> [u8; 3]) -> Pixmap {
    let mut p = Pixmap::new(TEX_SIZE, TEX_SIZE).expect("non-zero texture size");
    let px = p.pixels_mut();
    for y in 0..TEX_SIZE {
        for x in 0..TEX_SIZE {
            let c = f(x as f32 / TEX_SIZE as f32, y as f32 / TEX_SIZE as f32);
            px[(y * TEX_SIZE + x) as usize] =
                PremultipliedColorU8::from_rgba(c[0], c[1], c[2], 255)
                    .expect("opaque colour is valid");
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_tiles_seamlessly() {
        for i in 0..10 {
            let v = i as f32 / 10.0;
            assert!((tile_noise(0.0, v, 4, 3) - tile_noise(1.0, v, 4, 3)).abs() < 1e-5);
            assert!((tile_noise(v, 0.0, 8, 3) - tile_noise(v, 1.0, 8, 3)).abs() < 1e-5);
        }
    }

    #[test]
    fn textures_have_contrast() {
        // A tracker needs texture: the pattern must not be flat.
        for kind in ObjectKind::ALL {
            let t = object_texture(kind);
            let sum: Vec<u32> = t
                .pixels()
                .iter()
                .map(|p| p.red() as u32 + p.green() as u32 + p.blue() as u32)
                .collect();
            let (lo, hi) = (sum.iter().min().unwrap(), sum.iter().max().unwrap());
            assert!(hi - lo >= 40, "{kind} texture is flat ({lo}..{hi})");
        }
    }
}
