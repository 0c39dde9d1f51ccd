//! PNG plots, with plotters and an embedded font (DejaVu Sans, `eval/assets/`, licence beside it): plotters'
//! `ab_glyph` backend has no system font lookup, so the font ships with the code.
//!
//! - `runs`: one experiment's schemes overlaid (the paper's Fig. 6 and 7) and a frequency sweep (Bode);
//! - `recording`: a recording's report (angles and gaze error with mode changes and restarts marked, the
//!   wire-to-wire latency histogram);
//! - `cdf`: distributions over many runs (the robustness study's residual ratios).

pub mod cdf;
pub mod recording;
pub mod runs;

use plotters::prelude::*;
use std::path::Path;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

#[derive(Debug, thiserror::Error)]
#[error("plot {file}: {message}")]
pub struct PlotError {
    pub file: String,
    pub message: String,
}

/// Turns a drawing error into a `PlotError` naming `file`.
fn err(file: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError {
        file: file.display().to_string(),
        message: e.to_string(),
    }
}

/// Registers the embedded font once per process. The font is known good; if it were rejected the plots
/// would lose their text, not their curves, so that is a warning and not a failure.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_err() {
            tracing::warn!("embedded font rejected; plots will have no text");
        }
    });
}

/// A short line of `color`, for a legend entry.
fn legend_mark(color: RGBColor, width: u32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color.stroke_width(width))
}

/// The legend box every plot draws.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    font_size: u32,
    file: &Path,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, font_size))
        .draw()
        .map_err(|e| err(file)(&e))
}
