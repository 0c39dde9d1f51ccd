//! Start order, readiness, restart policy and backoff, the restart limit, hangs.

use super::rig::*;
use crate::engine::{Event, Sig};
use gaze_common::bus::Instance;
use gaze_common::msg::ProcState;
use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;

const ONE: &str = r#"
[[process]]
name = "flappy"
cmd = ["flappy"]
"#;

fn env_has(env: &[(String, String)], k: &str, v: &str) -> bool {
    env.iter().any(|(a, b)| a == k && b == v)
}

#[test]
fn each_process_starts_after_the_first_heartbeat_of_its_dependencies() {
    let mut r = Rig::new(THREE);
    r.tick();
    assert_eq!(r.launched(), ["sim"]);
    let sim = r.last_launch().clone();
    assert_eq!(
        sim.argv,
        ["sim", "--tty", "/run/t/imu.tty", "--name", "sim"]
    );
    assert!(env_has(&sim.env, Instance::ENV, "t"), "{:?}", sim.env);
    assert!(env_has(&sim.env, "GAZE_RUN_DIR", "/run/t"));
    assert_eq!(
        (sim.cpus, sim.fifo_priority, sim.log),
        (Some(vec![0]), Some(10), None)
    );
    // Started is not ready: imu waits for sim's first heartbeat, however long that takes.
    r.at(4000);
    assert_eq!(r.launched(), ["sim"]);
    assert_eq!(r.state("sim"), "starting");
    assert_eq!(
        r.state("imu"),
        "starting",
        "waiting is reported as starting"
    );
    r.beat("sim");
    assert_eq!(r.state("sim"), "running");
    r.tick();
    assert_eq!(r.launched(), ["sim", "imu"]);
    assert!(env_has(&r.last_launch().env, "IMU_PORT", "7"));
    assert!(
        !r.last_launch()
            .env
            .iter()
            .any(|(k, _)| k == crate::TRACKER_ID_ENV),
        "only the swappable process gets a tracker id"
    );
    r.beat("imu");
    r.tick();
    assert_eq!(r.launched(), ["sim", "imu", "fusion"]);
}

#[test]
fn dependencies_gate_only_the_first_start() {
    let mut r = Rig::new(THREE);
    all_up(&mut r, &["sim", "imu", "fusion"]);
    // sim is down (in its backoff) while imu dies: imu restarts on its own.
    r.exit("sim", 1);
    r.exit("imu", 1);
    r.at(100);
    assert_eq!(r.launched(), ["sim", "imu", "fusion", "sim", "imu"]);
}

#[test]
fn output_files_sends_each_child_to_its_log_under_the_run_directory() {
    let mut r = Rig::from_text(&format!("{HEAD}output = \"files\"\n{ONE}"));
    r.tick();
    assert_eq!(
        r.last_launch().log.as_deref(),
        Some(std::path::Path::new("/run/t/logs/flappy.log"))
    );
}

#[test]
fn a_heartbeat_under_a_childs_name_from_another_pid_does_not_count() {
    let mut r = Rig::new(ONE);
    r.tick();
    r.feed(Event::Heartbeat {
        pid: 9999,
        name: "flappy".into(),
    });
    assert_eq!(r.state("flappy"), "starting", "a name is not an identity");
    r.feed(Event::Heartbeat {
        pid: 9998,
        name: "stranger".into(),
    });
    assert_eq!(r.status().len(), 1);
    r.beat("flappy");
    assert_eq!(r.state("flappy"), "running");
}

#[test]
fn restarts_back_off_doubling_to_the_maximum() {
    let mut r = Rig::new(ONE);
    all_up(&mut r, &["flappy"]);
    let mut t = 1000;
    r.at(t);
    for delay in [100, 200, 400] {
        r.exit("flappy", 1);
        assert_eq!(r.state("flappy"), "starting");
        let n = r.launches.len();
        r.at(t + delay - 1);
        assert_eq!(r.launches.len(), n, "not before {delay} ms");
        r.at(t + delay);
        assert_eq!(r.launches.len(), n + 1, "at {delay} ms");
        r.beat("flappy");
        t += delay + 50;
        r.at(t);
    }
    assert_eq!(r.restarts("flappy"), 3);
}

