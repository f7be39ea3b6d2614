//! Splitting a rearrangement video into actions from its frames alone, without point tracks.
//!
//! A person's hand moves in strokes and stands still between them: while it closes on an
//! object, after it lets go, between the slices of a twist. [`split_by_frames`] cuts the video
//! at those still moments (frame pairs in which almost no pixel changes) into *strokes*, and
//! asks of each stroke whether it changed the scene *for good*: a pixel whose last frame
//! differs from its first (the object's old place, now table; its new place) changed in exactly
//! one stroke if nothing covered it around that change — the stroke that carried, slid or
//! turned the object. A pixel the hand merely passes over, or rests on, returns to what it was,
//! or changes across several strokes (covered by the palm from the approach until the hand
//! leaves), and pins nothing. Strokes that changed at least a few dozen pixels this way are
//! action strokes; adjacent ones (the slices of one twist) are one action. A last stroke after
//! which the scene looks more like its start than before is the hand going away.
//!
//! A video whose last stroke does not go away ends with the arm over the scene, whose
//! footprint then looks changed for good by the approach: its first stroke is not counted.
//!
//! What it assumes: the camera is still and the hand pauses (for a frame) between reaching,
//! carrying and letting go.
//!
//! Why not tracks: a tracker must keep hold of the moved object's points while the hand
//! covers them, and Lucas–Kanade on our videos often does not (it loses them or lets the
//! hand drag table points along), so the track-based [`crate::split`] miscounts the actions
//! with its tracks where it counts them right with exact ones. What stays in the frames is the
//! before and after of the scene where the hand is not.

use std::ops::Range;

use crate::TrackError;

/// Thresholds of [`split_by_frames`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSplitConfig {
    /// A pixel differs between two frames when one of its channels differs by more than this
    /// (0–255 levels): above video-codec noise on still content, below the contrast of an
    /// object against the table.
    pub change_levels: u8,
    /// A frame pair is still (the hand paused) when at most this many pixels differ.
    pub still_pixels: usize,
    /// A stroke is an action when at least this many pixels changed for good in it and in no
    /// other stroke (counted after an erosion, below).
    pub min_changed_pixels: usize,
    /// Radius (pixels) of the square erosion applied to each stroke's changed pixels before
    /// counting: thin slivers (a forearm that ends a few pixels from where it started) vanish,
    /// an object's old and new place do not.
    pub erode_px: usize,
    /// Strokes of at most this many moving frame pairs are brief (the fingers closing or
    /// opening): a change that spans a main stroke and brief ones beside it is the main one's.
    pub brief_pairs: usize,
    /// A last stroke that leaves the scene nearer its first frame than it found it is the
    /// hand going away, not an action: a hand that comes to rest a centimetre from where it
    /// started leaves its forearm's outline as a change "made for good" by the withdrawal.
    /// And where the last stroke does not leave the scene so (the person stops with the arm
    /// over the table), the first stroke, which brought the arm there, is not an action
    /// either. (The first stroke is not ruled out otherwise: where the hand does not pause
    /// before it takes hold, the approach and the carry are one stroke.)
    pub hand_goes_away: bool,
    /// Frames added before and after each action (clipped to the video).
    pub pad: usize,
}

impl Default for FrameSplitConfig {
    fn default() -> Self {
        Self {
            change_levels: 24,
            still_pixels: 8,
            // Measured on 144 human videos (`reset-il track eval --human-videos 48`, seeds 0–2,
            // with the pinhole camera that shows lifts): strokes that are not actions change
            // at most 9 pixels for good, actions at least 17 (a cup lifted out of a box whose
            // lid was lifted first: its old place was under the lid, so only its new place
            // counts, and the hand covers most of that). 20 missed that one; with the
            // orthographic camera before, the gap was 11 to 34.
            min_changed_pixels: 12,
            erode_px: 1,
            brief_pairs: 2,
            hand_goes_away: true,
            pad: 1,
        }
    }
}

