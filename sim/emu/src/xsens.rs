//! An emulated Xsens MTx on a pseudo-terminal, speaking the legacy MT binary protocol through the same
//! codec as the driver (`gaze_imu`).
//!
//! [`Device`] is the device's protocol state, pure: config and measurement states, acknowledgements, Error
//! 0x42 for what it refuses, the sample counter. [`FaultPlan`] says, for each measurement slot, whether the
//! frame goes out clean, after garbage, with a bad checksum, cut short, or not at all. [`spawn`] runs both on
//! a pty in a thread, paced by absolute deadlines on CLOCK_MONOTONIC, and publishes a stable symlink to the
//! slave (replaced when the emulator closes and reopens its pty, as a device unplugged and plugged back).

use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_imu::decoder::Decoder;
use gaze_imu::frame::Frame;
use gaze_imu::message::{Command, CommandError, ErrorCode, PERIOD_TICK_HZ, ack, mid};
use gaze_imu::mtdata::{MtData, Orientation, OutputFormat, OutputMode, OutputSettings};
use gaze_imu::{encode, frame};
use serialport::{SerialPort, TTYPort};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the sensor measures at one instant (the emulator's input).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Specific force, sensor frame, m/s².
    pub acc: [f64; 3],
    /// Rate of turn, sensor frame, rad/s.
    pub gyr: [f64; 3],
    /// Magnetic field, sensor frame, normalised to the earth field.
    pub mag: [f64; 3],
    /// Orientation of the sensor in the earth frame (w, x, y, z).
    pub quat: [f64; 4],
    pub temp_c: f64,
}

/// Where measurements come from: the live simulator's IMU model, or [`SineMotion`] standalone.
pub trait ImuSource: Send {
    /// The measurement at `t_s` seconds since the emulator started.
    fn measure(&mut self, t_s: f64) -> Measurement;
}

impl<F: FnMut(f64) -> Measurement + Send> ImuSource for F {
    fn measure(&mut self, t_s: f64) -> Measurement {
        self(t_s)
    }
}

/// A deterministic motion: rotation about one fixed axis, angle `amplitude · sin(2π f t)`, sensor at rest
/// otherwise. About a fixed axis the body rate is exactly axis · dθ/dt, so rate and orientation agree.
#[derive(Debug, Clone, Copy)]
pub struct SineMotion {
    pub axis: [f64; 3],
    pub amplitude_rad: f64,
    pub freq_hz: f64,
}

impl Default for SineMotion {
    fn default() -> Self {
        // 10° at 0.45 Hz about a tilted axis: the paper's fast neck-roll stimulus, on all three axes.
        Self {
            axis: [0.8, 0.36, 0.48],
            amplitude_rad: 10f64.to_radians(),
            freq_hz: 0.45,
        }
    }
}

/// Gravity and the earth field in the earth frame (z up; the field dips downwards, normalised).
const GRAVITY: [f64; 3] = [0.0, 0.0, 9.81];
const EARTH_FIELD: [f64; 3] = [0.42, 0.0, -0.907];

impl ImuSource for SineMotion {
    fn measure(&mut self, t_s: f64) -> Measurement {
        let axis = nalgebra::Unit::new_normalize(nalgebra::Vector3::from(self.axis));
        let w = 2.0 * std::f64::consts::PI * self.freq_hz;
        let angle = self.amplitude_rad * (w * t_s).sin();
        let rate = self.amplitude_rad * w * (w * t_s).cos();
        let q = nalgebra::UnitQuaternion::from_axis_angle(&axis, angle);
        let to_sensor = |v: [f64; 3]| {
            let s = q.inverse_transform_vector(&nalgebra::Vector3::from(v));
            [s.x, s.y, s.z]
        };
        Measurement {
            acc: to_sensor(GRAVITY),
            gyr: (axis.into_inner() * rate).into(),
            mag: to_sensor(EARTH_FIELD),
            quat: [q.w, q.i, q.j, q.k],
            temp_c: 25.0,
        }
    }
}

