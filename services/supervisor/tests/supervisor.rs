//! The supervisor with real `gaze-stub` processes on real iceoryx2 services: start, restart by policy, hangs,
//! restart limits, shutdown without leftovers, make-before-break tracker swap, config errors.
//!
//! Each test uses its own instance; bounds are wide (seconds) so a loaded 2-core machine passes, and every
//! wait is on a condition: nothing here assumes how fast a process starts, exits or is reaped.

mod common;

use common::*;
use gaze_common::bus::{Bus, Instance, leftover_resources};
use gaze_common::msg::{ControlKind, ProcState, TargetObs};
use gaze_common::topics::heartbeat::{
    ACTIVE_TRACKER as ACTIVE_TRACKER_COUNTER, SUPERVISOR as SUPERVISOR_NAME,
};
use gaze_common::topics::{self};
use gaze_supervisor::{control, proc_stats};
use gaze_test_support::{ChildGuard, ScratchInstance};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const THREE: &str = r#"
[[process]]
name = "sim"
cmd = ["STUB", "--name", "sim", "--publish", "camera/left@10"]
cpus = [0]
[[process]]
name = "imu"
cmd = ["STUB", "--name", "imu", "--publish", "imu@60"]
after = ["sim"]
[[process]]
name = "fusion"
cmd = ["STUB", "--name", "fusion", "--publish", "eye_command@60"]
after = ["imu"]
"#;

#[test]
fn set_comes_up_pinned_and_sigint_stops_it_leaving_nothing() {
    let mut sup = Sup::start(THREE);
    let rows = sup.wait_for(20, "all running", all_running);
    assert_eq!(
        rows.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(),
        ["sim", "imu", "fusion"]
    );
    let sim = rows.iter().find(|r| r.name == "sim").unwrap();
    assert_eq!(
        proc_stats::cpus_allowed_list(sim.pid).as_deref(),
        Some("0"),
        "pinned before it ran"
    );
    // And its status says so (read from /proc by the supervisor, as a status from another host shows it).
    let pinned = |rows: &[control::StatusRow]| {
        rows.iter()
            .any(|r| r.name == "sim" && r.runs_on.as_ref().is_some_and(|o| o.cpus_allowed == "0"))
    };
    sup.wait_for(10, "sim's placement in its status", pinned);
    let pids: Vec<u32> = rows.iter().map(|r| r.pid).collect();
    // output = "files": each child's log under the run directory.
    let log = std::fs::read_to_string(sup.dir.join("run/logs/imu.log")).unwrap();
    assert!(log.contains("stub up"), "{log}");
    // `scripts/gaze status --json` as the user runs it.
    let out = Command::new(supervisor_bin())
        .args(["ctl", "status", "--json"])
        .env(Instance::ENV, sup.instance.name())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let first = &json.as_array().unwrap()[0];
    for key in [
        "name",
        "pid",
        "state",
        "restarts",
        "cpu_percent",
        "heartbeat_age_ms",
    ] {
        assert!(first.get(key).is_some(), "{key} missing in {json}");
    }
    assert_eq!(first["name"], "sim");
    assert_eq!(first["pid"], sim.pid);
    // Ctrl-C on `scripts/gaze up`.
    sup.child.signal(libc::SIGINT);
    assert!(sup.wait_exit(20).success(), "{}", sup.log());
    for pid in pids {
        assert!(!alive(pid), "pid {pid} survived");
    }
    let left = leftover_resources(&sup.instance);
    assert!(left.is_empty(), "{left:?}\n{}", sup.log());
    // Stopped in reverse start order.
    let log = sup.log();
    let pos = |name: &str| {
        log.find(&format!("stopping process={name}"))
            .unwrap_or_else(|| panic!("no stop of {name} in log:\n{log}"))
    };
    assert!(
        pos("fusion") < pos("imu") && pos("imu") < pos("sim"),
        "{log}"
    );
}

