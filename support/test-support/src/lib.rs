//! What the tests and benches of every crate share: [`ChildGuard`] for the processes they start,
//! [`bin_dir`] and [`binary`] for the workspace's binaries, [`ScratchInstance`] for an iceoryx2 instance of
//! their own; [`live_set`] for a process set under the real supervisor; [`netns`] for two network
//! namespaces joined by a veth pair; [`tmux`] for a dashboard in a real terminal. For tests, benches and examples
//! only: no service depends on this crate.

pub mod live_set;
pub mod netns;
pub mod tmux;

use gaze_common::bus::{BusError, Instance, remove_domain_segment};
use std::ops::{Deref, DerefMut};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// A child process that is stopped and reaped when the guard is dropped, however the test ends: killed
/// (SIGKILL), or with [`ChildGuard::with_grace`] first asked to stop (SIGTERM). Derefs to the [`Child`].
pub struct ChildGuard {
    child: Child,
    /// How long a SIGTERM on drop has before the SIGKILL; `None`: SIGKILL at once.
    grace: Option<Duration>,
}

impl ChildGuard {
    /// Kills the child on drop.
    pub fn new(child: Child) -> Self {
        Self { child, grace: None }
    }

    /// Sends a running child SIGTERM on drop and kills it if it has not exited after `grace`: for a
    /// process that removes its resources when it stops.
    pub fn with_grace(child: Child, grace: Duration) -> Self {
        Self {
            child,
            grace: Some(grace),
        }
    }

    /// Sends `sig` to the child, which must not have been reaped yet.
    pub fn signal(&self, sig: libc::c_int) {
        assert_eq!(self.kill_with(sig), 0, "kill -{sig} {}", self.child.id());
    }

    /// SIGSTOP, then waits up to `timeout` until the child is in the stopped state (a stop takes effect
    /// when the kernel next schedules it); panics if it is not by then. SIGCONT continues it.
    pub fn suspend(&self, timeout: Duration) {
        self.signal(libc::SIGSTOP);
        let end = Instant::now() + timeout;
        while self.state() != Some('T') {
            assert!(
                Instant::now() < end,
                "pid {} never stopped: state {:?}",
                self.child.id(),
                self.state()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The process state letter in /proc/PID/stat (`T` when stopped by a signal).
    fn state(&self) -> Option<char> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).ok()?;
        stat.rsplit(')').next()?.trim_start().chars().next()
    }

    /// Waits up to `timeout` for the child to exit; its status, or `None` if it still runs.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("waiting for a child") {
                return Some(status);
            }
            if Instant::now() >= end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM, then waits up to `timeout` for the child to exit; its status, or `None` if it still runs.
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        self.signal(libc::SIGTERM);
        self.wait_timeout(timeout)
    }

    /// kill(2) of the child; its return value.
    fn kill_with(&self, sig: libc::c_int) -> libc::c_int {
        // SAFETY: kill(2) on the pid of our own child; the caller knows it is not reaped yet.
        unsafe { libc::kill(self.child.id() as libc::pid_t, sig) }
    }
}

impl Deref for ChildGuard {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.child
    }
}

impl DerefMut for ChildGuard {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.child
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        match self.grace {
            Some(grace) => gaze_common::child::stop(&mut self.child, grace),
            None => {
                let _ = self.child.kill();
                let _ = self.child.wait();
            }
        }
    }
}

pub use gaze_common::bin_dir::bin_dir;

/// The path of the workspace's binary `name` in [`bin_dir`]; panics, naming it, if it has not been built.
/// Tests use it for another crate's binaries (their own are in `CARGO_BIN_EXE_<name>`): cargo does not
/// build those for a test, `scripts/test` builds them all first.
/// Starts `cmd` on `instance`, its stdout to `log` and its stderr to `log.err`, asked to stop (SIGTERM, 10 s
/// grace) when the guard is dropped.
pub fn spawn_logged(mut cmd: Command, instance: &Instance, log: &Path) -> ChildGuard {
    let child = cmd
        .env(Instance::ENV, instance.name())
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(log).unwrap())
        .stderr(std::fs::File::create(log.with_extension("err")).unwrap())
        .spawn()
        .unwrap();
    ChildGuard::with_grace(child, Duration::from_secs(10))
}

