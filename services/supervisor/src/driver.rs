//! The supervisor's IO around the engine: signals, the run directory, the bus (control server, `health` and
//! `target` subscribers, its own heartbeat), the child processes. It feeds the engine events and performs
//! its actions.
//!
//! One thread, one loop: it sleeps on the `health` listener for at most `TICK`, then feeds what arrived and
//! a tick, so no state is shared and every child is reaped by the same code path.

use crate::active_tracker::ActiveTrackerOut;
use crate::config::{self, ProcessSet};
use crate::engine::{Action, Engine, Event, Paths, Reply, RequestId, SafeStateReport, Sig};
use crate::notify::Notifier;
use crate::spawn::{self, Launch};
use crate::{proc_stats, wake};
use gaze_common::bus::{
    Bus, BusError, Instance, Ipc, PolledSub, Pub, Sub, leftover_resources, remove_domain_segment,
};
use gaze_common::clock::now_ns;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{ControlRequest, ControlResponse, EyeCommand, Health, SetStatus, TargetObs};
use gaze_common::topics::{self, heartbeat::SUPERVISOR};
use gaze_common::{private_files, runtime_dir};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::node::NodeState;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

const TICK: Duration = Duration::from_millis(20);
const MS: u64 = 1_000_000;
/// How long to keep the control port open after the last answers (a shutdown's), so they are read.
const SHUTDOWN_LINGER_NS: u64 = 2_000 * MS;

type Request = ActiveRequest<Ipc, ControlRequest, (), ControlResponse, ()>;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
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

/// Resolves the directories of a set file the way `scripts/gaze up` does.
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
    let bin_dir = gaze_common::bin_dir::bin_dir();
    Context {
        instance,
        config_dir,
        bin_dir,
    }
}

/// How the supervisor ended.
#[derive(Debug)]
pub enum Ended {
    /// By a signal or a shutdown request.
    Stopped,
    /// In the safe state (the caller exits with `SAFE_STATE_EXIT`).
    SafeState(SafeStateReport),
}

/// Runs the set until SIGINT/SIGTERM/SIGHUP, a shutdown request or the safe state, then stops it and checks
/// for leftovers. `notifier`: systemd's, when it started the supervisor.
pub fn run(set: ProcessSet, ctx: Context, notifier: Option<Notifier>) -> Result<Ended, RunError> {
    let signalled = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, signalled.clone()).map_err(RunError::Signals)?;
    }
    let run_dir = PathBuf::from(
        config::substitute(&set.supervisor.run_dir, &|v| {
            runtime_dir::run_dir_var(&ctx.instance, v)
        })
        .map_err(RunError::Command)?,
    );
    for dir in [run_dir.clone(), run_dir.join("logs")] {
        private_files::private_dir(&dir).map_err(|e| RunError::RunDir(dir, e.into()))?;
    }
    let _wake = set
        .supervisor
        .cpu_wake_latency_us
        .and_then(request_wake_latency);
    if let Some(cpus) = &set.supervisor.cpus {
        gaze_common::rt::apply_best_effort(SUPERVISOR, Some(cpus), None);
    }
    let bus = Bus::open_with(&ctx.instance, SUPERVISOR, SignalHandlingMode::Disabled)?;
    let server = bus.control_server().map_err(|e| {
        RunError::Command(format!(
            "{e} (is another supervisor running for instance {:?}?)",
            ctx.instance.name()
        ))
    })?;
    // Before any process starts: no other may name the active tracker.
    let active_tracker = ActiveTrackerOut::open(&bus).map_err(|e| {
        RunError::Command(format!(
            "{e} (only the supervisor of the instance may publish it)"
        ))
    })?;
    let has_swap = set.swap.is_some();
    let n = set.process.len();
    let paths = paths(&ctx, run_dir);
    tracing::info!(instance = ctx.instance.name(), run_dir = %paths.run_dir.display(), processes = n, "supervisor up");
    let mut engine =
        Engine::new(set, paths, proc_stats::ticks_per_second()).map_err(RunError::Command)?;
    let inputs = Inputs {
        server,
        health: bus.subscriber(&topics::HEALTH)?,
        target: match has_swap {
            true => Some(bus.subscriber(&topics::TARGET)?),
            false => None,
        },
        eye_command: match engine.watches_commands() {
            true => Some(bus.polled_subscriber(&topics::EYE_COMMAND)?),
            false => None,
        },
    };
    let mut io = Io::new(
        bus.publisher(&topics::HEALTH)?,
        bus.publisher(&topics::SET_STATUS)?,
        active_tracker,
        notifier,
    );
    io.notify("READY=1");
    while !io.exit {
        io.answered.clear();
        inputs.turn(&mut engine, &mut io, &signalled);
    }
    // The last ping covers the linger and the leftover check below (5 s at most, half the watchdog).
    io.notify("STOPPING=1\nWATCHDOG=1");
    // Keep the port until each asker has read its answer (it drops the request when it has).
    let linger_end = now_ns() + SHUTDOWN_LINGER_NS;
    while io.answered.iter().any(|r| r.is_connected()) && now_ns() < linger_end {
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(io);
    drop(inputs);
    drop(bus);
    check_leftovers(&ctx.instance);
    Ok(engine
        .safe_state_report()
        .map_or(Ended::Stopped, Ended::SafeState))
}

