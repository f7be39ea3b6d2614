//! RGB24 ⇄ YUV 4:2:0 (I420) conversion, **BT.601, limited ("TV"/"MPEG") range**.
//!
//! This is what ffmpeg's swscale — and therefore LeRobot, torchvision, PyAV and torchcodec —
//! assume for `yuv420p` video whose colour description is unspecified, and what the files
//! written by [`crate::write_mp4`] declare in their H.264 VUI (SMPTE 170M, limited range).
//!
//! With R, G, B in 0..=255:
//!
//! ```text
//! Y  =  16 + ( 65.481 R + 128.553 G +  24.966 B) / 255
//! Cb = 128 + (-37.797 R -  74.203 G + 112.000 B) / 255
//! Cr = 128 + (112.000 R -  93.786 G -  18.214 B) / 255
//!
//! R = 1.164383 (Y-16)                       + 1.596027 (Cr-128)
//! G = 1.164383 (Y-16) - 0.391762 (Cb-128)   - 0.812968 (Cr-128)
//! B = 1.164383 (Y-16) + 2.017232 (Cb-128)
//! ```
//!
//! evaluated in 16-bit fixed point, rounded to nearest and clamped.
//!
//! Chroma siting is *centred* (each Cb/Cr sample sits in the middle of its 2×2 luma block):
//! the encoder averages the 2×2 block, the decoder upsamples with the separable 3:1 "triangle"
//! filter (as libjpeg's fancy upsampling does). H.264's nominal siting is a quarter pixel to the
//! left of that; the difference is invisible at the sizes used here and the round trip through
//! this crate is consistent.
//!
//! Plane layout (I420): `y` is `width * height` bytes, `u` (Cb) and `v` (Cr) are
//! `(width / 2) * (height / 2)` bytes each, all row-major without padding; decoded planes may
//! have strides.

/// Fixed-point shift of every coefficient below.
const SHIFT: u32 = 16;
const HALF: i32 = 1 << (SHIFT - 1);

// Forward coefficients: round(c * 65536); each chroma row sums to exactly zero, the luma row to
// round(219/255 * 65536).
const YR: i32 = 16_829; // 0.256788
const YG: i32 = 33_039; // 0.504129
const YB: i32 = 6_416; // 0.097906
const UR: i32 = -9_714; // -0.148223
const UG: i32 = -19_070; // -0.290993
const UB: i32 = 28_784; // 0.439216
const VR: i32 = 28_784; // 0.439216
const VG: i32 = -24_103; // -0.367788
const VB: i32 = -4_681; // -0.071427

// Inverse coefficients: round(c * 65536).
const KY: i32 = 76_309; // 1.164383 = 255/219
const KRV: i32 = 104_597; // 1.596027
const KGU: i32 = 25_675; // 0.391762
const KGV: i32 = 53_279; // 0.812968
const KBU: i32 = 132_201; // 2.017232

/// One RGB pixel to limited-range BT.601 `(Y, Cb, Cr)`.
#[must_use]
pub fn rgb_to_ycbcr(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    let y = (YR * r + YG * g + YB * b + (16 << SHIFT) + HALF) >> SHIFT;
    let u = (UR * r + UG * g + UB * b + (128 << SHIFT) + HALF) >> SHIFT;
    let v = (VR * r + VG * g + VB * b + (128 << SHIFT) + HALF) >> SHIFT;
    (clamp_u8(y), clamp_u8(u), clamp_u8(v))
}

/// One limited-range BT.601 `(Y, Cb, Cr)` sample to RGB (clamped to 0..=255).
#[must_use]
pub fn ycbcr_to_rgb(y: u8, cb: u8, cr: u8) -> (u8, u8, u8) {
    let c = KY * (i32::from(y) - 16) + HALF;
    let d = i32::from(cb) - 128;
    let e = i32::from(cr) - 128;
    (
        clamp_u8((c + KRV * e) >> SHIFT),
        clamp_u8((c - KGU * d - KGV * e) >> SHIFT),
        clamp_u8((c + KBU * d) >> SHIFT),
    )
}

#[inline]
fn clamp_u8(x: i32) -> u8 {
    // The clamp makes the cast exact.
    x.clamp(0, 255) as u8
}

