//! Finding a lost point again from the live points it has moved with since the query frame.
//!
//! A lost point's companions are chosen once, when it is lost, among the points live at its
//! last sighting, and they vote for its motion since that sighting (`carry_rigid`). That
//! leaves three kinds of point lost for good although they show again:
//! - points lost together with all their neighbours (a crate pushed and turned under the
//!   gripper): they have no companions, and when the group search finds part of the object
//!   again, the rest have nobody to move with;
//! - points whose sighting is the occluder itself (the arm sweeping over a plate drags the
//!   points under it before it loses them), or whose sighting was dropped after
//!   `revive_frames`;
//! - points whose companions were lost in their turn.
//!
//! So every frame, each lost point is also anchored on the points live *now* that kept their
//! query-frame distance to it on every frame both were seen (so lie on the same rigid thing,
//! as far as the video shows): the rigid motion most of them agree on, from the query frame
//! to now, carries the point, and it is seen again where its query-frame patch, turned by that
//! motion, correlates at the revival threshold. Being relative to the query frame, neither the
//! sighting nor the companions matter.
//!
//! On the 16 clips of `reset-il track eval`, seeds 0–5: visibility F1 0.894, 0.891, 0.892,
//! 0.872, 0.898, 0.879 → 0.920, 0.906, 0.902, 0.901, 0.905, 0.912. Requiring that the anchors
//! had moved while both were seen (to keep the static table from anchoring a point on an
//! object that moved while it was hidden) gave 0.914 / 0.900 / 0.892 on seeds 0–2: it also
//! shut out the points of static objects that the arm dragged, which the table and the
//! object's other points bring back. Three anchors instead of two: 0.909 / 0.899 / 0.905.
//! Only points without a companion motion: 0.899 (seed 0). Matching half patches (for
//! points on an object's edge, half of whose patch is the table) revived wrong points: 0.897.

use super::{
    in_frame, turned_match_at, History, Pyramid, Sighting, COMPANION_RADIUS, CONSENSUS_TOLERANCE,
    MAX_COMPANIONS, RIGID_TOLERANCE, TURNED_SEARCH,
};
use crate::rigid::Rigid;

/// Fewest live anchors that must agree on a motion (a pair fixes a rotation).
const MIN_ANCHORS: usize = 2;

/// For each point, the others within [`COMPANION_RADIUS`] of it at the query frame (`q0`,
/// index coordinates), nearest first, with their query-frame distance: computed once per
/// clip, since the anchors of a point are always among them.
pub(super) fn query_neighbours(q0: &[[f32; 2]]) -> Vec<Vec<(f32, usize)>> {
    let r2 = COMPANION_RADIUS * COMPANION_RADIUS;
    (0..q0.len())
        .map(|i| {
            let mut near: Vec<(f32, usize)> = (0..q0.len())
                .filter(|&j| j != i)
                .filter_map(|j| {
                    let (dx, dy) = (q0[j][0] - q0[i][0], q0[j][1] - q0[i][1]);
                    let d2 = dx * dx + dy * dy;
                    (d2 <= r2).then(|| (d2.sqrt(), j))
                })
                .collect();
            near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            near
        })
        .collect()
}

/// What one anchoring pass reads: the query frame's pyramid and points, each point's query
/// neighbours ([`query_neighbours`]), the positions and visibility recorded so far, the
/// current frame, and whether a point that is not found is still carried (`recover`).
pub(super) struct Anchoring<'a> {
    pub first: &'a Pyramid,
    pub now: &'a Pyramid,
    pub q0: &'a [[f32; 2]],
    pub neighbours: &'a [Vec<(f32, usize)>],
    pub history: History<'a>,
    pub carry: bool,
}