/// One stroke: the frames between two still moments, and how many pixels changed for good in
/// it (after the erosion).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stroke {
    /// Frames of the stroke: its first is the still frame before the motion, its last the
    /// frame where motion stopped.
    pub frames: Range<usize>,
    /// Pixels that changed for good during this stroke and no other.
    pub changed_pixels: usize,
    /// Fewer pixels differ from the video's first frame after the stroke than before it: the
    /// scene went back towards its start (a hand going away), nothing was set up.
    pub leaves_the_scene: bool,
}

/// The strokes of a video (`frames`: `width`×`height` RGB, row-major) and, per stroke, the
/// pixels it alone changed for good. See the module documentation.
pub fn strokes(
    frames: &[&[u8]],
    width: usize,
    height: usize,
    cfg: &FrameSplitConfig,
) -> Result<Vec<Stroke>, TrackError> {
    let len = width * height * 3;
    if width == 0 || height == 0 {
        return Err(TrackError::Shape(format!(
            "frames must be at least 1×1, got {width}×{height}"
        )));
    }
    if let Some((i, f)) = frames.iter().enumerate().find(|(_, f)| f.len() != len) {
        return Err(TrackError::Shape(format!(
            "frame {i} has {} bytes, expected {len} ({width}×{height} RGB)",
            f.len()
        )));
    }
    let differs = |a: &[u8], b: &[u8], px: usize| {
        (0..3).any(|c| a[3 * px + c].abs_diff(b[3 * px + c]) > cfg.change_levels)
    };
    // Motion between consecutive frames; strokes are the runs of moving frame pairs.
    let moving: Vec<bool> = frames
        .windows(2)
        .map(|w| {
            (0..width * height)
                .filter(|&p| differs(w[0], w[1], p))
                .count()
                > cfg.still_pixels
        })
        .collect();
    let mut spans: Vec<Range<usize>> = Vec::new();
    for (d, &m) in moving.iter().enumerate() {
        // Pair d joins frames d and d + 1.
        if !m {
            continue;
        }
        match spans.last_mut() {
            Some(s) if s.end == d + 1 => s.end = d + 2,
            _ => spans.push(d..d + 2),
        }
    }
    if spans.is_empty() {
        return Ok(Vec::new());
    }
    // The scene between strokes: state 0 before the first, state i + 1 after stroke i.
    let mut states: Vec<&[u8]> = vec![frames[spans[0].start]];
    states.extend(spans.iter().map(|s| frames[s.end - 1]));
    let (first, last) = (states[0], states[states.len() - 1]);
    // Per pixel, the one stroke that changed it for good, if any: the pixel looks as it did at
    // the start up to state a and as it does at the end from state a + 1.
    // Brief strokes (the fingers closing or opening, a press) may take part: a held object is
    // drawn lifted, so its pixels change a little when it is picked up and put down, around
    // the stroke that carried it.
    let brief: Vec<bool> = spans
        .iter()
        .map(|s| s.len() - 1 <= cfg.brief_pairs)
        .collect();
    let mut owner = vec![usize::MAX; width * height];
    for (p, o) in owner.iter_mut().enumerate() {
        if !differs(first, last, p) {
            continue;
        }
        // Strokes a..b changed the pixel: it looks as at the start up to state a and as at the
        // end from state b.
        let Some(a) = (0..states.len())
            .rev()
            .find(|&j| !differs(states[j], first, p))
        else {
            continue;
        };
        let Some(b) = (a + 1..states.len()).find(|&j| !differs(states[j], last, p)) else {
            continue;
        };
        let (mut a, mut b) = (a, b);
        while b - a > 1 && brief[a] {
            a += 1;
        }
        while b - a > 1 && brief[b - 1] {
            b -= 1;
        }
        if b - a == 1 {
            *o = a;
        }
    }
    let unlike_first: Vec<usize> = states
        .iter()
        .map(|s| {
            (0..width * height)
                .filter(|&p| differs(s, first, p))
                .count()
        })
        .collect();
    Ok(spans
        .into_iter()
        .enumerate()
        .map(|(i, frames)| Stroke {
            frames,
            changed_pixels: eroded_count(&owner, width, height, i, cfg.erode_px),
            leaves_the_scene: unlike_first[i + 1] < unlike_first[i],
        })
        .collect())
}

