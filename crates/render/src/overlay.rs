//! Drawing over frames: point tracks (each visible point as a dot with its trail, the last few
//! positions, in a colour fixed to the point, so flows read as arrows over the scene), the
//! primitive a policy is about to make, and the score over time.

use crate::camera::Camera;
use crate::renderer::Frame;
use reset_sim::Primitive;
use tiny_skia::{LineCap, Paint, PathBuilder, Pixmap, Stroke, Transform};

/// `frame` as an opaque pixmap to draw on (`None` for an empty frame).
fn to_pixmap(frame: &Frame) -> Option<Pixmap> {
    let mut rgba = Vec::with_capacity((frame.width * frame.height * 4) as usize);
    for px in frame.rgb.chunks_exact(3) {
        rgba.extend_from_slice(&[px[0], px[1], px[2], 255]);
    }
    Pixmap::from_vec(
        rgba,
        tiny_skia::IntSize::from_wh(frame.width, frame.height)?,
    )
}

/// The pixmap's colours as a frame.
fn from_pixmap(pm: &Pixmap) -> Frame {
    Frame {
        width: pm.width(),
        height: pm.height(),
        rgb: pm
            .data()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
    }
}

/// A distinct colour per point (golden-angle hues).
fn point_colour(i: usize) -> [u8; 3] {
    let h = (i as f32 * 137.508) % 360.0;
    let (s, v) = (0.85f32, 1.0f32);
    let c = v * s;
    let x = c * (1.0 - ((h / 60.0) % 2.0 - 1.0).abs());
    let (r, g, b) = match (h / 60.0) as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [
        ((r + m) * 255.0) as u8,
        ((g + m) * 255.0) as u8,
        ((b + m) * 255.0) as u8,
    ]
}

