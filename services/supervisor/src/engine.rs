//! The supervisor's loop: start the set in order, watch heartbeats, reap, restart, answer control requests,
//! hot-swap the tracker, and stop everything in reverse order.
//!
//! One thread, one loop: it sleeps on the `health` listener for at most `TICK` and then does everything
//! that is due, so no state is shared and every child is reaped by the same code path.

use crate::TRACKER_ID_ENV;
use crate::child::{Retiring, Running};
use crate::config::{self, Output, ProcessConfig, ProcessSet};
use crate::policy::{Decision, ExitKind, RestartBudget};
use crate::proc_stats;
use crate::spawn::{self, Launch};
use gaze_common::bus::{
    Bus, BusError, Instance, Ipc, Pub, Sub, leftover_resources, remove_domain_segment,
};
use gaze_common::clock::now_ns;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{
    ControlKind, ControlRequest, ControlResponse, Health, MAX_PROCESSES, Name32, ProcState,
    ProcessStatus, TargetObs, read_text, write_text,
};
use gaze_common::topics::heartbeat::{
    ACTIVE_TRACKER as ACTIVE_TRACKER_COUNTER, SUPERVISOR as SUPERVISOR_NAME,
};
use gaze_common::topics::{self};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::node::NodeState;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

const TICK: Duration = Duration::from_millis(20);
const MS: u64 = 1_000_000;
/// A target stream silent for this long does not have to be joined by a new tracker before a swap commits.
const TARGET_SILENT_NS: u64 = 1_000 * MS;
/// How long to keep the control port open after answering a shutdown, so the answer is read.
const SHUTDOWN_LINGER_NS: u64 = 2_000 * MS;

type Request = ActiveRequest<Ipc, ControlRequest, (), ControlResponse, ()>;

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("run directory {0}: {1}")]
    RunDir(PathBuf, std::io::Error),
    #[error("signal handler: {0}")]
    Signals(std::io::Error),
    #[error("{0}")]
    Command(String),
}

/// Everything the supervisor needs besides the set itself.
#[derive(Debug, Clone)]
pub struct Context {
    pub instance: Instance,
    /// Directory of the process-set file (`${CONFIG_DIR}`).
    pub config_dir: PathBuf,
    /// Directory of the gaze binaries (`${BIN_DIR}`).
    pub bin_dir: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    /// Waiting for dependencies or a restart delay.
    Waiting,
    /// Started, no heartbeat yet.
    Starting,
    Running,
    Stopping,
    Stopped,
    Failed,
}

impl State {
    fn reported(self) -> ProcState {
        match self {
            State::Waiting | State::Starting => ProcState::Starting,
            State::Running => ProcState::Running,
            State::Stopping | State::Stopped => ProcState::Stopped,
            State::Failed => ProcState::Failed,
        }
    }
}

/// Why a process is being stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StopReason {
    Hung,
    ByHand,
    Restart,
    Shutdown,
}

struct Proc {
    cfg: ProcessConfig,
    state: State,
    run: Option<Running>,
    stop: Option<StopReason>,
    budget: RestartBudget,
    restarts: u32,
    restart_at_ns: u64,
    ever_started: bool,
}

/// A tracker being swapped in, not yet active.
struct Candidate {
    run: Running,
    cmd: Vec<String>,
    tracker_id: u32,
    published: bool,
    deadline_ns: u64,
    request: Option<Request>,
}

/// After a swap the old tracker keeps publishing this long, so that fusion has seen the new active id
/// (in a supervisor heartbeat) before the old stream ends.
const OLD_TRACKER_GRACE_NS: u64 = 2 * HEARTBEAT_PERIOD_NS;

/// A control request answered once the process reaches a state.
struct Pending {
    request: Request,
    proc: usize,
    want_running: bool,
    deadline_ns: u64,
}

struct Engine {
    ctx: Context,
    set: ProcessSet,
    procs: Vec<Proc>,
    order: Vec<usize>,
    run_dir: PathBuf,
    swap_proc: Option<usize>,
    active_tracker: u32,
    next_tracker_id: u32,
    swaps: u64,
    candidate: Option<Candidate>,
    /// Old trackers after a swap, and abandoned candidates, until reaped.
    retiring: Vec<Retiring>,
    /// Publish a heartbeat in this tick (the active tracker changed).
    beat_now: bool,
    pending: Vec<Pending>,
    shutdown_requests: Vec<Request>,
    shutting_down: bool,
    last_target_ns: Option<u64>,
    ticks_per_s: u64,
}

