//! Planar rigid motions (rotation and translation, no scale) fitted to point
//! correspondences: the closed-form weighted least-squares fit (2-D Procrustes) and a
//! deterministic consensus search over point pairs.
//!
//! The KLT tracker uses them to carry a point it has lost (covered by the hand, or turned too
//! far for its window) along with the points that moved rigidly with it before it was lost:
//! objects on a table move in its plane, so under a camera looking down their image motion is
//! a rotation plus a translation.

/// `p ↦ R(θ) p + t`, with `R(θ) = [[c, -s], [s, c]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// `cos θ`.
    pub c: f32,
    /// `sin θ`.
    pub s: f32,
    /// Translation along x (px).
    pub tx: f32,
    /// Translation along y (px).
    pub ty: f32,
}

impl Rigid {
    /// A pure translation.
    pub fn translation(tx: f32, ty: f32) -> Rigid {
        Rigid {
            c: 1.0,
            s: 0.0,
            tx,
            ty,
        }
    }

    /// The image of `p`.
    pub fn apply(&self, p: [f32; 2]) -> [f32; 2] {
        [
            self.c * p[0] - self.s * p[1] + self.tx,
            self.s * p[0] + self.c * p[1] + self.ty,
        ]
    }

    /// The rotation angle θ in radians, in `(-π, π]`.
    pub fn angle(&self) -> f32 {
        self.s.atan2(self.c)
    }

    /// The weighted least-squares rigid motion taking `src[k]` to `dst[k]`: the rotation
    /// aligns the centred point sets (`θ = atan2(Σ w (a × b), Σ w (a · b))`), the translation
    /// the weighted centroids. `None` when the weights sum to zero or the lengths differ;
    /// a single point (or coincident points) gives a pure translation.
    pub fn fit(src: &[[f32; 2]], dst: &[[f32; 2]], weight: &[f32]) -> Option<Rigid> {
        if src.len() != dst.len() || src.len() != weight.len() {
            return None;
        }
        let total: f32 = weight.iter().sum();
        if total.is_nan() || total <= 0.0 {
            return None;
        }
        let centroid = |p: &[[f32; 2]]| {
            let (mut x, mut y) = (0.0, 0.0);
            for (q, w) in p.iter().zip(weight) {
                x += w * q[0];
                y += w * q[1];
            }
            [x / total, y / total]
        };
        let (ca, cb) = (centroid(src), centroid(dst));
        let (mut dot, mut cross) = (0.0f32, 0.0f32);
        for ((a, b), w) in src.iter().zip(dst).zip(weight) {
            let (ax, ay) = (a[0] - ca[0], a[1] - ca[1]);
            let (bx, by) = (b[0] - cb[0], b[1] - cb[1]);
            dot += w * (ax * bx + ay * by);
            cross += w * (ax * by - ay * bx);
        }
        let norm = dot.hypot(cross);
        let (c, s) = if norm > 1e-6 {
            (dot / norm, cross / norm)
        } else {
            (1.0, 0.0)
        };
        Some(Rigid {
            c,
            s,
            tx: cb[0] - (c * ca[0] - s * ca[1]),
            ty: cb[1] - (s * ca[0] + c * ca[1]),
        })
    }

