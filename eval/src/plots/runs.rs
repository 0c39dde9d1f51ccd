//! Plots of one experiment's schemes overlaid (the paper's Fig. 6 and 7) and of a sweep (Bode).

use super::{FAMILY, PlotError, draw_legend, err, legend_mark, register_font};
use gaze_common::geometry::{JointOrder, from_wxyz};
use gaze_common::msg::Truth;
use plotters::prelude::*;
use std::path::Path;

const COLORS: [RGBColor; 10] = [
    RGBColor(120, 120, 120),
    RGBColor(230, 120, 20),
    RGBColor(30, 120, 200),
    RGBColor(200, 40, 40),
    RGBColor(20, 160, 60),
    RGBColor(140, 60, 180),
    RGBColor(240, 190, 40),
    RGBColor(20, 190, 200),
    RGBColor(240, 110, 170),
    RGBColor(0, 0, 0),
];

/// The palette every plot of modes uses, in mode order.
pub(super) fn color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

/// At most this many points per curve.
const MAX_POINTS: usize = 3000;

/// One scheme's run: its name and its truth.
pub type Series<'a> = (&'a str, &'a [Truth]);

fn decimate(tr: &[Truth]) -> impl Iterator<Item = &Truth> {
    let step = tr.len().div_ceil(MAX_POINTS).max(1);
    tr.iter().step_by(step)
}

/// The first run's time span, or (0, 1) without one.
fn time_span(runs: &[Series]) -> (f64, f64) {
    runs.first()
        .and_then(|(_, tr)| Some((tr.first()?.sim_time_s, tr.last()?.sim_time_s)))
        .unwrap_or((0.0, 1.0))
}

