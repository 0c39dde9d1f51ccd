//! A Faulhaber MCDC 3003 bus on a pseudo-terminal: N drives with node numbers on one line, speaking the
//! ASCII protocol of `gaze_motor::codec`, each with its state (enabled, mode, loaded target, answer mode,
//! limits) and a shaft that moves under `gaze_plant::servo::Servo` at the `SP`/`AC` it was given.
//!
//! The line is paced at the configured baud rate (a pty has none of its own): a command byte is taken as
//! arriving 10 bits after the previous one (or after it was read, if later), and a reply's last byte is
//! written only when it would have finished on the wire. So the bus budget the driver sees is the real one.
//!
//! `DriveBus` is the pure part (lines in, reply bytes out, `advance(dt)`); `FaulhaberBus` puts it on a pty
//! in a thread, with faults on demand, and exposes the shafts (`joint_positions`) for a simulator.

use gaze_motor::codec::{Cmd, Command, CommandSplitter, DriveError, Reply};
use gaze_motor::config::MotorConfig;
use gaze_plant::servo::{Servo, ServoParams};
use serialport::{SerialPort, TTYPort};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gaze_common::msg::JOINTS;

/// Encoder counts per motor revolution (IE-512: 512 lines × 4): how `SP` (rpm) and `AC` (rev/s²) at the
/// motor become rad/s and rad/s² at the output for a given counts-per-radian.
pub const COUNTS_PER_MOTOR_REV: f64 = 2048.0;

/// `OST` bit: the position is within the corridor of the target.
pub const OST_POSITION_ATTAINED: i64 = 1 << 16;
/// `GST` bit (this emulator's reading of "drive status"): the power stage is enabled.
pub const GST_ENABLED: i64 = 1;
/// Corridor for "position attained", counts.
const CORRIDOR: i64 = 10;