/// The device's protocol state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Config,
    /// Streaming because the host said GoToMeasurement.
    Measurement,
    /// Streaming by itself after power-on or a Reset that nobody answered, as an MTx does.
    PowerOnMeasurement,
    /// After a Reset: a WakeUpAck before `until_ns` keeps it in config state.
    AwaitWakeUpAck {
        until_ns: u64,
    },
}

/// How long a device waits for WakeUpAck after a Reset before it starts measuring.
const WAKE_UP_WINDOW_NS: u64 = 500_000_000;
/// Shortest SetPeriod: 512 Hz (docs/protocols.md, sampling).
const MIN_PERIOD_TICKS: u16 = 225;
/// Baud codes an MTx accepts (docs/protocols.md, sampling and baud rate).
const BAUD_CODES: [u8; 12] = [
    0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0B, 0x80,
];
const DEVICE_ID: u32 = 0x0050_0A1B;
const FIRMWARE: [u8; 3] = [2, 5, 0];
const PRODUCT_CODE: &[u8] = b"MTx-49A53G25";

#[derive(Debug, Clone)]
pub struct Device {
    pub state: State,
    mode: OutputMode,
    settings: OutputSettings,
    period_ticks: u16,
    counter: u16,
}

impl Default for Device {
    /// The CMT defaults (orientation quaternion + sample counter) plus calibrated data, at 100 Hz.
    fn default() -> Self {
        Self {
            state: State::PowerOnMeasurement,
            mode: OutputMode(OutputMode::CALIB | OutputMode::ORIENT),
            settings: OutputSettings(OutputSettings::SAMPLE_COUNTER),
            period_ticks: 1152,
            counter: 0,
        }
    }
}

impl Device {
    pub fn measuring(&self) -> bool {
        matches!(self.state, State::Measurement | State::PowerOnMeasurement)
    }

    pub fn format(&self) -> OutputFormat {
        OutputFormat::new(self.mode, self.settings).expect("only valid formats are accepted")
    }

    /// Measurement period in ns for `n` periods (exact, no accumulated rounding).
    pub fn periods_ns(&self, n: u64) -> u64 {
        n * self.period_ticks as u64 * 1_000_000_000 / PERIOD_TICK_HZ as u64
    }

    /// Power cycle: the stored configuration stays, the device measures by itself.
    pub fn power_on(&mut self) {
        self.state = State::PowerOnMeasurement;
        self.counter = 0;
    }

    /// Time passes (the wake-up window after a Reset).
    pub fn tick(&mut self, now_ns: u64) {
        if let State::AwaitWakeUpAck { until_ns } = self.state
            && now_ns >= until_ns
        {
            self.power_on();
        }
    }

