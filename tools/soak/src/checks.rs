//! The soak run's pure parts (`gaze-soak`): the fault schedule, the checks on what the bus carried, and the
//! statistics written to `soak.json`. No IO, no clock: times are passed in.

use gaze_common::msg::{EyeCommand, MotorState, motor_outcome};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

/// One fault the soak injects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// `kill -9` of a process (by its name in the set, or `bus` for the emulated Faulhaber bus).
    Kill(String),
    /// Garbage bytes on the serial line.
    Garbage,
    /// A drive stops answering (node number) for a while, then answers again.
    Silence(u8),
    /// A subscriber restarted under running publishers (`ctl restart NAME`).
    RestartSubscriber(String),
    /// A process stopped (SIGSTOP) for `FREEZE`, then continued: it must go on with the same pid, and what
    /// it held back meanwhile is stale (the motor must not execute it).
    Freeze(String),
}

/// Subscribers restarted while the stubs keep publishing.
pub const SUBSCRIBERS: [&str; 2] = ["fusion", "tracker"];

/// Processes frozen in turn.
pub const FROZEN: [&str; 3] = ["fusion", "tracker", "motor"];

/// How long a freeze lasts: well past every command deadline, well under the soak set's heartbeat timeout
/// (1 s), so the supervisor must not call it hung.
pub const FREEZE: std::time::Duration = std::time::Duration::from_millis(400);

/// The `k`-th fault: every other step kills the next process in turn; in between, serial faults,
/// subscriber restarts and freezes take turns.
pub fn fault(k: usize, victims: &[String], nodes: &[u8]) -> Fault {
    let half = k / 2;
    if k.is_multiple_of(2) && !victims.is_empty() {
        return Fault::Kill(victims[half % victims.len()].clone());
    }
    let round = half / 4;
    match half % 4 {
        0 => Fault::Garbage,
        1 if !nodes.is_empty() => Fault::Silence(nodes[round % nodes.len()]),
        3 => Fault::Freeze(FROZEN[round % FROZEN.len()].to_string()),
        _ => Fault::RestartSubscriber(SUBSCRIBERS[round % SUBSCRIBERS.len()].to_string()),
    }
}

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

/// {p50, p99, max} of a set of values (nearest rank); zeros when empty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Spread {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub count: usize,
}