impl Engine {
    fn stop_timeout_ns(&self) -> u64 {
        self.set.supervisor.stop_timeout_ms * MS
    }

    /// The variables of a command line (`${ALGO}` is replaced when a swap builds its command).
    fn vars(&self, name: &str, tracker_id: u32) -> impl Fn(&str) -> Option<String> {
        let run_dir = self.run_dir.display().to_string();
        let config_dir = self.ctx.config_dir.display().to_string();
        let bin_dir = self.ctx.bin_dir.display().to_string();
        let instance = self.ctx.instance.name().to_string();
        let name = name.to_string();
        move |v: &str| match v {
            "RUN_DIR" => Some(run_dir.clone()),
            "CONFIG_DIR" => Some(config_dir.clone()),
            "BIN_DIR" => Some(bin_dir.clone()),
            "INSTANCE" => Some(instance.clone()),
            "NAME" => Some(name.clone()),
            "TRACKER_ID" => Some(tracker_id.to_string()),
            _ => None,
        }
    }

    fn launch(&self, i: usize, cmd: &[String], tracker_id: u32) -> Result<Child, String> {
        let cfg = &self.procs[i].cfg;
        let vars = self.vars(&cfg.name, tracker_id);
        let argv = cmd
            .iter()
            .map(|w| config::substitute(w, &vars))
            .collect::<Result<Vec<_>, _>>()?;
        let mut env: Vec<(String, String)> = vec![
            (Instance::ENV.into(), self.ctx.instance.name().into()),
            ("GAZE_RUN_DIR".into(), self.run_dir.display().to_string()),
        ];
        if Some(i) == self.swap_proc {
            env.push((TRACKER_ID_ENV.into(), tracker_id.to_string()));
        }
        env.extend(cfg.env.iter().map(|(k, v)| (k.clone(), v.clone())));
        let log = (self.set.supervisor.output == Output::Files)
            .then(|| self.run_dir.join("logs").join(format!("{}.log", cfg.name)));
        let child = spawn::spawn(&Launch {
            name: &cfg.name,
            argv: &argv,
            env: &env,
            cpus: cfg.cpus.as_deref(),
            fifo_priority: cfg.fifo_priority,
            log: log.as_deref(),
        })
        .map_err(|e| format!("cannot start {:?}: {e}", argv[0]))?;
        tracing::info!(process = %cfg.name, pid = child.id(), ?argv, "started");
        Ok(child)
    }

    fn start(&mut self, i: usize, now: u64) {
        let cmd = self.procs[i].cfg.cmd.clone();
        let tid = if Some(i) == self.swap_proc {
            self.active_tracker
        } else {
            0
        };
        let p_name = self.procs[i].cfg.name.clone();
        match self.launch(i, &cmd, tid) {
            Ok(child) => {
                let p = &mut self.procs[i];
                p.run = Some(Running::new(child, now));
                p.state = State::Starting;
                p.ever_started = true;
            }
            Err(m) => {
                tracing::error!(process = %p_name, "{m}");
                self.after_exit(i, ExitKind::Failed, now);
            }
        }
    }

    fn after_exit(&mut self, i: usize, kind: ExitKind, now: u64) {
        let p = &mut self.procs[i];
        match p.budget.decide(p.cfg.restart, kind, now) {
            Decision::Restart { delay_ms } => {
                p.restarts += 1;
                p.state = State::Waiting;
                p.restart_at_ns = now + delay_ms * MS;
                tracing::warn!(process = %p.cfg.name, ?kind, delay_ms, restarts = p.restarts, "restarting");
            }
            Decision::Stopped => {
                p.state = State::Stopped;
                tracing::info!(process = %p.cfg.name, "stopped (exited cleanly)");
            }
            Decision::Failed(why) => {
                p.state = State::Failed;
                tracing::error!(process = %p.cfg.name, "failed: {why}");
            }
        }
    }