/// One emulated drive's wiring.
#[derive(Debug, Clone, PartialEq)]
pub struct EmuNode {
    pub address: u8,
    /// Which joint of the head it moves (for `joint_positions`).
    pub joint: usize,
    pub counts_per_rad: f64,
    /// Shaft angle at power-on, rad.
    pub initial_rad: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EmuConfig {
    pub baud: u32,
    pub nodes: Vec<EmuNode>,
    /// Position loop bandwidth of every shaft, Hz.
    pub bandwidth_hz: f64,
    /// Answer mode at power-on.
    pub answer_mode: u8,
}

impl EmuConfig {
    /// The drives a motor configuration expects, at rest at zero.
    pub fn from_motor_config(cfg: &MotorConfig) -> Self {
        Self {
            baud: cfg.baud,
            nodes: cfg
                .nodes
                .iter()
                .map(|n| EmuNode {
                    address: n.address,
                    joint: n.joint,
                    counts_per_rad: n.counts_per_rad,
                    initial_rad: 0.0,
                })
                .collect(),
            bandwidth_hz: ServoParams::default().bandwidth_hz,
            answer_mode: 2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriveMode {
    Position,
    /// Velocity mode at this speed, rpm.
    Velocity(i32),
}

/// What a test or a simulator can see of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveSnapshot {
    pub address: u8,
    pub joint: usize,
    pub enabled: bool,
    pub mode: DriveMode,
    pub answer_mode: u8,
    /// The target loaded by `LA`/`LR`, counts.
    pub loaded: i64,
    /// The target of the running move (set by `M`), counts.
    pub moving_to: i64,
    /// Encoder position, counts.
    pub position: i64,
    /// True shaft angle, rad.
    pub angle: f64,
    /// `LA`/`LR` commands received.
    pub loads: u64,
    /// `M` commands executed.
    pub starts: u64,
    pub overtemperature: bool,
    pub silent: bool,
}

#[derive(Debug, Clone)]
struct Drive {
    node: EmuNode,
    servo: Servo,
    enabled: bool,
    mode: DriveMode,
    answer: u8,
    loaded: i64,
    /// Reported counts = shaft counts + offset (set by `HO`).
    offset: i64,
    limit_pos: Option<i64>,
    limit_neg: Option<i64>,
    limits_on: bool,
    speed_rpm: u32,
    accel: u32,
    decel: u32,
    loads: u64,
    starts: u64,
    overtemperature: bool,
    silent: bool,
}

impl Drive {
    fn new(node: EmuNode, bandwidth_hz: f64, answer: u8) -> Self {
        let (speed_rpm, accel) = (5000, 500);
        let params = profile(node.counts_per_rad, bandwidth_hz, speed_rpm, accel);
        let servo = Servo::new(params, node.initial_rad);
        let loaded = servo.encoder_counts();
        Self {
            node,
            servo,
            enabled: false,
            mode: DriveMode::Position,
            answer,
            loaded,
            offset: 0,
            limit_pos: None,
            limit_neg: None,
            limits_on: false,
            speed_rpm,
            accel,
            decel: accel,
            loads: 0,
            starts: 0,
            overtemperature: false,
            silent: false,
        }
    }

    fn position(&self) -> i64 {
        self.servo.encoder_counts() + self.offset
    }

    fn cpr(&self) -> f64 {
        self.node.counts_per_rad
    }

    fn limited(&self, c: i64) -> i64 {
        if !self.limits_on {
            return c;
        }
        let c = self.limit_pos.map_or(c, |p| c.min(p));
        self.limit_neg.map_or(c, |n| c.max(n))
    }

    /// Executes one command; the reply this drive sends, if any. Queries are always answered (with the
    /// value or an error); anything else is confirmed (`OK` or an error) only in answer mode 2, so in mode 0
    /// a drive speaks only when asked, which is what keeps a shared line readable.
    fn execute(&mut self, cmd: Cmd) -> Option<Reply> {
        let reply = self.apply(cmd);
        match reply {
            Some(_) if cmd.is_query() => reply,
            _ if self.answer == 2 => reply.or(Some(Reply::Ok)),
            _ => None,
        }
    }

    /// The command's effect, and its value or error (`None` = plain success).
    fn apply(&mut self, cmd: Cmd) -> Option<Reply> {
        // Overheated: queries and anything that would move the shaft are answered with the error;
        // configuration still works.
        let moves = matches!(cmd, Cmd::En | Cmd::M | Cmd::V(_) | Cmd::La(_) | Cmd::Lr(_));
        if self.overtemperature && (moves || cmd.is_query()) {
            return Some(Reply::Error(DriveError::Overtemperature));
        }
        let value = |v: i64| Some(Reply::Value(v));
        match cmd {
            Cmd::Pos => return value(self.position()),
            Cmd::Tpos => return value(self.loaded),
            Cmd::Gn => {
                let rpm = self.servo.velocity() * self.cpr() / COUNTS_PER_MOTOR_REV * 60.0;
                return value(rpm.round() as i64);
            }
            Cmd::Ost => {
                let attained = (self.position() - self.loaded).abs() <= CORRIDOR;
                return value(if attained { OST_POSITION_ATTAINED } else { 0 });
            }
            Cmd::Gst => return value(if self.enabled { GST_ENABLED } else { 0 }),
            Cmd::En => {
                self.enabled = true;
                self.hold_here();
            }
            Cmd::Di => self.enabled = false,
            Cmd::La(c) => {
                self.loaded = self.limited(c.into());
                self.loads += 1;
            }
            Cmd::Lr(c) => {
                self.loaded = self.limited(self.loaded + i64::from(c));
                self.loads += 1;
            }
            Cmd::M => {
                if !self.enabled {
                    return Some(Reply::Error(DriveError::CommandNotAvailable));
                }
                self.mode = DriveMode::Position;
                self.servo
                    .set_target((self.loaded - self.offset) as f64 / self.cpr());
                self.starts += 1;
            }
            Cmd::V(rpm) => {
                if !self.enabled {
                    return Some(Reply::Error(DriveError::CommandNotAvailable));
                }
                self.hold_here();
                self.mode = DriveMode::Velocity(rpm);
            }
            Cmd::Ho(at) => {
                self.offset = i64::from(at.unwrap_or(0)) - self.servo.encoder_counts();
                self.loaded = self.position();
            }
            Cmd::Sp(v) => {
                self.speed_rpm = v;
                self.reprofile();
            }
            Cmd::Ac(v) => {
                self.accel = v;
                self.reprofile();
            }
            Cmd::Dec(v) => {
                self.decel = v;
                self.reprofile();
            }
            Cmd::Ll(c) if c > 0 => self.limit_pos = Some(c.into()),
            Cmd::Ll(c) if c < 0 => self.limit_neg = Some(c.into()),
            Cmd::Ll(_) => return Some(Reply::Error(DriveError::InvalidParameter)),
            Cmd::Apl(on) => self.limits_on = on,
            Cmd::Answ(a) => self.answer = a,
            Cmd::NodeAdr(a) => self.node.address = a,
        }
        None
    }

    /// Target = where the shaft is (enable, velocity start): no jump.
    fn hold_here(&mut self) {
        let here = self.servo.position();
        self.servo.set_target(here);
        self.loaded = self.position();
    }

    /// `SP`/`AC`/`DEC` changed: the profile generator starts again from the shaft's state at rest (the
    /// driver sets them while the drive is still, as the manual's setup sequences do).
    fn reprofile(&mut self) {
        let target = self.servo.target();
        let params = profile(
            self.cpr(),
            self.servo.params().bandwidth_hz,
            self.speed_rpm,
            self.accel.min(self.decel),
        );
        self.servo = Servo::new(params, self.servo.position());
        self.servo.set_target(target);
    }

    fn advance(&mut self, dt: f64) {
        if !self.enabled {
            return;
        }
        if let DriveMode::Velocity(rpm) = self.mode {
            let w = f64::from(rpm) / 60.0 * COUNTS_PER_MOTOR_REV / self.cpr();
            let t = self.servo.target() + w * dt;
            self.servo.set_target(t);
        }
        self.servo.advance(dt);
    }

    fn snapshot(&self) -> DriveSnapshot {
        DriveSnapshot {
            address: self.node.address,
            joint: self.node.joint,
            enabled: self.enabled,
            mode: self.mode,
            answer_mode: self.answer,
            loaded: self.loaded,
            moving_to: (self.servo.target() * self.cpr()).round() as i64 + self.offset,
            position: self.position(),
            angle: self.servo.position(),
            loads: self.loads,
            starts: self.starts,
            overtemperature: self.overtemperature,
            silent: self.silent,
        }
    }
}

fn profile(counts_per_rad: f64, bandwidth_hz: f64, speed_rpm: u32, accel: u32) -> ServoParams {
    let per_rev = COUNTS_PER_MOTOR_REV / counts_per_rad;
    ServoParams {
        max_speed_rad_s: f64::from(speed_rpm) / 60.0 * per_rev,
        max_accel_rad_s2: f64::from(accel) * per_rev,
        bandwidth_hz,
        counts_per_rad,
    }
}

/// Counts of what the bus saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmuStats {
    pub rx_bytes: u64,
    pub tx_bytes: u64,
    pub lines: u64,
    /// Lines that did not parse (answered with the drive's error where a drive was addressed).
    pub bad_lines: u64,
    /// Lines for a node nobody has (or a silent one): no answer.
    pub unanswered: u64,
    /// Broadcasts that made more than one drive answer: the answers collide into garbage.
    pub collisions: u64,
    pub garbage_injected: u64,
}

/// The drives on one line, without IO: feed the host's bytes, get the bytes the drives send back.
#[derive(Debug)]
pub struct DriveBus {
    drives: Vec<Drive>,
    splitter: CommandSplitter,
    stats: EmuStats,
}

impl DriveBus {
    pub fn new(cfg: &EmuConfig) -> Self {
        Self {
            drives: cfg
                .nodes
                .iter()
                .map(|n| Drive::new(n.clone(), cfg.bandwidth_hz, cfg.answer_mode))
                .collect(),
            splitter: CommandSplitter::new(),
            stats: EmuStats::default(),
        }
    }

