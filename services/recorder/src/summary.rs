//! `gaze-recorder report`'s summary on the terminal: the figures of a report and where its files went.

use crate::report::Metrics;
use std::path::Path;

/// Prints `m` (written to `out`) for the terminal.
pub fn print(m: &Metrics, out: &Path) {
    println!(
        "recording: {} file(s), {:.1} s",
        m.files.len(),
        m.duration_s
    );
    for f in &m.files {
        let state = match (&f.cut, f.finished) {
            (Some(why), _) => format!("cut ({why})"),
            (None, true) => "finished".to_string(),
            (None, false) => "cut".to_string(),
        };
        println!("  {}  {} messages, {state}", f.path, f.messages);
    }
    if !m.skipped.is_empty() {
        println!("  left out (other runs): {}", m.skipped.join(", "));
    }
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
    match &m.loss_total {
        Some(l) => println!(
            "  lost: {} messages skipped in their seq, {} dropped on the way to disk",
            l.seq_gaps, l.queue_dropped
        ),
        None => println!("  lost: not recorded (no file has loss counts)"),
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
