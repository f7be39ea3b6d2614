//! How well a point tracker follows simulated video, against ground truth from the simulator:
//! human rearrangement videos and robot-play clips are rendered on the fly with their
//! ground-truth tracks (20×20 query grid at 224×224), the tracker runs on the frames, and the
//! errors are counted on the points that lie on objects that move (static table points would
//! make any tracker look good).

use crate::gt_tracks::GroundTruthTracker;
use crate::IMAGE_SIZE;
use reset_agents::PlayAgent;
use reset_render::Renderer;
use reset_sim::rng::derive_seed;
use reset_sim::{play, Scene, SimRng};
use reset_tracks::{grid_queries, TrackError, Tracker, Tracks};
use serde::Serialize;

/// Query grid side (the paper's 20×20 = 400 points).
pub const GRID: usize = 20;
/// Length of the play clips (control steps).
pub const PLAY_CLIP_STEPS: usize = 80;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TrackEval {
    pub tracker: String,
    /// Median end-point error (pixels) over visible frames of points on moving objects.
    pub median_epe_px: f64,
    /// Mean end-point error (pixels), same points.
    pub mean_epe_px: f64,
    /// F1 of the predicted visibility against ground truth, on points of moving objects.
    pub visibility_f1: f64,
    /// Its precision (of the pairs predicted visible, the share truly visible) and recall
    /// (of the truly visible, the share predicted visible): which way a tracker errs.
    pub visibility_precision: f64,
    pub visibility_recall: f64,
    /// Fraction of those (point, frame) pairs within 1 px.
    pub within_1px: f64,
    pub clips: usize,
    pub frames: usize,
    /// (point, frame) pairs counted for the error.
    pub counted: usize,
    /// The same figures for each clip, in order (the human videos, then the play clips):
    /// where a tracker loses what it loses.
    pub per_clip: Vec<ClipScore>,
}

/// One clip's visibility and error figures (see [`TrackEval`]).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ClipScore {
    pub visibility_f1: f64,
    pub visibility_precision: f64,
    pub visibility_recall: f64,
    pub median_epe_px: f64,
    /// (point, frame) pairs of points on moving objects.
    pub counted: usize,
}

/// Visibility counts: true positives, false positives, false negatives.
#[derive(Debug, Clone, Copy, Default)]
struct Counts {
    tp: usize,
    fp: usize,
    fneg: usize,
}

impl Counts {
    fn add(&mut self, o: Counts) {
        self.tp += o.tp;
        self.fp += o.fp;
        self.fneg += o.fneg;
    }

    /// (F1, precision, recall).
    fn scores(&self) -> (f64, f64, f64) {
        let precision = self.tp as f64 / (self.tp + self.fp).max(1) as f64;
        let recall = self.tp as f64 / (self.tp + self.fneg).max(1) as f64;
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        (f1, precision, recall)
    }
}

