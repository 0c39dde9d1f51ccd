//! The serial side of the bus: initialises the drives and runs one cycle per command (targets, broadcast
//! start, round-robin position reads). This is the IO layer; what to send comes from `plan`.
//!
//! Replies carry no node number, so there is never more than one query outstanding, and input left over
//! from a late reply is flushed (and counted) before the next query so it cannot answer the wrong one.

use crate::budget::BusBudget;
use crate::codec::{Cmd, Command, DriveError, Reply, ReplyParser};
use crate::config::MotorConfig;
use crate::plan::{BusPlan, NonFinite};

/// Why a cycle wrote nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refused {
    #[error(transparent)]
    NonFinite(#[from] NonFinite),
    #[error("the command went stale before its bytes could be written")]
    Stale,
}
use gaze_common::clock::now_ns;
use gaze_common::msg::{JOINTS, JointState, joint_status};
use serialport::{ClearBuffer, SerialPort};
use std::io::{ErrorKind, Read, Write};
use std::time::Duration;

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
}

/// What the driver counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriverStats {
    pub tx_bytes: u64,
    pub rx_bytes: u64,
    /// Input that arrived when no query was outstanding (late replies), flushed.
    pub late_bytes: u64,
    pub no_reply: u64,
    pub faults: u64,
    /// Replies of the wrong kind (e.g. `OK` to a query).
    pub unexpected: u64,
    /// Positions that came back too late to say when they were read (not used).
    pub untimed_reads: u64,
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
    /// Every byte written in the cycle: the command and the position queries.
    pub tx_bytes: usize,
    pub rx_bytes: usize,
    pub targets_sent: usize,
    pub clamped: usize,
    pub reads: usize,
}

/// A position reply may take twice as long as reads usually take, and this much more, and still be timed by
/// its query; a reply held up longer (a stalled host or adapter) is not used.
const REPLY_TURNAROUND_NS: f64 = 3e6;

pub struct Driver {
    port: Box<dyn SerialPort>,
    parser: ReplyParser,
    plan: BusPlan,
    reply_timeout_ns: u64,
    /// Per drive (plan order): `SP` and `AC`/`DEC`.
    profiles: Vec<(u32, u32)>,
    /// Per drive (plan order): the state published in `MotorState`.
    state: Vec<JointState>,
    stats: DriverStats,
    /// How long a position read takes here, query to reply, ns (a running average: the wire time plus the
    /// turnaround of host and drive), so the reads stop before they overrun the cycle.
    read_ns: f64,
    /// A query timed out and its reply may still come until then (ns): no other drive is queried meanwhile,
    /// since a reply names no drive and would be taken for the next one's.
    reply_outstanding_until: Option<u64>,
}

/// How long a reply that missed its timeout may still be on its way (a stalled host or adapter), at least:
/// ten reply timeouts if that is longer, up to ten times this. Reads pause that long when a drive does not answer at all, so it is
/// kept to a few cycles.
const LATE_REPLY_WINDOW_NS: u64 = 100_000_000;