    /// The rigid motion most of the correspondences agree on: every pair of points proposes
    /// the motion that maps the pair exactly (a single point, its translation); a proposal's
    /// support is the summed `weight` of the points it maps within `tol`; the best-supported
    /// proposal (the first of equals, so the result is deterministic) is refitted by least
    /// squares on its inliers. Returns the motion and its inlier mask, or `None` without
    /// points. Quadratic in the number of points: callers pass a few dozen.
    pub fn consensus(
        src: &[[f32; 2]],
        dst: &[[f32; 2]],
        weight: &[f32],
        tol: f32,
    ) -> Option<(Rigid, Vec<bool>)> {
        let n = src.len();
        if n == 0 || dst.len() != n || weight.len() != n {
            return None;
        }
        let tol2 = tol * tol;
        let support = |m: &Rigid| -> f32 {
            (0..n)
                .filter(|&k| dist2(m.apply(src[k]), dst[k]) <= tol2)
                .map(|k| weight[k])
                .sum()
        };
        let mut best: Option<(f32, Rigid)> = None;
        let mut consider = |m: Rigid| {
            let s = support(&m);
            if best.as_ref().is_none_or(|(b, _)| s > *b) {
                best = Some((s, m));
            }
        };
        for i in 0..n {
            consider(Rigid::translation(
                dst[i][0] - src[i][0],
                dst[i][1] - src[i][1],
            ));
            for j in i + 1..n {
                if let Some(m) = Rigid::from_pair([src[i], src[j]], [dst[i], dst[j]]) {
                    consider(m);
                }
            }
        }
        let (_, m) = best?;
        let inliers: Vec<bool> = (0..n)
            .map(|k| dist2(m.apply(src[k]), dst[k]) <= tol2)
            .collect();
        let pick = |v: &[[f32; 2]]| -> Vec<[f32; 2]> {
            v.iter()
                .zip(&inliers)
                .filter(|(_, &i)| i)
                .map(|(p, _)| *p)
                .collect()
        };
        let w: Vec<f32> = weight
            .iter()
            .zip(&inliers)
            .filter(|(_, &i)| i)
            .map(|(w, _)| *w)
            .collect();
        let refit = Rigid::fit(&pick(src), &pick(dst), &w).unwrap_or(m);
        Some((refit, inliers))
    }

    /// The motion that takes segment `a` onto the direction of segment `b` (rotation from
    /// their angles) and `a`'s midpoint onto `b`'s; `None` when either segment is shorter
    /// than 2 px (its direction is noise) or their lengths differ by more than a third (no
    /// rigid motion relates them).
    pub fn from_pair(a: [[f32; 2]; 2], b: [[f32; 2]; 2]) -> Option<Rigid> {
        let (ax, ay) = (a[1][0] - a[0][0], a[1][1] - a[0][1]);
        let (bx, by) = (b[1][0] - b[0][0], b[1][1] - b[0][1]);
        let (la, lb) = (ax.hypot(ay), bx.hypot(by));
        if la < 2.0 || lb < 2.0 || (la - lb).abs() > la / 3.0 {
            return None;
        }
        let (dot, cross) = (ax * bx + ay * by, ax * by - ay * bx);
        let norm = dot.hypot(cross);
        let (c, s) = (dot / norm, cross / norm);
        let ma = [(a[0][0] + a[1][0]) / 2.0, (a[0][1] + a[1][1]) / 2.0];
        let mb = [(b[0][0] + b[1][0]) / 2.0, (b[0][1] + b[1][1]) / 2.0];
        Some(Rigid {
            c,
            s,
            tx: mb[0] - (c * ma[0] - s * ma[1]),
            ty: mb[1] - (s * ma[0] + c * ma[1]),
        })
    }
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx * dx + dy * dy
}

#[cfg(test)]
mod tests {
    use super::*;

    fn turned(theta: f32, t: [f32; 2]) -> Rigid {
        Rigid {
            c: theta.cos(),
            s: theta.sin(),
            tx: t[0],
            ty: t[1],
        }
    }

