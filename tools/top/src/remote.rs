//! `gaze top --remote ENDPOINT`: a set on another host, through the bridge. The dashboard starts a
//! gaze-bridge of its own (`[bridge.viewer]` of config/bridge.toml) that connects to the robot's telemetry
//! bridge and imports the supervisor's process table (`set_status`), the heartbeats, commands, motor state
//! and truth into a private instance on this host, where the dashboard reads them as it reads a local set.
//! Read-only: control requests do not cross the bridge (docs/security.md).
//!
//! `RobotClock` (pure) maps this host's clock onto the robot's, so that the live figures' window is the
//! last seconds of the robot's stamps.

use anyhow::{Context as _, bail};
use gaze_common::bus::Instance;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The `[bridge.NAME]` the dashboard runs.
pub const VIEWER_BRIDGE: &str = "viewer";
/// A bridge asked to stop has this long before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// The dashboard's own bridge, stopped (SIGTERM, then SIGKILL) when dropped.
pub struct RemoteBridge {
    child: Child,
    /// The private instance it imports into.
    pub instance: Instance,
    /// Its stderr.
    pub log: PathBuf,
    pub endpoint: String,
}

impl RemoteBridge {
    /// Runs `bridge_bin --bridge viewer --config config --connect endpoint --peer-instance peer` on a
    /// private instance named after this process.
    pub fn start(
        bridge_bin: &Path,
        config: &Path,
        endpoint: &str,
        peer: &str,
    ) -> anyhow::Result<Self> {
        if !bridge_bin.is_file() {
            bail!(
                "--remote needs gaze-bridge beside gaze-top: {} is not there (cargo build --release)",
                bridge_bin.display()
            );
        }
        let instance = Instance::new(&format!("top-remote-{}", std::process::id()))?;
        // In this user's private runtime directory (docs/security.md), kept after the exit for its last words.
        gaze_common::runtime_dir::ensure()?;
        let log = gaze_common::runtime_dir::base().join(format!("{}.bridge.log", instance.name()));
        let child = Command::new(bridge_bin)
            .args(["--bridge", VIEWER_BRIDGE, "--config"])
            .arg(config)
            .args(["--connect", endpoint, "--peer-instance", peer])
            .env(Instance::ENV, instance.name())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(gaze_common::private_files::append_nofollow(&log)?)
            .spawn()
            .with_context(|| format!("starting {}", bridge_bin.display()))?;
        Ok(Self {
            child,
            instance,
            log,
            endpoint: endpoint.to_string(),
        })
    }

    /// `None` while the bridge runs; how it ended and the last line it wrote once it has.
    pub fn ended(&mut self) -> Option<String> {
        let status = self.child.try_wait().ok()??;
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let last = text
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        Some(format!(
            "the bridge ended ({status}): {last} (log {})",
            self.log.display()
        ))
    }
}

impl Drop for RemoteBridge {
    fn drop(&mut self) {
        gaze_common::child::stop(&mut self.child, STOP_GRACE);
    }
}

/// The robot's CLOCK_MONOTONIC as seen from here: the newest stamp the robot published, moved on by the
/// local time since it arrived (off by the link's delay, milliseconds, against a window of seconds).
#[derive(Debug, Clone, Copy, Default)]
pub struct RobotClock {
    /// robot − local, ns, at the newest stamp.
    offset_ns: Option<i128>,
}

impl RobotClock {
    /// The robot stamped something `robot_ns` that arrived here at `local_ns`.
    pub fn seen(&mut self, robot_ns: u64, local_ns: u64) {
        self.offset_ns = Some(robot_ns as i128 - local_ns as i128);
    }

    /// The robot's time at `local_ns`; `None` before anything came.
    pub fn now(&self, local_ns: u64) -> Option<u64> {
        self.offset_ns
            .map(|o| (local_ns as i128 + o).clamp(0, u64::MAX as i128) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_robot_s_time_moves_on_with_this_host_s() {
        let mut c = RobotClock::default();
        assert_eq!(c.now(5), None);
        // The robot's clock is 1000 s ahead of this host's.
        c.seen(1_000_000_000_000 + 7, 7);
        assert_eq!(c.now(2_000_000_007), Some(1_002_000_000_007));
        // ... or behind: never before the robot's boot.
        c.seen(3, 1_000_000_000_000);
        assert_eq!(c.now(1_000_000_000_010), Some(13));
        assert_eq!(c.now(0), Some(0));
    }
}
