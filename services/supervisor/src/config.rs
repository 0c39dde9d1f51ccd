//! The process set: a TOML file naming every process, how to start it, where to pin it, how to restart it,
//! which of them a control request may stop, the tracker algorithms a swap may start, and the safe state
//! of the drives when the critical path fails.
//!
//! Pure: parsing, validation, substitution and start order; no IO beyond `load`.

use gaze_common::config::{ConfigError, Invalid, Validate, in_range_u};
use gaze_common::msg::MAX_PROCESSES;
use gaze_common::runtime_dir;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// When a process that exited is started again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// After any exit the supervisor did not ask for.
    Always,
    /// After a non-zero exit, a signal, or a hang.
    OnFailure,
    Never,
}

/// Where children's stdout and stderr go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Output {
    /// The supervisor's own terminal.
    #[default]
    Inherit,
    /// `${RUN_DIR}/logs/<name>.log`, appended.
    Files,
}

/// Whether a control request may stop or restart a process (the supervisor's own policy restarts, and the
/// set's shutdown, are not requests).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum StopRequest {
    #[default]
    Allowed,
    /// Only a request that carries the force flag (`--force`): the critical path.
    WithForce,
    /// Never: only a failure, the restart policy or the shutdown stops it.
    Refused,
}

/// What the drives are left doing in the safe state (passed on as `--safe-state hold|disable`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Drives {
    /// Each drive that is enabled holds the position it stands at.
    Hold,
    /// Each drive's power stage off (`DI`): the joints are free.
    Disable,
}

impl Drives {
    pub fn name(self) -> &'static str {
        match self {
            Drives::Hold => "hold",
            Drives::Disable => "disable",
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Run directory (pseudo-terminal links, logs), made private to the user; `${RUNTIME_DIR}` (the
    /// per-user runtime directory) and `${INSTANCE}` are substituted.
    #[serde(default = "default_run_dir")]
    pub run_dir: String,
    /// A running process whose last heartbeat is older than this is hung.
    #[serde(default = "default_heartbeat_timeout")]
    pub heartbeat_timeout_ms: u64,
    /// A started process that has not sent its first heartbeat by then is hung.
    #[serde(default = "default_ready_timeout")]
    pub ready_timeout_ms: u64,
    /// SIGTERM, then SIGKILL after this long.
    #[serde(default = "default_stop_timeout")]
    pub stop_timeout_ms: u64,
    /// First restart delay; doubles on each consecutive failure up to `backoff_max_ms`.
    #[serde(default = "default_backoff_initial")]
    pub backoff_initial_ms: u64,
    #[serde(default = "default_backoff_max")]
    pub backoff_max_ms: u64,
    /// More than this many restarts within `restart_window_s` and the process is failed.
    #[serde(default = "default_restart_limit")]
    pub restart_limit: u32,
    #[serde(default = "default_restart_window")]
    pub restart_window_s: u64,
    #[serde(default)]
    pub output: Output,
    /// The longest any CPU may take to wake from idle, µs, requested while the supervisor runs (see
    /// `wake`); 0 makes idle CPUs poll. Absent: no request. Best effort: without root it is logged.
    #[serde(default)]
    pub cpu_wake_latency_us: Option<u32>,
    /// CPUs of the supervisor itself (best effort; the systemd unit's `CPUAffinity`). Absent: unpinned.
    #[serde(default)]
    pub cpus: Option<Vec<usize>>,
}

fn default_run_dir() -> String {
    runtime_dir::DEFAULT_RUN_DIR.into()
}
fn default_heartbeat_timeout() -> u64 {
    1000
}
fn default_ready_timeout() -> u64 {
    10_000
}
fn default_stop_timeout() -> u64 {
    3000
}
fn default_backoff_initial() -> u64 {
    200
}
fn default_backoff_max() -> u64 {
    5000
}
fn default_restart_limit() -> u32 {
    5
}
fn default_restart_window() -> u64 {
    60
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            run_dir: default_run_dir(),
            heartbeat_timeout_ms: default_heartbeat_timeout(),
            ready_timeout_ms: default_ready_timeout(),
            stop_timeout_ms: default_stop_timeout(),
            backoff_initial_ms: default_backoff_initial(),
            backoff_max_ms: default_backoff_max(),
            restart_limit: default_restart_limit(),
            restart_window_s: default_restart_window(),
            output: Output::default(),
            cpu_wake_latency_us: None,
            cpus: None,
        }
    }
}

