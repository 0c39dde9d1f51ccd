//! `gaze-motor --safe-state hold|disable`: one pass over the bus that leaves every configured drive in the
//! safe state, each confirmed by a query, then exits (0: every drive confirmed). The supervisor runs it
//! when the critical path has failed, after it has stopped the motor service, so the bus is its own.
//!
//! - `hold`: a drive whose power stage is on (`CST`) gets its own position as target (`POS`, then `LA` and
//!   `M`), which ends any move in progress where the shaft stands; `TPOS` confirms it. A drive that is off
//!   (reset, or never set up) is left off: nothing is enabled in a safe state.
//! - `disable`: `DI`, then `CST` must show the power stage off. The joints are free.
//!
//! A drive that answers with its overtemperature refusal has disabled itself, which is safe either way.
//! Nothing is homed, referenced or set up here, and no drive moves but to stop.

use crate::codec::{Cmd, Command, DriveError, Reply, ReplyParser, cst};
use crate::config::MotorConfig;
use serialport::{ClearBuffer, SerialPort};
use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

/// What the drives are left doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SafeState {
    Hold,
    Disable,
}

/// How one drive was left.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Left {
    /// Holding this position, counts.
    Holding(i64),
    /// Power stage off.
    Disabled,
    /// It refused with its overtemperature error: it has disabled itself.
    Overheated,
}

/// What a query brought.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    Value(i64),
    Overheated,
    Nothing,
}

/// The line as the safe state uses it: commands whose confirmation nobody waits for, and queries.
pub trait Line {
    fn send(&mut self, c: Command) -> std::io::Result<()>;
    /// The first value answered to `c` in time, passing over any other line (a confirmation of an earlier
    /// command); an overtemperature refusal with no value after it is the drive's answer.
    fn query(&mut self, c: Command) -> std::io::Result<Answer>;
}

/// Puts the drive at `address` in `state`. Err: why it is not confirmed.
pub fn make_safe(line: &mut impl Line, address: u8, state: SafeState) -> Result<Left, String> {
    let node = |cmd| Command::to(address, cmd);
    let send = |line: &mut dyn Line, c: Command| line.send(c).map_err(|e| format!("`{c}`: {e}"));
    match state {
        SafeState::Disable => {
            send(line, node(Cmd::Di))?;
            match value(line, node(Cmd::Cst))? {
                Ok(c) if c & cst::POWER == 0 => Ok(Left::Disabled),
                Ok(c) => Err(format!("power stage still on after `DI` (CST {c:#x})")),
                Err(left) => Ok(left),
            }
        }
        SafeState::Hold => {
            match value(line, node(Cmd::Cst))? {
                Ok(c) if c & cst::POWER == 0 => return Ok(Left::Disabled),
                Ok(_) => {}
                Err(left) => return Ok(left),
            }
            let pos = match value(line, node(Cmd::Pos))? {
                Ok(p) => p,
                Err(left) => return Ok(left),
            };
            let target = i32::try_from(pos).map_err(|_| format!("position {pos} out of range"))?;
            send(line, node(Cmd::La(target)))?;
            send(line, node(Cmd::M))?;
            match value(line, node(Cmd::Tpos))? {
                Ok(t) if t == pos => Ok(Left::Holding(pos)),
                Ok(t) => Err(format!("took target {t}, not its position {pos}")),
                Err(left) => Ok(left),
            }
        }
    }
}

/// The value answered to the query `c`; Ok(Err(left)) when the answer settles how the drive is left (it
/// has disabled itself); Err when it does not answer.
fn value(line: &mut dyn Line, c: Command) -> Result<Result<i64, Left>, String> {
    match line.query(c).map_err(|e| format!("`{c}`: {e}"))? {
        Answer::Value(v) => Ok(Ok(v)),
        Answer::Overheated => Ok(Err(Left::Overheated)),
        Answer::Nothing => Err(format!("no answer to `{c}`")),
    }
}

/// How long a drive may take to answer a query here: the bus is quiet, so as long as a set-up's.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);

/// The serial port as a [`Line`].
pub struct SerialLine {
    port: Box<dyn SerialPort>,
    parser: ReplyParser,
}

impl SerialLine {
    pub fn open(cfg: &MotorConfig) -> Result<Self, serialport::Error> {
        let mut port = serialport::new(cfg.port.to_string_lossy(), cfg.baud)
            .timeout(REPLY_TIMEOUT)
            .open()?;
        // A motor service killed mid-write may have left a command half-written on the drives' input: a
        // CR ends it (and an empty line is no command), so that it cannot swallow the first query.
        port.write_all(b"\r")?;
        port.flush()?;
        Ok(Self {
            port,
            parser: ReplyParser::new(),
        })
    }
}

impl Line for SerialLine {
    fn send(&mut self, c: Command) -> std::io::Result<()> {
        self.port.write_all(&c.to_bytes())?;
        self.port.flush()
    }

