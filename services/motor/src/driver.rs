//! The serial side of the bus: identifies and sets up the drives (`setup`), runs one cycle per command
//! (targets, broadcast start, a status read when one is due, round-robin position reads), and follows what
//! each drive reports (`links`: faults, resets, homing). This is the IO layer; what to send comes from
//! `plan`, when to read a status register and what it means from `watch`.
//!
//! Replies carry no node number, so there is never more than one query outstanding, and input left over
//! from a late reply is flushed (and counted) before the next query so it cannot answer the wrong one.

mod links;
mod setup;

use crate::budget::BusBudget;
use crate::codec::{Cmd, Command, DriveError, Reply, ReplyParser};
use crate::config::{Home, MotorConfig};
use crate::history::ReadHistory;
use crate::log_limit::LogLimit;
use crate::plan::{BusPlan, NonFinite};
use crate::watch::{Condition, Finding, Register, Watch};
use gaze_common::clock::now_ns;
use gaze_common::msg::{JOINTS, JointState, joint_status};
use links::Link;
use serialport::{ClearBuffer, SerialPort};
use std::io::{ErrorKind, Read, Write};
use std::time::Duration;

/// Why a cycle wrote nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error(transparent)]
    NonFinite(#[from] NonFinite),
    #[error("the command went stale before its bytes could be written")]
    Stale,
    #[error("a drive's homing sequence runs: the line is kept quiet for its end")]
    Referencing,
}

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("cannot open serial port {port}: {source}")]
    Open {
        port: String,
        source: serialport::Error,
    },
    #[error("serial port: {0}")]
    Serial(#[from] serialport::Error),
    #[error("serial IO: {0}")]
    Io(#[from] std::io::Error),
    #[error("node {address} (joint {joint}) does not answer `{command}`")]
    NoAnswer {
        address: u8,
        joint: usize,
        command: String,
    },
    #[error("node {address} (joint {joint}) answered `{command}` with \"{error}\"")]
    Refused {
        address: u8,
        joint: usize,
        command: String,
        error: DriveError,
    },
    #[error("node {address} (joint {joint}) answered `{command}` with {reply:?}")]
    Unexpected {
        address: u8,
        joint: usize,
        command: String,
        reply: Reply,
    },
    #[error(
        "node {address} (joint {joint}) is a \"{found}\" (`{address}GTYP`), not the configured drive_type \"{expected}\""
    )]
    WrongType {
        address: u8,
        joint: usize,
        found: String,
        expected: String,
    },
    #[error("node {address} (joint {joint}) took target {sent} but reads back {read} (`TPOS`)")]
    TargetNotTaken {
        address: u8,
        joint: usize,
        sent: i32,
        read: i64,
    },
    #[error("node {address} (joint {joint}) did not end its homing sequence within {seconds} s")]
    HomingTimeout {
        address: u8,
        joint: usize,
        seconds: u64,
    },
}

/// What the driver counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverStats {
    pub tx_bytes: u64,
    pub rx_bytes: u64,
    /// Input that arrived when no query was outstanding (late replies), flushed.
    pub late_bytes: u64,
    pub no_reply: u64,
    /// Overtemperature answers to a query.
    pub faults: u64,
    /// Replies of the wrong kind (e.g. `OK` to a query).
    pub unexpected: u64,
    /// Positions that came back too late to say when they were read (not used).
    pub untimed_reads: u64,
    /// Drives found reset (each set up and referenced again).
    pub resets: u64,
    /// Overtemperature or current-limiting episodes a drive reported in `OST`.
    pub drive_faults: u64,
    /// Targets a drive's `TPOS` showed it had not taken (each sent again).
    pub targets_lost: u64,
}

