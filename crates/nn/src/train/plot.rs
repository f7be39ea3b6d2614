//! Loss-curve PNGs drawn with `plotters` on its bitmap backend, text rendered with an embedded
//! DejaVu Sans (`assets/DejaVuSans.ttf`, Bitstream Vera licence in
//! `assets/DejaVuSans-LICENSE.txt`) so no system font is needed. The PNG is encoded with
//! `png` and written atomically.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::atomic::atomic_write;
use super::TrainError;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn ensure_font() {
    REGISTER.call_once(|| {
        // The embedded file is a valid TrueType font; should registration fail anyway, text
        // is simply not drawn.
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One named series of `(step, value)` points.
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
}

/// Draw `curves` (log-scaled y when `log_y` and all values are positive) to a PNG of
/// `width × height`.
pub fn plot_curves(
    path: &Path,
    title: &str,
    curves: &[Curve],
    log_y: bool,
    (width, height): (u32, u32),
) -> Result<(), TrainError> {
    ensure_font();
    let perr = |m: String| TrainError::Plot {
        path: path.to_path_buf(),
        message: m,
    };
    let pts: Vec<(f64, f64)> = curves
        .iter()
        .flat_map(|c| c.points.iter().copied())
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if pts.is_empty() {
        return Err(perr("no finite points to draw".into()));
    }
    let log_y = log_y && pts.iter().all(|p| p.1 > 0.0);
    let fy = |y: f64| if log_y { y.log10() } else { y };
    let (x0, x1) = pts
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y0, y1) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| {
        (a.min(fy(p.1)), b.max(fy(p.1)))
    });
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };

    let mut buf = vec![0u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| perr(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| perr(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("step")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc(if log_y { "log10(value)" } else { "value" })
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| perr(e.to_string()))?;
        for (i, c) in curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let series: Vec<(f64, f64)> = c
                .points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
                .map(|&(x, y)| (x, fy(y)))
                .collect();
            chart
                .draw_series(LineSeries::new(series, color.stroke_width(2)))
                .map_err(|e| perr(e.to_string()))?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| perr(e.to_string()))?;
        root.present().map_err(|e| perr(e.to_string()))?;
    }
    write_png(path, &buf, (width, height))
}

/// Encode an RGB buffer as PNG and write it atomically.
fn write_png(path: &Path, buf: &[u8], (width, height): (u32, u32)) -> Result<(), TrainError> {
    let perr = |m: String| TrainError::Plot {
        path: path.to_path_buf(),
        message: m,
    };
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| perr(e.to_string()))?;
        w.write_image_data(buf).map_err(|e| perr(e.to_string()))?;
    }
    atomic_write(path, &png_bytes).map_err(|e| TrainError::io(path, e))
}

/// Width in pixels of [`plot_lines`]' legend column (at most a third of the image).
const LEGEND_COLUMN: u32 = 250;

const PALETTE: [RGBColor; 6] = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];

/// One bar series: a label and one value per group (NaN: no bar), with optional error bars
/// `[low, high]`.
#[derive(Debug, Clone)]
pub struct Bars {
    pub label: String,
    pub values: Vec<f64>,
    pub intervals: Vec<Option<[f64; 2]>>,
}

/// A grouped bar chart on a [0, 1] axis (success rates): one group per name in `groups`, one
/// bar per series in each, with error bars where given.
pub fn plot_bars(
    path: &Path,
    title: &str,
    y_desc: &str,
    groups: &[String],
    series: &[Bars],
    (width, height): (u32, u32),
) -> Result<(), TrainError> {
    ensure_font();
    let perr = |m: String| TrainError::Plot {
        path: path.to_path_buf(),
        message: m,
    };
    if groups.is_empty() || series.is_empty() {
        return Err(perr("nothing to draw".into()));
    }
    let k = series.len() as f64;
    let mut buf = vec![0u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| perr(e.to_string()))?;
        let n = groups.len() as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..n, 0.0..1.05)
            .map_err(|e| perr(e.to_string()))?;
        let names = groups.to_vec();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len() * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - x.floor() - 0.5).abs() < 1e-6 && i < names.len() {
                    names[i].clone()
                } else {
                    String::new()
                }
            })
            .y_desc(y_desc)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| perr(e.to_string()))?;
        let width_bar = 0.8 / k;
        for (j, b) in series.iter().enumerate() {
            let color = PALETTE[j % PALETTE.len()];
            let left = |g: usize| g as f64 + 0.1 + j as f64 * width_bar;
            let rects: Vec<_> = b
                .values
                .iter()
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .map(|(g, &v)| {
                    Rectangle::new(
                        [(left(g), 0.0), (left(g) + width_bar * 0.9, v)],
                        color.mix(0.75).filled(),
                    )
                })
                .collect();
            chart
                .draw_series(rects)
                .map_err(|e| perr(e.to_string()))?
                .label(b.label.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled())
                });
            let whiskers: Vec<_> = b
                .intervals
                .iter()
                .enumerate()
                .filter_map(|(g, iv)| iv.map(|[lo, hi]| (g, lo, hi)))
                .map(|(g, lo, hi)| {
                    let x = left(g) + width_bar * 0.45;
                    PathElement::new(vec![(x, lo), (x, hi)], BLACK.stroke_width(1))
                })
                .collect();
            chart
                .draw_series(whiskers)
                .map_err(|e| perr(e.to_string()))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| perr(e.to_string()))?;
        root.present().map_err(|e| perr(e.to_string()))?;
    }
    write_png(path, &buf, (width, height))
}

