//! The drives on one line, without IO: the host's bytes in, the bytes the drives send back out, the
//! shafts stepped by `advance`. Replies carry no node number, so when more than one drive talks at once
//! (a broadcast query, two asynchronous responses together) the line carries garbage. A drive set to
//! another rate than the host's hears only noise, and what it sends arrives as noise.

use super::drive::{Drive, DriveSnapshot};
use super::protocol::{Answer, LineSplitter, Op, parse};
use super::wiring::EmuConfig;
use gaze_common::msg::JOINTS;

/// Counts of what the bus saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmuStats {
    pub rx_bytes: u64,
    pub tx_bytes: u64,
    pub lines: u64,
    /// Lines that did not parse (answered with the drive's refusal where a drive was addressed).
    pub bad_lines: u64,
    /// Queries for a node nobody has (or a silent one): no answer.
    pub unanswered: u64,
    /// More than one drive talked at once: the answers collided into garbage.
    pub collisions: u64,
    /// Asynchronous responses (`p`, `v`) sent.
    pub notifications: u64,
    /// Status registers queried (`OST`, `CST`, `GST`).
    pub status_queries: u64,
    pub garbage_injected: u64,
    /// Targets lost on their way to a drive (`Fault::LoseTarget`).
    pub targets_lost: u64,
}

/// Faults on demand.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// These bytes go out on the line now (noise, a half reply).
    Garbage(Vec<u8>),
    /// The drive stops answering (it still executes, as a drive with a broken TX line would).
    Silence(u8),
    /// The drive answers again.
    Answer(u8),
    /// The drive overheats: it disables itself and refuses to enable or move; `OST` shows it.
    Overtemperature(u8),
    /// The drive has cooled down (it stays disabled until `EN`).
    Cool(u8),
    /// The next target (`LA`, `LR`) addressed to the drive is lost on its way (a byte garbled on the line:
    /// the drive sees no command, so even in answer mode 2 it says nothing).
    LoseTarget(u8),
    /// The drive's supply drops out and comes back: it forgets its RAM settings and its position.
    PowerCycle(u8),
    /// The drive limits its current; `OST` shows it.
    CurrentLimit(u8),
    /// The current limiting ends.
    CurrentNormal(u8),
}

#[derive(Debug)]
pub struct DriveBus {
    drives: Vec<Drive>,
    splitter: LineSplitter,
    stats: EmuStats,
    /// The rate the host talks at (on a pty, what it set on its end).
    host_baud: u32,
}

impl DriveBus {
    pub fn new(cfg: &EmuConfig) -> Self {
        Self {
            drives: cfg
                .nodes
                .iter()
                .map(|n| Drive::new(n.clone(), cfg.bandwidth_hz, cfg.baud, cfg.answer_mode))
                .collect(),
            splitter: LineSplitter::default(),
            stats: EmuStats::default(),
            host_baud: cfg.baud,
        }
    }

    pub fn stats(&self) -> EmuStats {
        self.stats
    }

    pub(super) fn count_tx(&mut self, bytes: usize) {
        self.stats.tx_bytes += bytes as u64;
    }

    pub(super) fn count_garbage(&mut self) {
        self.stats.garbage_injected += 1;
    }

    /// The host's rate, bit/s: the line's.
    pub fn host_baud(&self) -> u32 {
        self.host_baud
    }

    /// The host set its end to `baud` (a pty shares its termios between the two ends).
    pub fn set_host_baud(&mut self, baud: u32) {
        self.host_baud = baud;
    }

    /// Feeds one byte from the host; appends any answer to `out`.
    pub fn push(&mut self, b: u8, out: &mut Vec<u8>) {
        self.stats.rx_bytes += 1;
        if let Some(line) = self.splitter.push(b) {
            self.line(&line, out);
        }
    }

