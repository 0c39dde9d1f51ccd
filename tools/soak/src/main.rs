//! gaze-soak: runs the soak set (`config/soak.toml`) under a real supervisor on an instance of its own,
//! injects faults on a schedule (`kill -9` of each process in turn, garbage and silence on the serial line,
//! subscriber restarts under running publishers; the stubs add NaN, infinite and wrong-size samples all the
//! time), watches the bus, and writes `DIR/soak.json`. Exits non-zero when an invariant is broken, and
//! only then: a stale or NaN command executed, a process not back within `RESTART_TIMEOUT`, a frozen process
//! that did not go on, a process or an iceoryx2 resource left behind.
//!
//! A process that dies outside the schedule (killed by something else, crashed; the emulated bus also when
//! its stdin closes) is listed in `unscheduled_deaths` and restarted as for any death: by the supervisor,
//! and the bus by gaze-soak, which runs it. The soak goes on. A fault whose target is down waits for it to
//! be back; one whose target died after it was found, or the bus's stdin closed, is counted in
//! `faults_skipped`.
//!
//! `restart_ms` is, per fault, kill (or restart request) → the first heartbeat of the new pid; for the bus,
//! kill → the motor executing commands again (gaze-motor may lose its line and be restarted on the way).
//! IMU gaps at fusion are the `imu_gaps` counters of every fusion lifetime; those from the kill of the IMU
//! stub or of fusion until 2 s after it is back are the injected ones.

use anyhow::{Context as _, bail};
use clap::Parser;
use gaze_common::bus::{Bus, Instance, leftover_resources, remove_domain_segment};
use gaze_common::clock::now_ns;
use gaze_common::msg::{ControlKind, EyeCommand, Health, MotorState, motor_outcome};
use gaze_common::rt;
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE};
use gaze_supervisor::config::{self, substitute};
use gaze_supervisor::control::{self, StatusRow};
use gaze_supervisor::proc_stats::rss_kib;
use gaze_supervisor::soak::{
    self, DeathWatch, Fault, LifetimeCounter, RssTrack, StaleExecution, StaleKind, UnscheduledDeath,
};
use serde_json::json;
use std::collections::{BTreeMap, HashMap};
use std::io::Write as _;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "Soak and fault run of the gaze process set; writes DIR/soak.json")]
struct Args {
    /// The process set.
    #[arg(long, default_value = "config/soak.toml")]
    set: PathBuf,
    /// How long faults are injected, minutes.
    #[arg(long, default_value_t = 1.0)]
    minutes: f64,
    /// Seconds between faults.
    #[arg(long, default_value_t = 10.0)]
    kill_every: f64,
    #[arg(long, default_value = "runs/soak")]
    out: PathBuf,
}

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
/// A killed process that is not back after this long counts as not restarted.
const RESTART_TIMEOUT: Duration = Duration::from_secs(30);
/// How long a silenced drive stays silent.
const SILENCE: Duration = Duration::from_secs(2);
/// When a frozen process is checked after it was continued.
const FREEZE_CHECK: Duration = Duration::from_secs(2);
/// IMU gaps at fusion this soon after an injected IMU-side fault is resolved are the injected ones.
const GAP_GRACE_NS: u64 = 2 * S;
/// RSS growth is measured from this long after a process starts (allocation at start-up is not growth).
const RSS_SETTLE_NS: u64 = 5 * S;
/// Executed commands this far apart mean execution paused (60 Hz: 17 ms apart).
const RESUMED_AFTER_NS: u64 = 100 * MS;
/// The emulated bus's name in kills and RSS.
const BUS: &str = "bus";
/// Where and how the bus emulator runs: as config/sim.toml runs gaze-sim and its emulators (CPU 0, FIFO 20,
/// below the hot path's), since it stands in for hardware no process can slow down. Unprioritised, a loaded
/// machine starves it and gaze-motor's writes to its pty wait past the command deadline: two 1-minute soaks
/// beside two busy loops executed 9 and 19 such stale commands, the same two at FIFO 20 none.
const BUS_CPUS: [usize; 1] = [0];
const BUS_FIFO: i32 = 20;

/// A child that is killed and reaped when dropped.
struct Guard {
    child: Child,
    term: libc::c_int,
}

impl Guard {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// `term`, up to `grace` to exit, then SIGKILL; always reaped.
    fn stop(&mut self, grace: Duration) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        // SAFETY: signalling our own child, not yet reaped.
        unsafe { libc::kill(self.child.id() as i32, self.term) };
        let start = Instant::now();
        while start.elapsed() < grace {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(5));
    }
}

/// A child that gets SIGTERM if gaze-soak dies, so a killed soak leaves nothing running.
fn dies_with_us(cmd: &mut Command) -> &mut Command {
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        })
    }
}