/// How the tracker is hot-swapped (`swap tracker --algo ALGO`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwapConfig {
    /// The process that is swapped.
    pub process: String,
    /// The algorithms a swap may start, each with its command (the process variables are substituted):
    /// a request names one of them and carries no command of its own.
    pub algos: BTreeMap<String, Vec<String>>,
    /// How long the new tracker has to publish before the swap is abandoned (the old one keeps running).
    #[serde(default = "default_swap_timeout")]
    pub timeout_ms: u64,
    /// A target stream with no observation for this long is silent (no camera frames, say): a new tracker
    /// then need not publish before the swap commits, only heartbeat.
    #[serde(default = "default_silent_stream")]
    pub silent_stream_ms: u64,
}

fn default_swap_timeout() -> u64 {
    10_000
}

fn default_silent_stream() -> u64 {
    1_000
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessConfig {
    pub name: String,
    /// Program and arguments; `${RUN_DIR}`, `${CONFIG_DIR}`, `${BIN_DIR}`, `${INSTANCE}`, `${NAME}`,
    /// `${TRACKER_ID}` are substituted.
    pub cmd: Vec<String>,
    /// CPUs to pin to before exec (best effort).
    #[serde(default)]
    pub cpus: Option<Vec<usize>>,
    /// SCHED_FIFO priority (1..99) before exec (best effort).
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    #[serde(default = "default_policy")]
    pub restart: RestartPolicy,
    /// Processes that must be running (first heartbeat seen) before this one starts; stopped after it.
    #[serde(default)]
    pub after: Vec<String>,
    /// Extra environment.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Whether a control request may stop or restart it.
    #[serde(default)]
    pub stop_request: StopRequest,
}

/// What the supervisor does when the critical path fails: stops the set, runs the bus process's command
/// with `--safe-state <drives>` appended while the bus is its own, and exits with [`SAFE_STATE_EXIT`].
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafeStateConfig {
    /// The process that owns the motor bus (gaze-motor).
    pub process: String,
    pub drives: Drives,
    /// Any of these failed (past its restart limit, or `restart = "never"` and exited with an error).
    #[serde(default)]
    pub when_failed: Vec<String>,
    /// No `eye_command` for this long, once one has been seen (absent: not watched).
    #[serde(default)]
    pub command_silence_ms: Option<u64>,
    /// How long the safe-state command may take before it is killed (and the state counts as unconfirmed).
    #[serde(default = "default_safe_state_timeout")]
    pub timeout_ms: u64,
}

/// The supervisor's exit status after it entered the safe state.
pub const SAFE_STATE_EXIT: i32 = 3;

fn default_safe_state_timeout() -> u64 {
    10_000
}

fn default_policy() -> RestartPolicy {
    RestartPolicy::Always
}

/// A whole process set.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSet {
    #[serde(default)]
    pub supervisor: SupervisorConfig,
    #[serde(default)]
    pub swap: Option<SwapConfig>,
    #[serde(default)]
    pub safe_state: Option<SafeStateConfig>,
    #[serde(default)]
    pub process: Vec<ProcessConfig>,
}

/// Variables a command may use.
pub const VARIABLES: [&str; 6] = [
    "RUN_DIR",
    "CONFIG_DIR",
    "BIN_DIR",
    "INSTANCE",
    "NAME",
    "TRACKER_ID",
];

