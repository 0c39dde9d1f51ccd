//! What is derived for the JSON channels: the gaze error in degrees (from the simulator's truth), the
//! fusion mode and the tracker it follows, latency percentiles over the last seconds, and a table of the
//! processes' last heartbeats. Pure: messages and times in, serializable values out.

use gaze_common::msg::{
    ActiveTracker, EyeCommand, Health, Mode, MotorState, ProcState, TargetObs, Truth,
};
use gaze_eval::percentiles::Percentiles;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};

/// The gaze error of one `Truth`, in degrees (radians on the bus, degrees at the edges).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GazeError {
    pub t_ns: u64,
    pub sim_time_s: f64,
    /// Per eye (left, right): the geodesic angle.
    pub gaze_error_deg: [f64; 2],
    /// The worse eye's, which is the one the residual counts (docs/design.md, "What is measured").
    pub worse_eye_deg: f64,
    /// Per eye: the error's yaw, pitch and roll parts.
    pub yaw_pitch_roll_deg: [[f64; 3]; 2],
    pub retinal_slip_px_s: [f64; 2],
}

impl GazeError {
    pub fn of(t: &Truth) -> Self {
        let deg = |e: [f64; 2]| e.map(f64::to_degrees);
        let error = deg(t.gaze_error);
        Self {
            t_ns: t.t_ns,
            sim_time_s: t.sim_time_s,
            gaze_error_deg: error,
            worse_eye_deg: error[0].max(error[1]),
            yaw_pitch_roll_deg: t.gaze_error_ypr.map(|e| e.map(f64::to_degrees)),
            retinal_slip_px_s: t.retinal_slip_px_s,
        }
    }
}

/// The samples of one quantity over the last `span_ns` of their own time stamps.
#[derive(Debug, Clone)]
pub struct Window {
    span_ns: u64,
    samples: VecDeque<(u64, f64)>,
    newest_ns: Option<u64>,
}

impl Window {
    pub fn new(span_ns: u64) -> Self {
        Self {
            span_ns,
            samples: VecDeque::new(),
            newest_ns: None,
        }
    }

    /// Adds a sample; drops those older than the span before the newest. Samples come a little out of order
    /// (two cameras' observations, two trackers in a swap); one more than the span before the newest is a
    /// restarted publisher's, and what it replaces is history.
    pub fn push(&mut self, t_ns: u64, value: f64) {
        if self.newest_ns.is_some_and(|n| t_ns + self.span_ns < n) {
            self.samples.clear();
            self.newest_ns = None;
        }
        let newest = self.newest_ns.map_or(t_ns, |n| n.max(t_ns));
        self.newest_ns = Some(newest);
        self.samples.push_back((t_ns, value));
        let span = self.span_ns;
        self.samples.retain(|&(t, _)| t + span >= newest);
    }

    pub fn percentiles(&self) -> Option<Percentiles> {
        let values: Vec<f64> = self.samples.iter().map(|&(_, v)| v).collect();
        Percentiles::of(&values)
    }
}

/// Latency percentiles over the last `window_s` (each from its messages' own stamps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    pub t_ns: u64,
    pub window_s: f64,
    /// IMU frame's last byte read → command's last byte on the motor bus (`MotorState::wire_to_wire_ns`).
    pub wire_to_wire_us: Option<Percentiles>,
    /// IMU frame's last byte read → command published by fusion (`EyeCommand::published_ns − t_ns`).
    pub imu_to_command_us: Option<Percentiles>,
    /// The tracker's time on a frame (`TargetObs::processing_ns`).
    pub tracker_ms: Option<Percentiles>,
}

#[derive(Debug, Clone)]
pub struct Latency {
    span_ns: u64,
    wire_to_wire_us: Window,
    imu_to_command_us: Window,
    tracker_ms: Window,
}

impl Latency {
    pub fn new(span_ns: u64) -> Self {
        Self {
            span_ns,
            wire_to_wire_us: Window::new(span_ns),
            imu_to_command_us: Window::new(span_ns),
            tracker_ms: Window::new(span_ns),
        }
    }

    pub fn motor_state(&mut self, m: &MotorState) {
        if let Some(ns) = m.wire_to_wire_ns() {
            self.wire_to_wire_us.push(m.t_ns, ns as f64 / 1e3);
        }
    }