/// One life of the emulated Faulhaber bus, with its stdin for faults.
struct Emulator {
    guard: Guard,
    stdin: ChildStdin,
    /// A write to its stdin failed: it takes no more faults.
    deaf: bool,
}

fn start_emulator(bin: &Path, motors: &Path, link: &Path, log: &Path) -> anyhow::Result<Emulator> {
    let _ = std::fs::remove_file(link);
    let logf = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)?;
    let cpus = rt::usable_cpus("bus emulator", &BUS_CPUS);
    let mut cmd = Command::new(bin);
    // SAFETY: sched_setaffinity and sched_setscheduler only, on memory allocated before the fork. Best
    // effort, as the supervisor places its children: checked below.
    unsafe {
        cmd.pre_exec(move || {
            let _ = rt::pin_to_cpus(&cpus);
            let _ = rt::set_fifo(BUS_FIFO);
            Ok(())
        })
    };
    let mut child = dies_with_us(&mut cmd)
        .arg("--config")
        .arg(motors)
        .arg("--link")
        .arg(link)
        .stdin(Stdio::piped())
        .stdout(logf.try_clone()?)
        .stderr(logf)
        .spawn()
        .with_context(|| format!("start {}", bin.display()))?;
    // SAFETY: reads the scheduling policy of our own child.
    if unsafe { libc::sched_getscheduler(child.id() as i32) } != libc::SCHED_FIFO {
        tracing::warn!(
            priority = BUS_FIFO,
            "the bus emulator runs SCHED_OTHER (no CAP_SYS_NICE?): on a loaded machine it delays the motor's writes"
        );
    }
    let stdin = child.stdin.take().context("emulator stdin")?;
    let emu = Emulator {
        guard: Guard {
            child,
            term: libc::SIGTERM,
        },
        stdin,
        deaf: false,
    };
    let start = Instant::now();
    while !link.exists() {
        if start.elapsed() > Duration::from_secs(10) {
            bail!("the bus emulator made no {} in 10 s", link.display());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(emu)
}

/// The emulated bus. It is not one of the supervisor's children: it sends no heartbeat (the supervisor
/// would call it hung) and its stdin is where the serial faults are typed, so gaze-soak supervises it
/// itself, as the supervisor does the others: whenever it is found down, killed on schedule or not, it is
/// started again at once.
struct BusEmulator {
    bin: PathBuf,
    motors: PathBuf,
    link: PathBuf,
    log: PathBuf,
    running: Option<Emulator>,
    /// Every pid it had, in order.
    pids: Vec<u32>,
}

impl BusEmulator {
    fn new(bin: PathBuf, motors: PathBuf, link: PathBuf, log: PathBuf) -> Self {
        Self {
            bin,
            motors,
            link,
            log,
            running: None,
            pids: Vec::new(),
        }
    }

    fn pid(&self) -> Option<u32> {
        self.running.as_ref().map(|e| e.guard.pid())
    }

    fn start(&mut self) -> anyhow::Result<()> {
        let e = start_emulator(&self.bin, &self.motors, &self.link, &self.log)?;
        self.pids.push(e.guard.pid());
        self.running = Some(e);
        Ok(())
    }

    /// Starts it if it is down; if that fails it stays down, to be tried again at the next call.
    fn ensure_running(&mut self) {
        if self.running.is_none()
            && let Err(e) = self.start()
        {
            tracing::error!("bus emulator: {e:#}");
        }
    }

    /// The scheduled kill: SIGKILL, reaped.
    fn kill(&mut self) {
        if let Some(mut e) = self.running.take() {
            let _ = e.guard.child.kill();
            let _ = e.guard.child.wait();
        }
    }

    /// Types one fault line; false when it could not (the bus is down or its stdin closed).
    fn send(&mut self, line: &str) -> bool {
        let Some(e) = self.running.as_mut() else {
            return false;
        };
        match writeln!(e.stdin, "{line}") {
            Ok(()) => true,
            Err(err) => {
                tracing::warn!(line, "bus emulator's stdin: {err}");
                e.deaf = true;
                false
            }
        }
    }

    /// The pid and the end of the running emulator, if it ended, or if it can take no more faults (it is
    /// stopped here then); it is down from then until `ensure_running`.
    fn ended(&mut self) -> Option<(u32, String)> {
        let e = self.running.as_mut()?;
        let how = match e.guard.child.try_wait() {
            Ok(Some(status)) => status.to_string(),
            _ if e.deaf => {
                e.guard.stop(Duration::from_secs(1));
                "its stdin closed; stopped by gaze-soak".to_string()
            }
            _ => return None,
        };
        let pid = e.guard.pid();
        self.running = None;
        Some((pid, how))
    }
}

/// What the watcher saw on the bus.
#[derive(Default)]
struct Watch {
    first_beat_ns: HashMap<u32, u64>,
    eye_commands: u64,
    nan_commands: u64,
    eye_states: u64,
    last_executed_ns: u64,
    /// When execution resumed after a pause (a bus or motor fault).
    resumed_ns: Vec<u64>,
    stale_started_stale: u64,
    /// How long each write that started fresh and ended stale took, ms.
    stalled_in_write_ms: Vec<f64>,
    /// Executed cycles without command bytes that ended past the deadline (nothing stale went out).
    empty_cycles_late: u64,
    /// (written_ns, what) of the first stale commands executed, for the report.
    stale_examples: Vec<(u64, StaleExecution)>,
    imu_gaps: LifetimeCounter,
    gap_events: Vec<(u64, u64)>,
    deadline_misses: LifetimeCounter,
}

impl Watch {
    fn on_health(&mut self, h: &Health, now: u64) {
        self.first_beat_ns.entry(h.pid).or_insert(now);
        match h.name.as_str() {
            "fusion" => {
                if let Some(v) = h.counter("imu_gaps") {
                    let grew = self.imu_gaps.update(h.pid, v);
                    if grew > 0 {
                        self.gap_events.push((now, grew));
                    }
                }
            }
            "motor" => {
                if let Some(v) = h.counter("deadline_miss") {
                    self.deadline_misses.update(h.pid, v);
                }
            }
            _ => {}
        }
    }

    fn on_command(&mut self, c: &EyeCommand) {
        self.eye_commands += 1;
        self.nan_commands += u64::from(soak::is_non_finite(c));
    }

    /// Stale commands executed, of either kind.
    fn stale_executed(&self) -> u64 {
        self.stale_started_stale + self.stalled_in_write_ms.len() as u64
    }

    fn on_state(&mut self, s: &MotorState, deadline_ns: u64) {
        if s.outcome != motor_outcome::NECK {
            self.eye_states += 1;
        }
        if s.outcome == motor_outcome::EXECUTED {
            if s.written_ns.saturating_sub(self.last_executed_ns) > RESUMED_AFTER_NS {
                self.resumed_ns.push(s.written_ns);
            }
            self.last_executed_ns = self.last_executed_ns.max(s.written_ns);
        }
        if let Some(x) = soak::stale_execution(s, deadline_ns) {
            match x.kind {
                StaleKind::StartedStale => self.stale_started_stale += 1,
                StaleKind::StalledInWrite => self.stalled_in_write_ms.push(x.write_ns as f64 / 1e6),
            }
            if self.stale_examples.len() < 20 {
                self.stale_examples.push((s.written_ns, x));
            }
        }
        self.empty_cycles_late += u64::from(soak::is_empty_cycle_late(s, deadline_ns));
    }
}

/// Subscribes to HEALTH, EYE_COMMAND and MOTOR_STATE until `stop`.
fn watch(
    instance: Instance,
    deadline_ns: u64,
    state: Arc<Mutex<Watch>>,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let bus = Bus::open(&instance, &format!("soak{}", std::process::id()))?;
    let health = bus.subscriber(&HEALTH)?;
    // Polled: the watcher must not add a listener to the control path's topics.
    let commands = bus.polled_subscriber(&EYE_COMMAND)?;
    let states = bus.polled_subscriber(&MOTOR_STATE)?;
    while !stop.load(Ordering::Relaxed) {
        health.wait(Duration::from_millis(10));
        let now = now_ns();
        let mut w = state.lock().expect("watch lock");
        health.drain(|h| w.on_health(&h, now))?;
        commands.drain(|c| w.on_command(&c))?;
        states.drain(|s| w.on_state(&s, deadline_ns))?;
    }
    Ok(())
}

fn status(instance: &Instance) -> anyhow::Result<Vec<StatusRow>> {
    let req = control::request(ControlKind::Status, "", "");
    let resp = control::call(instance, req, Duration::from_secs(10))?;
    Ok(control::rows(&resp))
}

fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

/// A killed, restarted or dead process waiting to be back.
struct Pending {
    name: String,
    back: Back,
    /// The kill or restart request; for a death outside the schedule, the last time it was seen alive.
    since_ns: u64,
    /// An IMU-side fault: gaps at fusion until it is back are injected ones.
    imu_side: bool,
    /// Its index in the unscheduled deaths; None for a fault gaze-soak injected.
    unscheduled: Option<usize>,
}

impl Pending {
    /// A process gaze-soak killed or had restarted at `since_ns`: back when another pid than `pid` beats.
    fn scheduled(name: String, pid: u32, since_ns: u64) -> Self {
        Self {
            imu_side: imu_side(&name),
            name,
            back: Back::NewPid(pid),
            since_ns,
            unscheduled: None,
        }
    }
}

/// When a faulted process counts as back.
enum Back {
    /// A new pid (not this one; 0 for any) sent its first heartbeat.
    NewPid(u32),
    /// The motor executes commands again after this time, when the bus was started again (the bus:
    /// gaze-motor may have lost its line and restarted too).
    Executing { after_ns: u64 },
}

/// What `DeathWatch` takes of a status: name, pid, restarts.
fn snapshot_of(rows: &[StatusRow]) -> impl Iterator<Item = (&str, u32, u32)> {
    rows.iter().map(|r| (r.name.as_str(), r.pid, r.restarts))
}

/// Gaps at fusion follow a fault of the IMU stub or of fusion itself.
fn imu_side(name: &str) -> bool {
    name == "imu" || name == "fusion"
}

/// The key a fault is counted under in `faults` and `faults_skipped`.
fn fault_kind(f: &Fault) -> &'static str {
    match f {
        Fault::Kill(_) => "kill",
        Fault::Garbage => "garbage",
        Fault::Silence(_) => "silence",
        Fault::RestartSubscriber(_) => "restart_subscriber",
        Fault::Freeze(_) => "freeze",
    }
}