#[test]
fn kill_9_restarts_by_policy_and_counts_it() {
    let sup = Sup::start(
        r#"
[[process]]
name = "imu"
cmd = ["STUB", "--name", "imu", "--publish", "imu@60"]
[[process]]
name = "oneshot"
cmd = ["STUB", "--name", "oneshot", "--exit-after", "0.5"]
restart = "on-failure"
[[process]]
name = "crash"
cmd = ["STUB", "--name", "crash", "--exit-after", "1.5", "--exit-code", "3"]
restart = "never"
"#,
    );
    let rows = sup.wait_for(20, "imu running", |r| r[0].state == "running");
    let old = rows[0].pid;
    // SAFETY: kill -9 of the supervised child.
    unsafe { libc::kill(old as i32, libc::SIGKILL) };
    let rows = sup.wait_for(20, "imu restarted", |r| {
        r[0].state == "running" && r[0].pid != old && r[0].pid != 0
    });
    assert_eq!(rows[0].restarts, 1);
    let rows = sup.wait_for(20, "one-shots ended", |r| {
        r[1].state != "running"
            && r[1].state != "starting"
            && r[2].state != "running"
            && r[2].state != "starting"
    });
    assert_eq!(
        (rows[1].state, rows[1].restarts),
        ("stopped", 0),
        "clean exit under on-failure"
    );
    assert_eq!(
        (rows[2].state, rows[2].restarts),
        ("failed", 0),
        "error exit under never"
    );
    // Started by hand, it runs again. (The start is answered once its first heartbeat is in: the stub has
    // 1.5 s to live after that, so a supervisor held off the CPU meanwhile does not see it dead first.)
    let resp = sup.call(ControlKind::Start, "crash");
    assert!(resp.ok, "{}", control::message(&resp));
    // Stopped by hand: down and not restarted; started by hand: back.
    let pid = sup.row("imu").pid;
    let resp = sup.call(ControlKind::Stop, "imu");
    assert!(resp.ok, "{}", control::message(&resp));
    assert!(!alive(pid));
    std::thread::sleep(Duration::from_millis(500));
    let row = sup.row("imu");
    assert_eq!((row.state, row.pid, row.restarts), ("stopped", 0, 1));
    assert!(sup.call(ControlKind::Start, "imu").ok);
    assert_eq!(sup.row("imu").state, "running");
    assert!(!sup.call(ControlKind::Restart, "nosuch").ok);
}

#[test]
fn hung_process_is_killed_and_restarted_even_if_it_ignores_sigterm() {
    let sup = Sup::start(
        r#"
[[process]]
name = "hang"
cmd = ["STUB", "--name", "hang", "--publish", "imu@30", "--hang-after", "1", "--ignore-term"]
"#,
    );
    let first = sup.wait_for(20, "hang running", all_running)[0].pid;
    let rows = sup.wait_for(30, "hang restarted", |r| {
        r[0].restarts >= 1 && r[0].pid != first && r[0].pid != 0
    });
    assert!(!alive(first), "the hung process was SIGKILLed and reaped");
    assert!(rows[0].restarts >= 1);
    let log = sup.log();
    assert!(log.contains("hung") && log.contains("SIGKILL"), "{log}");
}

#[test]
fn restart_limit_per_window_marks_the_process_failed() {
    let sup = Sup::start(
        r#"
[[process]]
name = "flappy"
cmd = ["STUB", "--name", "flappy", "--exit-after", "0.2", "--exit-code", "1"]
"#,
    );
    let rows = sup.wait_for(30, "flappy failed", |r| r[0].state == "failed");
    assert_eq!(rows[0].restarts, 3, "limit 3 per window");
    std::thread::sleep(Duration::from_millis(500));
    let row = sup.row("flappy");
    assert_eq!(
        (row.state, row.restarts, row.pid),
        ("failed", 3, 0),
        "stays down"
    );
}

