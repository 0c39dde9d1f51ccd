//! The checks on what the bus carried: non-finite commands, stale executions and late empty cycles, and
//! the counters that health messages report per process lifetime. Pure: times are passed in.

use gaze_common::msg::{EyeCommand, MotorState, motor_outcome};
use serde::Serialize;
use std::collections::BTreeMap;

/// A command with a NaN or infinite angle or rate: must never be published.
pub fn is_non_finite(c: &EyeCommand) -> bool {
    c.eyes.iter().any(|e| {
        e.angles
            .iter()
            .chain(e.rates.iter())
            .any(|v| !v.is_finite())
    })
}

/// How a stale command came to be executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StaleKind {
    /// Its write started past the deadline: the motor's check before the write let it through (a bug).
    /// Also a state that does not say when its write started (`write_start_ns` 0).
    StartedStale,
    /// Its write started fresh and ended past the deadline: the machine held the write.
    StalledInWrite,
}

/// An executed command whose last byte went out past the deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StaleExecution {
    pub kind: StaleKind,
    /// `written_ns − t_ns`.
    pub age_ns: u64,
    /// `write_start_ns − t_ns`.
    pub age_at_start_ns: u64,
    /// `written_ns − write_start_ns`: how long the write took.
    pub write_ns: u64,
    pub command_bytes: u32,
}

/// An eye command the motor executed although its IMU time was older than the deadline when its last byte
/// was written. A cycle that wrote no command bytes executed nothing new and is not one.
pub fn stale_execution(s: &MotorState, deadline_ns: u64) -> Option<StaleExecution> {
    let age_ns = s.written_ns.saturating_sub(s.t_ns);
    if s.outcome != motor_outcome::EXECUTED
        || s.t_ns == 0
        || s.command_bytes == 0
        || age_ns <= deadline_ns
    {
        return None;
    }
    // Without a write start, the write counts as started at the end: no stall is assumed.
    let write_start_ns = if s.write_start_ns == 0 {
        s.written_ns
    } else {
        s.write_start_ns
    };
    let age_at_start_ns = write_start_ns.saturating_sub(s.t_ns);
    let kind = if age_at_start_ns > deadline_ns {
        StaleKind::StartedStale
    } else {
        StaleKind::StalledInWrite
    };
    Some(StaleExecution {
        kind,
        age_ns,
        age_at_start_ns,
        write_ns: s.written_ns.saturating_sub(write_start_ns),
        command_bytes: s.command_bytes,
    })
}

/// An executed eye cycle that wrote no command bytes (no target changed) and ended past the deadline: it
/// put nothing stale on the wire. Counted only to show how often such cycles happen (before
/// `MotorState::command_bytes` they counted as stale executions).
pub fn is_empty_cycle_late(s: &MotorState, deadline_ns: u64) -> bool {
    s.outcome == motor_outcome::EXECUTED
        && s.t_ns != 0
        && s.command_bytes == 0
        && s.written_ns.saturating_sub(s.t_ns) > deadline_ns
}

/// A counter reported per process lifetime (it starts over at each restart), summed over lifetimes.
#[derive(Debug, Clone, Default)]
pub struct LifetimeCounter {
    by_pid: BTreeMap<u32, u64>,
}

impl LifetimeCounter {
    /// Records the counter's latest value in process `pid`; returns how much it grew since the last one.
    pub fn update(&mut self, pid: u32, value: u64) -> u64 {
        let last = self.by_pid.entry(pid).or_insert(0);
        let grew = value.saturating_sub(*last);
        *last = (*last).max(value);
        grew
    }

    pub fn total(&self) -> u64 {
        self.by_pid.values().sum()
    }
}

