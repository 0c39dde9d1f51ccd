//! The plots of a recording's report: the paper's Fig. 6/7-style time series (head, eye-in-head and
//! eye-in-space angles per axis), the gaze error per eye, and the wire-to-wire latency histogram. Mode changes
//! and restarts are drawn on every time axis.

use super::{FAMILY, PlotError, draw_legend, err, legend_mark, register_font};
use crate::percentiles::Percentiles;
use gaze_common::geometry::{JointOrder, Rot, from_wxyz};
use gaze_common::msg::Truth;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// Per-axis angles, degrees, in plot order: roll (x), pitch (y), yaw (z).
pub type Rpy = [f64; 3];

/// One `truth` sample as the plots read it.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthRow {
    /// Seconds since the start of the recording.
    pub t_s: f64,
    pub head: Rpy,
    pub eye_in_head: [Rpy; 2],
    pub eye_in_space: [Rpy; 2],
    /// Geodesic gaze error per eye, degrees.
    pub gaze_error_deg: [f64; 2],
}

/// Roll, pitch, yaw (degrees) of a rotation, read off as a yaw-pitch-roll (Fick) sequence.
fn rpy_deg(r: &Rot) -> Rpy {
    let [yaw, pitch, roll] = JointOrder::Zyx.decompose(r).angles;
    [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
}

impl TruthRow {
    /// Head, eye-in-head and eye-in-space angles all read the same way off the true orientations, so the
    /// three series are comparable whatever joint order the gimbals are configured with.
    pub fn of(t_s: f64, m: &Truth) -> Self {
        let head = from_wxyz(m.head_quat);
        let eyes = m.eye_quat.map(from_wxyz);
        TruthRow {
            t_s,
            head: rpy_deg(&head),
            eye_in_head: eyes.map(|e| rpy_deg(&(head.inverse() * e))),
            eye_in_space: eyes.map(|e| rpy_deg(&e)),
            gaze_error_deg: m.gaze_error.map(f64::to_degrees),
        }
    }
}

/// An event marked on every time axis: when, and what (the mode entered, or the process restarted).
#[derive(Debug, Clone, PartialEq)]
pub struct Mark {
    pub t_s: f64,
    pub label: String,
}

/// What a recording's plots show.
#[derive(Debug, Clone, Default)]
pub struct Timeline<'a> {
    pub duration_s: f64,
    pub truth: &'a [TruthRow],
    pub mode_changes: Vec<Mark>,
    pub restarts: Vec<Mark>,
    /// Wire-to-wire latency of each executed command, µs.
    pub latency_us: Vec<f64>,
}

