//! The emulated Faulhaber bus. It is not one of the supervisor's children: it sends no heartbeat (the
//! supervisor would call it hung) and its stdin is where the serial faults are typed, so gaze-soak supervises
//! it itself.

use super::child::{self, dies_with_us};
use anyhow::{Context as _, bail};
use gaze_common::rt;
use gaze_test_support::ChildGuard;
use std::io::Write as _;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

/// Where and how the bus emulator runs: as config/sim.toml runs gaze-sim and its emulators (CPU 0, FIFO 20,
/// below the hot path's), since it stands in for hardware no process can slow down. Unprioritised, a loaded
/// machine starves it and gaze-motor's writes to its pty wait past the command deadline: two 1-minute soaks
/// beside two busy loops executed 9 and 19 such stale commands, the same two at FIFO 20 none.
const BUS_CPUS: [usize; 1] = [0];
const BUS_FIFO: i32 = 20;
/// How long a stopped emulator has to exit before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// One life of the emulated Faulhaber bus, with its stdin for faults.
struct Emulator {
    guard: ChildGuard,
    stdin: ChildStdin,
    /// A write to its stdin failed: it takes no more faults.
    deaf: bool,
}

fn start_emulator(bin: &Path, motors: &Path, link: &Path, log: &Path) -> anyhow::Result<Emulator> {
    let _ = std::fs::remove_file(link);
    let logf = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)?;
    let cpus = rt::usable_cpus("bus emulator", &BUS_CPUS);
    let mut cmd = Command::new(bin);
    // SAFETY: sched_setaffinity and sched_setscheduler only, on memory allocated before the fork. Best
    // effort, as the supervisor places its children: checked below.
    unsafe {
        cmd.pre_exec(move || {
            let _ = rt::pin_to_cpus(&cpus);
            let _ = rt::set_fifo(BUS_FIFO);
            Ok(())
        })
    };
    let mut child = dies_with_us(&mut cmd)
        .arg("--config")
        .arg(motors)
        .arg("--link")
        .arg(link)
        .stdin(Stdio::piped())
        .stdout(logf.try_clone()?)
        .stderr(logf)
        .spawn()
        .with_context(|| format!("start {}", bin.display()))?;
    // SAFETY: reads the scheduling policy of our own child.
    if unsafe { libc::sched_getscheduler(child.id() as i32) } != libc::SCHED_FIFO {
        tracing::warn!(
            priority = BUS_FIFO,
            "the bus emulator runs SCHED_OTHER (no CAP_SYS_NICE?): on a loaded machine it delays the motor's writes"
        );
    }
    let stdin = child.stdin.take().context("emulator stdin")?;
    let emu = Emulator {
        guard: ChildGuard::with_grace(child, STOP_GRACE),
        stdin,
        deaf: false,
    };
    let start = Instant::now();
    while !link.exists() {
        if start.elapsed() > Duration::from_secs(10) {
            bail!("the bus emulator made no {} in 10 s", link.display());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(emu)
}

/// The emulated bus, supervised by gaze-soak as the supervisor does the others: whenever it is found down,
/// killed on schedule or not, it is started again at once. Stopped when dropped.
pub struct BusEmulator {
    bin: PathBuf,
    motors: PathBuf,
    link: PathBuf,
    log: PathBuf,
    running: Option<Emulator>,
    /// Every pid it had, in order.
    pids: Vec<u32>,
}

impl BusEmulator {
    pub fn new(bin: PathBuf, motors: PathBuf, link: PathBuf, log: PathBuf) -> Self {
        Self {
            bin,
            motors,
            link,
            log,
            running: None,
            pids: Vec::new(),
        }
    }

    pub fn pid(&self) -> Option<u32> {
        self.running.as_ref().map(|e| e.guard.id())
    }

    pub fn start(&mut self) -> anyhow::Result<()> {
        let e = start_emulator(&self.bin, &self.motors, &self.link, &self.log)?;
        self.pids.push(e.guard.id());
        self.running = Some(e);
        Ok(())
    }

    /// Starts it if it is down; if that fails it stays down, to be tried again at the next call.
    pub fn ensure_running(&mut self) {
        if self.running.is_none()
            && let Err(e) = self.start()
        {
            tracing::error!("bus emulator: {e:#}");
        }
    }

    /// The scheduled kill: SIGKILL, reaped.
    pub fn kill(&mut self) {
        if let Some(mut e) = self.running.take() {
            let _ = e.guard.kill();
            let _ = e.guard.wait();
        }
    }

    /// Types one fault line; false when it could not (the bus is down or its stdin closed).
    pub fn send(&mut self, line: &str) -> bool {
        let Some(e) = self.running.as_mut() else {
            return false;
        };
        match writeln!(e.stdin, "{line}") {
            Ok(()) => true,
            Err(err) => {
                tracing::warn!(line, "bus emulator's stdin: {err}");
                e.deaf = true;
                false
            }
        }
    }

    /// The pid and the end of the running emulator, if it ended, or if it can take no more faults (it is
    /// stopped here then); it is down from then until `ensure_running`.
    pub fn ended(&mut self) -> Option<(u32, String)> {
        let e = self.running.as_mut()?;
        let how = match e.guard.try_wait() {
            Ok(Some(status)) => status.to_string(),
            _ if e.deaf => {
                child::stop(&mut e.guard, Duration::from_secs(1));
                "its stdin closed; stopped by gaze-soak".to_string()
            }
            _ => return None,
        };
        let pid = e.guard.id();
        self.running = None;
        Some((pid, how))
    }

    /// Stops the running emulator; every pid it had, in order.
    pub fn stop(mut self) -> Vec<u32> {
        self.running = None;
        std::mem::take(&mut self.pids)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::child::alive;
    use std::os::unix::fs::PermissionsExt as _;

    /// A stand-in for gaze-emu-faulhaber in a directory of its own: a shell script, run as
    /// `BIN --config FILE --link LINK` (so the link is `$4`).
    fn fake_bus(name: &str, script: &str) -> (BusEmulator, PathBuf) {
        let dir = std::env::temp_dir().join(format!("gaze-soak-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bin = dir.join("fake-emu");
        std::fs::write(&bin, format!("#!/bin/sh\n{script}\n")).unwrap();
        std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
        let bus = BusEmulator::new(
            bin,
            dir.join("motors.toml"),
            dir.join("motors.tty"),
            dir.join("bus.log"),
        );
        (bus, dir)
    }

    /// Waits until `pid` (a child of ours) has exited and is not reaped yet.
    fn wait_zombie(pid: u32) {
        let start = Instant::now();
        loop {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
            let state = stat.rsplit(')').next().unwrap().trim_start();
            if state.starts_with('Z') {
                return;
            }
            assert!(start.elapsed() < Duration::from_secs(30), "{pid}: {stat}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn a_bus_killed_by_someone_else_refuses_the_next_fault_and_is_started_again() {
        let (mut bus, dir) = fake_bus("killed", r#": > "$4"; exec sleep 600"#);
        bus.start().unwrap();
        let first = bus.pid().unwrap();
        assert!(bus.send("garbage"));
        // SAFETY: our own child.
        unsafe { libc::kill(first as i32, libc::SIGKILL) };
        wait_zombie(first);
        // Its stdin has no reader any more: the write fails (EPIPE), which is no error of the soak.
        assert!(!bus.send("garbage"));
        let (pid, how) = bus.ended().expect("the killed bus is found ended");
        assert_eq!(pid, first);
        assert!(how.contains("SIGKILL"), "{how}");
        assert!(!bus.send("garbage"), "a bus that is down takes no fault");
        bus.ensure_running();
        let second = bus.pid().expect("started again");
        assert_ne!(second, first);
        assert!(bus.send("garbage"));
        assert!(bus.ended().is_none());
        assert_eq!(bus.stop(), [first, second]);
        assert!(!alive(second));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_bus_whose_stdin_closed_is_stopped_and_started_again() {
        // Closes its stdin before it makes its link, then lives on: it can take no fault.
        let (mut bus, dir) = fake_bus("deaf", r#"exec 0<&-; : > "$4"; exec sleep 600"#);
        bus.start().unwrap();
        let first = bus.pid().unwrap();
        assert!(bus.ended().is_none(), "alive and not known deaf yet");
        // The pipe has no reader once the shell closed its end, but a child another test forks at that
        // moment holds a copy until its exec: a write may still go in, once (failed 1 run in 30 or so).
        let end = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while bus.send("garbage") {
            assert!(
                std::time::Instant::now() < end,
                "writes to a deaf bus go on succeeding"
            );
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let (pid, how) = bus.ended().expect("a deaf bus is ended");
        assert_eq!(
            (pid, how.as_str()),
            (first, "its stdin closed; stopped by gaze-soak")
        );
        assert!(!alive(first));
        bus.ensure_running();
        assert!(bus.pid().is_some_and(|p| p != first));
        drop(bus);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