    fn begin_stop(&mut self, i: usize, reason: StopReason, now: u64) {
        let t = self.stop_timeout_ns();
        let p = &mut self.procs[i];
        match &mut p.run {
            Some(r) => {
                r.terminate(now, t);
                p.state = State::Stopping;
                p.stop = Some(reason);
            }
            None if reason == StopReason::Restart => {
                p.budget.reset();
                p.restarts += 1;
                p.state = State::Waiting;
                p.restart_at_ns = now;
            }
            None => p.state = State::Stopped,
        }
    }

    fn on_heartbeat(&mut self, h: &Health, now: u64) {
        if h.pid == std::process::id() {
            return;
        }
        if let Some(c) = self.candidate.as_mut().filter(|c| c.run.pid == h.pid) {
            c.run.last_beat_ns = Some(now);
            c.run.ready_ns.get_or_insert(now);
            return;
        }
        if self.retiring.iter().any(|r| r.run.pid == h.pid) {
            return;
        }
        // By pid; else by name, for a child that runs the real program under a wrapper.
        let idx = self
            .procs
            .iter()
            .position(|p| p.run.as_ref().is_some_and(|r| r.pid == h.pid))
            .or_else(|| {
                self.procs
                    .iter()
                    .position(|p| p.run.is_some() && p.cfg.name == h.name.as_str())
            });
        let Some(i) = idx else { return };
        let p = &mut self.procs[i];
        let Some(r) = p.run.as_mut() else { return };
        r.last_beat_ns = Some(now);
        if p.state == State::Starting {
            r.ready_ns = Some(now);
            p.state = State::Running;
            tracing::info!(process = %p.cfg.name, pid = r.pid, "ready (first heartbeat)");
        }
    }

    fn on_target(&mut self, obs: &TargetObs, now: u64) {
        self.last_target_ns = Some(now);
        if let Some(c) = self
            .candidate
            .as_mut()
            .filter(|c| c.tracker_id == obs.tracker_id)
        {
            c.published = true;
        }
    }

    fn reap(&mut self, now: u64) {
        for i in 0..self.procs.len() {
            let name = self.procs[i].cfg.name.clone();
            let Some(r) = self.procs[i].run.as_mut() else {
                continue;
            };
            r.escalate(&name, now);
            let Some(status) = r.try_exit(&name) else {
                continue;
            };
            let pid = r.pid;
            self.procs[i].run = None;
            let reason = self.procs[i].stop.take();
            tracing::info!(process = %name, pid, %status, ?reason, "exited");
            match reason {
                Some(StopReason::ByHand) | Some(StopReason::Shutdown) => {
                    self.procs[i].state = State::Stopped
                }
                Some(StopReason::Restart) => {
                    let p = &mut self.procs[i];
                    p.restarts += 1;
                    p.state = State::Waiting;
                    p.restart_at_ns = now;
                }
                Some(StopReason::Hung) => self.after_exit(i, ExitKind::Hung, now),
                None => {
                    let kind = if status.success() {
                        ExitKind::Clean
                    } else {
                        ExitKind::Failed
                    };
                    self.after_exit(i, kind, now);
                }
            }
        }
        let t = self.stop_timeout_ns();
        self.retiring.retain_mut(|r| {
            if now >= r.term_at_ns {
                r.run.terminate(now, t);
            }
            r.run.escalate(&r.name, now);
            match r.run.try_exit(&r.name) {
                Some(status) => {
                    tracing::info!(process = %r.name, pid = r.run.pid, %status, "retired");
                    false
                }
                None => true,
            }
        });
        let cand_exit = self
            .candidate
            .as_mut()
            .and_then(|c| c.run.try_exit("tracker candidate"));
        if let Some(status) = cand_exit {
            let c = self.candidate.take().expect("candidate present");
            tracing::error!(pid = c.run.pid, %status, "new tracker exited before it took over; swap abandoned");
            if let Some(req) = c.request {
                respond(
                    &req,
                    false,
                    &format!("new tracker exited ({status}); the old one stays active"),
                    &[],
                );
            }
        }
    }

