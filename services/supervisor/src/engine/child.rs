//! A running child: its pid, readiness, heartbeats, CPU meter and the SIGTERM → SIGKILL escalation.

use crate::proc_stats::CpuMeter;
use crate::spawn;
use std::process::{Child, ExitStatus};

const MS: u64 = 1_000_000;

/// A live child with its signalling state.
#[derive(Debug)]
pub struct Running {
    pub child: Child,
    pub pid: u32,
    pub started_ns: u64,
    pub ready_ns: Option<u64>,
    pub last_beat_ns: Option<u64>,
    pub cpu: CpuMeter,
    /// When SIGKILL follows the SIGTERM already sent.
    pub kill_at_ns: Option<u64>,
}

impl Running {
    pub fn new(child: Child, now: u64) -> Self {
        Self {
            pid: child.id(),
            child,
            started_ns: now,
            ready_ns: None,
            last_beat_ns: None,
            cpu: CpuMeter::default(),
            kill_at_ns: None,
        }
    }

    pub fn terminate(&mut self, now: u64, stop_timeout_ns: u64) {
        if self.kill_at_ns.is_none() {
            spawn::signal_group(self.pid, libc::SIGTERM);
            self.kill_at_ns = Some(now + stop_timeout_ns);
        }
    }

    /// SIGKILL once the stop timeout has passed.
    pub fn escalate(&mut self, name: &str, now: u64) {
        if self.kill_at_ns.is_some_and(|t| now >= t) {
            tracing::warn!(
                process = name,
                pid = self.pid,
                "did not stop on SIGTERM; SIGKILL"
            );
            spawn::signal_group(self.pid, libc::SIGKILL);
            self.kill_at_ns = Some(u64::MAX);
        }
    }

    pub fn try_exit(&mut self, name: &str) -> Option<ExitStatus> {
        match self.child.try_wait() {
            Ok(s) => s,
            Err(e) => {
                tracing::error!(process = name, pid = self.pid, "waitpid: {e}");
                None
            }
        }
    }

    pub fn heartbeat_age_ms(&self, now: u64) -> f64 {
        self.last_beat_ns
            .map_or(-1.0, |t| now.saturating_sub(t) as f64 / MS as f64)
    }
}

/// A child on its way out: SIGTERM at `term_at_ns`, then the usual escalation.
pub struct Retiring {
    pub name: String,
    pub run: Running,
    pub term_at_ns: u64,
}