    pub fn eye_command(&mut self, c: &EyeCommand) {
        if c.published_ns >= c.t_ns && c.t_ns != 0 {
            self.imu_to_command_us
                .push(c.t_ns, (c.published_ns - c.t_ns) as f64 / 1e3);
        }
    }

    pub fn target(&mut self, o: &TargetObs) {
        self.tracker_ms.push(o.t_ns, o.processing_ns as f64 / 1e6);
    }

    pub fn summary(&self, t_ns: u64) -> LatencySummary {
        LatencySummary {
            t_ns,
            window_s: self.span_ns as f64 / 1e9,
            wire_to_wire_us: self.wire_to_wire_us.percentiles(),
            imu_to_command_us: self.imu_to_command_us.percentiles(),
            tracker_ms: self.tracker_ms.percentiles(),
        }
    }
}

/// The fusion mode of the latest command and the tracker the supervisor names active.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ModeSummary {
    pub t_ns: u64,
    /// `Mode` as on the bus; `None` before the first command.
    pub mode: Option<u32>,
    pub mode_name: &'static str,
    /// The command time at which this mode began (as far as this view has seen).
    pub since_ns: Option<u64>,
    pub active_tracker: Option<u32>,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct ModeState {
    mode: Option<(u32, u64)>,
    active_tracker: Option<u32>,
}

impl ModeState {
    /// Takes a command's mode; true if it differs from the last one.
    pub fn eye_command(&mut self, c: &EyeCommand) -> bool {
        let changed = self.mode.is_none_or(|(m, _)| m != c.mode);
        if changed {
            self.mode = Some((c.mode, c.t_ns));
        }
        changed
    }

    pub fn active_tracker(&mut self, a: &ActiveTracker) {
        self.active_tracker = Some(a.tracker_id);
    }

    /// Whether fusion follows `tracker_id`: the supervisor named it, or none is named yet.
    pub fn follows(&self, tracker_id: u32) -> bool {
        self.active_tracker.is_none_or(|id| id == tracker_id)
    }

    pub fn summary(&self, t_ns: u64) -> ModeSummary {
        let mode = self.mode.map(|(m, _)| m);
        ModeSummary {
            t_ns,
            mode,
            mode_name: mode.map_or("none yet", |m| {
                Mode::from_u32(m).map_or("unknown", Mode::name)
            }),
            since_ns: self.mode.map(|(_, since)| since),
            active_tracker: self.active_tracker,
        }
    }
}

/// One process in the health table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcessRow {
    pub name: String,
    pub pid: u32,
    pub state: &'static str,
    pub mode: u32,
    /// Since its last heartbeat, ms: a process that died or hung shows a growing age.
    pub age_ms: f64,
    /// Times its heartbeats came from another pid: restarts this view has seen.
    pub restarts_seen: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HealthSummary {
    pub t_ns: u64,
    /// By name.
    pub processes: Vec<ProcessRow>,
}

#[derive(Debug, Clone, Default)]
pub struct HealthTable {
    rows: BTreeMap<String, (Health, u32)>,
}

impl HealthTable {
    pub fn heartbeat(&mut self, h: &Health) {
        let name = h.name.as_str().to_string();
        let restarts = match self.rows.get(&name) {
            Some((last, n)) if last.pid != h.pid => n + 1,
            Some((_, n)) => *n,
            None => 0,
        };
        self.rows.insert(name, (*h, restarts));
    }

