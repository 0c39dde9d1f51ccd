//! The supervisor as the robot needs it, against real processes: a control request does only what the set
//! file allows (nothing a request carries is ever run; the critical path needs `--force`); the safe state
//! when the critical path fails, with a real gaze-motor on the emulated Faulhaber bus and with the
//! simulated set (`config/sim.toml`); and systemd: the unit passes `systemd-analyze verify`, and the
//! supervisor's `sd_notify` messages reach the socket.
//!
//! Every wait is on a condition with a wide bound; nothing assumes how fast this machine is.

mod common;

use common::*;
use gaze_common::bus::{Bus, Instance};
use gaze_common::msg::{
    ControlKind, ControlRequest, ControlResponse, JOINTS, MotorState, Name32, joint_status,
};
use gaze_common::topics::{self, CONTROL};
use gaze_supervisor::config::SAFE_STATE_EXIT;
use gaze_supervisor::control;
use gaze_test_support::{ChildGuard, binary};
use iceoryx2::prelude::*;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `gaze-supervisor ARGS` as the user runs it, on `instance`.
fn cli(instance: &Instance, args: &[&str]) -> Output {
    Command::new(supervisor_bin())
        .args(args)
        .env(Instance::ENV, instance.name())
        .env("NO_COLOR", "1")
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// The control request as it was before names only: a 256-byte command line beside the name.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("gaze.ControlRequest.v1")]
#[repr(C)]
struct RequestWithCommandV1 {
    kind: u32,
    _pad: u32,
    name: Name32,
    arg: [u8; 256],
}

/// The same fields under today's type name.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("gaze.ControlRequest.v2")]
#[repr(C)]
struct RequestWithCommand {
    kind: u32,
    flags: u32,
    name: Name32,
    arg: [u8; 256],
}

/// Whether a client with request type `Req` can open the instance's control service.
fn control_opens_with<Req: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    instance: &Instance,
) -> bool {
    let bus = Bus::open(instance, "hostile").unwrap();
    let name = ServiceName::new(&instance.service(CONTROL)).unwrap();
    bus.node()
        .service_builder(&name)
        .request_response::<Req, ControlResponse>()
        .open()
        .is_ok()
}

#[test]
fn a_request_that_carries_a_command_line_starts_nothing_and_the_critical_path_needs_force() {
    let sup = Sup::start(
        r#"
[swap]
process = "tracker"
[swap.algos]
stub = ["STUB", "--name", "tracker", "--publish", "target@20", "--tracker-id", "${TRACKER_ID}"]
[[process]]
name = "tracker"
cmd = ["STUB", "--name", "tracker", "--publish", "target@20", "--tracker-id", "${TRACKER_ID}"]
[[process]]
name = "motor"
cmd = ["STUB", "--name", "motor", "--publish", "motor_state@10"]
stop_request = "with-force"
"#,
    );
    let before = sup.wait_for(20, "all running", all_running);
    // The supervisor runs in `sup.dir`: this is where the command would leave its file.
    let planted = sup.dir.join("X");
    let touch = "/bin/touch X";
    let mut hidden = control::request(ControlKind::SwapTracker, "stub");
    hidden.name.bytes[5..5 + touch.len()].copy_from_slice(touch.as_bytes());
    let repeated = touch.repeat(4);
    let raw = |kind: Option<ControlKind>| {
        let b = repeated.as_bytes();
        let mut r = ControlRequest {
            kind: u32::from_ne_bytes(b[..4].try_into().unwrap()),
            flags: u32::from_ne_bytes(b[4..8].try_into().unwrap()),
            ..ControlRequest::default()
        };
        r.name.bytes.copy_from_slice(&b[8..40]);
        if let Some(k) = kind {
            r.kind = k as u32;
        }
        r
    };
    let hostile = [
        (
            "the algorithm",
            control::request(ControlKind::SwapTracker, touch),
            "malformed name",
        ),
        ("behind the name's padding", hidden, "malformed name"),
        ("raw bytes", raw(None), "unknown request kind"),
        (
            "raw bytes of a swap",
            raw(Some(ControlKind::SwapTracker)),
            "unknown request flags",
        ),
        (
            "a start",
            control::request(ControlKind::Start, touch),
            "malformed name",
        ),
        (
            "a word",
            control::request(ControlKind::SwapTracker, "touch"),
            "lists: stub",
        ),
    ];
    for (what, request, why) in hostile {
        let resp = sup.send(request);
        let msg = control::message(&resp);
        assert!(!resp.ok && msg.contains(why), "{what}: {msg}");
    }
    // A request with a command field does not even reach the server: iceoryx2 checks name and size.
    assert!(control_opens_with::<ControlRequest>(&sup.instance));
    assert!(!control_opens_with::<RequestWithCommandV1>(&sup.instance));
    assert!(!control_opens_with::<RequestWithCommand>(&sup.instance));
    // Nothing was started: every spawn is logged before its request is answered.
    let log = sup.log();
    assert_eq!(log.matches("started process=").count(), 2, "{log}");
    assert!(!planted.exists());
    assert_eq!(
        sup.status().iter().map(|r| r.pid).collect::<Vec<_>>(),
        before.iter().map(|r| r.pid).collect::<Vec<_>>()
    );

    // The CLI names what is allowed, and has no way to send a command line.
    let out = cli(&sup.instance, &["ctl", "swap", "--algo", "touch"]);
    assert!(
        !out.status.success() && text(&out).contains("lists: stub"),
        "{}",
        text(&out)
    );
    let out = cli(&sup.instance, &["ctl", "swap", "--cmd", touch]);
    assert!(
        !out.status.success() && text(&out).contains("--cmd"),
        "{}",
        text(&out)
    );

    // motor is on the critical path: refused without --force, restarted with it.
    let motor = sup.row("motor").pid;
    let out = cli(&sup.instance, &["ctl", "restart", "motor"]);
    assert!(!out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("only with --force"), "{}", text(&out));
    assert_eq!(sup.row("motor").pid, motor);
    let out = cli(&sup.instance, &["ctl", "restart", "motor", "--force"]);
    assert!(out.status.success(), "{}\n{}", text(&out), sup.log());
    let row = sup.row("motor");
    assert!(row.pid != motor && row.state == "running" && !alive(motor));
    assert!(!planted.exists());
}

