//! The systemd unit that runs a process set on the robot (`scripts/gaze install-systemd`). Pure: the text
//! from the set and the paths.
//!
//! systemd is what acts when the supervisor ends badly: `Restart=on-failure` starts the set again after a
//! safe state (exit status 3), a crash or a hang (`WatchdogSec=`, fed by the supervisor's `sd_notify`),
//! and `StartLimitBurst=` stops trying after repeated failures. `ExecStopPost=` puts the drives in the
//! set's safe state after any end that was not a clean stop, also when the supervisor could not (killed,
//! hung). `KillMode=mixed` leaves the children to the supervisor, which stops them in reverse start order.

use crate::config::ProcessSet;
use std::fmt::Write as _;
use std::path::PathBuf;

/// How long the supervisor's loop may go without pinging systemd before it is called hung.
pub const WATCHDOG_S: u64 = 10;
/// Restarts of the unit allowed in `START_LIMIT_INTERVAL_S` before systemd leaves it failed.
pub const START_LIMIT_BURST: u32 = 3;
pub const START_LIMIT_INTERVAL_S: u64 = 600;
/// Delay before a restart.
pub const RESTART_S: u64 = 5;

/// Where things are, all absolute.
#[derive(Debug, Clone)]
pub struct UnitPaths {
    pub supervisor: PathBuf,
    pub config: PathBuf,
    pub work_dir: PathBuf,
    pub instance: String,
    /// `User=`; None: root.
    pub user: Option<String>,
}

/// The unit's file name.
pub fn unit_name(instance: &str) -> String {
    format!("gaze-{instance}.service")
}

/// The service unit for `set`.
pub fn service_unit(set: &ProcessSet, p: &UnitPaths) -> String {
    let sup = &set.supervisor;
    let exe = p.supervisor.display();
    let config = p.config.display();
    // The stop is one child after another, each SIGKILLed at the latest after its stop timeout, then the
    // safe-state command if there is one.
    let stop_ms = sup.stop_timeout_ms * (set.process.len() as u64 + 1)
        + set.safe_state.as_ref().map_or(0, |s| s.timeout_ms)
        + 5_000;
    let mut u = String::new();
    let w = &mut u;
    let _ = writeln!(
        w,
        "# Written by `scripts/gaze install-systemd --config {config}`: run it again rather than edit."
    );
    let _ = writeln!(w, "[Unit]");
    let _ = writeln!(
        w,
        "Description=gaze process set {config} (instance {})",
        p.instance
    );
    let _ = writeln!(w, "StartLimitIntervalSec={START_LIMIT_INTERVAL_S}");
    let _ = writeln!(w, "StartLimitBurst={START_LIMIT_BURST}");
    let _ = writeln!(w);
    let _ = writeln!(w, "[Service]");
    let _ = writeln!(w, "Type=notify");
    let _ = writeln!(w, "NotifyAccess=main");
    let _ = writeln!(w, "Environment=GAZE_INSTANCE={}", p.instance);
    let _ = writeln!(w, "WorkingDirectory={}", p.work_dir.display());
    let _ = writeln!(w, "ExecStart={exe} run --config {config}");
    if set.safe_state.is_some() {
        let _ = writeln!(
            w,
            "ExecStopPost={exe} safe-state --config {config} --after-stop"
        );
    }
    let _ = writeln!(w, "Restart=on-failure");
    let _ = writeln!(w, "RestartSec={RESTART_S}");
    let _ = writeln!(w, "WatchdogSec={WATCHDOG_S}");
    let _ = writeln!(w, "KillMode=mixed");
    let _ = writeln!(w, "TimeoutStopSec={}", stop_ms.div_ceil(1000));
    if let Some(cpus) = &sup.cpus {
        let list: Vec<String> = cpus.iter().map(usize::to_string).collect();
        let _ = writeln!(w, "CPUAffinity={}", list.join(" "));
    }
    // SCHED_FIFO up to the set's highest priority without CAP_SYS_NICE; iceoryx2 and real-time code may
    // lock memory.
    if let Some(prio) = set.process.iter().filter_map(|p| p.fifo_priority).max() {
        let _ = writeln!(w, "LimitRTPRIO={prio}");
    }
    let _ = writeln!(w, "LimitMEMLOCK=infinity");
    if let Some(user) = &p.user {
        let _ = writeln!(w, "User={user}");
    }
    let _ = writeln!(w);
    let _ = writeln!(w, "[Install]");
    let _ = writeln!(w, "WantedBy=multi-user.target");
    u
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config;
    use std::path::Path;

    fn robot() -> ProcessSet {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        config::load(&dir.join("robot.toml")).unwrap()
    }

    fn paths(user: Option<&str>) -> UnitPaths {
        UnitPaths {
            supervisor: "/opt/gaze/bin/gaze-supervisor".into(),
            config: "/opt/gaze/config/robot.toml".into(),
            work_dir: "/opt/gaze".into(),
            instance: "gaze".into(),
            user: user.map(str::to_string),
        }
    }

    fn lines(unit: &str) -> Vec<&str> {
        unit.lines().collect()
    }

    #[test]
    fn the_robot_unit_restarts_on_failure_with_a_watchdog_affinity_and_limits() {
        let set = robot();
        let unit = service_unit(&set, &paths(None));
        let l = lines(&unit);
        for want in [
            "Type=notify",
            "Environment=GAZE_INSTANCE=gaze",
            "ExecStart=/opt/gaze/bin/gaze-supervisor run --config /opt/gaze/config/robot.toml",
            "ExecStopPost=/opt/gaze/bin/gaze-supervisor safe-state --config /opt/gaze/config/robot.toml --after-stop",
            "Restart=on-failure",
            "WatchdogSec=10",
            "KillMode=mixed",
            "CPUAffinity=0 1",
            "LimitRTPRIO=32",
            "LimitMEMLOCK=infinity",
        ] {
            assert!(l.contains(&want), "{want} missing:\n{unit}");
        }
        // 7 processes and the supervisor at 3 s each, 10 s for the safe state, 5 s to spare.
        assert!(l.contains(&"TimeoutStopSec=39"), "{unit}");
        assert!(!unit.contains("User="), "root unless told");
        assert!(service_unit(&set, &paths(Some("gaze"))).contains("\nUser=gaze\n"));
    }

    #[test]
    fn a_set_without_a_safe_state_priorities_or_cpus_has_no_such_lines() {
        let text = "[[process]]\nname = \"a\"\ncmd = [\"a\"]\n";
        let set = config::parse(text, Path::new("t.toml")).unwrap();
        let unit = service_unit(&set, &paths(None));
        for absent in ["ExecStopPost", "CPUAffinity", "LimitRTPRIO"] {
            assert!(!unit.contains(absent), "{absent}:\n{unit}");
        }
        assert_eq!(unit_name("robot"), "gaze-robot.service");
    }
}