/// One cycle on the wire, as measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CycleReport {
    /// When the cycle started (its first byte was written, if any).
    pub start_ns: u64,
    /// Just before the command's first byte went to the kernel, right after the freshness check passed;
    /// 0 if the cycle wrote no command.
    pub write_start_ns: u64,
    /// When its last command byte was on the line (= `start_ns` if nothing was written). Writes end in
    /// `tcdrain` (serialport's `flush`), so on a UART this is when the last bit left; a pty has no wire and
    /// drains at once, so there it is when the emulator could read it.
    pub written_ns: u64,
    /// Bytes of the command (changed targets and the broadcast start); 0 if no target changed.
    pub command_bytes: usize,
    /// When its last reply byte arrived (or the last read gave up).
    pub end_ns: u64,
    /// Every byte written in the cycle: the command and the queries.
    pub tx_bytes: usize,
    pub rx_bytes: usize,
    pub targets_sent: usize,
    pub clamped: usize,
    /// Position reads.
    pub reads: usize,
    /// Status reads (0 or 1).
    pub status_reads: usize,
}

/// A position reply may take twice as long as reads usually take, and this much more, and still be timed by
/// its query; a reply held up longer (a stalled host or adapter) is not used.
const REPLY_TURNAROUND_NS: f64 = 3e6;

/// How a drive is referenced, and its reference point in counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Homing {
    method: Home,
    home_counts: i32,
}

pub struct Driver {
    port: Box<dyn SerialPort>,
    parser: ReplyParser,
    plan: BusPlan,
    reply_timeout_ns: u64,
    drive_type: String,
    /// Per drive (plan order): `SP` and `AC`/`DEC`.
    profiles: Vec<(u32, u32)>,
    homing: Vec<Homing>,
    /// Per drive (plan order): where it stands with the driver.
    links: Vec<Link>,
    watch: Watch,
    /// Per drive (plan order): its position reads, for where it stood when a reset took its counter.
    histories: Vec<ReadHistory>,
    /// Per drive (plan order): the state published in `MotorState`.
    state: Vec<JointState>,
    stats: DriverStats,
    /// How long a position read takes here, query to reply, ns (a running average: the wire time plus the
    /// turnaround of host and drive), so the reads stop before they overrun the cycle.
    read_ns: f64,
    /// A query timed out and its reply may still come until then (ns): no other drive is queried meanwhile,
    /// since a reply names no drive and would be taken for the next one's.
    reply_outstanding_until: Option<u64>,
    setup_log: LogLimit,
    /// Lost targets: logged at most once a second, all counted.
    target_log: LogLimit,
}

/// How long a reply that missed its timeout may still be on its way (a stalled host or adapter), at least:
/// ten reply timeouts if that is longer, up to ten times this. Reads pause that long when a drive does not answer at all, so it is
/// kept to a few cycles.
const LATE_REPLY_WINDOW_NS: u64 = 100_000_000;

const POLL_CHUNK: usize = 64;

/// What a query brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Awaited {
    Value(i64),
    /// No value, but the drive's overtemperature refusal.
    Overheated,
    /// No value before the timeout.
    Nothing,
}

/// One read planned in a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BusRead {
    Status(usize, Register),
    Position(usize),
}

