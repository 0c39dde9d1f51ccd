//! The process table: the supervisor's status rows (resident memory and where `/proc` says each process
//! runs among them) and where its set means each process to run. Pure: rows in, cells out.

use crate::set::SetView;
use gaze_supervisor::control::StatusRow;

pub const HEADER: [&str; 8] = [
    "NAME",
    "PID",
    "STATE",
    "RESTARTS",
    "CPU %",
    "RSS MiB",
    "HEARTBEAT",
    "PLACEMENT",
];

/// One row's cells, in `HEADER` order.
pub fn cells(row: &StatusRow, set: &SetView) -> [String; 8] {
    let dash = || "-".to_string();
    let rss = row
        .rss_kib
        .map_or_else(dash, |k| format!("{:.1}", k as f64 / 1024.0));
    let heartbeat = row
        .heartbeat_age_ms
        .map_or_else(dash, |ms| format!("{ms:.0} ms ago"));
    let placement = match set.process(&row.name) {
        None => format!("? (not in {})", set.file.display()),
        Some(p) => {
            let meant = p.placement.label();
            match &row.runs_on {
                Some(actual) if !p.placement.agrees(actual) => {
                    format!("{meant}, but {}", actual.label())
                }
                _ => meant,
            }
        }
    };
    [
        row.name.clone(),
        if row.pid == 0 {
            dash()
        } else {
            row.pid.to_string()
        },
        row.state.to_string(),
        row.restarts.to_string(),
        format!("{:.1}", row.cpu_percent),
        rss,
        heartbeat,
        placement,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_supervisor::config;
    use gaze_supervisor::control::RunsOn;
    use std::path::Path;

    fn set() -> SetView {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim.toml");
        SetView::new(
            Path::new("config/sim.toml"),
            &config::load(&file).unwrap(),
            Ok(16.7),
        )
    }

    fn row(name: &str, pid: u32, state: &'static str) -> StatusRow {
        StatusRow {
            name: name.into(),
            pid,
            state,
            restarts: 2,
            cpu_percent: 1.3,
            rss_kib: Some(10_240),
            heartbeat_age_ms: Some(37.0),
            runs_on: None,
        }
    }

    fn runs(cpus: &str, fifo_priority: Option<u32>) -> Option<RunsOn> {
        Some(RunsOn {
            cpus_allowed: cpus.into(),
            fifo_priority,
        })
    }

    #[test]
    fn a_running_process_with_its_memory_and_placement() {
        let fusion = StatusRow {
            runs_on: runs("1", Some(31)),
            ..row("fusion", 4242, "running")
        };
        let c = cells(&fusion, &set());
        assert_eq!(
            c,
            [
                "fusion",
                "4242",
                "running",
                "2",
                "1.3",
                "10.0",
                "37 ms ago",
                "cpu 1 fifo 31"
            ]
        );
    }

    #[test]
    fn what_is_unknown_or_different_is_said() {
        // Running without the priority its set asks for, its memory not read yet.
        let motor = StatusRow {
            rss_kib: None,
            runs_on: runs("1", None),
            ..row("motor", 7, "running")
        };
        let c = cells(&motor, &set());
        assert_eq!(c[5], "-");
        assert_eq!(c[7], "cpu 1 fifo 32, but runs cpus 1 other");
        // Failed: no pid, no heartbeat, nothing read from /proc.
        let failed = StatusRow {
            heartbeat_age_ms: None,
            ..row("imu", 0, "failed")
        };
        let c = cells(&failed, &set());
        assert_eq!((&*c[1], &*c[6], &*c[7]), ("-", "-", "cpu 1 fifo 30"));
        // A process the set file does not have: the wrong --config.
        let c = cells(&row("camera-left", 9, "running"), &set());
        assert_eq!(c[7], "? (not in config/sim.toml)");
    }
}