    #[test]
    fn a_hand_derived_quarter_turn() {
        // (1, 0) → (0, 1) and (0, 1) → (-1, 0) under a quarter turn about the origin, then a
        // shift by (3, 4): the fit recovers θ = π/2 and t = (3, 4).
        let src = [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]];
        let dst = [[3.0, 5.0], [2.0, 4.0], [3.0, 4.0]];
        let m = Rigid::fit(&src, &dst, &[1.0; 3]).unwrap();
        assert!(
            (m.angle() - std::f32::consts::FRAC_PI_2).abs() < 1e-5,
            "{m:?}"
        );
        assert!(
            (m.tx - 3.0).abs() < 1e-5 && (m.ty - 4.0).abs() < 1e-5,
            "{m:?}"
        );
        let p = m.apply([2.0, 0.0]);
        assert!(
            (p[0] - 3.0).abs() < 1e-5 && (p[1] - 6.0).abs() < 1e-5,
            "{p:?}"
        );
    }

    #[test]
    fn a_single_point_is_a_translation_and_bad_input_is_none() {
        let m = Rigid::fit(&[[1.0, 2.0]], &[[4.0, 0.0]], &[1.0]).unwrap();
        assert_eq!(m, Rigid::translation(3.0, -2.0));
        assert!(Rigid::fit(&[], &[], &[]).is_none());
        assert!(Rigid::fit(&[[0.0, 0.0]], &[[1.0, 1.0]], &[0.0]).is_none());
        assert!(Rigid::fit(&[[0.0, 0.0]], &[], &[1.0]).is_none());
    }

    #[test]
    fn consensus_follows_the_group_with_more_weight() {
        // Six points on a turning object (20° about (50, 50), then +(5, -3)) and four on a
        // still table; the object's points weigh more, so its motion wins and the table's
        // points are its outliers. With the weights the other way round the table wins.
        let object = turned(20f32.to_radians(), [0.0, 0.0]);
        let about = |p: [f32; 2]| {
            let q = object.apply([p[0] - 50.0, p[1] - 50.0]);
            [q[0] + 55.0, q[1] + 47.0]
        };
        let obj_src = [
            [40.0, 40.0],
            [60.0, 40.0],
            [40.0, 60.0],
            [60.0, 60.0],
            [50.0, 45.0],
            [45.0, 55.0],
        ];
        let table = [[10.0, 10.0], [90.0, 10.0], [10.0, 90.0], [90.0, 90.0]];
        let src: Vec<[f32; 2]> = obj_src.iter().chain(&table).copied().collect();
        let dst: Vec<[f32; 2]> = obj_src
            .iter()
            .map(|&p| about(p))
            .chain(table.iter().copied())
            .collect();
        let mut w = vec![1.0; 6];
        w.extend([0.3; 4]);
        let (m, inl) = Rigid::consensus(&src, &dst, &w, 0.5).unwrap();
        assert_eq!(
            inl,
            [true, true, true, true, true, true, false, false, false, false]
        );
        assert!((m.angle().to_degrees() - 20.0).abs() < 1e-3, "{m:?}");
        let centre = m.apply([50.0, 50.0]);
        assert!((centre[0] - 55.0).abs() < 1e-3 && (centre[1] - 47.0).abs() < 1e-3);
        let mut w = vec![0.1; 6];
        w.extend([1.0; 4]);
        let (m, inl) = Rigid::consensus(&src, &dst, &w, 0.5).unwrap();
        assert_eq!(&inl[6..], &[true; 4]);
        assert!(
            m.angle().abs() < 1e-5 && m.tx.abs() < 1e-4 && m.ty.abs() < 1e-4,
            "{m:?}"
        );
    }

    #[test]
    fn pairs_that_no_rigid_motion_relates_propose_nothing() {
        assert!(Rigid::from_pair([[0.0, 0.0], [10.0, 0.0]], [[0.0, 0.0], [20.0, 0.0]]).is_none());
        assert!(Rigid::from_pair([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]).is_none());
        let m = Rigid::from_pair([[0.0, 0.0], [10.0, 0.0]], [[5.0, 5.0], [5.0, 15.0]]).unwrap();
        assert!((m.angle() - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        let p = m.apply([0.0, 0.0]);
        assert!(
            (p[0] - 5.0).abs() < 1e-5 && (p[1] - 5.0).abs() < 1e-5,
            "{p:?}"
        );
    }
}
