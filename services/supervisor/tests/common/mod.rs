//! What the supervisor's end-to-end tests share: a supervisor process on its own instance, with its set
//! file and log in a directory of its own, and the control calls made to it.
// Each test binary uses a part of it.
#![allow(dead_code)]

use gaze_common::bus::Instance;
use gaze_common::msg::{ControlKind, ControlRequest, ControlResponse};
use gaze_supervisor::control;
use gaze_test_support::{ChildGuard, binary, unique_name};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

pub fn supervisor_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_gaze-supervisor"))
}

/// gaze-stub is a gaze-sim binary, in the same target directory (`scripts/test` builds every binary of the
/// workspace before the tests; a nested cargo build here would rebuild with other features and take minutes).
pub fn stub_bin() -> PathBuf {
    binary("gaze-stub")
}

/// Not a `ScratchInstance`: the supervisor removes the instance's domain segment when it stops.
pub fn unique_instance() -> Instance {
    Instance::new(&unique_name("t")).unwrap()
}

pub const SUPERVISOR: &str = r#"
[supervisor]
run_dir = "${RUN}"
heartbeat_timeout_ms = 2000
ready_timeout_ms = 8000
stop_timeout_ms = 1000
backoff_initial_ms = 50
backoff_max_ms = 200
restart_limit = 3
restart_window_s = 60
output = "files"
"#;

/// A running supervisor; Drop stops it (SIGTERM, then SIGKILL) and reaps it. Its children get SIGTERM
/// from their parent-death signal if it is killed.
pub struct Sup {
    pub child: ChildGuard,
    pub instance: Instance,
    pub dir: PathBuf,
}

impl Sup {
    pub fn start(set: &str) -> Sup {
        Self::start_on(unique_instance(), set)
    }

    /// On a given instance (its directory is derived from the name: the same for the same instance).
    pub fn start_on(instance: Instance, set: &str) -> Sup {
        let dir = Self::dir_for(&instance);
        let text = SUPERVISOR.replace("${RUN}", &dir.join("run").display().to_string())
            + &set.replace("STUB", &stub_bin().display().to_string());
        let file = dir.join("set.toml");
        std::fs::write(&file, text).unwrap();
        Self::run(instance, &file, |_| {})
    }

    /// The test's directory for `instance`, created.
    pub fn dir_for(instance: &Instance) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("gaze-sup-{}", instance.name()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// `gaze-supervisor run --config file` on `instance`, in the instance's directory (its working
    /// directory and log), `adjust` adding to its command.
    pub fn run(instance: Instance, file: &Path, adjust: impl FnOnce(&mut Command)) -> Sup {
        let dir = Self::dir_for(&instance);
        let mut cmd = Command::new(supervisor_bin());
        cmd.args(["run", "--config"])
            .arg(file)
            .current_dir(&dir)
            .env(Instance::ENV, instance.name())
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("supervisor.log")).unwrap());
        adjust(&mut cmd);
        let child = ChildGuard::with_grace(cmd.spawn().unwrap(), Duration::from_secs(15));
        Sup {
            child,
            instance,
            dir,
        }
    }

    pub fn call(&self, kind: ControlKind, name: &str) -> ControlResponse {
        self.send(control::request(kind, name))
    }

    pub fn send(&self, request: ControlRequest) -> ControlResponse {
        control::call(&self.instance, request, Duration::from_secs(30))
            .unwrap_or_else(|e| panic!("{e}\n{}", self.log()))
    }

    pub fn status(&self) -> Vec<control::StatusRow> {
        control::rows(self.call(ControlKind::Status, "").processes())
    }

    pub fn row(&self, name: &str) -> control::StatusRow {
        self.status()
            .into_iter()
            .find(|r| r.name == name)
            .unwrap_or_else(|| panic!("no process {name}"))
    }

    /// Polls status until `f` holds, for at most `secs` (the supervisor may still be coming up).
    pub fn wait_for(
        &self,
        secs: u64,
        what: &str,
        f: impl Fn(&[control::StatusRow]) -> bool,
    ) -> Vec<control::StatusRow> {
        let end = Instant::now() + Duration::from_secs(secs);
        loop {
            let rows = control::call(
                &self.instance,
                control::request(ControlKind::Status, ""),
                Duration::from_secs(5),
            )
            .map(|r| control::rows(r.processes()))
            .unwrap_or_default();
            if !rows.is_empty() && f(&rows) {
                return rows;
            }
            assert!(
                Instant::now() < end,
                "timed out waiting for {what}: {rows:#?}\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn wait_exit(&mut self, secs: u64) -> std::process::ExitStatus {
        self.child
            .wait_timeout(Duration::from_secs(secs))
            .unwrap_or_else(|| panic!("supervisor did not exit\n{}", self.log()))
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(self.dir.join("supervisor.log")).unwrap_or_default()
    }
}

pub fn all_running(rows: &[control::StatusRow]) -> bool {
    !rows.is_empty() && rows.iter().all(|r| r.state == "running" && r.pid != 0)
}

pub fn alive(pid: u32) -> bool {
    // A reaped child's pid no longer exists (ESRCH); a zombie would still count as alive here.
    // SAFETY: signal 0 only checks for existence.
    unsafe { libc::kill(pid as i32, 0) == 0 }
}