    /// Answers one message from the host; the reply bytes are appended to `out`.
    pub fn handle(&mut self, f: &Frame<'_>, now_ns: u64, out: &mut Vec<u8>) {
        let cmd = match Command::from_frame(f) {
            Ok(c) => c,
            Err(CommandError::UnknownMid(_) | CommandError::BadLength { .. }) => {
                out.extend(ErrorCode::INVALID_MESSAGE.to_bytes());
                return;
            }
        };
        let measuring = self.measuring();
        let reply: Result<Vec<u8>, ErrorCode> = match cmd {
            Command::GoToConfig => {
                self.state = State::Config;
                Ok(vec![])
            }
            Command::Reset => {
                self.state = State::AwaitWakeUpAck {
                    until_ns: now_ns + WAKE_UP_WINDOW_NS,
                };
                out.extend(ack(&cmd, &[]));
                out.extend(encode(mid::WAKE_UP, &[]).expect("empty"));
                return;
            }
            Command::WakeUpAck => {
                if matches!(self.state, State::AwaitWakeUpAck { .. }) {
                    self.state = State::Config;
                }
                // WakeUpAck has no acknowledgement of its own.
                return;
            }
            // In measurement state an MTx only listens to the commands above.
            _ if measuring => Err(ErrorCode::INVALID_MESSAGE),
            Command::GoToMeasurement => {
                self.state = State::Measurement;
                self.counter = 0;
                Ok(vec![])
            }
            Command::ReqDid => Ok(DEVICE_ID.to_be_bytes().to_vec()),
            Command::ReqFwRev => Ok(FIRMWARE.to_vec()),
            Command::ReqProductCode => Ok(PRODUCT_CODE.to_vec()),
            Command::ReqPeriod => Ok(self.period_ticks.to_be_bytes().to_vec()),
            Command::SetPeriod(p) if p < MIN_PERIOD_TICKS => Err(ErrorCode::INVALID_PERIOD),
            Command::SetPeriod(p) => {
                self.period_ticks = p;
                Ok(vec![])
            }
            Command::ReqOutputMode => Ok(self.mode.0.to_be_bytes().to_vec()),
            Command::SetOutputMode(m) => match OutputFormat::new(m, self.settings) {
                Ok(_) => {
                    self.mode = m;
                    Ok(vec![])
                }
                Err(_) => Err(ErrorCode::PARAMETER_INVALID),
            },
            Command::ReqOutputSettings => Ok(self.settings.0.to_be_bytes().to_vec()),
            Command::SetOutputSettings(s) => match OutputFormat::new(self.mode, s) {
                Ok(_) => {
                    self.settings = s;
                    Ok(vec![])
                }
                Err(_) => Err(ErrorCode::PARAMETER_INVALID),
            },
            Command::SetBaudrate(code) if BAUD_CODES.contains(&code) => Ok(vec![]),
            Command::SetBaudrate(_) => Err(ErrorCode::BAUD_RATE_INVALID),
            // Polling (skip factor 65535) is not emulated.
            Command::ReqData => Err(ErrorCode::INVALID_MESSAGE),
        };
        match reply {
            Ok(data) => out.extend(ack(&cmd, &data)),
            Err(code) => out.extend(code.to_bytes()),
        }
    }

    /// The MTData frame for `m` with the next sample counter.
    pub fn mtdata(&mut self, m: &Measurement) -> Vec<u8> {
        let format = self.format();
        let f32s = |v: [f64; 3]| v.map(|x| x as f32);
        let data = MtData {
            temp: Some(m.temp_c as f32),
            acc: Some(f32s(m.acc)),
            gyr: Some(f32s(m.gyr)),
            mag: Some(f32s(m.mag)),
            orientation: format
                .orientation()
                .map(|kind| Orientation::from_wxyz(kind, m.quat)),
            status: Some(0),
            counter: Some(self.counter),
        };
        self.counter = self.counter.wrapping_add(1);
        encode(mid::MT_DATA, &data.encode(&format)).expect("MTData fits")
    }
}

/// A fault the emulator can put on the line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Fault {
    /// Bytes without a preamble before a good frame.
    Garbage,
    /// A frame with a wrong checksum (its sample is lost).
    BadChecksum,
    /// A frame cut in the middle of its data, the next frame following at once (its sample is lost).
    Truncate,
    /// Nothing for `silence_slots` periods (those samples are lost; the counter runs on).
    Silence,
}

/// What goes out in one measurement slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    Good,
    GoodAfterGarbage,
    BadChecksum,
    Truncated,
    Silent,
}

impl Slot {
    /// The host gets this slot's sample.
    pub fn delivers(self) -> bool {
        matches!(self, Slot::Good | Slot::GoodAfterGarbage)
    }
}

/// Deterministic faults: slot k (counted over the host's measurement sessions) gets the next fault of
/// `kinds` in turn when k is a positive multiple of `every`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FaultPlan {
    pub every: u64,
    pub kinds: Vec<Fault>,
    pub silence_slots: u64,
}

impl FaultPlan {
    fn fault_at(&self, k: u64) -> Option<Fault> {
        if self.every == 0 || self.kinds.is_empty() || k == 0 || !k.is_multiple_of(self.every) {
            return None;
        }
        Some(self.kinds[((k / self.every - 1) % self.kinds.len() as u64) as usize])
    }

