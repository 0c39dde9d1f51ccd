//! The fault schedule: which fault comes `k`-th, and the name it is counted under.

use std::time::Duration;

/// The emulated Faulhaber bus's name among the fault targets (after the set's processes) and in RSS.
pub const BUS: &str = "bus";

/// Subscribers restarted while the stubs keep publishing.
pub const SUBSCRIBERS: [&str; 2] = ["fusion", "tracker"];

/// Processes frozen in turn.
pub const FROZEN: [&str; 3] = ["fusion", "tracker", "motor"];

/// How long a freeze lasts: well past every command deadline, well under the soak set's heartbeat timeout
/// (1 s), so the supervisor must not call it hung.
pub const FREEZE: Duration = Duration::from_millis(400);

/// One fault the soak injects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// `kill -9` of a process (by its name in the set, or [`BUS`] for the emulated Faulhaber bus).
    Kill(String),
    /// Garbage bytes on the serial line.
    Garbage,
    /// A drive stops answering (node number) for a while, then answers again.
    Silence(u8),
    /// A subscriber restarted under running publishers (`ctl restart NAME`).
    RestartSubscriber(String),
    /// A process stopped (SIGSTOP) for [`FREEZE`], then continued: it must go on with the same pid, and
    /// what it held back meanwhile is stale (the motor must not execute it).
    Freeze(String),
}

impl Fault {
    /// The key it is counted under in soak.json's `faults` and `faults_skipped`.
    pub fn kind(&self) -> &'static str {
        match self {
            Fault::Kill(_) => "kill",
            Fault::Garbage => "garbage",
            Fault::Silence(_) => "silence",
            Fault::RestartSubscriber(_) => "restart_subscriber",
            Fault::Freeze(_) => "freeze",
        }
    }

    /// The process of the set it targets; None for the bus and the serial faults, which target the bus.
    pub fn process(&self) -> Option<&str> {
        match self {
            Fault::Kill(name) | Fault::RestartSubscriber(name) | Fault::Freeze(name)
                if name != BUS =>
            {
                Some(name)
            }
            _ => None,
        }
    }
}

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
    fn without_drives_the_silence_turn_restarts_a_subscriber() {
        let victims = names(&["imu"]);
        assert_eq!(
            fault(3, &victims, &[]),
            Fault::RestartSubscriber("fusion".into())
        );
    }

    #[test]
    fn process_faults_target_the_set_and_the_others_the_bus() {
        assert_eq!(Fault::Kill("imu".into()).process(), Some("imu"));
        assert_eq!(Fault::Freeze("motor".into()).process(), Some("motor"));
        assert_eq!(Fault::Kill(BUS.into()).process(), None);
        assert_eq!(Fault::Garbage.process(), None);
        assert_eq!(Fault::Silence(4).process(), None);
    }
}