/// Converts an RGB24 image (row-major, `width * height * 3` bytes) to I420 planes.
///
/// Luma is computed per pixel; Cb/Cr from the mean RGB of each 2×2 block (the transform is
/// linear, so this equals averaging per-pixel chroma, with one rounding instead of five).
///
/// # Panics
///
/// If `width` or `height` is odd or a buffer has the wrong length (callers in this crate check
/// both first and return a typed error).
pub fn rgb_to_yuv420(
    rgb: &[u8],
    width: usize,
    height: usize,
    y: &mut [u8],
    u: &mut [u8],
    v: &mut [u8],
) {
    assert!(width % 2 == 0 && height % 2 == 0, "dimensions must be even");
    let (cw, ch) = (width / 2, height / 2);
    assert_eq!(rgb.len(), width * height * 3, "RGB buffer length");
    assert_eq!(y.len(), width * height, "Y plane length");
    assert_eq!(u.len(), cw * ch, "U plane length");
    assert_eq!(v.len(), cw * ch, "V plane length");
    const CSHIFT: u32 = SHIFT + 2; // chroma sums four pixels
    const CHALF: i32 = 1 << (CSHIFT - 1);
    let luma = |p: &[u8]| {
        let (r, g, b) = (i32::from(p[0]), i32::from(p[1]), i32::from(p[2]));
        clamp_u8((YR * r + YG * g + YB * b + (16 << SHIFT) + HALF) >> SHIFT)
    };
    let rows = rgb
        .chunks_exact(2 * width * 3)
        .zip(y.chunks_exact_mut(2 * width));
    for ((rgb2, y2), (urow, vrow)) in rows.zip(u.chunks_exact_mut(cw).zip(v.chunks_exact_mut(cw))) {
        let (row0, row1) = rgb2.split_at(width * 3);
        let (y0, y1) = y2.split_at_mut(width);
        let pairs = row0
            .chunks_exact(6)
            .zip(row1.chunks_exact(6))
            .zip(y0.chunks_exact_mut(2).zip(y1.chunks_exact_mut(2)));
        for (((a, b), (ya, yb)), (cu, cv)) in pairs.zip(urow.iter_mut().zip(vrow.iter_mut())) {
            ya[0] = luma(&a[0..3]);
            ya[1] = luma(&a[3..6]);
            yb[0] = luma(&b[0..3]);
            yb[1] = luma(&b[3..6]);
            let sr = i32::from(a[0]) + i32::from(a[3]) + i32::from(b[0]) + i32::from(b[3]);
            let sg = i32::from(a[1]) + i32::from(a[4]) + i32::from(b[1]) + i32::from(b[4]);
            let sb = i32::from(a[2]) + i32::from(a[5]) + i32::from(b[2]) + i32::from(b[5]);
            *cu = clamp_u8((UR * sr + UG * sg + UB * sb + (128 << CSHIFT) + CHALF) >> CSHIFT);
            *cv = clamp_u8((VR * sr + VG * sg + VB * sb + (128 << CSHIFT) + CHALF) >> CSHIFT);
        }
    }
}

/// Borrowed I420 planes with strides, as a decoder hands them out.
#[derive(Debug, Clone, Copy)]
pub struct Yuv420<'a> {
    /// Luma plane, at least `(height - 1) * y_stride + width` bytes.
    pub y: &'a [u8],
    /// Cb plane, at least `(height/2 - 1) * uv_stride + width/2` bytes.
    pub u: &'a [u8],
    /// Cr plane, same shape as `u`.
    pub v: &'a [u8],
    /// Bytes from one luma row to the next.
    pub y_stride: usize,
    /// Bytes from one chroma row to the next (both chroma planes).
    pub uv_stride: usize,
    /// Image width in pixels (even).
    pub width: usize,
    /// Image height in pixels (even).
    pub height: usize,
}

impl Yuv420<'_> {
    /// Whether the planes are large enough for the stated size and strides.
    #[must_use]
    pub fn is_consistent(&self) -> bool {
        let (w, h) = (self.width, self.height);
        if w == 0
            || h == 0
            || w % 2 == 1
            || h % 2 == 1
            || self.y_stride < w
            || self.uv_stride < w / 2
        {
            return false;
        }
        let need_y = (h - 1) * self.y_stride + w;
        let need_uv = (h / 2 - 1) * self.uv_stride + w / 2;
        self.y.len() >= need_y && self.u.len() >= need_uv && self.v.len() >= need_uv
    }
}