    fn watch(&mut self, now: u64) {
        let hb = self.set.supervisor.heartbeat_timeout_ms * MS;
        let ready = self.set.supervisor.ready_timeout_ms * MS;
        for i in 0..self.procs.len() {
            let p = &mut self.procs[i];
            let Some(r) = p.run.as_ref() else { continue };
            let hung = match p.state {
                State::Starting => now.saturating_sub(r.started_ns) > ready,
                State::Running => r.last_beat_ns.is_some_and(|t| now.saturating_sub(t) > hb),
                _ => false,
            };
            if let Some(t) = r.ready_ns {
                p.budget.running_since(t, now);
            }
            if hung {
                tracing::warn!(process = %p.cfg.name, pid = r.pid, state = ?p.state, "no heartbeat: hung; stopping");
                self.begin_stop(i, StopReason::Hung, now);
            }
        }
    }

    fn start_due(&mut self, now: u64) {
        for k in 0..self.order.len() {
            let i = self.order[k];
            let p = &self.procs[i];
            if p.state != State::Waiting || p.restart_at_ns > now {
                continue;
            }
            // Dependencies gate the first start only: any process can restart on its own later.
            let deps_ready = p.ever_started
                || p.cfg.after.iter().all(|d| {
                    self.procs
                        .iter()
                        .any(|q| &q.cfg.name == d && q.state == State::Running)
                });
            if deps_ready {
                self.start(i, now);
            }
        }
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.procs.iter().position(|p| p.cfg.name == name)
    }

    fn status(&self, now: u64) -> Vec<ProcessStatus> {
        let mut v: Vec<ProcessStatus> = self
            .procs
            .iter()
            .map(|p| ProcessStatus {
                name: Name32::new(&p.cfg.name),
                pid: p.run.as_ref().map_or(0, |r| r.pid),
                state: p.state.reported() as u32,
                restarts: p.restarts,
                cpu_percent: p.run.as_ref().map_or(0.0, |r| r.cpu.percent()),
                heartbeat_age_ms: p.run.as_ref().map_or(-1.0, |r| r.heartbeat_age_ms(now)),
                ..ProcessStatus::default()
            })
            .collect();
        if let (Some(c), Some(i)) = (&self.candidate, self.swap_proc) {
            v.push(ProcessStatus {
                name: Name32::new(&format!("{}.next", self.procs[i].cfg.name)),
                pid: c.run.pid,
                state: if c.run.ready_ns.is_some() {
                    ProcState::Running
                } else {
                    ProcState::Starting
                } as u32,
                cpu_percent: c.run.cpu.percent(),
                heartbeat_age_ms: c.run.heartbeat_age_ms(now),
                ..ProcessStatus::default()
            });
        }
        v.truncate(MAX_PROCESSES);
        v
    }

    fn handle(&mut self, req: Request, now: u64) {
        let r = *req.payload();
        let name = r.name.as_str().to_string();
        let kind = ControlKind::from_u32(r.kind);
        tracing::info!(?kind, name = %name, arg = read_text(&r.arg), "control request");
        let status = self.status(now);
        let lookup = |e: &Engine| {
            e.find(&name)
                .ok_or_else(|| format!("no process named {name:?}"))
        };
        if self.shutting_down && kind != Some(ControlKind::Status) {
            if kind == Some(ControlKind::Shutdown) {
                self.shutdown_requests.push(req);
            } else {
                respond(&req, false, "shutting down", &status);
            }
            return;
        }
        let wait_ns =
            (self.set.supervisor.stop_timeout_ms + self.set.supervisor.ready_timeout_ms) * MS;
        // The swapped process changes hands at commit; stopping it meanwhile would race the swap.
        let swapping = self.candidate.is_some() && self.find(&name) == self.swap_proc;
        if swapping
            && matches!(
                kind,
                Some(ControlKind::Stop | ControlKind::Restart | ControlKind::Start)
            )
        {
            respond(
                &req,
                false,
                "a swap of this process is in progress; try again when it is done",
                &status,
            );
            return;
        }
        match kind {
            Some(ControlKind::Status) => respond(&req, true, "", &status),
            Some(ControlKind::Shutdown) => {
                tracing::info!("shutdown requested");
                self.shutting_down = true;
                self.shutdown_requests.push(req);
            }
            Some(k @ (ControlKind::Start | ControlKind::Stop | ControlKind::Restart)) => {
                match lookup(self) {
                    Ok(i) => {
                        match k {
                            ControlKind::Start => {
                                let p = &mut self.procs[i];
                                if matches!(p.state, State::Stopped | State::Failed) {
                                    p.budget.reset();
                                    p.state = State::Waiting;
                                    p.restart_at_ns = now;
                                }
                            }
                            ControlKind::Stop => self.begin_stop(i, StopReason::ByHand, now),
                            _ => self.begin_stop(i, StopReason::Restart, now),
                        }
                        // The answer waits until the process is where the request wants it.
                        self.pending.push(Pending {
                            request: req,
                            proc: i,
                            want_running: k != ControlKind::Stop,
                            deadline_ns: now + wait_ns,
                        });
                    }
                    Err(m) => respond(&req, false, &m, &status),
                }
            }
            Some(ControlKind::SwapTracker) => match self.begin_swap(&r, &req, now) {
                Err(m) => respond(&req, false, &m, &status),
                Ok(true) => {
                    if let Some(c) = self.candidate.as_mut() {
                        c.request = Some(req);
                    }
                }
                Ok(false) => {}
            },
            None => respond(
                &req,
                false,
                &format!("unknown request kind {}", r.kind),
                &status,
            ),
        }
    }

