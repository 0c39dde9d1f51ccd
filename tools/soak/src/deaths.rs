//! Deaths outside the schedule: told, in successive status snapshots of the set, from those the soak caused.

use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
