//! Identifying and setting up the drives. At start every node is identified (`VER`, `GTYP`) before any is
//! touched; then each is set up in turn: confirmations on, speed and ramps, its reference (the counter as
//! it stands, a value set with `HO`, or the homing sequence), its limits, enabled holding where it is (inside
//! the limits), its target read back, confirmations off. A drive that was reset or has cooled down is set
//! up the same way while the bus runs (`links`).

use super::links::Link;
use super::{Driver, DriverError};
use crate::codec::{Cmd, Command, Reply, cst, home_input};
use crate::config::Home;
use crate::history::ReadHistory;
use gaze_common::clock::now_ns;
use gaze_common::msg::{JointState, joint_status};

/// How long a set-up query may take before the drive counts as absent.
const SETUP_REPLY_TIMEOUT_NS: u64 = 1_000_000_000;
/// How long a homing sequence may take.
const HOMING_TIMEOUT_S: u64 = 30;

/// How a drive's counter is tied to its joint's angle when it is set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Reference {
    /// As it stands: method `current` at start, or a drive referenced before and not reset since.
    Keep,
    /// The joint is at these counts (method `current` after a reset).
    Set(i32),
    /// By the homing sequence (methods `limit`, `index`).
    Home,
}

/// Whether a set-up is done, or waits for the end of its homing sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Begun {
    Done,
    Homing,
}

impl Driver {
    /// Identifies every node, then sets each up in the order of the configuration, homing those whose
    /// method says so unless they were referenced since their power-up. A node that is missing, of another
    /// type, or refuses a step stops it with an error naming the node.
    pub fn init(&mut self) -> Result<(), DriverError> {
        for i in 0..self.links.len() {
            self.identify(i)?;
        }
        for i in 0..self.links.len() {
            let how = self.reference_at_start(i)?;
            if self.begin_setup(i, how)? == Begun::Homing {
                self.await_homing(i)?;
            }
        }
        self.flush_input()
    }

    /// `VER` must answer, and `GTYP` with the configured drive type.
    fn identify(&mut self, i: usize) -> Result<(), DriverError> {
        let (address, joint) = self.node(i);
        let ver = Command::to(address, Cmd::Ver);
        let version = match self.query(i, ver)? {
            r @ (Reply::Text(_) | Reply::Value(_)) => r.text(),
            other => return Err(self.unexpected(i, ver, other)),
        };
        let found = self.query(i, Command::to(address, Cmd::Gtyp))?.text();
        if found.trim() != self.drive_type.trim() {
            return Err(DriverError::WrongType {
                address,
                joint,
                found,
                expected: self.drive_type.clone(),
            });
        }
        tracing::info!(address, joint, drive = found, version, "drive identified");
        Ok(())
    }

    /// How drive `i` is referenced at start. A drive that is enabled with its limits active was set up
    /// since its power-up (a reset loses both), so the reference made then still holds: it is not homed
    /// again.
    fn reference_at_start(&mut self, i: usize) -> Result<Reference, DriverError> {
        if self.homing[i].method == Home::Current {
            return Ok(Reference::Keep);
        }
        let (address, joint) = self.node(i);
        let c = self.expect_value(i, Command::to(address, Cmd::Cst))?;
        if c & cst::POWER != 0 && c & cst::LIMITS != 0 {
            tracing::info!(
                address,
                joint,
                "drive was referenced since its power-up: keeping that"
            );
            return Ok(Reference::Keep);
        }
        Ok(Reference::Home)
    }

    /// Sets drive `i` up, referenced `how`; a homing sequence is started and left running.
    pub(super) fn begin_setup(&mut self, i: usize, how: Reference) -> Result<Begun, DriverError> {
        let (address, _) = self.node(i);
        let node = |cmd| Command::to(address, cmd);
        // Whether a drive confirms the command that turns confirmations on is not documented: accept either,
        // however late it comes (`sync`); the `OK`s below prove the drive is there.
        self.flush_input()?;
        self.write(&node(Cmd::Answ(2)).to_bytes())?;
        self.sync(i, node(Cmd::Pos))?;
        let (speed, accel) = self.profiles[i];
        for cmd in [Cmd::Sp(speed), Cmd::Ac(accel), Cmd::Dec(accel)] {
            self.expect_ok(i, node(cmd))?;
        }
        match how {
            Reference::Keep => {}
            // The old limits are in the old frame: off until they are set in the new one.
            Reference::Set(counts) => {
                for cmd in [Cmd::Apl(false), Cmd::Ho(Some(counts))] {
                    self.expect_ok(i, node(cmd))?;
                }
            }
            Reference::Home => {
                let mask = match self.homing[i].method {
                    Home::Limit => home_input::LIMIT_SWITCH,
                    Home::Index => home_input::INDEX,
                    Home::Current => 0,
                };
                for cmd in [Cmd::Apl(false), Cmd::Hl(mask), Cmd::En, Cmd::GoHoSeq] {
                    self.expect_ok(i, node(cmd))?;
                }
                self.links[i] = Link::Homing {
                    until_ns: now_ns() + HOMING_TIMEOUT_S * 1_000_000_000,
                };
                return Ok(Begun::Homing);
            }
        }
        self.finish_setup(i, false)?;
        Ok(Begun::Done)
    }

