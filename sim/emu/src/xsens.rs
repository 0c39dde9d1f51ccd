//! An emulated Xsens MTx on a pseudo-terminal, speaking the legacy MT binary protocol as its manual
//! describes it. Its framing ([`wire`]), MTData encoder ([`mtdata`]) and Configuration ([`configuration`])
//! are its own, written from the manual, not gaze-imu's codec: the tests between driver and emulator compare
//! two readings.
//!
//! [`Device`] is the device's protocol state, pure. [`FaultPlan`] says, for each measurement slot, whether
//! the frame goes out clean, after garbage, with a bad checksum, cut short, or not at all; the source
//! ([`ImuSource::silent`]) whether the sensor is in an outage, when no MTData goes out at all (streamed or
//! polled) while every other message is answered as ever. [`spawn`] runs
//! both on a pty in a thread, paced by absolute deadlines on CLOCK_MONOTONIC, and publishes a stable symlink
//! to the slave (replaced when the emulator closes and reopens its pty, as a device unplugged and plugged
//! back). The line has a baud rate: the host's (the slave's termios) must be the device's for either to
//! understand the other, as on a real line.

pub mod configuration;
pub mod device;
pub mod faults;
pub mod motion;
pub mod mtdata;
pub mod wire;

pub use device::{Device, Response, State, Stored};
pub use faults::{Fault, FaultPlan, Slot, garbage};
pub use motion::{ImuSource, Measurement, SineMotion};

use device::mid;
use faults::corrupt;
use gaze_common::clock::{now_ns, sleep_until_ns};
use serialport::{SerialPort, TTYPort};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use wire::Reader;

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
    /// MTData not sent because the source was in an outage (streamed, polled or before configuration).
    pub outage: u64,
    pub garbage_bytes: u64,
    /// Frames streamed before the host configured the device (power-on measurement).
    pub unsolicited: u64,
    /// Messages from the host, and the Error messages answered.
    pub commands: u64,
    pub errors_sent: u64,
    /// MTData sent in answer to ReqData (polled mode).
    pub polled: u64,
    /// Bytes that crossed the line while host and device ran at different baud rates (unreadable).
    pub misframed_bytes: u64,
    /// The device's line rate now, bit/s.
    pub baud: u32,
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

/// The pty pair. The emulator keeps the slave open too (see `crate::pty`), and reads the host's baud rate
/// from it: the two ends of a pty share one termios.
struct Line {
    master: TTYPort,
    slave: TTYPort,
}

impl Line {
    /// The rate the host set on its end, bit/s (0 if it cannot be read).
    fn host_baud(&self) -> u32 {
        self.slave.baud_rate().unwrap_or(0)
    }
}

fn open_line(link: &Path) -> std::io::Result<Line> {
    let pty = crate::pty::open(Some(link))?;
    tracing::info!(link = %link.display(), slave = %pty.path.display(), "xsens emulator line open");
    Ok(Line {
        master: pty.master,
        slave: pty.slave,
    })
}

/// What a receiver at another baud rate makes of `bytes`: as many bytes, none of them a preamble.
fn misframed(bytes: &[u8]) -> Vec<u8> {
    bytes
        .iter()
        .map(|b| match b.rotate_left(3) ^ 0x55 {
            wire::PREAMBLE => 0x00,
            x => x,
        })
        .collect()
}

