//! The supervisor as a state machine: events in, actions out, no IO and no clock (every event comes with
//! `now`). `driver.rs` feeds it what the bus, the children and the signals bring and performs its actions.
//!
//! - `lifecycle`: one process (start, readiness, hangs, stops, the restart step);
//! - `swap`: the make-before-break hot swap of the tracker;
//! - `requests`: the control requests and the answers that wait for a state;
//! - `safe_state`: the drives put in the set's safe state when the critical path fails;
//! - here: the set (start order with dependencies, shutdown in reverse order), routing of events,
//!   the command lines, status and the supervisor's own heartbeat.
//!
//! The driver feeds, each turn: a signal if one came, the heartbeats and target observations that arrived,
//! the exits it reaped, the control requests, then `Tick` (timers: kills, hangs, starts, swap progress,
//! answers, CPU sampling, heartbeat). The result of each `Spawn` is fed back as `Spawned` before
//! anything else.

mod child;
mod lifecycle;
mod requests;
mod safe_state;
mod swap;
#[cfg(test)]
mod tests;

use crate::TRACKER_ID_ENV;
use crate::config::{self, Output, ProcessSet};
use crate::proc_stats::Usage;
use crate::spawn::Launch;
use child::Retiring;
use gaze_common::bus::Instance;
use gaze_common::health::HEARTBEAT_PERIOD_NS;
use gaze_common::msg::{
    ControlRequest, ControlResponse, MAX_PROCESSES, Name32, ProcState, ProcessStatus, SetStatus,
    write_text,
};
use gaze_common::topics::heartbeat::ACTIVE_TRACKER;
use lifecycle::{Proc, State, StopReason, Timeouts};
use requests::Pending;
use safe_state::SafeState;
pub use safe_state::SafeStateReport;
use std::path::PathBuf;
use std::process::ExitStatus;
use swap::Trackers;

const MS: u64 = 1_000_000;
/// How often the CPU use of the children is read.
const CPU_SAMPLE_NS: u64 = 1_000 * MS;

/// The driver's handle of a control request.
pub type RequestId = u64;

/// What a spawn is for; the driver hands it back with the result.
#[derive(Debug)]
pub struct SpawnTicket(Purpose);

#[derive(Debug)]
enum Purpose {
    Proc(usize),
    Candidate(swap::Plan),
    /// The bus process's command with `--safe-state`.
    SafeState,
}

#[derive(Debug)]
pub enum Event {
    /// SIGINT, SIGTERM or SIGHUP reached the supervisor.
    Signal,
    /// A heartbeat of another process on `health`.
    Heartbeat { pid: u32, name: String },
    /// A `TargetObs` (read only when the set has a `[swap]`).
    Target { tracker_id: u32 },
    /// One or more `EyeCommand`s arrived (read only when the set's safe state watches them).
    EyeCommand,
    /// A child was reaped.
    Exited { pid: u32, status: ExitStatus },
    /// The result of an `Action::Spawn`: the pid, or why it could not start.
    Spawned {
        ticket: SpawnTicket,
        result: Result<u32, String>,
    },
    Request {
        id: RequestId,
        request: Box<ControlRequest>,
    },
    /// CPU time, memory and placement of a child (answers `Action::SampleUsage`; children on their way
    /// out are not metered).
    Usage { pid: u32, usage: Usage },
    /// Time passed: timers fire.
    Tick,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sig {
    Term,
    Kill,
}

#[derive(Debug)]
pub enum Action {
    Spawn {
        ticket: SpawnTicket,
        launch: Launch,
    },
    /// To the child's whole process group.
    Signal {
        pid: u32,
        sig: Sig,
    },
    Reply {
        id: RequestId,
        reply: Reply,
    },
    /// Publish the supervisor's heartbeat.
    Beat(Beat),
    /// Read the CPU time and memory of every child and feed `Event::Usage`.
    SampleUsage,
    /// Every child is reaped: the driver lets the last answers be read, removes what is left and returns
    /// (after a safe state, `Engine::safe_state_report` says how it went).
    Exit,
}

/// The answer to a control request.
#[derive(Debug, Clone, PartialEq)]
pub struct Reply {
    pub ok: bool,
    pub message: String,
    pub status: Vec<ProcessStatus>,
}

impl Reply {
    pub fn to_response(&self) -> ControlResponse {
        let n = self.status.len().min(MAX_PROCESSES);
        let mut resp = ControlResponse {
            ok: self.ok,
            n_processes: n as u32,
            ..ControlResponse::default()
        };
        resp.processes[..n].copy_from_slice(&self.status[..n]);
        write_text(&mut resp.message, &self.message);
        resp
    }
}

/// The supervisor's heartbeat: its state and counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Beat {
    pub state: ProcState,
    pub active_tracker: u32,
    pub swaps: u64,
    pub restarts: u64,
    pub running: u64,
    pub failed: u64,
    /// The safe state was entered.
    pub safe_state: bool,
}

