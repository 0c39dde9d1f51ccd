//! The safe state. When the critical path fails (a process of `when_failed` failed, or no `eye_command`
//! came for `command_silence_ms` once one had come), the set is stopped in reverse start order as far as
//! the bus process; then, with the bus its own, the bus process's command runs once with
//! `--safe-state <drives>` appended (up to `timeout_ms`); then the rest is stopped and the supervisor exits
//! with `SAFE_STATE_EXIT`. The state, its reason and whether the drives confirmed it are in the log, every
//! status answer and the supervisor's heartbeat.

use super::child::Child;
use super::lifecycle::State;
use super::{Action, Engine, MS, Purpose, SpawnTicket};
use crate::config::{Drives, SafeStateConfig};
use crate::spawn::Launch;
use std::process::ExitStatus;

/// How the safe state ended: the supervisor's last word.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SafeStateReport {
    pub reason: String,
    pub drives: Drives,
    /// Err: why the drives did not confirm it (the command failed, could not start, or timed out).
    pub confirmed: Result<(), String>,
}

/// The set's `[safe_state]`, resolved, and whether it was entered.
#[derive(Debug)]
pub(super) struct SafeState {
    cfg: SafeStateConfig,
    /// The bus process.
    bus: usize,
    /// The processes whose failure is a trigger.
    watched: Vec<usize>,
    /// When the last `eye_command` arrived.
    last_command_ns: Option<u64>,
    entered: Option<Entered>,
}

#[derive(Debug)]
struct Entered {
    reason: String,
    step: Step,
}

#[derive(Debug)]
enum Step {
    /// Until the bus process and every process started after it are down.
    Waiting,
    /// Its spawn is asked for.
    Launching,
    Running {
        child: Child,
        timed_out: bool,
    },
    Done(Result<(), String>),
}

impl SafeState {
    /// `index` finds a process by name (the set was validated: every name is there).
    pub fn new(cfg: SafeStateConfig, index: impl Fn(&str) -> Option<usize>) -> Option<Self> {
        let bus = index(&cfg.process)?;
        let watched = cfg.when_failed.iter().filter_map(|n| index(n)).collect();
        Some(Self {
            cfg,
            bus,
            watched,
            last_command_ns: None,
            entered: None,
        })
    }

    pub fn watches_commands(&self) -> bool {
        self.cfg.command_silence_ms.is_some()
    }
}

impl Engine {
    /// An `eye_command` arrived.
    pub(super) fn on_eye_command(&mut self, now: u64) {
        if let Some(s) = &mut self.safe {
            s.last_command_ns = Some(now);
        }
    }

    /// Enters the safe state if a trigger holds (only while the set runs: a shutdown stops commands too).
    pub(super) fn check_safe_state(&mut self, now: u64) {
        let Some(s) = self.safe.as_ref().filter(|s| s.entered.is_none()) else {
            return;
        };
        let failed = s
            .watched
            .iter()
            .find(|&&i| self.procs[i].state == State::Failed);
        let reason = if let Some(&i) = failed {
            format!("{} failed (no restart left)", self.procs[i].name())
        } else {
            let silent_ms = s.last_command_ns.map_or(0, |t| now.saturating_sub(t) / MS);
            match s.cfg.command_silence_ms {
                Some(limit) if silent_ms > limit => {
                    format!("no eye command for {silent_ms} ms (command_silence_ms = {limit})")
                }
                _ => return,
            }
        };
        tracing::error!(
            drives = s.cfg.drives.name(),
            "SAFE STATE: {reason}; stopping the set, then `{} --safe-state {}`",
            self.procs[s.bus].name(),
            s.cfg.drives.name()
        );
        self.shutting_down = true;
        if let Some(s) = &mut self.safe {
            s.entered = Some(Entered {
                reason,
                step: Step::Waiting,
            });
        }
    }

    /// During the shutdown: true while the safe-state command still has to run or is running, so that
    /// `next` (the next process to stop, in reverse start order; None: none is left) must wait. The command
    /// runs once the bus process and everything started after it are down.
    pub(super) fn safe_state_holds_back(&mut self, next: Option<usize>, now: u64) -> bool {
        let Some(s) = &self.safe else { return false };
        let Some(e) = &s.entered else { return false };
        let pos = |i: usize| self.order.iter().position(|&k| k == i);
        if next.is_some_and(|n| pos(n) >= pos(s.bus)) {
            return false;
        }
        let timeout_ns = s.cfg.timeout_ms * MS;
        match e.step {
            Step::Done(_) => return false,
            Step::Launching => return true,
            Step::Waiting => {
                self.launch_safe_state();
                return true;
            }
            Step::Running { .. } => {}
        }
        let step = self.safe.as_mut().and_then(|s| s.entered.as_mut());
        if let Some(Entered {
            step: Step::Running { child, timed_out },
            ..
        }) = step
        {
            if now >= child.started_ns + timeout_ns && !*timed_out {
                tracing::error!(pid = child.pid, "safe-state command timed out; stopping it");
                *timed_out = true;
                child.terminate(now, self.timeouts.stop_ns, &mut self.out);
            }
            child.escalate("safe-state command", now, &mut self.out);
        }
        true
    }