    /// At start: waits for drive `i`'s homing sequence to end (its `p`), then finishes its set-up.
    fn await_homing(&mut self, i: usize) -> Result<(), DriverError> {
        let Link::Homing { until_ns } = self.links[i] else {
            return Ok(());
        };
        match self.await_reply_where(until_ns, |r| *r == Reply::Notify(b'p'))? {
            Some(_) => self.finish_setup(i, true),
            None => {
                let (address, joint) = self.node(i);
                Err(DriverError::HomingTimeout {
                    address,
                    joint,
                    seconds: HOMING_TIMEOUT_S,
                })
            }
        }
    }

    /// While the bus runs: whether the homing drive's `p` has come (without waiting for it).
    pub(super) fn homing_ended(&mut self) -> Result<bool, DriverError> {
        if self.port.bytes_to_read()? == 0 {
            return Ok(false);
        }
        let p = self.await_reply_where(now_ns() + 1_000_000, |r| *r == Reply::Notify(b'p'))?;
        Ok(p.is_some())
    }

    /// The rest of drive `i`'s set-up. After homing, the counter reads 0 at the reference point (the
    /// switch or the index) and the drive has stopped a little past it: `HO` puts the counter in the
    /// joint's frame. Then the limits, enabled holding the current position (or the nearest limit: the
    /// only move), the hold target read back, confirmations off; from then on it may move.
    pub(super) fn finish_setup(&mut self, i: usize, homed: bool) -> Result<(), DriverError> {
        let j = self.plan.joints()[i].clone();
        let node = |cmd| Command::to(j.address, cmd);
        if homed {
            let past = self.expect_value(i, node(Cmd::Pos))?;
            let at = past + i64::from(self.homing[i].home_counts);
            let at = at.clamp(i32::MIN.into(), i32::MAX.into()) as i32;
            self.expect_ok(i, node(Cmd::Ho(Some(at))))?;
        }
        // The configuration guarantees a lower limit below 0 and an upper above: `LL` takes its sign to
        // choose which one it sets.
        for cmd in [Cmd::Ll(j.max_counts), Cmd::Ll(j.min_counts), Cmd::Apl(true)] {
            self.expect_ok(i, node(cmd))?;
        }
        let pos = self.expect_value(i, node(Cmd::Pos))?;
        let hold = pos.clamp(j.min_counts.into(), j.max_counts.into()) as i32;
        // Enabling holds the current position; the move is only to come inside the limits if it was outside.
        for cmd in [Cmd::En, Cmd::La(hold), Cmd::M] {
            self.expect_ok(i, node(cmd))?;
        }
        let taken = self.expect_value(i, node(Cmd::Tpos))?;
        if taken != i64::from(hold) {
            return Err(DriverError::TargetNotTaken {
                address: j.address,
                joint: j.joint,
                sent: hold,
                read: taken,
            });
        }
        // Answer mode 0: the drive may or may not confirm this last command; either is fine, and no reply
        // is left on its way when the next node's set-up, or the next cycle, begins.
        self.write(&node(Cmd::Answ(0)).to_bytes())?;
        self.sync(i, node(Cmd::Pos))?;
        self.plan.assume_sent(i, hold);
        self.histories[i] = ReadHistory::new(pos, now_ns());
        self.state[i] = JointState {
            angle: j.angle(pos),
            target: j.angle(hold.into()),
            read_ns: now_ns(),
            status: joint_status::ENABLED | joint_status::FRESH,
            _pad: 0,
        };
        self.watch.forget(i);
        self.ready(i);
        Ok(())
    }

    /// Sends the value query `c` and waits for its value, passing over any `OK` before it: that confirmed
    /// an earlier command that may or may not be confirmed (`ANSW`), and a confirmation can come later than
    /// any timeout short enough to wait out on every start (a busy host, or a busy emulator). A query is
    /// never answered `OK`, and a drive answers in order, so after the value no reply is outstanding.
    fn sync(&mut self, i: usize, c: Command) -> Result<i64, DriverError> {
        self.write(&c.to_bytes())?;
        let deadline = now_ns() + self.reply_timeout_ns.max(SETUP_REPLY_TIMEOUT_NS);
        match self.await_reply_where(deadline, |r| *r != Reply::Ok)? {
            Some(Reply::Value(v)) => Ok(v),
            Some(other) => Err(self.unexpected(i, c, other)),
            None => Err(self.no_answer(i, c)),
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

    /// A set-up query: not time-critical, so it waits long enough for a busy host.
    fn query(&mut self, i: usize, c: Command) -> Result<Reply, DriverError> {
        self.flush_input()?;
        self.write(&c.to_bytes())?;
        let timeout = self.reply_timeout_ns.max(SETUP_REPLY_TIMEOUT_NS);
        self.await_reply(now_ns() + timeout)?
            .ok_or_else(|| self.no_answer(i, c))
    }

    fn no_answer(&self, i: usize, c: Command) -> DriverError {
        let (address, joint) = self.node(i);
        DriverError::NoAnswer {
            address,
            joint,
            command: c.to_string(),
        }
    }

    fn unexpected(&self, i: usize, c: Command, reply: Reply) -> DriverError {
        let (address, joint) = self.node(i);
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
}
