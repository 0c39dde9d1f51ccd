//! One supervised process: its state, readiness, hang detection, stops and their reasons, and the restart
//! step (policy, backoff and limit from `policy.rs`). Pure: time comes in as ns, signals go out as actions.

use super::child::Child;
use super::{Action, MS};
use crate::config::{ProcessConfig, SupervisorConfig};
use crate::policy::{Decision, ExitKind, RestartBudget};
use gaze_common::msg::{Name32, ProcState, ProcessStatus};
use std::process::ExitStatus;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum State {
    /// Waiting for dependencies or a restart delay.
    Waiting,
    /// Its spawn is asked for; the result is the driver's next event.
    Launching,
    /// Started, no heartbeat yet.
    Starting,
    Running,
    Stopping,
    Stopped,
    Failed,
}

impl State {
    pub fn reported(self) -> ProcState {
        match self {
            State::Waiting | State::Launching | State::Starting => ProcState::Starting,
            State::Running => ProcState::Running,
            State::Stopping | State::Stopped => ProcState::Stopped,
            State::Failed => ProcState::Failed,
        }
    }
}

/// Why a process is being stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum StopReason {
    Hung,
    ByHand,
    Restart,
    Shutdown,
}

/// The set's timeouts, ns.
#[derive(Debug, Clone, Copy)]
pub(super) struct Timeouts {
    pub heartbeat_ns: u64,
    pub ready_ns: u64,
    pub stop_ns: u64,
}

impl Timeouts {
    pub fn new(cfg: &SupervisorConfig) -> Self {
        Self {
            heartbeat_ns: cfg.heartbeat_timeout_ms * MS,
            ready_ns: cfg.ready_timeout_ms * MS,
            stop_ns: cfg.stop_timeout_ms * MS,
        }
    }
}

#[derive(Debug)]
pub(super) struct Proc {
    pub cfg: ProcessConfig,
    pub state: State,
    pub run: Option<Child>,
    stop: Option<StopReason>,
    budget: RestartBudget,
    restarts: u32,
    restart_at_ns: u64,
    ever_started: bool,
}

impl Proc {
    pub fn new(cfg: ProcessConfig, sup: &SupervisorConfig) -> Self {
        Self {
            cfg,
            state: State::Waiting,
            run: None,
            stop: None,
            budget: RestartBudget::new(sup),
            restarts: 0,
            restart_at_ns: 0,
            ever_started: false,
        }
    }

    pub fn name(&self) -> &str {
        &self.cfg.name
    }

    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    pub fn pid(&self) -> Option<u32> {
        self.run.as_ref().map(|r| r.pid)
    }

    /// Waiting and its delay is over; whether its dependencies allow it is the set's question.
    pub fn due(&self, now: u64) -> bool {
        self.state == State::Waiting && self.restart_at_ns <= now
    }

    /// Dependencies gate the first start only: any process can restart on its own later.
    pub fn gated_by_dependencies(&self) -> bool {
        !self.ever_started
    }

    pub fn stopping_for(&self, reason: StopReason) -> bool {
        self.stop == Some(reason)
    }

    pub fn launching(&mut self) {
        self.state = State::Launching;
    }

    pub fn started(&mut self, pid: u32, now: u64) {
        self.run = Some(Child::new(pid, now));
        self.state = State::Starting;
        self.ever_started = true;
    }

    /// The command could not be built or the program not started: as if it had failed at once.
    pub fn start_failed(&mut self, why: &str, now: u64) {
        tracing::error!(process = %self.cfg.name, "{why}");
        self.after_exit(ExitKind::Failed, now);
    }

    pub fn beat(&mut self, now: u64) {
        let Some(r) = self.run.as_mut() else { return };
        r.last_beat_ns = Some(now);
        if self.state == State::Starting {
            r.ready_ns = Some(now);
            self.state = State::Running;
            tracing::info!(process = %self.cfg.name, pid = r.pid, "ready (first heartbeat)");
        }
    }

    pub fn exited(&mut self, status: ExitStatus, now: u64) {
        let Some(r) = self.run.take() else { return };
        let reason = self.stop.take();
        tracing::info!(process = %self.cfg.name, pid = r.pid, %status, ?reason, "exited");
        match reason {
            Some(StopReason::ByHand | StopReason::Shutdown) => self.state = State::Stopped,
            Some(StopReason::Restart) => self.restart(now),
            Some(StopReason::Hung) => self.after_exit(ExitKind::Hung, now),
            None if status.success() => self.after_exit(ExitKind::Clean, now),
            None => self.after_exit(ExitKind::Failed, now),
        }
    }