    /// Ok(true): a candidate runs and the request waits for it; Ok(false): answered already.
    fn begin_swap(&mut self, r: &ControlRequest, req: &Request, now: u64) -> Result<bool, String> {
        let (Some(i), Some(swap)) = (self.swap_proc, self.set.swap.clone()) else {
            return Err("this process set has no [swap] section".into());
        };
        if self.candidate.is_some() {
            return Err("a swap is already in progress".into());
        }
        let cmd_text = read_text(&r.arg);
        let algo = r.name.as_str();
        let tracker_id = self.next_tracker_id;
        let cmd: Vec<String> = if !cmd_text.is_empty() {
            config::split_command(cmd_text)
        } else if !algo.is_empty() {
            // ${ALGO} now, the other variables at each launch.
            swap.algo_cmd
                .iter()
                .map(|w| w.replace("${ALGO}", algo))
                .collect()
        } else {
            return Err("swap needs --algo ALGO or --cmd \"...\"".into());
        };
        let p_running = self.procs[i].state == State::Running;
        self.next_tracker_id += 1;
        if !p_running {
            // Nothing to keep alive: take the new command and start it.
            let p = &mut self.procs[i];
            p.cfg.cmd = cmd;
            p.budget.reset();
            if p.run.is_none() {
                p.state = State::Waiting;
                p.restart_at_ns = now;
            }
            self.active_tracker = tracker_id;
            self.swaps += 1;
            respond(
                req,
                true,
                &format!(
                    "{} was not running; starting it with the new command as tracker {tracker_id}",
                    self.procs[i].cfg.name
                ),
                &self.status(now),
            );
            return Ok(false);
        }
        let child = self.launch(i, &cmd, tracker_id)?;
        tracing::info!(
            tracker_id,
            pid = child.id(),
            "swap: new tracker started; waiting for it to publish"
        );
        self.candidate = Some(Candidate {
            run: Running::new(child, now),
            cmd,
            tracker_id,
            published: false,
            deadline_ns: now + swap.timeout_ms * MS,
            request: None,
        });
        Ok(true)
    }

