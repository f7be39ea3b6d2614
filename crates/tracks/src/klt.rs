//! Pyramidal Lucas–Kanade point tracking (Bouguet's formulation, as OpenCV's
//! `calcOpticalFlowPyrLK`) with forward–backward checking.
//!
//! Per frame, once: BT.601 luma (`0.299 R + 0.587 G + 0.114 B`, kept as `f32` in `[0, 255]`),
//! a Gaussian pyramid (5-tap `[1 4 6 4 1] / 16` blur, then keep every second pixel, as
//! `pyrDown`) and normalised Scharr gradients of every level, all with a replicated border
//! so that windows near the edge need no bounds checks.
//!
//! Per point and pair `t → t+1`, coarse to fine: the template window (`window x window`,
//! bilinear, the weights are constant over the window) and its structure tensor `G` in frame
//! `t`; then up to `iterations` Newton steps `Δ = -G⁻¹ b` with `b = Σ (J - I) ∇I`, stopping
//! when `|Δ| ≤ epsilon` or when the step oscillates (OpenCV's half-step rule). A point whose
//! `λ_min(G) / window²` is below `min_eig` at the finest level, or whose window leaves the
//! padded frame, is lost. The result is tracked back `t+1 → t`; a point is kept only if the
//! round trip comes back within `fb_threshold` px and it lies inside the frame (and, if
//! `max_residual` is set, its match is close enough in appearance). Lucas–Kanade alone keeps
//! a lost point invisible at its last good position; by default this tracker also carries it
//! with the points that moved rigidly with it and looks for it again (see `recover`,
//! `revive` and `rigid` on [`KltConfig`], `klt/relocate.rs` for objects that leave too fast
//! for any of their points to stay tracked, and `klt/anchor.rs` for points found again from
//! the live points they moved with since the query frame).
//!
//! Unlike OpenCV, window samples that fall outside the frame (in either image) are left out of
//! every sum instead of reading a replicated/reflected border, so points near the edge are
//! not pulled by a border that does not move with the scene (on 224-px test sequences: median
//! error 0.018 px vs OpenCV's 0.026 px for the outer ring of a 20 x 20 grid, p90 0.05 vs 0.20).
//! Elsewhere the results match `calcOpticalFlowPyrLK` (winSize 15, maxLevel 2, the same
//! criteria) to about 0.005 px.
//!
//! Speed: the inner loops are specialised for the padded window width and, where the CPU has
//! AVX2, also compiled for it (no FMA, so both builds give identical bits); one thread tracks
//! 400 points on 224 x 224 frames with the forward–backward pass at about 550 frame pairs/s
//! (AVX2) / 450 (portable) on a 2-core Xeon, vs 180 for OpenCV 5.1 on one thread.
//!
//! Coordinates: public positions have pixel centres at `+0.5`; internally level `l` uses
//! index coordinates (pixel centres at integers) scaled by `2^-l`, which is exact for
//! `pyrDown`'s decimation.

use std::rc::Rc;
use std::time::Instant;

use serde::Serialize;

use crate::rigid::Rigid;
use crate::tracks::{check_input, grid_queries, Tracker, Tracks};
use crate::{synth, TrackError};

mod anchor;
mod relocate;

/// Settings of the KLT tracker; [`KltConfig::default`] is the paper-scale setting.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KltConfig {
    /// Pyramid levels including full resolution (default 3: 224, 112, 56 px for 224-px
    /// frames; OpenCV's `maxLevel = 2`). Coarser levels are only built while they stay larger
    /// than the window, as OpenCV does.
    pub levels: usize,
    /// Side of the square integration window in pixels, odd (default 15).
    pub window: usize,
    /// Maximum Newton iterations per level (default 20).
    pub iterations: usize,
    /// Stop iterating when the update is at most this many pixels (default 0.01).
    pub epsilon: f32,
    /// Forward–backward round-trip error (px) at or above which a point is lost (default 1.0).
    pub fb_threshold: f32,
    /// Minimum eigenvalue of the structure tensor divided by the window area, in OpenCV's
    /// units (grey levels 0–255, `G / 1024`, as `minEigThreshold`), below which a point is
    /// lost (default 1e-4: an rms gradient of about 0.32 grey levels per pixel along the
    /// weakest direction).
    pub min_eig: f32,
    /// Optional appearance test: the largest mean absolute grey-level difference (0–255)
    /// between a point's window in frame `t` and its match in frame `t+1` (OpenCV's `err`
    /// output); a worse match is lost. Default `f32::INFINITY`: off, as OpenCV. It catches
    /// some of what the forward–backward test cannot (a point that sticks to the static edge
    /// of an occluder moves consistently both ways but no longer matches), at the price of
    /// losing deforming points: on 5°/frame rotation a threshold of 4 loses 5% more points,
    /// 3 loses half.
    pub max_residual: f32,
    /// Carry lost points along with their live neighbours (default on). Lucas–Kanade alone
    /// keeps a lost point where it was lost, forever; objects in rearrangement videos are
    /// briefly covered by the hand or gripper and move on, so a lost point is moved by the
    /// median motion of the live points within `recover_radius` px (of the 8 nearest live
    /// points when none is that near).
    pub recover: bool,
    /// Look for lost points again (default on). An object point is lost when the hand or
    /// gripper covers it, or when the window around it changes too much (an edge of the
    /// gripper arriving), and shows again later; every frame, each lost point is tracked by
    /// Lucas–Kanade from its last sighting (that frame's pyramid, kept for up to
    /// `revive_frames` frames) to the current frame, starting at its carried position, and
    /// is visible again when that match passes the forward–backward test, lands within
    /// `revive_radius` px of the carried position and its 7×7 patch correlates (NCC) with
    /// the sighting's at `recover_ncc` or better.
    pub revive: bool,
    /// Neighbourhood radius (px) for carrying lost points (default 24).
    pub recover_radius: f32,
    /// Normalised cross-correlation needed to revive a lost point (default 0.8; see `revive`).
    pub recover_ncc: f32,
    /// How far (px) a revived point may be from where it was carried (default 8).
    pub revive_radius: f32,

    /// How many frames a lost point's last sighting is kept for revival (default 60: six
    /// seconds at 10 Hz; each kept frame holds one pyramid, about 1 MB at 224×224).
    pub revive_frames: usize,
    /// Carry lost points rigidly (default on). When a point is lost, the live points within
    /// [`COMPANION_RADIUS`] px that kept their distance to it throughout (so lie on the same
    /// rigid thing) become its companions, weighted by how alike their colour is. Each frame
    /// the rotation and translation most of its live companions agree on
    /// ([`Rigid::consensus`]) carries it, replacing the median shift of `recover`; and where
    /// the Lucas–Kanade revival fails, the point is also looked for with its last-seen patch
    /// turned by that rotation (a turned object defeats a translation-only window). Every
    /// frame, groups of points lost together are also searched for over the whole
    /// frame (see `klt::relocate`), for objects carried off too fast for any point on them
    /// to stay tracked; and every lost point is anchored on the live points that kept their
    /// query-frame distance to it (see `klt::anchor`): the motion they agree on since the
    /// query frame carries it, and its query-frame patch, turned by that motion, finds it
    /// again where it shows (the points of a crate turned under the gripper, of a plate
    /// the arm swept over). A tracked point that stops looking like its last good patch and then
    /// moves more than `DRAG_LIMIT` (3 px) from it is lost: it is being dragged by what covers
    /// it. The patch references, companions and searches need `revive`; the
    /// rigid carry also needs `recover`.
    pub rigid: bool,
}

impl Default for KltConfig {
    fn default() -> Self {
        KltConfig {
            levels: 3,
            window: 15,
            iterations: 20,
            epsilon: 0.01,
            fb_threshold: 1.0,
            min_eig: 1e-4,
            max_residual: f32::INFINITY,
            recover: true,
            revive: true,
            recover_radius: 24.0,
            recover_ncc: 0.8,
            revive_radius: 8.0,
            revive_frames: 60,
            rigid: true,
        }
    }
}