    /// SIGTERM (SIGKILL follows after the stop timeout); a process not running stops, or restarts, at once.
    pub fn begin_stop(
        &mut self,
        reason: StopReason,
        now: u64,
        stop_timeout_ns: u64,
        out: &mut Vec<Action>,
    ) {
        match &mut self.run {
            Some(r) => {
                r.terminate(now, stop_timeout_ns, out);
                self.state = State::Stopping;
                self.stop = Some(reason);
            }
            None if reason == StopReason::Restart => {
                self.budget.reset();
                self.restart(now);
            }
            None => self.state = State::Stopped,
        }
    }

    /// A start by hand: a process that is down starts now with a fresh restart history.
    pub fn start_by_hand(&mut self, now: u64) {
        if matches!(self.state, State::Stopped | State::Failed) {
            self.budget.reset();
            self.schedule(now);
        }
    }

    /// Another command (a swap of a process that is not running): used from its next start, which is now
    /// unless it is still on its way down.
    pub fn replace_command(&mut self, cmd: Vec<String>, now: u64) {
        self.cfg.cmd = cmd;
        self.budget.reset();
        if self.run.is_none() {
            self.schedule(now);
        }
    }

    /// A swap's commit: `child`, started with `cmd`, is this process from now on; returns the old child.
    pub fn adopt(&mut self, child: Child, cmd: Vec<String>) -> Option<Child> {
        self.cfg.cmd = cmd;
        self.state = State::Running;
        self.stop = None;
        self.budget.reset();
        self.run.replace(child)
    }

    pub fn escalate(&mut self, now: u64, out: &mut Vec<Action>) {
        if let Some(r) = self.run.as_mut() {
            r.escalate(&self.cfg.name, now, out);
        }
    }

    /// Hung: started without a first heartbeat within the ready timeout, or running without one within the
    /// heartbeat timeout. A hung process is stopped and then restarted by its policy.
    pub fn watch(&mut self, now: u64, t: Timeouts, out: &mut Vec<Action>) {
        let Some(r) = self.run.as_ref() else { return };
        let hung = match self.state {
            State::Starting => now.saturating_sub(r.started_ns) > t.ready_ns,
            State::Running => r
                .last_beat_ns
                .is_some_and(|b| now.saturating_sub(b) > t.heartbeat_ns),
            _ => false,
        };
        if let Some(ready) = r.ready_ns {
            self.budget.running_since(ready, now);
        }
        if hung {
            tracing::warn!(process = %self.cfg.name, pid = r.pid, state = ?self.state, "no heartbeat: hung; stopping");
            self.begin_stop(StopReason::Hung, now, t.stop_ns, out);
        }
    }

    pub fn status(&self, now: u64) -> ProcessStatus {
        ProcessStatus {
            name: Name32::new(&self.cfg.name),
            pid: self.pid().unwrap_or(0),
            state: self.state.reported() as u32,
            restarts: self.restarts,
            cpu_percent: self.run.as_ref().map_or(0.0, |r| r.cpu.percent()),
            rss_kib: self.run.as_ref().map_or(0, |r| r.rss_kib),
            cpus_allowed: self
                .run
                .as_ref()
                .map(|r| r.cpus_allowed)
                .unwrap_or_default(),
            fifo_priority: self.run.as_ref().map_or(0, |r| r.fifo_priority),
            _pad: 0,
            heartbeat_age_ms: self.run.as_ref().map_or(-1.0, |r| r.heartbeat_age_ms(now)),
        }
    }

    /// An exit it was not asked for (or a hang): the policy decides.
    fn after_exit(&mut self, kind: ExitKind, now: u64) {
        match self.budget.decide(self.cfg.restart, kind, now) {
            Decision::Restart { delay_ms } => {
                self.restart(now + delay_ms * MS);
                tracing::warn!(process = %self.cfg.name, ?kind, delay_ms, restarts = self.restarts, "restarting");
            }
            Decision::Stopped => {
                self.state = State::Stopped;
                tracing::info!(process = %self.cfg.name, "stopped (exited cleanly)");
            }
            Decision::Failed(why) => {
                self.state = State::Failed;
                tracing::error!(process = %self.cfg.name, "failed: {why}");
            }
        }
    }

    /// The restart step: counted, then started again at `at_ns`.
    fn restart(&mut self, at_ns: u64) {
        self.restarts += 1;
        self.schedule(at_ns);
    }

    fn schedule(&mut self, at_ns: u64) {
        self.state = State::Waiting;
        self.restart_at_ns = at_ns;
    }
}