/// Carries every lost point by the motion its live anchors agree on and revives it where its
/// turned query patch correlates at `min_ncc` or better, within [`TURNED_SEARCH`] px (see the
/// module header); with `carry` off, only the revived points move. `pts` are level-0 index
/// coordinates, updated in place; a revived point's sighting is dropped.
pub(super) fn anchor_lost(
    job: &Anchoring<'_>,
    pts: &mut [[f32; 2]],
    alive: &mut [bool],
    sightings: &mut [Option<Sighting>],
    min_ncc: f32,
) {
    let (seen, lv) = (&job.first.levels[0], &job.now.levels[0]);
    let (mut src, mut dst) = (Vec::new(), Vec::new());
    let lost: Vec<usize> = (0..pts.len()).filter(|&i| !alive[i]).collect();
    for i in lost {
        src.clear();
        dst.clear();
        for &(d, j) in &job.neighbours[i] {
            if src.len() == MAX_COMPANIONS {
                break;
            }
            if alive[j] && job.history.kept_distance(i, j, d, RIGID_TOLERANCE) {
                src.push(job.q0[j]);
                dst.push(pts[j]);
            }
        }
        if src.len() < MIN_ANCHORS {
            continue;
        }
        let weight = vec![1.0; src.len()];
        let Some((motion, inliers)) = Rigid::consensus(&src, &dst, &weight, CONSENSUS_TOLERANCE)
        else {
            continue;
        };
        if inliers.iter().filter(|&&k| k).count() < MIN_ANCHORS {
            continue;
        }
        let p = motion.apply(job.q0[i]);
        if !(in_frame(p[0], lv.w) && in_frame(p[1], lv.h)) {
            continue;
        }
        if job.carry {
            pts[i] = p;
        }
        if let Some(found) =
            turned_match_at(seen, job.q0[i], &motion, lv, p, TURNED_SEARCH, min_ncc)
        {
            pts[i] = found;
            alive[i] = true;
            sightings[i] = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::Texture;

    const SIZE: usize = 96;

    fn pyramid(rgb: &[u8]) -> Pyramid {
        let mut p = Pyramid::default();
        p.build(rgb, SIZE, SIZE, 3, 10);
        p
    }

    /// A textured table with a textured 40 px square centred at `c`, turned by `theta`.
    fn frame(c: [f32; 2], theta: f32) -> Vec<u8> {
        let (table, object) = (Texture::new(3, 24), Texture::new(9, 24));
        let (cs, sn) = (theta.cos(), theta.sin());
        // `c` and the points are index coordinates (pixel centres at integers); the
        // texture is rendered at pixel centres `+0.5`.
        let local = |x: f32, y: f32| {
            let (dx, dy) = (x - 0.5 - c[0], y - 0.5 - c[1]);
            [cs * dx + sn * dy, -sn * dx + cs * dy]
        };
        let on_object = object.render(SIZE, SIZE, local);
        let mut f = table.render(SIZE, SIZE, |x, y| [x, y]);
        for y in 0..SIZE {
            for x in 0..SIZE {
                let [u, v] = local(x as f32 + 0.5, y as f32 + 0.5);
                if u.abs() < 20.0 && v.abs() < 20.0 {
                    let o = (y * SIZE + x) * 3;
                    f[o..o + 3].copy_from_slice(&on_object[o..o + 3]);
                }
            }
        }
        f
    }

    #[test]
    fn a_lost_point_is_found_where_its_live_anchors_put_it() {
        // Five points on the square; it moves 10 px and turns 20°. Points 1–4 are tracked
        // (their true positions), point 0 was lost at once: its anchors bring it back where
        // the square's motion puts it. Point 5, on the table, kept its distance to nobody
        // on the square, so it has no anchors among them and stays lost.
        let (c0, c1, theta) = ([40.0f32, 40.0], [50.0f32, 45.0], 20f32.to_radians());
        let q0 = vec![
            [36.0, 38.0],
            [30.0, 30.0],
            [50.0, 30.0],
            [30.0, 50.0],
            [50.0, 50.0],
            [70.0, 70.0],
        ];
        let truth = |p: [f32; 2]| {
            let m = Rigid {
                c: theta.cos(),
                s: theta.sin(),
                tx: 0.0,
                ty: 0.0,
            };
            let r = m.apply([p[0] - c0[0], p[1] - c0[1]]);
            [r[0] + c1[0], r[1] + c1[1]]
        };
        let (first, now) = (pyramid(&frame(c0, 0.0)), pyramid(&frame(c1, theta)));
        // History: the query frame, then a frame in which 1–4 had moved with the square and
        // 5 stayed (so 5 did not keep its distance to them); 0 lost since the query frame.
        let public = |p: [f32; 2]| [p[0] + 0.5, p[1] + 0.5];
        let mut xy: Vec<[f32; 2]> = q0.iter().map(|&p| public(p)).collect();
        xy.extend(q0.iter().enumerate().map(|(k, &p)| match k {
            5 => public(p),
            _ => public(truth(p)),
        }));
        let mut visible = vec![true; 6];
        visible.extend([false, true, true, true, true, true]);
        let neighbours = query_neighbours(&q0);
        let job = Anchoring {
            first: &first,
            now: &now,
            q0: &q0,
            neighbours: &neighbours,
            history: History {
                xy: &xy,
                visible: &visible,
                points: 6,
            },
            carry: true,
        };
        let mut pts: Vec<[f32; 2]> = q0.iter().map(|&p| truth(p)).collect();
        pts[0] = [5.0, 5.0];
        pts[5] = q0[5];
        let mut alive = vec![false, true, true, true, true, false];
        let mut sightings: Vec<Option<Sighting>> = (0..6).map(|_| None).collect();
        anchor_lost(&job, &mut pts, &mut alive, &mut sightings, 0.8);
        assert!(alive[0], "point 0 not found at {:?}", pts[0]);
        let want = truth(q0[0]);
        let err = (pts[0][0] - want[0]).hypot(pts[0][1] - want[1]);
        assert!(err < 1.0, "found at {:?}, truly at {want:?}", pts[0]);
        assert!(!alive[5], "the table point was anchored on the square");
        assert_eq!(pts[5], q0[5]);

        // Covered where the anchors put it (the frame shows the table there instead): the
        // point is carried there but stays lost.
        let covered = {
            let mut f = frame(c1, theta);
            let table = Texture::new(3, 24).render(SIZE, SIZE, |x, y| [x, y]);
            let at = truth(q0[0]);
            for y in 0..SIZE {
                for x in 0..SIZE {
                    if (x as f32 - at[0]).abs() < 8.0 && (y as f32 - at[1]).abs() < 8.0 {
                        let o = (y * SIZE + x) * 3;
                        f[o..o + 3].copy_from_slice(&table[o..o + 3]);
                    }
                }
            }
            pyramid(&f)
        };
        let job = Anchoring {
            now: &covered,
            ..job
        };
        pts[0] = [5.0, 5.0];
        alive[0] = false;
        anchor_lost(&job, &mut pts, &mut alive, &mut sightings, 0.8);
        assert!(!alive[0], "a covered point was revived");
        let err = (pts[0][0] - want[0]).hypot(pts[0][1] - want[1]);
        assert!(err < 1.0, "carried to {:?}, truly at {want:?}", pts[0]);
    }

    #[test]
    fn neighbours_are_within_the_radius_nearest_first() {
        let q0 = [[0.0, 0.0], [30.0, 0.0], [0.0, 10.0], [100.0, 0.0]];
        let n = query_neighbours(&q0);
        assert_eq!(n[0], vec![(10.0, 2), (30.0, 1)]);
        assert!(n[3].is_empty());
    }
}
