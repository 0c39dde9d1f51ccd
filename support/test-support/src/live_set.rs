//! A process set under the real supervisor, for end-to-end tests: started on a scratch instance with the
//! combined stimulus, asked over the supervisor's CLI as a user would, and shut down with a check that
//! nothing of it is left.

use crate::{ChildGuard, ScratchInstance, bin_dir, binary};
use gaze_common::bus::leftover_resources;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The binaries config/sim.toml runs, with the supervisor.
pub const SIM_SET_BINARIES: [&str; 7] = [
    "gaze-supervisor",
    "gaze-sim",
    "gaze-imu",
    "gaze-motor",
    "gaze-tracker",
    "gaze-fusion",
    "gaze-recorder",
];

/// How many processes config/sim.toml runs.
pub const SIM_SET_PROCESSES: usize = 6;

/// The repository's root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A file of the repository's `config/`.
pub fn config_file(name: &str) -> PathBuf {
    repo_root().join("config").join(name)
}

/// Waits until `f` holds, checking every 50 ms; panics naming `what` after `limit`.
pub fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A running set: its supervisor (asked to stop, then killed, and reaped on drop), its log, its instance.
pub struct LiveSet {
    pub sup: ChildGuard,
    /// The supervisor's stdout; its stderr is beside it (`.err`).
    pub log: PathBuf,
    /// Last: dropped after the supervisor was reaped.
    pub inst: ScratchInstance,
}

impl LiveSet {
    /// Starts the process set `set` on a fresh instance named from `tag`: the combined stimulus for 600 s
    /// (the tests stop it long before), `env` passed to every process. Returns at once; see
    /// [`LiveSet::wait_all_running`].
    pub fn spawn(tag: &str, set: &Path, env: &[(&str, &str)]) -> Self {
        Self::spawn_with(&bin_dir().join("gaze-supervisor"), tag, set, env)
    }

    /// As [`LiveSet::spawn`], with `supervisor` standing in for gaze-supervisor (a wrapper that runs it
    /// elsewhere: [`crate::netns::Namespaces::supervisor_dir`]).
    pub fn spawn_with(supervisor: &Path, tag: &str, set: &Path, env: &[(&str, &str)]) -> Self {
        for b in SIM_SET_BINARIES {
            binary(b);
        }
        let inst = ScratchInstance::new(tag).unwrap();
        let log = std::env::temp_dir().join(format!("{}.log", inst.name()));
        let sup = Command::new(supervisor)
            .args(["run", "--config"])
            .arg(set)
            .env("GAZE_INSTANCE", inst.name())
            .env("GAZE_EXPERIMENT", config_file("experiments/combined.toml"))
            .env("GAZE_DURATION", "600")
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(log.with_extension("err")).unwrap())
            .spawn()
            .unwrap();
        Self {
            sup: ChildGuard::with_grace(sup, Duration::from_secs(30)),
            log,
            inst,
        }
    }

    /// config/sim.toml, once every one of its processes runs.
    pub fn sim(tag: &str, env: &[(&str, &str)]) -> Self {
        let set = Self::spawn(tag, &config_file("sim.toml"), env);
        set.wait_all_running(SIM_SET_PROCESSES);
        set
    }

    /// Waits (90 s at most) until the supervisor answers and all `n` processes run.
    pub fn wait_all_running(&self, n: usize) {
        wait_for("every process running", Duration::from_secs(90), || {
            let s = self.status();
            s.len() == n && s.iter().all(|p| p["state"] == "running")
        });
    }

    /// `gaze-supervisor ctl ARGS` on this instance.
    pub fn ctl_output(&self, args: &[&str]) -> Output {
        Command::new(binary("gaze-supervisor"))
            .arg("ctl")
            .args(args)
            .env("GAZE_INSTANCE", self.inst.name())
            .output()
            .unwrap()
    }

    /// `ctl ARGS`'s output; panics with it if the request failed.
    pub fn ctl(&self, args: &[&str]) -> String {
        let out = self.ctl_output(args);
        assert!(
            out.status.success(),
            "ctl {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The set's status, one JSON object per process; empty while the supervisor does not answer.
    pub fn status(&self) -> Vec<serde_json::Value> {
        let out = self.ctl_output(&["status", "--json"]);
        if !out.status.success() {
            return Vec::new();
        }
        serde_json::from_slice(&out.stdout).unwrap_or_default()
    }

    /// Process `name`'s status; panics if the set has none of that name.
    pub fn process(&self, name: &str) -> serde_json::Value {
        let s = self.status();
        s.iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{name} in {s:?}"))
            .clone()
    }

    pub fn pid(&self, name: &str) -> i32 {
        self.process(name)["pid"].as_i64().unwrap() as i32
    }

    /// The supervisor's output so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
            + &std::fs::read_to_string(self.log.with_extension("err")).unwrap_or_default()
    }

    /// kill -9 of `name`; returns once the supervisor runs it again under another pid.
    pub fn kill_and_wait_for_restart(&self, name: &str) {
        let before = self.process(name);
        let pid = before["pid"].as_i64().unwrap() as i32;
        let restarts = before["restarts"].as_u64().unwrap();
        // SAFETY: a pid of the set this test started.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0, "kill {name}");
        wait_for(
            &format!("{name} restarted"),
            Duration::from_secs(60),
            || {
                let p = self.process(name);
                p["state"] == "running"
                    && p["restarts"].as_u64() > Some(restarts)
                    && p["pid"].as_i64() != Some(i64::from(pid))
            },
        );
    }

    /// `ctl shutdown`; every process of the set stops and nothing is left in shared memory.
    pub fn shut_down_clean(mut self) {
        let pids: Vec<i32> = self
            .status()
            .iter()
            .map(|p| p["pid"].as_i64().unwrap() as i32)
            .collect();
        self.ctl(&["shutdown"]);
        wait_for("supervisor exit", Duration::from_secs(60), || {
            self.sup.try_wait().unwrap().is_some()
        });
        for p in pids {
            // SAFETY: probing a pid.
            assert_ne!(
                unsafe { libc::kill(p, 0) },
                0,
                "process {p} still alive after down"
            );
        }
        let left = leftover_resources(&self.inst);
        assert!(left.is_empty(), "left behind: {left:?}\n{}", self.log());
    }
}