impl KltConfig {
    /// Checks that every value is in range.
    pub fn validate(&self) -> Result<(), TrackError> {
        let bad = |m: String| Err(TrackError::InvalidConfig(m));
        if !(1..=8).contains(&self.levels) {
            return bad(format!("levels = {} (must be 1..=8)", self.levels));
        }
        if self.window < 3 || self.window > 63 || self.window % 2 == 0 {
            return bad(format!("window = {} (must be odd, 3..=63)", self.window));
        }

        if self.iterations == 0 {
            return bad("iterations = 0 (must be at least 1)".into());
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0) {
            return bad(format!(
                "epsilon = {} (must be finite and > 0)",
                self.epsilon
            ));
        }
        if !(self.fb_threshold.is_finite() && self.fb_threshold > 0.0) {
            return bad(format!(
                "fb_threshold = {} (must be finite and > 0)",
                self.fb_threshold
            ));
        }
        if !(self.min_eig.is_finite() && self.min_eig >= 0.0) {
            return bad(format!(
                "min_eig = {} (must be finite and >= 0)",
                self.min_eig
            ));
        }
        if self.max_residual.is_nan() || self.max_residual <= 0.0 {
            return bad(format!(
                "max_residual = {} (must be > 0; infinity disables the test)",
                self.max_residual
            ));
        }
        if !(self.recover_radius.is_finite() && self.recover_radius > 0.0) {
            return bad(format!(
                "recover_radius = {} (must be finite and > 0)",
                self.recover_radius
            ));
        }
        if !(self.revive_radius.is_finite() && self.revive_radius > 0.0) {
            return bad(format!(
                "revive_radius = {} (must be finite and > 0)",
                self.revive_radius
            ));
        }
        if !(-1.0..=1.0).contains(&self.recover_ncc) {
            return bad(format!(
                "recover_ncc = {} (must be in -1..=1)",
                self.recover_ncc
            ));
        }
        Ok(())
    }
}

/// Why the KLT tracker lost a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum LossReason {
    /// The structure tensor's minimum eigenvalue was below `min_eig` (textureless window),
    /// in the forward or the backward pass.
    MinEigenvalue,
    /// The window left the (padded) frame during the search.
    OutOfBounds,
    /// The tracked position lies outside the frame.
    LeftImage,
    /// The forward–backward round trip missed by `fb_threshold` px or more.
    ForwardBackward,
    /// The forward match's mean absolute difference exceeded `max_residual`.
    Residual,
    /// It no longer looks like its reference patch and has moved more than 3 px from where
    /// it last did: whatever covers it is carrying it (only with [`KltConfig::rigid`]).
    Dragged,
}

/// When and why a point was lost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Loss {
    /// First frame in which the point is invisible.
    pub frame: usize,
    /// Why.
    pub reason: LossReason,
}

/// Window rows are padded to a multiple of this many pixels; the inner loops are
/// specialised for each padded width (8, 16, …, 64).
const LANES: usize = 8;

/// One pyramid level: image and gradients, each `(h + 2 pad) x stride` with a replicated
/// border of `pad` pixels (gradients are zero on the outermost ring).
#[derive(Debug, Default, Clone)]
struct Level {
    w: usize,
    h: usize,
    pad: usize,
    stride: usize,
    img: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

impl Level {
    fn reshape(&mut self, w: usize, h: usize, pad: usize) {
        if (self.w, self.h, self.pad) != (w, h, pad) {
            let stride = w + 2 * pad;
            let n = stride * (h + 2 * pad);
            *self = Level {
                w,
                h,
                pad,
                stride,
                img: vec![0.0; n],
                gx: vec![0.0; n],
                gy: vec![0.0; n],
            };
        }
    }

    /// Index of interior pixel `(x, y)` (may be negative down to `-pad`).
    #[inline]
    fn idx(&self, x: isize, y: isize) -> usize {
        ((y + self.pad as isize) as usize) * self.stride + (x + self.pad as isize) as usize
    }

    /// Replicates the interior's edge pixels into the border.
    fn fill_border(&mut self) {
        let (w, h, p, s) = (self.w, self.h, self.pad, self.stride);
        for y in p..p + h {
            let row = &mut self.img[y * s..(y + 1) * s];
            let (l, r) = (row[p], row[p + w - 1]);
            row[..p].fill(l);
            row[p + w..].fill(r);
        }
        for y in 0..p {
            self.img.copy_within(p * s..(p + 1) * s, y * s);
        }
        for y in p + h..h + 2 * p {
            self.img.copy_within((p + h - 1) * s..(p + h) * s, y * s);
        }
    }