    pub fn stats(&self) -> EmuStats {
        self.stats
    }

    /// Feeds one byte from the host; appends any reply to `out`.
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
        let mut replies = Vec::new();
        match Command::parse(line) {
            Ok(c) => {
                for d in self
                    .drives
                    .iter_mut()
                    .filter(|d| c.node.is_none_or(|n| n == d.node.address))
                {
                    let reply = d.execute(c.cmd);
                    if !d.silent {
                        replies.extend(reply);
                    }
                }
                if replies.is_empty() && c.node.is_some() && c.cmd.is_query() {
                    self.stats.unanswered += 1;
                }
            }
            Err(e) => {
                self.stats.bad_lines += 1;
                // The addressed drive (if the node number itself is readable) answers with its error, in
                // answer mode 2 like any confirmation.
                let node = leading_node(line);
                replies.extend(
                    self.drives
                        .iter()
                        .filter(|d| {
                            !d.silent && d.answer == 2 && node.is_none_or(|n| n == d.node.address)
                        })
                        .map(|_| Reply::Error(e)),
                );
            }
        }
        match replies.len() {
            0 => {}
            1 => replies[0].encode(out),
            _ => {
                // Several drives talking at once on one wire: an unreadable line.
                self.stats.collisions += 1;
                out.extend(std::iter::repeat_n(0xFF, replies.len() * 3));
                out.extend_from_slice(b"\r\n");
            }
        }
    }