/// Sum of `events` (time, count) that fall outside every window [start, end).
pub fn outside_windows(events: &[(u64, u64)], windows: &[(u64, u64)]) -> u64 {
    events
        .iter()
        .filter(|(t, _)| !windows.iter().any(|(a, b)| (*a..*b).contains(t)))
        .map(|(_, n)| n)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_commands_are_found_anywhere() {
        let mut c = EyeCommand::default();
        assert!(!is_non_finite(&c));
        c.eyes[1].rates[2] = f64::INFINITY;
        assert!(is_non_finite(&c));
        c.eyes[1].rates[2] = 0.0;
        c.eyes[0].angles[0] = f64::NAN;
        assert!(is_non_finite(&c));
    }

    const MS: u64 = 1_000_000;

    /// An eye cycle of a command acquired at 1 s whose write started and ended `start_ms`, `end_ms` later.
    fn cycle(start_ms: u64, end_ms: u64, command_bytes: u32, outcome: u32) -> MotorState {
        MotorState {
            t_ns: 1000 * MS,
            write_start_ns: if command_bytes > 0 {
                (1000 + start_ms) * MS
            } else {
                0
            },
            written_ns: (1000 + end_ms) * MS,
            bytes_written: command_bytes + 10,
            command_bytes,
            outcome,
            ..MotorState::default()
        }
    }

    #[test]
    fn stale_executed_needs_age_execution_and_command_bytes() {
        let d = 50 * MS;
        assert!(stale_execution(&cycle(1, 51, 40, motor_outcome::EXECUTED), d).is_some());
        assert!(stale_execution(&cycle(1, 49, 40, motor_outcome::EXECUTED), d).is_none());
        assert!(stale_execution(&cycle(1, 50, 40, motor_outcome::EXECUTED), d).is_none());
        assert!(stale_execution(&cycle(60, 80, 40, motor_outcome::STALE_HELD), d).is_none());
        assert!(stale_execution(&cycle(60, 80, 40, motor_outcome::NECK), d).is_none());
        let mut no_origin = cycle(60, 80, 40, motor_outcome::EXECUTED);
        no_origin.t_ns = 0;
        assert!(stale_execution(&no_origin, d).is_none());
        // Nothing written: a late cycle without command bytes executed nothing stale.
        let empty = cycle(0, 116, 0, motor_outcome::EXECUTED);
        assert!(stale_execution(&empty, d).is_none());
        assert!(is_empty_cycle_late(&empty, d));
        assert!(!is_empty_cycle_late(
            &cycle(0, 40, 0, motor_outcome::EXECUTED),
            d
        ));
        assert!(!is_empty_cycle_late(
            &cycle(1, 116, 40, motor_outcome::EXECUTED),
            d
        ));
        assert!(!is_empty_cycle_late(
            &cycle(0, 116, 0, motor_outcome::STALE_HELD),
            d
        ));
    }

    #[test]
    fn stale_executions_are_told_apart_by_when_their_write_started() {
        let d = 50 * MS;
        let stalled = stale_execution(&cycle(10, 116, 48, motor_outcome::EXECUTED), d).unwrap();
        assert_eq!(
            stalled,
            StaleExecution {
                kind: StaleKind::StalledInWrite,
                age_ns: 116 * MS,
                age_at_start_ns: 10 * MS,
                write_ns: 106 * MS,
                command_bytes: 48,
            }
        );
        // At the deadline exactly is still fresh (the motor refuses only past it).
        let at = stale_execution(&cycle(50, 51, 48, motor_outcome::EXECUTED), d).unwrap();
        assert_eq!(at.kind, StaleKind::StalledInWrite);
        let started = stale_execution(&cycle(51, 53, 48, motor_outcome::EXECUTED), d).unwrap();
        assert_eq!(started.kind, StaleKind::StartedStale);
        assert_eq!(
            (started.age_at_start_ns, started.write_ns),
            (51 * MS, 2 * MS)
        );
        // A state that does not say when the write started is not excused by a stall.
        let mut unknown = cycle(10, 116, 48, motor_outcome::EXECUTED);
        unknown.write_start_ns = 0;
        let u = stale_execution(&unknown, d).unwrap();
        assert_eq!(u.kind, StaleKind::StartedStale);
        assert_eq!((u.age_at_start_ns, u.write_ns), (116 * MS, 0));
    }

    #[test]
    fn lifetime_counter_sums_over_restarts() {
        let mut c = LifetimeCounter::default();
        assert_eq!(c.update(10, 2), 2);
        assert_eq!(c.update(10, 5), 3);
        assert_eq!(c.update(11, 1), 1);
        assert_eq!(c.update(10, 5), 0);
        assert_eq!(c.total(), 6);
    }

    #[test]
    fn events_in_windows_are_excluded() {
        let events = [(5, 1), (15, 2), (25, 4)];
        assert_eq!(outside_windows(&events, &[(10, 20)]), 5);
        assert_eq!(outside_windows(&events, &[]), 7);
        assert_eq!(outside_windows(&events, &[(0, 30)]), 0);
    }
}
