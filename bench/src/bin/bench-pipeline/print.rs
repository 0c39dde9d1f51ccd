//! The figures as the bench prints them: one line per measured window while it runs, and the summary of
//! bench.json at the end.

use crate::pipeline::{SetPlacement, Window};
use crate::report::BenchJson;
use std::fmt::Write;

pub fn window_line(p: SetPlacement, w: &Window) -> String {
    let s = &w.stages_us;
    format!(
        "pipeline {:10} wire-to-wire p50 {:6.1} p99 {:6.1} max {:7.1} µs (n {}); imu→command p50 {:.1} \
         p99 {:.1}, command→wire p50 {:.1} p99 {:.1}; control CPU {:.2} %; deadline misses {}; restarts {}",
        p.name(),
        w.wire_to_wire_us.p50,
        w.wire_to_wire_us.p99,
        w.wire_to_wire_us.max,
        w.wire_to_wire_us.count,
        s.imu_to_command.p50,
        s.imu_to_command.p99,
        s.command_to_wire.p50,
        s.command_to_wire.p99,
        w.control_cpu_percent,
        w.deadline_misses.total,
        w.restarts,
    )
}

/// The floors, the frame cases, CPU and memory, the motor bus and the targets; a line each.
pub fn summary(j: &BenchJson) -> String {
    let mut out = String::new();
    // Writing to a String cannot fail.
    let mut line = |args: std::fmt::Arguments| {
        let _ = writeln!(out, "{args}");
    };
    for (name, f) in [
        ("ipc_floor_us", &j.ipc_floor_us),
        ("uds_floor_us", &j.uds_floor_us),
    ] {
        for (p, c) in &f.by_placement {
            let (v, h) = (c.total, c.hops_us);
            line(format_args!(
                "{name:13} {p:9} p50 {:8.1}  p99 {:8.1}  max {:8.1}  n {}  hop p50 {:.1} + {:.1}",
                v.p50, v.p99, v.max, v.count, h[0].p50, h[1].p50
            ));
        }
    }
    for c in &j.frame_transport {
        line(format_args!(
            "frame {:4}x{:<4} {:8} consumers {}  iceoryx2 p50 {:7.1} p99 {:7.1} (publish {:6.1})  uds p50 \
             {:7.1} p99 {:7.1} (publish {:6.1})  uds/iox {:4.1}x",
            c.width,
            c.height,
            c.placement,
            c.consumers,
            c.iceoryx2_us.p50,
            c.iceoryx2_us.p99,
            c.publish_us.iceoryx2.p50,
            c.uds_us.p50,
            c.uds_us.p99,
            c.publish_us.uds.p50,
            c.uds_over_iceoryx2_p50
        ));
    }
    line(format_args!(
        "cpu % {:?}; rss KiB {:?}",
        j.cpu_percent,
        j.rss_kib
            .iter()
            .map(|(n, r)| (n, r.end_kib))
            .collect::<Vec<_>>()
    ));
    line(format_args!(
        "motor bus {:.1} B/cycle, {:.3} ms wire/cycle, utilization {:.3}; best placement {}",
        j.motor_bus.bytes_per_cycle,
        j.motor_bus.wire_ms_per_cycle,
        j.motor_bus.utilization,
        j.best_placement
    ));
    for (name, t) in &j.targets {
        line(format_args!(
            "target {name:48} {:9.3} {} {:6} {}",
            t.value,
            if t.sense == "le" { "≤" } else { "≥" },
            t.target,
            if t.met { "met" } else { "MISSED" }
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{bench_json, window};

    #[test]
    fn a_window_is_one_line_of_its_latencies_and_costs() {
        assert_eq!(
            window_line(SetPlacement::OneCpu, &window(60.0, 150.0)),
            "pipeline one_cpu    wire-to-wire p50   60.0 p99  150.0 max   150.0 µs (n 100); imu→command p50 \
             30.0 p99 75.0, command→wire p50 30.0 p99 75.0; control CPU 3.50 %; deadline misses 1; restarts 0"
        );
    }

    #[test]
    fn the_summary_has_a_line_per_floor_placement_frame_case_and_target() {
        let s = summary(&bench_json());
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines.len(), 2 + 2 + 2 + 6, "{s}");
        assert_eq!(
            lines[0],
            "ipc_floor_us  pipeline  p50     30.0  p99     60.0  max     60.0  n 100  hop p50 15.0 + 15.0"
        );
        assert!(
            lines[1].starts_with("uds_floor_us  pipeline  p50     45.0"),
            "{s}"
        );
        assert_eq!(
            lines[2],
            "frame  320x240  pipeline consumers 1  iceoryx2 p50   100.0 p99   200.0 (publish   50.0)  \
             uds p50   400.0 p99   800.0 (publish  150.0)  uds/iox  4.0x"
        );
        assert_eq!(
            lines[4],
            r#"cpu % {"imu": 1.5, "motor": 2.0}; rss KiB [("imu", 1100)]"#
        );
        assert_eq!(
            lines[5],
            "motor bus 120.0 B/cycle, 10.000 ms wire/cycle, utilization 0.600; best placement one_cpu"
        );
        assert_eq!(
            lines[6],
            format!("target {:48}     3.500 ≤     10 met", "control_cpu_percent")
        );
        assert_eq!(
            lines[7],
            format!(
                "target {:48}     4.000 ≥      3 met",
                "frames_320x240_3_consumers_uds_over_iceoryx2"
            )
        );
        assert!(s.ends_with('\n'));
    }
}