/// Reads `node`'s `CST` over the line, written and parsed here (not with gaze-motor's codec).
fn cst(port: &mut dyn serialport::SerialPort, node: u8) -> i64 {
    port.clear(serialport::ClearBuffer::Input).unwrap();
    port.write_all(format!("{node}CST\r").as_bytes()).unwrap();
    let end = Instant::now() + Duration::from_secs(5);
    let mut line = Vec::new();
    let mut b = [0u8; 1];
    while Instant::now() < end {
        if port.read(&mut b).unwrap_or(0) == 0 {
            continue;
        }
        if b[0] != b'\n' {
            line.push(b[0]);
            continue;
        }
        let text = String::from_utf8_lossy(&line).trim().to_string();
        line.clear();
        // A confirmation of an earlier command may come first.
        if let Ok(v) = text.parse() {
            return v;
        }
    }
    panic!("node {node} did not answer CST");
}

const POWER: i64 = 1 << 10;

#[test]
fn a_motor_past_its_restart_limit_leaves_every_drive_disabled_and_the_supervisor_exits_3() {
    let instance = unique_instance();
    let dir = Sup::dir_for(&instance);
    let link = dir.join("motors.tty");
    let motors = repo().join("config/devices/motors.toml");
    let _emu = ChildGuard::new(
        Command::new(binary("gaze-emu-faulhaber"))
            .arg("--config")
            .arg(&motors)
            .arg("--link")
            .arg(&link)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("emu.log")).unwrap())
            .spawn()
            .unwrap(),
    );
    let end = Instant::now() + Duration::from_secs(20);
    while !link.exists() {
        assert!(
            Instant::now() < end,
            "the emulator made no {}",
            link.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let set = format!(
        r#"
[safe_state]
process = "motor"
drives = "disable"
when_failed = ["motor"]
[[process]]
name = "motor"
cmd = ["{}", "--config", "{}", "--port", "{}"]
# Commands make gaze-motor run bus cycles and publish what the drives report.
[[process]]
name = "fusion"
cmd = ["STUB", "--name", "fusion", "--publish", "eye_command@60"]
after = ["motor"]
"#,
        binary("gaze-motor").display(),
        motors.display(),
        link.display()
    );
    let mut sup = Sup::start_on(instance, &set);
    let bus = Bus::open(&sup.instance, "safetest").unwrap();
    let state = bus.subscriber(&topics::MOTOR_STATE).unwrap();
    // gaze-motor enabled every drive (the emulated ones power up disabled).
    let end = Instant::now() + Duration::from_secs(60);
    let enabled =
        |s: &MotorState| (0..JOINTS).all(|j| s.joints[j].status & joint_status::ENABLED != 0);
    loop {
        assert!(
            Instant::now() < end,
            "no motor state with every drive enabled\n{}",
            sup.log()
        );
        if state
            .receive_timeout(Duration::from_millis(100))
            .unwrap()
            .is_some_and(|s| enabled(&s))
        {
            break;
        }
    }
    drop(state);
    drop(bus);
    // restart_limit = 3: the fourth death is one too many.
    for k in 0..4 {
        let rows = sup.wait_for(60, "motor running", |r| r[0].state == "running");
        let pid = rows[0].pid;
        // SAFETY: kill -9 of the supervised child.
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
        if k < 3 {
            sup.wait_for(60, "motor restarted", |r| r[0].pid != pid && r[0].pid != 0);
        }
    }
    let status = sup.wait_exit(60);
    assert_eq!(status.code(), Some(SAFE_STATE_EXIT), "{}", sup.log());
    let log = sup.log();
    assert!(
        log.contains("SAFE STATE: motor failed (no restart left)"),
        "{log}"
    );
    assert!(log.contains("the drives confirmed `disable`"), "{log}");
    let motor_log = std::fs::read_to_string(sup.dir.join("run/logs/motor.log")).unwrap();
    assert!(
        motor_log.contains("safe state confirmed by every drive"),
        "{motor_log}"
    );
    // Every drive's power stage is off, as the line itself says.
    let mut port = serialport::new(link.to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(50))
        .open()
        .unwrap();
    for node in 1..=9u8 {
        let c = cst(port.as_mut(), node);
        assert_eq!(c & POWER, 0, "node {node}: CST {c:#x}");
    }
    drop(port);
    // systemd's ExecStopPost: nothing after a clean stop, the same command after any other end.
    let file = sup.dir.join("set.toml").display().to_string();
    let after_stop = |result: &str| {
        Command::new(supervisor_bin())
            .args(["safe-state", "--config", &file, "--after-stop"])
            .env(Instance::ENV, sup.instance.name())
            .env("SERVICE_RESULT", result)
            .env("NO_COLOR", "1")
            .output()
            .unwrap()
    };
    let clean = after_stop("success");
    assert!(
        clean.status.success() && !text(&clean).contains("safe state"),
        "{}",
        text(&clean)
    );
    let killed = after_stop("signal");
    assert!(killed.status.success(), "{}", text(&killed));
    assert_eq!(
        text(&killed).matches("left=Disabled").count(),
        9,
        "{}",
        text(&killed)
    );
}

#[test]
fn the_simulated_set_holds_the_drives_when_the_eye_commands_stop() {
    let instance = unique_instance();
    // From the repository's root, as `scripts/gaze up` runs it (gaze-sim reads its experiment there).
    let mut sup = Sup::run(instance, &repo().join("config/sim.toml"), |c| {
        c.current_dir(repo());
    });
    sup.wait_for(180, "the simulated set running", all_running);
    let bus = Bus::open(&sup.instance, "silencetest").unwrap();
    let commands = bus.polled_subscriber(&topics::EYE_COMMAND).unwrap();
    let end = Instant::now() + Duration::from_secs(60);
    while commands.receive().unwrap().is_none() {
        assert!(
            Instant::now() < end,
            "fusion commands nothing\n{}",
            sup.log()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(commands);
    drop(bus);
    let out = cli(&sup.instance, &["ctl", "stop", "fusion"]);
    assert!(
        !out.status.success() && text(&out).contains("--force"),
        "{}",
        text(&out)
    );
    // Stopped by force, nothing commands the eyes: after command_silence_ms the safe state.
    let out = cli(&sup.instance, &["ctl", "stop", "fusion", "--force"]);
    assert!(out.status.success(), "{}", text(&out));
    let status = sup.wait_exit(120);
    let log = sup.log();
    assert_eq!(status.code(), Some(SAFE_STATE_EXIT), "{log}");
    assert!(log.contains("SAFE STATE: no eye command for"), "{log}");
    assert!(log.contains("the drives confirmed `hold`"), "{log}");
    let run_dir = gaze_common::runtime_dir::run_dir(&sup.instance);
    let motor_log = std::fs::read_to_string(run_dir.join("logs/motor.log")).unwrap();
    assert!(motor_log.contains("left=Holding("), "{motor_log}");
    assert!(
        motor_log.contains("safe state confirmed by every drive"),
        "{motor_log}"
    );
    let _ = std::fs::remove_dir_all(run_dir);
}

#[test]
fn the_robot_unit_passes_systemd_analyze_verify() {
    let dir = std::env::temp_dir().join(format!("gaze-units-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let instance = Instance::new("robot").unwrap();
    let robot = repo().join("config/robot.toml");
    let out = cli(
        &instance,
        &[
            "install-systemd",
            "--config",
            &robot.display().to_string(),
            "--out",
            &dir.display().to_string(),
            "--user",
            "gaze",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let unit = dir.join("gaze-robot.service");
    let body = std::fs::read_to_string(&unit).unwrap();
    assert!(body.contains("\nWatchdogSec=10\n") && body.contains("\nUser=gaze\n"));
    let verify = match Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
    {
        Ok(v) => v,
        Err(e) => {
            eprintln!(
                "SKIPPED: systemd-analyze cannot run here ({e}); install the systemd package"
            );
            return;
        }
    };
    // It reports a bad key or value as a warning and still exits 0: any output is a failure.
    assert!(
        verify.status.success() && verify.stdout.is_empty() && verify.stderr.is_empty(),
        "{}\n{body}",
        text(&verify)
    );
    // And it does catch what a careless edit would break.
    std::fs::write(
        &unit,
        body.replace("Restart=on-failure", "Restart=on-falure"),
    )
    .unwrap();
    let bad = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&unit)
        .output()
        .unwrap();
    assert!(text(&bad).contains("on-falure"), "{}", text(&bad));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_supervisor_tells_systemd_it_is_ready_pings_its_watchdog_and_says_when_it_stops() {
    let instance = unique_instance();
    let dir = Sup::dir_for(&instance);
    let socket = dir.join("notify.sock");
    let _ = std::fs::remove_file(&socket);
    let systemd = UnixDatagram::bind(&socket).unwrap();
    systemd
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let file = dir.join("set.toml");
    let set = SUPERVISOR.replace("${RUN}", &dir.join("run").display().to_string())
        + &r#"
[[process]]
name = "imu"
cmd = ["STUB", "--name", "imu", "--publish", "imu@10"]
"#
        .replace("STUB", &stub_bin().display().to_string());
    std::fs::write(&file, set).unwrap();
    let mut sup = Sup::run(instance, &file, |c| {
        c.env("NOTIFY_SOCKET", &socket)
            .env("WATCHDOG_USEC", "200000");
    });
    let mut got: Vec<String> = Vec::new();
    let mut buf = [0u8; 512];
    let mut receive_until = |what: &str, got: &mut Vec<String>, f: &dyn Fn(&[String]) -> bool| {
        let end = Instant::now() + Duration::from_secs(30);
        while !f(got) {
            assert!(Instant::now() < end, "no {what}: {got:?}");
            if let Ok(n) = systemd.recv(&mut buf) {
                got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
            }
        }
    };
    let pings = |g: &[String]| g.iter().filter(|m| *m == "WATCHDOG=1").count();
    receive_until("READY and three pings", &mut got, &|g| pings(g) >= 3);
    assert_eq!(got[0], "READY=1");
    // The child inherits none of it: its messages would be ignored, its pings would hide a hung supervisor.
    let imu = sup.wait_for(20, "imu running", all_running)[0].pid;
    let env = std::fs::read(format!("/proc/{imu}/environ")).unwrap();
    assert!(!String::from_utf8_lossy(&env).contains("NOTIFY_SOCKET"));
    assert!(sup.call(ControlKind::Shutdown, "").ok);
    receive_until("STOPPING", &mut got, &|g| {
        g.iter().any(|m| m.starts_with("STOPPING=1\n"))
    });
    assert!(sup.wait_exit(20).success(), "{}", sup.log());
}
