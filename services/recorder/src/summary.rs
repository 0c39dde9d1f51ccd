//! `gaze-recorder report`'s summary on the terminal: the figures of a report and where its files went.

use crate::report::Metrics;
use std::path::Path;

/// Prints `m` (written to `out`) for the terminal.
pub fn print(m: &Metrics, out: &Path) {
    println!("recording {} ({:.1} s)", m.recording, m.duration_s);
    for (topic, c) in &m.channels {
        println!("  {topic:16} {:8} messages {:8.2} Hz", c.count, c.rate_hz);
    }
    if let Some(l) = &m.wire_to_wire_us {
        println!(
            "  wire-to-wire µs: p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  ({} commands)",
            l.p50, l.p99, l.p999, l.max, l.count
        );
    }
    if let Some(g) = &m.gaze_error_deg {
        for (eye, e) in g {
            println!(
                "  gaze error {eye:5} deg: rms {:.3}  max {:.3}",
                e.rms, e.max
            );
        }
    }
    if let Some(s) = &m.stabilization {
        println!("  stabilization: {s}");
    }
    println!(
        "  mode changes {}, restarts {}",
        m.mode_changes.len(),
        m.restarts.len()
    );
    println!("report: {}", out.join("metrics.json").display());
    for p in &m.plots {
        println!("plot:   {}", out.join(p).display());
    }
}