    /// Scharr gradients, normalised to grey levels per pixel (`/ 32`), over the padded image
    /// except its outermost ring.
    fn gradients(&mut self) {
        let s = self.stride;
        let rows = self.h + 2 * self.pad;
        const K: f32 = 1.0 / 32.0;
        for y in 1..rows - 1 {
            let up = &self.img[(y - 1) * s..y * s];
            let mid = &self.img[y * s..(y + 1) * s];
            let dn = &self.img[(y + 1) * s..(y + 2) * s];
            let gx = &mut self.gx[y * s + 1..(y + 1) * s - 1];
            let gy = &mut self.gy[y * s + 1..(y + 1) * s - 1];
            for x in 0..s - 2 {
                // x here is the column left of the centre (centre = x + 1).
                let dx = 3.0 * (up[x + 2] - up[x])
                    + 10.0 * (mid[x + 2] - mid[x])
                    + 3.0 * (dn[x + 2] - dn[x]);
                let dy = 3.0 * (dn[x] - up[x])
                    + 10.0 * (dn[x + 1] - up[x + 1])
                    + 3.0 * (dn[x + 2] - up[x + 2]);
                gx[x] = dx * K;
                gy[x] = dy * K;
            }
        }
    }
}

/// An image pyramid with gradients, built once per frame and reused across frames.
#[derive(Debug, Default, Clone)]
struct Pyramid {
    levels: Vec<Level>,
    tmp: Vec<f32>,
}

impl Pyramid {
    fn build(&mut self, rgb: &[u8], w: usize, h: usize, levels: usize, pad: usize) {
        self.levels.resize_with(levels, Level::default);
        let (mut lw, mut lh) = (w, h);
        for l in 0..levels {
            self.levels[l].reshape(lw, lh, pad);
            lw = lw.div_ceil(2);
            lh = lh.div_ceil(2);
        }
        let l0 = &mut self.levels[0];
        for y in 0..h {
            let o = l0.idx(0, y as isize);
            let row = &mut l0.img[o..o + w];
            let src = &rgb[y * w * 3..(y + 1) * w * 3];
            for (d, px) in row.iter_mut().zip(src.chunks_exact(3)) {
                *d = 0.299 * px[0] as f32 + 0.587 * px[1] as f32 + 0.114 * px[2] as f32;
            }
        }
        l0.fill_border();
        for l in 1..levels {
            let (a, b) = self.levels.split_at_mut(l);
            pyr_down(&a[l - 1], &mut b[0], &mut self.tmp);
            b[0].fill_border();
        }
        for lv in &mut self.levels {
            lv.gradients();
        }
    }
}

/// `dst = decimate(blur(src))`: `dst(x, y) = Σ k_i k_j src(2x + j - 2, 2y + i - 2)` with
/// `k = [1 4 6 4 1] / 16`, reading `src`'s replicated border beyond its edges.
fn pyr_down(src: &Level, dst: &mut Level, tmp: &mut Vec<f32>) {
    const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
    let ncols = 2 * dst.w + 3; // src columns -2 ..= 2 (dw - 1) + 2
    tmp.resize(ncols, 0.0);
    for y in 0..dst.h {
        let sy = 2 * y as isize;
        let rows: [&[f32]; 5] = std::array::from_fn(|i| {
            let o = src.idx(-2, sy + i as isize - 2);
            &src.img[o..o + ncols]
        });
        for (c, t) in tmp.iter_mut().enumerate() {
            *t = K[0] * rows[0][c]
                + K[1] * rows[1][c]
                + K[2] * rows[2][c]
                + K[3] * rows[3][c]
                + K[4] * rows[4][c];
        }
        let o = dst.idx(0, y as isize);
        let out = &mut dst.img[o..o + dst.w];
        for (x, d) in out.iter_mut().enumerate() {
            let t = &tmp[2 * x..2 * x + 5];
            *d = K[0] * t[0] + K[1] * t[1] + K[2] * t[2] + K[3] * t[3] + K[4] * t[4];
        }
    }
}

/// Per-point scratch: the template window, `win` rows of `wpad` pixels (`win` rounded up to
/// [`LANES`]); columns at or beyond `win` have zero gradient so they drop out of every sum.
#[derive(Debug, Clone)]
struct Window {
    win: usize,
    wpad: usize,
    ti: Vec<f32>,
    tx: Vec<f32>,
    ty: Vec<f32>,
}

impl Window {
    fn new(win: usize) -> Self {
        let wpad = win.div_ceil(LANES) * LANES;
        Window {
            win,
            wpad,
            ti: vec![0.0; win * wpad],
            tx: vec![0.0; win * wpad],
            ty: vec![0.0; win * wpad],
        }
    }
}

/// Fixed numerical parameters of one `track` call.
#[derive(Debug, Clone, Copy)]
struct Params {
    iterations: usize,
    eps2: f32,
    min_eig: f32,
    fb2: f32,
    max_residual: f32,
}

#[inline(always)]
fn row<const N: usize>(s: &[f32], o: usize) -> &[f32; N] {
    s[o..o + N].try_into().unwrap()
}

#[inline(always)]
fn row_mut<const N: usize>(s: &mut [f32], o: usize) -> &mut [f32; N] {
    (&mut s[o..o + N]).try_into().unwrap()
}

/// Sum of the lanes in a fixed order (so every build gives the same bits).
#[inline(always)]
fn lane_sum<const N: usize>(a: &[f32; N]) -> f32 {
    let mut t = 0.0;
    for k in (0..N).step_by(LANES) {
        t += ((a[k] + a[k + 4]) + (a[k + 1] + a[k + 5]))
            + ((a[k + 2] + a[k + 6]) + (a[k + 3] + a[k + 7]));
    }
    t
}

/// `floor` as an integer without a libm call (saturating for huge values).
#[inline(always)]
fn floor_i(x: f32) -> isize {
    let i = x as isize;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// A window placed in a level: where its top-left sample starts, its bilinear weights, and
/// whether all its samples lie inside the frame.
#[derive(Debug, Clone, Copy)]
struct Loc {
    base: usize,
    w: [f32; 4],
    /// Top-left sample position (index coordinates).
    x0: f32,
    y0: f32,
    inside: bool,
}

/// Is a sample at index coordinate `x` inside a frame of `n` pixels (`[-0.5, n - 0.5]`)?
#[inline(always)]
fn in_frame(x: f32, n: usize) -> bool {
    x >= -0.5 && x <= n as f32 - 0.5
}

/// Places a `win`-row window of `n`-pixel rows with top-left sample `tl`; `None` when it
/// does not fit in the padded level.
#[inline(always)]
fn locate(lv: &Level, tl: [f32; 2], win: usize, n: usize) -> Option<Loc> {
    if !(tl[0].is_finite() && tl[1].is_finite()) {
        return None;
    }
    let (ix, iy) = (floor_i(tl[0]), floor_i(tl[1]));
    let p = lv.pad as isize;
    if ix < -p
        || iy < -p
        || ix + n as isize > (lv.w + lv.pad) as isize - 1
        || iy + win as isize > (lv.h + lv.pad) as isize - 1
    {
        return None;
    }
    let (a, b) = (tl[0] - ix as f32, tl[1] - iy as f32);
    let w = [(1.0 - a) * (1.0 - b), a * (1.0 - b), (1.0 - a) * b, a * b];
    let last = (win - 1) as f32;
    let inside = in_frame(tl[0], lv.w)
        && in_frame(tl[0] + last, lv.w)
        && in_frame(tl[1], lv.h)
        && in_frame(tl[1] + last, lv.h);
    Some(Loc {
        base: lv.idx(ix, iy),
        w,
        x0: tl[0],
        y0: tl[1],
        inside,
    })
}

/// 1 for the window columns whose samples are inside the frame (and `< win`), else 0.
#[inline(always)]
fn col_mask<const N: usize>(lv: &Level, loc: &Loc, win: usize) -> [f32; N] {
    let mut m = [0.0f32; N];
    for (c, v) in m.iter_mut().enumerate() {
        if c < win && (loc.inside || in_frame(loc.x0 + c as f32, lv.w)) {
            *v = 1.0;
        }
    }
    m
}

/// Bilinear samples of one window row from image rows `o` and `o + stride`.
#[inline(always)]
fn bilerp_row<const N: usize>(img: &[f32], o: usize, s: usize, w: &[f32; 4]) -> [f32; N] {
    let (a0, a1) = (row::<N>(img, o), row::<N>(img, o + 1));
    let (b0, b1) = (row::<N>(img, o + s), row::<N>(img, o + s + 1));
    let mut out = [0.0f32; N];
    for c in 0..N {
        out[c] = w[0] * a0[c] + w[1] * a1[c] + w[2] * b0[c] + w[3] * b1[c];
    }
    out
}

/// Samples the template (image and gradients) into `wb`; returns `[G11, G12, G22]`.
/// Samples outside the frame get zero gradient, so they count in no sum.
#[inline(always)]
fn template<const N: usize>(lv: &Level, loc: &Loc, wb: &mut Window) -> [f32; 3] {
    let (s, win) = (lv.stride, wb.win);
    let m = col_mask::<N>(lv, loc, win);
    let (mut a11, mut a12, mut a22) = ([0.0f32; N], [0.0f32; N], [0.0f32; N]);
    for r in 0..win {
        let o = loc.base + r * s;
        let ro = r * N;
        *row_mut::<N>(&mut wb.ti, ro) = bilerp_row::<N>(&lv.img, o, s, &loc.w);
        let (tx, ty) = (row_mut::<N>(&mut wb.tx, ro), row_mut::<N>(&mut wb.ty, ro));
        if !(loc.inside || in_frame(loc.y0 + r as f32, lv.h)) {
            *tx = [0.0; N];
            *ty = [0.0; N];
            continue;
        }
        let vx = bilerp_row::<N>(&lv.gx, o, s, &loc.w);
        let vy = bilerp_row::<N>(&lv.gy, o, s, &loc.w);
        for c in 0..N {
            let (x, y) = (vx[c] * m[c], vy[c] * m[c]);
            tx[c] = x;
            ty[c] = y;
            a11[c] += x * x;
            a12[c] += x * y;
            a22[c] += y * y;
        }
    }
    [lane_sum(&a11), lane_sum(&a12), lane_sum(&a22)]
}

/// `b = Σ (J - I) ∇I` over the window of `lv` at `loc`, leaving out samples of `J` outside
/// the frame; also `Σ |J - I|` and the number of samples summed.
#[inline(always)]
fn mismatch<const N: usize>(lv: &Level, loc: &Loc, wb: &Window) -> [f32; 4] {
    let (s, win) = (lv.stride, wb.win);
    let (mut b1, mut b2, mut sad) = ([0.0f32; N], [0.0f32; N], [0.0f32; N]);
    let mut count = (win * win) as f32;
    if loc.inside {
        for r in 0..win {
            let vj = bilerp_row::<N>(&lv.img, loc.base + r * s, s, &loc.w);
            let ro = r * N;
            let (ti, tx, ty) = (
                row::<N>(&wb.ti, ro),
                row::<N>(&wb.tx, ro),
                row::<N>(&wb.ty, ro),
            );
            for c in 0..N {
                let d = vj[c] - ti[c];
                b1[c] += d * tx[c];
                b2[c] += d * ty[c];
                // Padding columns (c >= win) have zero gradient but a real mismatch.
                sad[c] += if c < win { d.abs() } else { 0.0 };
            }
        }
    } else {
        let m = col_mask::<N>(lv, loc, win);
        let cols: f32 = m.iter().sum();
        count = 0.0;
        for r in 0..win {
            if !in_frame(loc.y0 + r as f32, lv.h) {
                continue;
            }
            count += cols;
            let vj = bilerp_row::<N>(&lv.img, loc.base + r * s, s, &loc.w);
            let ro = r * N;
            let (ti, tx, ty) = (
                row::<N>(&wb.ti, ro),
                row::<N>(&wb.tx, ro),
                row::<N>(&wb.ty, ro),
            );
            for c in 0..N {
                let d = (vj[c] - ti[c]) * m[c];
                b1[c] += d * tx[c];
                b2[c] += d * ty[c];
                sad[c] += d.abs();
            }
        }
    }
    [lane_sum(&b1), lane_sum(&b2), lane_sum(&sad), count]
}

/// Tracks `p` (level-0 index coordinates) from pyramid `a` to pyramid `b`, starting the
/// search at `guess`. Returns the position and the mean absolute difference at the last
/// full-resolution iteration.
#[inline(always)]
fn track_point<const N: usize>(
    prm: &Params,
    a: &Pyramid,
    b: &Pyramid,
    p: [f32; 2],
    guess: [f32; 2],
    wb: &mut Window,
) -> Result<([f32; 2], f32), LossReason> {
    let nlev = a.levels.len();
    let win = wb.win;
    let hw = (win - 1) as f32 / 2.0;
    // OpenCV's units for the eigenvalue test: G / 1024, per window pixel.
    let eig_scale = 1.0 / (1024.0 * (win * win) as f32);
    let mut next = [0.0f32; 2];
    let mut residual = 0.0f32;
    for l in (0..nlev).rev() {
        let sc = 1.0 / (1u32 << l) as f32;
        next = if l == nlev - 1 {
            [guess[0] * sc, guess[1] * sc]
        } else {
            [next[0] * 2.0, next[1] * 2.0]
        };
        let (la, lb) = (&a.levels[l], &b.levels[l]);
        let Some(loc) = locate(la, [p[0] * sc - hw, p[1] * sc - hw], win, N) else {
            if l == 0 {
                return Err(LossReason::OutOfBounds);
            }
            continue;
        };
        let [g11, g12, g22] = template::<N>(la, &loc, wb);
        let det = g11 * g22 - g12 * g12;
        let min_eig =
            (g11 + g22 - ((g11 - g22) * (g11 - g22) + 4.0 * g12 * g12).sqrt()) * 0.5 * eig_scale;
        if min_eig < prm.min_eig || det * (1.0 / (1024.0 * 1024.0)) < f32::EPSILON {
            if l == 0 {
                return Err(LossReason::MinEigenvalue);
            }
            continue;
        }
        let inv = 1.0 / det;
        let mut prev_delta = [0.0f32; 2];
        for it in 0..prm.iterations {
            let Some(loc) = locate(lb, [next[0] - hw, next[1] - hw], win, N) else {
                if l == 0 {
                    return Err(LossReason::OutOfBounds);
                }
                break;
            };
            let [b1, b2, sad, count] = mismatch::<N>(lb, &loc, wb);
            residual = sad / count.max(1.0);
            let delta = [(g12 * b2 - g22 * b1) * inv, (g12 * b1 - g11 * b2) * inv];
            next[0] += delta[0];
            next[1] += delta[1];
            if delta[0] * delta[0] + delta[1] * delta[1] <= prm.eps2 {
                break;
            }
            if it > 0
                && (delta[0] + prev_delta[0]).abs() < 0.01
                && (delta[1] + prev_delta[1]).abs() < 0.01
            {
                next[0] -= delta[0] * 0.5;
                next[1] -= delta[1] * 0.5;
                break;
            }
            prev_delta = delta;
        }
    }
    Ok((next, residual))
}

/// What one frame pair works on: the two pyramids and the per-point state.
struct Pair<'a> {
    a: &'a Pyramid,
    b: &'a Pyramid,
    pts: &'a mut [[f32; 2]],
    alive: &'a mut [bool],
    losses: &'a mut [Option<Loss>],
    frame: usize,
}

/// One frame pair for all live points: forward, inside-frame check, backward, round trip.
/// `pts` are level-0 index coordinates.
#[inline(always)]
fn track_pair_impl<const N: usize>(prm: &Params, job: Pair<'_>, wb: &mut Window) {
    let Pair {
        a,
        b,
        pts,
        alive,
        losses,
        frame,
    } = job;
    let (w, h) = (a.levels[0].w as f32, a.levels[0].h as f32);
    for i in 0..pts.len() {
        if !alive[i] {
            continue;
        }
        let p0 = pts[i];
        // No closures here: they would not inherit the caller's target features.
        let res = match track_point::<N>(prm, a, b, p0, p0, wb) {
            Err(r) => Err(r),
            Ok((p1, residual)) => {
                let (x, y) = (p1[0] + 0.5, p1[1] + 0.5);
                if !(x >= 0.0 && x < w && y >= 0.0 && y < h) {
                    Err(LossReason::LeftImage)
                } else if residual > prm.max_residual {
                    Err(LossReason::Residual)
                } else {
                    match track_point::<N>(prm, b, a, p1, p1, wb) {
                        Err(r) => Err(r),
                        Ok((back, _)) => {
                            let (ex, ey) = (back[0] - p0[0], back[1] - p0[1]);
                            if ex * ex + ey * ey >= prm.fb2 {
                                Err(LossReason::ForwardBackward)
                            } else {
                                Ok(p1)
                            }
                        }
                    }
                }
            }
        };
        match res {
            Ok(p1) => pts[i] = p1,
            Err(reason) => {
                alive[i] = false;
                losses[i] = Some(Loss { frame, reason });
            }
        }
    }
}

/// The same code compiled for AVX2 (wider vectors; no FMA, so results are bit-identical to
/// the portable build).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn track_pair_avx2<const N: usize>(prm: &Params, job: Pair<'_>, wb: &mut Window) {
    track_pair_impl::<N>(prm, job, wb)
}