/// The median of sorted `v` (0 when empty).
fn sorted_median(v: &[f64]) -> f64 {
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// One clip: its frames and ground-truth tracks.
pub struct Clip {
    pub frames: Vec<Vec<u8>>,
    pub truth: Tracks,
    /// Per query point: does it lie on an object that moves by more than 1 px?
    pub moving: Vec<bool>,
}

/// Render a clip from `scenes_first` and the scenes `run` pushes, with ground-truth tracks of a
/// `grid`×`grid` query grid.
pub(crate) fn clip_from(
    scenes_first: &Scene,
    grid: usize,
    run: impl FnOnce(&mut dyn FnMut(&Scene)),
) -> Result<Clip, TrackError> {
    let queries = grid_queries(IMAGE_SIZE as usize, IMAGE_SIZE as usize, grid);
    let mut renderer = Renderer::new(IMAGE_SIZE, IMAGE_SIZE);
    let mut frames = vec![renderer.render(scenes_first).rgb];
    let mut gt = GroundTruthTracker::new(scenes_first, IMAGE_SIZE, &queries);
    run(&mut |s: &Scene| {
        frames.push(renderer.render(s).rgb);
        gt.push(s);
    });
    let on_objects = gt.on_objects();
    let truth = gt.finish()?;
    let moving = (0..truth.points())
        .map(|p| {
            let xy = truth.point_xy(p);
            on_objects[p]
                && xy
                    .iter()
                    .any(|q| (q[0] - xy[0][0]).hypot(q[1] - xy[0][1]) > 1.0)
        })
        .collect();
    Ok(Clip {
        frames,
        truth,
        moving,
    })
}

/// Human videos (one per task and OOD variant in turn) and robot-play clips, `n` of each.
pub fn eval_clips(n: usize, seed: u64) -> Result<Vec<Clip>, crate::GenError> {
    let mut clips: Vec<Clip> = crate::play_labels::human_videos_in("track-eval", n, seed)?
        .into_iter()
        .map(|h| h.clip)
        .collect();
    for i in 0..n {
        let mut scene = play::play_scene(&mut SimRng::new(derive_seed(
            seed,
            "track-eval/play",
            i as u64,
        )));
        let mut agent = PlayAgent::new(derive_seed(seed, "track-eval/agent", i as u64));
        let first = scene.clone();
        let mut err = None;
        let clip = clip_from(&first, GRID, |push| {
            for _ in 0..PLAY_CLIP_STEPS {
                let Some(a) = agent.act_on(&scene) else { break };
                if let Err(e) = scene.step(&a) {
                    err = Some(e);
                    break;
                }
                push(&scene);
            }
        })?;
        if let Some(e) = err {
            return Err(e.into());
        }
        clips.push(clip);
    }
    Ok(clips)
}

/// Run `tracker` on every clip and score it.
pub fn evaluate(tracker: &mut dyn Tracker, clips: &[Clip]) -> Result<TrackEval, TrackError> {
    let refs: Vec<&Clip> = clips.iter().collect();
    let preds = track_clips(tracker, &refs, |_| {})?;
    score(tracker.name(), &preds, clips)
}

/// Run `tracker` on every clip (queries: the ground truth's first-frame positions);
/// `progress` is called after each clip.
pub fn track_clips(
    tracker: &mut dyn Tracker,
    clips: &[&Clip],
    mut progress: impl FnMut(usize),
) -> Result<Vec<Tracks>, TrackError> {
    clips
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let refs: Vec<&[u8]> = c.frames.iter().map(Vec::as_slice).collect();
            let queries: Vec<[f32; 2]> =
                (0..c.truth.points()).map(|p| c.truth.at(0, p).0).collect();
            let t = tracker.track(&refs, IMAGE_SIZE as usize, IMAGE_SIZE as usize, &queries);
            progress(i + 1);
            t
        })
        .collect()
}

/// Score predicted tracks (one per clip) against the clips' ground truth.
pub fn score(tracker: &str, preds: &[Tracks], clips: &[Clip]) -> Result<TrackEval, TrackError> {
    if preds.len() != clips.len() {
        return Err(TrackError::Shape(format!(
            "{} predicted tracks for {} clips",
            preds.len(),
            clips.len()
        )));
    }
    let (mut errors, mut total, mut frames, mut per_clip) =
        (Vec::new(), Counts::default(), 0usize, Vec::new());
    for (c, pred) in clips.iter().zip(preds) {
        if (pred.frames(), pred.points()) != (c.truth.frames(), c.truth.points()) {
            return Err(TrackError::Shape(format!(
                "predicted tracks are {}×{} (frames×points), the clip's truth {}×{}",
                pred.frames(),
                pred.points(),
                c.truth.frames(),
                c.truth.points()
            )));
        }
        frames += c.frames.len();
        let (mut counts, mut clip_errors) = (Counts::default(), Vec::new());
        for p in (0..c.truth.points()).filter(|&p| c.moving[p]) {
            for f in 1..c.truth.frames() {
                let (g, gv) = c.truth.at(f, p);
                let (q, qv) = pred.at(f, p);
                match (gv, qv) {
                    (true, true) => counts.tp += 1,
                    (false, true) => counts.fp += 1,
                    (true, false) => counts.fneg += 1,
                    _ => {}
                }
                if gv {
                    clip_errors.push(((g[0] - q[0]).hypot(g[1] - q[1])) as f64);
                }
            }
        }
        clip_errors.sort_by(f64::total_cmp);
        let (f1, precision, recall) = counts.scores();
        per_clip.push(ClipScore {
            visibility_f1: f1,
            visibility_precision: precision,
            visibility_recall: recall,
            median_epe_px: sorted_median(&clip_errors),
            counted: clip_errors.len(),
        });
        total.add(counts);
        errors.extend(clip_errors);
    }
    errors.sort_by(f64::total_cmp);
    let n = errors.len().max(1) as f64;
    let (f1, precision, recall) = total.scores();
    Ok(TrackEval {
        tracker: tracker.to_string(),
        median_epe_px: sorted_median(&errors),
        mean_epe_px: errors.iter().sum::<f64>() / n,
        visibility_f1: f1,
        visibility_precision: precision,
        visibility_recall: recall,
        within_1px: errors.iter().filter(|&&e| e <= 1.0).count() as f64 / n,
        clips: clips.len(),
        frames,
        counted: errors.len(),
        per_clip,
    })
}

