//! The motor service's rules, between the bus and the drives: which command moves the motors, when they
//! hold, how neck commands ride on eye cycles, and what is counted.
//!
//! Eye commands are followed from one publisher, the current fusion, in increasing `seq`
//! (`command::Gate`): the others are taken off the topic, counted and ignored, and do not keep the
//! deadline from passing. Each eye command is one bus cycle. A neck command rides along with the next eye command while those flow,
//! and gets a cycle of its own when they do not. A command is executed only while fresh: one that is stale
//! on arrival, waited too long to ride along, or went stale before its bytes could be written is held and
//! counted `stale`; one that was fresh when its write started but whose last byte went out past its
//! deadline counts as a late write. With no eye command within the deadline the motors hold, and the
//! drives are still watched (`Drives::watch`: status reads, drives set up again after a reset).
//!
//! Generic over the drives (`Drives`), the ports and the clock, so that the rules are tested without a
//! serial line or a bus; the binary wires `Driver` and the bus to it.

use crate::command::{
    Admission, Gate, Verdict, eye_targets, eye_verdict, neck_targets, neck_verdict,
};
use crate::driver::{CycleReport, Driver, DriverError, DriverStats, Refused};
use crate::log_limit::LogLimit;
use gaze_common::bus::{BusError, PublisherId, Received, Sub};
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{
    EyeCommand, Health, JOINTS, JointState, MotorState, NeckCommand, ProcState, joint_status,
    motor_outcome,
};
use gaze_common::service_loop::Publish;
use gaze_common::topics::heartbeat::motor as counter;
use iceoryx2::prelude::ZeroCopySend;
use std::fmt::Debug;

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "motor";

/// What the service needs of the drives: `Driver` on the serial line, a script in the tests.
pub trait Drives {
    /// One bus cycle (see `Driver::cycle`).
    fn cycle(
        &mut self,
        targets: &[Option<f64>; JOINTS],
        fresh_until_ns: u64,
        newer_command: impl FnMut() -> bool,
    ) -> Result<Result<CycleReport, Refused>, DriverError>;
    /// While holding: what the drives need between cycles (see `Driver::watch`).
    fn watch(&mut self) -> Result<(), DriverError>;
    fn joint_states(&self) -> [JointState; JOINTS];
    fn stats(&self) -> DriverStats;
    fn garbage_lines(&self) -> u64;
}

impl Drives for Driver {
    fn cycle(
        &mut self,
        targets: &[Option<f64>; JOINTS],
        fresh_until_ns: u64,
        newer_command: impl FnMut() -> bool,
    ) -> Result<Result<CycleReport, Refused>, DriverError> {
        Driver::cycle(self, targets, fresh_until_ns, newer_command)
    }
    fn watch(&mut self) -> Result<(), DriverError> {
        Driver::watch(self)
    }
    fn joint_states(&self) -> [JointState; JOINTS] {
        Driver::joint_states(self)
    }
    fn stats(&self) -> DriverStats {
        Driver::stats(self)
    }
    fn garbage_lines(&self) -> u64 {
        Driver::garbage_lines(self)
    }
}

