//! Splitting a multi-action video into one clip per rearrangement by its motion: a frame is
//! *active* when enough tracked points moved since the previous frame; runs of active frames
//! separated by short pauses are one action, longer pauses separate actions. The flow generator
//! then learns one action at a time, and the reduction loop can chain several.

use std::ops::Range;

use crate::{TrackError, Tracks};

/// Thresholds of [`split_by_motion`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitConfig {
    /// A point moved in a frame when its delta exceeds this (pixels; the paper's 0.5).
    pub move_px: f32,
    /// A frame is active when at least this many points moved.
    pub min_points: usize,
    /// Pauses of at most this many inactive frames stay inside one action.
    pub merge_gap: usize,
    /// Actions with fewer active frames than this are dropped as noise.
    pub min_active: usize,
    /// An action must leave some point, visible at both ends, more than this away from where
    /// it started (pixels): a hand passing over the table drags a few points briefly, but
    /// only a rearrangement moves something for good.
    pub moved_px: f32,
    /// Frames added before and after each action (clipped to the video).
    pub pad: usize,
    /// A point moving by more than this (pixels) in the first two frames of a search is the
    /// hand's: much less than `move_px`, because the forearm's far end moves a fraction of a
    /// pixel per frame while the hand sets off, and only later faster.
    pub hand_px: f32,
}

impl Default for SplitConfig {
    fn default() -> Self {
        Self {
            move_px: 0.5,
            min_points: 1,
            merge_gap: 3,
            min_active: 3,
            moved_px: 4.0,
            pad: 1,
            hand_px: 0.1,
        }
    }
}

/// Per frame `f ≥ 1`, how many points visible in frames `f − 1` and `f` moved more than
/// `move_px` between them (entry 0 is 0). Points in `exclude` are not counted.
pub fn motion_profile(tracks: &Tracks, move_px: f32, exclude: &[bool]) -> Vec<usize> {
    let n = tracks.points();
    let mut out = vec![0; tracks.frames()];
    for (f, o) in out.iter_mut().enumerate().skip(1) {
        let (a, b) = (tracks.frame_xy(f - 1), tracks.frame_xy(f));
        let (va, vb) = (tracks.frame_visible(f - 1), tracks.frame_visible(f));
        *o = (0..n)
            .filter(|&p| {
                !exclude.get(p).copied().unwrap_or(false)
                    && va[p]
                    && vb[p]
                    && (b[p][0] - a[p][0]).hypot(b[p][1] - a[p][1]) > move_px
            })
            .count();
    }
    out
}

/// Points that already move (by more than `move_px`) within the first `frames` deltas: in a
/// rearrangement video nothing but the hand or gripper moves before it reaches an object, so
/// these are the manipulator's, to be left out of [`split_by_motion`].
pub fn early_movers(tracks: &Tracks, frames: usize, move_px: f32) -> Vec<bool> {
    let last = frames.min(tracks.frames().saturating_sub(1));
    (0..tracks.points())
        .map(|p| {
            (1..=last).any(|f| {
                let (a, va) = tracks.at(f - 1, p);
                let (b, vb) = tracks.at(f, p);
                va && vb && (b[0] - a[0]).hypot(b[1] - a[1]) > move_px
            })
        })
        .collect()
}

/// The hand's points at the start of a search: the [`early_movers`], and the points hidden
/// in any of those first frames (parts of the hand that its fingers cover, which show up
/// again moving with it; an object the hand covers is judged again by the next search).
pub fn hand_points(tracks: &Tracks, frames: usize, move_px: f32) -> Vec<bool> {
    let last = frames.min(tracks.frames().saturating_sub(1));
    early_movers(tracks, frames, move_px)
        .into_iter()
        .enumerate()
        .map(|(p, early)| early || (0..=last).any(|f| !tracks.at(f, p).1))
        .collect()
}

