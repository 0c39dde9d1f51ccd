//! A short soak (about two minutes): `gaze-soak` runs the soak set under a real supervisor, kills each
//! process in turn, garbles and silences the serial line, restarts subscribers under running publishers,
//! while the stubs send NaN, infinite and wrong-size samples. Meanwhile the test, from outside the soak,
//! kills the emulated bus and the IMU stub twice each: the soak must record those four deaths, have them
//! restarted and go on. Asserts what must hold however slow the machine is; timing figures are only
//! reported (scripts/soak).
//!
//! gaze-soak is this package's own binary; the set's come from the target directory this test runs in
//! (`scripts/test` builds them all first).

use gaze_common::bus::{Instance, leftover_resources};
use gaze_common::clock::now_ns;
use gaze_common::msg::ControlKind;
use gaze_soak::deaths::BUS_CLIENT;
use gaze_soak::schedule::{self, BUS, Fault};
use gaze_supervisor::control::{self, StatusRow};
use gaze_test_support::{ChildGuard, binary};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// The soak's schedule: 90 s of faults, one every 8 s (the IMU stub is killed first, the bus 80 s later).
const MINUTES: f64 = 1.5;
const KILL_EVERY_S: f64 = 8.0;
/// Between two outside kills, so that they fall at different points of the schedule.
const SPACING: Duration = Duration::from_secs(4);
/// For one condition to come true (a process up or back); generous for a loaded machine.
const LIMIT: Duration = Duration::from_secs(120);

/// gaze-soak, stopped (SIGTERM: its supervisor and emulator die with it, then SIGKILL) and reaped if the test
/// fails early.
struct Soak(ChildGuard);