/// Runs one pair with the inner loops specialised for `N`-pixel window rows.
fn track_pair_n<const N: usize>(simd: bool, prm: &Params, job: Pair<'_>, wb: &mut Window) {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is only true when the CPU reports AVX2 (see `simd_available`).
        unsafe { track_pair_avx2::<N>(prm, job, wb) };
        return;
    }
    let _ = simd;
    track_pair_impl::<N>(prm, job, wb)
}

/// Runs one pair, dispatching on the padded window width.
fn track_pair(simd: bool, prm: &Params, job: Pair<'_>, wb: &mut Window) {
    match wb.wpad {
        8 => track_pair_n::<8>(simd, prm, job, wb),
        16 => track_pair_n::<16>(simd, prm, job, wb),
        24 => track_pair_n::<24>(simd, prm, job, wb),
        32 => track_pair_n::<32>(simd, prm, job, wb),
        40 => track_pair_n::<40>(simd, prm, job, wb),
        48 => track_pair_n::<48>(simd, prm, job, wb),
        56 => track_pair_n::<56>(simd, prm, job, wb),
        64 => track_pair_n::<64>(simd, prm, job, wb),
        n => unreachable!("window rows of {n} px (validate() allows windows up to 63)"),
    }
}

/// The pyramidal Lucas–Kanade tracker. Reuses its pyramids and scratch buffers across calls;
/// single-threaded and deterministic.
#[derive(Debug, Clone)]
pub struct KltTracker {
    config: KltConfig,
    prev: Pyramid,
    next: Pyramid,
    window: Window,
    simd: bool,
}