    fn query(&mut self, c: Command) -> std::io::Result<Answer> {
        // Input nobody asked for (a late reply, a confirmation) cannot answer this query.
        self.port.clear(ClearBuffer::Input)?;
        self.parser.reset();
        self.send(c)?;
        let deadline = Instant::now() + REPLY_TIMEOUT;
        let mut overheated = false;
        let mut buf = [0u8; 64];
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            self.port.set_timeout(left)?;
            let n = match self.port.read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == ErrorKind::TimedOut => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            let mut value = None;
            self.parser.push(&buf[..n], |r| match r {
                Reply::Value(v) => value = value.or(Some(v)),
                Reply::Error(DriveError::Overtemperature) => overheated = true,
                _ => {}
            });
            if let Some(v) = value {
                return Ok(Answer::Value(v));
            }
        }
        Ok(if overheated {
            Answer::Overheated
        } else {
            Answer::Nothing
        })
    }
}

/// Every configured drive, in the order of the configuration; each is logged. Err names every drive that
/// is not confirmed.
pub fn run(cfg: &MotorConfig, state: SafeState) -> anyhow::Result<()> {
    let mut line = SerialLine::open(cfg)
        .map_err(|e| anyhow::anyhow!("cannot open serial port {}: {e}", cfg.port.display()))?;
    let mut failed = Vec::new();
    for n in &cfg.nodes {
        // Once more if it is not confirmed: each step is harmless to repeat, and a query can be lost.
        let left = make_safe(&mut line, n.address, state)
            .or_else(|_| make_safe(&mut line, n.address, state));
        match left {
            Ok(left) => tracing::warn!(node = n.address, joint = n.joint, ?left, "safe state"),
            Err(why) => {
                tracing::error!(
                    node = n.address,
                    joint = n.joint,
                    "safe state NOT confirmed: {why}"
                );
                failed.push(format!("node {} (joint {}): {why}", n.address, n.joint));
            }
        }
    }
    if !failed.is_empty() {
        anyhow::bail!("safe state {state:?} not confirmed: {}", failed.join("; "));
    }
    tracing::warn!(
        drives = cfg.nodes.len(),
        ?state,
        "safe state confirmed by every drive"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// Answers queries from a script and records every command.
    #[derive(Default)]
    struct Script {
        answers: VecDeque<Answer>,
        sent: Vec<String>,
    }

    impl Script {
        fn new(answers: &[Answer]) -> Self {
            Self {
                answers: answers.iter().copied().collect(),
                sent: Vec::new(),
            }
        }
    }

    impl Line for Script {
        fn send(&mut self, c: Command) -> std::io::Result<()> {
            self.sent.push(c.to_string());
            Ok(())
        }
        fn query(&mut self, c: Command) -> std::io::Result<Answer> {
            self.sent.push(c.to_string());
            Ok(self.answers.pop_front().unwrap_or(Answer::Nothing))
        }
    }

    const ON: i64 = cst::POWER | cst::LIMITS;

    #[test]
    fn hold_loads_the_position_as_target_and_reads_it_back() {
        let mut l = Script::new(&[
            Answer::Value(ON),
            Answer::Value(-1234),
            Answer::Value(-1234),
        ]);
        assert_eq!(
            make_safe(&mut l, 4, SafeState::Hold),
            Ok(Left::Holding(-1234))
        );
        assert_eq!(l.sent, ["4CST", "4POS", "4LA-1234", "4M", "4TPOS"]);
        let mut l = Script::new(&[Answer::Value(ON), Answer::Value(10), Answer::Value(99)]);
        assert_eq!(
            make_safe(&mut l, 4, SafeState::Hold),
            Err("took target 99, not its position 10".into())
        );
    }

    #[test]
    fn hold_leaves_a_drive_that_is_off_off_and_an_overheated_one_alone() {
        let mut l = Script::new(&[Answer::Value(cst::LIMITS)]);
        assert_eq!(make_safe(&mut l, 2, SafeState::Hold), Ok(Left::Disabled));
        assert_eq!(l.sent, ["2CST"], "nothing enabled, nothing moved");
        let mut l = Script::new(&[Answer::Value(ON), Answer::Overheated]);
        assert_eq!(make_safe(&mut l, 2, SafeState::Hold), Ok(Left::Overheated));
        assert_eq!(l.sent, ["2CST", "2POS"]);
    }

    #[test]
    fn disable_is_confirmed_by_the_power_bit() {
        let mut l = Script::new(&[Answer::Value(cst::LIMITS)]);
        assert_eq!(make_safe(&mut l, 9, SafeState::Disable), Ok(Left::Disabled));
        assert_eq!(l.sent, ["9DI", "9CST"]);
        let mut l = Script::new(&[Answer::Value(ON)]);
        let why = make_safe(&mut l, 9, SafeState::Disable).unwrap_err();
        assert_eq!(why, "power stage still on after `DI` (CST 0x2400)");
    }

    #[test]
    fn a_drive_that_does_not_answer_is_not_confirmed() {
        for state in [SafeState::Hold, SafeState::Disable] {
            let mut l = Script::new(&[]);
            assert_eq!(
                make_safe(&mut l, 3, state),
                Err("no answer to `3CST`".into())
            );
        }
        let mut l = Script::new(&[Answer::Value(ON), Answer::Value(5)]);
        assert_eq!(
            make_safe(&mut l, 3, SafeState::Hold),
            Err("no answer to `3TPOS`".into())
        );
    }
}