    /// What slot `k` carries.
    pub fn slot(&self, k: u64) -> Slot {
        // A silence that started at or before k and still lasts.
        let silenced = (0..self.silence_slots.min(self.every))
            .any(|back| k >= back && self.fault_at(k - back) == Some(Fault::Silence));
        if silenced {
            return Slot::Silent;
        }
        match self.fault_at(k) {
            None => Slot::Good,
            Some(Fault::Garbage) => Slot::GoodAfterGarbage,
            Some(Fault::BadChecksum) => Slot::BadChecksum,
            Some(Fault::Truncate) => Slot::Truncated,
            Some(Fault::Silence) => Slot::Silent,
        }
    }
}

/// Garbage for slot `k`: 5–20 bytes, never a preamble, different each time.
pub fn garbage(k: u64) -> Vec<u8> {
    let mut x = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let n = 5 + (k % 16) as usize;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            match (x >> 24) as u8 {
                frame::PREAMBLE => 0x00,
                b => b,
            }
        })
        .collect()
}

/// Applies a slot's fault to its frame: the bytes to write.
fn corrupt(slot: Slot, k: u64, frame: Vec<u8>) -> Vec<u8> {
    match slot {
        Slot::Good => frame,
        Slot::GoodAfterGarbage => [garbage(k), frame].concat(),
        Slot::BadChecksum => {
            let mut f = frame;
            *f.last_mut().expect("a frame") ^= 0x5A;
            f
        }
        // Header and half the data: the next frame's preamble lands inside the announced length.
        Slot::Truncated => {
            let header = if frame[3] == frame::EXT_LEN { 6 } else { 4 };
            let data = frame.len() - header - 1;
            frame[..header + data / 2].to_vec()
        }
        Slot::Silent => Vec::new(),
    }
}

/// What the emulator did, for tests and its heartbeat.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmuStats {
    /// Measurement slots of host sessions (each one consumes a sample counter value).
    pub slots: u64,
    /// Frames sent intact in host sessions.
    pub good: u64,
    pub bad_checksum: u64,
    pub truncated: u64,
    pub silenced: u64,
    pub garbage_bytes: u64,
    /// Frames streamed before the host configured the device (power-on measurement).
    pub unsolicited: u64,
    /// Messages from the host, and the Error messages answered.
    pub commands: u64,
    pub errors_sent: u64,
    /// Writes that timed out (nobody reading the slave); the bytes are dropped as on a real line.
    pub write_timeouts: u64,
    /// Stalls longer than `MAX_BACKLOG_NS` (the machine was busy); the stream skipped ahead.
    pub overruns: u64,
    pub reopens: u64,
}

#[derive(Debug, Clone)]
pub struct EmuOptions {
    /// Symlink to the slave pty, replaced on every reopen.
    pub link: PathBuf,
    pub faults: FaultPlan,
    /// Stop streaming after this many host-session slots (the line stays open and silent).
    pub max_slots: Option<u64>,
    /// Close the pty and open a new one once, after this many host-session slots.
    pub reopen_after: Option<u64>,
}