/// Converts I420 planes to RGB24 (`width * height * 3` bytes, row-major) with centred-chroma
/// bilinear (3:1) upsampling.
///
/// # Panics
///
/// If `yuv` is not [consistent](Yuv420::is_consistent) or `rgb` has the wrong length.
pub fn yuv420_to_rgb(yuv: &Yuv420<'_>, rgb: &mut [u8]) {
    assert!(yuv.is_consistent(), "inconsistent YUV planes");
    let (w, h) = (yuv.width, yuv.height);
    assert_eq!(rgb.len(), w * h * 3, "RGB buffer length");
    let (cw, ch) = (w / 2, h / 2);
    // Vertically blended chroma rows (scale 4) and horizontally upsampled rows (scale 16).
    let mut vu = vec![0i32; cw];
    let mut vv = vec![0i32; cw];
    let mut ru = vec![0i32; w];
    let mut rv = vec![0i32; w];
    for (row, out) in rgb.chunks_exact_mut(w * 3).enumerate() {
        let j = row / 2;
        // Centred siting: luma row 2j sits a quarter of a chroma row above chroma row j.
        let jn = if row % 2 == 0 {
            j.saturating_sub(1)
        } else {
            (j + 1).min(ch - 1)
        };
        vertical_blend(
            &yuv.u[j * yuv.uv_stride..][..cw],
            &yuv.u[jn * yuv.uv_stride..][..cw],
            &mut vu,
        );
        vertical_blend(
            &yuv.v[j * yuv.uv_stride..][..cw],
            &yuv.v[jn * yuv.uv_stride..][..cw],
            &mut vv,
        );
        horizontal_upsample(&vu, &mut ru);
        horizontal_upsample(&vv, &mut rv);
        let yrow = &yuv.y[row * yuv.y_stride..][..w];
        for (((px, &yy), &cu), &cv) in out.chunks_exact_mut(3).zip(yrow).zip(&ru).zip(&rv) {
            // Chroma in 1/16 units: keep the fraction through the matrix multiply.
            let d = cu - 128 * 16;
            let e = cv - 128 * 16;
            let c = KY * (i32::from(yy) - 16) + HALF;
            px[0] = clamp_u8((c + ((KRV * e) >> 4)) >> SHIFT);
            px[1] = clamp_u8((c - ((KGU * d + KGV * e) >> 4)) >> SHIFT);
            px[2] = clamp_u8((c + ((KBU * d) >> 4)) >> SHIFT);
        }
    }
}

/// `out[i] = 3 * near[i] + far[i]`: the vertical half of the 3:1 filter (result scale 4).
#[inline]
fn vertical_blend(near: &[u8], far: &[u8], out: &mut [i32]) {
    for ((o, &a), &b) in out.iter_mut().zip(near).zip(far) {
        *o = 3 * i32::from(a) + i32::from(b);
    }
}