/// The frame ranges of the separate actions in `tracks` (each range includes the frame before
/// its first motion, so its first frame shows the scene before the action). Points in
/// `exclude` (e.g. known to lie on the hand) are ignored; pass `&[]` to use all.
pub fn split_by_motion(
    tracks: &Tracks,
    cfg: &SplitConfig,
    exclude: &[bool],
) -> Result<Vec<Range<usize>>, TrackError> {
    if !(cfg.move_px >= 0.0 && cfg.moved_px >= 0.0 && cfg.hand_px >= 0.0) {
        return Err(TrackError::InvalidConfig(format!(
            "split thresholds must be non-negative numbers (move_px {}, moved_px {}, hand_px {})",
            cfg.move_px, cfg.moved_px, cfg.hand_px
        )));
    }
    if !exclude.is_empty() && exclude.len() != tracks.points() {
        return Err(TrackError::Shape(format!(
            "exclude mask has {} entries for {} points",
            exclude.len(),
            tracks.points()
        )));
    }
    let profile = motion_profile(tracks, cfg.move_px, exclude);
    // Runs of active frames, merged across short pauses.
    let mut runs: Vec<(usize, usize, usize)> = Vec::new(); // (first, last, active count)
    for (f, &c) in profile.iter().enumerate() {
        if c < cfg.min_points.max(1) {
            continue;
        }
        match runs.last_mut() {
            Some(r) if f - r.1 <= cfg.merge_gap + 1 => {
                r.1 = f;
                r.2 += 1;
            }
            _ => runs.push((f, f, 1)),
        }
    }
    let last_frame = tracks.frames().saturating_sub(1);
    let actions = runs
        .into_iter()
        .filter(|r| r.2 >= cfg.min_active)
        .map(|(first, last, _)| {
            (first - 1).saturating_sub(cfg.pad)..(last + cfg.pad).min(last_frame) + 1
        })
        .filter(|r| moved_any(tracks, r.clone(), cfg.moved_px, exclude))
        .collect::<Vec<_>>();
    // Padding may make neighbours overlap by a frame or two: keep them disjoint.
    let mut out: Vec<Range<usize>> = Vec::with_capacity(actions.len());
    for r in actions {
        match out.last() {
            Some(prev) if r.start < prev.end => out.push(prev.end.saturating_sub(1)..r.end),
            _ => out.push(r),
        }
    }
    Ok(out)
}

/// Split a video by re-tracking: points queried on the first frame cannot follow what an
/// action uncovers (the block under a lifted cup), so after each action the query grid is
/// laid anew on the action's last frame and the rest of the video tracked again.
/// `track_from(s)` returns tracks of frames `s..n_frames` queried on frame `s`; the hand is
/// recognised as the points that move in the first two frames or are hidden by it there
/// ([`hand_points`]).
pub fn split_retracking(
    n_frames: usize,
    cfg: &SplitConfig,
    mut track_from: impl FnMut(usize) -> Result<Tracks, TrackError>,
) -> Result<Vec<Range<usize>>, TrackError> {
    let mut out = Vec::new();
    let mut start = 0;
    while start + 2 < n_frames {
        let tracks = track_from(start)?;
        if tracks.frames() != n_frames - start {
            return Err(TrackError::Shape(format!(
                "tracks from frame {start} have {} frames, expected {}",
                tracks.frames(),
                n_frames - start
            )));
        }
        let hand = hand_points(&tracks, 2, cfg.hand_px);
        let Some(first) = split_by_motion(&tracks, cfg, &hand)?.into_iter().next() else {
            break;
        };
        out.push(start + first.start..start + first.end);
        // The next search starts where the hand sets off again after this action (so that it
        // is again what moves first), or on the action's last frame if the hand is lost.
        let resume = (first.end.max(2) - 1..tracks.frames() - 1)
            .find(|&f| {
                (0..tracks.points()).any(|p| {
                    let (a, va) = tracks.at(f, p);
                    let (b, vb) = tracks.at(f + 1, p);
                    hand[p] && va && vb && (b[0] - a[0]).hypot(b[1] - a[1]) > cfg.move_px
                })
            })
            .unwrap_or(first.end.max(2) - 1);
        start += resume;
    }
    Ok(out)
}