    pub fn advance(&mut self, dt: f64) {
        for d in &mut self.drives {
            d.advance(dt);
        }
    }

    pub fn drives(&self) -> Vec<DriveSnapshot> {
        self.drives.iter().map(Drive::snapshot).collect()
    }

    pub fn drive(&self, address: u8) -> Option<DriveSnapshot> {
        self.drives
            .iter()
            .find(|d| d.node.address == address)
            .map(Drive::snapshot)
    }

    /// True shaft angle of each joint with a drive, rad.
    pub fn joint_positions(&self) -> [Option<f64>; JOINTS] {
        let mut out = [None; JOINTS];
        for d in &self.drives {
            if let Some(slot) = out.get_mut(d.node.joint) {
                *slot = Some(d.servo.position());
            }
        }
        out
    }

    fn with_drive(&mut self, address: u8, f: impl FnOnce(&mut Drive)) {
        if let Some(d) = self.drives.iter_mut().find(|d| d.node.address == address) {
            f(d);
        }
    }
}

/// The node number at the start of an unparsable line, if it has a readable one.
fn leading_node(line: &[u8]) -> Option<u8> {
    let digits: Vec<u8> = line
        .iter()
        .filter(|b| **b != b' ')
        .take_while(|b| b.is_ascii_digit())
        .copied()
        .collect();
    std::str::from_utf8(&digits).ok()?.parse().ok()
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
    /// The drive overheats: it disables itself and answers every command with the error.
    Overtemperature(u8),
    /// The drive has cooled down (it stays disabled until `EN`).
    Cool(u8),
}

/// Called from the bus thread after each step of the shafts with the joint angles (rad): the hook for a
/// simulator in another process to publish them. Keep it short; it runs on the bus's clock.
pub type PositionObserver = Box<dyn FnMut(&[Option<f64>; JOINTS]) + Send>;

struct Shared {
    bus: Mutex<DriveBus>,
    garbage: Mutex<Vec<u8>>,
    observer: Mutex<Option<PositionObserver>>,
    stop: AtomicBool,
}

/// The bus on a pseudo-terminal, run by a thread until dropped.
pub struct FaulhaberBus {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
    link: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum EmuError {
    #[error("pseudo-terminal (link {link}): {source}")]
    Link {
        link: PathBuf,
        source: std::io::Error,
    },
}

/// How often the shafts are stepped when the line is quiet.
const TICK: Duration = Duration::from_millis(1);

impl FaulhaberBus {
    /// Starts the bus; `link` (e.g. `RUN_DIR/motors.tty`) is made a symlink to the pty, replacing any old one.
    pub fn start(cfg: EmuConfig, link: Option<&Path>) -> Result<Self, EmuError> {
        let crate::pty::Pty {
            master,
            slave,
            path,
        } = crate::pty::open(link).map_err(|source| EmuError::Link {
            link: link.map(Path::to_path_buf).unwrap_or_default(),
            source,
        })?;
        let shared = Arc::new(Shared {
            bus: Mutex::new(DriveBus::new(&cfg)),
            garbage: Mutex::new(Vec::new()),
            observer: Mutex::new(None),
            stop: AtomicBool::new(false),
        });
        let byte = Duration::from_secs_f64(10.0 / f64::from(cfg.baud));
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name("faulhaber-bus".into())
            .spawn(move || run(master, slave, byte, &s))
            .expect("spawn the bus thread");
        Ok(Self {
            shared,
            thread: Some(thread),
            path,
            link: link.map(Path::to_path_buf),
        })
    }

    /// The pty the driver opens.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn bus(&self) -> MutexGuard<'_, DriveBus> {
        self.shared.bus.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn joint_positions(&self) -> [Option<f64>; JOINTS] {
        self.bus().joint_positions()
    }

    pub fn drives(&self) -> Vec<DriveSnapshot> {
        self.bus().drives()
    }

    pub fn drive(&self, address: u8) -> Option<DriveSnapshot> {
        self.bus().drive(address)
    }

    pub fn stats(&self) -> EmuStats {
        self.bus().stats()
    }