    fn progress_swap(&mut self, now: u64) {
        let Some(i) = self.swap_proc else { return };
        let Some(c) = self.candidate.as_mut() else {
            return;
        };
        let silent = self
            .last_target_ns
            .is_none_or(|t| now.saturating_sub(t) > TARGET_SILENT_NS);
        let ready = c.run.ready_ns.is_some() && (c.published || silent);
        if !ready {
            if now >= c.deadline_ns {
                let mut c = self.candidate.take().expect("candidate present");
                let why = if c.run.ready_ns.is_none() {
                    "sent no heartbeat"
                } else {
                    "published no target observation with its tracker id (does its command pass --id ${TRACKER_ID}?)"
                };
                tracing::error!(
                    pid = c.run.pid,
                    tracker_id = c.tracker_id,
                    "swap abandoned: new tracker {why}"
                );
                if let Some(req) = c.request.take() {
                    respond(
                        &req,
                        false,
                        &format!("new tracker {why} in time; the old one stays active"),
                        &self.status(now),
                    );
                }
                self.retiring.push(Retiring {
                    name: "tracker candidate".into(),
                    run: c.run,
                    term_at_ns: now,
                });
            }
            return;
        }
        let mut c = self.candidate.take().expect("candidate present");
        let p = &mut self.procs[i];
        let old_id = self.active_tracker;
        let old = p.run.take();
        let old_pid = old.as_ref().map_or(0, |o| o.pid);
        if let Some(o) = old {
            self.retiring.push(Retiring {
                name: format!("{} (old)", p.cfg.name),
                run: o,
                term_at_ns: now + OLD_TRACKER_GRACE_NS,
            });
        }
        let new_pid = c.run.pid;
        p.cfg.cmd = c.cmd.clone();
        p.run = Some(c.run);
        p.state = State::Running;
        p.stop = None;
        p.budget.reset();
        self.active_tracker = c.tracker_id;
        self.swaps += 1;
        self.beat_now = true;
        let msg = format!(
            "swapped {}: tracker id {old_id} (pid {old_pid}) -> {} (pid {new_pid})",
            p.cfg.name, c.tracker_id
        );
        tracing::info!("{msg}");
        if let Some(req) = c.request.take() {
            respond(&req, true, &msg, &self.status(now));
        }
    }

    fn settle_pending(&mut self, now: u64) {
        let status = self.status(now);
        let procs = &self.procs;
        self.pending.retain(|pd| {
            let p = &procs[pd.proc];
            let done = if pd.want_running {
                matches!(p.state, State::Running | State::Failed | State::Stopped)
            } else {
                matches!(p.state, State::Stopped | State::Failed)
            };
            let timed_out = now >= pd.deadline_ns;
            if done || timed_out {
                let ok = done && (p.state == State::Running) == pd.want_running;
                let msg = format!(
                    "{}: {}{}",
                    p.cfg.name,
                    p.state.reported().name(),
                    if timed_out && !done {
                        " (timed out waiting)"
                    } else {
                        ""
                    }
                );
                respond(&pd.request, ok, &msg, &status);
                return false;
            }
            true
        });
    }

    fn sample_cpu(&mut self, now: u64) {
        let tps = self.ticks_per_s;
        let runs = self
            .procs
            .iter_mut()
            .filter_map(|p| p.run.as_mut())
            .chain(self.candidate.as_mut().map(|c| &mut c.run));
        for r in runs {
            if let Some(t) = proc_stats::read_ticks(r.pid) {
                r.cpu.update(t, now, tps);
            }
        }
    }

    fn heartbeat(&self, hb: &mut Heartbeat) -> Health {
        let running = self
            .procs
            .iter()
            .filter(|p| p.state == State::Running)
            .count() as u64;
        let failed = self
            .procs
            .iter()
            .filter(|p| p.state == State::Failed)
            .count() as u64;
        let restarts: u64 = self.procs.iter().map(|p| p.restarts as u64).sum();
        let state = if self.shutting_down {
            ProcState::Stopped
        } else if failed > 0 {
            ProcState::Degraded
        } else {
            ProcState::Running
        };
        hb.beat(
            state,
            0,
            &[
                (ACTIVE_TRACKER_COUNTER, self.active_tracker as u64),
                ("swaps", self.swaps),
                ("restarts", restarts),
                ("running", running),
                ("failed", failed),
            ],
        )
    }

    /// Stops the next process in reverse start order; one at a time, so the order holds.
    fn progress_shutdown(&mut self, now: u64) -> bool {
        if let Some(mut c) = self.candidate.take() {
            if let Some(req) = c.request.take() {
                respond(&req, false, "shutting down", &[]);
            }
            self.retiring.push(Retiring {
                name: "tracker candidate".into(),
                run: c.run,
                term_at_ns: now,
            });
        }
        for r in &mut self.retiring {
            r.term_at_ns = r.term_at_ns.min(now);
        }
        for p in &mut self.procs {
            if p.run.is_none() && p.state == State::Waiting {
                p.state = State::Stopped;
            }
        }
        if let Some(&i) = self
            .order
            .iter()
            .rev()
            .find(|&&i| self.procs[i].run.is_some())
        {
            if self.procs[i].stop != Some(StopReason::Shutdown) {
                tracing::info!(process = %self.procs[i].cfg.name, "stopping");
                self.begin_stop(i, StopReason::Shutdown, now);
            }
            return false;
        }
        self.retiring.is_empty()
    }
}

