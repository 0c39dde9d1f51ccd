//! Two real gaze-bridge processes over zenoh on loopback, between two instances of this machine (the
//! robot's and a tracker host's), as config/bridge.toml's `tracker-link` and `tracker-host` run them: frames
//! and motor state cross one way byte for byte, observations the other way as the robot's tracker's; a killed
//! peer costs the robot's bridge drops, which it counts, and it is back by itself when the peer is.
//! Nothing here depends on the machine's speed: every wait is for a condition, with a wide limit.

use gaze_common::bus::{Bus, Instance, leftover_resources};
use gaze_common::msg::*;
use gaze_common::topics::{HEALTH, MOTOR_STATE, TARGET};
use gaze_test_support::live_set::wait_for;
use gaze_test_support::{ChildGuard, ScratchInstance, spawn_logged};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/bridge.toml")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn bridge(inst: &Instance, args: &[&str], log: &Path) -> ChildGuard {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_gaze-bridge"));
    cmd.arg("--config").arg(config()).args(args);
    spawn_logged(cmd, inst, log)
}

const W: u32 = 64;
const H: u32 = 48;

fn frame(seq: u64) -> (FrameHeader, Vec<u8>) {
    let pixels: Vec<u8> = (0..2 * W * H).map(|i| (i as u64 * 7 + seq) as u8).collect();
    let h = FrameHeader {
        seq,
        t_ns: 1_000_000 * seq,
        ..FrameHeader::yuyv(W, H)
    };
    (h, pixels)
}

/// The latest heartbeat of `name` on `health`.
fn counter(
    health: &gaze_common::bus::Sub<Health>,
    name: &str,
    key: &str,
    latest: &mut Option<Health>,
) -> Option<u64> {
    health
        .drain(|h| {
            if h.name.as_str() == name {
                *latest = Some(h);
            }
        })
        .unwrap();
    latest.and_then(|h| h.counter(key))
}