/// Doubles a row with the horizontal half of the 3:1 filter (result scale 16); edges repeat.
#[inline]
fn horizontal_upsample(c: &[i32], out: &mut [i32]) {
    let n = c.len();
    if n == 0 {
        return;
    }
    out[0] = 4 * c[0];
    out[2 * n - 1] = 4 * c[n - 1];
    for (i, pair) in c.windows(2).enumerate() {
        // Output 2i+1 lies right of sample i, output 2i+2 left of sample i+1.
        out[2 * i + 1] = 3 * pair[0] + pair[1];
        out[2 * i + 2] = 3 * pair[1] + pair[0];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand-computed from the BT.601 limited-range formulas in the module docs.
    #[test]
    fn bt601_limited_range_reference_values() {
        // black: Y = 16, Cb = Cr = 128
        assert_eq!(rgb_to_ycbcr(0, 0, 0), (16, 128, 128));
        // white: Y = 16 + 219 = 235
        assert_eq!(rgb_to_ycbcr(255, 255, 255), (235, 128, 128));
        // mid grey 128: Y = 16 + 219 * 128/255 = 125.93 -> 126
        assert_eq!(rgb_to_ycbcr(128, 128, 128), (126, 128, 128));
        // pure red: Y = 16 + 65.481 = 81.48 -> 81, Cb = 128 - 37.797 = 90.2 -> 90, Cr = 240
        assert_eq!(rgb_to_ycbcr(255, 0, 0), (81, 90, 240));
        // pure green: Y = 16 + 128.553 = 144.55 -> 145, Cb = 128 - 74.203 = 53.8 -> 54,
        // Cr = 128 - 93.786 = 34.2 -> 34
        assert_eq!(rgb_to_ycbcr(0, 255, 0), (145, 54, 34));
        // pure blue: Y = 16 + 24.966 = 40.97 -> 41, Cb = 240, Cr = 128 - 18.214 = 109.8 -> 110
        assert_eq!(rgb_to_ycbcr(0, 0, 255), (41, 240, 110));
    }

    #[test]
    fn inverse_reference_values() {
        assert_eq!(ycbcr_to_rgb(16, 128, 128), (0, 0, 0));
        assert_eq!(ycbcr_to_rgb(235, 128, 128), (255, 255, 255));
        // Y = 126: 1.164383 * 110 = 128.08 -> 128
        assert_eq!(ycbcr_to_rgb(126, 128, 128), (128, 128, 128));
        // red's (81, 90, 240): R = 1.164383*65 + 1.596027*112 = 254.44 -> 254,
        // G = 75.68 + 0.391762*38 - 0.812968*112 = -0.48 -> 0, B = 75.68 - 2.017232*38 -> 0
        assert_eq!(ycbcr_to_rgb(81, 90, 240), (254, 0, 0));
        // Below-black / above-white inputs clamp.
        assert_eq!(ycbcr_to_rgb(0, 128, 128), (0, 0, 0));
        assert_eq!(ycbcr_to_rgb(255, 128, 128), (255, 255, 255));
    }

    #[test]
    fn pixel_round_trip_is_within_two_levels() {
        for r in (0..=255).step_by(17) {
            for g in (0..=255).step_by(17) {
                for b in (0..=255).step_by(17) {
                    let (y, u, v) = rgb_to_ycbcr(r, g, b);
                    let (r2, g2, b2) = ycbcr_to_rgb(y, u, v);
                    for (a, c) in [(r, r2), (g, g2), (b, b2)] {
                        assert!(a.abs_diff(c) <= 2, "({r},{g},{b}) -> ({r2},{g2},{b2})");
                    }
                }
            }
        }
    }

    #[test]
    fn flat_image_round_trips_through_planes() {
        let (w, h) = (6, 4);
        for colour in [
            [255u8, 0, 0],
            [255, 255, 255],
            [0, 0, 0],
            [128, 128, 128],
            [30, 200, 90],
        ] {
            let rgb: Vec<u8> = (0..w * h).flat_map(|_| colour).collect();
            let (mut y, mut u, mut v) = (vec![0; w * h], vec![0; w * h / 4], vec![0; w * h / 4]);
            rgb_to_yuv420(&rgb, w, h, &mut y, &mut u, &mut v);
            let (ey, eu, ev) = rgb_to_ycbcr(colour[0], colour[1], colour[2]);
            assert!(
                y.iter().all(|&p| p == ey)
                    && u.iter().all(|&p| p == eu)
                    && v.iter().all(|&p| p == ev)
            );
            let mut back = vec![0; w * h * 3];
            let planes = Yuv420 {
                y: &y,
                u: &u,
                v: &v,
                y_stride: w,
                uv_stride: w / 2,
                width: w,
                height: h,
            };
            yuv420_to_rgb(&planes, &mut back);
            let expect = ycbcr_to_rgb(ey, eu, ev);
            for px in back.chunks_exact(3) {
                assert_eq!((px[0], px[1], px[2]), expect);
            }
        }
    }

    #[test]
    fn chroma_is_the_block_mean_and_upsampling_interpolates() {
        // Left half red, right half blue, 4x2: two chroma samples, one per colour.
        let (w, h) = (4, 2);
        let mut rgb = Vec::new();
        for _ in 0..h {
            rgb.extend_from_slice(&[255, 0, 0, 255, 0, 0, 0, 0, 255, 0, 0, 255]);
        }
        let (mut y, mut u, mut v) = (vec![0; 8], vec![0; 2], vec![0; 2]);
        rgb_to_yuv420(&rgb, w, h, &mut y, &mut u, &mut v);
        assert_eq!(y, vec![81, 81, 41, 41, 81, 81, 41, 41]);
        assert_eq!((u[0], v[0]), (90, 240));
        assert_eq!((u[1], v[1]), (240, 110));
        let mut back = vec![0; w * h * 3];
        let planes = Yuv420 {
            y: &y,
            u: &u,
            v: &v,
            y_stride: w,
            uv_stride: 2,
            width: w,
            height: h,
        };
        yuv420_to_rgb(&planes, &mut back);
        // Outer columns take their own chroma fully; the two middle columns blend 3:1.
        assert_eq!(&back[0..3], &[254, 0, 0]);
        assert_eq!(&back[9..12], &[0, 0, 255]);
        assert!(
            back[3] > 150 && back[5] > 40,
            "column 1 mixes in a quarter of blue: {:?}",
            &back[3..6]
        );
    }

    #[test]
    fn strided_planes_are_read_correctly() {
        let (w, h) = (2, 2);
        // y_stride 4 and uv_stride 3 with junk in the padding.
        let y = [235, 235, 0, 0, 235, 235];
        let u = [128, 7, 7];
        let v = [128, 7, 7];
        let planes = Yuv420 {
            y: &y,
            u: &u,
            v: &v,
            y_stride: 4,
            uv_stride: 3,
            width: w,
            height: h,
        };
        assert!(planes.is_consistent());
        let mut out = vec![0; 12];
        yuv420_to_rgb(&planes, &mut out);
        assert!(out.iter().all(|&p| p == 255));
        let short = Yuv420 {
            y: &y[..5],
            ..planes
        };
        assert!(!short.is_consistent());
    }
}