fn respond(req: &Request, ok: bool, message: &str, status: &[ProcessStatus]) {
    let mut resp = ControlResponse {
        ok,
        n_processes: status.len().min(MAX_PROCESSES) as u32,
        ..ControlResponse::default()
    };
    resp.processes[..status.len().min(MAX_PROCESSES)]
        .copy_from_slice(&status[..status.len().min(MAX_PROCESSES)]);
    write_text(&mut resp.message, message);
    if let Err(e) = req.send_copy(resp) {
        tracing::warn!("control response not delivered: {e:?}");
    }
}

/// The bus ports the loop uses.
struct Ports {
    server: Server<Ipc, ControlRequest, (), ControlResponse, ()>,
    health: Sub<Health>,
    target: Option<Sub<TargetObs>>,
    beat: Pub<Health>,
}

/// Runs the set until SIGINT/SIGTERM or a shutdown request, then stops it and checks for leftovers.
pub fn run(set: ProcessSet, ctx: Context) -> Result<(), EngineError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, stop.clone()).map_err(EngineError::Signals)?;
    }
    let run_dir = PathBuf::from(
        config::substitute(&set.supervisor.run_dir, &|v| {
            (v == "INSTANCE").then(|| ctx.instance.name().to_string())
        })
        .map_err(EngineError::Command)?,
    );
    std::fs::create_dir_all(run_dir.join("logs"))
        .map_err(|e| EngineError::RunDir(run_dir.clone(), e))?;
    let _wake = set.supervisor.cpu_wake_latency_us.and_then(|us| {
        match crate::wake::WakeLatency::request(us) {
            Ok(w) => {
                tracing::info!(
                    us,
                    "CPU wake-up latency requested (PM QoS) while the set runs"
                );
                Some(w)
            }
            Err(e) => {
                tracing::warn!(
                    us,
                    "CPU wake-up latency request refused ({}: {e}); idle CPUs may sleep",
                    crate::wake::PM_QOS_CPU_LATENCY
                );
                None
            }
        }
    });
    let bus = Bus::open_with(&ctx.instance, SUPERVISOR_NAME, SignalHandlingMode::Disabled)?;
    let ports = Ports {
        server: bus.control_server().map_err(|e| {
            EngineError::Command(format!(
                "{e} (is another supervisor running for instance {:?}?)",
                ctx.instance.name()
            ))
        })?,
        health: bus.subscriber(&topics::HEALTH)?,
        target: if set.swap.is_some() {
            Some(bus.subscriber(&topics::TARGET)?)
        } else {
            None
        },
        beat: bus.publisher(&topics::HEALTH)?,
    };
    let order = config::start_order(&set.process)
        .map_err(|n| EngineError::Command(format!("dependency cycle through {n}")))?;
    let swap_proc = set
        .swap
        .as_ref()
        .and_then(|s| set.process.iter().position(|p| p.name == s.process));
    let procs = set
        .process
        .iter()
        .map(|c| Proc {
            cfg: c.clone(),
            state: State::Waiting,
            run: None,
            stop: None,
            budget: RestartBudget::new(&set.supervisor),
            restarts: 0,
            restart_at_ns: 0,
            ever_started: false,
        })
        .collect();
    let mut e = Engine {
        ctx,
        set,
        procs,
        order,
        run_dir,
        swap_proc,
        active_tracker: 1,
        next_tracker_id: 2,
        swaps: 0,
        candidate: None,
        retiring: Vec::new(),
        beat_now: false,
        pending: Vec::new(),
        shutdown_requests: Vec::new(),
        shutting_down: false,
        last_target_ns: None,
        ticks_per_s: proc_stats::ticks_per_second(),
    };
    tracing::info!(instance = e.ctx.instance.name(), run_dir = %e.run_dir.display(), processes = e.procs.len(), "supervisor up");
    let mut hb = Heartbeat::new(SUPERVISOR_NAME);
    let mut next_beat = 0u64;
    let mut next_cpu = 0u64;
    loop {
        let _ = ports.health.listener().timed_wait(|_| {}, TICK);
        let now = now_ns();
        if stop.swap(false, Ordering::Relaxed) && !e.shutting_down {
            tracing::info!("signal received: stopping the set");
            e.shutting_down = true;
        }
        let mut beats = Vec::new();
        if let Err(err) = ports.health.drain(|h| beats.push(h)) {
            tracing::warn!("health: {err}");
        }
        for h in &beats {
            e.on_heartbeat(h, now);
        }
        if let Some(t) = &ports.target {
            let mut obs = Vec::new();
            if let Err(err) = t.drain(|o| obs.push(o)) {
                tracing::warn!("target: {err}");
            }
            for o in &obs {
                e.on_target(o, now);
            }
        }
        e.reap(now);
        e.watch(now);
        loop {
            match ports.server.receive() {
                Ok(Some(req)) => e.handle(req, now),
                Ok(None) => break,
                Err(err) => {
                    tracing::warn!("control: {err:?}");
                    break;
                }
            }
        }
        if e.shutting_down {
            if e.progress_shutdown(now) {
                break;
            }
        } else {
            e.start_due(now);
            e.progress_swap(now);
        }
        e.settle_pending(now);
        if now >= next_cpu {
            e.sample_cpu(now);
            next_cpu = now + 1_000 * MS;
        }
        if now >= next_beat || e.beat_now {
            e.beat_now = false;
            if let Err(err) = ports.beat.send(e.heartbeat(&mut hb)) {
                tracing::warn!("heartbeat: {err}");
            }
            next_beat = now + HEARTBEAT_PERIOD_NS;
        }
    }
    tracing::info!("all processes stopped");
    let now = now_ns();
    let status = e.status(now);
    for req in &e.shutdown_requests {
        respond(req, true, "all processes stopped", &status);
    }
    // Keep the port until each asker has read its answer (it drops the request when it has).
    let linger_end = now + SHUTDOWN_LINGER_NS;
    while e.shutdown_requests.iter().any(|r| r.is_connected()) && now_ns() < linger_end {
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(e.shutdown_requests);
    drop(ports);
    drop(bus);
    check_leftovers(&e.ctx.instance);
    Ok(())
}