/// A "tracker" that returns the ground truth it was built with (for testing the scoring).
pub struct Oracle(pub Vec<Tracks>, pub usize);

impl Tracker for Oracle {
    fn name(&self) -> &str {
        "gt"
    }
    fn track(
        &mut self,
        _: &[&[u8]],
        _: usize,
        _: usize,
        _: &[[f32; 2]],
    ) -> Result<Tracks, TrackError> {
        let t = self.0[self.1].clone();
        self.1 += 1;
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_truth_scores_perfectly_and_a_frozen_tracker_does_not() {
        let clips = eval_clips(1, 5).unwrap();
        assert_eq!(clips.len(), 2);
        assert!(
            clips.iter().all(|c| c.moving.iter().any(|&m| m)),
            "every clip has moving points"
        );
        let mut oracle = Oracle(clips.iter().map(|c| c.truth.clone()).collect(), 0);
        let e = evaluate(&mut oracle, &clips).unwrap();
        assert_eq!(e.median_epe_px, 0.0);
        assert_eq!(e.visibility_f1, 1.0);
        assert_eq!(e.per_clip.len(), 2);
        assert!(e
            .per_clip
            .iter()
            .all(|c| c.visibility_f1 == 1.0 && c.counted > 0));
        assert_eq!(
            e.per_clip.iter().map(|c| c.counted).sum::<usize>(),
            e.counted
        );
        // A tracker that never moves its points is wrong on moving objects.
        struct Frozen;
        impl Tracker for Frozen {
            fn name(&self) -> &str {
                "frozen"
            }
            fn track(
                &mut self,
                f: &[&[u8]],
                _: usize,
                _: usize,
                q: &[[f32; 2]],
            ) -> Result<Tracks, TrackError> {
                let xy = (0..f.len()).flat_map(|_| q.iter().copied()).collect();
                Tracks::new(f.len(), q.len(), xy, vec![true; f.len() * q.len()])
            }
        }
        let e = evaluate(&mut Frozen, &clips).unwrap();
        assert!(e.median_epe_px > 1.0, "{e:?}");
        // It calls every point visible: nothing truly visible is missed.
        assert_eq!(e.visibility_recall, 1.0);
        assert!(e.per_clip.iter().all(|c| c.visibility_recall == 1.0));
    }

    #[test]
    fn visibility_scores_are_precision_recall_and_their_harmonic_mean() {
        // By hand: 6 true positives, 2 false positives, 4 false negatives: precision 6/8 =
        // 0.75, recall 6/10 = 0.6, F1 2·0.75·0.6 / 1.35 = 2/3.
        let c = Counts {
            tp: 6,
            fp: 2,
            fneg: 4,
        };
        let (f1, precision, recall) = c.scores();
        assert!((precision - 0.75).abs() < 1e-12 && (recall - 0.6).abs() < 1e-12);
        assert!((f1 - 2.0 / 3.0).abs() < 1e-12, "{f1}");
        assert_eq!(Counts::default().scores(), (0.0, 0.0, 0.0));
    }
}