/// Lines with markers on a [0, 1] y axis against a numeric x (success against demos). The
/// legend sits in a column right of the plot, where it cannot hide a line (success rates
/// reach every corner of the unit square).
pub fn plot_lines(
    path: &Path,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    curves: &[Curve],
    (width, height): (u32, u32),
) -> Result<(), TrainError> {
    ensure_font();
    let perr = |m: String| TrainError::Plot {
        path: path.to_path_buf(),
        message: m,
    };
    let xs: Vec<f64> = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .filter(|x| x.is_finite())
        .collect();
    if xs.is_empty() {
        return Err(perr("no finite points to draw".into()));
    }
    let (x0, x1) = xs
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    let pad = ((x1 - x0) * 0.05).max(1.0);
    let mut buf = vec![0u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| perr(e.to_string()))?;
        let legend_width = LEGEND_COLUMN.min(width / 3);
        let (plot_area, legend_area) = root.split_horizontally(width - legend_width);
        let mut chart = ChartBuilder::on(&plot_area)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d((x0 - pad)..(x1 + pad), 0.0..1.05)
            .map_err(|e| perr(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| perr(e.to_string()))?;
        for (i, c) in curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let pts: Vec<(f64, f64)> = c
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(|e| perr(e.to_string()))?;
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                .map_err(|e| perr(e.to_string()))?;
            // Legend entry i: a short line with a marker, then the label, one row each
            // from the top of the plot's frame down.
            let y = 48 + 22 * i as i32;
            legend_area
                .draw(&PathElement::new(
                    vec![(6, y), (30, y)],
                    color.stroke_width(2),
                ))
                .and_then(|_| legend_area.draw(&Circle::new((18, y), 4, color.filled())))
                .and_then(|_| {
                    legend_area.draw(&Text::new(
                        c.label.clone(),
                        (36, y - 8),
                        ("sans-serif", 13).into_font().color(&BLACK),
                    ))
                })
                .map_err(|e| perr(e.to_string()))?;
        }
        root.present().map_err(|e| perr(e.to_string()))?;
    }
    write_png(path, &buf, (width, height))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_bar_and_line_charts() {
        let dir = std::env::temp_dir().join(format!("reset-nn-bars-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bars = dir.join("bars.png");
        let series = vec![
            Bars {
                label: "a".into(),
                values: vec![0.5, f64::NAN],
                intervals: vec![Some([0.3, 0.7]), None],
            },
            Bars {
                label: "b".into(),
                values: vec![1.0, 0.2],
                intervals: vec![None, None],
            },
        ];
        plot_bars(
            &bars,
            "t",
            "success",
            &["x".into(), "y".into()],
            &series,
            (400, 300),
        )
        .unwrap();
        let lines = dir.join("lines.png");
        let c = Curve {
            label: "dp".into(),
            points: vec![(20.0, 0.1), (40.0, 0.3), (100.0, 0.8)],
        };
        plot_lines(&lines, "t", ("demos", "success"), &[c], (400, 300)).unwrap();
        for p in [&bars, &lines] {
            let bytes = std::fs::read(p).unwrap();
            assert_eq!(&bytes[1..4], b"PNG");
        }
        assert!(plot_bars(&bars, "t", "s", &[], &series, (400, 300)).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn draws_a_png_with_text() {
        let dir = std::env::temp_dir().join(format!("reset-nn-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("loss.png");
        let train = Curve {
            label: "train".into(),
            points: (0..50)
                .map(|i| (i as f64, 1.0 / (1.0 + i as f64)))
                .collect(),
        };
        let val = Curve {
            label: "val".into(),
            points: (0..50)
                .step_by(10)
                .map(|i| (i as f64, 1.2 / (1.0 + i as f64)))
                .collect(),
        };
        plot_curves(&p, "loss", &[train, val], true, (480, 320)).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut r = dec.read_info().unwrap();
        let mut img = vec![0; r.output_buffer_size().unwrap()];
        r.next_frame(&mut img).unwrap();
        // Some pixels are neither white nor a series colour: the text and axes.
        let dark = img
            .chunks(3)
            .filter(|px| px.iter().all(|&c| c < 60))
            .count();
        assert!(dark > 200, "{dark} dark pixels");
        assert!(plot_curves(&p, "x", &[], false, (100, 100)).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