/// The emulator's thread; stops and joins on drop.
pub struct EmuHandle {
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<EmuStats>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl EmuHandle {
    pub fn stats(&self) -> EmuStats {
        *self.stats.lock().expect("stats lock")
    }

    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the emulator; returns its error if it failed.
    pub fn stop(mut self) -> std::io::Result<EmuStats> {
        self.stop.store(true, Ordering::Relaxed);
        let r = self.thread.take().map(|t| t.join());
        match r {
            Some(Ok(Err(e))) => Err(e),
            Some(Err(_)) => Err(std::io::Error::other("emulator thread panicked")),
            _ => Ok(self.stats()),
        }
    }
}

impl Drop for EmuHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The pty pair; the emulator keeps the slave open too (see `crate::pty`).
struct Line {
    master: TTYPort,
    _slave: TTYPort,
}

fn open_line(link: &Path) -> std::io::Result<Line> {
    let pty = crate::pty::open(Some(link))?;
    tracing::info!(link = %link.display(), slave = %pty.path.display(), "xsens emulator line open");
    Ok(Line {
        master: pty.master,
        _slave: pty.slave,
    })
}

/// Opens the pty (the link exists when this returns) and runs the emulator in a thread.
pub fn spawn(opts: EmuOptions, source: Box<dyn ImuSource>) -> std::io::Result<EmuHandle> {
    let line = open_line(&opts.link)?;
    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(Mutex::new(EmuStats::default()));
    let (s, st) = (stop.clone(), stats.clone());
    let thread = std::thread::Builder::new()
        .name("xsens-emu".into())
        .spawn(move || Emulator::new(opts, source, line, st).run(&s))?;
    Ok(EmuHandle {
        stop,
        stats,
        thread: Some(thread),
    })
}

/// The backlog a stalled emulator still sends (late, in a burst); beyond it, it skips ahead.
const MAX_BACKLOG_NS: u64 = 500_000_000;

/// Writes shorter than this are not worth a poll: sleep to the deadline instead.
const MIN_READ_WAIT_NS: u64 = 1_000_000;
const IDLE_READ_WAIT: Duration = Duration::from_millis(20);
const WRITE_TIMEOUT: Duration = Duration::from_millis(20);

struct Emulator {
    opts: EmuOptions,
    source: Box<dyn ImuSource>,
    line: Line,
    device: Device,
    decoder: Decoder,
    stats: Arc<Mutex<EmuStats>>,
    local: EmuStats,
    start_ns: u64,
    /// Start of the current measurement stream and the slots sent in it.
    stream: Option<(u64, u64)>,
    reopened: bool,
}

impl Emulator {
    fn new(
        opts: EmuOptions,
        source: Box<dyn ImuSource>,
        line: Line,
        stats: Arc<Mutex<EmuStats>>,
    ) -> Self {
        Self {
            opts,
            source,
            line,
            device: Device::default(),
            decoder: Decoder::default(),
            stats,
            local: EmuStats::default(),
            start_ns: now_ns(),
            stream: None,
            reopened: false,
        }
    }

    fn publish_stats(&self) {
        *self.stats.lock().expect("stats lock") = self.local;
    }

    fn write(&mut self, bytes: &[u8]) {
        if bytes.is_empty() {
            return;
        }
        let _ = self.line.master.set_timeout(WRITE_TIMEOUT);
        if let Err(e) = self.line.master.write_all(bytes) {
            if e.kind() == ErrorKind::TimedOut {
                self.local.write_timeouts += 1;
            } else {
                tracing::warn!("xsens emulator write: {e}");
            }
        }
    }

    /// Reads host bytes for up to `wait`, answering every complete message.
    fn serve(&mut self, wait: Duration) -> std::io::Result<()> {
        let _ = self.line.master.set_timeout(wait);
        let mut buf = [0u8; 512];
        match self.line.master.read(&mut buf) {
            Ok(n) => self.decoder.push(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                self.decoder.idle();
            }
            Err(e) => return Err(e),
        }
        let mut out = Vec::new();
        let was_measuring = self.device.state == State::Measurement;
        while let Some(f) = self.decoder.next_frame() {
            self.local.commands += 1;
            let before = out.len();
            self.device.handle(&f, now_ns(), &mut out);
            if out.get(before + 2) == Some(&mid::ERROR) {
                self.local.errors_sent += 1;
            }
        }
        self.write(&out);
        if self.device.state == State::Measurement && !was_measuring {
            // GoToMeasurement: the first sample one period after the acknowledgement.
            self.stream = Some((now_ns(), 0));
        }
        Ok(())
    }

    fn reopen(&mut self) -> std::io::Result<()> {
        self.line = open_line(&self.opts.link)?;
        self.decoder = Decoder::default();
        self.device.power_on();
        self.stream = None;
        self.local.reopens += 1;
        self.reopened = true;
        Ok(())
    }

