//! The live figures of the last seconds, from what the set publishes: the fusion mode (each `EyeCommand`
//! carries it), wire to wire (`MotorState::wire_to_wire_ns`), gaze error and retinal slip (`Truth`, which
//! only the simulator knows) and the motor bus (gaze-motor's heartbeat counters). Pure: samples in, figures
//! out, at a time the caller gives.

use gaze_bench::MotorBus;
use gaze_common::msg::{EyeCommand, Health, Mode, MotorState, Truth};
use gaze_common::topics::heartbeat::motor;
use gaze_eval::metrics::{MetricsSpec, compute};
use gaze_eval::percentiles::Percentiles;
use std::collections::VecDeque;

/// Samples of the last `span_ns`, by their CLOCK_MONOTONIC stamps.
#[derive(Debug, Clone)]
pub struct LiveWindow {
    span_ns: u64,
    /// (the command's last byte written, wire to wire µs) of every executed command.
    wire_to_wire: VecDeque<(u64, f64)>,
    truth: VecDeque<Truth>,
    /// (published, mode) of the newest eye command.
    last_command: Option<(u64, u32)>,
    /// gaze-motor's heartbeats, of one process (a restarted motor counts from 0 again).
    motor_beats: VecDeque<Health>,
}

/// What the dashboard shows below the processes; `None` where nothing came in the window.
#[derive(Debug, Clone)]
pub struct Figures {
    pub span_s: f64,
    /// The newest eye command's mode (`None`: an unknown number).
    pub mode: Option<Option<Mode>>,
    pub wire_to_wire_us: Option<Percentiles>,
    pub stabilization: Option<Stabilization>,
    /// `Err`: why there is no figure.
    pub bus: Result<MotorBus, String>,
}

/// Gaze error and retinal slip over the window, as the experiments compute them (the worse eye counts).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stabilization {
    pub gaze_error_rms_deg: f64,
    pub retinal_slip_rms_px_s: f64,
}

impl LiveWindow {
    pub fn new(span_ns: u64) -> Self {
        Self {
            span_ns,
            wire_to_wire: VecDeque::new(),
            truth: VecDeque::new(),
            last_command: None,
            motor_beats: VecDeque::new(),
        }
    }

    pub fn motor_state(&mut self, m: &MotorState) {
        if let Some(ns) = m.wire_to_wire_ns() {
            self.wire_to_wire
                .push_back((m.written_ns, ns as f64 * 1e-3));
        }
    }

    pub fn eye_command(&mut self, c: &EyeCommand) {
        self.last_command = Some((c.published_ns, c.mode));
    }

    pub fn truth(&mut self, t: Truth) {
        self.truth.push_back(t);
    }

    /// Keeps the heartbeats that carry the motor bus's counters.
    pub fn health(&mut self, h: &Health) {
        if h.counter(motor::BUS_US).is_none() || h.counter(motor::CYCLES).is_none() {
            return;
        }
        let restarted = self.motor_beats.back().is_some_and(|last| {
            last.pid != h.pid || h.counter(motor::CYCLES) < last.counter(motor::CYCLES)
        });
        if restarted {
            self.motor_beats.clear();
        }
        self.motor_beats.push_back(*h);
    }

    /// The figures at `now_ns`; forgets what is older than the window. `motor_period_ms`: the control
    /// period the bus figure is a share of, or why it is unknown.
    pub fn figures(&mut self, now_ns: u64, motor_period_ms: &Result<f64, String>) -> Figures {
        let from = now_ns.saturating_sub(self.span_ns);
        while self.wire_to_wire.front().is_some_and(|&(t, _)| t < from) {
            self.wire_to_wire.pop_front();
        }
        while self.truth.front().is_some_and(|t| t.t_ns < from) {
            self.truth.pop_front();
        }
        // Two heartbeats are needed for a growth: keep the newest one that is out of the window as the base.
        while self.motor_beats.len() > 2 && self.motor_beats[1].t_ns < from {
            self.motor_beats.pop_front();
        }
        if self.motor_beats.back().is_some_and(|h| h.t_ns < from) {
            self.motor_beats.clear();
        }
        let latencies: Vec<f64> = self.wire_to_wire.iter().map(|&(_, us)| us).collect();
        let truth: Vec<Truth> = self.truth.iter().copied().collect();
        let stabilization = (!truth.is_empty()).then(|| {
            let m = compute(&truth, &MetricsSpec::default());
            Stabilization {
                gaze_error_rms_deg: m.residual_rms_deg,
                retinal_slip_rms_px_s: m.retinal_slip_rms_px_s,
            }
        });
        let bus = match (self.motor_beats.front(), self.motor_beats.back()) {
            (Some(a), Some(b)) if a.seq != b.seq => match motor_period_ms {
                Ok(period) => MotorBus::between(a, b, *period).map_err(|e| e.to_string()),
                Err(why) => Err(why.clone()),
            },
            _ => Err("no heartbeat of gaze-motor with bus counters".into()),
        };
        Figures {
            span_s: self.span_ns as f64 * 1e-9,
            mode: self
                .last_command
                .filter(|&(t, _)| t >= from)
                .map(|(_, mode)| Mode::from_u32(mode)),
            wire_to_wire_us: Percentiles::of(&latencies),
            stabilization,
            bus,
        }
    }
}

