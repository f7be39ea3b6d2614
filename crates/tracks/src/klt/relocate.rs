//! Finding a lost rigid group of points again, wherever it went.
//!
//! Lucas–Kanade follows motion of a few pixels per frame. A box that the gripper picks up,
//! turns by 15° a frame and carries off at 15–30 px a frame loses every point on it, and
//! once all of them are lost nothing carries them (no live neighbour moves with them), so
//! when the box comes to rest 150 px away they stay lost for the rest of the clip. Here the
//! points lost together that kept their mutual distances while they were seen are taken as
//! one rigid object, its query-frame points and patches as its model, and the model is
//! searched for over every rotation (10° steps) and position of the current frame, coarse
//! (pyramid level 2, 5×5 patches) then fine (full resolution, 9×9 patches turned by the
//! found rotation, refitted by least squares). A member is found again only where its own
//! turned patch correlates at the tracker's revival threshold, and the group only when at
//! least a third of it (and three points) is, so an object still covered, or a pose that
//! only a few patches happen to fit, revives nothing.

use super::{turned_match_at, History, Level, Pyramid};
use crate::rigid::Rigid;

/// Lost points further apart than this (px, in the query frame) are not linked directly.
const GROUP_RADIUS: f32 = 30.0;
/// How much (px) two points' distance may have varied while both were seen, to be linked.
const GROUP_TOLERANCE: f32 = 1.0;
/// Smallest group worth a search.
const MIN_GROUP: usize = 4;
/// Most members scored in the coarse search (spread over the group).
const COARSE_MEMBERS: usize = 12;
/// Rotation steps of the coarse search (10° each).
const ANGLES: usize = 36;
/// Half side of the coarse patches (5×5).
const COARSE_HALF: isize = 2;
/// Mean correlation the best coarse pose needs before it is refined.
const COARSE_NCC: f32 = 0.4;
/// How far (px) a matched member may lie from the refined pose and still shape it.
const FIT_TOLERANCE: f32 = 1.5;

