//! The safe state: its triggers, the order of the stop around the safe-state command, what it says.

use super::rig::*;
use crate::config::Drives;
use crate::engine::{Event, SafeStateReport, Sig};
use gaze_common::msg::{ControlKind, ProcState};
use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;

/// Start order recorder, sim (the bus), motor, fusion.
fn set(drives: &str) -> String {
    format!(
        r#"
[safe_state]
process = "motor"
drives = "{drives}"
when_failed = ["motor", "fusion"]
command_silence_ms = 500
timeout_ms = 2000
[[process]]
name = "recorder"
cmd = ["recorder"]
[[process]]
name = "sim"
cmd = ["sim"]
[[process]]
name = "motor"
cmd = ["motor", "--port", "${{RUN_DIR}}/motors.tty"]
cpus = [1]
fifo_priority = 32
after = ["sim"]
env = {{ MOTOR_ENV = "1" }}
[[process]]
name = "fusion"
cmd = ["fusion"]
after = ["motor"]
"#
    )
}

const ALL: [&str; 4] = ["recorder", "sim", "motor", "fusion"];

fn up(drives: &str) -> Rig {
    let mut r = Rig::new(&set(drives));
    all_up(&mut r, &ALL);
    r
}

/// Fails `name` past its restart limit (3 in 60 s).
fn fail(r: &mut Rig, name: &str) {
    for _ in 0..3 {
        r.exit(name, 1);
        let beating: Vec<&str> = ALL.iter().copied().filter(|n| *n != name).collect();
        r.run(500, &beating);
        r.beat(name);
    }
    r.exit(name, 1);
}

/// The pid of the last spawn, which must be the safe-state command.
fn safe_state_pid(r: &Rig) -> u32 {
    let (launch, pid) = r.launches.last().unwrap();
    assert_eq!(
        launch.argv[launch.argv.len() - 2],
        "--safe-state",
        "{launch:?}"
    );
    pid.expect("started")
}

fn report(r: &Rig) -> SafeStateReport {
    r.engine.safe_state_report().expect("a safe state")
}

#[test]
fn motor_past_its_restart_limit_stops_the_set_then_the_drives_are_made_safe_then_the_rest_stops() {
    let mut r = up("disable");
    let launches = r.launches.len();
    fail(&mut r, "motor");
    // The tick that sees it failed enters the safe state: fusion is stopped first.
    let fusion = r.pid("fusion");
    let actions = r.tick();
    assert_eq!(signals(&actions), [(fusion, Sig::Term)]);
    let beat = *beats(&r.run(100, &["recorder", "sim", "fusion"]))
        .last()
        .unwrap();
    assert_eq!((beat.state, beat.safe_state), (ProcState::Failed, true));
    assert_eq!(beat.counters()[5], ("safe_state", 1));
    let status = r.ask(ControlKind::Status, "");
    assert_eq!(
        status.message,
        "SAFE STATE (motor failed (no restart left)): stopping the set; `disable` to come"
    );
    let no = r.ask(ControlKind::Start, "motor");
    assert!(!no.ok && no.message.starts_with("SAFE STATE (motor failed"));
    // fusion is down, motor already was: the bus is free, and the command runs before sim (the bus) stops.
    r.killed("fusion", libc::SIGTERM);
    let actions = r.tick();
    assert!(signals(&actions).is_empty(), "sim waits: {actions:?}");
    let pid = safe_state_pid(&r);
    let launch = &r.launches.last().unwrap().0;
    assert_eq!(
        launch.argv,
        [
            "motor",
            "--port",
            "/run/t/motors.tty",
            "--safe-state",
            "disable"
        ]
    );
    assert!(launch.env.contains(&("MOTOR_ENV".into(), "1".into())));
    assert_eq!((launch.cpus.clone(), launch.fifo_priority), (None, None));
    assert_eq!(r.launches.len(), launches + 4, "3 restarts and the command");
    assert!(
        r.ask(ControlKind::Status, "")
            .message
            .ends_with("putting the drives in `disable`")
    );
    assert!(signals(&r.run(1000, &["recorder", "sim"])).is_empty());
    r.exit_pid(pid, ExitStatus::from_raw(0));
    assert_eq!(signals(&r.tick()), [(r.pid("sim"), Sig::Term)]);
    r.killed("sim", libc::SIGTERM);
    assert_eq!(signals(&r.tick()), [(r.pid("recorder"), Sig::Term)]);
    r.killed("recorder", libc::SIGTERM);
    assert!(exits(&r.tick()));
    assert_eq!(
        report(&r),
        SafeStateReport {
            reason: "motor failed (no restart left)".into(),
            drives: Drives::Disable,
            confirmed: Ok(())
        }
    );
}

