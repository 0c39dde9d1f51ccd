//! Restart decisions: policy, exponential backoff and a limit per time window. Pure: time comes in as ns.

use crate::config::{RestartPolicy, SupervisorConfig};
use std::collections::VecDeque;

/// How a process ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitKind {
    /// Exit status 0.
    Clean,
    /// Non-zero status or killed by a signal it did not get from us.
    Failed,
    /// Killed by us because its heartbeats stopped (or never started).
    Hung,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    Restart {
        delay_ms: u64,
    },
    /// Ended as its policy allows; stays down.
    Stopped,
    /// Down for good until started by hand; the reason says why.
    Failed(String),
}

/// A process that has been up this long after its last restart gets its backoff reset.
pub const STABLE_NS: u64 = 10_000_000_000;

/// Restart history of one process.
#[derive(Debug, Clone)]
pub struct RestartBudget {
    limit: u32,
    window_ns: u64,
    backoff_initial_ms: u64,
    backoff_max_ms: u64,
    recent: VecDeque<u64>,
    consecutive: u32,
}

impl RestartBudget {
    pub fn new(cfg: &SupervisorConfig) -> Self {
        Self {
            limit: cfg.restart_limit,
            window_ns: cfg.restart_window_s * 1_000_000_000,
            backoff_initial_ms: cfg.backoff_initial_ms,
            backoff_max_ms: cfg.backoff_max_ms,
            recent: VecDeque::new(),
            consecutive: 0,
        }
    }

    /// What to do after `exit` at `now_ns`; a restart is counted against the window.
    pub fn decide(&mut self, policy: RestartPolicy, exit: ExitKind, now_ns: u64) -> Decision {
        let restart = match (policy, exit) {
            (RestartPolicy::Always, _) => true,
            (RestartPolicy::OnFailure, ExitKind::Clean) => false,
            (RestartPolicy::OnFailure, _) => true,
            (RestartPolicy::Never, _) => false,
        };
        if !restart {
            return match exit {
                ExitKind::Clean => Decision::Stopped,
                ExitKind::Failed => {
                    Decision::Failed("exited with an error (policy: no restart)".into())
                }
                ExitKind::Hung => Decision::Failed("hung (policy: no restart)".into()),
            };
        }
        while self
            .recent
            .front()
            .is_some_and(|&t| now_ns.saturating_sub(t) >= self.window_ns)
        {
            self.recent.pop_front();
        }
        if self.recent.len() >= self.limit as usize {
            return Decision::Failed(format!(
                "{} restarts within {} s: restart limit reached",
                self.recent.len(),
                self.window_ns / 1_000_000_000
            ));
        }
        self.recent.push_back(now_ns);
        let delay_ms = self
            .backoff_initial_ms
            .saturating_mul(1u64 << self.consecutive.min(20))
            .min(self.backoff_max_ms);
        self.consecutive += 1;
        Decision::Restart { delay_ms }
    }

    /// Called while the process runs: after `STABLE_NS` up, the next failure starts from the initial backoff.
    pub fn running_since(&mut self, started_ns: u64, now_ns: u64) {
        if now_ns.saturating_sub(started_ns) >= STABLE_NS {
            self.consecutive = 0;
        }
    }

    /// A start by hand forgets the history.
    pub fn reset(&mut self) {
        self.recent.clear();
        self.consecutive = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn budget(limit: u32, window_s: u64) -> RestartBudget {
        RestartBudget::new(&SupervisorConfig {
            restart_limit: limit,
            restart_window_s: window_s,
            backoff_initial_ms: 100,
            backoff_max_ms: 1000,
            ..SupervisorConfig::default()
        })
    }

    #[test]
    fn policies() {
        let mut b = budget(5, 60);
        use ExitKind::*;
        use RestartPolicy::*;
        assert!(matches!(
            b.decide(Always, Clean, 0),
            Decision::Restart { .. }
        ));
        assert_eq!(b.decide(OnFailure, Clean, 0), Decision::Stopped);
        assert!(matches!(
            b.decide(OnFailure, Hung, 0),
            Decision::Restart { .. }
        ));
        assert_eq!(b.decide(Never, Clean, 0), Decision::Stopped);
        assert!(matches!(b.decide(Never, Failed, 0), Decision::Failed(_)));
    }

    #[test]
    fn backoff_doubles_up_to_max_and_resets_when_stable() {
        let mut b = budget(100, 60);
        let delays: Vec<u64> = (0..6)
            .map(
                |i| match b.decide(RestartPolicy::Always, ExitKind::Failed, i) {
                    Decision::Restart { delay_ms } => delay_ms,
                    d => panic!("{d:?}"),
                },
            )
            .collect();
        assert_eq!(delays, vec![100, 200, 400, 800, 1000, 1000]);
        b.running_since(10, 10 + STABLE_NS - 1);
        assert_eq!(
            b.decide(RestartPolicy::Always, ExitKind::Failed, 20),
            Decision::Restart { delay_ms: 1000 }
        );
        b.running_since(10, 10 + STABLE_NS);
        assert_eq!(
            b.decide(RestartPolicy::Always, ExitKind::Failed, 30),
            Decision::Restart { delay_ms: 100 }
        );
    }

    #[test]
    fn limit_per_window_fails_then_recovers_after_the_window() {
        let mut b = budget(3, 10);
        for t in [0, S, 2 * S] {
            assert!(matches!(
                b.decide(RestartPolicy::Always, ExitKind::Failed, t),
                Decision::Restart { .. }
            ));
        }
        let d = b.decide(RestartPolicy::Always, ExitKind::Failed, 3 * S);
        assert!(
            matches!(&d, Decision::Failed(m) if m.contains("3 restarts")),
            "{d:?}"
        );
        // The first restart leaves the window at t = 10 s.
        assert!(matches!(
            b.decide(RestartPolicy::Always, ExitKind::Failed, 10 * S),
            Decision::Restart { .. }
        ));
        b.reset();
        for t in 0..3 {
            assert!(matches!(
                b.decide(RestartPolicy::Always, ExitKind::Failed, 11 * S + t),
                Decision::Restart { .. }
            ));
        }
    }
}