impl Default for KltTracker {
    fn default() -> Self {
        KltTracker::new(KltConfig::default()).expect("default KLT config is valid")
    }
}

impl KltTracker {
    /// A tracker with `config`, validated.
    pub fn new(config: KltConfig) -> Result<Self, TrackError> {
        config.validate()?;
        let window = Window::new(config.window);
        Ok(KltTracker {
            config,
            prev: Pyramid::default(),
            next: Pyramid::default(),
            window,
            simd: simd_available(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &KltConfig {
        &self.config
    }

    /// Uses (`true`, where the CPU has it) or avoids the AVX2 build of the inner loops. Both
    /// give bit-identical results; this exists for testing and benchmarking.
    pub fn set_simd(&mut self, on: bool) {
        self.simd = on && simd_available();
    }

    /// Pyramid levels actually used for `width x height` frames: up to `config.levels`,
    /// adding a coarser level only while it stays larger than the window (as OpenCV).
    pub fn effective_levels(&self, width: usize, height: usize) -> usize {
        let (mut w, mut h, mut n) = (width, height, 1);
        while n < self.config.levels {
            (w, h) = (w.div_ceil(2), h.div_ceil(2));
            if w <= self.config.window || h <= self.config.window {
                break;
            }
            n += 1;
        }
        n
    }

    /// [`Tracker::track`], also returning for each point when and why it was lost (`None`:
    /// visible to the end).
    pub fn track_with_losses(
        &mut self,
        frames: &[&[u8]],
        width: usize,
        height: usize,
        queries: &[[f32; 2]],
    ) -> Result<(Tracks, Vec<Option<Loss>>), TrackError> {
        check_input(frames, width, height, queries)?;
        let n = queries.len();
        let levels = self.effective_levels(width, height);
        let pad = self.window.wpad + 2;
        let prm = Params {
            iterations: self.config.iterations,
            eps2: self.config.epsilon * self.config.epsilon,
            min_eig: self.config.min_eig,
            fb2: self.config.fb_threshold * self.config.fb_threshold,
            max_residual: self.config.max_residual,
        };
        let mut xy = Vec::with_capacity(frames.len() * n);
        let mut visible = Vec::with_capacity(frames.len() * n);
        xy.extend_from_slice(queries);
        visible.resize(n, true);
        let mut pts: Vec<[f32; 2]> = queries.iter().map(|q| [q[0] - 0.5, q[1] - 0.5]).collect();
        let mut alive = vec![true; n];
        let mut losses = vec![None; n];
        self.prev.build(frames[0], width, height, levels, pad);
        let mut sightings: Vec<Option<Sighting>> = (0..n).map(|_| None).collect();
        let mut references: Vec<Reference> = pts
            .iter()
            .map(|&p| Reference {
                frame: 0,
                at: p,
                patch: Patch::at(&self.prev.levels[0], p),
                pyramid: None,
            })
            .collect();
        let mut before = pts.clone();
        let mut was_alive = alive.clone();
        let mut after_pair = alive.clone();
        let first = self.config.rigid.then(|| Rc::new(self.prev.clone()));
        let q0: Vec<[f32; 2]> = pts.clone();
        let neighbours = if self.config.rigid {
            anchor::query_neighbours(&q0)
        } else {
            Vec::new()
        };
        let mut dragged: Vec<usize> = Vec::new();
        for (t, frame) in frames.iter().enumerate().skip(1) {
            self.next.build(frame, width, height, levels, pad);
            before.copy_from_slice(&pts);
            was_alive.copy_from_slice(&alive);
            let job = Pair {
                a: &self.prev,
                b: &self.next,
                pts: &mut pts,
                alive: &mut alive,
                losses: &mut losses,
                frame: t,
            };
            track_pair(self.simd, &prm, job, &mut self.window);
            if self.config.revive {
                // The previous frame's pyramid, copied once and shared, for the points whose
                // reference or sighting it becomes.
                let mut shared: Option<Rc<Pyramid>> = None;
                let mut prev_pyramid =
                    |prev: &Pyramid| shared.get_or_insert_with(|| Rc::new(prev.clone())).clone();
                if self.config.rigid {
                    for i in (0..n).filter(|&i| alive[i]) {
                        let r = &mut references[i];
                        let now = Patch::at(&self.next.levels[0], pts[i]);
                        if r.patch.ncc(&now) >= REFERENCE_NCC {
                            *r = Reference {
                                frame: t,
                                at: pts[i],
                                patch: now,
                                pyramid: None,
                            };
                        } else {
                            if r.pyramid.is_none() {
                                // Frozen at the previous frame: keep its pyramid.
                                r.pyramid = Some(prev_pyramid(&self.prev));
                            }
                            // Not looking like itself and moved off since: whatever covers
                            // it is carrying it.
                            let (ex, ey) = (pts[i][0] - r.at[0], pts[i][1] - r.at[1]);
                            if ex * ex + ey * ey > DRAG_LIMIT * DRAG_LIMIT {
                                dragged.push(i);
                            }
                        }
                    }
                }
                for &i in &dragged {
                    alive[i] = false;
                    losses[i] = Some(Loss {
                        frame: t,
                        reason: LossReason::Dragged,
                    });
                }
                dragged.clear();
                // Points lost in this pair were last seen as they should look at their
                // reference (the previous frame unless something covered them first).
                for i in (0..n).filter(|&i| was_alive[i] && !alive[i]) {
                    let r = &references[i];
                    let (pyramid, at, seen) = if self.config.rigid {
                        let pyramid = match &r.pyramid {
                            Some(p) => p.clone(),
                            None => prev_pyramid(&self.prev),
                        };
                        (pyramid, r.at, r.frame)
                    } else {
                        (prev_pyramid(&self.prev), before[i], t - 1)
                    };
                    let companions = if self.config.rigid {
                        let row = &xy[seen * n..(seen + 1) * n];
                        let at_seen: Vec<[f32; 2]> =
                            row.iter().map(|p| [p[0] - 0.5, p[1] - 0.5]).collect();
                        let history = History {
                            xy: &xy[..(seen + 1) * n],
                            visible: &visible[..(seen + 1) * n],
                            points: n,
                        };
                        let alive_seen = &visible[seen * n..(seen + 1) * n];
                        companions_of(i, &at_seen, alive_seen, &history, frames[seen], width)
                    } else {
                        Vec::new()
                    };
                    sightings[i] = Some(Sighting {
                        patch: Patch::at(&pyramid.levels[0], at),
                        pyramid,
                        at,
                        frame: seen,
                        companions,
                        motion: None,
                    });
                }
            }
            if self.config.recover {
                carry_lost(
                    &self.config,
                    &self.next.levels[0],
                    &before,
                    &mut pts,
                    &alive,
                );
            }
            if self.config.rigid && self.config.recover {
                carry_rigid(&self.next.levels[0], &mut pts, &alive, &mut sightings);
            }
            if self.config.revive {
                after_pair.copy_from_slice(&alive);
                let job = Revival {
                    b: &self.next,
                    pts: &mut pts,
                    alive: &mut alive,
                    sightings: &mut sightings,
                    frame: t,
                };
                revive_lost(&self.config, &prm, job, &mut self.window);
                if let Some(first) = &first {
                    let lost: Vec<usize> = (0..n)
                        .filter(|&i| {
                            !alive[i]
                                && sightings[i]
                                    .as_ref()
                                    .is_some_and(|s| t - s.frame > RELOCATE_AFTER)
                        })
                        .collect();
                    let history = History {
                        xy: &xy,
                        visible: &visible,
                        points: n,
                    };
                    for group in relocate::lost_groups(&lost, &q0, &history) {
                        for (i, p) in relocate::relocate(
                            first,
                            &self.next,
                            &q0,
                            &group,
                            self.config.recover_ncc,
                        ) {
                            pts[i] = p;
                            alive[i] = true;
                            sightings[i] = None;
                        }
                    }
                }
                if let Some(first) = &first {
                    let job = anchor::Anchoring {
                        first,
                        now: &self.next,
                        q0: &q0,
                        neighbours: &neighbours,
                        history: History {
                            xy: &xy,
                            visible: &visible,
                            points: n,
                        },
                        carry: self.config.recover,
                    };
                    anchor::anchor_lost(
                        &job,
                        &mut pts,
                        &mut alive,
                        &mut sightings,
                        self.config.recover_ncc,
                    );
                }
                for i in (0..n).filter(|&i| alive[i] && !after_pair[i]) {
                    references[i] = Reference {
                        frame: t,
                        at: pts[i],
                        patch: Patch::at(&self.next.levels[0], pts[i]),
                        pyramid: None,
                    };
                }
            }
            xy.extend(pts.iter().map(|p| [p[0] + 0.5, p[1] + 0.5]));
            visible.extend_from_slice(&alive);
            std::mem::swap(&mut self.prev, &mut self.next);
        }
        let tracks = Tracks::new(frames.len(), n, xy, visible)?;
        Ok((tracks, losses))
    }
}

/// A 7×7 luma patch around a point (for re-identification), mean-free, with its norm.
#[derive(Debug, Clone, Copy)]
struct Patch {
    v: [f32; 49],
    mean: f32,
    norm: f32,
}

impl Patch {
    /// The patch of level-0 image `lv` centred on index coordinates `p` (nearest pixel,
    /// clamped into the frame).
    fn at(lv: &Level, p: [f32; 2]) -> Patch {
        let cx = (p[0].round() as isize).clamp(0, lv.w as isize - 1);
        let cy = (p[1].round() as isize).clamp(0, lv.h as isize - 1);
        let mut v = [0.0f32; 49];
        // The centre is clamped into the frame and the border is at least 3 px (the padding
        // exceeds half the window), so every row of the patch lies in the padded image.
        for (dy, out) in (-3..=3isize).zip(v.chunks_exact_mut(7)) {
            let o = lv.idx(cx - 3, cy + dy);
            out.copy_from_slice(&lv.img[o..o + 7]);
        }
        let mean = v.iter().sum::<f32>() / 49.0;
        v.iter_mut().for_each(|x| *x -= mean);
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        Patch { v, mean, norm }
    }

    /// Normalised cross-correlation; two flat patches (no texture to compare) match when
    /// their brightness does, a flat and a textured one never.
    fn ncc(&self, other: &Patch) -> f32 {
        const FLAT: f32 = 7.0 * 2.0; // rms under 2 grey levels
        match (self.norm < FLAT, other.norm < FLAT) {
            (true, true) if (self.mean - other.mean).abs() < 4.0 => 1.0,
            (true, true) => 0.0,
            (false, false) => {
                let dot: f32 = self.v.iter().zip(&other.v).map(|(a, b)| a * b).sum();
                dot / (self.norm * other.norm)
            }
            _ => 0.0,
        }
    }
}

/// Live points whose motion carries a lost point that has none within `recover_radius`.
const CARRY_NEAREST: usize = 8;

/// Carry each lost point by the median motion of the live points near it (see
/// [`KltConfig::recover`]), or of the [`CARRY_NEAREST`] nearest when none is that near.
/// `before` are the positions before this frame pair; `pts` the tracker's result, updated in
/// place for the lost points. (Carrying by the neighbours that moved with the point before it
/// was lost, and holding it still when none is left, was tried: mean error 11.2 → 8.9 px but
/// median 0.13 → 0.20 px, F1 0.76 → 0.75, KLT splitting 0.63 → 0.54.)
fn carry_lost(
    cfg: &KltConfig,
    lv: &Level,
    before: &[[f32; 2]],
    pts: &mut [[f32; 2]],
    alive: &[bool],
) {
    let r2 = cfg.recover_radius * cfg.recover_radius;
    let live: Vec<usize> = (0..pts.len()).filter(|&i| alive[i]).collect();
    let (mut dx, mut dy) = (Vec::new(), Vec::new());
    for i in (0..pts.len()).filter(|&i| !alive[i]) {
        dx.clear();
        dy.clear();
        for &j in &live {
            let (ex, ey) = (before[j][0] - before[i][0], before[j][1] - before[i][1]);
            if ex * ex + ey * ey <= r2 {
                dx.push(pts[j][0] - before[j][0]);
                dy.push(pts[j][1] - before[j][1]);
            }
        }
        if dx.is_empty() && !live.is_empty() {
            // Deep inside a covered region: the nearest live points' motion.
            let mut near: Vec<(f32, usize)> = live
                .iter()
                .map(|&j| {
                    let (ex, ey) = (before[j][0] - before[i][0], before[j][1] - before[i][1]);
                    (ex * ex + ey * ey, j)
                })
                .collect();
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            for &(_, j) in near.iter().take(CARRY_NEAREST) {
                dx.push(pts[j][0] - before[j][0]);
                dy.push(pts[j][1] - before[j][1]);
            }
        }
        let mut p = before[i];
        if !dx.is_empty() {
            dx.sort_by(f32::total_cmp);
            dy.sort_by(f32::total_cmp);
            p = [p[0] + dx[dx.len() / 2], p[1] + dy[dy.len() / 2]];
        }
        pts[i] = [
            p[0].clamp(-0.5, lv.w as f32 - 0.5),
            p[1].clamp(-0.5, lv.h as f32 - 0.5),
        ];
    }
}

/// Where a lost point was last seen: that frame's pyramid (shared by the points lost in the
/// same frame pair) and its position there (level-0 index coordinates).
struct Sighting {
    pyramid: Rc<Pyramid>,
    at: [f32; 2],
    frame: usize,
    /// Its 7×7 patch there, which a match must correlate with.
    patch: Patch,
    /// The points that moved rigidly with it (see [`KltConfig::rigid`]).
    companions: Vec<Companion>,
    /// The companions' motion since the sighting, as last estimated.
    motion: Option<Rigid>,
}

/// A point that moved rigidly with a lost one: its index, its position at the sighting
/// (level-0 index coordinates) and the weight of its vote.
#[derive(Debug, Clone, Copy)]
struct Companion {
    point: usize,
    at: [f32; 2],
    weight: f32,
}

/// How a point looked when last it looked like itself: the frame, its position there
/// (level-0 index coordinates) and 7×7 patch, and that frame's pyramid once it is older than
/// the previous frame (`None` while it is the previous frame, whose pyramid the tracker
/// still holds). It follows the point while each new patch correlates with it at
/// [`REFERENCE_NCC`] or better, and stays put while something covers the point, so that a
/// point the hand drags along before it is lost is looked for as it was, not as the hand.
struct Reference {
    frame: usize,
    at: [f32; 2],
    patch: Patch,
    pyramid: Option<Rc<Pyramid>>,
}

/// Frames a point must have been lost before its group is searched for, every frame from
/// then on (the revival from its sighting gets the first chance).
const RELOCATE_AFTER: usize = 2;

/// How far (px) a tracked point that does not look like its reference may have moved from it
/// before it counts as dragged by what covers it, and lost (on seeds 0–2 of `track eval`,
/// visibility F1 0.887 → 0.892 on average: 1.5–2 px and 4–12 px do less).
const DRAG_LIMIT: f32 = 3.0;

/// Patch correlation at which a tracked point still looks like its reference.
const REFERENCE_NCC: f32 = 0.6;

/// Live points within this distance (px) of a point when it is lost may become its
/// companions.
pub const COMPANION_RADIUS: f32 = 40.0;
/// How much (px) a companion's distance to the point may have varied while both were seen.
const RIGID_TOLERANCE: f32 = 1.0;
/// How far (px) a companion may lie from where a motion maps it and still vote for it.
const CONSENSUS_TOLERANCE: f32 = 1.0;
/// Most companions kept (the nearest), which bounds the quadratic consensus search.
const MAX_COMPANIONS: usize = 16;
/// Colour difference (RGB, 0–255 each) at which a companion's vote weighs half.
const COLOUR_HALF_WEIGHT: f32 = 20.0;

/// The positions (public coordinates, `+0.5`) and visibility recorded so far, frame-major.
struct History<'a> {
    xy: &'a [[f32; 2]],
    visible: &'a [bool],
    points: usize,
}

impl History<'_> {
    /// Frames recorded.
    fn frames(&self) -> usize {
        self.xy.len() / self.points.max(1)
    }

    /// Distance between points `i` and `j` in frame `f`.
    fn distance(&self, f: usize, i: usize, j: usize) -> f32 {
        let n = self.points;
        let (a, b) = (self.xy[f * n + i], self.xy[f * n + j]);
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    /// Did `i` and `j` stay `reference` px apart, within `tolerance`, in every recorded frame
    /// in which both were seen (so lie on one rigid thing as far as the video shows)?
    fn kept_distance(&self, i: usize, j: usize, reference: f32, tolerance: f32) -> bool {
        let n = self.points;
        (0..self.frames())
            .filter(|&f| self.visible[f * n + i] && self.visible[f * n + j])
            .all(|f| (self.distance(f, i, j) - reference).abs() <= tolerance)
    }
}

/// Mean colour of the 3×3 pixels around index coordinates `p` of an RGB frame.
fn colour_at(rgb: &[u8], width: usize, p: [f32; 2]) -> [f32; 3] {
    let height = rgb.len() / (3 * width).max(1);
    let (cx, cy) = (p[0].round() as isize, p[1].round() as isize);
    let mut sum = [0.0f32; 3];
    for dy in -1..=1 {
        for dx in -1..=1 {
            let x = (cx + dx).clamp(0, width as isize - 1) as usize;
            let y = (cy + dy).clamp(0, height as isize - 1) as usize;
            let o = (y * width + x) * 3;
            for c in 0..3 {
                sum[c] += rgb[o + c] as f32 / 9.0;
            }
        }
    }
    sum
}

/// The companions of point `i`, lost in the pair after the last recorded frame: live points
/// (`alive`, positions `at`) within [`COMPANION_RADIUS`] whose distance to `i` varied by at
/// most [`RIGID_TOLERANCE`] over every recorded frame in which both were seen, the nearest
/// [`MAX_COMPANIONS`], each weighted `1 / (1 + (Δcolour / COLOUR_HALF_WEIGHT)²)` by its
/// colour difference to `i` in `rgb` (the last frame), so that a point on the same object
/// outvotes the table around it when the object starts to move while the point is hidden.
fn companions_of(
    i: usize,
    at: &[[f32; 2]],
    alive: &[bool],
    history: &History<'_>,
    rgb: &[u8],
    width: usize,
) -> Vec<Companion> {
    let n = history.points;
    let last = history.frames() - 1;
    let r2 = COMPANION_RADIUS * COMPANION_RADIUS;
    let mut near: Vec<(f32, usize)> = (0..n)
        .filter(|&j| j != i && alive[j])
        .filter_map(|j| {
            let (dx, dy) = (at[j][0] - at[i][0], at[j][1] - at[i][1]);
            let d2 = dx * dx + dy * dy;
            (d2 <= r2).then_some((d2, j))
        })
        .filter(|&(_, j)| {
            history.kept_distance(i, j, history.distance(last, i, j), RIGID_TOLERANCE)
        })
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    near.truncate(MAX_COMPANIONS);
    let own = colour_at(rgb, width, at[i]);
    near.into_iter()
        .map(|(_, j)| {
            let c = colour_at(rgb, width, at[j]);
            let dc = ((c[0] - own[0]).powi(2) + (c[1] - own[1]).powi(2) + (c[2] - own[2]).powi(2))
                .sqrt();
            Companion {
                point: j,
                at: at[j],
                weight: 1.0 / (1.0 + (dc / COLOUR_HALF_WEIGHT).powi(2)),
            }
        })
        .collect()
}

/// Carry each lost point that has live companions by the rigid motion they agree on (see
/// [`KltConfig::rigid`]), overriding the median shift; the motion is kept with the sighting
/// for the turned revival. Points without live companions keep their median-shift carry.
fn carry_rigid(
    lv: &Level,
    pts: &mut [[f32; 2]],
    alive: &[bool],
    sightings: &mut [Option<Sighting>],
) {
    let (mut src, mut dst, mut weight) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..pts.len() {
        if alive[i] {
            continue;
        }
        let Some(s) = sightings[i].as_mut() else {
            continue;
        };
        src.clear();
        dst.clear();
        weight.clear();
        for c in s.companions.iter().filter(|c| alive[c.point]) {
            src.push(c.at);
            dst.push(pts[c.point]);
            weight.push(c.weight);
        }
        s.motion = Rigid::consensus(&src, &dst, &weight, CONSENSUS_TOLERANCE).map(|(m, _)| m);
        if let Some(m) = s.motion {
            let p = m.apply(s.at);
            pts[i] = [
                p[0].clamp(-0.5, lv.w as f32 - 0.5),
                p[1].clamp(-0.5, lv.h as f32 - 0.5),
            ];
        }
    }
}

/// Bilinear sample of a level's image at index coordinates (clamped into the padded image).
fn sample(lv: &Level, x: f32, y: f32) -> f32 {
    let p = lv.pad as f32;
    let x = x.clamp(-p, (lv.w + lv.pad) as f32 - 2.0);
    let y = y.clamp(-p, (lv.h + lv.pad) as f32 - 2.0);
    let (ix, iy) = (floor_i(x), floor_i(y));
    let (a, b) = (x - ix as f32, y - iy as f32);
    let o = lv.idx(ix, iy);
    let s = lv.stride;
    (1.0 - b) * ((1.0 - a) * lv.img[o] + a * lv.img[o + 1])
        + b * ((1.0 - a) * lv.img[o + s] + a * lv.img[o + s + 1])
}

/// Half side of the patch compared by the turned revival (9×9).
const TURNED_HALF: isize = 4;
/// How far (px, each way) the turned revival looks around the carried position.
const TURNED_SEARCH: isize = 2;

/// Normalised cross-correlation of two equally long sample sets; a flat patch (rms under 2
/// grey levels) matches nothing, not even another flat one: these matches are made without
/// Lucas–Kanade, whose eigenvalue test would refuse a flat window, and a flat sighting is
/// as often the occluder (the gripper's plain fingers) as the object.
fn ncc_of(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len() as f32;
    let (ma, mb) = (a.iter().sum::<f32>() / n, b.iter().sum::<f32>() / n);
    let (mut dot, mut na, mut nb) = (0.0f32, 0.0f32, 0.0f32);
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (x - ma, y - mb);
        dot += x * y;
        na += x * x;
        nb += y * y;
    }
    let flat = 2.0 * n.sqrt();
    let (na, nb) = (na.sqrt(), nb.sqrt());
    match (na < flat, nb < flat) {
        (false, false) => dot / (na * nb),
        _ => 0.0,
    }
}

/// Looks for a lost point whose companions turned: the sighting's 9×9 patch, turned by the
/// companions' rotation, against the current frame at and around the carried position `p`
/// (whole-pixel offsets up to [`TURNED_SEARCH`]). Returns the best-correlating position if it
/// reaches `min_ncc`.
fn turned_match(s: &Sighting, lv: &Level, p: [f32; 2], min_ncc: f32) -> Option<[f32; 2]> {
    let m = s.motion?;
    let seen = &s.pyramid.levels[0];
    turned_match_at(seen, s.at, &m, lv, p, TURNED_SEARCH, min_ncc)
}

/// The 9×9 patch of `seen` around `at`, turned by `m`'s rotation, against `lv` at whole-pixel
/// offsets up to `search` around `p`: the best-correlating position, if its correlation
/// reaches `min_ncc`.
fn turned_match_at(
    seen: &Level,
    at: [f32; 2],
    m: &Rigid,
    lv: &Level,
    p: [f32; 2],
    search: isize,
    min_ncc: f32,
) -> Option<[f32; 2]> {
    let k = (2 * TURNED_HALF + 1) as usize;
    let mut template = Vec::with_capacity(k * k);
    // A pixel at offset (u, v) from the point now was at R(-θ)(u, v) from it then.
    for v in -TURNED_HALF..=TURNED_HALF {
        for u in -TURNED_HALF..=TURNED_HALF {
            let (u, v) = (u as f32, v as f32);
            let (bu, bv) = (m.c * u + m.s * v, -m.s * u + m.c * v);
            template.push(sample(seen, at[0] + bu, at[1] + bv));
        }
    }
    let mut now = Vec::with_capacity(k * k);
    let mut best: Option<(f32, [f32; 2])> = None;
    for oy in -search..=search {
        for ox in -search..=search {
            let c = [p[0] + ox as f32, p[1] + oy as f32];
            if !(in_frame(c[0], lv.w) && in_frame(c[1], lv.h)) {
                continue;
            }
            now.clear();
            for v in -TURNED_HALF..=TURNED_HALF {
                for u in -TURNED_HALF..=TURNED_HALF {
                    now.push(sample(lv, c[0] + u as f32, c[1] + v as f32));
                }
            }
            let score = ncc_of(&template, &now);
            // Ties go to the smaller offset (visited first from the centre outward would
            // need a spiral; the squared offset breaks ties instead).
            let better = best.is_none_or(|(b, bp)| {
                score > b
                    || (score == b
                        && (c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2)
                            < (bp[0] - p[0]).powi(2) + (bp[1] - p[1]).powi(2))
            });
            if better {
                best = Some((score, c));
            }
        }
    }
    best.filter(|&(score, _)| score >= min_ncc).map(|(_, c)| c)
}

/// What one revival pass works on: the current frame's pyramid and the per-point state.
struct Revival<'a> {
    b: &'a Pyramid,
    pts: &'a mut [[f32; 2]],
    alive: &'a mut [bool],
    sightings: &'a mut [Option<Sighting>],
    frame: usize,
}

/// Look for every lost point again (see [`KltConfig::revive`]), dispatching on the padded
/// window width like [`track_pair`].
fn revive_lost(cfg: &KltConfig, prm: &Params, job: Revival<'_>, wb: &mut Window) {
    match wb.wpad {
        8 => revive_lost_n::<8>(cfg, prm, job, wb),
        16 => revive_lost_n::<16>(cfg, prm, job, wb),
        24 => revive_lost_n::<24>(cfg, prm, job, wb),
        32 => revive_lost_n::<32>(cfg, prm, job, wb),
        40 => revive_lost_n::<40>(cfg, prm, job, wb),
        48 => revive_lost_n::<48>(cfg, prm, job, wb),
        56 => revive_lost_n::<56>(cfg, prm, job, wb),
        64 => revive_lost_n::<64>(cfg, prm, job, wb),
        n => unreachable!("window rows of {n} px (validate() allows windows up to 63)"),
    }
}

fn revive_lost_n<const N: usize>(cfg: &KltConfig, prm: &Params, job: Revival<'_>, wb: &mut Window) {
    let Revival {
        b,
        pts,
        alive,
        sightings,
        frame,
    } = job;
    let (w, h) = (b.levels[0].w as f32, b.levels[0].h as f32);
    let r2 = cfg.revive_radius * cfg.revive_radius;
    for i in 0..pts.len() {
        if alive[i] {
            continue;
        }
        let Some(s) = &sightings[i] else { continue };
        if frame - s.frame > cfg.revive_frames {
            sightings[i] = None;
            continue;
        }
        // Two places to look: where the point was carried, and where it was last seen (what
        // an occluder sweeps over stays put, while its neighbours' median motion is the
        // occluder's).
        let found = [pts[i], s.at].into_iter().find_map(|guess| {
            let (p1, residual) = track_point::<N>(prm, &s.pyramid, b, s.at, guess, wb).ok()?;
            let (x, y) = (p1[0] + 0.5, p1[1] + 0.5);
            let (gx, gy) = (p1[0] - guess[0], p1[1] - guess[1]);
            if !(x >= 0.0 && x < w && y >= 0.0 && y < h)
                || residual > prm.max_residual
                || gx * gx + gy * gy > r2
            {
                return None;
            }
            let (back, _) = track_point::<N>(prm, b, &s.pyramid, p1, s.at, wb).ok()?;
            let (ex, ey) = (back[0] - s.at[0], back[1] - s.at[1]);
            (ex * ex + ey * ey < prm.fb2
                && Patch::at(&b.levels[0], p1).ncc(&s.patch) >= cfg.recover_ncc)
                .then_some(p1)
        });
        let found = found.or_else(|| {
            if cfg.rigid {
                turned_match(s, &b.levels[0], pts[i], cfg.recover_ncc)
            } else {
                None
            }
        });
        if let Some(p1) = found {
            pts[i] = p1;
            alive[i] = true;
            sightings[i] = None;
        }
    }
}

fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl Tracker for KltTracker {
    fn name(&self) -> &str {
        "klt"
    }

    fn track(
        &mut self,
        frames: &[&[u8]],
        width: usize,
        height: usize,
        queries: &[[f32; 2]],
    ) -> Result<Tracks, TrackError> {
        self.track_with_losses(frames, width, height, queries)
            .map(|(t, _)| t)
    }
}

/// Speed of the KLT tracker on one thread.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    /// Frame pairs tracked.
    pub pairs: usize,
    /// Points tracked (a 20 x 20 grid).
    pub points: usize,
    /// Frame width and height (224).
    pub size: usize,
    /// Whether the AVX2 build of the inner loops was used.
    pub simd: bool,
    /// Wall-clock seconds for the whole `track` call (luma, pyramids, gradients, forward and
    /// backward passes).
    pub seconds: f64,
    /// Frame pairs per second.
    pub pairs_per_s: f64,
    /// Milliseconds per frame pair.
    pub ms_per_pair: f64,
    /// Fraction of points still visible in the last frame.
    pub visible_at_end: f64,
}