/// Replaces `${VAR}` from `vars`; an unknown or unterminated variable is an error naming it.
pub fn substitute(text: &str, vars: &dyn Fn(&str) -> Option<String>) -> Result<String, String> {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(start) = rest.find("${") {
        out.push_str(&rest[..start]);
        let after = &rest[start + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| format!("unterminated `${{` in {text:?}"))?;
        let var = &after[..end];
        out.push_str(&vars(var).ok_or_else(|| {
            format!(
                "unknown variable `${{{var}}}` in {text:?}; known: {}",
                VARIABLES.join(", ")
            )
        })?);
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

fn check_command(key: &str, words: &[String]) -> Result<(), Invalid> {
    if words.first().is_none_or(|w| w.is_empty()) {
        return Err(Invalid::new(key, "needs at least the program"));
    }
    for (i, w) in words.iter().enumerate() {
        substitute(w, &|v| VARIABLES.contains(&v).then(String::new))
            .map_err(|m| Invalid::new(format!("{key}[{i}]"), m))?;
    }
    Ok(())
}

/// A process or algorithm name: what a control request may carry.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() < 32
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

impl Validate for SupervisorConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let w = |e: Invalid| e.within("supervisor");
        in_range_u(
            "heartbeat_timeout_ms",
            self.heartbeat_timeout_ms,
            200,
            600_000,
        )
        .map_err(w)?;
        in_range_u("ready_timeout_ms", self.ready_timeout_ms, 200, 600_000).map_err(w)?;
        in_range_u("stop_timeout_ms", self.stop_timeout_ms, 50, 600_000).map_err(w)?;
        in_range_u("backoff_initial_ms", self.backoff_initial_ms, 0, 600_000).map_err(w)?;
        in_range_u(
            "backoff_max_ms",
            self.backoff_max_ms,
            self.backoff_initial_ms,
            3_600_000,
        )
        .map_err(w)?;
        in_range_u("restart_limit", self.restart_limit as u64, 0, 10_000).map_err(w)?;
        in_range_u("restart_window_s", self.restart_window_s, 1, 86_400).map_err(w)?;
        substitute(&self.run_dir, &|v| {
            runtime_dir::RUN_DIR_VARIABLES
                .contains(&v)
                .then(String::new)
        })
        .map_err(|m| Invalid::new("supervisor.run_dir", m))?;
        if let Some(us) = self.cpu_wake_latency_us {
            // Beyond 2000 s the kernel ignores it (its default).
            in_range_u("cpu_wake_latency_us", us.into(), 0, 2_000_000_000).map_err(w)?;
        }
        check_cpus("cpus", &self.cpus).map_err(w)
    }
}

fn check_cpus(key: &str, cpus: &Option<Vec<usize>>) -> Result<(), Invalid> {
    let Some(cpus) = cpus else { return Ok(()) };
    if cpus.is_empty() {
        return Err(Invalid::new(key, "empty; omit the key to run unpinned"));
    }
    for &c in cpus {
        in_range_u(key, c as u64, 0, 1023)?;
    }
    Ok(())
}

impl SwapConfig {
    fn check(&self, set: &ProcessSet) -> Result<(), Invalid> {
        if !set.process.iter().any(|p| p.name == self.process) {
            return Err(Invalid::new(
                "process",
                format!("{:?} is not a process of the set", self.process),
            ));
        }
        if self.algos.is_empty() {
            return Err(Invalid::new(
                "algos",
                "lists no algorithm: add `NAME = [\"program\", ...]`",
            ));
        }
        for (name, cmd) in &self.algos {
            if !valid_name(name) {
                return Err(Invalid::new(
                    format!("algos.{name}"),
                    "an algorithm name is 1-31 of [A-Za-z0-9_-]",
                ));
            }
            check_command(&format!("algos.{name}"), cmd)?;
        }
        in_range_u("timeout_ms", self.timeout_ms, 100, 600_000)?;
        in_range_u("silent_stream_ms", self.silent_stream_ms, 100, 600_000)
    }

    /// The algorithm names, for an answer that refuses another.
    pub fn algo_names(&self) -> String {
        self.algos.keys().cloned().collect::<Vec<_>>().join(", ")
    }
}

impl SafeStateConfig {
    fn check(&self, set: &ProcessSet) -> Result<(), Invalid> {
        let known = |n: &String| set.process.iter().any(|p| &p.name == n);
        if !known(&self.process) {
            return Err(Invalid::new(
                "process",
                format!("{:?} is not a process of the set", self.process),
            ));
        }
        if let Some(bad) = self.when_failed.iter().find(|n| !known(n)) {
            return Err(Invalid::new(
                "when_failed",
                format!("{bad:?} is not a process of the set"),
            ));
        }
        if self.when_failed.is_empty() && self.command_silence_ms.is_none() {
            return Err(Invalid::new(
                "when_failed",
                "no trigger: name the processes whose failure is one, or set command_silence_ms",
            ));
        }
        if let Some(ms) = self.command_silence_ms {
            in_range_u("command_silence_ms", ms, 100, 600_000)?;
        }
        in_range_u("timeout_ms", self.timeout_ms, 500, 600_000)
    }
}

