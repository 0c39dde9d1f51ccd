//! [`Soak`]: the run's state and its rules, driven by events and time. The IO part
//! ([`crate::io::Rig`]) polls the set and the bus, hands each poll and every message seen to the soak, asks it
//! which fault is due, injects it and says what became of it; at the end the soak makes the [`Report`]. No
//! IO here: every time is CLOCK_MONOTONIC ns passed in.

use crate::checks::outside_windows;
use crate::deaths::{DeathWatch, UnscheduledDeath};
use crate::observations::{Observations, Seen};
use crate::report::{Freezes, Report, Resources, Spread, StaleExample};
use crate::rss::RssTrack;
use crate::schedule::{self, BUS, Fault};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

const S: u64 = 1_000_000_000;
const MS: f64 = 1e6;
/// A faulted or dead process that is not back after this long counts as not restarted.
pub const RESTART_TIMEOUT: Duration = Duration::from_secs(30);
const RESTART_TIMEOUT_NS: u64 = RESTART_TIMEOUT.as_nanos() as u64;
/// How long a silenced drive stays silent.
const SILENCE_NS: u64 = 2 * S;
/// When a frozen process is checked after it was continued.
const FREEZE_CHECK_NS: u64 = 2 * S;
/// IMU gaps at fusion this soon after an injected IMU-side fault is resolved are the injected ones.
const GAP_GRACE_NS: u64 = 2 * S;
/// RSS growth is measured from this long after a process starts (allocation at start-up is not growth).
const RSS_SETTLE_NS: u64 = 5 * S;

/// What the soak is asked to do, and the facts of the set it needs.
#[derive(Debug, Clone)]
pub struct Plan {
    pub instance: String,
    pub run_dir: PathBuf,
    /// How long faults are injected, minutes.
    pub minutes: f64,
    /// Seconds between faults (at least 1 is used).
    pub kill_every_s: f64,
    /// The motor's command deadline.
    pub deadline_ns: u64,
    /// The drives' node numbers: the silence fault's targets.
    pub nodes: Vec<u8>,
}

/// One process in a status of the set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Process {
    pub name: String,
    /// 0 when it is not running.
    pub pid: u32,
    /// The supervisor's count of its restarts (it grows at each death it restarts after).
    pub restarts: u32,
}

/// One poll of the set and the bus.
#[derive(Debug, Clone)]
pub struct Poll {
    /// When the set's status was asked for.
    pub asked_ns: u64,
    /// When it came (or did not), and the bus was checked: after the status, so that a bus death before it
    /// is known when a motor death in it is judged (the motor dies of the bus's death, so after it).
    pub now_ns: u64,
    /// The set's status; None when the supervisor did not answer.
    pub status: Option<Vec<Process>>,
    /// The bus emulator's pid and how it ended, if it was found ended.
    pub bus_ended: Option<(u32, String)>,
}

/// A fault that is due, and its target's pid (a process of the set, or the bus).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Due {
    pub fault: Fault,
    pub pid: u32,
    /// When it came due.
    pub at_ns: u64,
}

/// What became of a fault the IO part injected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Injection {
    /// Its target took no fault: it died since it was found, or the bus's stdin is closed.
    Refused,
    /// Injected from `from_ns` (the kill, the stop, the line sent, the restart request) to `to_ns` (when
    /// it was over: a freeze's continue).
    Done { from_ns: u64, to_ns: u64 },
}

/// What the run ended with, besides what the soak saw.
#[derive(Debug, Clone, Default)]
pub struct Ending {
    /// When the faults and the restarts they caused were over.
    pub end_ns: u64,
    /// The set's last status; None when the supervisor did not answer (the last one polled is used).
    pub status: Option<Vec<Process>>,
    /// How many times the bus emulator ran.
    pub bus_lives: u32,
    /// Processes of the run (the set's, the bus's, the supervisor) still alive after the shutdown.
    pub processes_left: Vec<u32>,
    /// iceoryx2 resources of the instance before the run, and those left after it.
    pub resources_before: usize,
    pub resources_left: Vec<PathBuf>,
}

/// When a faulted or dead process counts as back.
#[derive(Debug, Clone, Copy)]
enum Back {
    /// A new pid (not this one; 0 for any) sent its first heartbeat.
    NewPid(u32),
    /// The motor executes commands again after this time, the bus having been started again (gaze-motor
    /// may have lost its line and restarted too).
    Executing { after_ns: u64 },
}