    pub fn set_observer(&self, f: PositionObserver) {
        *self
            .shared
            .observer
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = Some(f);
    }

    pub fn inject(&self, fault: Fault) {
        match fault {
            Fault::Garbage(bytes) => {
                self.bus().stats.garbage_injected += 1;
                self.shared
                    .garbage
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .extend(bytes);
            }
            Fault::Silence(a) => self.bus().with_drive(a, |d| d.silent = true),
            Fault::Answer(a) => self.bus().with_drive(a, |d| d.silent = false),
            Fault::Overtemperature(a) => self.bus().with_drive(a, |d| {
                d.overtemperature = true;
                d.enabled = false;
            }),
            Fault::Cool(a) => self.bus().with_drive(a, |d| d.overtemperature = false),
        }
    }
}

impl Drop for FaulhaberBus {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(l) = &self.link {
            let _ = std::fs::remove_file(l);
        }
    }
}

/// The bus thread: take bytes at the line's rate, answer, step the shafts.
fn run(mut master: TTYPort, _slave: TTYPort, byte: Duration, s: &Shared) {
    // `_slave` stays open so the pty is not hung up when the driver closes and reopens it.
    let _ = master.set_timeout(TICK);
    let mut buf = [0u8; 256];
    let mut last = Instant::now();
    // When the last byte received (or sent) finished on the wire.
    let mut rx_clock = last;
    let mut tx_clock = last;
    let mut out = Vec::new();
    while !s.stop.load(Ordering::Relaxed) {
        let n = match master.read(&mut buf) {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::Interrupted | ErrorKind::WouldBlock
                ) =>
            {
                0
            }
            // EIO: no one has the slave open right now; wait for the driver to (re)open it.
            Err(_) => {
                std::thread::sleep(TICK);
                0
            }
        };
        rx_clock = rx_clock.max(Instant::now());
        for &b in &buf[..n] {
            rx_clock += byte;
            // A command acts when its CR has arrived; the bytes before it only need their time counted.
            if b == b'\r' {
                sleep_until(rx_clock);
                step(s, &mut last);
            }
            s.bus
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(b, &mut out);
            if !out.is_empty() {
                send(s, &mut master, &mut out, byte, &mut tx_clock);
            }
        }
        let garbage = std::mem::take(&mut *s.garbage.lock().unwrap_or_else(|e| e.into_inner()));
        if !garbage.is_empty() {
            out.extend(garbage);
            send(s, &mut master, &mut out, byte, &mut tx_clock);
        }
        step(s, &mut last);
    }
}

/// Writes `out` when its last byte would have left the wire.
fn send(
    s: &Shared,
    master: &mut TTYPort,
    out: &mut Vec<u8>,
    byte: Duration,
    tx_clock: &mut Instant,
) {
    *tx_clock = (*tx_clock).max(Instant::now()) + byte * out.len() as u32;
    sleep_until(*tx_clock);
    // A failed write means no one has the line open: the bytes are lost, as on a real wire.
    let _ = master.write_all(out);
    let _ = master.flush();
    s.bus
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .stats
        .tx_bytes += out.len() as u64;
    out.clear();
}

fn step(s: &Shared, last: &mut Instant) {
    let now = Instant::now();
    let dt = now - *last;
    *last = now;
    let positions = {
        let mut bus = s.bus.lock().unwrap_or_else(|e| e.into_inner());
        bus.advance(dt.as_secs_f64());
        bus.joint_positions()
    };
    if let Some(f) = s
        .observer
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .as_mut()
    {
        f(&positions);
    }
}