#[test]
fn frames_and_motor_state_cross_observations_come_back_as_the_robots_tracker_and_a_lost_peer_is_found_again()
 {
    let robot = ScratchInstance::new("brr").unwrap();
    let host = ScratchInstance::new("brh").unwrap();
    let port = free_port().to_string();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = std::env::temp_dir();
    let host_args = [
        "--bridge",
        "tracker-host",
        "--listen",
        &endpoint,
        "--peer-instance",
        robot.name(),
    ];
    let host_log = dir.join(format!("{}.log", host.name()));
    let robot_log = dir.join(format!("{}.log", robot.name()));
    {
        let rb = Bus::open(&robot, "test-robot").unwrap();
        let hb = Bus::open(&host, "test-host").unwrap();
        let frames_out = rb.frame_publisher(Eye::Left, (2 * W * H) as usize).unwrap();
        let motor_out = rb.publisher(&MOTOR_STATE).unwrap();
        let obs_in = rb.subscriber(&TARGET).unwrap();
        let health = rb.subscriber(&HEALTH).unwrap();
        let frames_in = hb.frame_subscriber(Eye::Left).unwrap();
        let motor_in = hb.subscriber(&MOTOR_STATE).unwrap();
        let obs_out = hb.publisher(&TARGET).unwrap();

        let mut host_bridge = bridge(&host, &host_args, &host_log);
        let robot_args = [
            "--bridge",
            "tracker-link",
            "--connect",
            &endpoint,
            "--peer-instance",
            host.name(),
            "--tracker-id",
            "5",
        ];
        let mut robot_bridge = bridge(&robot, &robot_args, &robot_log);

        // Frames: sent until one arrives (the first ones cross before the peer subscribes and are dropped),
        // then each arrives as it was sent.
        let mut seq = 0;
        let send_frames_until = |seq: &mut u64, limit: Duration| {
            let start = Instant::now();
            let mut got = None;
            while got.is_none() {
                assert!(start.elapsed() < limit, "no frame crossed within {limit:?}");
                *seq += 1;
                let (h, px) = frame(*seq);
                frames_out.send_slice(h, &px).unwrap();
                std::thread::sleep(Duration::from_millis(30));
                frames_in
                    .drain(|h, px| got = Some((*h, px.to_vec())))
                    .unwrap();
            }
            got.unwrap()
        };
        let (h, px) = send_frames_until(&mut seq, Duration::from_secs(30));
        assert_eq!(
            (h, px),
            frame(h.seq),
            "a frame crosses byte for byte with its header"
        );

        let m = MotorState {
            seq: 11,
            t_ns: 22,
            ..Default::default()
        };
        wait_for("motor state on the host", Duration::from_secs(30), || {
            motor_out.send(m).unwrap();
            std::thread::sleep(Duration::from_millis(20));
            let mut seen = false;
            motor_in.drain(|x| seen |= x == m).unwrap();
            seen
        });

        let o = TargetObs {
            seq: 3,
            t_ns: h.t_ns,
            frame_seq: h.seq,
            tracker_id: 1,
            found: true,
            pixel: [12.5, 7.25],
            ..Default::default()
        };
        let mut back = None;
        wait_for(
            "an observation back on the robot",
            Duration::from_secs(30),
            || {
                obs_out.send(o).unwrap();
                std::thread::sleep(Duration::from_millis(20));
                obs_in.drain(|x| back = Some(x)).unwrap();
                back.is_some()
            },
        );
        let back = back.unwrap();
        assert_eq!(back.tracker_id, 5, "published as the robot's tracker");
        assert_eq!(
            (back.seq, back.t_ns, back.frame_seq, back.pixel),
            (o.seq, o.t_ns, o.frame_seq, o.pixel)
        );

        // The robot's bridge counts what it sent and what it took in, and has its peer. (Its heartbeats go
        // on their own period: the first after the observation came back is waited for.)
        let name = "bridge-tracker-link";
        let mut latest = None;
        wait_for(
            "the robot bridge's heartbeat with a peer, a frame sent and an observation in",
            Duration::from_secs(10),
            || {
                counter(&health, name, "peers", &mut latest) == Some(1)
                    && latest.and_then(|h| h.counter("out camera/left sent")) >= Some(1)
                    && latest.and_then(|h| h.counter("in target bytes")) >= Some(1)
            },
        );
        assert_eq!(latest.unwrap().state, ProcState::Running as u32);

        // The peer stalls (stopped: its socket stays open and it sends nothing): zenoh calls it gone after the
        // lease (no closed link says so), the robot's frames are then dropped and counted, and once the peer
        // runs again the robot's bridge finds it again by itself.
        // Frames go on coming off the bus until the robot's bridge says no one takes them: degraded, no
        // peer, and more frames dropped than before.
        let degraded = |what: &str, seq: &mut u64, latest: &mut Option<Health>| {
            let before = counter(&health, name, "out camera/left dropped", latest).unwrap();
            wait_for(what, Duration::from_secs(20), || {
                *seq += 1;
                let (h, px) = frame(*seq);
                frames_out.send_slice(h, &px).unwrap();
                std::thread::sleep(Duration::from_millis(30));
                counter(&health, name, "peers", latest) == Some(0)
                    && latest.unwrap().state == ProcState::Degraded as u32
                    && counter(&health, name, "out camera/left dropped", latest).unwrap() > before
            });
        };
        host_bridge.suspend(Duration::from_secs(10));
        degraded(
            "the robot bridge degraded with a stalled peer",
            &mut seq,
            &mut latest,
        );
        // Frames cross again, and the heartbeat has the peer back.
        let found_again = |what: &str, seq: &mut u64, latest: &mut Option<Health>| {
            send_frames_until(seq, Duration::from_secs(30));
            wait_for(what, Duration::from_secs(10), || {
                counter(&health, name, "peers", latest) == Some(1)
            });
        };
        host_bridge.signal(libc::SIGCONT);
        found_again("the stalled peer again", &mut seq, &mut latest);

        // The peer dies: frames still come off the bus, and are dropped and counted; the bridge stays up and
        // heartbeats, degraded once zenoh calls the peer gone.
        assert_eq!(
            host_bridge
                .terminate(Duration::from_secs(10))
                .map(|s| s.success()),
            Some(true)
        );
        degraded(
            "the robot bridge degraded with no peer",
            &mut seq,
            &mut latest,
        );
        assert!(
            robot_bridge.try_wait().unwrap().is_none(),
            "the robot's bridge runs on"
        );

        // A new peer at the same address: the robot's bridge connects again by itself.
        let _host_bridge = bridge(&host, &host_args, &host_log);
        found_again("a peer again", &mut seq, &mut latest);
        assert_eq!(
            robot_bridge
                .terminate(Duration::from_secs(10))
                .map(|s| s.success()),
            Some(true)
        );
    }
    for inst in [&robot, &host] {
        let left = leftover_resources(inst);
        assert!(left.is_empty(), "{left:?}");
    }
}

#[test]
fn a_bad_key_or_endpoint_stops_the_bridge_naming_the_file_and_the_key() {
    let inst = ScratchInstance::new("brc").unwrap();
    let dir = std::env::temp_dir().join(inst.name());
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(config())
        .unwrap()
        .replace("lease_ms = 2000", "lease_ms = 2000\nleas_ms = 1");
    let file = dir.join("bridge.toml");
    std::fs::write(&file, text).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gaze-bridge"))
        .args(["--bridge", "telemetry", "--config"])
        .arg(&file)
        .env(Instance::ENV, inst.name())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("bridge.toml") && err.contains("leas_ms"),
        "{err}"
    );

    let out = Command::new(env!("CARGO_BIN_EXE_gaze-bridge"))
        .args([
            "--bridge",
            "telemetry",
            "--connect",
            "tcp/robot.local:7447",
            "--config",
        ])
        .arg(config())
        .env(Instance::ENV, inst.name())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("connect[0]") && err.contains("tcp/<ip>:<port>"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