/// Head, eye-in-head and eye-in-space angles (left eye) per axis against time, every mode overlaid.
pub fn time_series(
    file: &Path,
    title: &str,
    runs: &[Series],
    order: JointOrder,
) -> Result<(), PlotError> {
    register_font();
    let err = err(file);
    let root = BitMapBackend::new(file, (1800, 1150)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root.titled(title, (FAMILY, 26)).map_err(|e| err(&e))?;
    let cells = root.split_evenly((3, 3));
    let axes = ["yaw", "pitch", "roll"];
    let kinds = ["head", "eye in head", "eye in space"];
    let value = |t: &Truth, kind: usize, axis: usize| -> f64 {
        match kind {
            0 => [t.head_rpy[2], t.head_rpy[1], t.head_rpy[0]][axis],
            1 => t.eye_in_head[0][axis],
            _ => order.decompose(&from_wxyz(t.eye_quat[0])).angles[axis],
        }
        .to_degrees()
    };
    let (t0, t1) = time_span(runs);
    for (i, cell) in cells.iter().enumerate() {
        let (axis, kind) = (i / 3, i % 3);
        let (lo, hi) = runs
            .iter()
            .flat_map(|(_, tr)| decimate(tr).map(|t| value(t, kind, axis)))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        let pad = ((hi - lo) * 0.1).max(0.05);
        let mut chart = ChartBuilder::on(cell)
            .caption(
                format!("{} {} (deg)", kinds[kind], axes[axis]),
                (FAMILY, 18),
            )
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(50)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .label_style((FAMILY, 13))
            .draw()
            .map_err(|e| err(&e))?;
        for (m, (name, tr)) in runs.iter().enumerate() {
            let s = chart
                .draw_series(LineSeries::new(
                    decimate(tr).map(|t| (t.sim_time_s, value(t, kind, axis))),
                    color(m).stroke_width(2),
                ))
                .map_err(|e| err(&e))?;
            if i == 0 {
                s.label(*name).legend(legend_mark(color(m), 3));
            }
        }
        if i == 0 {
            draw_legend(&mut chart, SeriesLabelPosition::MiddleRight, 14, file)?;
        }
    }
    root.present().map_err(|e| err(&e))
}

/// Gaze error (worse of the two eyes, degrees, log scale) against time, every mode overlaid.
pub fn gaze_error(file: &Path, title: &str, runs: &[Series]) -> Result<(), PlotError> {
    register_font();
    let err = err(file);
    let root = BitMapBackend::new(file, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (t0, t1) = time_span(runs);
    let y = |t: &Truth| t.gaze_error[0].max(t.gaze_error[1]).to_degrees().max(1e-4);
    let hi = runs
        .iter()
        .flat_map(|(_, tr)| decimate(tr).map(y))
        .fold(0.01f64, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FAMILY, 24))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(t0..t1, (1e-3..hi * 1.5).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("gaze error, worse eye (deg)")
        .label_style((FAMILY, 14))
        .draw()
        .map_err(|e| err(&e))?;
    for (m, (name, tr)) in runs.iter().enumerate() {
        chart
            .draw_series(LineSeries::new(
                decimate(tr).map(|t| (t.sim_time_s, y(t))),
                color(m).stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(*name)
            .legend(legend_mark(color(m), 3));
    }
    draw_legend(&mut chart, SeriesLabelPosition::MiddleRight, 15, file)?;
    root.present().map_err(|e| err(&e))
}

/// One curve of a Bode plot: (frequency, value) points.
pub struct Curve {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// One panel of a Bode plot: its y label, whether its y axis is logarithmic, its curves.
pub type Panel = (&'static str, bool, Vec<Curve>);

/// Residual ratio, gain and phase against frequency (log axes), one curve per mode and rate.
pub fn bode(file: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
    register_font();
    let err = err(file);
    let root = BitMapBackend::new(file, (1400, 400 * panels.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root.titled(title, (FAMILY, 24)).map_err(|e| err(&e))?;
    let cells = root.split_evenly((panels.len(), 1));
    for (cell, (label, log_y, curves)) in cells.iter().zip(panels) {
        let pts = || {
            curves
                .iter()
                .flat_map(|c| c.points.iter())
                .filter(|p| p.1.is_finite())
        };
        let (f0, f1) = pts().fold((f64::INFINITY, 0.0f64), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
        let (lo, hi) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
        if !f0.is_finite() || !lo.is_finite() {
            continue;
        }
        let mut chart = ChartBuilder::on(cell);
        chart.margin(10).x_label_area_size(32).y_label_area_size(60);
        let x = (f0 * 0.9..f1 * 1.1).log_scale();
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("frequency (Hz)")
                    .y_desc(*label)
                    .x_label_formatter(&|v: &f64| format!("{v:.3}"))
                    .y_label_formatter(&|v: &f64| format!("{v:.3}"))
                    .label_style((FAMILY, 14))
                    .draw()
                    .map_err(|e| err(&e))?;
                for (m, c) in curves.iter().enumerate() {
                    let p: Vec<(f64, f64)> = c
                        .points
                        .iter()
                        .copied()
                        .filter(|p| p.1.is_finite())
                        .collect();
                    chart
                        .draw_series(LineSeries::new(p.clone(), color(m).stroke_width(2)))
                        .map_err(|e| err(&e))?
                        .label(c.name.clone())
                        .legend(legend_mark(color(m), 3));
                    chart
                        .draw_series(p.into_iter().map(|q| Circle::new(q, 3, color(m).filled())))
                        .map_err(|e| err(&e))?;
                }
                draw_legend(&mut chart, SeriesLabelPosition::MiddleRight, 13, file)?;
            }};
        }
        if *log_y {
            let lo = lo.max(1e-4);
            draw!(
                chart
                    .build_cartesian_2d(x, (lo * 0.7..hi * 1.4).log_scale())
                    .map_err(|e| err(&e))?
            );
        } else {
            let pad = ((hi - lo) * 0.1).max(1.0);
            draw!(
                chart
                    .build_cartesian_2d(x, (lo - pad)..(hi + pad))
                    .map_err(|e| err(&e))?
            );
        }
    }
    root.present().map_err(|e| err(&e))
}