#[test]
fn shutdown_request_stops_everything_and_leaves_no_iceoryx2_resource() {
    let mut sup = Sup::start(&format!(
        "{THREE}{}",
        r#"
[[process]]
name = "victim"
cmd = ["STUB", "--name", "victim", "--publish", "target@10"]
restart = "never"
"#
    ));
    let rows = sup.wait_for(20, "all running", all_running);
    // A kill -9 leaves the victim's iceoryx2 node behind, and nothing restarts to clean it up.
    let victim = rows.iter().find(|r| r.name == "victim").unwrap().pid;
    // SAFETY: kill -9 of a supervised child.
    unsafe { libc::kill(victim as i32, libc::SIGKILL) };
    sup.wait_for(20, "victim failed", |r| r[3].state == "failed");
    let resp = sup.call(ControlKind::Shutdown, "");
    assert!(resp.ok, "{}", control::message(&resp));
    assert!(sup.wait_exit(20).success(), "{}", sup.log());
    for r in &rows {
        assert!(!alive(r.pid), "{} survived", r.name);
    }
    let left = leftover_resources(&sup.instance);
    assert!(left.is_empty(), "{left:?}\n{}", sup.log());
    // Not even the domain segment is left in shared memory.
    let prefix = sup.instance.file_prefix();
    let shm: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(shm.is_empty(), "{shm:?}");
    assert!(
        sup.log().contains("no iceoryx2 resources left"),
        "{}",
        sup.log()
    );
}

const TRACKER_HZ: f64 = 20.0;

/// A set with a swappable tracker stub; its algorithms: `stub` (publishes), `silent` (heartbeats but never
/// publishes a target observation) and `missing` (no such program). A swap waits up to `timeout_ms` for the
/// new one to publish: a swap that succeeds ends as soon as it does, so only a test of a swap that must
/// fail pays for a long one.
/// `silent_stream_ms` is longer than any swap of these tests: however long a loaded machine holds the old
/// tracker off the CPU, its stream never counts as silent, so a candidate must publish to be taken.
fn tracker_set(timeout_ms: u64) -> String {
    format!(
        r#"
[swap]
process = "tracker"
timeout_ms = {timeout_ms}
silent_stream_ms = 600000
[swap.algos]
stub = ["STUB", "--name", "tracker", "--publish", "target@{TRACKER_HZ}", "--tracker-id", "${{TRACKER_ID}}"]
silent = ["STUB", "--name", "tracker", "--publish", "imu@10"]
missing = ["/nonexistent/tracker"]
[[process]]
name = "tracker"
cmd = ["STUB", "--name", "tracker", "--publish", "target@{TRACKER_HZ}", "--tracker-id", "${{TRACKER_ID}}"]
"#
    )
}