impl Beat {
    pub fn counters(&self) -> [(&'static str, u64); 6] {
        [
            (ACTIVE_TRACKER, self.active_tracker as u64),
            ("swaps", self.swaps),
            ("restarts", self.restarts),
            ("running", self.running),
            ("failed", self.failed),
            ("safe_state", self.safe_state.into()),
        ]
    }
}

/// What the command-line variables stand for.
#[derive(Debug, Clone)]
pub struct Paths {
    pub instance: String,
    /// `${RUN_DIR}`; children's logs go to its `logs/`.
    pub run_dir: PathBuf,
    pub config_dir: PathBuf,
    pub bin_dir: PathBuf,
}

pub struct Engine {
    /// Where children's stdout and stderr go.
    output: Output,
    timeouts: Timeouts,
    paths: Paths,
    procs: Vec<Proc>,
    /// Indices into `procs` in start order.
    order: Vec<usize>,
    trackers: Trackers,
    /// The set's `[safe_state]`.
    safe: Option<SafeState>,
    /// Old trackers after a swap, and abandoned candidates, until reaped.
    retiring: Vec<Retiring>,
    pending: Vec<Pending>,
    shutdown_requests: Vec<RequestId>,
    shutting_down: bool,
    /// Publish a heartbeat in this tick (the active tracker changed).
    beat_now: bool,
    next_beat_ns: u64,
    next_cpu_ns: u64,
    ticks_per_s: u64,
    out: Vec<Action>,
}

impl Engine {
    /// `ticks_per_s`: the clock-tick rate of the CPU times fed in.
    pub fn new(set: ProcessSet, paths: Paths, ticks_per_s: u64) -> Result<Self, String> {
        let order = config::start_order(&set.process)
            .map_err(|n| format!("dependency cycle through {n}"))?;
        let swap = set.swap.and_then(|s| {
            let i = set.process.iter().position(|p| p.name == s.process)?;
            Some((i, s))
        });
        let safe = set
            .safe_state
            .and_then(|s| SafeState::new(s, |n| set.process.iter().position(|p| p.name == n)));
        let procs = set
            .process
            .into_iter()
            .map(|c| Proc::new(c, &set.supervisor))
            .collect();
        Ok(Self {
            timeouts: Timeouts::new(&set.supervisor),
            output: set.supervisor.output,
            paths,
            procs,
            order,
            trackers: Trackers::new(swap),
            safe,
            retiring: Vec::new(),
            pending: Vec::new(),
            shutdown_requests: Vec::new(),
            shutting_down: false,
            beat_now: false,
            next_beat_ns: 0,
            next_cpu_ns: 0,
            ticks_per_s,
            out: Vec::new(),
        })
    }

    /// Whether the driver must feed `Event::EyeCommand`.
    pub fn watches_commands(&self) -> bool {
        self.safe.as_ref().is_some_and(SafeState::watches_commands)
    }

    pub fn handle(&mut self, now: u64, event: Event) -> Vec<Action> {
        match event {
            Event::Signal => {
                if !self.shutting_down {
                    tracing::info!("signal received: stopping the set");
                    self.shutting_down = true;
                }
            }
            Event::Heartbeat { pid, name } => self.on_heartbeat(pid, &name, now),
            Event::Target { tracker_id } => self.on_target(tracker_id, now),
            Event::EyeCommand => self.on_eye_command(now),
            Event::Exited { pid, status } => self.on_exit(pid, status, now),
            Event::Spawned { ticket, result } => match (ticket.0, result) {
                (Purpose::Proc(i), Ok(pid)) => self.procs[i].started(pid, now),
                (Purpose::Proc(i), Err(why)) => self.procs[i].start_failed(&why, now),
                (Purpose::Candidate(plan), result) => self.candidate_spawned(plan, result, now),
                (Purpose::SafeState, result) => self.safe_state_spawned(result, now),
            },
            Event::Request { id, request } => self.on_request(id, &request, now),
            Event::Usage { pid, usage } => self.on_usage(pid, &usage, now),
            Event::Tick => self.tick(now),
        }
        std::mem::take(&mut self.out)
    }