fn sleep_until(t: Instant) {
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bus(n: u8) -> DriveBus {
        DriveBus::new(&EmuConfig {
            baud: 115200,
            nodes: (1..=n)
                .map(|a| EmuNode {
                    address: a,
                    joint: a as usize - 1,
                    counts_per_rad: 85398.6,
                    initial_rad: 0.0,
                })
                .collect(),
            bandwidth_hz: 8.0,
            answer_mode: 2,
        })
    }

    fn say(b: &mut DriveBus, text: &str) -> String {
        let mut out = Vec::new();
        for &c in text.as_bytes() {
            b.push(c, &mut out);
        }
        String::from_utf8_lossy(&out).into_owned()
    }

    #[test]
    fn confirmations_follow_the_answer_mode() {
        let mut b = bus(2);
        assert_eq!(say(&mut b, "1EN\r"), "OK\r\n");
        assert_eq!(
            say(&mut b, "1ANSW0\r"),
            "",
            "mode 0 after the command: no OK"
        );
        assert_eq!(say(&mut b, "1LA100\r"), "");
        assert_eq!(
            say(&mut b, "1TPOS\r"),
            "100\r\n",
            "queries answer in every mode"
        );
        assert_eq!(say(&mut b, "1ANSW2\r"), "OK\r\n");
    }

    #[test]
    fn load_and_broadcast_start_moves_the_shaft() {
        let mut b = bus(2);
        say(&mut b, "1ANSW0\r2ANSW0\r1EN\r2EN\r");
        assert_eq!(say(&mut b, "1LA8540\r2LA-17080\r"), "");
        b.advance(0.5);
        assert_eq!(b.drive(1).unwrap().position, 0, "nothing moves before M");
        assert_eq!(say(&mut b, "M\r"), "", "a silent broadcast");
        b.advance(2.0);
        let p = b.joint_positions();
        assert!((p[0].unwrap() - 0.1).abs() < 1e-3, "{p:?}");
        assert!((p[1].unwrap() + 0.2).abs() < 1e-3, "{p:?}");
        let pos: i64 = say(&mut b, "1POS\r").trim().parse().unwrap();
        assert!((pos - 8540).abs() <= 5, "{pos}");
        assert_eq!(b.drive(2).unwrap().starts, 1);
    }

    #[test]
    fn errors_come_from_the_addressed_drive_and_broadcast_answers_collide() {
        let mut b = bus(2);
        assert_eq!(say(&mut b, "1FOO\r"), "Unknown command\r\n");
        assert_eq!(say(&mut b, "2LA1x\r"), "Invalid parameter\r\n");
        assert_eq!(
            say(&mut b, "1M\r"),
            "Command not available\r\n",
            "not enabled"
        );
        assert_eq!(say(&mut b, "7POS\r"), "", "no such node");
        say(&mut b, "1ANSW0\r");
        assert_eq!(
            say(&mut b, "1FOO\r"),
            "",
            "mode 0: errors are confirmations too"
        );
        assert_eq!(say(&mut b, "1M\r"), "");
        assert_eq!(say(&mut b, "1LA5\r1TPOS\r"), "5\r\n");
        let garbled = say(&mut b, "POS\r");
        assert!(garbled.starts_with('\u{fffd}'), "{garbled:?}");
        assert_eq!(b.stats().collisions, 1);
        assert_eq!(b.stats().unanswered, 1);
    }

    #[test]
    fn limits_speed_and_home() {
        let mut b = bus(1);
        say(&mut b, "1LL1000\r1LL-1000\r1APL1\r1EN\r1LA5000\r");
        assert_eq!(say(&mut b, "1TPOS\r"), "1000\r\n");
        say(&mut b, "1HO500\r");
        assert_eq!(say(&mut b, "1POS\r"), "500\r\n");
        say(&mut b, "1SP100\r1V100\r");
        b.advance(1.0);
        // 100 rpm at the motor = 100/60 × 2048 counts/s ≈ 3413 counts in 1 s (less the spin-up).
        let pos: i64 = say(&mut b, "1POS\r").trim().parse().unwrap();
        assert!(pos > 500 + 2500 && pos < 500 + 3500, "{pos}");
        let gn: i64 = say(&mut b, "1GN\r").trim().parse().unwrap();
        assert!((gn - 100).abs() <= 5, "{gn}");
    }

    #[test]
    fn an_overheated_drive_disables_itself_and_says_so() {
        let mut b = bus(1);
        say(&mut b, "1EN\r");
        b.with_drive(1, |d| {
            d.overtemperature = true;
            d.enabled = false;
        });
        assert_eq!(
            say(&mut b, "1POS\r"),
            "Overtemperature - drive disabled\r\n"
        );
        assert_eq!(
            say(&mut b, "1LA5\r"),
            "Overtemperature - drive disabled\r\n"
        );
        say(&mut b, "1ANSW0\r");
        assert_eq!(say(&mut b, "1LA5\r"), "", "mode 0: only queries answer");
        assert_eq!(
            say(&mut b, "1GST\r"),
            "Overtemperature - drive disabled\r\n"
        );
        b.with_drive(1, |d| d.overtemperature = false);
        assert_eq!(say(&mut b, "1GST\r"), "0\r\n");
    }
}