/// Times the default tracker on `pairs` frame pairs of a synthetic 224 x 224 textured
/// sequence (a random smooth texture moving on a figure of eight, ±4 px by ±2 px, up to
/// 1.6 px per frame, period 16 frames, so no point leaves the frame) with a 20 x 20 query grid: everything a `track` call does, on one thread.
pub fn bench(pairs: usize) -> BenchReport {
    bench_with(pairs, true)
}

/// [`bench()`], choosing whether AVX2 may be used.
pub fn bench_with(pairs: usize, simd: bool) -> BenchReport {
    const SIZE: usize = 224;
    const PERIOD: usize = 16;
    let tex = synth::Texture::new(7, 32);
    let cycle: Vec<Vec<u8>> = (0..PERIOD)
        .map(|t| {
            let a = std::f32::consts::TAU * t as f32 / PERIOD as f32;
            let (dx, dy) = (4.0 * a.sin(), 2.0 * (2.0 * a).sin());
            tex.render(SIZE, SIZE, |x, y| [x - dx, y - dy])
        })
        .collect();
    let frames: Vec<&[u8]> = (0..=pairs).map(|t| cycle[t % PERIOD].as_slice()).collect();
    let queries = grid_queries(SIZE, SIZE, 20);
    let mut tracker = KltTracker::default();
    tracker.set_simd(simd);
    let start = Instant::now();
    let tracks = tracker
        .track(&frames, SIZE, SIZE, &queries)
        .expect("synthetic input is valid");
    let seconds = start.elapsed().as_secs_f64();
    let last = tracks.frame_visible(tracks.frames() - 1);
    BenchReport {
        pairs,
        points: queries.len(),
        size: SIZE,
        simd: tracker.simd,
        seconds,
        pairs_per_s: pairs as f64 / seconds.max(1e-12),
        ms_per_pair: 1e3 * seconds / pairs.max(1) as f64,
        visible_at_end: last.iter().filter(|&&v| v).count() as f64 / last.len().max(1) as f64,
    }
}