#[test]
fn fusion_failed_waits_for_motor_to_stop_before_the_drives_are_touched() {
    let mut r = up("hold");
    fail(&mut r, "fusion");
    let motor = r.pid("motor");
    assert_eq!(signals(&r.tick()), [(motor, Sig::Term)]);
    // Still on the bus: no safe-state command yet, however long it takes to stop.
    let launches = r.launches.len();
    r.run(900, &["recorder", "sim", "motor"]);
    assert_eq!(r.launches.len(), launches);
    r.killed("motor", libc::SIGTERM);
    r.tick();
    safe_state_pid(&r);
    assert_eq!(r.launches.last().unwrap().0.argv.last().unwrap(), "hold");
    assert_eq!(report(&r).reason, "fusion failed (no restart left)");
}

#[test]
fn silence_on_eye_command_is_a_trigger_once_commands_have_come() {
    let mut r = up("hold");
    // Not armed before the first command: a set that has not started commanding is not failing.
    r.run(5000, &ALL);
    assert!(r.engine.safe_state_report().is_none());
    for _ in 0..50 {
        r.feed(Event::EyeCommand);
        r.run(20, &ALL);
    }
    r.feed(Event::EyeCommand);
    r.run(500, &ALL);
    assert!(r.engine.safe_state_report().is_none(), "500 ms is allowed");
    let fusion = r.pid("fusion");
    let actions = r.run(20, &ALL);
    assert_eq!(signals(&actions), [(fusion, Sig::Term)]);
    assert_eq!(
        report(&r).reason,
        "no eye command for 520 ms (command_silence_ms = 500)"
    );
}

#[test]
fn a_normal_shutdown_silences_the_commands_without_a_safe_state() {
    let mut r = up("hold");
    r.feed(Event::EyeCommand);
    r.feed(Event::Signal);
    for n in ["fusion", "motor", "sim", "recorder"] {
        r.run(600, &ALL);
        r.killed(n, libc::SIGTERM);
    }
    assert!(exits(&r.tick()));
    assert!(r.engine.safe_state_report().is_none());
    assert!(
        r.launches
            .iter()
            .all(|(l, _)| !l.argv.contains(&"--safe-state".into()))
    );
}

#[test]
fn a_safe_state_command_that_fails_or_hangs_is_reported_unconfirmed_and_the_set_still_stops() {
    let mut r = up("hold");
    fail(&mut r, "motor");
    r.tick();
    r.killed("fusion", libc::SIGTERM);
    r.tick();
    let pid = safe_state_pid(&r);
    r.exit_pid(pid, ExitStatus::from_raw(1 << 8));
    assert_eq!(
        report(&r).confirmed,
        Err("it ended with exit status: 1".into())
    );
    assert_eq!(signals(&r.tick()), [(r.pid("sim"), Sig::Term)]);
    assert!(
        r.ask(ControlKind::Status, "")
            .message
            .ends_with("`hold` NOT confirmed: it ended with exit status: 1")
    );

    // One that does not end: SIGTERM at timeout_ms, SIGKILL after the stop timeout.
    let mut r = up("hold");
    fail(&mut r, "motor");
    r.tick();
    r.killed("fusion", libc::SIGTERM);
    r.tick();
    let pid = safe_state_pid(&r);
    assert!(signals(&r.run(1980, &["recorder", "sim"])).is_empty());
    assert_eq!(signals(&r.run(20, &[])), [(pid, Sig::Term)]);
    assert_eq!(
        signals(&r.run(1000, &["recorder", "sim"])),
        [(pid, Sig::Kill)]
    );
    r.exit_pid(pid, ExitStatus::from_raw(libc::SIGKILL));
    let why = report(&r).confirmed.unwrap_err();
    assert!(why.starts_with("timed out and stopped"), "{why}");
}

#[test]
fn a_motor_that_never_starts_ends_in_a_safe_state_that_cannot_start_either() {
    let mut r = Rig::new(&set("hold").replace("cmd = [\"motor\"", "cmd = [\"/missing\""));
    let actions = r.run(2000, &["recorder", "sim"]);
    let why = report(&r).confirmed.unwrap_err();
    assert!(why.contains("cannot start"), "{why}");
    assert_eq!(report(&r).reason, "motor failed (no restart left)");
    // fusion, waiting for motor, never ran; the set stops at once.
    assert!(signals(&actions).contains(&(r.pid("sim"), Sig::Term)));
    assert!(r.launches.iter().all(|(l, _)| l.name != "fusion"));
}
