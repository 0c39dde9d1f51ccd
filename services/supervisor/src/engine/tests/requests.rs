//! Every control request and its answer.

use super::rig::*;
use crate::control;
use crate::engine::Sig;
use gaze_common::msg::{ControlKind, ControlRequest};

const TWO: &str = r#"
[[process]]
name = "imu"
cmd = ["imu"]
[[process]]
name = "motor"
cmd = ["motor"]
restart = "never"
"#;

fn up() -> Rig {
    let mut r = Rig::new(TWO);
    all_up(&mut r, &["imu", "motor"]);
    r
}

#[test]
fn status_lists_every_process_in_file_order() {
    let mut r = Rig::new(TWO);
    r.tick();
    r.beat("imu");
    r.at(250);
    let reply = r.ask(ControlKind::Status, "");
    assert!(reply.ok && reply.message.is_empty(), "{reply:?}");
    let rows = control::rows(reply.to_response().processes());
    let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["imu", "motor"]);
    assert_eq!(
        (rows[0].state, rows[0].pid, rows[0].heartbeat_age_ms),
        ("running", r.pid("imu"), Some(250.0))
    );
    assert_eq!(
        (rows[1].state, rows[1].heartbeat_age_ms),
        ("starting", None)
    );
}

#[test]
fn stop_is_answered_once_the_process_is_down_and_it_stays_down() {
    let mut r = up();
    let pid = r.pid("imu");
    let (id, actions) = r.request(ControlKind::Stop, "imu");
    assert_eq!(signals(&actions), [(pid, Sig::Term)]);
    assert!(reply(&r.tick(), id).is_none(), "not before it exited");
    r.killed("imu", libc::SIGTERM);
    let reply = reply(&r.tick(), id).expect("answered");
    assert!(reply.ok && reply.message == "imu: stopped", "{reply:?}");
    r.run(2000, &["motor"]);
    let row = r.row("imu");
    assert_eq!((state_name(&row), row.pid, row.restarts), ("stopped", 0, 0));
    assert_eq!(r.launches.len(), 2, "not restarted");
}

#[test]
fn an_answer_that_waits_too_long_says_so() {
    let mut r = up();
    let (id, _) = r.request(ControlKind::Stop, "imu");
    // It ignores SIGTERM and SIGKILL alike (a process stuck in the kernel): stop + ready timeouts.
    let actions = r.run(5999, &["motor"]);
    assert!(reply(&actions, id).is_none());
    assert!(signals(&actions).contains(&(r.pid("imu"), Sig::Kill)));
    let reply = reply(&r.run(1, &[]), id).expect("answered at 6000 ms");
    assert!(!reply.ok, "{reply:?}");
    assert_eq!(reply.message, "imu: stopped (timed out waiting)");
}

#[test]
fn start_is_answered_once_the_process_runs() {
    let mut r = up();
    r.request(ControlKind::Stop, "imu");
    r.killed("imu", libc::SIGTERM);
    r.tick();
    let (id, _) = r.request(ControlKind::Start, "imu");
    let actions = r.tick();
    assert_eq!(r.launched(), ["imu", "motor", "imu"]);
    assert!(
        reply(&actions, id).is_none(),
        "not before its first heartbeat"
    );
    r.beat("imu");
    let reply = reply(&r.tick(), id).expect("answered");
    assert!(reply.ok && reply.message == "imu: running", "{reply:?}");
    // Started by hand counts no restart.
    assert_eq!(r.restarts("imu"), 0);
    // Start of a running process: nothing to do, and yes.
    assert!(r.ask(ControlKind::Start, "imu").ok);
    assert_eq!(r.launches.len(), 3);
}

#[test]
fn start_brings_back_a_failed_process_and_answers_no_if_it_fails_again() {
    let mut r = up();
    r.exit("motor", 1);
    assert_eq!(r.state("motor"), "failed");
    let (id, _) = r.request(ControlKind::Start, "motor");
    r.tick();
    r.beat("motor");
    assert!(reply(&r.tick(), id).unwrap().ok);
    // A start that ends in failure answers no.
    r.request(ControlKind::Stop, "motor");
    r.killed("motor", libc::SIGTERM);
    let (id, _) = r.request(ControlKind::Start, "motor");
    r.tick();
    r.exit("motor", 1);
    let reply = reply(&r.tick(), id).expect("answered");
    assert!(!reply.ok && reply.message == "motor: failed", "{reply:?}");
}

#[test]
fn restart_stops_and_starts_at_once_and_counts_a_restart() {
    let mut r = up();
    let pid = r.pid("imu");
    let (id, actions) = r.request(ControlKind::Restart, "imu");
    assert_eq!(signals(&actions), [(pid, Sig::Term)]);
    r.killed("imu", libc::SIGTERM);
    let actions = r.tick();
    assert_eq!(r.launched(), ["imu", "motor", "imu"], "no backoff");
    assert!(reply(&actions, id).is_none());
    assert_eq!(r.restarts("imu"), 1);
    r.beat("imu");
    let reply = reply(&r.tick(), id).expect("answered");
    assert!(reply.ok && reply.message == "imu: running", "{reply:?}");
}

#[test]
fn restart_of_a_process_in_its_backoff_starts_it_now() {
    let mut r = up();
    r.exit("imu", 1);
    assert_eq!(r.restarts("imu"), 1);
    r.request(ControlKind::Restart, "imu");
    r.tick();
    assert_eq!(
        r.launched(),
        ["imu", "motor", "imu"],
        "without waiting 100 ms"
    );
    assert_eq!(r.restarts("imu"), 2);
}