    pub fn summary(&self, now_ns: u64) -> HealthSummary {
        HealthSummary {
            t_ns: now_ns,
            processes: self
                .rows
                .iter()
                .map(|(name, (h, restarts))| ProcessRow {
                    name: name.clone(),
                    pid: h.pid,
                    state: ProcState::from_u32(h.state).map_or("unknown", ProcState::name),
                    mode: h.mode,
                    age_ms: now_ns.saturating_sub(h.t_ns) as f64 / 1e6,
                    restarts_seen: *restarts,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::health::Heartbeat;
    use gaze_common::msg::motor_outcome;

    const S: u64 = 1_000_000_000;

    #[test]
    fn the_gaze_error_is_in_degrees_and_the_worse_eye_counts() {
        let t = Truth {
            t_ns: 7,
            gaze_error: [0.01, 0.02],
            gaze_error_ypr: [[0.01, 0.0, 0.0], [0.0, -0.02, 0.0]],
            retinal_slip_px_s: [3.0, 4.0],
            ..Default::default()
        };
        let g = GazeError::of(&t);
        assert!((g.worse_eye_deg - 0.02f64.to_degrees()).abs() < 1e-12);
        assert!((g.gaze_error_deg[0] - 0.572_957_795).abs() < 1e-6);
        assert!((g.yaw_pitch_roll_deg[1][1] + 1.145_915_59).abs() < 1e-6);
        assert_eq!((g.t_ns, g.retinal_slip_px_s), (7, [3.0, 4.0]));
    }

    #[test]
    fn a_window_keeps_its_span_and_starts_over_when_time_goes_back() {
        let mut w = Window::new(5 * S);
        for i in 0..=10u64 {
            w.push(i * S, i as f64);
        }
        // 5 s before the newest (10 s) is kept: 5..=10.
        let p = w.percentiles().unwrap();
        assert_eq!((p.count, p.max), (6, 10.0));
        assert_eq!(p.p50, 7.0);
        // A sample a little out of order (another camera's) is kept with the rest.
        w.push(9 * S + S / 2, 9.5);
        assert_eq!(w.percentiles().unwrap().count, 7);
        w.push(S, 100.0);
        let p = w.percentiles().unwrap();
        assert_eq!((p.count, p.p50), (1, 100.0));
        assert!(Window::new(S).percentiles().is_none());
    }

    #[test]
    fn latency_takes_executed_commands_only_and_is_in_microseconds() {
        let mut l = Latency::new(5 * S);
        let executed = MotorState {
            t_ns: S,
            written_ns: S + 40_000,
            command_bytes: 30,
            ..Default::default()
        };
        l.motor_state(&executed);
        l.motor_state(&MotorState {
            outcome: motor_outcome::STALE_HELD,
            ..executed
        });
        l.eye_command(&EyeCommand {
            t_ns: S,
            published_ns: S + 12_000,
            ..Default::default()
        });
        l.target(&TargetObs {
            t_ns: S,
            processing_ns: 1_500_000,
            ..Default::default()
        });
        let s = l.summary(2 * S);
        let w2w = s.wire_to_wire_us.unwrap();
        assert_eq!((w2w.count, w2w.p99), (1, 40.0));
        assert_eq!(s.imu_to_command_us.unwrap().p50, 12.0);
        assert_eq!(s.tracker_ms.unwrap().p50, 1.5);
        assert_eq!(s.window_s, 5.0);
    }

    #[test]
    fn the_mode_reports_changes_and_the_tracker_fusion_follows() {
        let mut m = ModeState::default();
        assert_eq!(m.summary(1).mode_name, "none yet");
        assert!(m.follows(1) && m.follows(2), "no tracker named yet: any");
        let full = EyeCommand {
            t_ns: 10,
            mode: Mode::Full as u32,
            ..Default::default()
        };
        assert!(m.eye_command(&full));
        assert!(!m.eye_command(&EyeCommand { t_ns: 20, ..full }));
        assert!(m.eye_command(&EyeCommand {
            t_ns: 30,
            mode: Mode::VorOnly as u32,
            ..full
        }));
        m.active_tracker(&ActiveTracker {
            tracker_id: 2,
            ..Default::default()
        });
        let s = m.summary(40);
        assert_eq!(
            (s.mode, s.mode_name, s.since_ns, s.active_tracker),
            (Some(1), "vor-only", Some(30), Some(2))
        );
        assert!(m.follows(2) && !m.follows(1));
    }

    #[test]
    fn the_health_table_ages_each_process_and_counts_new_pids() {
        let mut t = HealthTable::default();
        let mut imu = Heartbeat::new("imu").beat(ProcState::Running, 0, &[]);
        imu.t_ns = S;
        let mut fusion = Heartbeat::new("fusion").beat(ProcState::Degraded, 1, &[]);
        fusion.t_ns = 2 * S;
        t.heartbeat(&imu);
        t.heartbeat(&fusion);
        t.heartbeat(&Health {
            pid: imu.pid + 1,
            ..imu
        });
        let s = t.summary(3 * S);
        let rows: Vec<_> = s
            .processes
            .iter()
            .map(|r| (r.name.as_str(), r.state, r.age_ms, r.restarts_seen))
            .collect();
        assert_eq!(
            rows,
            [
                ("fusion", "degraded", 1000.0, 0),
                ("imu", "running", 2000.0, 1)
            ]
        );
    }
}
