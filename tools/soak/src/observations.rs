//! What the soak saw on the bus: heartbeats, eye commands and motor states, folded into the figures that
//! soak.json reports and that decide when a faulted process is back.

use crate::checks::{self, LifetimeCounter, StaleExecution, StaleKind};
use gaze_common::msg::{EyeCommand, Health, MotorState, motor_outcome};
use gaze_common::topics::heartbeat;
use std::collections::HashMap;

/// Executed commands this far apart mean execution paused (60 Hz: 17 ms apart).
const RESUMED_AFTER_NS: u64 = 100_000_000;
/// How many stale executions are kept as examples for the report.
const STALE_EXAMPLES: usize = 20;

/// One message taken off the bus.
#[derive(Debug, Clone)]
pub enum Seen {
    /// A heartbeat and when it was taken. Heartbeats and states are boxed: they are several times the size
    /// of a command.
    Health(Box<Health>, u64),
    Command(EyeCommand),
    State(Box<MotorState>),
}

/// The figures folded from every message seen.
#[derive(Debug, Clone, Default)]
pub struct Observations {
    /// A command older than this when its last byte went out is stale.
    pub deadline_ns: u64,
    /// When each pid's first heartbeat was taken.
    pub first_beat_ns: HashMap<u32, u64>,
    pub eye_commands: u64,
    pub nan_commands: u64,
    /// Motor states of eye cycles (not neck-only ones).
    pub eye_states: u64,
    last_executed_ns: u64,
    /// When execution resumed after a pause (a bus or motor fault).
    pub resumed_ns: Vec<u64>,
    pub stale_started_stale: u64,
    /// How long each write that started fresh and ended stale took, ms.
    pub stalled_in_write_ms: Vec<f64>,
    /// Executed cycles without command bytes that ended past the deadline (nothing stale went out).
    pub empty_cycles_late: u64,
    /// (written_ns, what) of the first stale commands executed, for the report.
    pub stale_examples: Vec<(u64, StaleExecution)>,
    /// IMU gaps at fusion, summed over fusion's lives.
    pub imu_gaps: LifetimeCounter,
    /// (when, how many) of every growth of fusion's gap counter.
    pub gap_events: Vec<(u64, u64)>,
    pub deadline_misses: LifetimeCounter,
}

impl Observations {
    pub fn new(deadline_ns: u64) -> Self {
        Self {
            deadline_ns,
            ..Self::default()
        }
    }

    pub fn on(&mut self, seen: Seen) {
        match seen {
            Seen::Health(h, now_ns) => self.on_health(&h, now_ns),
            Seen::Command(c) => self.on_command(&c),
            Seen::State(s) => self.on_state(&s),
        }
    }

    /// Stale commands executed, of either kind.
    pub fn stale_executed(&self) -> u64 {
        self.stale_started_stale + self.stalled_in_write_ms.len() as u64
    }

    fn on_health(&mut self, h: &Health, now_ns: u64) {
        self.first_beat_ns.entry(h.pid).or_insert(now_ns);
        match h.name.as_str() {
            "fusion" => {
                if let Some(v) = h.counter(heartbeat::fusion::IMU_GAPS) {
                    let grew = self.imu_gaps.update(h.pid, v);
                    if grew > 0 {
                        self.gap_events.push((now_ns, grew));
                    }
                }
            }
            "motor" => {
                if let Some(v) = h.counter(heartbeat::motor::DEADLINE_MISS) {
                    self.deadline_misses.update(h.pid, v);
                }
            }
            _ => {}
        }
    }

    fn on_command(&mut self, c: &EyeCommand) {
        self.eye_commands += 1;
        self.nan_commands += u64::from(checks::is_non_finite(c));
    }