    fn entered_step(&mut self) -> Option<&mut Step> {
        Some(&mut self.safe.as_mut()?.entered.as_mut()?.step)
    }

    /// The bus process's command with `--safe-state <drives>`, with its environment and log (None: the set
    /// has no `[safe_state]`; Err: the command could not be built).
    pub fn safe_state_launch(&self) -> Option<Result<Launch, String>> {
        let s = self.safe.as_ref()?;
        let mut cmd = self.procs[s.bus].cfg.cmd.clone();
        cmd.extend(["--safe-state".to_string(), s.cfg.drives.name().to_string()]);
        Some(self.launch(s.bus, &cmd, 0).map(|mut l| {
            l.name = format!("{} (safe state)", l.name);
            // A one-shot on a quiet bus: no real-time placement needed.
            (l.cpus, l.fifo_priority) = (None, None);
            l
        }))
    }

    /// How long the safe-state command may take.
    pub fn safe_state_timeout_ms(&self) -> Option<u64> {
        self.safe.as_ref().map(|s| s.cfg.timeout_ms)
    }

    fn launch_safe_state(&mut self) {
        match self.safe_state_launch() {
            Some(Ok(launch)) => {
                if let Some(step) = self.entered_step() {
                    *step = Step::Launching;
                }
                self.out.push(Action::Spawn {
                    ticket: SpawnTicket(Purpose::SafeState),
                    launch,
                });
            }
            Some(Err(why)) => self.safe_state_done(Err(why)),
            None => {}
        }
    }

    pub(super) fn safe_state_spawned(&mut self, result: Result<u32, String>, now: u64) {
        match result {
            Ok(pid) => {
                if let Some(step) = self.entered_step() {
                    *step = Step::Running {
                        child: Child::new(pid, now),
                        timed_out: false,
                    };
                }
            }
            Err(why) => self.safe_state_done(Err(why)),
        }
    }

    /// True if `pid` was the safe-state command.
    pub(super) fn safe_state_exited(&mut self, pid: u32, status: ExitStatus) -> bool {
        let timed_out = match self.entered_step() {
            Some(Step::Running { child, timed_out }) if child.pid == pid => *timed_out,
            _ => return false,
        };
        let result = if timed_out {
            Err(format!("timed out and stopped ({status})"))
        } else if status.success() {
            Ok(())
        } else {
            Err(format!("it ended with {status}"))
        };
        self.safe_state_done(result);
        true
    }

    fn safe_state_done(&mut self, result: Result<(), String>) {
        let Some(s) = &mut self.safe else { return };
        let drives = s.cfg.drives.name();
        let Some(e) = &mut s.entered else { return };
        match &result {
            Ok(()) => tracing::error!("SAFE STATE: the drives confirmed `{drives}` ({})", e.reason),
            Err(why) => tracing::error!(
                "SAFE STATE NOT CONFIRMED: `{drives}` failed: {why} ({}); check the drives",
                e.reason
            ),
        }
        e.step = Step::Done(result);
    }

    /// The safe state's line for status answers and refusals, once it is entered.
    pub(super) fn safe_state_message(&self) -> Option<String> {
        let s = self.safe.as_ref()?;
        let e = s.entered.as_ref()?;
        let drives = s.cfg.drives.name();
        let progress = match &e.step {
            Step::Waiting | Step::Launching => format!("stopping the set; `{drives}` to come"),
            Step::Running { .. } => format!("putting the drives in `{drives}`"),
            Step::Done(Ok(())) => format!("the drives confirmed `{drives}`"),
            Step::Done(Err(why)) => format!("`{drives}` NOT confirmed: {why}"),
        };
        Some(format!("SAFE STATE ({}): {progress}", e.reason))
    }

    pub(super) fn in_safe_state(&self) -> bool {
        self.safe.as_ref().is_some_and(|s| s.entered.is_some())
    }

    /// How the safe state ended, once the engine asked to exit after it.
    pub fn safe_state_report(&self) -> Option<SafeStateReport> {
        let s = self.safe.as_ref()?;
        let e = s.entered.as_ref()?;
        let confirmed = match &e.step {
            Step::Done(r) => r.clone(),
            _ => Err("the set ended before the safe-state command did".into()),
        };
        Some(SafeStateReport {
            reason: e.reason.clone(),
            drives: s.cfg.drives,
            confirmed,
        })
    }
}
