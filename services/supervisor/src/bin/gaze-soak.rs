//! gaze-soak: runs the soak set (`config/soak.toml`) under a real supervisor on an instance of its own,
//! injects faults on a schedule (`kill -9` of each process in turn, garbage and silence on the serial line,
//! subscriber restarts under running publishers; the stubs add NaN, infinite and wrong-size samples all the
//! time), watches the bus, and writes `DIR/soak.json`. Exits non-zero when an invariant is broken.
//!
//! `restart_ms` is, per fault, kill (or restart request) → the first heartbeat of the new pid; for the bus,
//! kill → the motor executing commands again (gaze-motor may lose its line and be restarted on the way).
//! IMU gaps at fusion are the `imu_gaps` counters of every fusion lifetime; those from the kill of the IMU
//! stub or of fusion until 2 s after it is back are the injected ones.

use anyhow::{Context as _, bail};
use clap::Parser;
use gaze_common::clock::now_ns;
use gaze_common::msg::{ControlKind, EyeCommand, Health, MotorState, motor_outcome};
use gaze_common::topics::{self, Bus, EYE_COMMAND, HEALTH, Instance, MOTOR_STATE};
use gaze_supervisor::config::{self, substitute};
use gaze_supervisor::control::{self, StatusRow};
use gaze_supervisor::proc_stats::rss_kib;
use gaze_supervisor::soak::{self, Fault, LifetimeCounter, RssTrack, StaleExecution, StaleKind};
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

/// The emulated Faulhaber bus, with its stdin for faults.
struct Emulator {
    guard: Guard,
    stdin: ChildStdin,
}

