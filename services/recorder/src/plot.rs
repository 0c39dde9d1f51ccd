//! The report's PNG plots: the paper's Fig. 6/7-style time series (head, eye-in-head and eye-in-space angles
//! per axis), the gaze error per eye, and the wire-to-wire latency histogram. Mode changes and restarts are
//! drawn on every time axis. The font is embedded (plotters' `ab_glyph` backend has no system font lookup).

use crate::report::{Recording, ReportError};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded font is known good; if it were not, text would be missing, not the plot.
        if plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_err() {
            tracing::warn!("embedded font rejected; plots will have no text");
        }
    });
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn plot_err(file: &Path) -> impl Fn(&dyn std::fmt::Display) -> ReportError + '_ {
    move |e| ReportError::Plot {
        file: file.display().to_string(),
        detail: e.to_string(),
    }
}

/// Writes every plot the recording has data for into `out`; returns their file names.
pub fn all(rec: &Recording, out: &Path) -> Result<Vec<String>, ReportError> {
    register_font();
    let mut files = Vec::new();
    if !rec.truth.is_empty() {
        time_series(rec, &out.join("timeseries.png"))?;
        gaze_error(rec, &out.join("gaze_error.png"))?;
        files.extend(["timeseries.png".to_string(), "gaze_error.png".to_string()]);
    }
    if !rec.latency_us.is_empty() {
        latency(rec, &out.join("latency.png"))?;
        files.push("latency.png".to_string());
    }
    Ok(files)
}

fn mode_color(mode: &str) -> RGBColor {
    match mode {
        "full" => RGBColor(0, 150, 0),
        "vor-only" => RGBColor(230, 140, 0),
        "okr-only" => RGBColor(0, 90, 200),
        "hold" => RGBColor(200, 0, 0),
        _ => RGBColor(128, 128, 128),
    }
}

/// (min, max) of the finite values, padded; a flat or empty series gets a unit range.
fn y_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() || hi - lo < 1e-9 {
        let mid = if lo.is_finite() { lo } else { 0.0 };
        return (mid - 1.0, mid + 1.0);
    }
    let pad = 0.08 * (hi - lo);
    (lo - pad, hi + pad)
}