    fn tick(&mut self, now: u64) {
        for p in &mut self.procs {
            p.escalate(now, &mut self.out);
        }
        for r in &mut self.retiring {
            if now >= r.term_at_ns {
                r.child.terminate(now, self.timeouts.stop_ns, &mut self.out);
            }
            r.child.escalate(&r.name, now, &mut self.out);
        }
        for p in &mut self.procs {
            p.watch(now, self.timeouts, &mut self.out);
        }
        if !self.shutting_down {
            self.check_safe_state(now);
        }
        let done = if self.shutting_down {
            self.progress_shutdown(now)
        } else {
            self.start_due(now);
            self.progress_swap(now);
            false
        };
        self.settle_pending(now);
        if done {
            tracing::info!("all processes stopped");
            let status = self.status(now);
            let msg = self
                .safe_state_message()
                .unwrap_or_else(|| "all processes stopped".into());
            let ok = !self.in_safe_state();
            for id in std::mem::take(&mut self.shutdown_requests) {
                self.reply(id, ok, &msg, status.clone());
            }
            self.out.push(Action::Exit);
            return;
        }
        if now >= self.next_cpu_ns {
            self.out.push(Action::SampleUsage);
            self.next_cpu_ns = now + CPU_SAMPLE_NS;
        }
        if now >= self.next_beat_ns || self.beat_now {
            self.beat_now = false;
            self.out.push(Action::Beat(self.beat()));
            self.next_beat_ns = now + HEARTBEAT_PERIOD_NS;
        }
    }

    fn start_due(&mut self, now: u64) {
        for k in 0..self.order.len() {
            let i = self.order[k];
            let p = &self.procs[i];
            if !p.due(now) {
                continue;
            }
            let deps_ready = !p.gated_by_dependencies()
                || p.cfg.after.iter().all(|d| {
                    self.procs
                        .iter()
                        .any(|q| q.name() == d && q.state == State::Running)
                });
            if deps_ready {
                self.start(i, now);
            }
        }
    }

    fn start(&mut self, i: usize, now: u64) {
        let tracker_id = if self.trackers.is_swappable(i) {
            self.trackers.active
        } else {
            0
        };
        match self.launch(i, &self.procs[i].cfg.cmd, tracker_id) {
            Ok(launch) => {
                self.procs[i].launching();
                self.out.push(Action::Spawn {
                    ticket: SpawnTicket(Purpose::Proc(i)),
                    launch,
                });
            }
            Err(why) => self.procs[i].start_failed(&why, now),
        }
    }

    /// Process `i` started with `cmd` (its own, or a swap's) as tracker `tracker_id`.
    fn launch(&self, i: usize, cmd: &[String], tracker_id: u32) -> Result<Launch, String> {
        let cfg = &self.procs[i].cfg;
        let run_dir = self.paths.run_dir.display().to_string();
        let vars = |v: &str| match v {
            "RUN_DIR" => Some(run_dir.clone()),
            "CONFIG_DIR" => Some(self.paths.config_dir.display().to_string()),
            "BIN_DIR" => Some(self.paths.bin_dir.display().to_string()),
            "INSTANCE" => Some(self.paths.instance.clone()),
            "NAME" => Some(cfg.name.clone()),
            "TRACKER_ID" => Some(tracker_id.to_string()),
            _ => None,
        };
        let argv = cmd
            .iter()
            .map(|w| config::substitute(w, &vars))
            .collect::<Result<Vec<_>, _>>()?;
        let mut env: Vec<(String, String)> = vec![
            (Instance::ENV.into(), self.paths.instance.clone()),
            ("GAZE_RUN_DIR".into(), run_dir),
        ];
        if self.trackers.is_swappable(i) {
            env.push((TRACKER_ID_ENV.into(), tracker_id.to_string()));
        }
        env.extend(cfg.env.iter().map(|(k, v)| (k.clone(), v.clone())));
        let log = (self.output == Output::Files).then(|| {
            self.paths
                .run_dir
                .join("logs")
                .join(format!("{}.log", cfg.name))
        });
        Ok(Launch {
            name: cfg.name.clone(),
            argv,
            env,
            cpus: cfg.cpus.clone(),
            fifo_priority: cfg.fifo_priority,
            log,
        })
    }

    fn on_heartbeat(&mut self, pid: u32, name: &str, now: u64) {
        if self.trackers.candidate_beat(pid, now)
            || self.retiring.iter().any(|r| r.child.pid == pid)
        {
            return;
        }
        // By pid only (the driver gives the sender's process group: a wrapped program counts for its
        // child); a name can be anyone's.
        match self.procs.iter().position(|p| p.pid() == Some(pid)) {
            Some(i) => self.procs[i].beat(now),
            None => tracing::debug!(pid, name, "heartbeat of no child: ignored"),
        }
    }