/// After the last child exited: remove what dead nodes left, report anything else, and remove the domain
/// segment when the instance is empty.
fn check_leftovers(instance: &Instance) {
    if let Ok(cfg) = instance.iceoryx_config() {
        let _ = Node::<Ipc>::list(&cfg, |state| {
            if let NodeState::Dead(view) = state
                && let Err(e) = view.try_remove_stale_resources()
            {
                tracing::warn!("removing a dead node's resources: {e:?}");
            }
            CallbackProgression::Continue
        });
    }
    // Clients (a `down` that just got its answer) close their nodes within moments.
    let deadline = now_ns() + 3_000 * MS;
    let mut left = leftover_resources(instance);
    while !left.is_empty() && now_ns() < deadline {
        std::thread::sleep(Duration::from_millis(50));
        left = leftover_resources(instance);
    }
    if left.is_empty() {
        // SAFETY: every child has been reaped and our own node is dropped; no process of the instance is left.
        match unsafe { remove_domain_segment(instance) } {
            Ok(_) => tracing::info!(instance = instance.name(), "no iceoryx2 resources left"),
            Err(e) => tracing::warn!("removing the domain segment: {e}"),
        }
    } else {
        tracing::warn!(
            instance = instance.name(),
            ?left,
            "iceoryx2 resources left behind (another process of the instance still runs?)"
        );
    }
}

/// Loads a set and resolves the directories the way `scripts/gaze up` does.
pub fn context_for(file: &Path, instance: Instance) -> Context {
    let config_dir = file
        .parent()
        .map(|d| {
            if d.as_os_str().is_empty() {
                Path::new(".")
            } else {
                d
            }
        })
        .and_then(|d| d.canonicalize().ok())
        .unwrap_or_else(|| PathBuf::from("."));
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."));
    Context {
        instance,
        config_dir,
        bin_dir,
    }
}