/// `frame` with the tracks drawn up to frame `t`: for every point visible at `t`, its trail
/// over the last `trail` frames and a dot at its position. `xy[f][p]` are pixel coordinates
/// (centres at +0.5), `visible[f][p]` the visibility.
pub fn draw_tracks(
    frame: &Frame,
    xy: &[Vec<[f32; 2]>],
    visible: &[Vec<bool>],
    t: usize,
    trail: usize,
) -> Frame {
    let (w, h) = (frame.width, frame.height);
    let Some(mut pm) = to_pixmap(frame) else {
        return frame.clone();
    };
    let t = t.min(xy.len().saturating_sub(1));
    let points = xy.get(t).map_or(0, Vec::len);
    let scale = (w.min(h) as f32 / 224.0).max(0.3);
    for p in 0..points {
        if !visible[t][p] {
            continue;
        }
        let c = point_colour(p);
        let mut paint = Paint {
            anti_alias: true,
            ..Paint::default()
        };
        paint.set_color_rgba8(c[0], c[1], c[2], 230);
        let from = t.saturating_sub(trail);
        if t > from {
            let mut pb = PathBuilder::new();
            pb.move_to(xy[from][p][0], xy[from][p][1]);
            for q in &xy[from + 1..=t] {
                pb.line_to(q[p][0], q[p][1]);
            }
            if let Some(path) = pb.finish() {
                let stroke = Stroke {
                    width: 1.2 * scale,
                    line_cap: LineCap::Round,
                    ..Stroke::default()
                };
                pm.stroke_path(&path, &paint, &stroke, Transform::identity(), None);
            }
        }
        if let Some(dot) = PathBuilder::from_circle(xy[t][p][0], xy[t][p][1], 1.6 * scale) {
            pm.fill_path(
                &dot,
                &paint,
                tiny_skia::FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }
    from_pixmap(&pm)
}

/// `frame` with `primitive` (table coordinates, through `camera`) drawn over it: a ring where
/// the gripper acts (the grasp of a pick-and-place, the press of a push-pull or a rotate), a
/// line to where it lets go for a pick-and-place or a push-pull (with a smaller ring there),
/// and for a rotate an arc through the turn's angle, counter-clockwise on the table for a
/// positive turn. Drawn white over black so it reads on any object.
pub fn draw_primitive(frame: &Frame, primitive: &Primitive, camera: &Camera) -> Frame {
    let Some(mut pm) = to_pixmap(frame) else {
        return frame.clone();
    };
    let scale = (frame.width.min(frame.height) as f32 / 224.0).max(0.3);
    let px = |p: [f32; 2]| {
        let (u, v) = camera.world_to_pixel(p[0], p[1]);
        [u, v]
    };
    let mut pb = PathBuilder::new();
    let ring = |pb: &mut PathBuilder, c: [f32; 2], r: f32| pb.push_circle(c[0], c[1], r * scale);
    match *primitive {
        Primitive::PickPlace {
            pick: from,
            place: to,
            ..
        }
        | Primitive::PushPull {
            start: from,
            end: to,
        } => {
            let (a, b) = (px(from), px(to));
            ring(&mut pb, a, 4.0);
            pb.move_to(a[0], a[1]);
            pb.line_to(b[0], b[1]);
            ring(&mut pb, b, 2.5);
        }
        Primitive::Rotate { at, delta } => {
            let c = px(at);
            ring(&mut pb, c, 4.0);
            // The image's y runs down the table's: a turn counter-clockwise on the table is
            // clockwise in pixel angles.
            let r = 10.0 * scale;
            let steps = 24;
            for k in 0..=steps {
                let a = -delta * k as f32 / steps as f32;
                let q = [c[0] + r * a.cos(), c[1] + r * a.sin()];
                if k == 0 {
                    pb.move_to(q[0], q[1]);
                } else {
                    pb.line_to(q[0], q[1]);
                }
            }
        }
    }
    let Some(path) = pb.finish() else {
        return frame.clone();
    };
    for (colour, width) in [([0u8, 0, 0], 3.0f32), ([255, 255, 255], 1.4)] {
        let mut paint = Paint {
            anti_alias: true,
            ..Paint::default()
        };
        paint.set_color_rgba8(colour[0], colour[1], colour[2], 255);
        let stroke = Stroke {
            width: width * scale,
            line_cap: LineCap::Round,
            ..Stroke::default()
        };
        pm.stroke_path(&path, &paint, &stroke, Transform::identity(), None);
    }
    from_pixmap(&pm)
}

/// `frame` with a relative flow drawn as arrows: `dxy[t][p]` is point `p`'s motion over step
/// `t` in pixels, the points being the `grid`×`grid` query grid (row-major, cell centres).
/// Only points whose total motion exceeds `min_px` are drawn, each as its whole path.
pub fn draw_flow(frame: &Frame, dxy: &[Vec<[f32; 2]>], grid: usize, min_px: f32) -> Frame {
    let n = grid * grid;
    if dxy.iter().any(|s| s.len() != n) || grid == 0 {
        return frame.clone();
    }
    let (cw, ch) = (
        frame.width as f32 / grid as f32,
        frame.height as f32 / grid as f32,
    );
    let mut xy = vec![(0..n)
        .map(|p| {
            [
                ((p % grid) as f32 + 0.5) * cw,
                ((p / grid) as f32 + 0.5) * ch,
            ]
        })
        .collect::<Vec<_>>()];
    for step in dxy {
        let last = xy.last().cloned().unwrap_or_default();
        xy.push(
            last.iter()
                .zip(step)
                .map(|(a, d)| [a[0] + d[0], a[1] + d[1]])
                .collect(),
        );
    }
    let moved: Vec<bool> = (0..n)
        .map(|p| {
            let (a, b) = (xy[0][p], xy[xy.len() - 1][p]);
            (b[0] - a[0]).hypot(b[1] - a[1]) > min_px
        })
        .collect();
    let visible = vec![moved; xy.len()];
    draw_tracks(frame, &xy, &visible, xy.len() - 1, xy.len())
}

/// `frame` with a strip of `strip` pixels appended below it: the score over time as a line
/// (`scores` are `(step, score)`, `t_max` the step at the right edge), the threshold as a
/// dashed line, and the current step `now` as a vertical marker.
pub fn score_strip(
    frame: &Frame,
    scores: &[(u64, f32)],
    threshold: f32,
    t_max: u64,
    now: u64,
    strip: u32,
) -> Frame {
    let (w, h) = (frame.width, frame.height + strip);
    let mut rgba = Vec::with_capacity((w * h * 4) as usize);
    for px in frame.rgb.chunks_exact(3) {
        rgba.extend_from_slice(&[px[0], px[1], px[2], 255]);
    }
    rgba.resize((w * h * 4) as usize, 255);
    let Some(mut pm) = Pixmap::from_vec(
        rgba,
        tiny_skia::IntSize::from_wh(w, h).expect("non-zero frame"),
    ) else {
        return frame.clone();
    };
    let top = frame.height as f32;
    let hi = scores
        .iter()
        .map(|s| s.1)
        .chain([threshold, 1.0])
        .fold(f32::MIN, f32::max);
    let lo = scores
        .iter()
        .map(|s| s.1)
        .chain([threshold, 0.0])
        .fold(f32::MAX, f32::min);
    let span = (hi - lo).max(1e-3);
    let margin = 3.0;
    let y = |v: f32| top + margin + (hi - v) / span * (strip as f32 - 2.0 * margin);
    let x = |t: u64| (t as f32 / t_max.max(1) as f32) * (w as f32 - 1.0);
    let stroke = |width: f32| Stroke {
        width,
        line_cap: LineCap::Round,
        ..Stroke::default()
    };
    let mut paint = Paint {
        anti_alias: true,
        ..Paint::default()
    };
    // Threshold: dashed grey.
    paint.set_color_rgba8(120, 120, 120, 255);
    let mut xs = 0.0;
    while xs < w as f32 {
        let mut pb = PathBuilder::new();
        pb.move_to(xs, y(threshold));
        pb.line_to((xs + 4.0).min(w as f32), y(threshold));
        if let Some(path) = pb.finish() {
            pm.stroke_path(&path, &paint, &stroke(1.0), Transform::identity(), None);
        }
        xs += 8.0;
    }
    // The score so far: blue.
    let shown: Vec<&(u64, f32)> = scores.iter().filter(|s| s.0 <= now).collect();
    if let Some(first) = shown.first() {
        let mut pb = PathBuilder::new();
        pb.move_to(x(first.0), y(first.1));
        for s in &shown[1..] {
            pb.line_to(x(s.0), y(s.1));
        }
        paint.set_color_rgba8(30, 90, 200, 255);
        if let Some(path) = pb.finish() {
            pm.stroke_path(&path, &paint, &stroke(1.5), Transform::identity(), None);
        }
        for s in &shown {
            if let Some(dot) = PathBuilder::from_circle(x(s.0), y(s.1), 2.0) {
                pm.fill_path(
                    &dot,
                    &paint,
                    tiny_skia::FillRule::Winding,
                    Transform::identity(),
                    None,
                );
            }
        }
    }
    // Now: red marker.
    paint.set_color_rgba8(200, 40, 40, 255);
    let mut pb = PathBuilder::new();
    pb.move_to(x(now), top);
    pb.line_to(x(now), h as f32);
    if let Some(path) = pb.finish() {
        pm.stroke_path(&path, &paint, &stroke(1.0), Transform::identity(), None);
    }
    from_pixmap(&pm)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `width × height` frame of one grey level.
    fn flat(width: u32, height: u32, value: u8) -> Frame {
        Frame {
            width,
            height,
            rgb: vec![value; (width * height * 3) as usize],
        }
    }

    #[test]
    fn draws_visible_points_only() {
        let frame = flat(32, 32, 0);
        let xy = vec![
            vec![[8.5, 8.5], [24.5, 24.5]],
            vec![[10.5, 8.5], [24.5, 24.5]],
        ];
        let visible = vec![vec![true, true], vec![true, false]];
        let out = draw_tracks(&frame, &xy, &visible, 1, 4);
        let lit = |x: u32, y: u32| out.pixel(x, y).iter().any(|&v| v > 60);
        assert!(lit(10, 8), "the visible point is drawn");
        assert!(lit(9, 8), "with its trail");
        assert!(!lit(24, 24), "the occluded point is not");
    }

    #[test]
    fn a_drag_is_drawn_from_its_press_to_its_end_and_nowhere_else() {
        // A grey 64×64 frame; the camera maps the table's ±0.3 m onto it, so (0, 0) m is the
        // pixel (32, 32) and 0.15 m to the right is (48, 32).
        let frame = flat(64, 64, 128);
        let camera = Camera::new(64, 64);
        let drag = Primitive::PushPull {
            start: [0.0, 0.0],
            end: [0.15, 0.0],
        };
        let out = draw_primitive(&frame, &drag, &camera);
        let changed = |x: u32, y: u32| out.pixel(x, y) != frame.pixel(x, y);
        assert!(changed(32, 32) || changed(33, 32), "the press");
        assert!(changed(40, 32), "the line to the end");
        assert!(changed(48, 32) || changed(49, 32), "the end");
        assert!(!changed(32, 50) && !changed(10, 10), "nothing away from it");
        // A turn: a ring at its point and an arc; the frame keeps its size.
        let turn = Primitive::Rotate {
            at: [0.0, 0.0],
            delta: 1.0,
        };
        let out = draw_primitive(&frame, &turn, &camera);
        assert_eq!((out.width, out.height), (64, 64));
        assert!((0..64).any(|x| out.pixel(x, 32) != frame.pixel(x, 32)));
    }

    #[test]
    fn flow_draws_moved_points_and_strip_adds_rows() {
        let frame = flat(32, 32, 0);
        // 2×2 grid; point 0 (query (8, 8)) moves 6 px right, the others stay.
        let mut step = vec![[0.0f32; 2]; 4];
        step[0] = [3.0, 0.0];
        let out = draw_flow(&frame, &[step.clone(), step], 2, 1.0);
        // At 32 px the strokes are thin (scaled to the frame), so faint.
        let lit = |f: &Frame, x: u32, y: u32| f.pixel(x, y).iter().any(|&v| v > 20);
        assert!(
            lit(&out, 14, 8) && lit(&out, 11, 8),
            "the moved point's path"
        );
        assert!(!lit(&out, 24, 24), "a still point is not drawn");
        let strip = score_strip(&frame, &[(0, 5.0), (10, 1.0)], 2.0, 20, 10, 16);
        assert_eq!((strip.width, strip.height), (32, 48));
        assert_eq!(strip.pixel(5, 5), [0, 0, 0], "the frame is unchanged");
        assert!(strip.pixel(16, 47)[0] > 150, "the marker at step 10 of 20");
    }
}