/// The motor configuration's deadline and drive addresses.
fn motor_facts(motors: &Path) -> anyhow::Result<(u64, Vec<u8>)> {
    let text =
        std::fs::read_to_string(motors).with_context(|| format!("read {}", motors.display()))?;
    let v: toml::Value = toml::from_str(&text).with_context(|| motors.display().to_string())?;
    let deadline_ms = v
        .get("deadline_ms")
        .and_then(toml::Value::as_float)
        .with_context(|| format!("{}: deadline_ms", motors.display()))?;
    let nodes = v
        .get("node")
        .and_then(toml::Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|n| n.get("address")?.as_integer())
                .filter_map(|a| u8::try_from(a).ok())
                .collect()
        })
        .unwrap_or_default();
    Ok(((deadline_ms * 1e6) as u64, nodes))
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let instance = Instance::new(&format!("soak{}", std::process::id()))?;
    let set = config::load(&args.set)?;
    let config_dir = args
        .set
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let run_dir = PathBuf::from(
        substitute(&set.supervisor.run_dir, &|v| {
            (v == "INSTANCE").then(|| instance.name().to_string())
        })
        .map_err(anyhow::Error::msg)?,
    );
    let bin_dir = std::env::current_exe()?
        .parent()
        .context("gaze-soak has no directory")?
        .to_path_buf();
    for b in [
        "gaze-supervisor",
        "gaze-emu-faulhaber",
        "gaze-stub",
        "gaze-motor",
        "gaze-tracker",
        "gaze-fusion",
    ] {
        if !bin_dir.join(b).exists() {
            bail!(
                "{} is missing: build the binaries first (cargo build --workspace --bins)",
                bin_dir.join(b).display()
            );
        }
    }
    let motors = config_dir.join("devices/motors.toml");
    let (deadline_ns, nodes) = motor_facts(&motors)?;
    std::fs::create_dir_all(&args.out)?;
    std::fs::create_dir_all(&run_dir)?;

    let resources_before = leftover_resources(&instance).len();
    let mut bus = BusEmulator::new(
        bin_dir.join("gaze-emu-faulhaber"),
        motors.clone(),
        run_dir.join("motors.tty"),
        args.out.join("bus.log"),
    );
    bus.start()?;

    let state = Arc::new(Mutex::new(Watch::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (i, s, st) = (instance.clone(), state.clone(), stop.clone());
        std::thread::spawn(move || watch(i, deadline_ns, s, st))
    };

    let sup_log = std::fs::File::create(args.out.join("supervisor.log"))?;
    let mut supervisor = Guard {
        child: dies_with_us(&mut Command::new(bin_dir.join("gaze-supervisor")))
            .arg("run")
            .arg("--config")
            .arg(&args.set)
            .env(Instance::ENV, instance.name())
            .stdin(Stdio::null())
            .stdout(sup_log.try_clone()?)
            .stderr(sup_log)
            .spawn()
            .context("start gaze-supervisor")?,
        term: libc::SIGTERM,
    };
    tracing::info!(instance = instance.name(), run_dir = %run_dir.display(), "soak set starting");

    // Up: every process sent its first heartbeat.
    let up_by = Instant::now() + Duration::from_secs(90);
    let mut rows: Vec<StatusRow> = loop {
        if Instant::now() > up_by {
            bail!(
                "the soak set did not come up in 90 s (see {})",
                args.out.display()
            );
        }
        std::thread::sleep(Duration::from_millis(500));
        let Ok(rows) = status(&instance) else {
            continue;
        };
        if !rows.is_empty() && rows.iter().all(|r| r.state == "running") {
            break rows;
        }
    };
    let up_restarts: BTreeMap<String, u32> =
        rows.iter().map(|r| (r.name.clone(), r.restarts)).collect();
    let mut victims: Vec<String> = rows.iter().map(|r| r.name.clone()).collect();
    victims.push(BUS.to_string());
    tracing::info!(?victims, "set up; injecting faults");

    let t0 = Instant::now();
    let t0_ns = now_ns();
    let since_start = |t: u64| t.saturating_sub(t0_ns) as f64 / S as f64;
    let run_for = Duration::from_secs_f64(args.minutes * 60.0);
    let every = Duration::from_secs_f64(args.kill_every.max(1.0));
    let mut next_fault = t0 + every;
    let mut k = 0usize;
    let mut pending: Vec<Pending> = Vec::new();
    let mut restart_ms: Vec<f64> = Vec::new();
    let mut unrecovered: Vec<String> = Vec::new();
    let mut gap_windows: Vec<(u64, u64)> = Vec::new();
    let mut kills: BTreeMap<String, u32> = BTreeMap::new();
    let mut faults: BTreeMap<&'static str, u32> = BTreeMap::new();
    let mut skipped: BTreeMap<&'static str, u32> = BTreeMap::new();
    let mut silenced: Option<(u8, Instant)> = None;
    let mut rss: BTreeMap<String, RssTrack> = BTreeMap::new();
    let mut seen_pids: Vec<u32> = Vec::new();
    let mut frozen: Vec<(String, u32, Instant)> = Vec::new();
    let mut fault_log: Vec<(f64, String)> = Vec::new();
    let (mut freezes_survived, mut freeze_failed) = (0u32, Vec::<String>::new());
    let mut deaths = DeathWatch::default();
    deaths.unscheduled(snapshot_of(&rows), false);
    let mut unscheduled: Vec<UnscheduledDeath> = Vec::new();
    // When the set and the bus were last seen (alive, for what has not been found dead since).
    let (mut rows_ns, mut bus_seen_ns) = (t0_ns, t0_ns);

    loop {
        let injecting = t0.elapsed() < run_for;
        if !injecting && pending.is_empty() && frozen.is_empty() {
            break;
        }
        if t0.elapsed() > run_for + RESTART_TIMEOUT {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        let asked_ns = now_ns();
        let snapshot = status(&instance);
        // The bus after the status: a bus death before it is then known when a motor death in it is judged
        // (the motor dies of the bus's death, so after it).
        let now = now_ns();
        if let Some((old_pid, exit)) = bus.ended() {
            tracing::warn!(old_pid, %exit, "the bus emulator died outside the schedule; starting it again");
            silenced = None;
            pending.push(Pending {
                name: BUS.into(),
                back: Back::Executing { after_ns: now },
                since_ns: bus_seen_ns,
                imu_side: false,
                unscheduled: Some(unscheduled.len()),
            });
            unscheduled.push(UnscheduledDeath {
                process: BUS.into(),
                t_s: since_start(now),
                old_pid: Some(old_pid),
                new_pid: None,
                exit: Some(exit),
                back_after_ms: None,
            });
        }
        bus_seen_ns = now;
        if let Ok(r) = snapshot {
            rows = r;
            let bus_down = pending
                .iter()
                .any(|p| matches!(p.back, Back::Executing { .. }));
            let died = deaths.unscheduled(snapshot_of(&rows), bus_down);
            for (name, old_pid) in died {
                tracing::warn!(process = %name, ?old_pid, "died outside the schedule");
                pending.push(Pending {
                    imu_side: imu_side(&name),
                    name: name.clone(),
                    back: Back::NewPid(old_pid.unwrap_or(0)),
                    since_ns: rows_ns,
                    unscheduled: Some(unscheduled.len()),
                });
                unscheduled.push(UnscheduledDeath {
                    process: name,
                    t_s: since_start(asked_ns),
                    old_pid,
                    new_pid: None,
                    exit: None,
                    back_after_ms: None,
                });
            }
            rows_ns = asked_ns;
        }
        bus.ensure_running();
        for r in &rows {
            if r.pid != 0 {
                if !seen_pids.contains(&r.pid) {
                    seen_pids.push(r.pid);
                }
                if let Some(kib) = rss_kib(r.pid) {
                    rss.entry(r.name.clone())
                        .or_default()
                        .sample(r.pid, kib, now, RSS_SETTLE_NS);
                }
            }
        }
        if let Some(pid) = bus.pid()
            && let Some(kib) = rss_kib(pid)
        {
            rss.entry(BUS.into())
                .or_default()
                .sample(pid, kib, now, RSS_SETTLE_NS);
        }

        // Restarts resolved: a new pid whose first heartbeat arrived; the motor executing again.
        {
            let w = state.lock().expect("watch lock");
            pending.retain(|p| {
                let back = match p.back {
                    Back::NewPid(old) => rows
                        .iter()
                        .find(|r| r.name == p.name && r.pid != 0 && r.pid != old)
                        .and_then(|r| Some((w.first_beat_ns.get(&r.pid).copied()?, r.pid))),
                    // Only a resumption from before the last status: a motor that died on the way was
                    // found dead in it, while the bus was still down.
                    Back::Executing { after_ns } => w
                        .resumed_ns
                        .iter()
                        .copied()
                        .find(|&t| t > after_ns && t < rows_ns)
                        .zip(bus.pid()),
                };
                match back {
                    Some((t, new_pid)) => {
                        let ms = t.saturating_sub(p.since_ns) as f64 / MS as f64;
                        match p.unscheduled {
                            Some(i) => {
                                unscheduled[i].new_pid = Some(new_pid);
                                unscheduled[i].back_after_ms = Some(ms);
                            }
                            None => restart_ms.push(ms),
                        }
                        if p.imu_side {
                            gap_windows.push((p.since_ns, t + GAP_GRACE_NS));
                        }
                        false
                    }
                    None if now.saturating_sub(p.since_ns) > RESTART_TIMEOUT.as_nanos() as u64 => {
                        tracing::error!(process = %p.name, "not back after {RESTART_TIMEOUT:?}");
                        unrecovered.push(p.name.clone());
                        false
                    }
                    None => true,
                }
            });
        }
        // Frozen processes resumed: still the same pid, running.
        frozen.retain(|(name, pid, check_at)| {
            if Instant::now() < *check_at {
                return true;
            }
            if alive(*pid) && rows.iter().any(|r| &r.name == name && r.pid == *pid) {
                freezes_survived += 1;
            } else {
                tracing::error!(process = %name, pid, "did not survive a stop and continue");
                freeze_failed.push(name.clone());
            }
            false
        });
        if let Some((node, until)) = silenced
            && Instant::now() >= until
        {
            // If this fails the bus is down or deaf: it is found at the next check, and its next life
            // answers on every node.
            bus.send(&format!("answer {node}"));
            silenced = None;
        }
        if !injecting || Instant::now() < next_fault {
            continue;
        }
        // A fault's target: the pid of the process, or of the bus for the bus and the serial faults. One
        // that is down (still restarting) is faulted as soon as it is back.
        let f = soak::fault(k, &victims, &nodes);
        let target = match &f {
            Fault::Kill(name) | Fault::RestartSubscriber(name) | Fault::Freeze(name)
                if name != BUS =>
            {
                rows.iter()
                    .find(|r| &r.name == name && r.pid != 0)
                    .map(|r| r.pid)
            }
            _ => bus.pid(),
        };
        let Some(pid) = target else {
            continue;
        };
        next_fault = Instant::now() + every;
        k += 1;
        tracing::info!(?f, pid, "fault");
        let (what, kind, at_s) = (format!("{f:?}"), fault_kind(&f), since_start(now_ns()));
        // Whether it was injected: a target that died since the status it was found in, or a bus whose
        // stdin is closed, takes no fault (it is counted as skipped).
        let injected = match f {
            Fault::Kill(name) if name == BUS => {
                let since = now_ns();
                bus.kill();
                bus.ensure_running();
                silenced = None;
                *kills.entry(name.clone()).or_default() += 1;
                pending.push(Pending {
                    name,
                    back: Back::Executing { after_ns: since },
                    since_ns: since,
                    imu_side: false,
                    unscheduled: None,
                });
                true
            }
            Fault::Kill(name) => {
                let since = now_ns();
                // SAFETY: kill -9 of a pid the supervisor reports as its running child.
                let hit = unsafe { libc::kill(pid as i32, libc::SIGKILL) } == 0;
                if hit {
                    deaths.ours(pid);
                    *kills.entry(name.clone()).or_default() += 1;
                    pending.push(Pending::scheduled(name, pid, since));
                }
                hit
            }
            Fault::Garbage => bus.send("garbage"),
            Fault::Silence(node) => {
                let sent = bus.send(&format!("silence {node}"));
                if sent {
                    silenced = Some((node, Instant::now() + SILENCE));
                }
                sent
            }
            Fault::Freeze(name) => {
                let since = now_ns();
                // SAFETY: signals to a pid the supervisor reports as its running child.
                let stopped = unsafe { libc::kill(pid as i32, libc::SIGSTOP) } == 0;
                if stopped {
                    std::thread::sleep(soak::FREEZE);
                    unsafe { libc::kill(pid as i32, libc::SIGCONT) };
                    if name == "fusion" {
                        // Fusion takes the IMU backlog late; at 120 Hz its buffer does not hold it all.
                        gap_windows.push((since, now_ns() + GAP_GRACE_NS));
                    }
                    frozen.push((name, pid, Instant::now() + FREEZE_CHECK));
                }
                stopped
            }
            Fault::RestartSubscriber(name) => {
                let since = now_ns();
                deaths.ours(pid);
                let req = control::request(ControlKind::Restart, &name, "");
                if let Err(e) = control::call(&instance, req, Duration::from_secs(10)) {
                    tracing::warn!(process = %name, "restart: {e}");
                }
                pending.push(Pending::scheduled(name, pid, since));
                true
            }
        };
        let counted = if injected {
            fault_log.push((at_s, what));
            &mut faults
        } else {
            tracing::warn!(
                fault = what,
                "skipped: its target is gone or takes no fault"
            );
            fault_log.push((at_s, format!("{what} skipped")));
            &mut skipped
        };
        *counted.entry(kind).or_default() += 1;
    }
    let duration_s = t0.elapsed().as_secs_f64();
    let final_rows = status(&instance).unwrap_or(rows);

    // Stop watching first: the watcher's node is an iceoryx2 resource of the instance too.
    stop.store(true, Ordering::Relaxed);
    let watched = watcher.join().expect("watcher thread");
    let w = std::mem::take(&mut *state.lock().expect("watch lock"));
    let req = control::request(ControlKind::Shutdown, "", "");
    if let Err(e) = control::call(&instance, req, Duration::from_secs(30)) {
        tracing::error!("shutdown: {e}");
    }
    let sup_pid = supervisor.pid();
    supervisor.stop(Duration::from_secs(30));
    let bus_pids = std::mem::take(&mut bus.pids);
    drop(bus);
    let mut all_pids = seen_pids.clone();
    all_pids.extend(&bus_pids);
    all_pids.push(sup_pid);
    let left: Vec<u32> = all_pids.into_iter().filter(|&p| alive(p)).collect();
    let resources_after = leftover_resources(&instance);
    if resources_after.is_empty() {
        // SAFETY: every process of the instance has exited (checked just above).
        let _ = unsafe { remove_domain_segment(&instance) };
    }

    // Those of the soak: the supervisor's counters less what they were when the set was up.
    let restarts: BTreeMap<String, u32> = final_rows
        .iter()
        .map(|r| {
            let before = up_restarts.get(&r.name).copied().unwrap_or(0);
            (r.name.clone(), r.restarts.saturating_sub(before))
        })
        .chain(std::iter::once((
            BUS.to_string(),
            bus_pids.len() as u32 - 1,
        )))
        .collect();
    let gaps_outside = soak::outside_windows(&w.gap_events, &gap_windows);
    let rss_growth: BTreeMap<&String, _> = rss
        .iter()
        .filter_map(|(n, t)| Some((n, t.growth()?)))
        .collect();
    let restart = soak::spread(&restart_ms);
    let report = json!({
        "instance": instance.name(),
        "run_dir": run_dir,
        "duration_s": duration_s,
        "minutes": args.minutes,
        "kill_every_s": args.kill_every,
        "cycles": w.eye_states,
        "eye_commands": w.eye_commands,
        "kills": kills.values().sum::<u32>(),
        "kills_by_process": kills,
        "faults": faults,
        "faults_skipped": skipped,
        "restarts": restarts.values().sum::<u32>(),
        "restarts_by_process": restarts,
        "restart_ms": restart,
        "not_restarted": unrecovered,
        "unscheduled_deaths": unscheduled,
        "freezes": {"injected": faults.get("freeze").copied().unwrap_or(0),
                    "survived": freezes_survived, "ended": freeze_failed},
        "imu_gaps_at_fusion": w.imu_gaps.total(),
        "imu_gaps_outside_injected": gaps_outside,
        "stale_commands_executed": w.stale_executed(),
        "stale_started_stale": w.stale_started_stale,
        "stale_stalled_in_write": w.stalled_in_write_ms.len(),
        "stalled_in_write_ms": soak::spread(&w.stalled_in_write_ms),
        "empty_cycles_late": w.empty_cycles_late,
        // When each of the first ones was written (s from the start), how old it was when its write started
        // and ended, with the fault schedule beside it.
        "stale_examples": w.stale_examples.iter().map(|(at, x)| json!({
            "at_s": since_start(*at),
            "kind": x.kind,
            "age_ms": x.age_ns as f64 / MS as f64,
            "age_at_start_ms": x.age_at_start_ns as f64 / MS as f64,
            "write_ms": x.write_ns as f64 / MS as f64,
            "command_bytes": x.command_bytes,
        })).collect::<Vec<_>>(),
        "fault_log": fault_log,
        "nan_commands": w.nan_commands,
        "deadline_ms": deadline_ns as f64 / MS as f64,
        "iceoryx2_resources": {"before": resources_before, "after": resources_after.len(),
                               "left": resources_after},
        "rss_growth": rss_growth,
        "deadline_misses": w.deadline_misses.total(),
        "processes_left": left,
        "started_ns": t0_ns,
    });
    let file = args.out.join("soak.json");
    std::fs::write(&file, serde_json::to_string_pretty(&report)?)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    println!("wrote {}", file.display());
    watched.context("watcher")?;
    // A command that went out late is stale however it came to be: both kinds break the invariant.
    let mut broken = Vec::new();
    if w.stale_executed() > 0 {
        broken.push(format!(
            "{} stale commands executed ({} started stale: the motor's check let them through; {} stalled \
             in the write: the machine held a write that started fresh)",
            w.stale_executed(),
            w.stale_started_stale,
            w.stalled_in_write_ms.len()
        ));
    }
    if w.nan_commands > 0 {
        broken.push(format!("{} non-finite commands published", w.nan_commands));
    }
    if !unrecovered.is_empty() {
        broken.push(format!("not restarted: {unrecovered:?}"));
    }
    if !freeze_failed.is_empty() {
        broken.push(format!("did not survive a freeze: {freeze_failed:?}"));
    }
    if !left.is_empty() {
        broken.push(format!("processes left running: {left:?}"));
    }
    if !broken.is_empty() {
        bail!(
            "soak invariants broken: {} (see {})",
            broken.join("; "),
            file.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    /// A stand-in for gaze-emu-faulhaber in a directory of its own: a shell script, run as
    /// `BIN --config FILE --link LINK` (so the link is `$4`).
    fn fake_bus(name: &str, script: &str) -> (BusEmulator, PathBuf) {
        let dir = std::env::temp_dir().join(format!("gaze-soak-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bin = dir.join("fake-emu");
        std::fs::write(&bin, format!("#!/bin/sh\n{script}\n")).unwrap();
        std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
        let bus = BusEmulator::new(
            bin,
            dir.join("motors.toml"),
            dir.join("motors.tty"),
            dir.join("bus.log"),
        );
        (bus, dir)
    }

    /// Waits until `pid` (a child of ours) has exited and is not reaped yet.
    fn wait_zombie(pid: u32) {
        let start = Instant::now();
        loop {
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
            let state = stat.rsplit(')').next().unwrap().trim_start();
            if state.starts_with('Z') {
                return;
            }
            assert!(start.elapsed() < Duration::from_secs(30), "{pid}: {stat}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn a_bus_killed_by_someone_else_refuses_the_next_fault_and_is_started_again() {
        let (mut bus, dir) = fake_bus("killed", r#": > "$4"; exec sleep 600"#);
        bus.start().unwrap();
        let first = bus.pid().unwrap();
        assert!(bus.send("garbage"));
        // SAFETY: our own child.
        unsafe { libc::kill(first as i32, libc::SIGKILL) };
        wait_zombie(first);
        // Its stdin has no reader any more: the write fails (EPIPE), which is no error of the soak.
        assert!(!bus.send("garbage"));
        let (pid, how) = bus.ended().expect("the killed bus is found ended");
        assert_eq!(pid, first);
        assert!(how.contains("SIGKILL"), "{how}");
        assert!(!bus.send("garbage"), "a bus that is down takes no fault");
        bus.ensure_running();
        let second = bus.pid().expect("started again");
        assert_ne!(second, first);
        assert!(bus.send("garbage"));
        assert_eq!(bus.pids, [first, second]);
        assert!(bus.ended().is_none());
        drop(bus);
        assert!(!alive(second));
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_bus_whose_stdin_closed_is_stopped_and_started_again() {
        // Closes its stdin before it makes its link, then lives on: it can take no fault.
        let (mut bus, dir) = fake_bus("deaf", r#"exec 0<&-; : > "$4"; exec sleep 600"#);
        bus.start().unwrap();
        let first = bus.pid().unwrap();
        assert!(bus.ended().is_none(), "alive and not known deaf yet");
        assert!(!bus.send("garbage"));
        let (pid, how) = bus.ended().expect("a deaf bus is ended");
        assert_eq!(
            (pid, how.as_str()),
            (first, "its stdin closed; stopped by gaze-soak")
        );
        assert!(!alive(first));
        bus.ensure_running();
        assert!(bus.pid().is_some_and(|p| p != first));
        drop(bus);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