impl Soak {
    /// Polls `f` until it gives a value; panics, naming `what`, if gaze-soak exits first or after `limit`.
    fn wait_for<T>(&mut self, what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
        let start = Instant::now();
        loop {
            if let Some(v) = f() {
                return v;
            }
            if let Some(s) = self.0.try_wait().expect("wait gaze-soak") {
                panic!("gaze-soak exited ({s}) while the test waited for {what}");
            }
            assert!(start.elapsed() < limit, "{what}: not within {limit:?}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

/// The set as its supervisor reports it; None while it does not answer.
fn status(instance: &Instance) -> Option<Vec<StatusRow>> {
    let req = control::request(ControlKind::Status, "");
    let resp = control::call(instance, req, Duration::from_secs(10)).ok()?;
    Some(control::rows(resp.processes()))
}

/// The pid of `name` if it is running and not `old`.
fn running_pid(instance: &Instance, name: &str, old: u32) -> Option<u32> {
    status(instance)?
        .into_iter()
        .find(|r| r.name == name && r.state == "running" && r.pid != 0 && r.pid != old)
        .map(|r| r.pid)
}

/// The pid of the bus emulator gaze-soak runs (its child running gaze-emu-faulhaber), if it is not `old`.
fn emulator_pid(soak_pid: u32, old: u32) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.find_map(|e| {
        let pid: u32 = e.ok()?.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        // After the command name, which may hold spaces: state, then the parent's pid.
        let ppid: u32 = stat
            .rsplit(')')
            .next()?
            .split_whitespace()
            .nth(1)?
            .parse()
            .ok()?;
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        let argv0 = cmdline.split(|&b| b == 0).next()?;
        (ppid == soak_pid && pid != old && argv0.ends_with(b"/gaze-emu-faulhaber")).then_some(pid)
    })
}

fn sigkill(pid: u32) {
    // SAFETY: a pid just found as a process of the soak's set; the test kills it as something outside would.
    assert_eq!(
        unsafe { libc::kill(pid as i32, libc::SIGKILL) },
        0,
        "kill -9 {pid}"
    );
}

/// The outside kills, with when they happened.
struct OutsideKills {
    /// (process as the soak names it, pid), in order.
    killed: Vec<(String, u32)>,
    /// CLOCK_MONOTONIC ns: from after the soak's first kill of the IMU stub to the last one back.
    during_ns: (u64, u64),
}

/// Kills the bus and the IMU stub twice each, in turn, once the soak's own first fault (a kill of the IMU
/// stub) is over: from then on the schedule leaves both alone for a long while (checked afterwards).
fn kill_from_outside(soak: &mut Soak, instance: &Instance) -> OutsideKills {
    let soak_pid = soak.0.id();
    let rows = soak.wait_for("the soak set up", LIMIT, || {
        status(instance).filter(|r| !r.is_empty() && r.iter().all(|r| r.state == "running"))
    });
    let mut victims: Vec<String> = rows.iter().map(|r| r.name.clone()).collect();
    victims.push(BUS.into());
    assert_eq!(schedule::fault(0, &victims, &[]), Fault::Kill("imu".into()));
    let imu0 = rows.iter().find(|r| r.name == "imu").expect("an imu").pid;
    let mut imu = soak.wait_for("the soak's first kill of imu", LIMIT, || {
        running_pid(instance, "imu", imu0)
    });
    let from = now_ns();
    let mut bus = soak.wait_for("the bus emulator", LIMIT, || emulator_pid(soak_pid, 0));
    let mut killed = Vec::new();
    for _ in 0..2 {
        sigkill(bus);
        killed.push((BUS.to_string(), bus));
        bus = soak.wait_for("the bus emulator started again", LIMIT, || {
            emulator_pid(soak_pid, bus)
        });
        soak.wait_for("the motor running after the bus's death", LIMIT, || {
            running_pid(instance, "motor", 0)
        });
        std::thread::sleep(SPACING);
        sigkill(imu);
        killed.push(("imu".to_string(), imu));
        imu = soak.wait_for("imu restarted", LIMIT, || running_pid(instance, "imu", imu));
        std::thread::sleep(SPACING);
    }
    OutsideKills {
        killed,
        during_ns: (from, now_ns()),
    }
}

/// The soak's own kills of the IMU stub or the bus while the outside kills went on: one of them landing on a
/// pid the test killed too would make two kills one death.
fn scheduled_kills_among(r: &Value, during_ns: (u64, u64)) -> Vec<Value> {
    let started = r["started_ns"].as_u64().expect("started_ns");
    let s = |ns: u64| ns.saturating_sub(started) as f64 / 1e9;
    let (from, to) = (s(during_ns.0), s(during_ns.1));
    let spared = [Fault::Kill("imu".into()), Fault::Kill(BUS.into())].map(|f| format!("{f:?}"));
    r["fault_log"]
        .as_array()
        .expect("fault_log")
        .iter()
        .filter(|e| {
            let at = e[0].as_f64().unwrap_or_default();
            spared.iter().any(|f| e[1] == f.as_str()) && (from..=to).contains(&at)
        })
        .cloned()
        .collect()
}

/// What the soak's exit status must follow: the invariants, as soak.json reports their figures.
fn invariants_hold(r: &Value) -> bool {
    let empty = |k: &Value| k.as_array().is_some_and(Vec::is_empty);
    r["stale_commands_executed"] == 0
        && r["nan_commands"] == 0
        && empty(&r["not_restarted"])
        && empty(&r["freezes"]["ended"])
        && empty(&r["processes_left"])
        && r["iceoryx2_resources"]["after"] == 0
}

fn wait_exit(soak: &mut Soak, limit: Duration) -> ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = soak.0.try_wait().expect("wait gaze-soak") {
            return s;
        }
        assert!(
            start.elapsed() < limit,
            "gaze-soak still running after {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn short_soak_keeps_every_invariant() {
    for b in [
        "gaze-stub",
        "gaze-emu-faulhaber",
        "gaze-motor",
        "gaze-tracker",
        "gaze-fusion",
    ] {
        binary(b);
    }
    let out = std::env::temp_dir().join(format!("gaze-soak-test-{}", std::process::id()));
    let set = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/soak.toml");
    let start = Instant::now();
    let mut soak = Soak(ChildGuard::with_grace(
        Command::new(env!("CARGO_BIN_EXE_gaze-soak"))
            .arg("--minutes")
            .arg(MINUTES.to_string())
            .arg("--kill-every")
            .arg(KILL_EVERY_S.to_string())
            .arg("--out")
            .arg(&out)
            .arg("--set")
            .arg(&set)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("start gaze-soak"),
        Duration::from_secs(2),
    ));
    let instance = Instance::new(&format!("soak{}", soak.0.id())).unwrap();
    let outside = kill_from_outside(&mut soak, &instance);
    // 90 s of faults, start-up, the last restarts and the shutdown; generous for a loaded machine.
    let status = wait_exit(
        &mut soak,
        Duration::from_secs(300).saturating_sub(start.elapsed()),
    );
    let text = std::fs::read_to_string(out.join("soak.json"))
        .unwrap_or_else(|e| panic!("no soak.json ({e}); gaze-soak exited {status}"));
    let r: Value = serde_json::from_str(&text).expect("soak.json is JSON");
    assert_eq!(
        status.success(),
        invariants_hold(&r),
        "gaze-soak exited {status}, which must follow the invariants alone: {text}"
    );
    let raced = scheduled_kills_among(&r, outside.during_ns);
    assert!(
        raced.is_empty(),
        "the soak's own kills {raced:?} fell among the outside kills: the test's schedule left no window"
    );
    // The four outside kills, each recorded once as a death outside the schedule, in order. A loaded
    // machine may add others (the supervisor kills a process whose heartbeats stop): those are real too.
    let deaths = r["unscheduled_deaths"]
        .as_array()
        .expect("unscheduled_deaths");
    let recorded: Vec<(String, u32)> = deaths
        .iter()
        .map(|d| {
            let p = d["process"].as_str().unwrap_or_default().to_string();
            (p, d["old_pid"].as_u64().unwrap_or_default() as u32)
        })
        .filter(|d| outside.killed.contains(d))
        .collect();
    assert_eq!(recorded, outside.killed, "unscheduled deaths: {text}");
    for d in deaths {
        assert!(
            d["new_pid"].as_u64().is_some_and(|p| p != d["old_pid"]),
            "not back with a new pid: {d}"
        );
        assert!(d["back_after_ms"].as_f64().is_some(), "{d}");
        if d["process"] == BUS {
            let exit = d["exit"].as_str().unwrap_or_default();
            assert!(exit.contains("SIGKILL"), "{d}");
        }
    }
    // Every death counted once: a process's restarts are the soak's kills and restart requests of it and its
    // deaths outside the schedule, so none of the soak's own faults passed for a death outside it, nor the
    // other way round. The motor also dies with the bus (a death of the bus's): at least that many.
    let requested = |p: &str| {
        let req = format!("{:?}", Fault::RestartSubscriber(p.into()));
        r["fault_log"]
            .as_array()
            .expect("fault_log")
            .iter()
            .filter(|e| e[1] == req.as_str())
            .count() as u64
    };
    for (p, restarts) in r["restarts_by_process"].as_object().unwrap() {
        let restarts = restarts.as_u64().unwrap();
        let outside_schedule = deaths.iter().filter(|d| d["process"] == p.as_str()).count() as u64;
        let caused =
            r["kills_by_process"][p].as_u64().unwrap_or(0) + requested(p) + outside_schedule;
        if p == BUS_CLIENT {
            assert!(restarts >= caused, "{p}: {restarts} restarts: {text}");
        } else {
            assert_eq!(restarts, caused, "{p}: {text}");
        }
    }
    let n = |k: &str| {
        r[k].as_u64()
            .unwrap_or_else(|| panic!("{k} missing in {text}"))
    };
    // The motor's own check never lets a stale command through. A write that started fresh and that the
    // kernel held past the deadline (on a pty, the tty worker that a loaded host delays) breaks the soak's
    // invariant as well, and gaze-soak fails for it; that is the machine's doing, so here it is only required
    // that the exit status says so (below).
    assert_eq!(n("stale_started_stale"), 0, "{text}");
    let stalled = n("stale_stalled_in_write");
    if stalled > 0 {
        eprintln!(
            "{stalled} writes held by the kernel past the deadline: {}",
            r["stalled_in_write_ms"]
        );
    }
    assert_eq!(n("nan_commands"), 0, "{text}");
    // 11 faults in 90 s: kill -9 of imu, cameras, motor, tracker, fusion and the bus, and the serial,
    // subscriber and freeze faults between; every kill was followed by a restart (a new pid's first heartbeat).
    assert!(n("kills") >= 5, "{text}");
    assert!(r["not_restarted"].as_array().unwrap().is_empty(), "{text}");
    assert!(
        r["restart_ms"]["count"].as_u64().unwrap() >= n("kills"),
        "{text}"
    );
    // The pipeline kept running between the faults: well over half of 60 Hz × 90 s commands.
    assert!(n("cycles") > 2000, "{text}");
    // The freeze (SIGSTOP for 0.4 s, then SIGCONT) of fusion: the same process went on.
    let freezes = &r["freezes"];
    assert!(freezes["injected"].as_u64().unwrap() >= 1, "{text}");
    assert_eq!(freezes["survived"], freezes["injected"], "{text}");
    assert!(freezes["ended"].as_array().unwrap().is_empty(), "{text}");
    assert_eq!(r["iceoryx2_resources"]["after"], 0, "{text}");
    assert!(r["processes_left"].as_array().unwrap().is_empty(), "{text}");
    // Every other invariant was asserted above: the exit status follows the held writes alone.
    assert_eq!(
        status.success(),
        stalled == 0,
        "gaze-soak exited {status}: {text}"
    );
    assert!(leftover_resources(&instance).is_empty());
    let _ = std::fs::remove_dir_all(&out);
    if let Some(run_dir) = r["run_dir"].as_str() {
        let _ = std::fs::remove_dir_all(run_dir);
    }
}