/// A killed, restarted or dead process waiting to be back.
#[derive(Debug, Clone)]
struct Pending {
    name: String,
    back: Back,
    /// The kill or restart request; for a death outside the schedule, the last time it was seen alive.
    since_ns: u64,
    /// An IMU-side fault: gaps at fusion until it is back are injected ones.
    imu_side: bool,
    /// Its index in the unscheduled deaths; None for a fault the soak injected.
    unscheduled: Option<usize>,
}

impl Pending {
    fn new(name: String, back: Back, since_ns: u64, unscheduled: Option<usize>) -> Self {
        Self {
            imu_side: imu_side(&name),
            name,
            back,
            since_ns,
            unscheduled,
        }
    }
}

/// A process stopped and continued, to be checked at `check_ns`.
#[derive(Debug, Clone)]
struct Frozen {
    name: String,
    pid: u32,
    check_ns: u64,
}

/// Gaps at fusion follow a fault of the IMU stub or of fusion itself.
fn imu_side(name: &str) -> bool {
    name == "imu" || name == "fusion"
}

/// `to_ns − from_ns` in s; 0 if it is earlier.
fn seconds_between(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 / S as f64
}

/// What `DeathWatch` takes of a status: name, pid, restarts.
fn snapshot_of(rows: &[Process]) -> impl Iterator<Item = (&str, u32, u32)> {
    rows.iter().map(|r| (r.name.as_str(), r.pid, r.restarts))
}

/// What the soak counted: the faults, what became of them, and the deaths outside the schedule.
#[derive(Debug, Clone, Default)]
struct Tally {
    /// Kills injected, by process.
    kills: BTreeMap<String, u32>,
    /// Faults injected, and refused, by kind.
    faults: BTreeMap<&'static str, u32>,
    skipped: BTreeMap<&'static str, u32>,
    /// (s from the start, what) of every fault, injected or skipped.
    fault_log: Vec<(f64, String)>,
    /// Fault → back, ms, of every fault the soak injected.
    restart_ms: Vec<f64>,
    not_restarted: Vec<String>,
    /// [from, to) in which IMU gaps at fusion are injected ones.
    gap_windows: Vec<(u64, u64)>,
    freezes_survived: u32,
    /// The frozen processes that did not go on.
    freeze_failed: Vec<String>,
    unscheduled: Vec<UnscheduledDeath>,
}

/// The soak run: its schedule, what is pending, what it counted and saw.
#[derive(Debug, Clone)]
pub struct Soak {
    plan: Plan,
    t0_ns: u64,
    run_for_ns: u64,
    every_ns: u64,
    /// The fault targets: the set's processes as it came up, then the bus.
    victims: Vec<String>,
    /// The next fault's index in the schedule, and when it is due.
    k: usize,
    next_fault_ns: u64,
    /// The set's last status, and when it was asked for.
    rows: Vec<Process>,
    rows_ns: u64,
    /// When the bus was last checked (alive, unless found dead since).
    bus_seen_ns: u64,
    /// The supervisor's restart counters when the set was up.
    up_restarts: BTreeMap<String, u32>,
    deaths: DeathWatch,
    pending: Vec<Pending>,
    frozen: Vec<Frozen>,
    /// The silenced drive and when it answers again.
    silenced: Option<(u8, u64)>,
    observed: Observations,
    rss: BTreeMap<String, RssTrack>,
    /// Every pid the set had, in order.
    seen_pids: Vec<u32>,
    tally: Tally,
}

impl Soak {
    /// The soak of a set whose status when it came up (every process running) was `up`, faults starting
    /// from `t0_ns`.
    pub fn new(plan: Plan, up: Vec<Process>, t0_ns: u64) -> Self {
        let mut victims: Vec<String> = up.iter().map(|r| r.name.clone()).collect();
        victims.push(BUS.to_string());
        let mut deaths = DeathWatch::default();
        deaths.unscheduled(snapshot_of(&up), false);
        let every_ns = Duration::from_secs_f64(plan.kill_every_s.max(1.0)).as_nanos() as u64;
        let mut soak = Self {
            run_for_ns: Duration::from_secs_f64(plan.minutes * 60.0).as_nanos() as u64,
            every_ns,
            victims,
            k: 0,
            next_fault_ns: t0_ns + every_ns,
            up_restarts: up.iter().map(|r| (r.name.clone(), r.restarts)).collect(),
            rows: Vec::new(),
            rows_ns: t0_ns,
            bus_seen_ns: t0_ns,
            t0_ns,
            deaths,
            pending: Vec::new(),
            frozen: Vec::new(),
            silenced: None,
            observed: Observations::new(plan.deadline_ns),
            rss: BTreeMap::new(),
            seen_pids: Vec::new(),
            tally: Tally::default(),
            plan,
        };
        soak.take_rows(up);
        soak
    }

