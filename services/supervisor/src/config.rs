//! The process set: a TOML file naming every process, how to start it, where to pin it and how to restart it.
//!
//! Pure: parsing, validation, substitution and start order; no IO beyond `load`.

use gaze_common::config::{ConfigError, Invalid, Validate, in_range_u};
use gaze_common::msg::MAX_PROCESSES;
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

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Run directory (pseudo-terminal links, logs); `${INSTANCE}` is substituted.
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
}

fn default_run_dir() -> String {
    "/tmp/gaze-${INSTANCE}".into()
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
        }
    }
}

/// How the tracker is hot-swapped (`swap tracker --algo ALGO`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwapConfig {
    /// The process that is swapped.
    pub process: String,
    /// Command for `--algo ALGO`: `${ALGO}` and `${TRACKER_ID}` are substituted.
    pub algo_cmd: Vec<String>,
    /// How long the new tracker has to publish before the swap is abandoned (the old one keeps running).
    #[serde(default = "default_swap_timeout")]
    pub timeout_ms: u64,
}

fn default_swap_timeout() -> u64 {
    10_000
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
    pub process: Vec<ProcessConfig>,
}

/// Variables a command may use.
pub const VARIABLES: [&str; 7] = [
    "RUN_DIR",
    "CONFIG_DIR",
    "BIN_DIR",
    "INSTANCE",
    "NAME",
    "TRACKER_ID",
    "ALGO",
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

fn check_variables(key: &str, words: &[String], allowed: &[&str]) -> Result<(), Invalid> {
    for (i, w) in words.iter().enumerate() {
        substitute(w, &|v| allowed.contains(&v).then(String::new))
            .map_err(|m| Invalid::new(format!("{key}[{i}]"), m))?;
    }
    Ok(())
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() < 32
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Process variables (no `${ALGO}`: that one exists only in the swap command).
const PROCESS_VARIABLES: [&str; 6] = [
    "RUN_DIR",
    "CONFIG_DIR",
    "BIN_DIR",
    "INSTANCE",
    "NAME",
    "TRACKER_ID",
];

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
        substitute(&self.run_dir, &|v| (v == "INSTANCE").then(String::new))
            .map_err(|m| Invalid::new("supervisor.run_dir", m))?;
        if let Some(us) = self.cpu_wake_latency_us {
            // Beyond 2000 s the kernel ignores it (its default).
            in_range_u("cpu_wake_latency_us", us.into(), 0, 2_000_000_000).map_err(w)?;
        }
        Ok(())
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
            if p.cmd.is_empty() || p.cmd[0].is_empty() {
                return Err(Invalid::new(key("cmd"), "needs at least the program"));
            }
            check_variables(&key("cmd"), &p.cmd, &PROCESS_VARIABLES)?;
            if let Some(cpus) = &p.cpus {
                if cpus.is_empty() {
                    return Err(Invalid::new(
                        key("cpus"),
                        "empty; omit the key to run unpinned",
                    ));
                }
                for &c in cpus {
                    in_range_u(&key("cpus"), c as u64, 0, 1023)?;
                }
            }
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
            if !self.process.iter().any(|p| p.name == s.process) {
                return Err(Invalid::new(
                    "swap.process",
                    format!("{:?} is not a process of the set", s.process),
                ));
            }
            if s.algo_cmd.is_empty() {
                return Err(Invalid::new("swap.algo_cmd", "needs at least the program"));
            }
            check_variables("swap.algo_cmd", &s.algo_cmd, &VARIABLES)?;
            in_range_u("swap.timeout_ms", s.timeout_ms, 100, 600_000)?;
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

/// Splits a `--cmd "..."` string on whitespace; quotes are not interpreted (wrap a script if you need them).
pub fn split_command(cmd: &str) -> Vec<String> {
    cmd.split_whitespace().map(str::to_string).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
        [supervisor]
        stop_timeout_ms = 500
        [swap]
        process = "tracker"
        algo_cmd = ["${BIN_DIR}/gaze-tracker", "--algo", "${ALGO}", "--id", "${TRACKER_ID}"]
        [[process]]
        name = "fusion"
        cmd = ["fusion"]
        after = ["imu", "tracker"]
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
        // ${ALGO} is only for the swap command.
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
        assert_eq!(split_command("  a  b\tc "), vec!["a", "b", "c"]);
    }
}