#[test]
fn unknown_names_and_kinds_are_refused() {
    let mut r = up();
    for kind in [ControlKind::Start, ControlKind::Stop, ControlKind::Restart] {
        let reply = r.ask(kind, "nosuch");
        assert!(
            !reply.ok && reply.message == "no process named \"nosuch\"",
            "{reply:?}"
        );
    }
    let mut request = control::request(ControlKind::Status, "");
    request.kind = 99;
    let reply = r.ask_with(request);
    assert!(
        !reply.ok
            && reply
                .message
                .starts_with("unknown request kind 99 (known: 0 status"),
        "{reply:?}"
    );
    assert_eq!(reply.status.len(), 2, "with the status");
}

/// motor and fusion on the critical path, the recorder never stoppable by request.
const CRITICAL: &str = r#"
[[process]]
name = "recorder"
cmd = ["recorder"]
stop_request = "refused"
[[process]]
name = "motor"
cmd = ["motor"]
stop_request = "with-force"
[[process]]
name = "fusion"
cmd = ["fusion"]
stop_request = "with-force"
[[process]]
name = "tracker"
cmd = ["tracker"]
"#;

const ALL: [&str; 4] = ["recorder", "motor", "fusion", "tracker"];

#[test]
fn the_critical_path_is_stopped_or_restarted_only_with_force() {
    let mut r = Rig::new(CRITICAL);
    all_up(&mut r, &ALL);
    let motor = r.pid("motor");
    for kind in [ControlKind::Restart, ControlKind::Stop] {
        let (id, actions) = r.request(kind, "motor");
        assert!(
            signals(&actions).is_empty(),
            "{kind:?}: nothing is signalled"
        );
        let no = reply(&actions, id).expect("refused at once");
        assert!(!no.ok);
        assert_eq!(
            no.message,
            "motor is on the critical path: its set allows a stop or restart only with --force"
        );
    }
    r.run(2000, &ALL);
    assert_eq!((r.pid("motor"), r.restarts("motor")), (motor, 0));
    // With the flag: done, and answered once it is back.
    let (id, actions) = r.send(control::forced(ControlKind::Restart, "motor"));
    assert_eq!(signals(&actions), [(motor, Sig::Term)]);
    r.killed("motor", libc::SIGTERM);
    r.tick();
    r.beat("motor");
    let yes = reply(&r.tick(), id).expect("answered");
    assert!(yes.ok && yes.message == "motor: running", "{yes:?}");
    assert_ne!(r.pid("motor"), motor);
    let (id, _) = r.send(control::forced(ControlKind::Stop, "fusion"));
    r.killed("fusion", libc::SIGTERM);
    assert!(reply(&r.tick(), id).unwrap().ok);
    // A start needs nothing: it brings the eyes back under command.
    let (id, _) = r.request(ControlKind::Start, "fusion");
    r.tick();
    r.beat("fusion");
    assert!(reply(&r.tick(), id).unwrap().ok);
    // A process off the critical path needs no flag.
    let tracker = r.pid("tracker");
    let (_, actions) = r.request(ControlKind::Restart, "tracker");
    assert_eq!(signals(&actions), [(tracker, Sig::Term)]);
}

#[test]
fn a_process_its_set_refuses_is_not_stopped_even_with_force() {
    let mut r = Rig::new(CRITICAL);
    all_up(&mut r, &ALL);
    for request in [
        control::request(ControlKind::Stop, "recorder"),
        control::forced(ControlKind::Stop, "recorder"),
        control::forced(ControlKind::Restart, "recorder"),
    ] {
        let (id, actions) = r.send(request);
        assert!(signals(&actions).is_empty());
        let no = reply(&actions, id).unwrap();
        assert_eq!(
            (no.ok, no.message.as_str()),
            (
                false,
                "recorder may not be stopped by request (its set: stop_request = \"refused\")"
            )
        );
    }
    assert_eq!(r.state("recorder"), "running");
    // The shutdown still stops it, last.
    r.feed(crate::engine::Event::Signal);
    r.tick();
    for n in ["tracker", "fusion", "motor", "recorder"] {
        r.killed(n, libc::SIGTERM);
        r.tick();
    }
    assert!(exits(&r.tick()));
}

#[test]
fn a_swap_request_that_carries_a_command_line_starts_nothing() {
    let mut r = Rig::new(&format!(
        "{}{}",
        r#"
[swap]
process = "tracker"
[swap.algos]
centroid = ["tracker", "--algo", "centroid"]
"#,
        CRITICAL
    ));
    all_up(&mut r, &ALL);
    let launched = r.launches.len();
    let touch = "/bin/touch X";
    let mut hidden = control::request(ControlKind::SwapTracker, "centroid");
    hidden.name.bytes[9..9 + touch.len()].copy_from_slice(touch.as_bytes());
    let mut raw = ControlRequest::default();
    let bytes = touch.repeat(4);
    raw.kind = ControlKind::SwapTracker as u32;
    raw.name.bytes.copy_from_slice(&bytes.as_bytes()[..32]);
    let mut flagged = control::request(ControlKind::SwapTracker, "centroid");
    flagged.flags = u32::from_ne_bytes(touch.as_bytes()[..4].try_into().unwrap());
    for (what, request) in [
        (
            "as the algorithm",
            control::request(ControlKind::SwapTracker, touch),
        ),
        ("behind the name's padding", hidden),
        ("as raw bytes", raw),
        ("in the flags", flagged),
        (
            "as a word",
            control::request(ControlKind::SwapTracker, "touch"),
        ),
    ] {
        let no = r.ask_with(request);
        assert!(!no.ok, "{what}: {no:?}");
        assert_eq!(r.launches.len(), launched, "{what}: nothing started");
    }
    // The listed one still works.
    r.request(ControlKind::SwapTracker, "centroid");
    assert_eq!(r.last_launch().argv, ["tracker", "--algo", "centroid"]);
}