/// Commands waiting for the service, with their publishers: the eye commands are looked at again while a
/// cycle reads positions.
pub trait Inbox<T> {
    /// The next waiting command.
    fn next(&mut self) -> Result<Option<Received<T>>, BusError>;
    /// Consumes the wake-ups of the commands waiting (before taking them all).
    fn clear_wakeups(&mut self);
    /// Whether `publisher` still publishes on the topic (`Sub::has_publisher`).
    fn has_publisher(&self, publisher: PublisherId) -> bool;
    /// The newest waiting command; the older ones (and their wake-ups) are dropped.
    fn newest(&mut self) -> Result<Option<Received<T>>, BusError> {
        self.clear_wakeups();
        let mut latest = None;
        while let Some(c) = self.next()? {
            latest = Some(c);
        }
        Ok(latest)
    }
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Inbox<T> for &Sub<T> {
    fn next(&mut self) -> Result<Option<Received<T>>, BusError> {
        self.receive_from()
    }
    fn clear_wakeups(&mut self) {
        self.clear_events();
    }
    fn has_publisher(&self, publisher: PublisherId) -> bool {
        Sub::has_publisher(self, publisher)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Driver(#[from] DriverError),
    #[error(transparent)]
    Bus(#[from] BusError),
}

/// Counters published in `health`.
#[derive(Debug, Default)]
struct Counters {
    commands: u64,
    stale: u64,
    late_writes: u64,
    invalid: u64,
    future: u64,
    clamped: u64,
    deadline_miss: u64,
    cycles: u64,
    bus_bytes: u64,
    bus_ns: u64,
}

/// Why the motors are holding rather than following commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hold {
    Stale,
    Invalid,
    Future,
    NoCommands,
}

/// At most one log line per second for events that can repeat every cycle.
const LOG_PERIOD_NS: u64 = 1_000_000_000;

/// What a cycle is published as.
struct Origin {
    t_ns: u64,
    imu_seq: u64,
    command_seq: u64,
    outcome: u32,
}

/// The motor service: `D` the drives, `S` where `MotorState` goes, `H` where heartbeats go, `C` the clock
/// (CLOCK_MONOTONIC ns).
pub struct MotorService<D, S, H, C> {
    driver: D,
    deadline_ns: u64,
    state_out: S,
    health_out: H,
    clock: C,
    heartbeat: Heartbeat,
    counters: Counters,
    /// Whose eye commands are followed.
    gate: Gate,
    seq: u64,
    /// The latest fresh neck command, waiting for the next eye cycle.
    pending_neck: Option<NeckCommand>,
    /// When the last eye command the gate admitted came.
    last_eye_ns: Option<u64>,
    /// When the eye-command deadline last passed.
    last_miss_ns: u64,
    hold: Option<Hold>,
    last_beat_ns: u64,
    stale_before_write_log: LogLimit,
    late_write_log: LogLimit,
    ignored_log: LogLimit,
}

impl<D, S, H, C> MotorService<D, S, H, C>
where
    D: Drives,
    S: Publish<MotorState>,
    H: Publish<Health>,
    C: Fn() -> u64,
{
    /// A service whose commands go stale `deadline_ns` after their origin time.
    pub fn new(driver: D, deadline_ns: u64, state_out: S, health_out: H, clock: C) -> Self {
        Self {
            driver,
            deadline_ns,
            state_out,
            health_out,
            clock,
            heartbeat: Heartbeat::new(PROCESS),
            counters: Counters::default(),
            // A fusion that has not commanded for a deadline is asked whether it is still there.
            gate: Gate::new(deadline_ns),
            seq: 0,
            pending_neck: None,
            last_eye_ns: None,
            last_miss_ns: 0,
            hold: None,
            last_beat_ns: 0,
            stale_before_write_log: LogLimit::new(LOG_PERIOD_NS),
            late_write_log: LogLimit::new(LOG_PERIOD_NS),
            ignored_log: LogLimit::new(LOG_PERIOD_NS),
        }
    }

    /// Runs the cycle for the newest waiting eye command the gate admits, then for any newer one that
    /// arrived during its reads.
    pub fn eye_commands(&mut self, eye: &mut impl Inbox<EyeCommand>) -> Result<(), ServiceError> {
        let mut next = self.newest_admitted(eye)?;
        if next.is_none() {
            self.hold_if_quiet()?;
        }
        while let Some(c) = next.take() {
            next = self.eye_command(c, eye)?;
            // Commands faster than a bus cycle keep this loop busy: the heartbeat must not wait for it.
            if (self.clock)().saturating_sub(self.last_beat_ns) >= HEARTBEAT_PERIOD_NS {
                self.beat();
            }
            if next.is_some()
                && let Some(newer) = self.newest_admitted(eye)?
            {
                next = Some(newer);
            }
        }
        Ok(())
    }

    /// Takes every waiting eye command off; returns the newest the gate admits.
    fn newest_admitted(
        &mut self,
        eye: &mut impl Inbox<EyeCommand>,
    ) -> Result<Option<EyeCommand>, BusError> {
        eye.clear_wakeups();
        let mut latest = None;
        while let Some(c) =
            next_admitted(&mut self.gate, &mut self.ignored_log, (self.clock)(), eye)?
        {
            latest = Some(c);
        }
        Ok(latest)
    }

    /// Only ignored eye commands came: they wake the service as commands do, so the WaitSet's deadline does
    /// not pass; hold as if none had come once a deadline has passed since the last admitted one.
    fn hold_if_quiet(&mut self) -> Result<(), DriverError> {
        let since = self.last_eye_ns.unwrap_or(0).max(self.last_miss_ns);
        if (self.clock)().saturating_sub(since) >= self.deadline_ns {
            self.missed_deadline()?;
        }
        Ok(())
    }

    fn eye_command(
        &mut self,
        c: EyeCommand,
        eye: &mut impl Inbox<EyeCommand>,
    ) -> Result<Option<EyeCommand>, DriverError> {
        self.counters.commands += 1;
        let now = (self.clock)();
        self.last_eye_ns = Some(now);
        let mut targets = [None; JOINTS];
        let mut fresh_until = self.take_neck(now, &mut targets);
        let outcome = match eye_verdict(&c, now, self.deadline_ns) {
            Verdict::Execute => {
                eye_targets(&c, &mut targets);
                fresh_until = fresh_until.min(c.t_ns.saturating_add(self.deadline_ns));
                self.set_hold(None);
                motor_outcome::EXECUTED
            }
            Verdict::Stale(age) => {
                self.counters.stale += 1;
                if self.hold != Some(Hold::Stale) {
                    tracing::warn!(
                        seq = c.seq,
                        age_ms = age as f64 / 1e6,
                        "stale eye command: holding"
                    );
                }
                self.set_hold(Some(Hold::Stale));
                motor_outcome::STALE_HELD
            }
            Verdict::Invalid => {
                self.counters.invalid += 1;
                if self.hold != Some(Hold::Invalid) {
                    tracing::warn!(seq = c.seq, "non-finite eye command: holding");
                }
                self.set_hold(Some(Hold::Invalid));
                motor_outcome::INVALID_HELD
            }
            Verdict::Future(ahead) => {
                self.counters.future += 1;
                if self.hold != Some(Hold::Future) {
                    tracing::warn!(
                        seq = c.seq,
                        ahead_ms = ahead as f64 / 1e6,
                        "eye command stamped ahead of the clock: holding"
                    );
                }
                self.set_hold(Some(Hold::Future));
                motor_outcome::INVALID_HELD
            }
        };
        let origin = Origin {
            t_ns: c.t_ns,
            imu_seq: c.origin_imu_seq,
            command_seq: c.seq,
            outcome,
        };
        self.run_cycle(&targets, origin, fresh_until, Some(eye))
    }

    /// Moves the pending neck command's targets into `targets` if it is still fresh at `now`, and returns
    /// when it goes stale (`u64::MAX` if there is none): the cycle that carries it must write before then.
    fn take_neck(&mut self, now: u64, targets: &mut [Option<f64>; JOINTS]) -> u64 {
        let Some(n) = self.pending_neck.take() else {
            return u64::MAX;
        };
        match neck_verdict(&n, now, self.deadline_ns) {
            Verdict::Execute => {
                neck_targets(&n, targets);
                n.t_ns.saturating_add(self.deadline_ns)
            }
            // It was checked on arrival, so only its age can have changed: it waited too long.
            Verdict::Stale(_) | Verdict::Future(_) | Verdict::Invalid => {
                self.counters.stale += 1;
                u64::MAX
            }
        }
    }

    pub fn neck_command(&mut self, c: NeckCommand) -> Result<(), DriverError> {
        self.counters.commands += 1;
        let now = (self.clock)();
        let verdict = neck_verdict(&c, now, self.deadline_ns);
        let outcome = match verdict {
            Verdict::Execute => {
                // A neck command sets every neck joint: the latest replaces the one waiting.
                self.pending_neck = Some(c);
                motor_outcome::NECK
            }
            Verdict::Stale(_) => {
                self.counters.stale += 1;
                motor_outcome::STALE_HELD
            }
            Verdict::Invalid => {
                self.counters.invalid += 1;
                motor_outcome::INVALID_HELD
            }
            Verdict::Future(_) => {
                self.counters.future += 1;
                motor_outcome::INVALID_HELD
            }
        };
        let eyes_flowing = self
            .last_eye_ns
            .is_some_and(|t| now.saturating_sub(t) < self.deadline_ns);
        if eyes_flowing {
            return Ok(());
        }
        let mut targets = [None; JOINTS];
        let fresh_until = self.take_neck(now, &mut targets);
        let origin = Origin {
            t_ns: c.t_ns,
            imu_seq: 0,
            command_seq: c.seq,
            outcome,
        };
        self.run_cycle::<NoInbox>(&targets, origin, fresh_until, None)
            .map(|_| ())
    }

    /// No eye command came within the deadline: hold, watch the drives, and run the neck command waiting
    /// for an eye cycle.
    pub fn missed_deadline(&mut self) -> Result<(), DriverError> {
        self.counters.deadline_miss += 1;
        self.last_miss_ns = (self.clock)();
        self.driver.watch()?;
        if self.hold.is_none() {
            tracing::warn!(
                deadline_ms = self.deadline_ns as f64 / 1e6,
                "no eye command within the deadline: holding"
            );
            self.set_hold(Some(Hold::NoCommands));
        }
        if let Some(n) = self.pending_neck {
            let mut targets = [None; JOINTS];
            let fresh_until = self.take_neck((self.clock)(), &mut targets);
            let origin = Origin {
                t_ns: n.t_ns,
                imu_seq: 0,
                command_seq: n.seq,
                outcome: motor_outcome::NECK,
            };
            self.run_cycle::<NoInbox>(&targets, origin, fresh_until, None)?;
        }
        Ok(())
    }

    fn set_hold(&mut self, hold: Option<Hold>) {
        if self.hold.is_some() && hold.is_none() {
            tracing::info!("following commands again");
        }
        self.hold = hold;
    }

    /// One bus cycle, published as `o`. Its bytes are not written after `fresh_until` (the moment the
    /// oldest command it carries goes stale). With `eye`, the position reads stop as soon as a newer eye
    /// command is waiting; that command is returned for the next cycle.
    fn run_cycle<E: Inbox<EyeCommand>>(
        &mut self,
        targets: &[Option<f64>; JOINTS],
        o: Origin,
        fresh_until: u64,
        mut eye: Option<&mut E>,
    ) -> Result<Option<EyeCommand>, DriverError> {
        let mut newer = None;
        let (gate, ignored_log, clock) = (&mut self.gate, &mut self.ignored_log, &self.clock);
        let newer_command = || {
            if newer.is_none()
                && let Some(e) = eye.as_mut()
            {
                newer = next_admitted(gate, ignored_log, clock(), *e).ok().flatten();
            }
            newer.is_some()
        };
        let report = match self.driver.cycle(targets, fresh_until, newer_command)? {
            Ok(r) => r,
            Err(Refused::Stale) => {
                if let Some(n) = self.stale_before_write_log.hit((self.clock)()) {
                    tracing::warn!(
                        seq = o.command_seq,
                        since_last_log = n,
                        "command went stale before the write: held"
                    );
                }
                self.counters.stale += 1;
                return Ok(newer);
            }
            // A drive homes: nothing goes on the line until it is done (it logged why).
            Err(Refused::Referencing) => return Ok(newer),
            Err(e @ Refused::NonFinite(_)) => {
                // The verdict checks every value first, so this is a second line of defence.
                tracing::error!("{e}: command refused");
                self.counters.invalid += 1;
                return Ok(newer);
            }
        };
        if report.command_bytes > 0 && report.written_ns > fresh_until {
            // It was fresh when the write started: the kernel (or the machine) held the write.
            self.counters.late_writes += 1;
            if let Some(n) = self.late_write_log.hit(report.written_ns) {
                tracing::error!(
                    seq = o.command_seq,
                    late_ms = (report.written_ns - fresh_until) as f64 / 1e6,
                    write_ms = (report.written_ns - report.write_start_ns) as f64 / 1e6,
                    since_last_log = n,
                    "command written past its deadline: the write started fresh and was held"
                );
            }
        }
        self.counters.cycles += 1;
        self.counters.clamped += report.clamped as u64;
        self.counters.bus_bytes += (report.tx_bytes + report.rx_bytes) as u64;
        self.counters.bus_ns += report.end_ns - report.start_ns;
        self.seq += 1;
        let state = MotorState {
            seq: self.seq,
            t_ns: o.t_ns,
            origin_imu_seq: o.imu_seq,
            command_seq: o.command_seq,
            written_ns: report.written_ns,
            write_start_ns: report.write_start_ns,
            bytes_written: report.tx_bytes as u32,
            command_bytes: report.command_bytes as u32,
            outcome: o.outcome,
            _pad: 0,
            joints: self.driver.joint_states(),
        };
        if let Err(e) = self.state_out.publish(state) {
            tracing::warn!("motor_state: {e}");
        }
        Ok(newer)
    }

    /// Sends the heartbeat: degraded while holding or while a drive is faulty, silent, or not set up.
    pub fn beat(&mut self) {
        self.last_beat_ns = (self.clock)();
        let faulty = self
            .driver
            .joint_states()
            .iter()
            .any(|j| j.status & (joint_status::FAULT | joint_status::NO_REPLY) != 0);
        let state = if self.hold.is_some() || faulty {
            ProcState::Degraded
        } else {
            ProcState::Running
        };
        let d = self.driver.stats();
        let c = &self.counters;
        let h = self.heartbeat.beat(
            state,
            0,
            &[
                (counter::COMMANDS, c.commands),
                (counter::STALE, c.stale),
                (counter::LATE_WRITES, c.late_writes),
                (counter::INVALID, c.invalid),
                (counter::CLAMPED, c.clamped),
                (counter::DEADLINE_MISS, c.deadline_miss),
                (counter::FOREIGN, self.gate.foreign),
                (counter::OUT_OF_ORDER, self.gate.out_of_order),
                (counter::FUTURE, c.future),
                (counter::NO_REPLY, d.no_reply),
                (counter::FAULTS, d.faults),
                (counter::GARBAGE, self.driver.garbage_lines() + d.unexpected),
                (counter::LATE_BYTES, d.late_bytes),
                (counter::UNTIMED_READS, d.untimed_reads),
                (counter::CYCLES, c.cycles),
                (counter::BUS_BYTES, c.bus_bytes),
                (counter::BUS_US, c.bus_ns / 1000),
                (counter::RESETS, d.resets),
                (counter::DRIVE_FAULTS, d.drive_faults),
                (counter::TARGETS_LOST, d.targets_lost),
            ],
        );
        if let Err(e) = self.health_out.publish(h) {
            tracing::warn!("health: {e}");
        }
    }
}

/// Takes eye commands off `eye` until one that `gate` admits, which it returns; the ignored are logged at
/// most once per `LOG_PERIOD_NS` (they are counted by the gate).
fn next_admitted(
    gate: &mut Gate,
    ignored_log: &mut LogLimit,
    now: u64,
    eye: &mut impl Inbox<EyeCommand>,
) -> Result<Option<EyeCommand>, BusError> {
    while let Some(r) = eye.next()? {
        let seq = r.value.seq;
        match gate.admit(r.publisher, seq, now, |p| eye.has_publisher(p)) {
            Admission::Admit => return Ok(Some(r.value)),
            Admission::Switch => {
                tracing::info!(pid = ?r.pid, seq, "following the eye commands of a new publisher");
                return Ok(Some(r.value));
            }
            Admission::Foreign => {
                if let Some(n) = ignored_log.hit(now) {
                    tracing::warn!(
                        pid = ?r.pid,
                        since_last_log = n,
                        "eye command of a second publisher: ignored"
                    );
                }
            }
            Admission::OutOfOrder => {
                if let Some(n) = ignored_log.hit(now) {
                    tracing::warn!(
                        seq,
                        since_last_log = n,
                        "eye command whose seq did not increase: ignored"
                    );
                }
            }
        }
    }
    Ok(None)
}

/// The inbox of a cycle that no eye command may cut short (a neck command's own cycle).
enum NoInbox {}

impl Inbox<EyeCommand> for NoInbox {
    fn next(&mut self) -> Result<Option<Received<EyeCommand>>, BusError> {
        match *self {}
    }
    fn clear_wakeups(&mut self) {
        match *self {}
    }
    fn has_publisher(&self, _: PublisherId) -> bool {
        match *self {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::EyeAngles;
    use std::cell::{Cell, RefCell};
    use std::collections::VecDeque;
    use std::rc::Rc;

    const DEADLINE: u64 = 40_000_000;
    const MS: u64 = 1_000_000;

    /// The publisher of the tests' eye commands, unless one says otherwise.
    const FUSION: PublisherId = 1;

    /// Eye commands waiting, shared with the script so that it can deliver one during a cycle's reads; and
    /// the publishers still on the topic.
    #[derive(Clone)]
    struct Queue {
        waiting: Rc<RefCell<VecDeque<Received<EyeCommand>>>>,
        publishers: Rc<RefCell<Vec<PublisherId>>>,
    }

    impl Default for Queue {
        fn default() -> Self {
            Self {
                waiting: Rc::default(),
                publishers: Rc::new(RefCell::new(vec![FUSION])),
            }
        }
    }

    impl Queue {
        fn push(&self, publisher: PublisherId, c: EyeCommand) {
            self.waiting.borrow_mut().push_back(Received {
                publisher,
                pid: None,
                value: c,
            });
        }
    }

    impl Inbox<EyeCommand> for Queue {
        fn next(&mut self) -> Result<Option<Received<EyeCommand>>, BusError> {
            Ok(self.waiting.borrow_mut().pop_front())
        }
        fn clear_wakeups(&mut self) {}
        fn has_publisher(&self, publisher: PublisherId) -> bool {
            self.publishers.borrow().contains(&publisher)
        }
    }

    /// What one cycle was asked to do.
    #[derive(Debug, Clone, Copy)]
    struct Asked {
        targets: [Option<f64>; JOINTS],
        fresh_until: u64,
    }

    /// How the next cycle goes.
    #[derive(Debug, Clone, Copy, Default, PartialEq)]
    enum Outcome {
        #[default]
        Written,
        /// The last command byte went out this long after `fresh_until`.
        WrittenLate(u64),
        /// The clock was past `fresh_until` just before the write.
        Stale,
        /// A drive homes: the line is kept quiet.
        Referencing,
    }

    /// The drives as a script: each cycle takes `now` from the shared clock and goes as `next` says.
    struct ScriptedDrives {
        now: Rc<Cell<u64>>,
        asked: Vec<Asked>,
        next: Outcome,
        /// Delivered to `inbox` during the reads of the next cycles, one batch a cycle.
        arriving: VecDeque<Vec<EyeCommand>>,
        inbox: Queue,
        /// How long each cycle takes on the clock.
        cycle_ns: u64,
        status: u32,
        watches: usize,
        stats: DriverStats,
    }

    impl Drives for ScriptedDrives {
        fn cycle(
            &mut self,
            targets: &[Option<f64>; JOINTS],
            fresh_until_ns: u64,
            mut newer_command: impl FnMut() -> bool,
        ) -> Result<Result<CycleReport, Refused>, DriverError> {
            self.asked.push(Asked {
                targets: *targets,
                fresh_until: fresh_until_ns,
            });
            let start = self.now.get();
            let bytes = targets.iter().flatten().count() * 10;
            let written = match std::mem::take(&mut self.next) {
                Outcome::Stale => return Ok(Err(Refused::Stale)),
                Outcome::Referencing => return Ok(Err(Refused::Referencing)),
                Outcome::WrittenLate(by) => fresh_until_ns + by,
                Outcome::Written => start,
            };
            for c in self.arriving.pop_front().into_iter().flatten() {
                self.inbox.push(FUSION, c);
            }
            let cut_short = newer_command();
            self.now.set(start + self.cycle_ns);
            Ok(Ok(CycleReport {
                start_ns: start,
                write_start_ns: start,
                written_ns: written,
                command_bytes: bytes,
                end_ns: start + self.cycle_ns,
                tx_bytes: bytes + 8,
                rx_bytes: if cut_short { 0 } else { 12 },
                targets_sent: bytes / 10,
                ..CycleReport::default()
            }))
        }
        fn watch(&mut self) -> Result<(), DriverError> {
            self.watches += 1;
            Ok(())
        }
        fn joint_states(&self) -> [JointState; JOINTS] {
            [JointState {
                status: self.status,
                ..JointState::default()
            }; JOINTS]
        }
        fn stats(&self) -> DriverStats {
            self.stats
        }
        fn garbage_lines(&self) -> u64 {
            0
        }
    }

    type Service = MotorService<ScriptedDrives, Vec<MotorState>, Vec<Health>, Box<dyn Fn() -> u64>>;

    struct Rig {
        svc: Service,
        now: Rc<Cell<u64>>,
        inbox: Queue,
    }

    impl Rig {
        fn new() -> Self {
            let now = Rc::new(Cell::new(1_000 * MS));
            let inbox = Queue::default();
            let drives = ScriptedDrives {
                now: now.clone(),
                asked: Vec::new(),
                next: Outcome::Written,
                arriving: VecDeque::new(),
                inbox: inbox.clone(),
                cycle_ns: 2 * MS,
                status: joint_status::ENABLED,
                watches: 0,
                stats: DriverStats::default(),
            };
            let clock = now.clone();
            let clock: Box<dyn Fn() -> u64> = Box::new(move || clock.get());
            Self {
                svc: MotorService::new(drives, DEADLINE, Vec::new(), Vec::new(), clock),
                now,
                inbox,
            }
        }

        fn now(&self) -> u64 {
            self.now.get()
        }

        fn advance(&self, ns: u64) {
            self.now.set(self.now.get() + ns);
        }

        fn eye(&mut self, c: EyeCommand) {
            self.eye_from(FUSION, c);
        }

        /// `c` arrives from `publisher`.
        fn eye_from(&mut self, publisher: PublisherId, c: EyeCommand) {
            self.inbox.push(publisher, c);
            let mut inbox = self.inbox.clone();
            self.svc.eye_commands(&mut inbox).unwrap();
        }

        fn asked(&self) -> &[Asked] {
            &self.svc.driver.asked
        }

        fn states(&self) -> &[MotorState] {
            &self.svc.state_out
        }

        /// The heartbeat it sends now.
        fn beat(&mut self) -> Health {
            self.svc.beat();
            *self.svc.health_out.last().unwrap()
        }
    }

    fn eye(seq: u64, t_ns: u64, a: f64) -> EyeCommand {
        EyeCommand {
            seq,
            t_ns,
            origin_imu_seq: seq + 100,
            eyes: [EyeAngles {
                angles: [a; 3],
                rates: [0.0; 3],
            }; 2],
            ..Default::default()
        }
    }

    fn neck(seq: u64, t_ns: u64, a: f64) -> NeckCommand {
        NeckCommand {
            seq,
            t_ns,
            angles: [a; 3],
        }
    }

    fn count(h: &Health, name: &str) -> u64 {
        h.counter(name).unwrap()
    }

    const NECK: std::ops::Range<usize> = 0..3;
    const EYES: std::ops::Range<usize> = 3..JOINTS;

    #[test]
    fn a_fresh_eye_command_moves_the_eyes_and_is_published_with_its_origin() {
        let mut r = Rig::new();
        let t = r.now() - 5 * MS;
        r.eye(eye(7, t, 0.1));
        let a = r.asked()[0];
        assert!(a.targets[EYES].iter().all(|&x| x == Some(0.1)));
        assert!(a.targets[NECK].iter().all(Option::is_none));
        assert_eq!(a.fresh_until, t + DEADLINE);
        let s = r.states()[0];
        assert_eq!(
            (s.seq, s.t_ns, s.command_seq, s.origin_imu_seq),
            (1, t, 7, 107)
        );
        assert_eq!(s.outcome, motor_outcome::EXECUTED);
        let h = r.beat();
        assert_eq!(h.state, ProcState::Running as u32);
        assert_eq!(
            (count(&h, counter::COMMANDS), count(&h, counter::CYCLES)),
            (1, 1)
        );
        assert_eq!(count(&h, counter::BUS_BYTES), 60 + 8 + 12);
        assert_eq!(count(&h, counter::BUS_US), 2_000);
    }

    #[test]
    fn a_stale_command_is_not_written_and_is_counted_and_the_motors_hold() {
        let mut r = Rig::new();
        r.eye(eye(1, r.now() - DEADLINE - 1, 0.1));
        assert!(
            r.asked()[0].targets.iter().all(Option::is_none),
            "nothing to write"
        );
        assert_eq!(r.states()[0].outcome, motor_outcome::STALE_HELD);
        let h = r.beat();
        assert_eq!(count(&h, counter::STALE), 1);
        assert_eq!(h.state, ProcState::Degraded as u32);
        // A fresh command ends the hold.
        r.eye(eye(2, r.now(), 0.2));
        assert_eq!(r.asked()[1].targets[3], Some(0.2));
        assert_eq!(r.beat().state, ProcState::Running as u32);
    }

    #[test]
    fn a_command_that_goes_stale_before_its_write_is_held_counted_and_not_published() {
        let mut r = Rig::new();
        r.svc.driver.next = Outcome::Stale;
        r.eye(eye(1, r.now(), 0.1));
        assert!(r.states().is_empty());
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::STALE), count(&h, counter::CYCLES)),
            (1, 0)
        );
    }

    #[test]
    fn a_write_that_ends_past_the_deadline_is_a_late_write_not_a_stale_command() {
        let mut r = Rig::new();
        r.svc.driver.next = Outcome::WrittenLate(3 * MS);
        let t = r.now();
        r.eye(eye(1, t, 0.1));
        assert_eq!(r.states()[0].written_ns, t + DEADLINE + 3 * MS);
        assert_eq!(r.states()[0].outcome, motor_outcome::EXECUTED);
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::LATE_WRITES), count(&h, counter::STALE)),
            (1, 0)
        );
        // Written on time, it is not late.
        r.eye(eye(2, r.now(), 0.2));
        assert_eq!(count(&r.beat(), counter::LATE_WRITES), 1);
    }

    #[test]
    fn the_motors_hold_when_the_command_stream_stops_and_follow_when_it_returns() {
        let mut r = Rig::new();
        r.eye(eye(1, r.now(), 0.1));
        r.advance(DEADLINE);
        r.svc.missed_deadline().unwrap();
        r.svc.missed_deadline().unwrap();
        assert_eq!(r.asked().len(), 1, "holding runs no cycle");
        assert_eq!(r.svc.driver.watches, 2, "but the drives are watched");
        let h = r.beat();
        assert_eq!(h.state, ProcState::Degraded as u32);
        assert_eq!(count(&h, counter::DEADLINE_MISS), 2);
        r.eye(eye(2, r.now(), 0.2));
        assert_eq!(r.beat().state, ProcState::Running as u32);
    }

    #[test]
    fn a_neck_command_rides_on_the_next_eye_cycle_while_eye_commands_flow() {
        let mut r = Rig::new();
        r.eye(eye(1, r.now(), 0.1));
        r.advance(5 * MS);
        let tn = r.now();
        r.svc.neck_command(neck(9, tn, 0.3)).unwrap();
        assert_eq!(r.asked().len(), 1, "no cycle of its own");
        r.advance(5 * MS);
        let te = r.now() - MS;
        r.eye(eye(2, te, 0.2));
        let a = r.asked()[1];
        assert!(a.targets[NECK].iter().all(|&x| x == Some(0.3)));
        assert!(a.targets[EYES].iter().all(|&x| x == Some(0.2)));
        assert_eq!(a.fresh_until, tn + DEADLINE, "the older command's deadline");
        assert_eq!(r.states()[1].command_seq, 2);
        // It went out once.
        r.eye(eye(3, r.now(), 0.2));
        assert!(r.asked()[2].targets[NECK].iter().all(Option::is_none));
    }

    #[test]
    fn a_neck_command_gets_its_own_cycle_when_no_eye_commands_flow() {
        let mut r = Rig::new();
        r.svc.neck_command(neck(9, r.now(), 0.3)).unwrap();
        let a = r.asked()[0];
        assert!(a.targets[NECK].iter().all(|&x| x == Some(0.3)));
        assert!(a.targets[EYES].iter().all(Option::is_none));
        let s = r.states()[0];
        assert_eq!(
            (s.outcome, s.command_seq, s.origin_imu_seq),
            (motor_outcome::NECK, 9, 0)
        );
        // Nor after the eye commands stopped.
        r.eye(eye(1, r.now(), 0.1));
        r.advance(DEADLINE);
        r.svc.neck_command(neck(10, r.now(), 0.4)).unwrap();
        assert_eq!(r.asked()[2].targets[0], Some(0.4));
    }

    #[test]
    fn a_neck_command_that_waits_past_its_deadline_is_dropped_and_counted() {
        let mut r = Rig::new();
        r.eye(eye(1, r.now(), 0.1));
        r.svc
            .neck_command(neck(9, r.now() - DEADLINE + MS, 0.3))
            .unwrap();
        r.advance(2 * MS);
        r.eye(eye(2, r.now(), 0.2));
        assert!(r.asked()[1].targets[NECK].iter().all(Option::is_none));
        assert_eq!(count(&r.beat(), counter::STALE), 1);
    }

    #[test]
    fn a_neck_command_stale_or_invalid_on_arrival_is_counted_and_never_written() {
        let mut r = Rig::new();
        r.svc
            .neck_command(neck(1, r.now() - DEADLINE - 1, 0.3))
            .unwrap();
        r.svc.neck_command(neck(2, r.now(), f64::NAN)).unwrap();
        assert!(
            r.asked()
                .iter()
                .all(|a| a.targets.iter().all(Option::is_none))
        );
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::STALE), count(&h, counter::INVALID)),
            (1, 1)
        );
    }

    #[test]
    fn a_missed_eye_deadline_runs_the_waiting_neck_command() {
        let mut r = Rig::new();
        r.eye(eye(1, r.now(), 0.1));
        r.svc.neck_command(neck(9, r.now(), 0.3)).unwrap();
        r.advance(DEADLINE / 2);
        r.svc.missed_deadline().unwrap();
        assert_eq!(r.asked()[1].targets[0], Some(0.3));
        assert_eq!(r.states()[1].outcome, motor_outcome::NECK);
    }

    #[test]
    fn a_newer_command_cuts_the_reads_short_and_only_the_newest_waiting_runs_next() {
        let mut r = Rig::new();
        let t = r.now();
        r.svc.driver.arriving = [vec![eye(2, t, 0.2), eye(3, t, 0.3)]].into();
        r.eye(eye(1, t, 0.1));
        let seqs: Vec<u64> = r.states().iter().map(|s| s.command_seq).collect();
        assert_eq!(seqs, [1, 3], "2 was superseded by 3 before its cycle");
        assert_eq!(r.states()[0].bytes_written, 68);
        assert_eq!(count(&r.beat(), counter::COMMANDS), 2);
    }

    #[test]
    fn a_busy_command_stream_still_sends_heartbeats() {
        let mut r = Rig::new();
        r.svc.driver.cycle_ns = 30 * MS;
        r.svc.beat();
        let t = r.now();
        // Each cycle's reads bring the next command: the loop never gets back to the WaitSet's tick.
        r.svc.driver.arriving = (2..=8)
            .map(|k| vec![eye(k, t + (k - 1) * 30 * MS, 0.1)])
            .collect();
        r.eye(eye(1, t, 0.1));
        assert_eq!(r.states().len(), 8);
        // 240 ms of cycles: a heartbeat after 120 ms and after 240 ms, besides the one before.
        assert_eq!(r.svc.health_out.len(), 3);
        assert_eq!(count(&r.svc.health_out[2], counter::CYCLES), 8);
    }

    #[test]
    fn a_faulty_drive_degrades_the_heartbeat() {
        let mut r = Rig::new();
        r.svc.driver.status = joint_status::NO_REPLY;
        assert_eq!(r.beat().state, ProcState::Degraded as u32);
        r.svc.driver.status = joint_status::FAULT;
        assert_eq!(r.beat().state, ProcState::Degraded as u32);
    }

    #[test]
    fn resets_and_drive_faults_are_in_the_heartbeat() {
        let mut r = Rig::new();
        r.svc.driver.stats.resets = 2;
        r.svc.driver.stats.drive_faults = 3;
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::RESETS), count(&h, counter::DRIVE_FAULTS)),
            (2, 3)
        );
    }

    #[test]
    fn while_a_drive_homes_a_command_is_neither_written_nor_published() {
        let mut r = Rig::new();
        r.svc.driver.next = Outcome::Referencing;
        r.eye(eye(1, r.now(), 0.1));
        assert!(r.states().is_empty());
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::CYCLES), count(&h, counter::STALE)),
            (0, 0)
        );
        r.eye(eye(2, r.now(), 0.1));
        assert_eq!(r.states().len(), 1, "published again once it is done");
    }

    const SPOOF: PublisherId = 2;

    #[test]
    fn a_second_publishers_commands_never_reach_the_drives_and_are_counted() {
        let mut r = Rig::new();
        r.inbox.publishers.borrow_mut().push(SPOOF);
        r.eye(eye(1, r.now(), 0.1));
        r.eye_from(SPOOF, eye(2, r.now(), 0.5));
        // Both waiting at once: only the followed publisher's runs, even when the other's is newer.
        r.inbox.push(FUSION, eye(2, r.now(), 0.2));
        r.eye_from(SPOOF, eye(3, r.now(), 0.5));
        assert_eq!(r.asked().len(), 2);
        assert!(r.asked().iter().all(|a| a.targets[3] != Some(0.5)));
        assert_eq!(r.asked()[1].targets[3], Some(0.2));
        let seqs: Vec<u64> = r.states().iter().map(|s| s.command_seq).collect();
        assert_eq!(seqs, [1, 2]);
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::FOREIGN), count(&h, counter::COMMANDS)),
            (2, 2)
        );
        assert_eq!(h.state, ProcState::Running as u32);
    }

    #[test]
    fn an_old_or_repeated_seq_is_not_written_and_is_counted() {
        let mut r = Rig::new();
        r.eye(eye(5, r.now(), 0.1));
        r.eye(eye(5, r.now(), 0.3));
        r.eye(eye(4, r.now(), 0.3));
        assert_eq!(r.asked().len(), 1, "no cycle for either");
        r.eye(eye(6, r.now(), 0.2));
        assert_eq!(r.asked()[1].targets[3], Some(0.2));
        assert_eq!(count(&r.beat(), counter::OUT_OF_ORDER), 2);
    }

    #[test]
    fn a_command_stamped_ahead_of_the_clock_is_held_and_counted() {
        let mut r = Rig::new();
        r.eye(eye(1, r.now() + 2 * MS, 0.1));
        assert!(r.asked()[0].targets.iter().all(Option::is_none));
        assert_eq!(r.states()[0].outcome, motor_outcome::INVALID_HELD);
        r.svc.neck_command(neck(1, r.now() + 2 * MS, 0.3)).unwrap();
        assert!(r.asked().iter().all(|a| a.targets[0].is_none()));
        let h = r.beat();
        assert_eq!(
            (count(&h, counter::FUTURE), count(&h, counter::INVALID)),
            (2, 0)
        );
        assert_eq!(h.state, ProcState::Degraded as u32);
        // A millisecond ahead is the same clock read a moment apart: executed.
        r.eye(eye(2, r.now() + MS, 0.2));
        assert_eq!(r.asked().last().unwrap().targets[3], Some(0.2));
    }

    #[test]
    fn commands_of_a_second_publisher_alone_do_not_keep_the_motors_from_holding() {
        let mut r = Rig::new();
        r.inbox.publishers.borrow_mut().push(SPOOF);
        r.eye(eye(1, r.now(), 0.1));
        // Fusion stops; another publisher keeps waking the service every 10 ms for 200 ms.
        for k in 0..20 {
            r.advance(10 * MS);
            r.eye_from(SPOOF, eye(100 + k, r.now(), 0.5));
        }
        assert_eq!(r.asked().len(), 1, "nothing of it ran");
        let h = r.beat();
        assert_eq!(h.state, ProcState::Degraded as u32, "holding");
        // One miss per deadline without a command, as the WaitSet's deadline would count them.
        assert_eq!(count(&h, counter::DEADLINE_MISS), 200 / 40);
        assert_eq!(
            r.svc.driver.watches, 5,
            "the drives are watched while holding"
        );
    }

    #[test]
    fn once_the_followed_publisher_is_gone_the_next_one_is_followed() {
        let mut r = Rig::new();
        r.eye(eye(900, r.now(), 0.1));
        // It dies (its node cleaned up) and a new fusion starts, counting from 1.
        r.inbox.publishers.borrow_mut().retain(|&p| p != FUSION);
        r.inbox.publishers.borrow_mut().push(SPOOF);
        r.advance(DEADLINE);
        r.eye_from(SPOOF, eye(1, r.now(), 0.2));
        assert_eq!(r.asked()[1].targets[3], Some(0.2));
        r.eye_from(SPOOF, eye(2, r.now(), 0.3));
        assert_eq!(r.asked()[2].targets[3], Some(0.3));
        let h = r.beat();
        assert_eq!(
            (
                count(&h, counter::FOREIGN),
                count(&h, counter::OUT_OF_ORDER)
            ),
            (0, 0)
        );
    }
}