/// Is some point, visible at both ends of `range`, more than `moved_px` from where it was?
fn moved_any(tracks: &Tracks, range: Range<usize>, moved_px: f32, exclude: &[bool]) -> bool {
    let (first, last) = (range.start, range.end - 1);
    (0..tracks.points())
        .filter(|&p| !exclude.get(p).copied().unwrap_or(false))
        .any(|p| {
            let (a, va) = tracks.at(first, p);
            let (b, vb) = tracks.at(last, p);
            va && vb && (b[0] - a[0]).hypot(b[1] - a[1]) > moved_px
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 10 points; points 0..5 move during `a`, points 5..10 during `b` (2 px per frame).
    fn two_actions(frames: usize, a: Range<usize>, b: Range<usize>) -> Tracks {
        let mut xy = Vec::new();
        let mut pos = [[0.0f32; 2]; 10];
        for (p, q) in pos.iter_mut().enumerate() {
            *q = [10.0 + 10.0 * p as f32, 50.0];
        }
        for f in 0..frames {
            for (p, q) in pos.iter_mut().enumerate() {
                if (p < 5 && a.contains(&f)) || (p >= 5 && b.contains(&f)) {
                    q[1] += 2.0;
                }
            }
            xy.extend_from_slice(&pos);
        }
        Tracks::new(frames, 10, xy, vec![true; frames * 10]).unwrap()
    }

    #[test]
    fn hand_parts_hidden_at_the_start_are_the_hand_not_an_action() {
        // Point 0 is hidden in frame 1 (under the fingers), then moves with the hand at
        // 5 px/frame from frame 5 on; point 1 is the table, still.
        let frames = 10usize;
        let mut xy = Vec::new();
        let mut vis = Vec::new();
        for f in 0..frames {
            xy.push([50.0 + 5.0 * f.saturating_sub(4) as f32, 50.0]);
            xy.push([120.0, 120.0]);
            vis.extend([f != 1, true]);
        }
        let tracks = Tracks::new(frames, 2, xy, vis).unwrap();
        let cfg = SplitConfig::default();
        let seen_moving_early = early_movers(&tracks, 2, cfg.hand_px);
        assert!(
            !seen_moving_early[0],
            "hidden early on, so not seen moving early"
        );
        assert_eq!(
            split_by_motion(&tracks, &cfg, &seen_moving_early)
                .unwrap()
                .len(),
            1
        );
        let hand = hand_points(&tracks, 2, cfg.hand_px);
        assert_eq!(hand, vec![true, false]);
        assert!(split_by_motion(&tracks, &cfg, &hand).unwrap().is_empty());
    }

    #[test]
    fn two_separated_actions_give_two_clips() {
        let t = two_actions(40, 5..12, 20..30);
        let s = split_by_motion(&t, &SplitConfig::default(), &[]).unwrap();
        // Motion shows in frames 5..=11 and 20..=29; each clip starts a frame before (+1 pad).
        assert_eq!(s, vec![3..13, 18..31]);
    }

    #[test]
    fn a_short_pause_does_not_split_and_noise_is_dropped() {
        let t = two_actions(40, 5..12, 14..20);
        let s = split_by_motion(&t, &SplitConfig::default(), &[]).unwrap();
        assert_eq!(s.len(), 1, "{s:?}");
        // One frame of motion is below min_active.
        let t = two_actions(40, 5..6, 40..40);
        assert!(split_by_motion(&t, &SplitConfig::default(), &[])
            .unwrap()
            .is_empty());
    }

    #[test]
    fn retracking_finds_actions_that_first_frame_queries_miss() {
        // Points 0..5 move in frames 5..12; "points 5..10" only exist when re-queried after
        // frame 12 (before that they are hidden and still), and move in 20..30.
        let full = two_actions(40, 5..12, 20..30);
        let mut calls = Vec::new();
        let parts = split_retracking(40, &SplitConfig::default(), |s| {
            calls.push(s);
            let (t, n) = (40 - s, 10);
            let mut xy = Vec::new();
            let mut vis = Vec::new();
            for f in s..40 {
                for p in 0..n {
                    xy.push(full.at(f, p).0);
                    // Before re-querying, the second object is not tracked at all.
                    vis.push(p < 5 || s > 0);
                }
            }
            Tracks::new(t, n, xy, vis)
        })
        .unwrap();
        assert_eq!(parts, vec![3..13, 18..31]);
        assert_eq!(calls[..2], [0, 12]);
    }

    #[test]
    fn excluded_points_do_not_count() {
        let t = two_actions(40, 5..12, 20..30);
        let mut exclude = vec![false; 10];
        exclude[..5].iter_mut().for_each(|e| *e = true);
        let s = split_by_motion(&t, &SplitConfig::default(), &exclude).unwrap();
        assert_eq!(s, vec![18..31]);
        assert!(split_by_motion(&t, &SplitConfig::default(), &[true]).is_err());
    }
}