/// Pixels whose whole `(2r+1)²` neighbourhood belongs to stroke `i`.
fn eroded_count(owner: &[usize], width: usize, height: usize, i: usize, r: usize) -> usize {
    if width <= 2 * r || height <= 2 * r {
        return 0;
    }
    // Separable erosion: first along rows, then along columns.
    let mut rows = vec![false; width * height];
    for y in 0..height {
        let mut run = 0;
        for x in 0..width {
            run = if owner[y * width + x] == i {
                run + 1
            } else {
                0
            };
            if run > 2 * r {
                rows[y * width + x - r] = true;
            }
        }
    }
    let mut count = 0;
    for x in r..width - r {
        let mut run = 0;
        for y in 0..height {
            run = if rows[y * width + x] { run + 1 } else { 0 };
            if run > 2 * r {
                count += 1;
            }
        }
    }
    count
}

/// The frame ranges of the separate actions of a video, from its frames alone (see the module
/// documentation). Each range starts with the still frame before the action's motion.
pub fn split_by_frames(
    frames: &[&[u8]],
    width: usize,
    height: usize,
    cfg: &FrameSplitConfig,
) -> Result<Vec<Range<usize>>, TrackError> {
    let strokes = strokes(frames, width, height, cfg)?;
    Ok(actions_of(&strokes, frames.len(), cfg))
}

