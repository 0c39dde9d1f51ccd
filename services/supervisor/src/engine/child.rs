//! A live child as the engine sees it: its pid, readiness, heartbeats, CPU meter and the SIGTERM → SIGKILL
//! escalation. The signals go out as actions; the driver sends them and reaps the child.

use super::{Action, MS, Sig};
use crate::proc_stats::CpuMeter;
use gaze_common::msg::Name32;

#[derive(Debug)]
pub(super) struct Child {
    pub pid: u32,
    pub started_ns: u64,
    pub ready_ns: Option<u64>,
    pub last_beat_ns: Option<u64>,
    pub cpu: CpuMeter,
    /// Resident memory when last sampled, KiB.
    pub rss_kib: u32,
    /// Where the kernel let it run when last sampled (`ProcessStatus`'s fields).
    pub cpus_allowed: Name32,
    pub fifo_priority: u32,
    /// When SIGKILL follows the SIGTERM already sent.
    kill_at_ns: Option<u64>,
}

impl Child {
    pub fn new(pid: u32, now: u64) -> Self {
        Self {
            pid,
            started_ns: now,
            ready_ns: None,
            last_beat_ns: None,
            cpu: CpuMeter::default(),
            rss_kib: 0,
            cpus_allowed: Name32::default(),
            fifo_priority: 0,
            kill_at_ns: None,
        }
    }

    /// SIGTERM, once; `escalate` sends SIGKILL `stop_timeout_ns` later.
    pub fn terminate(&mut self, now: u64, stop_timeout_ns: u64, out: &mut Vec<Action>) {
        if self.kill_at_ns.is_none() {
            out.push(Action::Signal {
                pid: self.pid,
                sig: Sig::Term,
            });
            self.kill_at_ns = Some(now + stop_timeout_ns);
        }
    }

    /// SIGKILL once the stop timeout has passed.
    pub fn escalate(&mut self, name: &str, now: u64, out: &mut Vec<Action>) {
        if self.kill_at_ns.is_some_and(|t| now >= t) {
            tracing::warn!(
                process = name,
                pid = self.pid,
                "did not stop on SIGTERM; SIGKILL"
            );
            out.push(Action::Signal {
                pid: self.pid,
                sig: Sig::Kill,
            });
            self.kill_at_ns = Some(u64::MAX);
        }
    }

    pub fn heartbeat_age_ms(&self, now: u64) -> f64 {
        self.last_beat_ns
            .map_or(-1.0, |t| now.saturating_sub(t) as f64 / MS as f64)
    }
}

/// A child on its way out (an old tracker after a swap, an abandoned candidate): SIGTERM at `term_at_ns`,
/// then the usual escalation, until it is reaped.
#[derive(Debug)]
pub(super) struct Retiring {
    pub name: String,
    pub child: Child,
    pub term_at_ns: u64,
}