/// Writes every plot the timeline has data for into `out`; returns their file names.
pub fn all(tl: &Timeline<'_>, out: &Path) -> Result<Vec<String>, PlotError> {
    register_font();
    let mut files = Vec::new();
    if !tl.truth.is_empty() {
        time_series(tl, &out.join("timeseries.png"))?;
        gaze_error(tl, &out.join("gaze_error.png"))?;
        files.extend(["timeseries.png".to_string(), "gaze_error.png".to_string()]);
    }
    match Percentiles::of(&tl.latency_us) {
        Some(p) => {
            latency(tl, &p, &out.join("latency.png"))?;
            files.push("latency.png".to_string());
        }
        None if !tl.latency_us.is_empty() => {
            tracing::warn!(
                "no finite latency among {}: no latency plot",
                tl.latency_us.len()
            );
        }
        None => {}
    }
    Ok(files)
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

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
struct Line<'a> {
    name: &'a str,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

/// One panel of angle-like lines against time, with mode changes and restarts marked.
fn time_panel(
    area: &Area,
    tl: &Timeline<'_>,
    title: &str,
    y_desc: &str,
    lines: &[Line],
    file: &Path,
) -> Result<(), PlotError> {
    let err = err(file);
    let t_end = tl.duration_s.max(1e-3);
    let (lo, hi) = y_range(lines.iter().flat_map(|s| s.points.iter().map(|&(_, y)| y)));
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_desc)
        .label_style((FAMILY, 13))
        .draw()
        .map_err(|e| err(&e))?;
    // A mode that flaps would stack its labels into a blot: label a change only if it is 4 % of the axis
    // after the last labelled one (every change still gets its line).
    let mut labelled_at = f64::NEG_INFINITY;
    for c in &tl.mode_changes {
        let color = mode_color(&c.label);
        chart
            .draw_series(LineSeries::new(
                [(c.t_s, lo), (c.t_s, hi)],
                color.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        if c.t_s - labelled_at < 0.04 * t_end {
            continue;
        }
        labelled_at = c.t_s;
        chart
            .draw_series([Text::new(
                c.label.clone(),
                (c.t_s, hi),
                (FAMILY, 12).into_font().color(&color),
            )])
            .map_err(|e| err(&e))?;
    }
    for r in &tl.restarts {
        chart
            .draw_series(DashedLineSeries::new(
                [(r.t_s, lo), (r.t_s, hi)],
                6,
                4,
                BLACK.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        let at = (r.t_s, lo + 0.06 * (hi - lo));
        chart
            .draw_series([Text::new(format!("restart {}", r.label), at, (FAMILY, 12))])
            .map_err(|e| err(&e))?;
    }
    for s in lines {
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                s.color.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(s.name)
            .legend(legend_mark(s.color, 2));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight, 12, file)
}

const HEAD: RGBColor = RGBColor(0, 0, 0);
const EYE_IN_HEAD: RGBColor = RGBColor(30, 100, 220);
const EYE_IN_SPACE_L: RGBColor = RGBColor(220, 40, 40);
const EYE_IN_SPACE_R: RGBColor = RGBColor(240, 160, 40);

/// Fig. 6/7 style: per axis, the head's angle, the left eye's angle in the head (the reflex), and each
/// eye's angle in space (what stabilization keeps still).
fn time_series(tl: &Timeline<'_>, file: &Path) -> Result<(), PlotError> {
    let err = err(file);
    let root = BitMapBackend::new(file, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (top, rest) = root.split_vertically(36);
    top.titled("head and eye angles (degrees)", (FAMILY, 22))
        .map_err(|e| err(&e))?;
    let axes = ["roll (about x)", "pitch (about y)", "yaw (about z)"];
    for (axis, panel) in rest.split_evenly((3, 1)).iter().enumerate() {
        let line = |name, color, f: &dyn Fn(&TruthRow) -> f64| Line {
            name,
            color,
            points: finite(tl.truth.iter().map(|r| (r.t_s, f(r)))),
        };
        let lines = [
            line("head", HEAD, &|r| r.head[axis]),
            line("left eye in head", EYE_IN_HEAD, &|r| r.eye_in_head[0][axis]),
            line("left eye in space", EYE_IN_SPACE_L, &|r| {
                r.eye_in_space[0][axis]
            }),
            line("right eye in space", EYE_IN_SPACE_R, &|r| {
                r.eye_in_space[1][axis]
            }),
        ];
        time_panel(panel, tl, axes[axis], "deg", &lines, file)?;
    }
    root.present().map_err(|e| err(&e))
}

fn gaze_error(tl: &Timeline<'_>, file: &Path) -> Result<(), PlotError> {
    let err = err(file);
    let root = BitMapBackend::new(file, (1200, 450)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let eye = |i: usize, name, color| Line {
        name,
        color,
        points: finite(tl.truth.iter().map(|r| (r.t_s, r.gaze_error_deg[i]))),
    };
    let lines = [
        eye(0, "left eye", EYE_IN_SPACE_L),
        eye(1, "right eye", EYE_IN_HEAD),
    ];
    time_panel(
        &root,
        tl,
        "gaze error per eye (geodesic)",
        "deg",
        &lines,
        file,
    )?;
    root.present().map_err(|e| err(&e))
}

const BINS: usize = 60;

/// Counts of `samples` in `BINS` bins of `width` from 0; the last bin holds everything beyond.
fn histogram(samples: &[f64], width: f64) -> [u64; BINS] {
    let mut counts = [0u64; BINS];
    for &x in samples.iter().filter(|x| x.is_finite()) {
        counts[((x / width) as usize).min(BINS - 1)] += 1;
    }
    counts
}

/// Histogram of executed commands' wire-to-wire latency, p50 and p99 marked.
fn latency(tl: &Timeline<'_>, p: &Percentiles, file: &Path) -> Result<(), PlotError> {
    let err = err(file);
    // The axis ends a little past p99.9 so one outlier does not squash the shape; the max is in the title.
    let x_max = (p.p999 * 1.1).max(p.p99 * 1.2).max(1.0);
    let width = x_max / BINS as f64;
    let counts = histogram(&tl.latency_us, width);
    let y_max = *counts.iter().max().unwrap_or(&1) as f64 * 1.1;
    let root = BitMapBackend::new(file, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let title = format!(
        "wire-to-wire latency ({} commands; p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs)",
        p.count, p.p50, p.p99, p.max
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
    for (name, x, color) in [("p50", p.p50, HEAD), ("p99", p.p99, EYE_IN_SPACE_L)] {
        chart
            .draw_series(LineSeries::new(
                [(x, 0.0), (x, y_max)],
                color.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(format!("{name} {x:.0} µs"))
            .legend(legend_mark(color, 2));
    }
    draw_legend(&mut chart, SeriesLabelPosition::MiddleRight, 13, file)?;
    root.present().map_err(|e| err(&e))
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

    #[test]
    fn the_last_bin_holds_everything_beyond_and_non_finite_samples_none() {
        let counts = histogram(&[0.5, 1.5, 1.6, 1e9, f64::NAN], 1.0);
        assert_eq!((counts[0], counts[1], counts[BINS - 1]), (1, 2, 1));
        assert_eq!(counts.iter().sum::<u64>(), 4);
    }

    #[test]
    fn eye_in_head_is_relative_to_the_head() {
        // Head rolled 10° about x; left eye level in space, right eye rolled with the head.
        let q = |a: f64| [(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0];
        let r = 10f64.to_radians();
        let m = Truth {
            head_quat: q(r),
            eye_quat: [q(0.0), q(r)],
            gaze_error: [0.01, f64::NAN],
            ..Truth::default()
        };
        let row = TruthRow::of(1.0, &m);
        assert!((row.head[0] - 10.0).abs() < 1e-9);
        assert!((row.eye_in_head[0][0] + 10.0).abs() < 1e-9);
        assert!(row.eye_in_space[0][0].abs() < 1e-9);
        assert!(row.eye_in_head[1][0].abs() < 1e-9);
        assert!((row.gaze_error_deg[0] - 0.01f64.to_degrees()).abs() < 1e-12);
        assert!(row.gaze_error_deg[1].is_nan());
    }

    #[test]
    fn a_timeline_writes_the_plots_it_has_data_for() {
        let out = std::env::temp_dir().join(format!("gaze-eval-plots-{}", std::process::id()));
        std::fs::create_dir_all(&out).unwrap();
        let only_nan = Timeline {
            duration_s: 1.0,
            latency_us: vec![f64::NAN],
            ..Timeline::default()
        };
        assert!(all(&only_nan, &out).unwrap().is_empty(), "warns, no plot");
        let truth: Vec<TruthRow> = (0..20)
            .map(|i| TruthRow::of(i as f64 * 0.1, &Truth::default()))
            .collect();
        let tl = Timeline {
            duration_s: 2.0,
            truth: &truth,
            mode_changes: vec![Mark {
                t_s: 0.5,
                label: "full".into(),
            }],
            restarts: vec![Mark {
                t_s: 1.0,
                label: "tracker".into(),
            }],
            latency_us: vec![300.0, 320.0, 900.0],
        };
        let files = all(&tl, &out).unwrap();
        assert_eq!(files, ["timeseries.png", "gaze_error.png", "latency.png"]);
        for f in &files {
            assert!(std::fs::metadata(out.join(f)).unwrap().len() > 1000, "{f}");
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}