/// The groups among `lost` (point indices): linked when within [`GROUP_RADIUS`] of each other
/// at the query frame (`q0`, index coordinates) and rigid over every recorded frame in which
/// both were seen; groups of at least [`MIN_GROUP`], members in ascending order.
pub(super) fn lost_groups(
    lost: &[usize],
    q0: &[[f32; 2]],
    history: &History<'_>,
) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..lost.len()).collect();
    fn root(parent: &mut [usize], mut a: usize) -> usize {
        while parent[a] != a {
            parent[a] = parent[parent[a]];
            a = parent[a];
        }
        a
    }
    let r2 = GROUP_RADIUS * GROUP_RADIUS;
    for a in 0..lost.len() {
        for b in a + 1..lost.len() {
            let (i, j) = (lost[a], lost[b]);
            let (dx, dy) = (q0[i][0] - q0[j][0], q0[i][1] - q0[j][1]);
            if dx * dx + dy * dy > r2 {
                continue;
            }
            if history.kept_distance(i, j, dx.hypot(dy), GROUP_TOLERANCE) {
                let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
    }
    let mut groups: Vec<Vec<usize>> = Vec::new();
    let mut slot = vec![usize::MAX; lost.len()];
    for (a, &point) in lost.iter().enumerate() {
        let r = root(&mut parent, a);
        if slot[r] == usize::MAX {
            slot[r] = groups.len();
            groups.push(Vec::new());
        }
        groups[slot[r]].push(point);
    }
    groups.retain(|g| g.len() >= MIN_GROUP);
    groups
}

/// A mean-free, unit-norm 5×5 patch, or `None` when flat (rms under 2 grey levels).
fn unit_patch(values: [f32; 25]) -> Option<[f32; 25]> {
    let mean = values.iter().sum::<f32>() / 25.0;
    let mut v = values.map(|x| x - mean);
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm < 2.0 * 5.0 {
        return None;
    }
    v.iter_mut().for_each(|x| *x /= norm);
    Some(v)
}

/// Per pixel of `lv`'s interior, one over the norm of its mean-free 5×5 neighbourhood (`0`
/// where flat: a flat place correlates with nothing).
fn local_inverse_norms(lv: &Level) -> Vec<f32> {
    let mut out = vec![0.0; lv.w * lv.h];
    for y in 0..lv.h as isize {
        for x in 0..lv.w as isize {
            let (mut s, mut s2) = (0.0f32, 0.0f32);
            for v in -COARSE_HALF..=COARSE_HALF {
                let o = lv.idx(x - COARSE_HALF, y + v);
                for &p in &lv.img[o..o + 5] {
                    s += p;
                    s2 += p * p;
                }
            }
            let var = (s2 - s * s / 25.0).max(0.0);
            let norm = var.sqrt();
            out[y as usize * lv.w + x as usize] = if norm < 2.0 * 5.0 { 0.0 } else { 1.0 / norm };
        }
    }
    out
}

/// Searches the current frame `now` for the rigid group `members` (query positions `q0`,
/// level-0 index coordinates; appearance from the query frame's pyramid `first`). Returns
/// the members found again and where, or nothing (see the module header).
pub(super) fn relocate(
    first: &Pyramid,
    now: &Pyramid,
    q0: &[[f32; 2]],
    members: &[usize],
    min_ncc: f32,
) -> Vec<(usize, [f32; 2])> {
    let level = 2.min(first.levels.len() - 1).min(now.levels.len() - 1);
    let scale = (1u32 << level) as f32;
    let (model, cur) = (&first.levels[level], &now.levels[level]);
    let at: Vec<[f32; 2]> = members
        .iter()
        .map(|&i| [q0[i][0] / scale, q0[i][1] / scale])
        .collect();
    let m = at.len() as f32;
    let centre = [
        at.iter().map(|p| p[0]).sum::<f32>() / m,
        at.iter().map(|p| p[1]).sum::<f32>() / m,
    ];
    let step = members.len().div_ceil(COARSE_MEMBERS);
    let scored: Vec<usize> = (0..members.len()).step_by(step).collect();
    let inv_norms = local_inverse_norms(cur);
    let mut acc = vec![0.0f32; cur.w * cur.h];
    let mut dots = vec![0.0f32; cur.w];
    let mut best: Option<(f32, f32, [isize; 2])> = None;
    for k in 0..ANGLES {
        let theta = k as f32 * std::f32::consts::TAU / ANGLES as f32;
        let (c, s) = (theta.cos(), theta.sin());
        // Each scored member's offset from the centre after the turn, and its model patch
        // turned with it (a pixel at offset u now was at R(-θ) u then).
        let mut parts: Vec<([isize; 2], [f32; 25])> = Vec::new();
        for &a in &scored {
            let (dx, dy) = (at[a][0] - centre[0], at[a][1] - centre[1]);
            let off = [
                (c * dx - s * dy).round() as isize,
                (s * dx + c * dy).round() as isize,
            ];
            let mut v = [0.0f32; 25];
            for (n, (yy, xx)) in (-COARSE_HALF..=COARSE_HALF)
                .flat_map(|y| (-COARSE_HALF..=COARSE_HALF).map(move |x| (y, x)))
                .enumerate()
            {
                let (u, w) = (xx as f32, yy as f32);
                v[n] = super::sample(model, at[a][0] + c * u + s * w, at[a][1] - s * u + c * w);
            }
            if let Some(p) = unit_patch(v) {
                parts.push((off, p));
            }
        }
        if parts.len() < 3 {
            continue;
        }
        // The score map, one member at a time: its patch correlated with the frame along
        // whole rows (contiguous, so the loops vectorise), divided by the frame's local norm
        // where it lands, and added in at the centres that put it there.
        acc.fill(0.0);
        let (w, h) = (cur.w as isize, cur.h as isize);
        for (off, patch) in &parts {
            let (x0, x1) = ((-off[0]).max(0), (w - off[0]).min(w));
            let (y0, y1) = ((-off[1]).max(0), (h - off[1]).min(h));
            if x0 >= x1 || y0 >= y1 {
                continue;
            }
            let len = (x1 - x0) as usize;
            for cy in y0..y1 {
                let y = cy + off[1];
                let dots = &mut dots[..len];
                dots.fill(0.0);
                for v in -COARSE_HALF..=COARSE_HALF {
                    let o = cur.idx(x0 + off[0] - COARSE_HALF, y + v);
                    let src = &cur.img[o..o + len + 4];
                    for u in 0..5usize {
                        let k = patch[(v + COARSE_HALF) as usize * 5 + u];
                        for (d, s) in dots.iter_mut().zip(&src[u..u + len]) {
                            *d += k * s;
                        }
                    }
                }
                let inv = &inv_norms[y as usize * cur.w + (x0 + off[0]) as usize..][..len];
                let row = &mut acc[cy as usize * cur.w + x0 as usize..][..len];
                for ((a, d), i) in row.iter_mut().zip(dots.iter()).zip(inv) {
                    *a += d * i;
                }
            }
        }
        let parts_n = parts.len() as f32;
        for (at, &sum) in acc.iter().enumerate() {
            let score = sum / parts_n;
            if best.is_none_or(|(b, _, _)| score > b) {
                best = Some((score, theta, [(at % cur.w) as isize, (at / cur.w) as isize]));
            }
        }
    }
    let Some((score, theta, found)) = best else {
        return Vec::new();
    };
    if score < COARSE_NCC {
        return Vec::new();
    }
    // Fine: each member's turned 9×9 patch near where the coarse pose puts it, a least-squares
    // fit to those that match, then each member again at the fitted pose.
    let coarse = {
        let (c, s) = (theta.cos(), theta.sin());
        let (cx, cy) = (centre[0] * scale, centre[1] * scale);
        let (fx, fy) = (found[0] as f32 * scale, found[1] as f32 * scale);
        Rigid {
            c,
            s,
            tx: fx - (c * cx - s * cy),
            ty: fy - (s * cx + c * cy),
        }
    };
    let (l0, n0) = (&first.levels[0], &now.levels[0]);
    let search = scale as isize;
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    for &i in members {
        if let Some(p) =
            turned_match_at(l0, q0[i], &coarse, n0, coarse.apply(q0[i]), search, min_ncc)
        {
            src.push(q0[i]);
            dst.push(p);
        }
    }
    if src.len() < 3 {
        return Vec::new();
    }
    let Some((fine, _)) = Rigid::consensus(&src, &dst, &vec![1.0; src.len()], FIT_TOLERANCE) else {
        return Vec::new();
    };
    let found: Vec<(usize, [f32; 2])> = members
        .iter()
        .filter_map(|&i| {
            turned_match_at(l0, q0[i], &fine, n0, fine.apply(q0[i]), 1, min_ncc).map(|p| (i, p))
        })
        .collect();
    if found.len() < 3 || 3 * found.len() < members.len() {
        return Vec::new();
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_are_the_lost_points_that_stayed_rigid_together() {
        // Three frames of eight points: 0–3 a square that moves off in frame 2, 4–7 a square
        // beside it that stays. The squares are close enough to link, but their distance
        // changed while both were seen, so all eight lost make two groups of four; with
        // point 3 still tracked, the moving group (three) is too small to search for.
        let square = |x: f32, y: f32| [[x, y], [x + 8.0, y], [x, y + 8.0], [x + 8.0, y + 8.0]];
        let mut xy = Vec::new();
        for f in 0..3 {
            let shift = if f == 2 { 5.0 } else { 0.0 };
            xy.extend(square(20.0 + shift, 20.0 + shift));
            xy.extend(square(30.0, 20.0));
        }
        let visible = vec![true; xy.len()];
        let q0: Vec<[f32; 2]> = xy[..8].to_vec();
        let history = History {
            xy: &xy,
            visible: &visible,
            points: 8,
        };
        let all: Vec<usize> = (0..8).collect();
        assert_eq!(
            lost_groups(&all, &q0, &history),
            vec![vec![0, 1, 2, 3], vec![4, 5, 6, 7]]
        );
        assert_eq!(
            lost_groups(&[0, 1, 2, 4, 5, 6, 7], &q0, &history),
            vec![vec![4, 5, 6, 7]]
        );
        // Seen apart only when one of them was hidden: the change does not count.
        let mut hidden = visible.clone();
        for p in 0..4 {
            hidden[2 * 8 + p] = false;
        }
        let history = History {
            xy: &xy,
            visible: &hidden,
            points: 8,
        };
        assert_eq!(lost_groups(&all, &q0, &history), vec![all.clone()]);
    }
}