pub fn binary(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace --bins` first (scripts/test does)",
        path.display()
    );
    path
}

/// The command of gaze-motor with the configuration `config` on the serial port `port` (an emulator's pty),
/// in `instance`, stdin closed.
pub fn motor_command(
    config: &std::path::Path,
    port: &std::path::Path,
    instance: &Instance,
) -> std::process::Command {
    let mut c = std::process::Command::new(binary("gaze-motor"));
    c.arg("--config")
        .arg(config)
        .arg("--port")
        .arg(port)
        .env(Instance::ENV, instance.name())
        .stdin(std::process::Stdio::null());
    c
}

/// [`motor_command`] started.
pub fn motor_process(
    config: &std::path::Path,
    port: &std::path::Path,
    instance: &Instance,
) -> ChildGuard {
    ChildGuard::new(motor_command(config, port, instance).spawn().unwrap())
}

/// An instance name no other test or bench run uses: `<tag><pid>x<n>`, `n` counting up in this process;
/// a `tag` of at most 12 characters fits.
pub fn unique_name(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "{tag}{}x{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A uniquely named instance for one test or benchmark run that removes the domain segment when dropped,
/// so runs leave nothing in /dev/shm. It must outlive every port and process of the instance: declare it
/// before them (locals drop in reverse order), or as a struct's last field (fields drop in order).
pub struct ScratchInstance(Instance);

impl ScratchInstance {
    /// Named by [`unique_name`].
    pub fn new(tag: &str) -> Result<Self, BusError> {
        Instance::new(&unique_name(tag)).map(Self)
    }
}

impl Deref for ScratchInstance {
    type Target = Instance;
    fn deref(&self) -> &Instance {
        &self.0
    }
}

impl Drop for ScratchInstance {
    fn drop(&mut self) {
        // SAFETY: by the contract above, every port and process of the instance is gone by now.
        if let Err(e) = unsafe { remove_domain_segment(&self.0) } {
            eprintln!("instance {}: {e}", self.0.name());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};

    #[test]
    fn scratch_instances_are_distinct() {
        let (a, b) = (
            ScratchInstance::new("s").unwrap(),
            ScratchInstance::new("s").unwrap(),
        );
        assert_ne!(a.name(), b.name());
    }

    /// The child is gone, not a zombie: the guard reaped it.
    fn reaped(pid: u32) -> bool {
        !std::path::Path::new(&format!("/proc/{pid}")).exists()
    }

    #[test]
    fn a_dropped_guard_kills_and_reaps() {
        let guard = ChildGuard::new(Command::new("sleep").arg("60").spawn().unwrap());
        let pid = guard.id();
        drop(guard);
        assert!(reaped(pid));
    }

    #[test]
    fn a_guard_with_grace_kills_a_child_that_ignores_sigterm() {
        let mut child = Command::new("sh")
            .args([
                "-c",
                "trap '' TERM; echo ready; while :; do sleep 0.1; done",
            ])
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        // SIGTERM only once the shell ignores it.
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert_eq!(line, "ready\n");
        let mut guard = ChildGuard::with_grace(child, Duration::from_millis(200));
        assert_eq!(guard.terminate(Duration::from_millis(100)), None);
        let pid = guard.id();
        drop(guard);
        assert!(reaped(pid));
    }

    #[test]
    fn a_suspended_child_continues_and_stops_on_sigterm() {
        use std::os::unix::process::ExitStatusExt;
        let mut guard = ChildGuard::new(Command::new("sleep").arg("60").spawn().unwrap());
        guard.suspend(Duration::from_secs(20));
        guard.signal(libc::SIGCONT);
        let status = guard
            .terminate(Duration::from_secs(20))
            .expect("sleep stops on SIGTERM");
        assert_eq!(status.signal(), Some(libc::SIGTERM));
    }
}
