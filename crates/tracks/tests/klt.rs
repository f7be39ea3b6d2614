//! KLT accuracy, visibility, determinism and input checks on synthetic sequences with known
//! motion.

use reset_tracks::klt::{KltConfig, KltTracker, LossReason};
use reset_tracks::{grid_queries, synth, TrackError, Tracker, Tracks};

const W: usize = 224;
const H: usize = 224;

fn refs(frames: &[Vec<u8>]) -> Vec<&[u8]> {
    frames.iter().map(|f| f.as_slice()).collect()
}

/// Is `p` at least `margin` px inside the frame?
fn interior(p: [f32; 2], margin: f32) -> bool {
    p[0] >= margin && p[0] <= W as f32 - margin && p[1] >= margin && p[1] <= H as f32 - margin
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

fn median(mut v: Vec<f32>) -> f32 {
    assert!(!v.is_empty());
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

struct Accuracy {
    /// Median end-point error over visible (frame ≥ 1, point) entries whose true position
    /// stays interior.
    median: f32,
    /// The same in the last frame only.
    median_last: f32,
    /// Largest such error.
    max: f32,
    /// Fraction of interior entries that are visible.
    visible: f32,
}

fn accuracy(tracks: &Tracks, truth: &[Vec<[f32; 2]>], margin: f32) -> Accuracy {
    let (mut all, mut last, mut total, mut vis) = (vec![], vec![], 0usize, 0usize);
    for (t, tt) in truth.iter().enumerate().skip(1) {
        for (i, &g) in tt.iter().enumerate() {
            if !truth[..=t].iter().all(|f| interior(f[i], margin)) {
                continue;
            }
            total += 1;
            let (p, v) = tracks.at(t, i);
            if v {
                vis += 1;
                all.push(dist(p, g));
                if t + 1 == truth.len() {
                    last.push(dist(p, g));
                }
            }
        }
    }
    Accuracy {
        max: all.iter().copied().fold(0.0, f32::max),
        median: median(all),
        median_last: median(last),
        visible: vis as f32 / total as f32,
    }
}

fn run(cfg: KltConfig, frames: &[Vec<u8>], q: &[[f32; 2]]) -> Tracks {
    KltTracker::new(cfg)
        .unwrap()
        .track(&refs(frames), W, H, q)
        .unwrap()
}

#[test]
fn subpixel_translation() {
    let tex = synth::Texture::new(11, 32);
    let q = grid_queries(W, H, 20);
    let (frames, truth) = synth::translating(&tex, W, H, 10, [1.3, -0.7], &q);
    let tracks = run(KltConfig::default(), &frames, &q);
    assert_eq!((tracks.frames(), tracks.points()), (10, 400));
    assert_eq!(tracks.frame_xy(0), q.as_slice());
    let a = accuracy(&tracks, &truth, 10.0);
    println!(
        "translation (1.3, -0.7) px/frame, 10 frames: median EPE {:.4} px (last frame {:.4}), max {:.3}, visible {:.3}",
        a.median, a.median_last, a.max, a.visible
    );
    assert!(a.median < 0.1, "median error {}", a.median);
    assert!(
        a.median_last < 0.1,
        "median error in last frame {}",
        a.median_last
    );
    assert!(a.max < 1.0, "max error {}", a.max);
    assert!(
        a.visible > 0.97,
        "only {} of interior points visible",
        a.visible
    );
}

#[test]
fn large_translation_needs_the_pyramid() {
    let tex = synth::Texture::new(12, 32);
    let q = grid_queries(W, H, 20);
    let (frames, truth) = synth::translating(&tex, W, H, 8, [4.6, -2.1], &q);
    let tracks = run(KltConfig::default(), &frames, &q);
    let a = accuracy(&tracks, &truth, 10.0);
    println!(
        "translation (4.6, -2.1) px/frame, 3 levels: median EPE {:.4} px (last {:.4}), max {:.3}, visible {:.3}",
        a.median, a.median_last, a.max, a.visible
    );
    assert!(a.median < 0.1, "median error {}", a.median);
    assert!(a.max < 1.0, "max error {}", a.max);
    assert!(a.visible > 0.95, "only {} visible", a.visible);
    // Without the pyramid the same motion is mostly lost (the forward–backward check catches
    // the wrong matches).
    // (Without looking for lost points again, which would find some of them.)
    let single = KltConfig {
        levels: 1,
        revive: false,
        ..KltConfig::default()
    };
    let tracks = run(single, &frames, &q);
    let a1 = accuracy(&tracks, &truth, 10.0);
    println!("  same with 1 level: visible {:.3}", a1.visible);
    // (OpenCV's calcOpticalFlowPyrLK with maxLevel 0 keeps 91.5% here.)
    assert!(
        a1.visible < a.visible - 0.04,
        "1 level kept {} visible",
        a1.visible
    );
}

#[test]
fn rotation_two_degrees_per_frame() {
    let tex = synth::Texture::new(13, 32);
    let q = grid_queries(W, H, 20);
    let (frames, truth) = synth::rotating(&tex, W, H, 8, 2.0, &q);
    let tracks = run(KltConfig::default(), &frames, &q);
    let a = accuracy(&tracks, &truth, 10.0);
    let step = accuracy(&tracks, &truth[..2], 10.0);
    println!(
        "rotation 2 deg/frame, 8 frames: median EPE {:.4} px (after one step {:.4}, last frame {:.4}), max {:.3}, visible {:.3}",
        a.median, step.median, a.median_last, a.max, a.visible
    );
    // A translational window drifts under rotation: the error grows by about 0.07 px per
    // frame here, exactly as with OpenCV's calcOpticalFlowPyrLK on the same frames.
    assert!(
        step.median < 0.1,
        "median error after one step {}",
        step.median
    );
    assert!(a.median < 0.3, "median error {}", a.median);
    assert!(
        a.median_last < 0.6,
        "median error in last frame {}",
        a.median_last
    );
    assert!(a.visible > 0.95, "only {} visible", a.visible);
}

#[test]
fn points_leaving_the_image_become_invisible() {
    let tex = synth::Texture::new(14, 32);
    let q = grid_queries(W, H, 20);
    let (frames, truth) = synth::translating(&tex, W, H, 12, [6.0, 1.5], &q);
    // Without carrying lost points along or looking for them again, so that "lost" means
    // "stays where it was lost".
    let mut tracker = KltTracker::new(KltConfig {
        recover: false,
        revive: false,
        ..KltConfig::default()
    })
    .unwrap();
    let (tracks, losses) = tracker.track_with_losses(&refs(&frames), W, H, &q).unwrap();
    let (mut left, mut lost_after_leaving) = (0, 0);
    for (t, tt) in truth.iter().enumerate() {
        for (i, &g) in tt.iter().enumerate() {
            let (p, v) = tracks.at(t, i);
            let outside = !(g[0] >= 0.0 && g[0] < W as f32 && g[1] >= 0.0 && g[1] < H as f32);
            if outside {
                left += 1;
                assert!(
                    !v,
                    "point {i} frame {t}: true {g:?} is outside but visible at {p:?}"
                );
                lost_after_leaving += 1;
            }
            if v {
                assert!(
                    dist(p, g) < 1.0,
                    "point {i} frame {t}: visible at {p:?}, true {g:?}"
                );
            }
            // Once lost, always lost, at the last position.
            if t > 0 && !tracks.at(t - 1, i).1 {
                assert_eq!(tracks.at(t, i), (tracks.at(t - 1, i).0, false));
            }
        }
    }
    assert!(left > 100, "only {left} (frame, point) entries outside");
    assert_eq!(left, lost_after_leaving);
    let a = accuracy(&tracks, &truth, 10.0);
    assert!(
        a.visible > 0.95,
        "only {} of the interior visible",
        a.visible
    );
    let reasons: Vec<LossReason> = losses.iter().flatten().map(|l| l.reason).collect();
    assert!(reasons.len() >= 40, "{} lost", reasons.len());
    assert!(
        reasons.iter().all(|r| matches!(
            r,
            LossReason::LeftImage | LossReason::OutOfBounds | LossReason::ForwardBackward
        )),
        "{reasons:?}"
    );
}

const SQUARE: (f32, f32, f32, f32) = (80.0, 150.0, 70.0, 140.0);

/// Paints the flat grey square `SQUARE` over `frame`.
fn paint_square(frame: &mut [u8]) {
    let (x0, x1, y0, y1) = SQUARE;
    for y in y0 as usize..y1 as usize {
        for x in x0 as usize..x1 as usize {
            frame[(y * W + x) * 3..(y * W + x) * 3 + 3].copy_from_slice(&[120, 120, 120]);
        }
    }
}

/// Signed distance from `p` to the edge of `SQUARE` (negative inside).
fn sd(p: [f32; 2]) -> f32 {
    let (x0, x1, y0, y1) = SQUARE;
    let dx = (x0 - p[0]).max(p[0] - x1);
    let dy = (y0 - p[1]).max(p[1] - y1);
    if dx < 0.0 && dy < 0.0 {
        dx.max(dy)
    } else {
        (dx.max(0.0).powi(2) + dy.max(0.0).powi(2)).sqrt()
    }
}

#[test]
fn points_uncovered_again_are_found_where_they_are() {
    // A translating texture covered in its middle by a static flat square during frames
    // 5..9: the covered points are invisible while covered and visible again, on the texture,
    // once it is gone; without revival they stay lost.
    let tex = synth::Texture::new(16, 32);
    let q = grid_queries(W, H, 20);
    let (mut frames, truth) = synth::translating(&tex, W, H, 14, [1.5, 0.8], &q);
    for f in &mut frames[5..9] {
        paint_square(f);
    }
    let covered: Vec<_> = (0..q.len())
        .filter(|&i| (5..9).all(|t| sd(truth[t][i]) < -8.0))
        .collect();
    assert!(covered.len() >= 9, "{covered:?}");
    let tracks = run(KltConfig::default(), &frames, &q);
    let (mut back, mut seen) = (0, 0);
    for &i in &covered {
        for t in 5..9 {
            assert!(
                !tracks.at(t, i).1,
                "point {i} frame {t} is covered but visible"
            );
        }
        for (t, tt) in truth.iter().enumerate().skip(10) {
            let (p, vis) = tracks.at(t, i);
            seen += 1;
            if vis {
                back += 1;
                assert!(
                    dist(p, tt[i]) < 0.5,
                    "point {i} frame {t}: revived at {p:?}, true {:?}",
                    tt[i]
                );
            }
        }
    }
    println!("uncovered again: {back} of {seen} entries visible");
    assert!(
        back as f32 > 0.9 * seen as f32,
        "{back} of {seen} visible again"
    );
    let off = run(
        KltConfig {
            revive: false,
            ..KltConfig::default()
        },
        &frames,
        &q,
    );
    assert!(covered.iter().all(|&i| !off.at(13, i).1));
}

#[test]
fn points_covered_by_an_appearing_flat_occluder_become_invisible() {
    // A translating texture; from frame 5 on a static flat square covers its middle.
    let tex = synth::Texture::new(15, 32);
    let q = grid_queries(W, H, 20);
    let (mut frames, truth) = synth::translating(&tex, W, H, 10, [1.5, 0.8], &q);
    for f in &mut frames[5..] {
        paint_square(f);
    }
    let mut tracker = KltTracker::default();
    let (tracks, losses) = tracker.track_with_losses(&refs(&frames), W, H, &q).unwrap();
    let (mut hidden, mut clear, mut clear_visible) = (0, 0, 0);
    for (t, tt) in truth.iter().enumerate().skip(1) {
        for (i, &g) in tt.iter().enumerate() {
            let (p, vis) = tracks.at(t, i);
            // Covered deep (the whole window flat) when the square appears: lost for good.
            // (Points covered only near its edge may stick to the edge instead.)
            if t >= 5 && sd(truth[5][i]) < -8.0 {
                hidden += 1;
                assert!(
                    !vis,
                    "point {i} frame {t}: true {g:?} is covered but visible at {p:?}"
                );
            }
            if truth[..=t]
                .iter()
                .all(|f| sd(f[i]) > 12.0 && interior(f[i], 10.0))
            {
                clear += 1;
                if vis {
                    clear_visible += 1;
                    assert!(
                        dist(p, g) < 0.5,
                        "point {i} frame {t}: at {p:?}, true {g:?}"
                    );
                }
            }
        }
    }
    println!("appearing occluder: {hidden} covered entries all invisible, {clear_visible} of {clear} clear entries visible");
    assert!(hidden > 40, "only {hidden} covered entries");
    assert!(
        clear_visible as f32 > 0.97 * clear as f32,
        "{clear_visible} of {clear} clear entries visible"
    );
    let covered: Vec<_> = (0..q.len()).filter(|&i| sd(truth[5][i]) < -8.0).collect();
    assert!(covered.len() >= 9, "{covered:?}");
    for &i in &covered {
        let l = losses[i].expect("covered point must be lost");
        assert_eq!(l.frame, 5, "point {i}: {l:?}");
        assert!(
            matches!(
                l.reason,
                LossReason::MinEigenvalue | LossReason::ForwardBackward
            ),
            "point {i}: {l:?}"
        );
    }
}

#[test]
fn points_sliding_under_a_static_occluder() {
    // The texture slides under a static flat square. Points on the flat square are lost at
    // once (eigenvalue test), and no visible point is ever placed deep on it. Points that
    // slide towards it tend to stick to its static edge: they move consistently both ways,
    // so the forward–backward test keeps them (a KLT limitation, OpenCV's too); the optional
    // appearance test (`max_residual`) catches most of them.
    let tex = synth::Texture::new(15, 32);
    let q = grid_queries(W, H, 20);
    let (mut frames, truth) = synth::translating(&tex, W, H, 12, [2.5, 1.5], &q);
    for f in &mut frames {
        paint_square(f);
    }
    let mut tracker = KltTracker::default();
    let (tracks, losses) = tracker.track_with_losses(&refs(&frames), W, H, &q).unwrap();
    let (mut on_patch, mut clear, mut clear_visible) = (0, 0, 0);
    for (t, tt) in truth.iter().enumerate().skip(1) {
        for (i, &g) in tt.iter().enumerate() {
            let (p, vis) = tracks.at(t, i);
            if vis && sd(p) < -8.0 {
                on_patch += 1;
            }
            if truth[..=t]
                .iter()
                .all(|f| sd(f[i]) > 12.0 && interior(f[i], 10.0))
            {
                clear += 1;
                if vis {
                    clear_visible += 1;
                    assert!(
                        dist(p, g) < 0.5,
                        "point {i} frame {t}: at {p:?}, true {g:?}"
                    );
                }
            }
        }
    }
    assert_eq!(on_patch, 0, "visible points placed deep on the flat patch");
    assert!(
        clear_visible as f32 > 0.97 * clear as f32,
        "{clear_visible} of {clear} clear entries visible"
    );
    let mut on_square = 0;
    for (i, &g) in q.iter().enumerate() {
        if sd(g) < -8.0 {
            on_square += 1;
            let l = losses[i].expect("query on the flat square must be lost");
            assert_eq!(
                (l.frame, l.reason),
                (1, LossReason::MinEigenvalue),
                "point {i}"
            );
        }
    }
    assert!(on_square >= 16, "{on_square}");
    let wrong = |t: &Tracks| {
        (1..t.frames())
            .flat_map(|f| (0..t.points()).map(move |i| (f, i)))
            .filter(|&(f, i)| t.at(f, i).1 && dist(t.at(f, i).0, truth[f][i]) > 1.0)
            .count()
    };
    // The comparison is of the two tests alone, without the rigid carry's own revivals.
    let plain = KltConfig {
        rigid: false,
        ..KltConfig::default()
    };
    let strict = KltConfig {
        max_residual: 2.0,
        ..plain.clone()
    };
    let wrong_default = wrong(&tracks);
    let (wrong_fb, wrong_strict) = (
        wrong(&run(plain, &frames, &q)),
        wrong(&run(strict, &frames, &q)),
    );
    println!("wrong with the default config: {wrong_default}");
    // The rigid carry's turned-patch revivals add some of their own near the square's static
    // edge (458 vs 350 when this was written): the price of finding turned objects again.
    assert!(
        wrong_default < 2 * wrong_fb,
        "{wrong_default} vs {wrong_fb}"
    );
    println!(
        "sliding occluder: {clear_visible} of {clear} clear entries visible; visible but > 1 px off: \
         {wrong_fb} (forward-backward only), {wrong_strict} (with max_residual 2)"
    );
    assert!(wrong_strict * 4 < wrong_fb, "{wrong_strict} vs {wrong_fb}");
}

#[test]
fn textureless_frames_lose_every_point_by_the_eigenvalue_test() {
    let frame = vec![97u8; W * H * 3];
    let frames = vec![frame.as_slice(); 3];
    let q = grid_queries(W, H, 20);
    let mut tracker = KltTracker::default();
    let (tracks, losses) = tracker.track_with_losses(&frames, W, H, &q).unwrap();
    assert!(tracks.frame_visible(0).iter().all(|&v| v));
    assert!(tracks.frame_visible(1).iter().all(|&v| !v));
    assert!(tracks.frame_visible(2).iter().all(|&v| !v));
    assert_eq!(
        tracks.frame_xy(2),
        q.as_slice(),
        "lost points keep their last position"
    );
    for l in &losses {
        let l = l.expect("lost");
        assert_eq!((l.frame, l.reason), (1, LossReason::MinEigenvalue));
    }
    // A faint texture (below 1e-4 in OpenCV's units) is also rejected; a strong one is not.
    let tex = synth::Texture::new(16, 32);
    let faint = |s: f32| -> Vec<u8> {
        let mut f = tex.render(W, H, |x, y| [x, y]);
        for v in &mut f {
            *v = (100.0 + (*v as f32 - 128.0) * s).round() as u8;
        }
        f
    };
    let (lost_faint, lost_strong) = {
        let a = faint(0.004);
        let b = faint(1.0);
        let mut t = KltTracker::default();
        let tf = t.track(&[&a, &a], W, H, &q).unwrap();
        let ts = t.track(&[&b, &b], W, H, &q).unwrap();
        (
            tf.frame_visible(1).iter().filter(|&&v| !v).count(),
            ts.frame_visible(1).iter().filter(|&&v| !v).count(),
        )
    };
    assert_eq!(
        lost_faint, 400,
        "a 0.4% contrast texture must be untrackable"
    );
    assert_eq!(lost_strong, 0);
}

#[test]
fn deterministic_and_simd_independent() {
    let tex = synth::Texture::new(17, 32);
    let q = grid_queries(W, H, 20);
    let (frames, _) = synth::rotating(&tex, W, H, 5, 1.5, &q);
    let mut a = KltTracker::default();
    let t1 = a.track(&refs(&frames), W, H, &q).unwrap();
    // Same tracker reused (warm buffers), a fresh one, and the portable build.
    let t2 = a.track(&refs(&frames), W, H, &q).unwrap();
    let t3 = KltTracker::default()
        .track(&refs(&frames), W, H, &q)
        .unwrap();
    let mut portable = KltTracker::default();
    portable.set_simd(false);
    let t4 = portable.track(&refs(&frames), W, H, &q).unwrap();
    let bits = |t: &Tracks| -> Vec<u32> {
        t.xy()
            .iter()
            .flat_map(|p| [p[0].to_bits(), p[1].to_bits()])
            .collect()
    };
    for (name, t) in [("reused", &t2), ("fresh", &t3), ("portable", &t4)] {
        assert_eq!(bits(&t1), bits(t), "{name}");
        assert_eq!(t1.visible(), t.visible(), "{name}");
    }
    // A different size in between must not disturb the reused buffers.
    let small: Vec<Vec<u8>> = frames.iter().map(|f| f[..64 * 64 * 3].to_vec()).collect();
    a.track(&refs(&small), 64, 64, &grid_queries(64, 64, 4))
        .unwrap();
    assert_eq!(bits(&t1), bits(&a.track(&refs(&frames), W, H, &q).unwrap()));
}

#[test]
fn single_frame_and_no_queries() {
    let tex = synth::Texture::new(18, 8);
    let f = tex.render(32, 24, |x, y| [x, y]);
    let q = [[3.0, 4.0], [31.9, 23.9]];
    let t = KltTracker::default().track(&[&f], 32, 24, &q).unwrap();
    assert_eq!((t.frames(), t.points()), (1, 2));
    assert_eq!(t.xy(), &q);
    assert_eq!(t.visible(), &[true, true]);
    let t = KltTracker::default().track(&[&f, &f], 32, 24, &[]).unwrap();
    assert_eq!((t.frames(), t.points()), (2, 0));
    // Tiny frames (smaller than the window) still work on one level.
    let tr = KltTracker::default();
    assert_eq!(tr.effective_levels(224, 224), 3);
    assert_eq!(tr.effective_levels(40, 224), 2);
    assert_eq!(tr.effective_levels(8, 8), 1);
    let f = tex.render(8, 8, |x, y| [x, y]);
    let t = KltTracker::default()
        .track(&[&f, &f], 8, 8, &[[4.0, 4.0]])
        .unwrap();
    assert!(t.at(1, 0).1);
    assert!(dist(t.at(1, 0).0, [4.0, 4.0]) < 0.05, "{:?}", t.at(1, 0));
}

#[test]
fn bad_input_gives_typed_errors() {
    let mut tr = KltTracker::default();
    let f = vec![0u8; 16 * 8 * 3];
    let e = tr.track(&[], 16, 8, &[[1.0, 1.0]]).unwrap_err();
    assert!(matches!(e, TrackError::NoFrames), "{e}");
    assert!(e.to_string().contains("no frames"), "{e}");
    let e = tr.track(&[&f, &f[..100]], 16, 8, &[]).unwrap_err();
    assert!(
        matches!(
            e,
            TrackError::FrameLength {
                index: 1,
                actual: 100,
                expected: 384,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        "frame 1 has 100 bytes, expected 384 (16x8 RGB24 = width*height*3)"
    );
    let e = tr.track(&[&f], 0, 8, &[]).unwrap_err();
    assert!(
        matches!(
            e,
            TrackError::EmptyFrame {
                width: 0,
                height: 8
            }
        ),
        "{e}"
    );
    for bad in [
        [16.0, 2.0],
        [2.0, 8.0],
        [-1.0, 2.0],
        [2.0, f32::INFINITY],
        [f32::NAN, 0.0],
    ] {
        let e = tr
            .track(&[&f, &f], 16, 8, &[[1.0, 1.0], [2.0, 2.0], bad])
            .unwrap_err();
        assert!(
            matches!(e, TrackError::QueryOutside { index: 2, .. }),
            "{bad:?}: {e}"
        );
        assert!(e.to_string().starts_with("query 2 at ("), "{e}");
        assert!(e.to_string().contains("outside the 16x8 frame"), "{e}");
    }
    for (cfg, needle) in [
        (
            KltConfig {
                window: 14,
                ..KltConfig::default()
            },
            "window = 14",
        ),
        (
            KltConfig {
                levels: 0,
                ..KltConfig::default()
            },
            "levels = 0",
        ),
        (
            KltConfig {
                iterations: 0,
                ..KltConfig::default()
            },
            "iterations = 0",
        ),
        (
            KltConfig {
                epsilon: f32::NAN,
                ..KltConfig::default()
            },
            "epsilon = NaN",
        ),
        (
            KltConfig {
                fb_threshold: 0.0,
                ..KltConfig::default()
            },
            "fb_threshold = 0",
        ),
        (
            KltConfig {
                min_eig: -1.0,
                ..KltConfig::default()
            },
            "min_eig = -1",
        ),
        (
            KltConfig {
                max_residual: 0.0,
                ..KltConfig::default()
            },
            "max_residual = 0",
        ),
    ] {
        let e = KltTracker::new(cfg).unwrap_err();
        assert!(matches!(e, TrackError::InvalidConfig(_)), "{e}");
        assert!(e.to_string().contains(needle), "{e} lacks {needle}");
    }
}

#[test]
fn tracker_name() {
    assert_eq!(KltTracker::default().name(), "klt");
}

#[test]
#[ignore = "speed benchmark; run with --release -- --ignored --nocapture"]
fn bench_speed() {
    // Warm-up, then the measured runs, best of three (the machine may be shared).
    reset_tracks::bench(20);
    for simd in [true, false] {
        let best = (0..3)
            .map(|_| reset_tracks::klt::bench_with(300, simd))
            .min_by(|a, b| a.seconds.total_cmp(&b.seconds))
            .unwrap();
        println!(
            "KLT bench (1 thread, {} points, {}x{}, 3 levels, 15x15, forward-backward, simd={}): {:.1} pairs/s, {:.3} ms/pair, {:.0}% visible after {} pairs",
            best.points, best.size, best.size, best.simd, best.pairs_per_s, best.ms_per_pair,
            100.0 * best.visible_at_end, best.pairs
        );
        assert!(best.visible_at_end > 0.9, "{best:?}");
    }
}

#[test]
fn lost_points_are_carried_by_their_live_neighbours() {
    // A textured plane translating 2 px per frame with a flat 30×30 square painted on it:
    // the points inside the square have nothing to track and are lost at once; carried by
    // the median motion of their textured neighbours they still end where the truth is.
    let tex = synth::Texture::new(21, 32);
    let q = grid_queries(W, H, 20);
    let v = [2.0f32, 1.0];
    let (mut frames, truth) = synth::translating(&tex, W, H, 10, v, &q);
    for (t, f) in frames.iter_mut().enumerate() {
        let (x0, y0) = (80.0 + v[0] * t as f32, 80.0 + v[1] * t as f32);
        for y in 0..H {
            for x in 0..W {
                let (fx, fy) = (x as f32 + 0.5, y as f32 + 0.5);
                if fx >= x0 && fx < x0 + 30.0 && fy >= y0 && fy < y0 + 30.0 {
                    f[(y * W + x) * 3..(y * W + x) * 3 + 3].copy_from_slice(&[128, 128, 128]);
                }
            }
        }
    }
    let last = frames.len() - 1;
    let plain = KltTracker::new(KltConfig {
        recover: false,
        ..KltConfig::default()
    })
    .unwrap()
    .track(&refs(&frames), W, H, &q)
    .unwrap();
    // The lost points: those in the square's interior (windows near its edge still see
    // texture and track).
    let in_square = |p: [f32; 2]| (80.0..110.0).contains(&p[0]) && (80.0..110.0).contains(&p[1]);
    let inside: Vec<usize> = (0..q.len())
        .filter(|&i| in_square(q[i]) && !plain.at(last, i).1)
        .collect();
    assert!(!inside.is_empty(), "no point in the flat square was lost");
    for recover in [false, true] {
        let mut tracker = KltTracker::new(KltConfig {
            recover,
            ..KltConfig::default()
        })
        .unwrap();
        let tracks = tracker.track(&refs(&frames), W, H, &q).unwrap();
        for &i in &inside {
            let (p, visible) = tracks.at(last, i);
            assert!(!visible, "point {i} in the flat square cannot be visible");
            let err = dist(p, truth[last][i]);
            if recover {
                assert!(err < 0.5, "carried point {i} is {err} px off");
            } else {
                assert!(
                    err > 5.0,
                    "without carrying, point {i} stays behind ({err} px)"
                );
            }
        }
    }
}

#[test]
fn an_object_carried_off_too_fast_is_found_again_where_it_rests() {
    // A textured 56 px square on a textured table jumps 100 px and turns 50° between two
    // frames, then rests: Lucas–Kanade loses every point on it, and nothing live moves with
    // them. The group search finds the square again; without it its points stay lost.
    let (table, object) = (synth::Texture::new(3, 32), synth::Texture::new(9, 32));
    let half = 28.0f32;
    let pose = |t: usize| -> ([f32; 2], f32) {
        if t < 3 {
            ([70.0, 70.0], 0.0)
        } else {
            ([150.0, 140.0], 50f32.to_radians())
        }
    };
    let frames: Vec<Vec<u8>> = (0..10)
        .map(|t| {
            let (c, th) = pose(t);
            let (cs, sn) = (th.cos(), th.sin());
            let on_object = synth::Texture::render(&object, W, H, |x, y| {
                let (dx, dy) = (x - c[0], y - c[1]);
                [cs * dx + sn * dy, -sn * dx + cs * dy]
            });
            let background = table.render(W, H, |x, y| [x, y]);
            let mut f = background;
            for y in 0..H {
                for x in 0..W {
                    let (dx, dy) = (x as f32 + 0.5 - c[0], y as f32 + 0.5 - c[1]);
                    let (u, v) = (cs * dx + sn * dy, -sn * dx + cs * dy);
                    if u.abs() < half && v.abs() < half {
                        let o = (y * W + x) * 3;
                        f[o..o + 3].copy_from_slice(&on_object[o..o + 3]);
                    }
                }
            }
            f
        })
        .collect();
    let q = grid_queries(W, H, 20);
    // Object points well inside the square (their windows see only the object).
    let (c0, _) = pose(0);
    let on: Vec<usize> = (0..q.len())
        .filter(|&i| (q[i][0] - c0[0]).abs() < half - 8.0 && (q[i][1] - c0[1]).abs() < half - 8.0)
        .collect();
    assert!(on.len() >= 9, "{}", on.len());
    let truth = |t: usize, i: usize| {
        let (c, th) = pose(t);
        let (lx, ly) = (q[i][0] - c0[0], q[i][1] - c0[1]);
        [
            c[0] + th.cos() * lx - th.sin() * ly,
            c[1] + th.sin() * lx + th.cos() * ly,
        ]
    };
    let last = frames.len() - 1;
    let found = |config: KltConfig| {
        let tracks = run(config, &frames, &q);
        on.iter()
            .filter(|&&i| {
                let (p, visible) = tracks.at(last, i);
                visible && dist(p, truth(last, i)) < 1.0
            })
            .count()
    };
    let with = found(KltConfig::default());
    let without = found(KltConfig {
        rigid: false,
        ..KltConfig::default()
    });
    assert!(2 * with >= on.len(), "found {with} of {} points", on.len());
    assert_eq!(without, 0, "without the search");
}