impl Validate for ProcessSet {
    fn validate(&self) -> Result<(), Invalid> {
        self.supervisor.validate()?;
        if self.process.is_empty() {
            return Err(Invalid::new("process", "the set has no [[process]]"));
        }
        // One status slot stays free for a tracker being swapped in.
        if self.process.len() >= MAX_PROCESSES {
            return Err(Invalid::new(
                "process",
                format!(
                    "{} processes: at most {} fit in a status reply",
                    self.process.len(),
                    MAX_PROCESSES - 1
                ),
            ));
        }
        for (i, p) in self.process.iter().enumerate() {
            let key = |k: &str| format!("process[{i}].{k}");
            if !valid_name(&p.name) || p.name == gaze_common::topics::heartbeat::SUPERVISOR {
                return Err(Invalid::new(
                    key("name"),
                    format!(
                        "{:?}: use 1-31 of [A-Za-z0-9_-], not `{}`",
                        p.name,
                        gaze_common::topics::heartbeat::SUPERVISOR
                    ),
                ));
            }
            if self.process[..i].iter().any(|q| q.name == p.name) {
                return Err(Invalid::new(
                    key("name"),
                    format!("{:?} is used twice", p.name),
                ));
            }
            check_command(&key("cmd"), &p.cmd)?;
            check_cpus(&key("cpus"), &p.cpus)?;
            if let Some(prio) = p.fifo_priority {
                in_range_u(&key("fifo_priority"), prio.max(0) as u64, 1, 99)?;
            }
            for dep in &p.after {
                if !self.process.iter().any(|q| &q.name == dep) || dep == &p.name {
                    return Err(Invalid::new(
                        key("after"),
                        format!("{dep:?} is not another process of the set"),
                    ));
                }
            }
        }
        if let Err(name) = start_order(&self.process) {
            let i = self
                .process
                .iter()
                .position(|p| p.name == name)
                .unwrap_or(0);
            return Err(Invalid::new(
                format!("process[{i}].after"),
                format!("dependency cycle through {name:?}"),
            ));
        }
        if let Some(s) = &self.swap {
            s.check(self).map_err(|e| e.within("swap"))?;
        }
        if let Some(s) = &self.safe_state {
            s.check(self).map_err(|e| e.within("safe_state"))?;
        }
        Ok(())
    }
}

/// Indices in start order: every process after its dependencies, otherwise in file order.
/// Err(name) of a process on a dependency cycle.
pub fn start_order(procs: &[ProcessConfig]) -> Result<Vec<usize>, String> {
    let mut order: Vec<usize> = Vec::with_capacity(procs.len());
    while order.len() < procs.len() {
        let next = (0..procs.len()).find(|&i| {
            !order.contains(&i)
                && procs[i]
                    .after
                    .iter()
                    .all(|d| order.iter().any(|&j| &procs[j].name == d))
        });
        match next {
            Some(i) => order.push(i),
            None => {
                let stuck = (0..procs.len()).find(|i| !order.contains(i)).unwrap_or(0);
                return Err(procs[stuck].name.clone());
            }
        }
    }
    Ok(order)
}

pub fn load(file: &Path) -> Result<ProcessSet, ConfigError> {
    gaze_common::config::load(file)
}

