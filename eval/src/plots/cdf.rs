//! Empirical distribution functions: the fraction of runs at or below each value, one step curve per
//! series (e.g. the residual ratio of each mode over the plants of a robustness study), on a log x axis.

use super::runs::color;
use super::{FAMILY, PlotError, draw_legend, err, legend_mark, register_font};
use plotters::prelude::*;
use std::path::Path;

/// One series: its name and its values (non-finite ones are left out).
pub type Sample<'a> = (&'a str, &'a [f64]);

/// The steps of the empirical CDF of `values`: (value, fraction ≤ value), ascending, finite values only.
pub fn steps(values: &[f64]) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len() as f64;
    v.iter()
        .enumerate()
        .map(|(i, x)| (*x, (i + 1) as f64 / n))
        .collect()
}

/// The CDF of every series overlaid, x (log scale) labelled `x_label`, with the 90 % line marked.
pub fn cdf(file: &Path, title: &str, x_label: &str, series: &[Sample]) -> Result<(), PlotError> {
    register_font();
    let err = err(file);
    let curves: Vec<(&str, Vec<(f64, f64)>)> =
        series.iter().map(|(name, v)| (*name, steps(v))).collect();
    let positive = || {
        curves
            .iter()
            .flat_map(|(_, c)| c.iter().map(|p| p.0))
            .filter(|x| *x > 0.0)
    };
    let lo = positive().fold(f64::INFINITY, f64::min);
    let hi = positive().fold(0.0, f64::max);
    // From just below a power of ten, so the decade's labels (0.01, 0.02, …) are drawn.
    let (lo, hi) = if lo.is_finite() {
        (0.99 * 10f64.powf(lo.log10().floor()), hi * 1.3)
    } else {
        (0.01, 1.0)
    };
    let root = BitMapBackend::new(file, (1200, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FAMILY, 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.02)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_labels(20)
        .x_desc(x_label)
        .y_desc("fraction of runs ≤ x")
        .x_label_formatter(&|v: &f64| format!("{v:.2}"))
        .label_style((FAMILY, 14))
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new(
            [(lo, 0.9), (hi, 0.9)],
            BLACK.mix(0.3).stroke_width(1),
        ))
        .map_err(|e| err(&e))?;
    for (m, (name, c)) in curves.iter().enumerate() {
        // A step up at each value: (x, before) then (x, after).
        let mut path = Vec::with_capacity(c.len() * 2);
        let mut below = 0.0;
        for &(x, f) in c.iter().filter(|p| p.0 > 0.0) {
            path.extend([(x, below), (x, f)]);
            below = f;
        }
        chart
            .draw_series(LineSeries::new(path, color(m).stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(*name)
            .legend(legend_mark(color(m), 3));
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight, 15, file)?;
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_rise_by_one_over_n_at_each_finite_value() {
        let s = steps(&[0.3, f64::NAN, 0.1, 0.2, 0.2]);
        assert_eq!(s, [(0.1, 0.25), (0.2, 0.5), (0.2, 0.75), (0.3, 1.0)]);
        assert!(steps(&[]).is_empty());
    }

    #[test]
    fn a_plot_is_written_for_any_series_even_empty_ones() {
        let dir = std::env::temp_dir().join(format!("gaze-cdf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("cdf.png");
        cdf(
            &file,
            "test",
            "residual ratio",
            &[("a", &[0.02, 0.03, 0.05]), ("b", &[]), ("c", &[0.0, 0.4])],
        )
        .unwrap();
        let bytes = std::fs::read(&file).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