impl Driver {
    /// Opens the configured port (8N1, no flow control).
    pub fn open(cfg: &MotorConfig) -> Result<Self, DriverError> {
        let port = serialport::new(cfg.port.to_string_lossy(), cfg.baud)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|source| DriverError::Open {
                port: cfg.port.display().to_string(),
                source,
            })?;
        Ok(Self::new(port, cfg))
    }

    pub fn new(port: Box<dyn SerialPort>, cfg: &MotorConfig) -> Self {
        // The configuration was validated on load, which includes the budget.
        let budget = BusBudget::new(cfg).expect("a validated configuration fits the bus");
        let plan = BusPlan::new(cfg, budget);
        let n = plan.joints().len();
        Self {
            port,
            parser: ReplyParser::new(),
            plan,
            reply_timeout_ns: cfg.reply_timeout_ns(),
            drive_type: cfg.drive_type.clone(),
            profiles: cfg
                .nodes
                .iter()
                .map(|n| (n.speed_rpm, n.accel_rev_s2))
                .collect(),
            homing: cfg
                .nodes
                .iter()
                .map(|n| Homing {
                    method: n.home,
                    home_counts: n.home_counts(),
                })
                .collect(),
            links: vec![Link::Unset; n],
            watch: Watch::new(n, cfg.watch_period_ns(), now_ns()),
            histories: vec![ReadHistory::new(0, 0); n],
            state: vec![JointState::default(); n],
            stats: DriverStats::default(),
            read_ns: budget.wire_ns(budget.worst_read_bytes),
            reply_outstanding_until: None,
            setup_log: LogLimit::new(1_000_000_000),
            target_log: LogLimit::new(1_000_000_000),
        }
    }

    pub fn stats(&self) -> DriverStats {
        self.stats
    }

    /// Garbage the reply parser discarded (lines).
    pub fn garbage_lines(&self) -> u64 {
        self.parser.stats().garbage_lines
    }

    pub fn plan(&self) -> &BusPlan {
        &self.plan
    }

    /// One control cycle: the changed targets of the drives that may move and a broadcast start, then a
    /// status read if one is due and fits, then position reads round-robin while the cycle's time budget
    /// lasts and `newer_command()` says no new command is waiting (reads must never delay a command). A
    /// non-finite target refuses the whole cycle before any byte is written, and so does a clock past
    /// `fresh_until_ns` just before the write: the caller's verdict on the command's age came earlier, and
    /// a preemption since may have made it stale. While a drive homes nothing is written at all.
    pub fn cycle(
        &mut self,
        targets: &[Option<f64>; JOINTS],
        fresh_until_ns: u64,
        mut newer_command: impl FnMut() -> bool,
    ) -> Result<Result<CycleReport, Refused>, DriverError> {
        if self.settle()? {
            return Ok(Err(Refused::Referencing));
        }
        let cycle = match self.plan.cycle(targets) {
            Ok(c) => c,
            Err(e) => return Ok(Err(e.into())),
        };
        let mut report = CycleReport {
            targets_sent: cycle.sent.len(),
            clamped: cycle.clamped.len(),
            ..CycleReport::default()
        };
        if cycle.bytes.is_empty() {
            report.start_ns = now_ns();
            report.written_ns = report.start_ns;
        } else {
            self.flush_input()?;
            let t = now_ns();
            if t > fresh_until_ns {
                // Nothing was written: the drives keep their old targets, and the plan must not think otherwise.
                for &(i, _) in &cycle.sent {
                    self.plan.resend(i);
                }
                return Ok(Err(Refused::Stale));
            }
            // Nothing runs between the check and the write: `write_start_ns` is when the command went out.
            self.write(&cycle.bytes)?;
            report.written_ns = now_ns();
            (report.start_ns, report.write_start_ns) = (t, t);
            report.command_bytes = cycle.bytes.len();
            report.tx_bytes = cycle.bytes.len();
        }
        let start_ns = report.start_ns;
        for s in &mut self.state {
            s.status &= !(joint_status::FRESH | joint_status::CLAMPED);
        }
        for &i in &cycle.clamped {
            self.state[i].status |= joint_status::CLAMPED;
        }
        for &(i, counts) in &cycle.sent {
            self.state[i].target = self.plan.joints()[i].angle(counts.into());
        }
        let rx0 = self.stats.rx_bytes;
        let reads = if self.late_reply_may_come()? {
            Vec::new()
        } else {
            self.reads(cycle.bytes.len(), start_ns)
        };
        let budget = *self.plan.budget();
        // The first query waits behind the commands on the wire (the drive reads them first).
        let commands_ns = budget.wire_ns(cycle.bytes.len());
        let mut positions_due = 0;
        for read in reads {
            if let BusRead::Position(i) = read {
                // The round robin moves past a drive that cannot be read (its counter means nothing yet).
                positions_due += 1;
                if !self.links[i].reads_status() {
                    continue;
                }
            }
            let t = now_ns();
            let first = report.reads + report.status_reads == 0;
            let behind_ns = if first { commands_ns } else { 0.0 };
            let busy_ns = ((t - start_ns) as f64).max(behind_ns);
            let wire_ns = budget.wire_ns(match read {
                BusRead::Status(..) => budget.worst_status_bytes,
                BusRead::Position(_) => budget.worst_read_bytes,
            });
            if busy_ns + self.read_ns.max(wire_ns) > budget.cycle_ns {
                if first {
                    // Not one read fits. The estimate moves only when a read is made, so one slow spell (a
                    // loaded host, a late drive) would otherwise forbid every later read for good: in the
                    // cycles it forbids, it forgets, towards the wire time, until a read measures again.
                    self.read_ns = 0.9 * self.read_ns + 0.1 * wire_ns;
                }
                positions_due -= usize::from(matches!(read, BusRead::Position(_)));
                break;
            }
            if newer_command() {
                positions_due -= usize::from(matches!(read, BusRead::Position(_)));
                break;
            }
            let parsed_ns = start_ns + behind_ns as u64;
            let (query, answered) = match read {
                BusRead::Status(i, r) => {
                    report.status_reads += 1;
                    self.watch.done(now_ns());
                    (self.status_query(i, r), self.read_status(i, r)?)
                }
                BusRead::Position(i) => {
                    report.reads += 1;
                    (
                        Command::to(self.plan.joints()[i].address, Cmd::Pos),
                        self.read_position(i, parsed_ns)?,
                    )
                }
            };
            let took_ns = (now_ns() - t) as f64 - behind_ns;
            if answered && took_ns > 0.0 && matches!(read, BusRead::Position(_)) {
                // A timeout says nothing about how long a read usually takes.
                self.read_ns = 0.9 * self.read_ns + 0.1 * took_ns;
            }
            report.tx_bytes += query.to_bytes().len();
            if !answered {
                self.reply_lost(read);
                break;
            }
        }
        self.plan.read_done(positions_due);
        report.rx_bytes = (self.stats.rx_bytes - rx0) as usize;
        report.end_ns = now_ns();
        Ok(Ok(report))
    }

    /// While the bus holds (no commands): sets up what needs it, and reads a status register if one is due.
    pub fn watch(&mut self) -> Result<(), DriverError> {
        if self.settle()? || self.late_reply_may_come()? {
            return Ok(());
        }
        if let Some((i, r)) = self.watch.due(now_ns()) {
            self.watch.done(now_ns());
            if self.links[i].reads_status() && !self.read_status(i, r)? {
                self.reply_lost(BusRead::Status(i, r));
            }
        }
        Ok(())
    }

    /// The reads of a cycle that wrote `written` bytes: a status read first if one is due (and fits),
    /// then positions round-robin, of the drives that can be read.
    fn reads(&mut self, written: usize, now: u64) -> Vec<BusRead> {
        let mut reads = Vec::new();
        if let Some((i, r)) = self.watch.due(now)
            && self.plan.budget().status_fits(written)
        {
            if self.links[i].reads_status() {
                reads.push(BusRead::Status(i, r));
            } else {
                self.watch.done(now);
            }
        }
        let status = !reads.is_empty();
        reads.extend(
            self.plan
                .reads(written, status)
                .into_iter()
                .map(BusRead::Position),
        );
        reads
    }

    /// A query went unanswered: the drive may have missed its target too, and no other drive is queried
    /// until its reply has come or cannot come any more.
    fn reply_lost(&mut self, read: BusRead) {
        if let BusRead::Position(i) = read {
            self.plan.resend(i);
        }
        let window =
            (10 * self.reply_timeout_ns).clamp(LATE_REPLY_WINDOW_NS, 10 * LATE_REPLY_WINDOW_NS);
        self.reply_outstanding_until = Some(now_ns() + window);
    }

    fn status_query(&self, i: usize, r: Register) -> Command {
        let cmd = match r {
            Register::Ost => Cmd::Ost,
            Register::Cst => Cmd::Cst,
            Register::Tpos => Cmd::Tpos,
        };
        Command::to(self.plan.joints()[i].address, cmd)
    }

    /// Reads drive `i`'s status register `r` and acts on it; `false` if it did not answer (`NO_REPLY`, which
    /// only a position read clears: it says whether the joint's angle is being read).
    fn read_status(&mut self, i: usize, r: Register) -> Result<bool, DriverError> {
        let c = self.status_query(i, r);
        self.flush_input()?;
        self.write(&c.to_bytes())?;
        let reply = self.await_value(now_ns() + self.reply_timeout_ns)?;
        match reply {
            Awaited::Value(v) if r == Register::Tpos => self.target_read(i, v),
            Awaited::Value(v) => match self.watch.reading(i, r, v) {
                Some(f) => self.found(i, f),
                None => self.histories[i].confirmed(now_ns()),
            },
            Awaited::Overheated => self.overheated(i),
            Awaited::Nothing => {
                self.stats.no_reply += 1;
                self.state[i].status |= joint_status::NO_REPLY;
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Drive `i`'s `TPOS` read `counts`: a target it was sent and does not have was lost on the line (in
    /// answer mode 0 nothing else says so), and goes out again with the next command.
    fn target_read(&mut self, i: usize, counts: i64) {
        let Some(sent) = self.plan.last_sent(i) else {
            return;
        };
        if i64::from(sent) == counts {
            return;
        }
        self.stats.targets_lost += 1;
        self.plan.resend(i);
        if let Some(n) = self.target_log.hit(now_ns()) {
            let (address, joint) = self.node(i);
            tracing::warn!(
                address,
                joint,
                sent,
                has = counts,
                since_last_log = n,
                "drive did not take its last target: sending it again"
            );
        }
    }

    /// A drive answered a query with its overtemperature error.
    fn overheated(&mut self, i: usize) {
        self.stats.faults += 1;
        self.watch.overheated(i);
        self.found(
            i,
            Finding::Condition(Condition {
                overtemperature: true,
                current_limit: false,
            }),
        );
    }

    /// Reads drive `i`'s position into its state; `false` if it did not answer. The drive cannot parse the
    /// query before `parsed_ns` at the earliest (it reads the cycle's commands ahead of it first).
    fn read_position(&mut self, i: usize, parsed_ns: u64) -> Result<bool, DriverError> {
        let j = &self.plan.joints()[i];
        let c = Command::to(j.address, Cmd::Pos);
        self.flush_input()?;
        self.write(&c.to_bytes())?;
        // The drive reads its encoder as it parses the query, right after the query's last byte.
        let queried_ns = now_ns().max(parsed_ns);
        let reply = self.await_value(queried_ns + self.reply_timeout_ns)?;
        let round_trip_ns = now_ns().saturating_sub(queried_ns) as f64;
        // Timed if it came about as fast as reads usually do here (`read_ns`, at least the wire time).
        let budget = self.plan.budget();
        let usual_ns = self.read_ns.max(budget.wire_ns(budget.worst_read_bytes));
        let timed = round_trip_ns <= 2.0 * usual_ns + REPLY_TURNAROUND_NS;
        let j = &self.plan.joints()[i];
        let s = &mut self.state[i];
        if let Awaited::Value(v) = reply
            && self.histories[i].read(v, queried_ns)
        {
            self.watch.suspect(i, queried_ns);
        }
        match reply {
            Awaited::Value(v) if timed => {
                s.angle = j.angle(v);
                s.read_ns = queried_ns;
                s.status |= joint_status::FRESH;
                s.status &= !joint_status::NO_REPLY;
            }
            Awaited::Value(_) => {
                // Held up on the way (the kernel's tty worker on a busy host, a stalled adapter): when the
                // drive read it is unknown, and a consumer that matches it with camera frames needs to know.
                s.status &= !joint_status::NO_REPLY;
                self.stats.untimed_reads += 1;
            }
            Awaited::Overheated => {
                s.status &= !joint_status::NO_REPLY;
                self.overheated(i);
            }
            Awaited::Nothing => {
                self.stats.no_reply += 1;
                s.status |= joint_status::NO_REPLY;
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Every configured joint's state, by joint index (joints with no drive stay zero).
    pub fn joint_states(&self) -> [JointState; JOINTS] {
        let mut out = [JointState::default(); JOINTS];
        for (j, s) in self.plan.joints().iter().zip(&self.state) {
            out[j.joint] = *s;
        }
        out
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), DriverError> {
        self.port.write_all(bytes)?;
        self.port.flush()?;
        self.stats.tx_bytes += bytes.len() as u64;
        Ok(())
    }

    /// Whether a timed-out query's reply may still arrive; bytes that came meanwhile are that reply.
    fn late_reply_may_come(&mut self) -> Result<bool, DriverError> {
        let Some(until) = self.reply_outstanding_until else {
            return Ok(false);
        };
        if self.port.bytes_to_read()? > 0 || now_ns() >= until {
            self.flush_input()?;
            self.reply_outstanding_until = None;
            return Ok(false);
        }
        Ok(true)
    }

    /// Drops input nobody asked for (late replies, line noise) and any partial reply line.
    fn flush_input(&mut self) -> Result<(), DriverError> {
        let pending = self.port.bytes_to_read()?;
        if pending > 0 {
            self.port.clear(ClearBuffer::Input)?;
            self.stats.late_bytes += u64::from(pending);
            self.stats.rx_bytes += u64::from(pending);
        }
        self.parser.reset();
        Ok(())
    }

    /// The first reply to arrive before `deadline_ns`, if any.
    fn await_reply(&mut self, deadline_ns: u64) -> Result<Option<Reply>, DriverError> {
        self.await_reply_where(deadline_ns, |_| true)
    }

    /// The value a query is answered with before `deadline_ns`, passing over (and counting as unexpected)
    /// any other line before it. A drive answers in order, and one that a reset left with confirmations on
    /// answers the cycle's commands (`OK`, `Command not available`) ahead of a query: taken for the answer,
    /// they would shift every later answer onto the wrong drive. An overtemperature refusal with no value
    /// after it is the drive's answer.
    fn await_value(&mut self, deadline_ns: u64) -> Result<Awaited, DriverError> {
        let (mut passed, mut overheated) = (0, false);
        let reply = self.await_reply_where(deadline_ns, |r| {
            let value = matches!(r, Reply::Value(_));
            if !value {
                passed += 1;
                overheated |= *r == Reply::Error(DriveError::Overtemperature);
            }
            value
        })?;
        self.stats.unexpected += passed;
        Ok(match reply {
            Some(Reply::Value(v)) => Awaited::Value(v),
            _ if overheated => Awaited::Overheated,
            _ => Awaited::Nothing,
        })
    }

    /// The first reply that `wanted` accepts to arrive before `deadline_ns`, if any. Replies it passes
    /// over before that one are dropped; any after it in the same read count as unexpected.
    fn await_reply_where(
        &mut self,
        deadline_ns: u64,
        mut wanted: impl FnMut(&Reply) -> bool,
    ) -> Result<Option<Reply>, DriverError> {
        let mut buf = [0u8; POLL_CHUNK];
        loop {
            let now = now_ns();
            if now >= deadline_ns {
                return Ok(None);
            }
            self.port
                .set_timeout(Duration::from_nanos(deadline_ns - now))?;
            let n = match self.port.read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == ErrorKind::TimedOut => return Ok(None),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            };
            self.stats.rx_bytes += n as u64;
            let mut first = None;
            let mut extra = 0;
            self.parser.push(&buf[..n], |r| {
                if first.is_some() {
                    extra += 1;
                } else if wanted(&r) {
                    first = Some(r);
                }
            });
            self.stats.unexpected += extra;
            if first.is_some() {
                return Ok(first);
            }
        }
    }
}
