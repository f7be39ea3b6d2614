//! Drawing point tracks over frames: each visible point as a dot with its trail (the last few
//! positions) in a colour fixed to the point, so flows read as arrows over the scene.

use crate::renderer::Frame;
use tiny_skia::{LineCap, Paint, PathBuilder, Pixmap, Stroke, Transform};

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
    let mut rgba = Vec::with_capacity((w * h * 4) as usize);
    for px in frame.rgb.chunks_exact(3) {
        rgba.extend_from_slice(&[px[0], px[1], px[2], 255]);
    }
    let Some(mut pm) = Pixmap::from_vec(
        rgba,
        tiny_skia::IntSize::from_wh(w, h).expect("non-zero frame"),
    ) else {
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
    let rgb = pm
        .data()
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    Frame {
        width: w,
        height: h,
        rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_visible_points_only() {
        let frame = Frame {
            width: 32,
            height: 32,
            rgb: vec![0; 32 * 32 * 3],
        };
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
}