#[test]
fn swap_is_make_before_break_and_the_target_stream_never_pauses() {
    let sup = Sup::start(&tracker_set(20_000));
    let old = sup.wait_for(20, "tracker running", all_running)[0].pid;
    let bus = Bus::open(&sup.instance, "swaptest").unwrap();
    let target = bus.subscriber(&topics::TARGET).unwrap();
    let health = bus.subscriber(&topics::HEALTH).unwrap();
    let mut seen: Vec<TargetObs> = Vec::new();
    let collect = |secs: f64, seen: &mut Vec<TargetObs>| {
        let end = Instant::now() + Duration::from_secs_f64(secs);
        while Instant::now() < end {
            if let Some(o) = target.receive_timeout(Duration::from_millis(20)).unwrap() {
                seen.push(o);
            }
        }
    };
    // A second of the old stream, and at least one observation of it however slow the machine.
    collect(1.0, &mut seen);
    let end = Instant::now() + Duration::from_secs(20);
    while seen.is_empty() && Instant::now() < end {
        collect(0.05, &mut seen);
    }
    assert!(seen.iter().all(|o| o.tracker_id == 1) && !seen.is_empty());
    // The swap request blocks this thread; keep receiving meanwhile in a second client thread.
    let inst = sup.instance.clone();
    let swapper = std::thread::spawn(move || {
        control::call(
            &inst,
            control::request(ControlKind::SwapTracker, "stub"),
            Duration::from_secs(30),
        )
    });
    while !swapper.is_finished() {
        collect(0.05, &mut seen);
    }
    let resp = swapper.join().unwrap().unwrap();
    assert!(resp.ok, "{}\n{}", control::message(&resp), sup.log());
    collect(2.0, &mut seen);

    // Make before break: the new one published before the old one's next frame was due.
    let period_ns = (1e9 / TRACKER_HZ) as u64;
    let first_new = seen
        .iter()
        .filter(|o| o.tracker_id == 2)
        .map(|o| o.t_ns)
        .min()
        .expect("new tracker published");
    let last_old = seen
        .iter()
        .filter(|o| o.tracker_id == 1)
        .map(|o| o.t_ns)
        .max()
        .unwrap();
    assert!(
        first_new <= last_old + period_ns,
        "old stopped {} ms before new published",
        (first_new - last_old) / 1_000_000
    );
    // Stopped and reaped: after its grace period, and its stop, however long those take on this machine.
    let end = Instant::now() + Duration::from_secs(20);
    while alive(old) {
        assert!(Instant::now() < end, "old tracker not stopped and reaped");
        std::thread::sleep(Duration::from_millis(20));
    }
    // The tail is the new tracker only.
    assert!(seen.iter().rev().take(10).all(|o| o.tracker_id == 2));
    // No gap longer than two frame periods in the union of both streams.
    let mut t: Vec<u64> = seen.iter().map(|o| o.t_ns).collect();
    t.sort_unstable();
    let max_gap = t.windows(2).map(|w| w[1] - w[0]).max().unwrap();
    assert!(
        max_gap <= 2 * period_ns,
        "gap of {} ms",
        max_gap / 1_000_000
    );
    // The supervisor names the new active tracker.
    let end = Instant::now() + Duration::from_secs(20);
    let mut active = None;
    while active != Some(2) && Instant::now() < end {
        if let Some(h) = health.receive_timeout(Duration::from_millis(200)).unwrap()
            && h.name.as_str() == SUPERVISOR_NAME
        {
            active = h.counter(ACTIVE_TRACKER_COUNTER);
        }
    }
    assert_eq!(active, Some(2));
    let row = sup.row("tracker");
    assert_eq!(row.state, ProcState::Running.name());
    assert_ne!(row.pid, old);
}

#[test]
fn failed_swap_keeps_the_old_tracker_active() {
    // 5 s: the silent candidate below is given all of it; the good one at the end needs a fraction.
    let sup = Sup::start(&tracker_set(5_000));
    let old = sup.wait_for(20, "tracker running", all_running)[0].pid;
    let resp = sup.call(ControlKind::SwapTracker, "silent");
    assert!(!resp.ok);
    assert!(
        control::message(&resp).contains("old one stays"),
        "{}",
        control::message(&resp)
    );
    let resp = sup.call(ControlKind::SwapTracker, "missing");
    assert!(
        !resp.ok && control::message(&resp).contains("cannot start"),
        "{}",
        control::message(&resp)
    );
    let row = sup.row("tracker");
    assert_eq!((row.state, row.pid), ("running", old));
    let resp = sup.call(ControlKind::SwapTracker, "stub");
    assert!(resp.ok, "{}", control::message(&resp));
    assert_ne!(sup.row("tracker").pid, old);
}

#[test]
fn bad_process_set_names_file_and_key() {
    let dir = std::env::temp_dir().join(format!("gaze-sup-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bad.toml");
    std::fs::write(
        &file,
        "[[process]]\nname = \"imu\"\ncmd = [\"x\"]\nrestart = \"sometimes\"\n",
    )
    .unwrap();
    let out = Command::new(supervisor_bin())
        .args(["run", "--config"])
        .arg(&file)
        .env(Instance::ENV, unique_instance().name())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&file.display().to_string()) && err.contains("process[0].restart"),
        "{err}"
    );
    std::fs::write(
        &file,
        "[[process]]\nname = \"imu\"\ncmd = [\"${BINDIR}/gaze-imu\"]\n",
    )
    .unwrap();
    let out = Command::new(supervisor_bin())
        .args(["check", "--config"])
        .arg(&file)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("process[0].cmd[0]") && err.contains("BINDIR"),
        "{err}"
    );
}