pub fn parse(text: &str, file: &Path) -> Result<ProcessSet, ConfigError> {
    gaze_common::config::parse(text, file)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
        [supervisor]
        stop_timeout_ms = 500
        [swap]
        process = "tracker"
        [swap.algos]
        centroid = ["${BIN_DIR}/gaze-tracker", "--algo", "centroid", "--id", "${TRACKER_ID}"]
        [safe_state]
        process = "imu"
        drives = "hold"
        when_failed = ["fusion"]
        [[process]]
        name = "fusion"
        cmd = ["fusion"]
        after = ["imu", "tracker"]
        stop_request = "with-force"
        [[process]]
        name = "imu"
        cmd = ["${BIN_DIR}/gaze-imu", "--tty", "${RUN_DIR}/imu.tty"]
        cpus = [0]
        restart = "on-failure"
        [[process]]
        name = "tracker"
        cmd = ["t", "--id", "${TRACKER_ID}"]
    "#;

    fn f() -> &'static Path {
        Path::new("config/test.toml")
    }

    fn err(text: &str) -> ConfigError {
        parse(text, f()).unwrap_err()
    }

    #[test]
    fn good_set_loads_with_defaults_and_orders_dependencies() {
        let s = parse(GOOD, f()).unwrap();
        assert_eq!(s.supervisor.stop_timeout_ms, 500);
        assert_eq!(s.supervisor.heartbeat_timeout_ms, 1000);
        assert_eq!(s.process[1].restart, RestartPolicy::OnFailure);
        assert_eq!(s.process[0].restart, RestartPolicy::Always);
        let order = start_order(&s.process).unwrap();
        assert_eq!(order, vec![1, 2, 0], "fusion after imu and tracker");
        assert_eq!(s.process[0].stop_request, StopRequest::WithForce);
        assert_eq!(s.process[1].stop_request, StopRequest::Allowed);
        let safe = s.safe_state.unwrap();
        assert_eq!((safe.drives, safe.timeout_ms), (Drives::Hold, 10_000));
        assert_eq!(safe.command_silence_ms, None);
        assert_eq!(s.swap.unwrap().algo_names(), "centroid");
    }

    #[test]
    fn swap_algorithms_are_names_with_commands() {
        let e = err(&GOOD.replace("centroid = [", "\"cent roid\" = ["));
        assert_eq!(e.key(), Some("swap.algos.cent roid"), "{e}");
        let e = err(&GOOD.replace("\"--algo\", \"centroid\", ", "\"${ALGO}\", "));
        assert_eq!(e.key(), Some("swap.algos.centroid[1]"), "{e}");
        let e = err(&GOOD.replace(
            "centroid = [\"${BIN_DIR}/gaze-tracker\", ",
            "centroid = [\"\", ",
        ));
        assert_eq!(e.key(), Some("swap.algos.centroid"), "{e}");
        let empty = GOOD.replace(
            "centroid = [\"${BIN_DIR}/gaze-tracker\", \"--algo\", \"centroid\", \"--id\", \"${TRACKER_ID}\"]",
            "",
        );
        let e = err(&empty);
        assert_eq!(e.key(), Some("swap.algos"), "{e}");
        // The old single command with ${ALGO} is gone.
        let e = err(&GOOD.replace("[swap.algos]", "algo_cmd = [\"t\"]\n[swap.algos]"));
        assert!(e.to_string().contains("algo_cmd"), "{e}");
    }

    #[test]
    fn stop_request_and_safe_state_keys_are_checked() {
        let e = err(&GOOD.replace("\"with-force\"", "\"maybe\""));
        assert_eq!(e.key(), Some("process[0].stop_request"), "{e}");
        let e = err(&GOOD.replace("drives = \"hold\"", "drives = \"brake\""));
        assert_eq!(e.key(), Some("safe_state.drives"), "{e}");
        let e = err(&GOOD.replace("process = \"imu\"", "process = \"motor\""));
        assert_eq!(e.key(), Some("safe_state.process"), "{e}");
        let e = err(&GOOD.replace("when_failed = [\"fusion\"]", "when_failed = [\"fusoin\"]"));
        assert_eq!(e.key(), Some("safe_state.when_failed"), "{e}");
        let e = err(&GOOD.replace("when_failed = [\"fusion\"]", ""));
        assert!(e.to_string().contains("no trigger"), "{e}");
        let silent = GOOD.replace("when_failed = [\"fusion\"]", "command_silence_ms = 50");
        assert_eq!(err(&silent).key(), Some("safe_state.command_silence_ms"));
        let silent = GOOD.replace("when_failed = [\"fusion\"]", "command_silence_ms = 2000");
        let s = parse(&silent, f()).unwrap().safe_state.unwrap();
        assert_eq!((s.command_silence_ms, s.when_failed.len()), (Some(2000), 0));
        let e = err(&GOOD.replace("stop_timeout_ms = 500", "stop_timeout_ms = 500\ncpus = []"));
        assert_eq!(e.key(), Some("supervisor.cpus"), "{e}");
    }

    #[test]
    fn unknown_key_is_named_with_file() {
        let e = err(&GOOD.replace("cpus = [0]", "cpu = [0]"));
        let s = e.to_string();
        assert!(s.contains("config/test.toml") && s.contains("cpu"), "{s}");
    }

    #[test]
    fn bad_policy_names_the_key() {
        let e = err(&GOOD.replace("\"on-failure\"", "\"sometimes\""));
        assert_eq!(e.key(), Some("process[1].restart"), "{e}");
    }

    #[test]
    fn unknown_dependency_and_cycles_are_named() {
        let e = err(&GOOD.replace("after = [\"imu\", \"tracker\"]", "after = [\"camera\"]"));
        assert_eq!(e.key(), Some("process[0].after"), "{e}");
        let cyc = GOOD.replace(
            "cmd = [\"t\", \"--id\", \"${TRACKER_ID}\"]",
            "cmd = [\"t\"]\nafter = [\"fusion\"]",
        );
        let e = err(&cyc);
        assert!(e.to_string().contains("cycle"), "{e}");
    }

    #[test]
    fn unknown_variable_is_named_with_its_index() {
        let e = err(&GOOD.replace("${RUN_DIR}/imu.tty", "${RUNDIR}/imu.tty"));
        assert_eq!(e.key(), Some("process[1].cmd[2]"), "{e}");
        assert!(e.to_string().contains("RUNDIR"), "{e}");
        let e = err(&GOOD.replace("[\"fusion\"]", "[\"fusion\", \"${ALGO}\"]"));
        assert_eq!(e.key(), Some("process[0].cmd[1]"), "{e}");
    }

    #[test]
    fn ranges_and_duplicates_are_checked() {
        let e = err(&GOOD.replace("cpus = [0]", "cpus = [0]\nfifo_priority = 120"));
        assert_eq!(e.key(), Some("process[1].fifo_priority"), "{e}");
        let e = err(&GOOD.replace("stop_timeout_ms = 500", "stop_timeout_ms = 1"));
        assert_eq!(e.key(), Some("supervisor.stop_timeout_ms"), "{e}");
        let wake = "stop_timeout_ms = 500\ncpu_wake_latency_us = 3000000000";
        let e = err(&GOOD.replace("stop_timeout_ms = 500", wake));
        assert_eq!(e.key(), Some("supervisor.cpu_wake_latency_us"), "{e}");
        let wake = "stop_timeout_ms = 500\ncpu_wake_latency_us = 0";
        let s = parse(&GOOD.replace("stop_timeout_ms = 500", wake), f()).unwrap();
        assert_eq!(s.supervisor.cpu_wake_latency_us, Some(0));
        let dup =
            "[[process]]\nname = \"a\"\ncmd = [\"x\"]\n[[process]]\nname = \"a\"\ncmd = [\"y\"]\n";
        let e = err(dup);
        assert_eq!(e.key(), Some("process[1].name"), "{e}");
        let e = err(&GOOD.replace("process = \"tracker\"", "process = \"tracer\""));
        assert_eq!(e.key(), Some("swap.process"), "{e}");
    }

    #[test]
    fn shipped_sets_are_valid_and_the_simulated_one_has_the_issue_names() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        let sim = load(&dir.join("sim.toml")).unwrap();
        let mut names: Vec<&str> = sim.process.iter().map(|p| p.name.as_str()).collect();
        names.sort_unstable();
        assert_eq!(
            names,
            ["fusion", "imu", "motor", "recorder", "sim", "tracker"]
        );
        let order = start_order(&sim.process).unwrap();
        let pos = |n: &str| {
            order
                .iter()
                .position(|&i| sim.process[i].name == n)
                .unwrap()
        };
        // Stopped in reverse: fusion before motor.
        assert!(pos("fusion") > pos("motor"));
        let robot = load(&dir.join("robot.toml")).unwrap();
        assert!(robot.process.iter().all(|p| p.name != "sim"));
        // The critical path is stopped by request only with --force, and its failure is a safe state.
        for set in [&sim, &robot] {
            for p in &set.process {
                let critical = ["imu", "fusion", "motor"].contains(&p.name.as_str());
                let want = if critical {
                    StopRequest::WithForce
                } else {
                    StopRequest::Allowed
                };
                assert_eq!(p.stop_request, want, "{}", p.name);
            }
            let safe = set.safe_state.as_ref().unwrap();
            assert_eq!(safe.process, "motor");
            assert_eq!(safe.when_failed, ["motor", "fusion"]);
            assert!(safe.command_silence_ms.is_some());
            let swap = set.swap.as_ref().unwrap();
            assert_eq!(swap.algo_names(), "centroid, triangle");
        }
        // The soak restarts every process by request, on a schedule, and must survive any failure.
        for file in ["soak.toml", "soak-120.toml"] {
            let soak = load(&dir.join(file)).unwrap();
            assert!(soak.safe_state.is_none(), "{file}");
            assert!(
                soak.process
                    .iter()
                    .all(|p| p.stop_request == StopRequest::Allowed),
                "{file}"
            );
        }
        let try_set = Path::new(env!("CARGO_MANIFEST_DIR")).join("sets/swap-real-tracker.toml");
        assert!(load(&try_set).unwrap().swap.is_some());
    }

    #[test]
    fn substitution() {
        let vars = |v: &str| (v == "RUN_DIR").then(|| "/tmp/r".to_string());
        assert_eq!(
            substitute("${RUN_DIR}/a.tty", &vars).unwrap(),
            "/tmp/r/a.tty"
        );
        assert_eq!(substitute("plain", &vars).unwrap(), "plain");
        assert!(substitute("${RUN_DIR", &vars).is_err());
        assert!(substitute("${HOME}", &vars).unwrap_err().contains("HOME"));
    }
}