/// The actions that the [`strokes`] of a `frames`-long video make (what [`split_by_frames`]
/// returns, for a caller that also wants the strokes).
pub fn actions_of(strokes: &[Stroke], frames: usize, cfg: &FrameSplitConfig) -> Vec<Range<usize>> {
    let last_frame = frames.saturating_sub(1);
    let n = strokes.len();
    // The hand going away, or, where the last stroke does not leave the scene, still over it
    // at the end: then its arm's footprint there differs from the first frame, as if the
    // approach (the first stroke) had changed it for good.
    let hand_ends = cfg.hand_goes_away && n >= 2;
    let goes_away = n > 0 && strokes[n - 1].leaves_the_scene;
    let mut out: Vec<Range<usize>> = Vec::new();
    let mut previous_was_action = false;
    for (i, s) in strokes.iter().enumerate() {
        let hand_only = hand_ends && ((i + 1 == n && goes_away) || (i == 0 && !goes_away));
        let action = s.changed_pixels >= cfg.min_changed_pixels.max(1) && !hand_only;
        if action {
            let r = s.frames.start.saturating_sub(cfg.pad)
                ..(s.frames.end - 1 + cfg.pad).min(last_frame) + 1;
            match out.last_mut() {
                // Adjacent action strokes (the slices of one twist) are one action.
                Some(prev) if previous_was_action => prev.end = r.end,
                // Padding may make neighbours overlap by a frame or two: keep them disjoint.
                Some(prev) if r.start < prev.end => {
                    let start = prev.end.saturating_sub(1);
                    out.push(start..r.end);
                }
                _ => out.push(r),
            }
        }
        previous_was_action = action;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 96;
    const H: usize = 64;

    /// A scene: a textured table, square objects (colour, top-left corner) and a hand (a skin
    /// square with a forearm up to the top edge) at `hand`, if in view.
    fn frame(objects: &[([u8; 3], [usize; 2])], hand: Option<[usize; 2]>) -> Vec<u8> {
        let mut f = vec![0u8; W * H * 3];
        for y in 0..H {
            for x in 0..W {
                // Table texture: a fixed pseudo-random grain around mid-brown.
                let g = ((x * 7919 + y * 104_729) % 31) as u8;
                f[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&[150 + g, 110 + g, 80]);
            }
        }
        let mut fill = |x0: usize, y0: usize, w: usize, h: usize, c: [u8; 3]| {
            for y in y0..(y0 + h).min(H) {
                for x in x0..(x0 + w).min(W) {
                    f[3 * (y * W + x)..3 * (y * W + x) + 3].copy_from_slice(&c);
                }
            }
        };
        for (c, [x, y]) in objects {
            fill(*x, *y, 16, 16, *c);
        }
        if let Some([x, y]) = hand {
            fill(x + 2, 0, 4, y, [230, 180, 150]);
            fill(x, y, 8, 6, [230, 180, 150]);
        }
        f
    }

    const BLUE: [u8; 3] = [40, 60, 200];
    const GREEN: [u8; 3] = [30, 160, 60];

    /// Hand positions moving from `a` to `b` in `steps` frames (excluding `a`).
    fn path(a: [usize; 2], b: [usize; 2], steps: usize) -> Vec<[usize; 2]> {
        (1..=steps)
            .map(|i| {
                let t = i as f32 / steps as f32;
                [
                    (a[0] as f32 + t * (b[0] as f32 - a[0] as f32)).round() as usize,
                    (a[1] as f32 + t * (b[1] as f32 - a[1] as f32)).round() as usize,
                ]
            })
            .collect()
    }

    /// Two pick-and-places: the hand comes in, carries the blue square, pauses, fetches and
    /// carries the green one, and leaves. Returns the frames.
    fn two_moves(second_carry: bool) -> Vec<Vec<u8>> {
        let home = [44, 2];
        let (mut blue, mut green) = ([8usize, 40usize], [70usize, 40usize]);
        let mut frames = vec![frame(&[(BLUE, blue), (GREEN, green)], Some(home))];
        let mut hand = home;
        let mut go = |to: [usize; 2], carry: Option<usize>, frames: &mut Vec<Vec<u8>>| {
            for p in path(hand, to, 5) {
                match carry {
                    Some(0) => blue = [p[0] - 4, p[1] - 5],
                    Some(_) => green = [p[0] - 4, p[1] - 5],
                    None => {}
                }
                frames.push(frame(&[(BLUE, blue), (GREEN, green)], Some(p)));
            }
            hand = to;
            // The hand stands still for two frames.
            let last = frames[frames.len() - 1].clone();
            frames.extend([last.clone(), last]);
        };
        go([12, 45], None, &mut frames);
        go([34, 25], Some(0), &mut frames);
        go([74, 45], None, &mut frames);
        go([60, 25], second_carry.then_some(1), &mut frames);
        go(home, None, &mut frames);
        frames
    }

    fn refs(frames: &[Vec<u8>]) -> Vec<&[u8]> {
        frames.iter().map(Vec::as_slice).collect()
    }

    #[test]
    fn two_carries_are_two_actions_and_the_travels_are_none() {
        let frames = two_moves(true);
        let cfg = FrameSplitConfig::default();
        let s = strokes(&refs(&frames), W, H, &cfg).unwrap();
        // Five strokes of five moving frames, separated by the two still frames.
        let spans: Vec<Range<usize>> = s.iter().map(|s| s.frames.clone()).collect();
        assert_eq!(spans, vec![0..6, 7..13, 14..20, 21..27, 28..34]);
        let changed: Vec<usize> = s.iter().map(|s| s.changed_pixels).collect();
        // The approach, the travel between and the withdrawal change nothing for good.
        assert_eq!(
            [changed[0], changed[2], changed[4]],
            [0, 0, 0],
            "{changed:?}"
        );
        assert!(changed[1] > 40 && changed[3] > 40, "{changed:?}");
        // Each action starts a frame before its still frame (pad 1) and ends a frame after.
        assert_eq!(
            split_by_frames(&refs(&frames), W, H, &cfg).unwrap(),
            vec![6..14, 20..28]
        );
    }

    #[test]
    fn a_hand_that_moves_nothing_makes_no_action() {
        let frames = two_moves(false);
        let r = split_by_frames(&refs(&frames), W, H, &FrameSplitConfig::default()).unwrap();
        assert_eq!(r, vec![6..14], "only the blue square moved");
        // A video in which nothing moves at all.
        let still = vec![frame(&[(BLUE, [8, 40])], None); 6];
        assert!(
            split_by_frames(&refs(&still), W, H, &FrameSplitConfig::default())
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn adjacent_action_strokes_are_one_action() {
        // The blue square carried in two strokes with a pause between, no travel.
        let home = [44, 2];
        let mut frames = vec![frame(&[(BLUE, [8, 40])], Some(home))];
        let mut push = |h: [usize; 2], b: [usize; 2], n: usize| {
            for _ in 0..n {
                frames.push(frame(&[(BLUE, b)], Some(h)));
            }
        };
        for p in path(home, [12, 45], 4) {
            push(p, [8, 40], 1);
        }
        push([12, 45], [8, 40], 2);
        for p in path([12, 45], [32, 45], 4) {
            push(p, [p[0] - 4, p[1] - 5], 1);
        }
        push([32, 45], [28, 40], 2);
        for p in path([32, 45], [52, 45], 4) {
            push(p, [p[0] - 4, p[1] - 5], 1);
        }
        push([52, 45], [48, 40], 2);
        for p in path([52, 45], home, 4) {
            push(p, [48, 40], 1);
        }
        let cfg = FrameSplitConfig::default();
        let s = strokes(&refs(&frames), W, H, &cfg).unwrap();
        assert_eq!(s.len(), 4);
        assert!(s[1].changed_pixels > 0 && s[2].changed_pixels > 0, "{s:?}");
        assert_eq!(
            split_by_frames(&refs(&frames), W, H, &cfg).unwrap(),
            vec![5..18]
        );
    }

    #[test]
    fn a_brief_stroke_beside_the_carry_does_not_hide_its_change() {
        // The square is drawn lighter while held (lifted, nearer the light): picking it up and
        // putting it down are brief strokes of their own, and every pixel of its old and new
        // places changes across one of them and the carry.
        const LIFTED: [u8; 3] = [120, 140, 255];
        let home = [44, 2];
        let mut frames = vec![frame(&[(BLUE, [8, 40])], Some(home))];
        for p in path(home, [12, 45], 4) {
            frames.push(frame(&[(BLUE, [8, 40])], Some(p)));
        }
        let rest = frames[frames.len() - 1].clone();
        frames.push(rest);
        frames.push(frame(&[(LIFTED, [8, 40])], Some([12, 45]))); // picked up
        frames.push(frames[frames.len() - 1].clone());
        for p in path([12, 45], [40, 45], 5) {
            frames.push(frame(&[(LIFTED, [p[0] - 4, p[1] - 5])], Some(p)));
        }
        frames.push(frames[frames.len() - 1].clone());
        frames.push(frame(&[(BLUE, [36, 40])], Some([40, 45]))); // set down
        frames.push(frames[frames.len() - 1].clone());
        for p in path([40, 45], home, 5) {
            frames.push(frame(&[(BLUE, [36, 40])], Some(p)));
        }
        let cfg = FrameSplitConfig::default();
        let s = strokes(&refs(&frames), W, H, &cfg).unwrap();
        assert_eq!(s.len(), 5, "{s:?}");
        assert!(s[2].changed_pixels >= cfg.min_changed_pixels, "{s:?}");
        assert_eq!(
            split_by_frames(&refs(&frames), W, H, &cfg).unwrap().len(),
            1
        );
        // Without brief strokes taking part, the square's pixels pin no stroke.
        let strict = FrameSplitConfig {
            brief_pairs: 0,
            ..cfg
        };
        let s = strokes(&refs(&frames), W, H, &strict).unwrap();
        assert_eq!(s[2].changed_pixels, 0, "{s:?}");
    }

    #[test]
    fn a_hand_that_rests_off_its_start_is_going_away_not_acting() {
        // The hand carries the blue square, then goes back, but comes to rest 8 px right of
        // where it started: its outline there differs from the first frame for good.
        let (home, rest) = ([44, 2], [52, 2]);
        let mut frames = vec![frame(&[(BLUE, [8, 40])], Some(home))];
        let mut push = |h: [usize; 2], b: [usize; 2], n: usize| {
            for _ in 0..n {
                frames.push(frame(&[(BLUE, b)], Some(h)));
            }
        };
        for p in path(home, [12, 45], 4) {
            push(p, [8, 40], 1);
        }
        push([12, 45], [8, 40], 2);
        for p in path([12, 45], [40, 45], 5) {
            push(p, [p[0] - 4, p[1] - 5], 1);
        }
        push([40, 45], [36, 40], 2);
        // A look elsewhere, then away.
        for p in path([40, 45], [76, 40], 4) {
            push(p, [36, 40], 1);
        }
        push([76, 40], [36, 40], 2);
        for p in path([76, 40], rest, 5) {
            push(p, [36, 40], 1);
        }
        let cfg = FrameSplitConfig::default();
        let s = strokes(&refs(&frames), W, H, &cfg).unwrap();
        assert_eq!(s.len(), 4);
        let last = &s[3];
        assert!(last.changed_pixels >= cfg.min_changed_pixels, "{s:?}");
        assert!(last.leaves_the_scene && !s[1].leaves_the_scene, "{s:?}");
        assert_eq!(
            split_by_frames(&refs(&frames), W, H, &cfg).unwrap().len(),
            1
        );
        let naive = FrameSplitConfig {
            hand_goes_away: false,
            ..cfg
        };
        assert_eq!(
            split_by_frames(&refs(&frames), W, H, &naive).unwrap().len(),
            2
        );
    }

    #[test]
    fn an_arm_left_over_the_scene_is_not_an_action() {
        // The hand reaches the blue square, turns it green in place, and stays: its forearm
        // lies over the table in the last frame, where the first frame had none.
        let home = [44, 2];
        let mut frames = vec![frame(&[(BLUE, [60, 40])], Some(home))];
        for p in path(home, [64, 45], 5) {
            frames.push(frame(&[(BLUE, [60, 40])], Some(p)));
        }
        frames.push(frames[frames.len() - 1].clone());
        for c in [[35u8, 110, 130], GREEN, GREEN] {
            frames.push(frame(&[(c, [60, 40])], Some([64, 45])));
        }
        let cfg = FrameSplitConfig::default();
        let s = strokes(&refs(&frames), W, H, &cfg).unwrap();
        assert_eq!(s.len(), 2, "{s:?}");
        assert!(
            s[0].changed_pixels >= cfg.min_changed_pixels,
            "the arm: {s:?}"
        );
        assert!(!s[1].leaves_the_scene);
        let found = split_by_frames(&refs(&frames), W, H, &cfg).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
        assert!(found[0].start >= 5, "the turn, not the approach: {found:?}");
        let naive = FrameSplitConfig {
            hand_goes_away: false,
            ..cfg
        };
        // Without the rule the arm's arrival is an action stroke too, here merged with the
        // adjacent turn into one action that starts with the approach.
        assert_eq!(
            split_by_frames(&refs(&frames), W, H, &naive).unwrap(),
            vec![0..10]
        );
    }

    #[test]
    fn erosion_counts_only_pixels_with_a_whole_neighbourhood() {
        // A 5×4 block of stroke 0 and a 1-pixel line of stroke 0 elsewhere.
        let (w, h) = (12, 8);
        let mut owner = vec![usize::MAX; w * h];
        for y in 1..5 {
            for x in 1..6 {
                owner[y * w + x] = 0;
            }
        }
        for x in 0..w {
            owner[7 * w + x] = 0;
        }
        // Radius 1: the block's interior, 3×2; the line has no interior.
        assert_eq!(eroded_count(&owner, w, h, 0, 1), 6);
        assert_eq!(eroded_count(&owner, w, h, 0, 0), 20 + 12);
        assert_eq!(eroded_count(&owner, w, h, 1, 0), 0);
    }

    #[test]
    fn frames_of_the_wrong_size_are_refused() {
        let a = vec![0u8; W * H * 3];
        let b = vec![0u8; W * H * 3 - 1];
        let e = strokes(&[&a, &b], W, H, &FrameSplitConfig::default()).unwrap_err();
        assert!(e.to_string().contains("frame 1"), "{e}");
        assert!(strokes(&[&a], 0, H, &FrameSplitConfig::default()).is_err());
    }
}