fn finite(points: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    points
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

/// A named line: (time, value) points.
struct Series<'a> {
    name: &'a str,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

/// One panel of angle-like series against time, with mode changes and restarts marked.
fn time_panel(
    area: &Area,
    rec: &Recording,
    title: &str,
    y_desc: &str,
    series: &[Series],
) -> Result<(), String> {
    let t_end = rec.duration_s().max(1e-3);
    let (lo, hi) = y_range(series.iter().flat_map(|s| s.points.iter().map(|&(_, y)| y)));
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .label_style((FAMILY, 13))
        .draw()
        .map_err(|e| e.to_string())?;
    // A mode that flaps would stack its labels into a blot: label a change only if it is 4 % of the axis
    // after the last labelled one (every change still gets its line).
    let mut labelled_at = f64::NEG_INFINITY;
    for c in &rec.mode_changes {
        let color = mode_color(&c.to);
        chart
            .draw_series(LineSeries::new(
                [(c.t_s, lo), (c.t_s, hi)],
                color.stroke_width(1),
            ))
            .map_err(|e| e.to_string())?;
        if c.t_s - labelled_at < 0.04 * t_end {
            continue;
        }
        labelled_at = c.t_s;
        chart
            .draw_series([Text::new(
                c.to.clone(),
                (c.t_s, hi),
                (FAMILY, 12).into_font().color(&color),
            )])
            .map_err(|e| e.to_string())?;
    }
    for r in &rec.restarts {
        chart
            .draw_series(DashedLineSeries::new(
                [(r.t_s, lo), (r.t_s, hi)],
                6,
                4,
                BLACK.stroke_width(1),
            ))
            .map_err(|e| e.to_string())?;
        let label = (r.t_s, lo + 0.06 * (hi - lo));
        chart
            .draw_series([Text::new(
                format!("restart {}", r.name),
                label,
                (FAMILY, 12),
            )])
            .map_err(|e| e.to_string())?;
    }
    for s in series {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FAMILY, 12))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

const HEAD: RGBColor = RGBColor(0, 0, 0);
const EYE_IN_HEAD: RGBColor = RGBColor(30, 100, 220);
const EYE_IN_SPACE_L: RGBColor = RGBColor(220, 40, 40);
const EYE_IN_SPACE_R: RGBColor = RGBColor(240, 160, 40);

/// Fig. 6/7 style: per axis, the head's angle, the left eye's angle in the head (the reflex), and each
/// eye's angle in space (what stabilization keeps still).
fn time_series(rec: &Recording, file: &Path) -> Result<(), ReportError> {
    let err = plot_err(file);
    let root = BitMapBackend::new(file, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (top, rest) = root.split_vertically(36);
    top.titled("head and eye angles (degrees)", (FAMILY, 22))
        .map_err(|e| err(&e))?;
    let axes = ["roll (about x)", "pitch (about y)", "yaw (about z)"];
    for (axis, panel) in rest.split_evenly((3, 1)).iter().enumerate() {
        let line = |name, color, f: &dyn Fn(&crate::report::TruthRow) -> f64| Series {
            name,
            color,
            points: finite(rec.truth.iter().map(|r| (r.t_s, f(r)))),
        };
        let series = [
            line("head", HEAD, &|r| r.head[axis]),
            line("left eye in head", EYE_IN_HEAD, &|r| r.eye_in_head[0][axis]),
            line("left eye in space", EYE_IN_SPACE_L, &|r| {
                r.eye_in_space[0][axis]
            }),
            line("right eye in space", EYE_IN_SPACE_R, &|r| {
                r.eye_in_space[1][axis]
            }),
        ];
        time_panel(panel, rec, axes[axis], "deg", &series).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

fn gaze_error(rec: &Recording, file: &Path) -> Result<(), ReportError> {
    let err = plot_err(file);
    let root = BitMapBackend::new(file, (1200, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let eye = |i: usize, name, color| Series {
        name,
        color,
        points: finite(rec.truth.iter().map(|r| (r.t_s, r.gaze_error_deg[i]))),
    };
    let series = [
        eye(0, "left eye", EYE_IN_SPACE_L),
        eye(1, "right eye", EYE_IN_HEAD),
    ];
    time_panel(&root, rec, "gaze error per eye (geodesic)", "deg", &series).map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Histogram of executed commands' wire-to-wire latency, p50 and p99 marked.
fn latency(rec: &Recording, file: &Path) -> Result<(), ReportError> {
    let err = plot_err(file);
    let mut v: Vec<f64> = rec
        .latency_us
        .iter()
        .map(|&(_, us)| us)
        .filter(|x| x.is_finite())
        .collect();
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let (p50, p99) = (q(0.5), q(0.99));
    // The axis ends a little past p99.9 so one outlier does not squash the shape; the max is in the title.
    let x_max = (q(0.999) * 1.1).max(p99 * 1.2).max(1.0);
    const BINS: usize = 60;
    let width = x_max / BINS as f64;
    let mut counts = [0u64; BINS];
    for &x in &v {
        counts[((x / width) as usize).min(BINS - 1)] += 1;
    }
    let y_max = *counts.iter().max().unwrap_or(&1) as f64 * 1.1;
    let root = BitMapBackend::new(file, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title = format!(
        "wire-to-wire latency ({} commands; p50 {p50:.0} µs, p99 {p99:.0} µs, max {:.0} µs)",
        v.len(),
        v[v.len() - 1]
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FAMILY, 18))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("µs (last bin holds everything beyond)")
        .y_desc("commands")
        .label_style((FAMILY, 13))
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = i as f64 * width;
            Rectangle::new([(x0, 0.0), (x0 + width, c as f64)], EYE_IN_HEAD.filled())
        }))
        .map_err(|e| err(&e))?;
    for (name, x, color) in [("p50", p50, HEAD), ("p99", p99, EYE_IN_SPACE_L)] {
        chart
            .draw_series(LineSeries::new(
                [(x, 0.0), (x, y_max)],
                color.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(format!("{name} {x:.0} µs"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn y_range_pads_and_survives_flat_and_empty_series() {
        let (lo, hi) = y_range([1.0, 3.0, f64::NAN].into_iter());
        assert!(lo < 1.0 && hi > 3.0);
        assert_eq!(y_range([2.0, 2.0].into_iter()), (1.0, 3.0));
        assert_eq!(y_range(std::iter::empty()), (-1.0, 1.0));
    }
}