    /// Sends the frame of the slot that is due (sleeping to its deadline first).
    fn emit(&mut self, deadline_ns: u64) -> std::io::Result<()> {
        sleep_until_ns(deadline_ns);
        let t_s = (deadline_ns - self.start_ns) as f64 * 1e-9;
        let host_session = self.device.state == State::Measurement;
        let k = self.local.slots;
        if host_session {
            if self.opts.reopen_after == Some(k) && !self.reopened {
                return self.reopen();
            }
            if self.opts.max_slots.is_some_and(|max| k >= max) {
                return Ok(());
            }
        }
        let m = self.source.measure(t_s);
        let frame = self.device.mtdata(&m);
        if !host_session {
            self.local.unsolicited += 1;
            self.write(&frame);
            return Ok(());
        }
        let slot = self.opts.faults.slot(k);
        self.local.slots += 1;
        match slot {
            Slot::Good => self.local.good += 1,
            Slot::GoodAfterGarbage => {
                self.local.good += 1;
                self.local.garbage_bytes += garbage(k).len() as u64;
            }
            Slot::BadChecksum => self.local.bad_checksum += 1,
            Slot::Truncated => self.local.truncated += 1,
            Slot::Silent => self.local.silenced += 1,
        }
        let bytes = corrupt(slot, k, frame);
        self.write(&bytes);
        Ok(())
    }

