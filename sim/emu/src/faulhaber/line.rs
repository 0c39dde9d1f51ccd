//! The bus on a pseudo-terminal, run by a thread until dropped, with faults on demand.
//!
//! The line is paced at the host's baud rate (a pty has no wire, but its two ends share one termios, so the
//! rate the host set on its end can be read): a command byte is taken as arriving 10 bits after the
//! previous one (or after it was read, if later), and a reply's last byte is written only when it would
//! have finished on the wire. So the bus budget the driver sees is the real one, and a drive set to another
//! rate with `BAUD` is heard again only once the host has switched too.

use super::bus::{DriveBus, EmuStats, Fault};
use super::drive::DriveSnapshot;
use super::wiring::EmuConfig;
use gaze_common::msg::JOINTS;
use serialport::{SerialPort, TTYPort};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Called from the bus thread after each step of the shafts with the joint angles (rad): the hook for a
/// simulator in another process to publish them. Keep it short; it runs on the bus's clock.
pub type PositionObserver = Box<dyn FnMut(&[Option<f64>; JOINTS]) + Send>;

struct Shared {
    bus: Mutex<DriveBus>,
    garbage: Mutex<Vec<u8>>,
    observer: Mutex<Option<PositionObserver>>,
    stop: AtomicBool,
}

impl Shared {
    fn bus(&self) -> MutexGuard<'_, DriveBus> {
        self.bus.lock().unwrap_or_else(|e| e.into_inner())
    }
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
        let baud = cfg.baud;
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
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name("faulhaber-bus".into())
            .spawn(move || run(master, slave, baud, &s))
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

    pub fn joint_positions(&self) -> [Option<f64>; JOINTS] {
        self.shared.bus().joint_positions()
    }

    pub fn drives(&self) -> Vec<DriveSnapshot> {
        self.shared.bus().drives()
    }

    pub fn drive(&self, address: u8) -> Option<DriveSnapshot> {
        self.shared.bus().drive(address)
    }

    pub fn stats(&self) -> EmuStats {
        self.shared.bus().stats()
    }

    pub fn set_observer(&self, f: PositionObserver) {
        *self
            .shared
            .observer
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = Some(f);
    }

    pub fn inject(&self, fault: Fault) {
        if let Fault::Garbage(bytes) = &fault {
            self.shared.bus().count_garbage();
            self.shared
                .garbage
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .extend(bytes);
        }
        self.shared.bus().inject(&fault);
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

/// One byte's time on the line at `baud` (10 bits, 8N1).
fn byte_time(baud: u32) -> Duration {
    Duration::from_secs_f64(10.0 / f64::from(baud))
}

/// The bus thread: take bytes at the host's rate, answer, step the shafts. `baud` is the rate until the
/// host has set one.
fn run(mut master: TTYPort, slave: TTYPort, baud: u32, s: &Shared) {
    // `slave` stays open so the pty is not hung up when the driver closes and reopens it.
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
        let host_baud = slave.baud_rate().ok().filter(|b| *b > 0).unwrap_or(baud);
        s.bus().set_host_baud(host_baud);
        let byte = byte_time(host_baud);
        for &b in &buf[..n] {
            rx_clock += byte;
            // A command acts when its CR has arrived; the bytes before it only need their time counted.
            if b == b'\r' {
                sleep_until(rx_clock);
                step(s, &mut last, &mut out);
            }
            s.bus().push(b, &mut out);
            if !out.is_empty() {
                send(s, &mut master, &mut out, byte, &mut tx_clock);
            }
        }
        out.extend(std::mem::take(
            &mut *s.garbage.lock().unwrap_or_else(|e| e.into_inner()),
        ));
        step(s, &mut last, &mut out);
        if !out.is_empty() {
            send(s, &mut master, &mut out, byte, &mut tx_clock);
        }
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
    s.bus().count_tx(out.len());
    out.clear();
}

/// Steps the shafts to now; their asynchronous responses go to `out`.
fn step(s: &Shared, last: &mut Instant, out: &mut Vec<u8>) {
    let now = Instant::now();
    let dt = now - *last;
    *last = now;
    let positions = {
        let mut bus = s.bus();
        bus.advance(dt.as_secs_f64(), out);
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
