//! The soak set under its supervisor: starting it, and the control requests the soak makes.

use super::child::dies_with_us;
use crate::soak::Process;
use anyhow::{Context as _, bail};
use gaze_common::bus::Instance;
use gaze_common::msg::ControlKind;
use gaze_supervisor::control::{self, StatusRow};
use gaze_test_support::ChildGuard;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// How long a control request may take.
const CALL_TIMEOUT: Duration = Duration::from_secs(10);
/// How long the shutdown of the set may take.
const SHUTDOWN_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the set has to come up.
const UP_TIMEOUT: Duration = Duration::from_secs(90);

/// `gaze-supervisor run --config SET` on `instance`, its output in `log`.
pub fn start_supervisor(
    bin: &Path,
    set: &Path,
    instance: &Instance,
    log: &Path,
) -> anyhow::Result<ChildGuard> {
    let log = std::fs::File::create(log)?;
    let child = dies_with_us(&mut Command::new(bin))
        .arg("run")
        .arg("--config")
        .arg(set)
        .env(Instance::ENV, instance.name())
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("start gaze-supervisor")?;
    Ok(ChildGuard::with_grace(child, Duration::from_secs(5)))
}

fn rows(instance: &Instance) -> anyhow::Result<Vec<StatusRow>> {
    let req = control::request(ControlKind::Status, "");
    let resp = control::call(instance, req, CALL_TIMEOUT)?;
    Ok(control::rows(resp.processes()))
}

fn processes(rows: Vec<StatusRow>) -> Vec<Process> {
    rows.into_iter()
        .map(|r| Process {
            name: r.name,
            pid: r.pid,
            restarts: r.restarts,
        })
        .collect()
}

/// The set's status.
pub fn status(instance: &Instance) -> anyhow::Result<Vec<Process>> {
    rows(instance).map(processes)
}

/// Waits until every process of the set sent its first heartbeat; its status then.
pub fn wait_up(instance: &Instance, out: &Path) -> anyhow::Result<Vec<Process>> {
    let up_by = Instant::now() + UP_TIMEOUT;
    loop {
        if Instant::now() > up_by {
            bail!(
                "the soak set did not come up in {} s (see {})",
                UP_TIMEOUT.as_secs(),
                out.display()
            );
        }
        std::thread::sleep(Duration::from_millis(500));
        let Ok(rows) = rows(instance) else {
            continue;
        };
        if !rows.is_empty() && rows.iter().all(|r| r.state == "running") {
            return Ok(processes(rows));
        }
    }
}

/// `ctl restart NAME`; a failed request is logged (the restart is then not seen, and times out).
pub fn restart(instance: &Instance, name: &str) {
    let req = control::request(ControlKind::Restart, name);
    if let Err(e) = control::call(instance, req, CALL_TIMEOUT) {
        tracing::warn!(process = %name, "restart: {e}");
    }
}

/// Asks the supervisor to stop the set and waits for it to exit.
pub fn shut_down(instance: &Instance, supervisor: &mut ChildGuard) {
    let req = control::request(ControlKind::Shutdown, "");
    if let Err(e) = control::call(instance, req, SHUTDOWN_TIMEOUT) {
        tracing::error!("shutdown: {e}");
    }
    super::child::stop(supervisor, SHUTDOWN_TIMEOUT);
}