    fn on_state(&mut self, s: &MotorState) {
        if s.outcome != motor_outcome::NECK {
            self.eye_states += 1;
        }
        if s.outcome == motor_outcome::EXECUTED {
            if s.written_ns.saturating_sub(self.last_executed_ns) > RESUMED_AFTER_NS {
                self.resumed_ns.push(s.written_ns);
            }
            self.last_executed_ns = self.last_executed_ns.max(s.written_ns);
        }
        if let Some(x) = checks::stale_execution(s, self.deadline_ns) {
            match x.kind {
                StaleKind::StartedStale => self.stale_started_stale += 1,
                StaleKind::StalledInWrite => self.stalled_in_write_ms.push(x.write_ns as f64 / 1e6),
            }
            if self.stale_examples.len() < STALE_EXAMPLES {
                self.stale_examples.push((s.written_ns, x));
            }
        }
        self.empty_cycles_late += u64::from(checks::is_empty_cycle_late(s, self.deadline_ns));
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use gaze_common::msg::{Counter, Name32};
    use heartbeat::fusion::IMU_GAPS;
    use heartbeat::motor::DEADLINE_MISS;

    pub(crate) const MS: u64 = 1_000_000;

    /// A heartbeat of `name` in `pid` with the given counters.
    pub(crate) fn beat(name: &str, pid: u32, counters: &[(&str, u64)]) -> Box<Health> {
        let mut h = Health {
            name: Name32::new(name),
            pid,
            n_counters: counters.len() as u32,
            ..Health::default()
        };
        for (slot, (n, v)) in h.counters.iter_mut().zip(counters) {
            *slot = Counter {
                name: Name32::new(n),
                value: *v,
            };
        }
        Box::new(h)
    }

    /// An executed eye cycle of a command acquired at `t_ms`, written from `start_ms` to `end_ms`.
    pub(crate) fn executed(t_ms: u64, start_ms: u64, end_ms: u64) -> MotorState {
        MotorState {
            t_ns: t_ms * MS,
            write_start_ns: start_ms * MS,
            written_ns: end_ms * MS,
            command_bytes: 40,
            outcome: motor_outcome::EXECUTED,
            ..MotorState::default()
        }
    }

    #[test]
    fn fusion_gaps_are_summed_over_lives_with_when_they_grew() {
        let mut o = Observations::new(50 * MS);
        o.on(Seen::Health(beat("fusion", 10, &[(IMU_GAPS, 2)]), 100));
        o.on(Seen::Health(beat("fusion", 10, &[(IMU_GAPS, 2)]), 200));
        o.on(Seen::Health(beat("fusion", 11, &[(IMU_GAPS, 3)]), 300));
        o.on(Seen::Health(beat("motor", 12, &[(DEADLINE_MISS, 4)]), 400));
        assert_eq!(o.imu_gaps.total(), 5);
        assert_eq!(o.gap_events, [(100, 2), (300, 3)]);
        assert_eq!(o.deadline_misses.total(), 4);
        assert_eq!(o.first_beat_ns[&10], 100, "the first heartbeat is kept");
        assert_eq!(o.first_beat_ns[&12], 400);
    }

    #[test]
    fn stale_executions_are_counted_by_kind_and_pauses_found() {
        let mut o = Observations::new(50 * MS);
        o.on(Seen::State(Box::new(executed(1000, 1001, 1010))));
        o.on(Seen::State(Box::new(executed(1017, 1018, 1027))));
        // Fresh at the start, held in the write: stalled. Started past the deadline: started stale.
        o.on(Seen::State(Box::new(executed(1500, 1510, 1600))));
        o.on(Seen::State(Box::new(executed(1600, 1655, 1660))));
        let mut neck = executed(1800, 1801, 1802);
        neck.outcome = motor_outcome::NECK;
        o.on(Seen::State(Box::new(neck)));
        assert_eq!(o.eye_states, 4);
        assert_eq!(
            (o.stale_started_stale, o.stalled_in_write_ms.as_slice()),
            (1, [90.0].as_slice())
        );
        assert_eq!(o.stale_executed(), 2);
        assert_eq!(o.stale_examples.len(), 2);
        // The first execution, and the one after a 573 ms pause; not the one 17 ms after it.
        assert_eq!(o.resumed_ns, [1010 * MS, 1600 * MS]);
    }

    #[test]
    fn non_finite_commands_are_counted() {
        let mut o = Observations::default();
        let mut c = EyeCommand::default();
        o.on(Seen::Command(c));
        c.eyes[0].angles[1] = f64::NAN;
        o.on(Seen::Command(c));
        assert_eq!((o.eye_commands, o.nan_commands), (2, 1));
    }
}