impl Figures {
    /// (label, value) lines, `n/a` with the reason where there is no figure.
    pub fn lines(&self) -> Vec<(&'static str, String)> {
        let span = format!("last {:.0} s", self.span_s);
        let mode = match self.mode {
            Some(Some(m)) => m.name().to_string(),
            Some(None) => "unknown mode number".into(),
            None => format!("n/a (no eye command in the {span})"),
        };
        let w2w = match &self.wire_to_wire_us {
            Some(p) => format!(
                "p50 {:.0} µs  p99 {:.0} µs  ({} commands, {span})",
                p.p50, p.p99, p.count
            ),
            None => format!("n/a (no command written to the bus in the {span})"),
        };
        let (error, slip) = match &self.stabilization {
            Some(s) => (
                format!("{:.3}° RMS, worse eye ({span})", s.gaze_error_rms_deg),
                format!(
                    "{:.1} px/s RMS, worse eye ({span})",
                    s.retinal_slip_rms_px_s
                ),
            ),
            None => {
                let why = format!("n/a (no truth in the {span}: only the simulator knows it)");
                (why.clone(), why)
            }
        };
        let bus = match &self.bus {
            Ok(b) => format!(
                "{:.0} % of the control period ({:.2} ms wire, {:.0} bytes per cycle)",
                b.utilization * 100.0,
                b.wire_ms_per_cycle,
                b.bytes_per_cycle
            ),
            Err(why) => format!("n/a ({why})"),
        };
        vec![
            ("fusion mode", mode),
            ("wire to wire", w2w),
            ("gaze error", error),
            ("retinal slip", slip),
            ("motor bus", bus),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::health::Heartbeat;
    use gaze_common::msg::{ProcState, motor_outcome};

    const S: u64 = 1_000_000_000;
    const PERIOD: Result<f64, String> = Ok(16.0);

    fn executed(written_ns: u64, latency_ns: u64) -> MotorState {
        MotorState {
            t_ns: written_ns - latency_ns,
            written_ns,
            command_bytes: 40,
            outcome: motor_outcome::EXECUTED,
            ..MotorState::default()
        }
    }

    #[test]
    fn wire_to_wire_is_of_the_window_only() {
        let mut w = LiveWindow::new(5 * S);
        // An old slow command, then 99 at 40 µs and one at 200 µs in the window; a held one counts not.
        w.motor_state(&executed(S, 9_000_000));
        for i in 0..99 {
            w.motor_state(&executed(10 * S + i * 10_000_000, 40_000));
        }
        w.motor_state(&executed(12 * S, 200_000));
        w.motor_state(&MotorState {
            outcome: motor_outcome::STALE_HELD,
            ..executed(12 * S, 50_000_000)
        });
        let f = w.figures(13 * S, &PERIOD);
        let p = f.wire_to_wire_us.unwrap();
        assert_eq!((p.p50, p.p99, p.max, p.count), (40.0, 40.0, 200.0, 100));
        // Nothing new for 10 s: no figure, and the reason says so.
        let f = w.figures(23 * S, &PERIOD);
        assert!(f.wire_to_wire_us.is_none());
        assert_eq!(
            f.lines()[1].1,
            "n/a (no command written to the bus in the last 5 s)"
        );
    }

    #[test]
    fn mode_is_the_newest_command_s_while_commands_come() {
        let mut w = LiveWindow::new(5 * S);
        assert_eq!(w.figures(S, &PERIOD).mode, None);
        for (t, mode) in [(S, Mode::Full), (2 * S, Mode::VorOnly)] {
            w.eye_command(&EyeCommand {
                published_ns: t,
                mode: mode as u32,
                ..EyeCommand::default()
            });
        }
        let f = w.figures(3 * S, &PERIOD);
        assert_eq!(f.mode, Some(Some(Mode::VorOnly)));
        assert_eq!(f.lines()[0], ("fusion mode", "vor-only".to_string()));
        assert_eq!(w.figures(8 * S, &PERIOD).mode, None, "silent for 6 s");
    }

    #[test]
    fn gaze_error_and_slip_come_from_truth_or_say_n_a() {
        let mut w = LiveWindow::new(5 * S);
        let f = w.figures(S, &PERIOD);
        assert!(f.stabilization.is_none());
        assert_eq!(
            f.lines()[2].1,
            "n/a (no truth in the last 5 s: only the simulator knows it)"
        );
        // Left eye 1° then 3° off, right eye 0.5°: the worse eye's RMS is √5°.
        for (k, left_deg) in [1.0f64, 3.0].into_iter().enumerate() {
            w.truth(Truth {
                t_ns: 2 * S + k as u64,
                gaze_error: [left_deg.to_radians(), 0.5f64.to_radians()],
                retinal_slip_px_s: [4.0, 2.0],
                ..Truth::default()
            });
        }
        let s = w.figures(3 * S, &PERIOD).stabilization.unwrap();
        assert!((s.gaze_error_rms_deg - 5f64.sqrt()).abs() < 1e-9, "{s:?}");
        assert!((s.retinal_slip_rms_px_s - 4.0).abs() < 1e-9);
    }

    fn motor_beat(hb: &mut Heartbeat, t_ns: u64, cycles: u64, us: u64) -> Health {
        let mut h = hb.beat(
            ProcState::Running,
            0,
            &[
                (motor::CYCLES, cycles),
                (motor::BUS_BYTES, cycles * 100),
                (motor::BUS_US, us),
            ],
        );
        h.t_ns = t_ns;
        h
    }

    #[test]
    fn bus_utilization_from_the_motor_s_heartbeats_in_the_window() {
        let mut w = LiveWindow::new(5 * S);
        let mut hb = Heartbeat::new("motor");
        // Not the motor's: no bus counters.
        w.health(&Heartbeat::new("imu").beat(ProcState::Running, 0, &[("published", 5)]));
        assert_eq!(
            w.figures(S, &PERIOD).bus.err().as_deref(),
            Some("no heartbeat of gaze-motor with bus counters")
        );
        // 8 ms of wire per cycle early on, then 12 ms per cycle for the last 5 s.
        w.health(&motor_beat(&mut hb, S, 0, 0));
        w.health(&motor_beat(&mut hb, 2 * S, 60, 480_000));
        w.health(&motor_beat(&mut hb, 7 * S, 360, 4_080_000));
        // At 7.5 s the window starts at 2.5 s: the beat at 2 s is the base, the one at 1 s is forgotten.
        let now = 7 * S + S / 2;
        let b = w.figures(now, &PERIOD).bus.unwrap();
        assert_eq!(
            (b.cycles, b.wire_ms_per_cycle, b.utilization),
            (300, 12.0, 0.75)
        );
        assert_eq!(
            w.figures(now, &PERIOD).lines()[4].1,
            "75 % of the control period (12.00 ms wire, 100 bytes per cycle)"
        );
        // Without a control period, the reason is shown.
        let why = Err("no gaze-motor in the set file".to_string());
        assert_eq!(w.figures(now, &why).bus.err(), why.err());
        // A restarted motor (another pid) counts from 0: its first beat is no growth from the old one's.
        let mut hb2 = Heartbeat::new("motor");
        let restarted = |h: Health| Health {
            pid: h.pid + 1,
            ..h
        };
        w.health(&restarted(motor_beat(&mut hb2, 8 * S, 10, 100_000)));
        assert!(w.figures(8 * S, &PERIOD).bus.is_err());
        w.health(&restarted(motor_beat(&mut hb2, 9 * S, 70, 820_000)));
        let b = w.figures(9 * S, &PERIOD).bus.unwrap();
        assert_eq!((b.cycles, b.wire_ms_per_cycle), (60, 12.0));
    }
}