#[test]
fn the_restart_limit_leaves_the_process_failed_and_reported() {
    let mut r = Rig::new(ONE);
    r.tick();
    for _ in 0..3 {
        r.exit("flappy", 1);
        r.run(500, &[]);
    }
    assert_eq!(r.launches.len(), 4);
    r.exit("flappy", 1);
    let row = r.row("flappy");
    assert_eq!((state_name(&row), row.restarts, row.pid), ("failed", 3, 0));
    // Stays down, and the supervisor's heartbeat says so.
    let actions = r.run(2000, &[]);
    assert_eq!(r.launches.len(), 4);
    let beat = *beats(&actions).last().unwrap();
    assert_eq!(
        (beat.state, beat.failed, beat.running, beat.restarts),
        (ProcState::Degraded, 1, 0, 3)
    );
    assert_eq!(
        beat.counters()[0],
        (gaze_common::topics::heartbeat::ACTIVE_TRACKER, 1)
    );
}

#[test]
fn backoff_starts_over_after_ten_seconds_up() {
    let mut r = Rig::new(ONE);
    r.tick();
    r.beat("flappy");
    r.exit("flappy", 1);
    r.run(100, &[]);
    r.beat("flappy");
    r.run(10_000, &["flappy"]);
    let t = r.now_ms();
    r.exit("flappy", 1);
    r.at(t + 99);
    assert_eq!(r.launches.len(), 2);
    r.at(t + 100);
    assert_eq!(r.launches.len(), 3, "the initial delay again, not 200 ms");
}

#[test]
fn policies_decide_what_an_exit_means() {
    let mut r = Rig::new(
        r#"
[[process]]
name = "oneshot"
cmd = ["oneshot"]
restart = "on-failure"
[[process]]
name = "crash"
cmd = ["crash"]
restart = "never"
[[process]]
name = "killed"
cmd = ["killed"]
restart = "on-failure"
"#,
    );
    r.tick();
    r.exit("oneshot", 0);
    r.exit("crash", 3);
    r.killed("killed", libc::SIGKILL);
    r.run(1000, &[]);
    assert_eq!(
        (r.state("oneshot"), r.restarts("oneshot")),
        ("stopped", 0),
        "clean exit under on-failure"
    );
    assert_eq!(
        (r.state("crash"), r.restarts("crash")),
        ("failed", 0),
        "error exit under never"
    );
    assert_eq!(
        r.restarts("killed"),
        1,
        "a signal it did not get from us is a failure"
    );
    assert_eq!(r.launched(), ["oneshot", "crash", "killed", "killed"]);
}

#[test]
fn a_program_that_cannot_start_counts_as_a_failed_exit() {
    let mut r = Rig::new(
        r#"
[[process]]
name = "ghost"
cmd = ["/missing"]
"#,
    );
    r.run(2000, &[]);
    assert_eq!(r.launches.len(), 4, "first start and three restarts");
    assert!(r.launches.iter().all(|(_, pid)| pid.is_none()));
    assert_eq!((r.state("ghost"), r.restarts("ghost")), ("failed", 3));
}

#[test]
fn a_silent_process_is_stopped_killed_after_the_stop_timeout_and_restarted() {
    let mut r = Rig::new(ONE);
    r.tick();
    r.beat("flappy");
    let pid = r.pid("flappy");
    // The last heartbeat at 0: hung once it is more than 1000 ms old.
    assert!(signals(&r.at(1000)).is_empty());
    assert_eq!(signals(&r.at(1001)), [(pid, Sig::Term)]);
    assert_eq!(
        r.state("flappy"),
        "stopped",
        "stopping is reported as stopped"
    );
    // It ignores SIGTERM; it keeps beating, too late.
    r.beat("flappy");
    assert!(signals(&r.at(2000)).is_empty());
    assert_eq!(signals(&r.at(2001)), [(pid, Sig::Kill)]);
    assert!(signals(&r.at(5000)).is_empty(), "SIGKILL once");
    r.exit_pid(pid, ExitStatus::from_raw(libc::SIGKILL));
    assert_eq!(r.restarts("flappy"), 1, "restarted by its policy");
    r.at(5099);
    assert_eq!(r.launches.len(), 1);
    r.at(5100);
    assert_eq!(r.launches.len(), 2, "after the backoff");
    assert_ne!(r.pid("flappy"), pid);
}

#[test]
fn a_process_without_a_first_heartbeat_is_hung_after_the_ready_timeout() {
    let mut r = Rig::new(ONE);
    r.tick();
    let pid = r.pid("flappy");
    assert!(signals(&r.at(5000)).is_empty());
    assert_eq!(signals(&r.at(5001)), [(pid, Sig::Term)]);
    r.exit("flappy", 0);
    assert_eq!(
        r.restarts("flappy"),
        1,
        "a hung process that then exits cleanly is still restarted"
    );
}