pub fn spread(values: &[f64]) -> Spread {
    if values.is_empty() {
        return Spread::default();
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    Spread {
        p50: rank(0.50),
        p99: rank(0.99),
        max: v[v.len() - 1],
        count: v.len(),
    }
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

/// The process that talks to the emulated bus: it loses its line, and exits, when the bus goes down.
pub const BUS_CLIENT: &str = "motor";

/// Finds, in successive status snapshots of the set, the deaths outside the schedule: those gaze-soak did
/// not cause by a kill or a restart request. The bus client's deaths while the bus is down are the bus's (it
/// lost its line), not deaths of their own. Deaths are counted by the supervisor's restart counter, so a
/// life that began and ended between two snapshots is counted too.
#[derive(Debug, Clone, Default)]
pub struct DeathWatch {
    /// Per process, the pid (0: not running) and the restart count of the last snapshot.
    last: BTreeMap<String, (u32, u32)>,
    /// Pids gaze-soak killed or had restarted whose death has not been seen yet.
    ours: BTreeSet<u32>,
}

impl DeathWatch {
    /// `pid` was killed by gaze-soak, or its restart requested: its death is a scheduled one.
    pub fn ours(&mut self, pid: u32) {
        self.ours.insert(pid);
    }

    /// Takes the next snapshot: per process its name, pid (0 when not running) and the supervisor's count of
    /// its restarts (which grows at each death it restarts after). Returns each death since the last
    /// snapshot outside the schedule: the process and the pid that died, None for a life no snapshot saw.
    /// `bus_down`: a death of the bus is not resolved yet (the bus client does not execute commands again).
    pub fn unscheduled<'a>(
        &mut self,
        snapshot: impl IntoIterator<Item = (&'a str, u32, u32)>,
        bus_down: bool,
    ) -> Vec<(String, Option<u32>)> {
        let mut died = Vec::new();
        for (name, pid, restarts) in snapshot {
            let Some((old, old_restarts)) = self.last.insert(name.to_string(), (pid, restarts))
            else {
                continue;
            };
            // The life the last snapshot saw ended (perhaps without a restart: a process given up on).
            let seen = old != 0 && old != pid;
            let deaths = restarts.saturating_sub(old_restarts).max(u32::from(seen));
            let ours = seen && self.ours.remove(&old);
            if bus_down && name == BUS_CLIENT {
                continue;
            }
            if seen && !ours {
                died.push((name.to_string(), Some(old)));
            }
            died.extend((u32::from(seen)..deaths).map(|_| (name.to_string(), None)));
        }
        died
    }
}

/// A process that died outside the schedule, as `soak.json` reports it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UnscheduledDeath {
    pub process: String,
    /// When it was found dead, s from the start of the faults (at most one status poll after the death).
    pub t_s: f64,
    /// None for a life that began and ended between two status polls.
    pub old_pid: Option<u32>,
    /// The pid it came back with; None while it is not back.
    pub new_pid: Option<u32>,
    /// How it ended, when gaze-soak reaped it itself (the bus); the supervisor logs its children's.
    pub exit: Option<String>,
    /// How long until it was back (the new pid's first heartbeat; for the bus, the motor executing commands
    /// again), from the last poll that saw it alive: over by at most one poll (about 0.2 s). None if it was
    /// not back by the end of the soak.
    pub back_after_ms: Option<f64>,
}

/// RSS of one process (by name) over the run; it restarts, so growth is measured within the last pid's
/// life, from its first sample taken after `settle_ns`.
#[derive(Debug, Clone, Default)]
pub struct RssTrack {
    pid: u32,
    started_ns: u64,
    first_kib: Option<u64>,
    last_kib: u64,
    max_kib: u64,
    life_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RssGrowth {
    pub first_kib: u64,
    pub last_kib: u64,
    pub max_kib: u64,
    pub growth_kib: i64,
    /// How long the measured pid lived over the samples, s.
    pub over_s: f64,
}

impl RssTrack {
    pub fn sample(&mut self, pid: u32, kib: u64, now_ns: u64, settle_ns: u64) {
        if pid != self.pid {
            *self = RssTrack {
                pid,
                started_ns: now_ns,
                ..RssTrack::default()
            };
        }
        self.max_kib = self.max_kib.max(kib);
        if now_ns.saturating_sub(self.started_ns) < settle_ns {
            return;
        }
        self.first_kib.get_or_insert(kib);
        self.last_kib = kib;
        self.life_ns = now_ns - self.started_ns;
    }

    pub fn growth(&self) -> Option<RssGrowth> {
        let first = self.first_kib?;
        Some(RssGrowth {
            first_kib: first,
            last_kib: self.last_kib,
            max_kib: self.max_kib,
            growth_kib: self.last_kib as i64 - first as i64,
            over_s: self.life_ns as f64 / 1e9,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn schedule_kills_each_process_in_turn_with_other_faults_between() {
        let victims = names(&["imu", "motor", "bus"]);
        let faults: Vec<Fault> = (0..12).map(|k| fault(k, &victims, &[4, 7])).collect();
        let kills: Vec<&Fault> = faults.iter().step_by(2).collect();
        assert_eq!(
            kills,
            [
                &Fault::Kill("imu".into()),
                &Fault::Kill("motor".into()),
                &Fault::Kill("bus".into()),
                &Fault::Kill("imu".into()),
                &Fault::Kill("motor".into()),
                &Fault::Kill("bus".into()),
            ]
        );
        let between: Vec<Fault> = faults.into_iter().skip(1).step_by(2).collect();
        assert_eq!(
            between,
            [
                Fault::Garbage,
                Fault::Silence(4),
                Fault::RestartSubscriber("fusion".into()),
                Fault::Freeze("fusion".into()),
                Fault::Garbage,
                Fault::Silence(7),
            ]
        );
    }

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
    fn spread_is_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = spread(&v);
        assert_eq!((s.p50, s.p99, s.max, s.count), (50.0, 99.0, 100.0, 100));
        assert_eq!(spread(&[]), Spread::default());
        assert_eq!(spread(&[3.0]).p99, 3.0);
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

    /// A snapshot of (imu pid, imu restarts, motor pid, motor restarts).
    fn snap(
        w: &mut DeathWatch,
        s: (u32, u32, u32, u32),
        bus_down: bool,
    ) -> Vec<(String, Option<u32>)> {
        w.unscheduled([("imu", s.0, s.1), ("motor", s.2, s.3)], bus_down)
    }

    #[test]
    fn deaths_outside_the_schedule_are_told_from_the_soaks_own() {
        let mut w = DeathWatch::default();
        let imu = |pid: Option<u32>| ("imu".to_string(), pid);
        assert!(snap(&mut w, (10, 0, 20, 0), false).is_empty());
        // gaze-soak kills imu 10: its death, seen as no pid and then as a new one, is scheduled.
        w.ours(10);
        assert!(snap(&mut w, (0, 1, 20, 0), false).is_empty());
        assert!(snap(&mut w, (11, 1, 20, 0), false).is_empty());
        // Something else kills it: one death, whether the next snapshot shows no pid or a new one.
        assert_eq!(snap(&mut w, (0, 2, 20, 0), false), [imu(Some(11))]);
        assert!(snap(&mut w, (12, 2, 20, 0), false).is_empty());
        assert_eq!(snap(&mut w, (13, 3, 20, 0), false), [imu(Some(12))]);
        // A life between two snapshots (13 died, 14 started and died, 15 runs) is counted with no pid.
        assert_eq!(
            snap(&mut w, (15, 5, 20, 0), false),
            [imu(Some(13)), imu(None)]
        );
        // While the bus is down the motor's deaths are the bus's; another process's are not.
        assert_eq!(snap(&mut w, (16, 6, 21, 1), true), [imu(Some(15))]);
        assert!(snap(&mut w, (16, 6, 0, 2), true).is_empty());
        assert!(snap(&mut w, (16, 6, 22, 3), true).is_empty());
        // Once the bus is back a motor death is its own; a process given up on (no restart) died too.
        assert_eq!(
            snap(&mut w, (0, 6, 23, 4), false),
            [imu(Some(16)), ("motor".to_string(), Some(22))]
        );
    }

    #[test]
    fn a_scheduled_death_is_the_soaks_and_only_that_one() {
        let mut w = DeathWatch::default();
        w.unscheduled([("fusion", 30, 0)], false);
        // gaze-soak asks for the restart of fusion 30; something else kills the new one before a poll.
        w.ours(30);
        assert_eq!(
            w.unscheduled([("fusion", 32, 2)], false),
            [("fusion".to_string(), None)]
        );
        // The soak's mark was spent on 30's death: 32 dying later is not taken for the soak's.
        assert_eq!(
            w.unscheduled([("fusion", 33, 3)], false),
            [("fusion".to_string(), Some(32))]
        );
    }

    #[test]
    fn rss_growth_is_within_the_last_life_after_settling() {
        let s = 1_000_000_000;
        let mut r = RssTrack::default();
        r.sample(1, 100, 0, 2 * s);
        assert!(r.growth().is_none());
        r.sample(1, 500, 3 * s, 2 * s);
        r.sample(2, 900, 4 * s, 2 * s);
        r.sample(2, 1000, 7 * s, 2 * s);
        r.sample(2, 1100, 9 * s, 2 * s);
        let g = r.growth().unwrap();
        assert_eq!((g.first_kib, g.last_kib, g.growth_kib), (1000, 1100, 100));
        assert_eq!(g.max_kib, 1100);
        assert!((g.over_s - 5.0).abs() < 1e-9);
    }
}