fn paths(ctx: &Context, run_dir: PathBuf) -> Paths {
    Paths {
        instance: ctx.instance.name().to_string(),
        run_dir,
        config_dir: ctx.config_dir.clone(),
        bin_dir: ctx.bin_dir.clone(),
    }
}

/// The set's safe-state command, run once with the set not running (systemd's `ExecStopPost`): its output
/// goes to the supervisor's. Returns its exit status (1 if it timed out or died of a signal).
pub fn safe_state_once(set: ProcessSet, ctx: Context) -> Result<i32, RunError> {
    let run_dir = PathBuf::from(
        config::substitute(&set.supervisor.run_dir, &|v| {
            runtime_dir::run_dir_var(&ctx.instance, v)
        })
        .map_err(RunError::Command)?,
    );
    let engine = Engine::new(set, paths(&ctx, run_dir), proc_stats::ticks_per_second())
        .map_err(RunError::Command)?;
    let (Some(launch), Some(timeout_ms)) =
        (engine.safe_state_launch(), engine.safe_state_timeout_ms())
    else {
        tracing::info!("the set has no [safe_state]: nothing to do");
        return Ok(0);
    };
    let launch = Launch {
        log: None,
        ..launch.map_err(RunError::Command)?
    };
    let mut child = spawn::spawn(&launch)
        .map_err(|e| RunError::Command(format!("cannot start {:?}: {e}", launch.argv[0])))?;
    tracing::info!(argv = ?launch.argv, "safe state");
    let deadline = now_ns() + timeout_ms * MS;
    loop {
        if let Some(status) = child
            .try_wait()
            .map_err(|e| RunError::Command(e.to_string()))?
        {
            tracing::info!(%status, "safe-state command ended");
            return Ok(status.code().unwrap_or(1));
        }
        if now_ns() >= deadline {
            tracing::error!(timeout_ms, "safe-state command timed out; SIGKILL");
            spawn::signal_group(child.id(), libc::SIGKILL);
            let _ = child.wait();
            return Ok(1);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn request_wake_latency(us: u32) -> Option<wake::WakeLatency> {
    match wake::WakeLatency::request(us) {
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
                wake::PM_QOS_CPU_LATENCY
            );
            None
        }
    }
}

/// The ports the loop reads.
struct Inputs {
    server: Server<Ipc, ControlRequest, (), ControlResponse, ()>,
    health: Sub<Health>,
    /// Only when the set has a `[swap]`.
    target: Option<Sub<TargetObs>>,
    /// Only when the safe state watches for silence; polled, so fusion's publish wakes no one more.
    eye_command: Option<PolledSub<EyeCommand>>,
}

impl Inputs {
    /// Waits up to `TICK` for a heartbeat, then feeds what arrived (a signal, heartbeats, observations,
    /// exits, requests) and a tick.
    fn turn(&self, engine: &mut Engine, io: &mut Io, signalled: &AtomicBool) {
        let _ = self.health.listener().timed_wait(|_| {}, TICK);
        let now = now_ns();
        if signalled.swap(false, Ordering::Relaxed) {
            io.feed(engine, now, Event::Signal);
        }
        let mut beats = Vec::new();
        if let Err(e) = self.health.drain_from(|h| beats.push(h)) {
            tracing::warn!("health: {e}");
        }
        // Our own heartbeat comes back on the same topic.
        for h in beats.iter().filter(|h| h.pid != Some(std::process::id())) {
            let Some(pid) = h.pid.map(child_of) else {
                continue;
            };
            let name = h.value.name.as_str().to_string();
            io.feed(engine, now, Event::Heartbeat { pid, name });
        }
        if let Some(t) = &self.target {
            let mut obs = Vec::new();
            if let Err(e) = t.drain(|o| obs.push(o)) {
                tracing::warn!("target: {e}");
            }
            for o in &obs {
                let tracker_id = o.tracker_id;
                io.feed(engine, now, Event::Target { tracker_id });
            }
        }
        if let Some(c) = &self.eye_command {
            match c.drain(|_| {}) {
                Ok(0) => {}
                Ok(_) => io.feed(engine, now, Event::EyeCommand),
                Err(e) => tracing::warn!("eye_command: {e}"),
            }
        }
        for (pid, status) in io.reap() {
            io.feed(engine, now, Event::Exited { pid, status });
        }
        loop {
            match self.server.receive() {
                Ok(Some(req)) => {
                    let (id, request) = io.keep(req);
                    io.feed(engine, now, Event::Request { id, request });
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("control: {e:?}");
                    break;
                }
            }
        }
        io.feed(engine, now, Event::Tick);
        if let Some(n) = &mut io.notifier {
            n.ping_if_due(now);
        }
    }
}

/// What the engine's actions act on: the children by pid, the open requests by id, the heartbeat port.
struct Io {
    children: BTreeMap<u32, (String, Child)>,
    requests: HashMap<RequestId, Request>,
    next_request: RequestId,
    /// The requests answered in this turn: after the last turn, kept until read.
    answered: Vec<Request>,
    beat: Pub<Health>,
    heartbeat: Heartbeat,
    /// The process table with each heartbeat, and its sequence number.
    set_status: Pub<SetStatus>,
    set_status_seq: u64,
    active_tracker: ActiveTrackerOut,
    notifier: Option<Notifier>,
    /// The safe state was told to systemd.
    safe_state_told: bool,
    exit: bool,
}

impl Io {
    fn new(
        beat: Pub<Health>,
        set_status: Pub<SetStatus>,
        active_tracker: ActiveTrackerOut,
        notifier: Option<Notifier>,
    ) -> Self {
        Self {
            children: BTreeMap::new(),
            requests: HashMap::new(),
            next_request: 0,
            answered: Vec::new(),
            beat,
            heartbeat: Heartbeat::new(SUPERVISOR),
            set_status,
            set_status_seq: 0,
            active_tracker,
            notifier,
            safe_state_told: false,
            exit: false,
        }
    }

    fn notify(&self, message: &str) {
        if let Some(n) = &self.notifier {
            n.send(message);
        }
    }

    /// Feeds `event` and performs the actions, feeding back what they produce (spawn results, CPU times).
    fn feed(&mut self, engine: &mut Engine, now: u64, event: Event) {
        let mut todo = VecDeque::from(engine.handle(now, event));
        while let Some(action) = todo.pop_front() {
            match action {
                Action::Spawn { ticket, launch } => {
                    let result = self.spawn(&launch);
                    todo.extend(engine.handle(now, Event::Spawned { ticket, result }));
                }
                Action::Signal { pid, sig } => spawn::signal_group(
                    pid,
                    match sig {
                        Sig::Term => libc::SIGTERM,
                        Sig::Kill => libc::SIGKILL,
                    },
                ),
                Action::Reply { id, reply } => self.reply(id, &reply),
                Action::Beat(b) => {
                    let h = self.heartbeat.beat(b.state, 0, &b.counters());
                    if let Err(e) = self.beat.send(h) {
                        tracing::warn!("heartbeat: {e}");
                    }
                    self.active_tracker.publish(b.active_tracker);
                    self.set_status_seq += 1;
                    let table = engine.set_status(self.set_status_seq, now);
                    if let Err(e) = self.set_status.send(table) {
                        tracing::warn!("set status: {e}");
                    }
                    if b.safe_state && !self.safe_state_told {
                        self.safe_state_told = true;
                        let why = engine.status_message();
                        self.notify(&format!("STATUS={why}"));
                    }
                }
                Action::SampleUsage => {
                    let pids: Vec<u32> = self.children.keys().copied().collect();
                    for pid in pids {
                        if let Some(usage) = proc_stats::read_usage(pid) {
                            todo.extend(engine.handle(now, Event::Usage { pid, usage }));
                        }
                    }
                }
                Action::Exit => self.exit = true,
            }
        }
    }

    fn spawn(&mut self, l: &Launch) -> Result<u32, String> {
        let child = spawn::spawn(l).map_err(|e| format!("cannot start {:?}: {e}", l.argv[0]))?;
        let pid = child.id();
        tracing::info!(process = %l.name, pid, argv = ?l.argv, "started");
        self.children.insert(pid, (l.name.clone(), child));
        Ok(pid)
    }

    /// The children that exited since the last call.
    fn reap(&mut self) -> Vec<(u32, ExitStatus)> {
        let mut exited = Vec::new();
        for (&pid, (name, child)) in &mut self.children {
            match child.try_wait() {
                Ok(Some(status)) => exited.push((pid, status)),
                Ok(None) => {}
                Err(e) => tracing::error!(process = %name, pid, "waitpid: {e}"),
            }
        }
        for (pid, _) in &exited {
            self.children.remove(pid);
        }
        exited
    }

    /// Holds a received request until the engine answers it.
    fn keep(&mut self, req: Request) -> (RequestId, Box<ControlRequest>) {
        let id = self.next_request;
        self.next_request += 1;
        let payload = Box::new(*req.payload());
        self.requests.insert(id, req);
        (id, payload)
    }

    fn reply(&mut self, id: RequestId, reply: &Reply) {
        let Some(req) = self.requests.remove(&id) else {
            return;
        };
        if let Err(e) = req.send_copy(reply.to_response()) {
            tracing::warn!("control response not delivered: {e:?}");
        }
        self.answered.push(req);
    }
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

/// The child a heartbeat's sender belongs to: its process group, which is the child's pid (each child leads
/// its own group), so a program run under a wrapper counts for the child the supervisor started. The pid
/// comes from the sample's header, which iceoryx2 writes in the sending port: a payload's `pid` field could
/// name any process.
fn child_of(pid: u32) -> u32 {
    // SAFETY: getpgid has no memory-safety preconditions.
    let group = unsafe { libc::getpgid(pid as libc::pid_t) };
    u32::try_from(group).ok().filter(|&g| g > 0).unwrap_or(pid)
}