    fn run(mut self, stop: &AtomicBool) -> std::io::Result<()> {
        while !stop.load(Ordering::Relaxed) {
            let now = now_ns();
            self.device.tick(now);
            if !self.device.measuring() {
                self.stream = None;
                self.serve(IDLE_READ_WAIT)?;
                self.publish_stats();
                continue;
            }
            let (t0, sent) = *self.stream.get_or_insert((now, 0));
            let mut due = t0 + self.device.periods_ns(sent + 1);
            if now > due + MAX_BACKLOG_NS {
                // A real MTx never stalls: when the machine stalls the emulator its frames are sent late, in
                // a burst, as a host that was slow to read would find them queued in its UART buffer. Only a
                // stall longer than such a buffer holds is skipped (and counted).
                self.local.overruns += 1;
                let behind = (now - t0) / self.device.periods_ns(1).max(1);
                self.stream = Some((t0, behind));
                due = t0 + self.device.periods_ns(behind + 1);
            }
            if due > now + MIN_READ_WAIT_NS {
                self.serve(Duration::from_nanos(due - now - MIN_READ_WAIT_NS / 2))?;
                self.publish_stats();
                continue;
            }
            self.emit(due)?;
            if let Some((_, n)) = self.stream.as_mut() {
                *n += 1;
            }
            self.publish_stats();
        }
        self.publish_stats();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(bytes: &[u8]) -> Vec<u8> {
        bytes.to_vec()
    }

    fn answer(d: &mut Device, cmd: Command) -> Vec<u8> {
        let mut dec = Decoder::default();
        dec.push(&cmd.to_bytes());
        let f = dec.next_frame().unwrap();
        let mut out = Vec::new();
        d.handle(&f, 0, &mut out);
        out
    }

    #[test]
    fn answers_configuration_as_the_device_does() {
        let mut d = Device::default();
        assert!(d.measuring());
        // In measurement state only GoToConfig and friends are heard.
        assert_eq!(
            answer(&mut d, Command::SetPeriod(1920)),
            frame(&[0xFA, 0xFF, 0x42, 0x01, 0x04, 0xBA])
        );
        assert_eq!(
            answer(&mut d, Command::GoToConfig),
            frame(&[0xFA, 0xFF, 0x31, 0x00, 0xD0])
        );
        assert_eq!(d.state, State::Config);
        let did = answer(&mut d, Command::ReqDid);
        assert_eq!(&did[..4], &[0xFA, 0xFF, 0x01, 0x04]);
        assert_eq!(
            answer(&mut d, Command::SetPeriod(1920)),
            frame(&[0xFA, 0xFF, 0x05, 0x00, 0xFC])
        );
        assert_eq!(d.periods_ns(3), 50_000_000);
        // 1000 Hz is beyond the MTx: Error 0x42 "invalid period".
        assert_eq!(
            answer(&mut d, Command::SetPeriod(115)),
            frame(&[0xFA, 0xFF, 0x42, 0x01, 0x03, 0xBB])
        );
        let raw = Command::SetOutputMode(OutputMode(OutputMode::RAW));
        assert_eq!(answer(&mut d, raw)[2..5], [0x42, 0x01, 0x21]);
        assert_eq!(
            answer(&mut d, Command::GoToMeasurement),
            frame(&[0xFA, 0xFF, 0x11, 0x00, 0xF0])
        );
        assert_eq!(d.state, State::Measurement);
    }

    #[test]
    fn reset_waits_for_wake_up_ack() {
        let mut d = Device::default();
        let out = answer(&mut d, Command::Reset);
        assert_eq!(
            out,
            [
                ack(&Command::Reset, &[]),
                encode(mid::WAKE_UP, &[]).unwrap()
            ]
            .concat()
        );
        assert!(answer(&mut d, Command::WakeUpAck).is_empty());
        assert_eq!(d.state, State::Config);
        answer(&mut d, Command::Reset);
        d.tick(WAKE_UP_WINDOW_NS + 1);
        assert_eq!(d.state, State::PowerOnMeasurement);
    }

    #[test]
    fn mtdata_counts_and_decodes_with_the_driver_codec() {
        let mut d = Device::default();
        let m = SineMotion::default().measure(0.3);
        let mut dec = Decoder::default();
        dec.push(&d.mtdata(&m));
        dec.push(&d.mtdata(&m));
        for want in 0..2u16 {
            let f = dec.next_frame().unwrap();
            let got = MtData::parse(&d.format(), f.data).unwrap();
            assert_eq!(got.counter, Some(want));
            let acc = got.acc.unwrap();
            let g = acc.iter().map(|a| (*a as f64).powi(2)).sum::<f64>().sqrt();
            assert!((g - 9.81).abs() < 1e-4);
        }
    }

    #[test]
    fn fault_plan_rotates_and_silences_spans() {
        let plan = FaultPlan {
            every: 10,
            kinds: vec![
                Fault::Garbage,
                Fault::BadChecksum,
                Fault::Truncate,
                Fault::Silence,
            ],
            silence_slots: 3,
        };
        let slots: Vec<Slot> = (0..45).map(|k| plan.slot(k)).collect();
        assert_eq!(slots[0], Slot::Good);
        assert_eq!(slots[10], Slot::GoodAfterGarbage);
        assert_eq!(slots[20], Slot::BadChecksum);
        assert_eq!(slots[30], Slot::Truncated);
        assert_eq!(
            &slots[39..44],
            &[
                Slot::Good,
                Slot::Silent,
                Slot::Silent,
                Slot::Silent,
                Slot::Good
            ]
        );
        assert!(garbage(7).iter().all(|b| *b != 0xFA));
    }

    #[test]
    fn faults_are_seen_by_the_driver_decoder_as_what_they_are() {
        let mut d = Device::default();
        let m = SineMotion::default().measure(0.0);
        let mut dec = Decoder::default();
        for (k, slot) in [
            Slot::GoodAfterGarbage,
            Slot::Truncated,
            Slot::Good,
            Slot::BadChecksum,
            Slot::Good,
        ]
        .into_iter()
        .enumerate()
        {
            dec.push(&corrupt(slot, k as u64, d.mtdata(&m)));
        }
        let mut n = 0;
        while dec.next_frame().is_some() {
            n += 1;
        }
        let s = dec.stats();
        assert_eq!((n, s.truncated, s.bad_checksum), (3, 1, 1));
        assert!(s.garbage_bytes as usize >= garbage(0).len());
    }
}