const POLL_CHUNK: usize = 64;
/// How long an initialisation query may take before the drive counts as absent.
const INIT_REPLY_TIMEOUT_NS: u64 = 1_000_000_000;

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
        let state = vec![JointState::default(); plan.joints().len()];
        Self {
            port,
            parser: ReplyParser::new(),
            plan,
            reply_timeout_ns: cfg.reply_timeout_ns(),
            profiles: cfg
                .nodes
                .iter()
                .map(|n| (n.speed_rpm, n.accel_rev_s2))
                .collect(),
            state,
            stats: DriverStats::default(),
            read_ns: budget.wire_ns(budget.worst_read_bytes),
            reply_outstanding_until: None,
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

    /// Every node: confirmations on while configuring (each command must answer `OK`), speed, ramps and
    /// limits, hold the current position, enable, then confirmations off for the cycles (a broadcast `M`
    /// would otherwise make every drive answer at once).
    pub fn init(&mut self) -> Result<(), DriverError> {
        for i in 0..self.plan.joints().len() {
            self.init_node(i)?;
        }
        self.flush_input()?;
        Ok(())
    }

    fn init_node(&mut self, i: usize) -> Result<(), DriverError> {
        let j = self.plan.joints()[i].clone();
        let node = |cmd| Command::to(j.address, cmd);
        // Whether a drive confirms the command that turns confirmations on is not documented: accept either,
        // however late it comes (`sync`); the `OK`s below prove the drive is there.
        self.flush_input()?;
        self.write(&node(Cmd::Answ(2)).to_bytes())?;
        self.sync(i, node(Cmd::Pos))?;
        let (speed, accel) = self.profiles[i];
        let mut setup = vec![Cmd::Sp(speed), Cmd::Ac(accel), Cmd::Dec(accel)];
        // `LL` takes the sign to choose the limit, so only a positive upper and a negative lower can be set.
        if j.max_counts > 0 {
            setup.push(Cmd::Ll(j.max_counts));
        }
        if j.min_counts < 0 {
            setup.push(Cmd::Ll(j.min_counts));
        }
        setup.push(Cmd::Apl(true));
        for cmd in setup {
            self.expect_ok(i, node(cmd))?;
        }
        let pos = self.expect_value(i, node(Cmd::Pos))?;
        let hold = pos.clamp(j.min_counts.into(), j.max_counts.into()) as i32;
        // Enabling holds the current position; the move is only to come inside the limits if it was outside.
        self.expect_ok(i, node(Cmd::En))?;
        self.expect_ok(i, node(Cmd::La(hold)))?;
        self.expect_ok(i, node(Cmd::M))?;
        self.plan.assume_sent(i, hold);
        let now = now_ns();
        self.state[i] = JointState {
            angle: j.angle(pos),
            target: j.angle(hold.into()),
            read_ns: now,
            status: joint_status::ENABLED | joint_status::FRESH,
            _pad: 0,
        };
        // Answer mode 0: the drive may or may not confirm this last command; either is fine, and no reply
        // is left on its way when the next node's set-up, or the first cycle, begins.
        self.write(&node(Cmd::Answ(0)).to_bytes())?;
        self.sync(i, node(Cmd::Pos))?;
        Ok(())
    }

    /// Sends the value query `c` and waits for its value, passing over any `OK` before it: that confirmed
    /// an earlier command that may or may not be confirmed (`ANSW`), and a confirmation can come later than
    /// any timeout short enough to wait out on every start (a busy host, or a busy emulator). A query is
    /// never answered `OK`, and a drive answers in order, so after the value no reply is outstanding.
    fn sync(&mut self, i: usize, c: Command) -> Result<i64, DriverError> {
        self.write(&c.to_bytes())?;
        let deadline = now_ns() + self.reply_timeout_ns.max(INIT_REPLY_TIMEOUT_NS);
        match self.await_reply_where(deadline, |r| *r != Reply::Ok)? {
            Some(Reply::Value(v)) => Ok(v),
            Some(other) => Err(self.unexpected(i, c, other)),
            None => Err(DriverError::NoAnswer {
                address: self.plan.joints()[i].address,
                joint: self.plan.joints()[i].joint,
                command: c.to_string(),
            }),
        }
    }

    fn expect_ok(&mut self, i: usize, c: Command) -> Result<(), DriverError> {
        match self.query(i, c)? {
            Reply::Ok => Ok(()),
            other => Err(self.unexpected(i, c, other)),
        }
    }

    fn expect_value(&mut self, i: usize, c: Command) -> Result<i64, DriverError> {
        match self.query(i, c)? {
            Reply::Value(v) => Ok(v),
            other => Err(self.unexpected(i, c, other)),
        }
    }

    /// An initialisation query: not time-critical, so it waits long enough for a busy host.
    fn query(&mut self, i: usize, c: Command) -> Result<Reply, DriverError> {
        self.flush_input()?;
        self.write(&c.to_bytes())?;
        let timeout = self.reply_timeout_ns.max(INIT_REPLY_TIMEOUT_NS);
        self.await_reply(now_ns() + timeout)?
            .ok_or_else(|| DriverError::NoAnswer {
                address: self.plan.joints()[i].address,
                joint: self.plan.joints()[i].joint,
                command: c.to_string(),
            })
    }

    fn unexpected(&self, i: usize, c: Command, reply: Reply) -> DriverError {
        let (address, joint) = (self.plan.joints()[i].address, self.plan.joints()[i].joint);
        let command = c.to_string();
        match reply {
            Reply::Error(error) => DriverError::Refused {
                address,
                joint,
                command,
                error,
            },
            reply => DriverError::Unexpected {
                address,
                joint,
                command,
                reply,
            },
        }
    }

    /// One control cycle: the changed targets and a broadcast start, then position reads round-robin while
    /// the cycle's time budget lasts and `newer_command()` says no new command is waiting (reads must never
    /// delay a command). A non-finite target refuses the whole cycle before any byte is written, and so
    /// does a clock past `fresh_until_ns` just before the write: the caller's verdict on the command's age
    /// came earlier, and a preemption since may have made it stale.
    pub fn cycle(
        &mut self,
        targets: &[Option<f64>; JOINTS],
        fresh_until_ns: u64,
        mut newer_command: impl FnMut() -> bool,
    ) -> Result<Result<CycleReport, Refused>, DriverError> {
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
        let budget = *self.plan.budget();
        let wire_ns = budget.wire_ns(budget.worst_read_bytes);
        let reads = if self.late_reply_may_come()? {
            Vec::new()
        } else {
            self.plan.reads(cycle.bytes.len())
        };
        // The first query waits behind the commands on the wire (the drive reads them first).
        let commands_ns = budget.wire_ns(cycle.bytes.len());
        for i in reads {
            let t = now_ns();
            let behind_ns = if report.reads == 0 { commands_ns } else { 0.0 };
            let busy_ns = ((t - start_ns) as f64).max(behind_ns);
            if busy_ns + self.read_ns.max(wire_ns) > budget.cycle_ns {
                if report.reads == 0 {
                    // Not one read fits. The estimate moves only when a read is made, so one slow spell (a
                    // loaded host, a late drive) would otherwise forbid every later read for good: in the
                    // cycles it forbids, it forgets, towards the wire time, until a read measures again.
                    self.read_ns = 0.9 * self.read_ns + 0.1 * wire_ns;
                }
                break;
            }
            if newer_command() {
                break;
            }
            report.reads += 1;
            let answered = self.read_position(i, start_ns + behind_ns as u64)?;
            let took_ns = (now_ns() - t) as f64 - behind_ns;
            if answered && took_ns > 0.0 {
                // A timeout says nothing about how long a read usually takes.
                self.read_ns = 0.9 * self.read_ns + 0.1 * took_ns;
            }
            report.tx_bytes += Command::to(self.plan.joints()[i].address, Cmd::Pos)
                .to_bytes()
                .len();
            if !answered {
                // The drive may have missed its target too; a timeout has used the cycle's slack.
                self.plan.resend(i);
                let window = (10 * self.reply_timeout_ns)
                    .clamp(LATE_REPLY_WINDOW_NS, 10 * LATE_REPLY_WINDOW_NS);
                self.reply_outstanding_until = Some(now_ns() + window);
                break;
            }
        }
        self.plan.read_done(report.reads);
        report.rx_bytes = (self.stats.rx_bytes - rx0) as usize;
        report.end_ns = now_ns();
        Ok(Ok(report))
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
        let reply = self.await_reply(queried_ns + self.reply_timeout_ns)?;
        let round_trip_ns = now_ns().saturating_sub(queried_ns) as f64;
        // Timed if it came about as fast as reads usually do here (`read_ns`, at least the wire time).
        let budget = self.plan.budget();
        let usual_ns = self.read_ns.max(budget.wire_ns(budget.worst_read_bytes));
        let timed = round_trip_ns <= 2.0 * usual_ns + REPLY_TURNAROUND_NS;
        let j = &self.plan.joints()[i];
        let s = &mut self.state[i];
        match reply {
            Some(Reply::Value(v)) if timed => {
                s.angle = j.angle(v);
                s.read_ns = queried_ns;
                s.status |= joint_status::FRESH;
                s.status &= !joint_status::NO_REPLY;
            }
            Some(Reply::Value(_)) => {
                // Held up on the way (the kernel's tty worker on a busy host, a stalled adapter): when the
                // drive read it is unknown, and a consumer that matches it with camera frames needs to know.
                s.status &= !joint_status::NO_REPLY;
                self.stats.untimed_reads += 1;
            }
            Some(Reply::Error(DriveError::Overtemperature)) => {
                if s.status & joint_status::FAULT == 0 {
                    tracing::error!(
                        address = j.address,
                        joint = j.joint,
                        "drive reports overtemperature and is disabled"
                    );
                }
                s.status |= joint_status::FAULT;
                s.status &= !(joint_status::ENABLED | joint_status::NO_REPLY);
                self.stats.faults += 1;
            }
            Some(_) => {
                self.stats.unexpected += 1;
                s.status |= joint_status::NO_REPLY;
            }
            None => {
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

    /// Drops input nobody asked for (late replies, line noise) and any partial reply line.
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

    /// The first reply that `wanted` accepts to arrive before `deadline_ns`, if any. Replies it passes
    /// over before that one are dropped; any after it in the same read count as unexpected.
    fn await_reply_where(
        &mut self,
        deadline_ns: u64,
        wanted: impl Fn(&Reply) -> bool,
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