    fn line(&mut self, line: &[u8], out: &mut Vec<u8>) {
        if line.iter().all(|b| *b == b' ') {
            return;
        }
        self.stats.lines += 1;
        let host_baud = self.host_baud;
        let mut answers = Vec::new();
        match parse(line) {
            Ok(r) => {
                if matches!(r.op, Op::Ost | Op::Cst | Op::Gst) {
                    self.stats.status_queries += 1;
                }
                for d in self
                    .drives
                    .iter_mut()
                    .filter(|d| d.baud() == host_baud && r.node.is_none_or(|n| n == d.address()))
                {
                    if d.lose_target && r.node.is_some() && matches!(r.op, Op::La | Op::Lr) {
                        d.lose_target = false;
                        self.stats.targets_lost += 1;
                        continue;
                    }
                    let a = d.execute(&r);
                    if !d.silent {
                        answers.extend(a);
                    }
                }
                if answers.is_empty() && r.node.is_some() && r.op.is_query() {
                    self.stats.unanswered += 1;
                }
            }
            Err(u) => {
                self.stats.bad_lines += 1;
                // The addressed drive (every drive, without a readable node number) refuses, in answer
                // mode 2 like any confirmation.
                answers.extend(
                    self.drives
                        .iter()
                        .filter(|d| {
                            !d.silent
                                && d.answer_mode() == 2
                                && d.baud() == host_baud
                                && u.node.is_none_or(|n| n == d.address())
                        })
                        .map(|_| Answer::Refusal(u.refusal)),
                );
            }
        }
        self.emit(&answers, out);
    }

    /// One drive's answer goes out as it is; several at once are an unreadable line.
    fn emit(&mut self, answers: &[Answer], out: &mut Vec<u8>) {
        match answers {
            [] => {}
            [a] => a.write(out),
            _ => {
                self.stats.collisions += 1;
                out.extend(std::iter::repeat_n(0xFF, answers.len() * 3));
                out.extend_from_slice(b"\r\n");
            }
        }
    }

    /// Steps every shaft by `dt` s; appends the asynchronous responses that fell due to `out` (as noise
    /// from a drive at another rate than the host's).
    pub fn advance(&mut self, dt: f64, out: &mut Vec<u8>) {
        let host_baud = self.host_baud;
        let mut answers = Vec::new();
        for d in &mut self.drives {
            let due = d.advance(dt);
            if d.silent {
                continue;
            }
            if d.baud() == host_baud {
                answers.extend(due);
            } else {
                out.extend(due.iter().flat_map(|_| [0xFF; 3]));
            }
        }
        self.stats.notifications += answers.len() as u64;
        self.emit(&answers, out);
    }

    /// Applies a fault to its drive (`Garbage` is the line's: see `FaulhaberBus::inject`).
    pub fn inject(&mut self, fault: &Fault) {
        let with = |bus: &mut Self, a: u8, f: &dyn Fn(&mut Drive)| {
            if let Some(d) = bus.drives.iter_mut().find(|d| d.address() == a) {
                f(d);
            }
        };
        match *fault {
            Fault::Garbage(_) => {}
            Fault::Silence(a) => with(self, a, &|d| d.silent = true),
            Fault::Answer(a) => with(self, a, &|d| d.silent = false),
            Fault::Overtemperature(a) => with(self, a, &|d| d.set_overtemperature(true)),
            Fault::Cool(a) => with(self, a, &|d| d.set_overtemperature(false)),
            Fault::LoseTarget(a) => with(self, a, &|d| d.lose_target = true),
            Fault::PowerCycle(a) => with(self, a, &Drive::power_cycle),
            Fault::CurrentLimit(a) => with(self, a, &|d| d.set_current_limit(true)),
            Fault::CurrentNormal(a) => with(self, a, &|d| d.set_current_limit(false)),
        }
    }

    pub fn drives(&self) -> Vec<DriveSnapshot> {
        self.drives.iter().map(Drive::snapshot).collect()
    }

    pub fn drive(&self, address: u8) -> Option<DriveSnapshot> {
        self.drives
            .iter()
            .find(|d| d.address() == address)
            .map(Drive::snapshot)
    }

    /// True shaft angle of each joint with a drive, rad.
    pub fn joint_positions(&self) -> [Option<f64>; JOINTS] {
        let mut out = [None; JOINTS];
        for d in &self.drives {
            if let Some(slot) = out.get_mut(d.joint()) {
                *slot = Some(d.angle());
            }
        }
        out
    }
}