/// Opens the pty (the link exists when this returns) and runs the emulator in a thread.
pub fn spawn(opts: EmuOptions, source: Box<dyn ImuSource>) -> std::io::Result<EmuHandle> {
    let line = open_line(&opts.link)?;
    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(Mutex::new(EmuStats::default()));
    let mut emulator = Emulator::new(opts, source, line, stats.clone());
    // The device's state is there to read before the thread first runs.
    emulator.publish_stats();
    let s = stop.clone();
    let thread = std::thread::Builder::new()
        .name("xsens-emu".into())
        .spawn(move || emulator.run(&s))?;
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
    reader: Reader,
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
            reader: Reader::default(),
            stats,
            local: EmuStats::default(),
            start_ns: now_ns(),
            stream: None,
            reopened: false,
        }
    }

    fn publish_stats(&mut self) {
        self.local.baud = self.device.line_baud();
        *self.stats.lock().expect("stats lock") = self.local;
    }

    /// Host and device run at the same rate.
    fn in_step(&self) -> bool {
        self.line.host_baud() == self.device.line_baud()
    }

    fn write(&mut self, bytes: &[u8]) {
        if bytes.is_empty() {
            return;
        }
        let bytes = if self.in_step() {
            bytes.to_vec()
        } else {
            self.local.misframed_bytes += bytes.len() as u64;
            misframed(bytes)
        };
        let _ = self.line.master.set_timeout(WRITE_TIMEOUT);
        if let Err(e) = self.line.master.write_all(&bytes) {
            if e.kind() == ErrorKind::TimedOut {
                self.local.write_timeouts += 1;
            } else {
                tracing::warn!("xsens emulator write: {e}");
            }
        }
    }

    fn t_s(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }

    /// Reads host bytes for up to `wait`, answering every complete message.
    fn serve(&mut self, wait: Duration) -> std::io::Result<()> {
        let _ = self.line.master.set_timeout(wait);
        let mut buf = [0u8; 512];
        match self.line.master.read(&mut buf) {
            Ok(n) if self.in_step() => self.reader.push(&buf[..n]),
            Ok(n) => self.local.misframed_bytes += n as u64,
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                self.reader.idle();
            }
            Err(e) => return Err(e),
        }
        let mut out = Vec::new();
        let was_measuring = self.device.state == State::Measurement;
        while let Some(m) = self.reader.next_message() {
            self.local.commands += 1;
            let now = now_ns();
            match self.device.handle(&m, now) {
                Response::Reply(bytes) => {
                    if bytes.get(2) == Some(&mid::ERROR) {
                        self.local.errors_sent += 1;
                    }
                    out.extend(bytes);
                }
                Response::Sample => {
                    let t = self.t_s(now);
                    let sample = self.source.measure(t);
                    let frame = self.device.mtdata(&sample);
                    if self.source.silent(t) {
                        self.local.outage += 1;
                    } else {
                        out.extend(frame);
                        self.local.polled += 1;
                    }
                }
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
        self.reader = Reader::default();
        self.device.power_on();
        self.stream = None;
        self.local.reopens += 1;
        self.reopened = true;
        Ok(())
    }

    /// Sends the frame of the slot that is due (sleeping to its deadline first).
    fn emit(&mut self, deadline_ns: u64) -> std::io::Result<()> {
        sleep_until_ns(deadline_ns);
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
        let t = self.t_s(deadline_ns);
        let m = self.source.measure(t);
        // The sensor measures on and counts the sample, whether or not it reaches the line.
        let frame = self.device.mtdata(&m);
        let silent = self.source.silent(t);
        if silent {
            self.local.outage += 1;
        }
        if !host_session {
            if !silent {
                self.local.unsolicited += 1;
                self.write(&frame);
            }
            return Ok(());
        }
        self.local.slots += 1;
        if silent {
            return Ok(());
        }
        let slot = self.opts.faults.slot(k);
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
            let wake_up = self.device.tick(now);
            self.write(&wake_up);
            if !self.device.streaming() {
                self.stream = None;
                self.serve(IDLE_READ_WAIT)?;
                self.publish_stats();
                continue;
            }
            let (t0, sent) = *self.stream.get_or_insert((now, 0));
            let mut due = t0 + self.device.output_periods_ns(sent + 1);
            if now > due + MAX_BACKLOG_NS {
                // A real MTx never stalls: when the machine stalls the emulator its frames are sent late, in
                // a burst, as a host that was slow to read would find them queued in its UART buffer. Only a
                // stall longer than such a buffer holds is skipped (and counted).
                self.local.overruns += 1;
                let behind = (now - t0) / self.device.output_periods_ns(1).max(1);
                self.stream = Some((t0, behind));
                due = t0 + self.device.output_periods_ns(behind + 1);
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

    #[test]
    fn a_receiver_at_another_rate_never_sees_a_preamble() {
        let all: Vec<u8> = (0..=255).collect();
        let seen = misframed(&all);
        assert_eq!(seen.len(), all.len());
        assert!(!seen.contains(&wire::PREAMBLE));
        assert_ne!(seen, all);
    }

    /// On a pty the host's termios is what the emulator reads as the line's rate.
    #[test]
    fn the_host_baud_rate_is_read_from_the_slave() {
        let dir = std::env::temp_dir().join(format!("gaze-xsens-baud-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("imu.tty");
        let line = open_line(&link).unwrap();
        for baud in [115_200, 921_600, 4_800] {
            let host = serialport::new(link.to_string_lossy(), baud)
                .open_native()
                .unwrap();
            assert_eq!(line.host_baud(), baud);
            drop(host);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