    fn on_exit(&mut self, pid: u32, status: ExitStatus, now: u64) {
        if self.safe_state_exited(pid, status) {
            return;
        }
        if let Some(p) = self.procs.iter_mut().find(|p| p.pid() == Some(pid)) {
            p.exited(status, now);
        } else if let Some(k) = self.retiring.iter().position(|r| r.child.pid == pid) {
            let r = self.retiring.remove(k);
            tracing::info!(process = %r.name, pid, %status, "retired");
        } else {
            self.candidate_exited(pid, status);
        }
    }

    fn on_usage(&mut self, pid: u32, usage: &Usage, now: u64) {
        let child = self
            .procs
            .iter_mut()
            .filter_map(|p| p.run.as_mut())
            .chain(self.trackers.candidate_child())
            .find(|c| c.pid == pid);
        if let Some(c) = child {
            c.cpu.update(usage.ticks, now, self.ticks_per_s);
            c.rss_kib = u32::try_from(usage.rss_kib).unwrap_or(u32::MAX);
            c.cpus_allowed = Name32::new(&usage.cpus_allowed);
            c.fifo_priority = usage.fifo_priority.unwrap_or(0);
        }
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.procs.iter().position(|p| p.name() == name)
    }

    fn status(&self, now: u64) -> Vec<ProcessStatus> {
        let mut v: Vec<ProcessStatus> = self.procs.iter().map(|p| p.status(now)).collect();
        v.extend(self.candidate_status(now));
        v.truncate(MAX_PROCESSES);
        v
    }

    fn reply(&mut self, id: RequestId, ok: bool, message: &str, status: Vec<ProcessStatus>) {
        self.out.push(Action::Reply {
            id,
            reply: Reply {
                ok,
                message: message.to_string(),
                status,
            },
        });
    }

    /// The process table a status request would answer now, as published with each heartbeat.
    pub fn set_status(&self, seq: u64, now: u64) -> SetStatus {
        let rows = self.status(now);
        let mut s = SetStatus {
            seq,
            t_ns: now,
            n_processes: rows.len() as u32,
            ..SetStatus::default()
        };
        s.processes[..rows.len()].copy_from_slice(&rows);
        write_text(&mut s.message, &self.status_message());
        s
    }

    /// What a status answer says besides the rows: the safe state, once entered.
    pub fn status_message(&self) -> String {
        self.safe_state_message().unwrap_or_default()
    }

    /// Why requests other than status are refused during a shutdown.
    fn stopping_message(&self) -> String {
        self.safe_state_message()
            .unwrap_or_else(|| "shutting down".into())
    }

    fn beat(&self) -> Beat {
        let count = |s: State| self.procs.iter().filter(|p| p.state == s).count() as u64;
        let failed = count(State::Failed);
        Beat {
            state: if self.in_safe_state() {
                ProcState::Failed
            } else if self.shutting_down {
                ProcState::Stopped
            } else if failed > 0 {
                ProcState::Degraded
            } else {
                ProcState::Running
            },
            active_tracker: self.trackers.active,
            swaps: self.trackers.swaps,
            restarts: self.procs.iter().map(|p| p.restarts() as u64).sum(),
            running: count(State::Running),
            failed,
            safe_state: self.in_safe_state(),
        }
    }

    /// Stops the next process in reverse start order; one at a time, so the order holds. True once every
    /// child, old trackers included, is reaped.
    fn progress_shutdown(&mut self, now: u64) -> bool {
        self.abandon_swap_for_shutdown(now);
        for r in &mut self.retiring {
            r.term_at_ns = r.term_at_ns.min(now);
        }
        for p in &mut self.procs {
            if p.run.is_none() && p.state == State::Waiting {
                p.state = State::Stopped;
            }
        }
        let next = self
            .order
            .iter()
            .rev()
            .copied()
            .find(|&i| self.procs[i].run.is_some());
        if self.safe_state_holds_back(next, now) {
            return false;
        }
        if let Some(i) = next {
            let p = &mut self.procs[i];
            if !p.stopping_for(StopReason::Shutdown) {
                tracing::info!(process = %p.name(), "stopping");
                p.begin_stop(
                    StopReason::Shutdown,
                    now,
                    self.timeouts.stop_ns,
                    &mut self.out,
                );
            }
            return false;
        }
        self.retiring.is_empty()
    }
}