    pub fn victims(&self) -> &[String] {
        &self.victims
    }

    /// Every pid the set had.
    pub fn pids_seen(&self) -> &[u32] {
        &self.seen_pids
    }

    /// The running processes of the last status, by name and pid.
    pub fn running(&self) -> impl Iterator<Item = (&str, u32)> {
        self.rows
            .iter()
            .filter(|r| r.pid != 0)
            .map(|r| (r.name.as_str(), r.pid))
    }

    fn injecting(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.t0_ns) < self.run_for_ns
    }

    fn since_start_s(&self, t_ns: u64) -> f64 {
        seconds_between(self.t0_ns, t_ns)
    }

    /// Over: the faults are over and so is what they caused (restarts, freezes), or the last restarts are
    /// past their timeout.
    pub fn finished(&self, now_ns: u64) -> bool {
        let over = !self.injecting(now_ns) && self.pending.is_empty() && self.frozen.is_empty();
        over || now_ns.saturating_sub(self.t0_ns) > self.run_for_ns + RESTART_TIMEOUT_NS
    }

    /// Messages seen on the bus, in the order they arrived.
    pub fn observe_all(&mut self, seen: impl IntoIterator<Item = Seen>) {
        for s in seen {
            self.observed.on(s);
        }
    }

    /// A poll of the set and the bus: deaths outside the schedule are recorded and awaited.
    pub fn poll(&mut self, poll: Poll) {
        if let Some((old_pid, exit)) = poll.bus_ended {
            tracing::warn!(old_pid, %exit, "the bus emulator died outside the schedule; starting it again");
            self.silenced = None;
            let death = UnscheduledDeath {
                process: BUS.into(),
                t_s: self.since_start_s(poll.now_ns),
                old_pid: Some(old_pid),
                new_pid: None,
                exit: Some(exit),
                back_after_ms: None,
            };
            let back = Back::Executing {
                after_ns: poll.now_ns,
            };
            self.record_death(death, back, self.bus_seen_ns);
        }
        self.bus_seen_ns = poll.now_ns;
        let Some(rows) = poll.status else {
            return;
        };
        let bus_down = self
            .pending
            .iter()
            .any(|p| matches!(p.back, Back::Executing { .. }));
        for (name, old_pid) in self.deaths.unscheduled(snapshot_of(&rows), bus_down) {
            tracing::warn!(process = %name, ?old_pid, "died outside the schedule");
            let death = UnscheduledDeath {
                process: name,
                t_s: self.since_start_s(poll.asked_ns),
                old_pid,
                new_pid: None,
                exit: None,
                back_after_ms: None,
            };
            self.record_death(death, Back::NewPid(old_pid.unwrap_or(0)), self.rows_ns);
        }
        self.take_rows(rows);
        self.rows_ns = poll.asked_ns;
    }

    fn record_death(&mut self, death: UnscheduledDeath, back: Back, since_ns: u64) {
        let pending = Pending::new(
            death.process.clone(),
            back,
            since_ns,
            Some(self.tally.unscheduled.len()),
        );
        self.pending.push(pending);
        self.tally.unscheduled.push(death);
    }

    fn take_rows(&mut self, rows: Vec<Process>) {
        for r in &rows {
            if r.pid != 0 && !self.seen_pids.contains(&r.pid) {
                self.seen_pids.push(r.pid);
            }
        }
        self.rows = rows;
    }

    /// A sample of a process's resident memory (the set's by name, or the bus).
    pub fn sample_rss(&mut self, name: &str, pid: u32, kib: u64, now_ns: u64) {
        self.rss
            .entry(name.to_string())
            .or_default()
            .sample(pid, kib, now_ns, RSS_SETTLE_NS);
    }

    /// Resolves what is back: a new pid whose first heartbeat arrived, the motor executing again after the
    /// bus (`bus_pid` its running pid); what is not back after [`RESTART_TIMEOUT`] is not restarted.
    pub fn resolve(&mut self, now_ns: u64, bus_pid: Option<u32>) {
        let (rows, observed, rows_ns) = (&self.rows, &self.observed, self.rows_ns);
        self.pending.retain(|p| {
            let back = match p.back {
                Back::NewPid(old) => rows
                    .iter()
                    .find(|r| r.name == p.name && r.pid != 0 && r.pid != old)
                    .and_then(|r| Some((*observed.first_beat_ns.get(&r.pid)?, r.pid))),
                // Only a resumption from before the last status: a motor that died on the way was found
                // dead in it, while the bus was still down.
                Back::Executing { after_ns } => observed
                    .resumed_ns
                    .iter()
                    .copied()
                    .find(|&t| t > after_ns && t < rows_ns)
                    .zip(bus_pid),
            };
            match back {
                Some((t, new_pid)) => {
                    let ms = t.saturating_sub(p.since_ns) as f64 / MS;
                    match p.unscheduled {
                        Some(i) => {
                            self.tally.unscheduled[i].new_pid = Some(new_pid);
                            self.tally.unscheduled[i].back_after_ms = Some(ms);
                        }
                        None => self.tally.restart_ms.push(ms),
                    }
                    if p.imu_side {
                        self.tally.gap_windows.push((p.since_ns, t + GAP_GRACE_NS));
                    }
                    false
                }
                None if now_ns.saturating_sub(p.since_ns) > RESTART_TIMEOUT_NS => {
                    tracing::error!(process = %p.name, "not back after {RESTART_TIMEOUT:?}");
                    self.tally.not_restarted.push(p.name.clone());
                    false
                }
                None => true,
            }
        });
    }

    /// Checks the frozen processes whose check is due: each must be `alive` and in the last status with
    /// the same pid.
    pub fn check_freezes(&mut self, now_ns: u64, alive: impl Fn(u32) -> bool) {
        let rows = &self.rows;
        self.frozen.retain(|f| {
            if now_ns < f.check_ns {
                return true;
            }
            if alive(f.pid) && rows.iter().any(|r| r.name == f.name && r.pid == f.pid) {
                self.tally.freezes_survived += 1;
            } else {
                tracing::error!(process = %f.name, pid = f.pid, "did not survive a stop and continue");
                self.tally.freeze_failed.push(f.name.clone());
            }
            false
        });
    }

    /// The silenced drive whose silence is over: it is to be told to answer again.
    pub fn silence_over(&mut self, now_ns: u64) -> Option<u8> {
        let (node, until_ns) = self.silenced?;
        (now_ns >= until_ns).then(|| {
            self.silenced = None;
            node
        })
    }

    /// The fault due now, if any, with its target's pid: a process of the set, or the bus (`bus_pid`) for
    /// the bus and the serial faults. One whose target is down (still restarting) waits until it is back.
    pub fn due_fault(&mut self, now_ns: u64, bus_pid: Option<u32>) -> Option<Due> {
        if !self.injecting(now_ns) || now_ns < self.next_fault_ns {
            return None;
        }
        let fault = schedule::fault(self.k, &self.victims, &self.plan.nodes);
        let pid = match fault.process() {
            Some(name) => self
                .rows
                .iter()
                .find(|r| r.name == name && r.pid != 0)
                .map(|r| r.pid),
            None => bus_pid,
        }?;
        self.next_fault_ns = now_ns + self.every_ns;
        self.k += 1;
        Some(Due {
            fault,
            pid,
            at_ns: now_ns,
        })
    }

    /// What became of a due fault: injected, it is counted and what it caused awaited; refused, it is
    /// counted in `faults_skipped`.
    pub fn injected(&mut self, due: Due, injection: Injection) {
        let what = format!("{:?}", due.fault);
        let kind = due.fault.kind();
        let at_s = self.since_start_s(due.at_ns);
        let Injection::Done { from_ns, to_ns } = injection else {
            tracing::warn!(
                fault = what,
                "skipped: its target is gone or takes no fault"
            );
            self.tally.fault_log.push((at_s, format!("{what} skipped")));
            *self.tally.skipped.entry(kind).or_default() += 1;
            return;
        };
        match due.fault {
            Fault::Kill(name) if name == BUS => {
                // A new emulator answers on every node.
                self.silenced = None;
                *self.tally.kills.entry(name.clone()).or_default() += 1;
                let back = Back::Executing { after_ns: from_ns };
                self.pending.push(Pending::new(name, back, from_ns, None));
            }
            Fault::Kill(name) => {
                self.deaths.ours(due.pid);
                *self.tally.kills.entry(name.clone()).or_default() += 1;
                let pending = Pending::new(name, Back::NewPid(due.pid), from_ns, None);
                self.pending.push(pending);
            }
            Fault::Garbage => {}
            Fault::Silence(node) => self.silenced = Some((node, to_ns + SILENCE_NS)),
            Fault::Freeze(name) => {
                if name == "fusion" {
                    // Fusion takes the IMU backlog late; at 120 Hz its buffer does not hold it all.
                    self.tally.gap_windows.push((from_ns, to_ns + GAP_GRACE_NS));
                }
                self.frozen.push(Frozen {
                    name,
                    pid: due.pid,
                    check_ns: to_ns + FREEZE_CHECK_NS,
                });
            }
            Fault::RestartSubscriber(name) => {
                self.deaths.ours(due.pid);
                let pending = Pending::new(name, Back::NewPid(due.pid), from_ns, None);
                self.pending.push(pending);
            }
        }
        self.tally.fault_log.push((at_s, what));
        *self.tally.faults.entry(kind).or_default() += 1;
    }

    /// The report of the run.
    pub fn finish(self, end: Ending) -> Report {
        let t0_ns = self.t0_ns;
        let o = &self.observed;
        let final_rows = end.status.unwrap_or(self.rows);
        // Those of the soak: the supervisor's counters less what they were when the set was up.
        let restarts: BTreeMap<String, u32> = final_rows
            .iter()
            .map(|r| {
                let before = self.up_restarts.get(&r.name).copied().unwrap_or(0);
                (r.name.clone(), r.restarts.saturating_sub(before))
            })
            .chain([(BUS.to_string(), end.bus_lives.saturating_sub(1))])
            .collect();
        let stale_examples = o
            .stale_examples
            .iter()
            .map(|(at, x)| StaleExample {
                at_s: seconds_between(t0_ns, *at),
                kind: x.kind,
                age_ms: x.age_ns as f64 / MS,
                age_at_start_ms: x.age_at_start_ns as f64 / MS,
                write_ms: x.write_ns as f64 / MS,
                command_bytes: x.command_bytes,
            })
            .collect();
        let freezes = Freezes {
            injected: self
                .tally
                .faults
                .get(Fault::Freeze(String::new()).kind())
                .copied()
                .unwrap_or(0),
            survived: self.tally.freezes_survived,
            ended: self.tally.freeze_failed,
        };
        Report {
            instance: self.plan.instance,
            run_dir: self.plan.run_dir,
            duration_s: seconds_between(t0_ns, end.end_ns),
            minutes: self.plan.minutes,
            kill_every_s: self.plan.kill_every_s,
            cycles: o.eye_states,
            eye_commands: o.eye_commands,
            kills: self.tally.kills.values().sum(),
            kills_by_process: self.tally.kills,
            faults: self.tally.faults,
            faults_skipped: self.tally.skipped,
            restarts: restarts.values().sum(),
            restarts_by_process: restarts,
            restart_ms: Spread::of(&self.tally.restart_ms),
            not_restarted: self.tally.not_restarted,
            unscheduled_deaths: self.tally.unscheduled,
            freezes,
            imu_gaps_at_fusion: o.imu_gaps.total(),
            imu_gaps_outside_injected: outside_windows(&o.gap_events, &self.tally.gap_windows),
            stale_commands_executed: o.stale_executed(),
            stale_started_stale: o.stale_started_stale,
            stale_stalled_in_write: o.stalled_in_write_ms.len() as u64,
            stalled_in_write_ms: Spread::of(&o.stalled_in_write_ms),
            empty_cycles_late: o.empty_cycles_late,
            stale_examples,
            fault_log: self.tally.fault_log,
            nan_commands: o.nan_commands,
            deadline_ms: self.plan.deadline_ns as f64 / MS,
            iceoryx2_resources: Resources {
                before: end.resources_before,
                after: end.resources_left.len(),
                left: end.resources_left,
            },
            rss_growth: self
                .rss
                .iter()
                .filter_map(|(n, t)| Some((n.clone(), t.growth()?)))
                .collect(),
            deadline_misses: o.deadline_misses.total(),
            processes_left: end.processes_left,
            started_ns: t0_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observations::tests::{MS as MS_NS, beat, executed};
    use gaze_common::topics::heartbeat::fusion::IMU_GAPS;

    const T0: u64 = 1000 * S;

    fn plan() -> Plan {
        Plan {
            instance: "soak1".into(),
            run_dir: "/tmp/gaze-soak1".into(),
            minutes: 1.0,
            kill_every_s: 10.0,
            deadline_ns: 50 * MS_NS,
            nodes: vec![4, 7],
        }
    }

    fn process(name: &str, pid: u32, restarts: u32) -> Process {
        Process {
            name: name.into(),
            pid,
            restarts,
        }
    }

    /// The set as it came up: imu 10, motor 20, fusion 30.
    fn up() -> Vec<Process> {
        vec![
            process("imu", 10, 0),
            process("motor", 20, 0),
            process("fusion", 30, 0),
        ]
    }

    /// A status at `at_ns` of (imu, motor, fusion) as (pid, restarts).
    fn polled(soak: &mut Soak, at_ns: u64, rows: [(u32, u32); 3]) {
        let status = ["imu", "motor", "fusion"]
            .iter()
            .zip(rows)
            .map(|(n, (pid, restarts))| process(n, pid, restarts))
            .collect();
        soak.poll(Poll {
            asked_ns: at_ns,
            now_ns: at_ns,
            status: Some(status),
            bus_ended: None,
        });
    }

    fn heartbeat(soak: &mut Soak, name: &str, pid: u32, at_ns: u64) {
        soak.observe_all([Seen::Health(beat(name, pid, &[]), at_ns)]);
    }

    fn done(from_ns: u64) -> Injection {
        Injection::Done {
            from_ns,
            to_ns: from_ns + MS_NS,
        }
    }

    const BUS_PID: Option<u32> = Some(99);

    #[test]
    fn faults_come_due_one_period_apart_in_schedule_order_while_injecting() {
        let mut soak = Soak::new(plan(), up(), T0);
        assert_eq!(soak.victims(), ["imu", "motor", "fusion", "bus"]);
        assert_eq!(soak.due_fault(T0 + 9 * S, BUS_PID), None);
        let first = soak.due_fault(T0 + 10 * S, BUS_PID).unwrap();
        assert_eq!(
            first,
            Due {
                fault: Fault::Kill("imu".into()),
                pid: 10,
                at_ns: T0 + 10 * S
            }
        );
        assert_eq!(soak.due_fault(T0 + 15 * S, BUS_PID), None);
        // The serial faults target the bus.
        let second = soak.due_fault(T0 + 20 * S, BUS_PID).unwrap();
        assert_eq!((second.fault, second.pid), (Fault::Garbage, 99));
        // Past the soak's minute nothing more comes due.
        assert_eq!(soak.due_fault(T0 + 61 * S, BUS_PID), None);
    }

    #[test]
    fn a_fault_whose_target_is_down_waits_until_it_is_back() {
        let mut soak = Soak::new(plan(), up(), T0);
        polled(&mut soak, T0 + 9 * S, [(0, 0), (20, 0), (30, 0)]);
        assert_eq!(soak.due_fault(T0 + 10 * S, BUS_PID), None);
        polled(&mut soak, T0 + 11 * S, [(11, 1), (20, 0), (30, 0)]);
        let due = soak.due_fault(T0 + 11 * S, BUS_PID).unwrap();
        assert_eq!((due.fault, due.pid), (Fault::Kill("imu".into()), 11));
        // The bus down: the next fault (garbage) waits too, and the schedule does not move on.
        assert_eq!(soak.due_fault(T0 + 21 * S, None), None);
        assert_eq!(
            soak.due_fault(T0 + 22 * S, BUS_PID).map(|d| d.fault),
            Some(Fault::Garbage)
        );
    }

    #[test]
    fn a_fault_its_target_refused_is_counted_as_skipped() {
        let mut soak = Soak::new(plan(), up(), T0);
        let kill = soak.due_fault(T0 + 10 * S, BUS_PID).unwrap();
        soak.injected(kill, Injection::Refused);
        let garbage = soak.due_fault(T0 + 20 * S, BUS_PID).unwrap();
        soak.injected(garbage, done(T0 + 20 * S));
        // Nothing pending from the skipped kill: the run is over when the faults are.
        assert!(soak.finished(T0 + 60 * S));
        let r = soak.finish(Ending::default());
        assert_eq!(r.faults_skipped, BTreeMap::from([("kill", 1)]));
        assert_eq!(r.faults, BTreeMap::from([("garbage", 1)]));
        assert_eq!(r.kills, 0);
        assert_eq!(
            r.fault_log,
            [
                (10.0, "Kill(\"imu\") skipped".to_string()),
                (20.0, "Garbage".to_string())
            ]
        );
    }

    #[test]
    fn a_killed_process_is_back_at_its_new_pids_first_heartbeat() {
        let mut soak = Soak::new(plan(), up(), T0);
        let kill = soak.due_fault(T0 + 10 * S, BUS_PID).unwrap();
        soak.injected(kill, done(T0 + 10 * S));
        polled(
            &mut soak,
            T0 + 10 * S + 200 * MS_NS,
            [(11, 1), (20, 0), (30, 0)],
        );
        soak.resolve(T0 + 10 * S + 200 * MS_NS, BUS_PID);
        // Up in the status but not heartbeating yet: still pending, the run waits for it.
        assert!(!soak.finished(T0 + 61 * S));
        heartbeat(&mut soak, "imu", 11, T0 + 10 * S + 300 * MS_NS);
        soak.resolve(T0 + 10 * S + 400 * MS_NS, BUS_PID);
        assert!(soak.finished(T0 + 61 * S));
        let r = soak.finish(Ending::default());
        assert_eq!((r.restart_ms.count, r.restart_ms.max), (1, 300.0));
        assert!(r.unscheduled_deaths.is_empty(), "the soak's own kill");
        assert_eq!(r.kills_by_process, BTreeMap::from([("imu".to_string(), 1)]));
        assert!(r.broken().is_empty());
    }

    #[test]
    fn a_process_not_back_within_the_timeout_is_not_restarted() {
        let mut soak = Soak::new(plan(), up(), T0);
        let kill = soak.due_fault(T0 + 10 * S, BUS_PID).unwrap();
        soak.injected(kill, done(T0 + 10 * S));
        soak.resolve(T0 + 40 * S, BUS_PID);
        assert!(!soak.finished(T0 + 61 * S));
        soak.resolve(T0 + 40 * S + 1, BUS_PID);
        assert!(soak.finished(T0 + 61 * S));
        let r = soak.finish(Ending::default());
        assert_eq!(r.not_restarted, ["imu"]);
        assert_eq!(r.broken(), ["not restarted: [\"imu\"]"]);
    }

    #[test]
    fn the_run_ends_at_the_timeout_whatever_is_pending() {
        let mut soak = Soak::new(plan(), up(), T0);
        let kill = soak.due_fault(T0 + 55 * S, BUS_PID).unwrap();
        soak.injected(kill, done(T0 + 55 * S));
        assert!(!soak.finished(T0 + 90 * S));
        assert!(soak.finished(T0 + 90 * S + 1));
    }

    #[test]
    fn deaths_outside_the_schedule_are_recorded_and_awaited() {
        let mut soak = Soak::new(plan(), up(), T0);
        // imu dies and is restarted by the supervisor, found at 5 s; back at its heartbeat at 5.1 s.
        polled(&mut soak, T0 + 5 * S, [(12, 1), (20, 0), (30, 0)]);
        heartbeat(&mut soak, "imu", 12, T0 + 5 * S + 100 * MS_NS);
        soak.resolve(T0 + 5 * S + 100 * MS_NS, BUS_PID);
        // The bus dies, the motor with it (a death of the bus's); the motor executes again at 6.5 s.
        soak.poll(Poll {
            asked_ns: T0 + 6 * S,
            now_ns: T0 + 6 * S,
            status: Some(vec![
                process("imu", 12, 1),
                process("motor", 21, 1),
                process("fusion", 30, 0),
            ]),
            bus_ended: Some((99, "signal: 9 (SIGKILL)".into())),
        });
        soak.observe_all([Seen::State(Box::new(executed(
            1_006_500, 1_006_501, 1_006_510,
        )))]);
        soak.resolve(T0 + 6 * S, Some(100));
        assert!(
            !soak.finished(T0 + 61 * S),
            "not back before a later status"
        );
        polled(&mut soak, T0 + 7 * S, [(12, 1), (21, 1), (30, 0)]);
        soak.resolve(T0 + 7 * S, Some(100));
        assert!(soak.finished(T0 + 61 * S));
        let r = soak.finish(Ending::default());
        let imu = UnscheduledDeath {
            process: "imu".into(),
            t_s: 5.0,
            old_pid: Some(10),
            new_pid: Some(12),
            exit: None,
            // From the last status that saw it alive (the set coming up).
            back_after_ms: Some(5100.0),
        };
        let bus = UnscheduledDeath {
            process: BUS.into(),
            t_s: 6.0,
            old_pid: Some(99),
            new_pid: Some(100),
            exit: Some("signal: 9 (SIGKILL)".into()),
            // From the poll before, which saw it alive.
            back_after_ms: Some(1510.0),
        };
        assert_eq!(r.unscheduled_deaths, [imu, bus]);
        assert!(r.restart_ms.count == 0, "no fault of the soak's");
        assert!(
            r.broken().is_empty(),
            "deaths outside the schedule break nothing"
        );
    }

    #[test]
    fn a_frozen_process_must_go_on_with_the_same_pid() {
        let mut soak = Soak::new(plan(), up(), T0);
        let freeze = |pid| Due {
            fault: Fault::Freeze("fusion".into()),
            pid,
            at_ns: T0 + 10 * S,
        };
        soak.injected(freeze(30), done(T0 + 10 * S));
        soak.check_freezes(T0 + 12 * S, |_| false);
        assert!(
            !soak.finished(T0 + 61 * S),
            "checked 2 s after the continue"
        );
        soak.check_freezes(T0 + 12 * S + MS_NS, |pid| pid == 30);
        // Another freeze whose process died.
        soak.injected(freeze(30), done(T0 + 20 * S));
        soak.check_freezes(T0 + 23 * S, |_| false);
        assert!(soak.finished(T0 + 61 * S));
        let r = soak.finish(Ending::default());
        assert_eq!(
            r.freezes,
            Freezes {
                injected: 2,
                survived: 1,
                ended: vec!["fusion".into()]
            }
        );
        assert_eq!(r.broken(), ["did not survive a freeze: [\"fusion\"]"]);
    }

    #[test]
    fn a_silenced_drive_answers_again_after_the_silence_unless_the_bus_was_killed() {
        let mut soak = Soak::new(plan(), up(), T0);
        let silence = Due {
            fault: Fault::Silence(4),
            pid: 99,
            at_ns: T0,
        };
        soak.injected(silence.clone(), done(T0));
        assert_eq!(soak.silence_over(T0 + 2 * S), None);
        assert_eq!(soak.silence_over(T0 + 2 * S + MS_NS), Some(4));
        assert_eq!(soak.silence_over(T0 + 3 * S), None, "told once");
        soak.injected(silence, done(T0 + 10 * S));
        let kill_bus = Due {
            fault: Fault::Kill(BUS.into()),
            pid: 99,
            at_ns: T0 + 11 * S,
        };
        soak.injected(kill_bus, done(T0 + 11 * S));
        assert_eq!(soak.silence_over(T0 + 20 * S), None);
    }

    #[test]
    fn imu_gaps_are_injected_ones_until_two_seconds_after_the_imu_is_back() {
        let mut soak = Soak::new(plan(), up(), T0);
        let kill = soak.due_fault(T0 + 10 * S, BUS_PID).unwrap();
        soak.injected(kill, done(T0 + 10 * S));
        polled(&mut soak, T0 + 10 * S, [(11, 1), (20, 0), (30, 0)]);
        heartbeat(&mut soak, "imu", 11, T0 + 11 * S);
        soak.resolve(T0 + 11 * S, BUS_PID);
        let gaps = |n, at_ns| Seen::Health(beat("fusion", 30, &[(IMU_GAPS, n)]), at_ns);
        soak.observe_all([gaps(3, T0 + 12 * S), gaps(5, T0 + 13 * S + 1)]);
        let r = soak.finish(Ending::default());
        assert_eq!((r.imu_gaps_at_fusion, r.imu_gaps_outside_injected), (5, 2));
    }
}