#[test]
fn stub_faults_arrive_as_asked() {
    // No supervisor here to remove the domain segment at its end.
    let instance = ScratchInstance::new("tf").unwrap();
    let bus = Bus::open(&instance, "faults").unwrap();
    let imu = bus.subscriber(&topics::IMU).unwrap();
    let mut stub = ChildGuard::new(
        Command::new(stub_bin())
            .args([
                "--name",
                "imu",
                // 50 Hz less the gaps: the 32-deep subscriber queue holds 0.8 s, so this test, held off the
                // CPU for a while, still gets every sample.
                "--publish",
                "imu@50",
                "--nan-every",
                "5",
                "--gap-every",
                "10",
                "--gap-len",
                "2",
            ])
            .args(["--exit-after", "3"])
            .env(Instance::ENV, instance.name())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut got = Vec::new();
    let end = Instant::now() + Duration::from_secs(15);
    while stub.try_wait().unwrap().is_none() && Instant::now() < end {
        if let Some(s) = imu.receive_timeout(Duration::from_millis(20)).unwrap() {
            got.push(s);
        }
    }
    drop(stub);
    while let Some(s) = imu.receive().unwrap() {
        got.push(s);
    }
    assert!(got.len() > 50, "{} samples", got.len());
    // Ticks k with k % 10 in {0, 1} are gaps: the sequence jumps by 3 there, never elsewhere.
    let jumps: Vec<u64> = got
        .windows(2)
        .map(|w| w[1].seq - w[0].seq)
        .filter(|&d| d != 1)
        .collect();
    assert!(
        !jumps.is_empty() && jumps.iter().all(|&d| d == 3),
        "{jumps:?}"
    );
    // Every 5th tick is poisoned unless it fell in a gap (k % 10 == 0 does): the odd multiples of 5.
    for s in &got {
        assert_eq!(s.gyr[0].is_nan(), s.seq % 10 == 5, "seq {}", s.seq);
    }
}

#[test]
fn a_second_supervisor_on_the_same_instance_is_refused_and_harms_nothing() {
    let sup = Sup::start(THREE);
    let before = sup.wait_for(20, "all running", all_running);
    let out = Command::new(supervisor_bin())
        .args(["run", "--config"])
        .arg(sup.dir.join("set.toml"))
        .env(Instance::ENV, sup.instance.name())
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("another supervisor"), "{err}");
    let after = sup.status();
    assert_eq!(
        before.iter().map(|r| r.pid).collect::<Vec<_>>(),
        after.iter().map(|r| r.pid).collect::<Vec<_>>(),
        "the running set is untouched"
    );
}

/// Running and not a zombie: once the supervisor is gone its children are reparented, and whoever
/// inherits them may be slow to reap.
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit(')')
            .next()
            .is_some_and(|r| !r.trim_start().starts_with('Z'))
    })
}

#[test]
fn a_killed_supervisor_takes_its_children_down_and_the_next_one_starts_clean() {
    let mut sup = Sup::start(THREE);
    let rows = sup.wait_for(20, "all running", all_running);
    sup.child.signal(libc::SIGKILL);
    sup.wait_exit(20);
    // Their parent-death signal (SIGTERM) stops every child.
    let end = Instant::now() + Duration::from_secs(20);
    while rows.iter().any(|r| running(r.pid)) {
        assert!(
            Instant::now() < end,
            "children outlived the supervisor: {rows:#?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // The dead supervisor's iceoryx2 node is still there; a new supervisor on the instance is not refused
    // because of it, brings the set up, and leaves nothing behind when it stops.
    let mut next = Sup::start_on(sup.instance.clone(), THREE);
    let again = next.wait_for(20, "all running again", all_running);
    assert!(again.iter().all(|r| rows.iter().all(|o| o.pid != r.pid)));
    let resp = next.call(ControlKind::Shutdown, "");
    assert!(resp.ok, "{}", control::message(&resp));
    assert!(next.wait_exit(20).success(), "{}", next.log());
    let left = leftover_resources(&next.instance);
    assert!(left.is_empty(), "{left:?}\n{}", next.log());
}