fn start_emulator(bin: &Path, motors: &Path, link: &Path, log: &Path) -> anyhow::Result<Emulator> {
    let _ = std::fs::remove_file(link);
    let logf = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)?;
    let mut child = dies_with_us(&mut Command::new(bin))
        .arg("--config")
        .arg(motors)
        .arg("--link")
        .arg(link)
        .stdin(Stdio::piped())
        .stdout(logf.try_clone()?)
        .stderr(logf)
        .spawn()
        .with_context(|| format!("start {}", bin.display()))?;
    let stdin = child.stdin.take().context("emulator stdin")?;
    let emu = Emulator {
        guard: Guard {
            child,
            term: libc::SIGTERM,
        },
        stdin,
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

/// A killed or restarted process waiting to be back.
struct Pending {
    name: String,
    back: Back,
    since_ns: u64,
    /// An IMU-side fault: gaps at fusion until it is back are injected ones.
    imu_side: bool,
}

/// When a faulted process counts as back.
enum Back {
    /// A new pid (not this one) sent its first heartbeat.
    NewPid(u32),
    /// The motor executes commands again (the bus: gaze-motor may have lost its line and restarted too).
    Executing,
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

    let resources_before = topics::leftover_resources(&instance).len();
    let link = run_dir.join("motors.tty");
    let emu_log = args.out.join("bus.log");
    let emu_bin = bin_dir.join("gaze-emu-faulhaber");
    let mut emu = start_emulator(&emu_bin, &motors, &link, &emu_log)?;
    let mut emu_pids = vec![emu.guard.pid()];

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
    let names: Vec<String> = loop {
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
            break rows.into_iter().map(|r| r.name).collect();
        }
    };
    let mut victims = names.clone();
    victims.push(BUS.to_string());
    tracing::info!(?victims, "set up; injecting faults");

    let t0 = Instant::now();
    let t0_ns = now_ns();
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
    let mut silenced: Option<(u8, Instant)> = None;
    let mut rss: BTreeMap<String, RssTrack> = BTreeMap::new();
    let mut seen_pids: Vec<u32> = Vec::new();
    let mut rows: Vec<StatusRow> = Vec::new();
    let mut frozen: Vec<(String, u32, Instant)> = Vec::new();
    let mut fault_log: Vec<(f64, String)> = Vec::new();
    let (mut freezes_survived, mut freeze_failed) = (0u32, Vec::<String>::new());

    loop {
        let injecting = t0.elapsed() < run_for;
        if !injecting && pending.is_empty() && frozen.is_empty() {
            break;
        }
        if t0.elapsed() > run_for + RESTART_TIMEOUT {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
        let now = now_ns();
        if let Ok(r) = status(&instance) {
            rows = r;
        }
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
        if let Some(kib) = rss_kib(emu.guard.pid()) {
            rss.entry(BUS.into())
                .or_default()
                .sample(emu.guard.pid(), kib, now, RSS_SETTLE_NS);
        }

        // Restarts resolved: a new pid whose first heartbeat arrived.
        {
            let w = state.lock().expect("watch lock");
            pending.retain(|p| {
                let back = match p.back {
                    Back::NewPid(old) => rows
                        .iter()
                        .find(|r| r.name == p.name && r.pid != 0 && r.pid != old)
                        .and_then(|r| w.first_beat_ns.get(&r.pid).copied()),
                    Back::Executing => w.resumed_ns.iter().copied().find(|&t| t > p.since_ns),
                };
                match back {
                    Some(t) => {
                        restart_ms.push(t.saturating_sub(p.since_ns) as f64 / MS as f64);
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
            writeln!(emu.stdin, "answer {node}")?;
            silenced = None;
        }
        if !injecting || Instant::now() < next_fault {
            continue;
        }
        // A process that is not running (still restarting) is faulted as soon as it is back.
        let f = soak::fault(k, &victims, &nodes);
        let target_down = match &f {
            Fault::Kill(name) | Fault::RestartSubscriber(name) | Fault::Freeze(name)
                if name != BUS =>
            {
                !rows.iter().any(|r| &r.name == name && r.pid != 0)
            }
            _ => false,
        };
        if target_down {
            continue;
        }
        next_fault = Instant::now() + every;
        k += 1;
        tracing::info!(?f, "fault");
        fault_log.push(((now_ns() - t0_ns) as f64 / S as f64, format!("{f:?}")));
        match f {
            Fault::Kill(name) if name == BUS => {
                *faults.entry("kill").or_default() += 1;
                *kills.entry(name.clone()).or_default() += 1;
                let since = now_ns();
                // SAFETY: our own child.
                unsafe { libc::kill(emu.guard.pid() as i32, libc::SIGKILL) };
                emu.guard.stop(Duration::from_secs(1));
                emu = start_emulator(&emu_bin, &motors, &link, &emu_log)?;
                emu_pids.push(emu.guard.pid());
                silenced = None;
                pending.push(Pending {
                    name,
                    back: Back::Executing,
                    since_ns: since,
                    imu_side: false,
                });
            }
            Fault::Kill(name) => {
                let Some(row) = rows.iter().find(|r| r.name == name && r.pid != 0) else {
                    continue;
                };
                *faults.entry("kill").or_default() += 1;
                *kills.entry(name.clone()).or_default() += 1;
                let since = now_ns();
                // SAFETY: kill -9 of a pid the supervisor reports as its running child.
                unsafe { libc::kill(row.pid as i32, libc::SIGKILL) };
                pending.push(Pending {
                    imu_side: name == "imu" || name == "fusion",
                    name,
                    back: Back::NewPid(row.pid),
                    since_ns: since,
                });
            }
            Fault::Garbage => {
                *faults.entry("garbage").or_default() += 1;
                writeln!(emu.stdin, "garbage")?;
            }
            Fault::Silence(node) => {
                *faults.entry("silence").or_default() += 1;
                writeln!(emu.stdin, "silence {node}")?;
                silenced = Some((node, Instant::now() + SILENCE));
            }
            Fault::Freeze(name) => {
                let Some(row) = rows.iter().find(|r| r.name == name && r.pid != 0) else {
                    continue;
                };
                *faults.entry("freeze").or_default() += 1;
                let since = now_ns();
                // SAFETY: signals to a pid the supervisor reports as its running child.
                unsafe { libc::kill(row.pid as i32, libc::SIGSTOP) };
                std::thread::sleep(soak::FREEZE);
                unsafe { libc::kill(row.pid as i32, libc::SIGCONT) };
                if name == "fusion" {
                    // Fusion takes the IMU backlog late; at 120 Hz its buffer does not hold it all.
                    gap_windows.push((since, now_ns() + GAP_GRACE_NS));
                }
                frozen.push((name, row.pid, Instant::now() + FREEZE_CHECK));
            }
            Fault::RestartSubscriber(name) => {
                let Some(row) = rows.iter().find(|r| r.name == name && r.pid != 0) else {
                    continue;
                };
                *faults.entry("restart_subscriber").or_default() += 1;
                let since = now_ns();
                let req = control::request(ControlKind::Restart, &name, "");
                if let Err(e) = control::call(&instance, req, Duration::from_secs(10)) {
                    tracing::warn!(process = %name, "restart: {e}");
                }
                pending.push(Pending {
                    imu_side: name == "fusion",
                    name,
                    back: Back::NewPid(row.pid),
                    since_ns: since,
                });
            }
        }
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
    drop(emu);
    let mut all_pids = seen_pids.clone();
    all_pids.extend(&emu_pids);
    all_pids.push(sup_pid);
    let left: Vec<u32> = all_pids.into_iter().filter(|&p| alive(p)).collect();
    let resources_after = topics::leftover_resources(&instance);
    if resources_after.is_empty() {
        // SAFETY: every process of the instance has exited (checked just above).
        let _ = unsafe { topics::remove_domain_segment(&instance) };
    }

    let restarts: BTreeMap<String, u32> = final_rows
        .iter()
        .map(|r| (r.name.clone(), r.restarts))
        .chain(std::iter::once((
            BUS.to_string(),
            emu_pids.len() as u32 - 1,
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
        "restarts": restarts.values().sum::<u32>(),
        "restarts_by_process": restarts,
        "restart_ms": restart,
        "not_restarted": unrecovered,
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
            "at_s": at.saturating_sub(t0_ns) as f64 / S as f64,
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
