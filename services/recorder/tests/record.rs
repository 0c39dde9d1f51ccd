//! The real gaze-recorder process against known messages on a private instance: what is published is what
//! the MCAP file holds, with viewer-readable schemas, and SIGTERM leaves a complete (indexed) file.

use gaze_common::bus::*;
use gaze_common::msg::*;
use gaze_common::topics::*;
use gaze_recorder::live::{DROPPED, FRAMES, W2W_P50_NS};
use gaze_test_support::{ChildGuard, ScratchInstance};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn unique_instance() -> ScratchInstance {
    ScratchInstance::new("rec").unwrap()
}

fn start_recorder(instance: &Instance, out: &Path, frame_hz: &str) -> ChildGuard {
    let child = Command::new(env!("CARGO_BIN_EXE_gaze-recorder"))
        .args(["--out", out.to_str().unwrap(), "--frame-hz", frame_hz])
        .env(Instance::ENV, instance.name())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start gaze-recorder");
    ChildGuard::new(child)
}

/// The recorder's latest heartbeat that satisfies `ok`, waiting up to `timeout`.
fn recorder_beat(health: &Sub<Health>, timeout: Duration, ok: impl Fn(&Health) -> bool) -> Health {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "no matching heartbeat from the recorder");
        if let Some(h) = health.receive_timeout(left).unwrap()
            && h.name.as_str() == "recorder"
            && ok(&h)
        {
            return h;
        }
    }
}

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gaze-rec-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn records_what_is_published_and_finishes_on_sigterm() {
    let instance = unique_instance();
    let dir = tmp_dir("rec");
    let out = dir.join("run.mcap");
    let bus = Bus::open(&instance, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let imu = bus.publisher(&IMU).unwrap();
    let cmd = bus.publisher(&EYE_COMMAND).unwrap();
    let motor = bus.publisher(&MOTOR_STATE).unwrap();
    let truth = bus.publisher(&TRUTH).unwrap();
    let cam = bus.frame_publisher(Eye::Left, 320 * 240 * 2).unwrap();
    let mut recorder = start_recorder(&instance, &out, "1000");
    // Its first heartbeat comes after every subscriber exists.
    recorder_beat(&health, Duration::from_secs(20), |_| true);
    // A stop and continue (SIGSTOP/SIGCONT, a debugger attaching) must not end it: it records on below.
    // Continued only once the stop has taken effect.
    recorder.suspend(Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(200));
    recorder.signal(libc::SIGCONT);

    let base = 5_000_000_000u64;
    for seq in 1..=20u64 {
        imu.send(ImuSample {
            seq,
            t_ns: base + seq * 16_666_667,
            gyr: [0.01 * seq as f64, 0.0, -1.0],
            ..Default::default()
        })
        .unwrap();
    }
    for seq in 1..=5u64 {
        let mode = if seq < 4 { Mode::Full } else { Mode::VorOnly };
        cmd.send(EyeCommand {
            seq,
            t_ns: base + seq * 1_000,
            mode: mode as u32,
            ..Default::default()
        })
        .unwrap();
        motor
            .send(MotorState {
                seq,
                t_ns: base + seq * 1_000,
                written_ns: base + seq * 1_000 + 150_000,
                command_bytes: 47,
                ..Default::default()
            })
            .unwrap();
    }
    truth
        .send(Truth {
            seq: 1,
            t_ns: base,
            gaze_error: [0.25, 0.5],
            ..Default::default()
        })
        .unwrap();
    let pixels: Vec<u8> = (0..320 * 240 * 2).map(|i| (i % 251) as u8).collect();
    for seq in 1..=3u64 {
        let header = FrameHeader {
            seq,
            t_ns: base + seq * 100_000_000,
            camera: 0,
            width: 320,
            height: 240,
            stride: 640,
            fourcc: FOURCC_YUYV,
            bytes_used: pixels.len() as u32,
            ..Default::default()
        };
        cam.send_with(header, |buf| buf.copy_from_slice(&pixels))
            .unwrap();
        // Frames have a 2-deep subscriber queue: the recorder takes each one before the next is sent.
        recorder_beat(&health, Duration::from_secs(20), |h| {
            h.counter(FRAMES).is_some_and(|n| n >= seq)
        });
    }

    // The live metrics see everything before we stop it.
    let beat = recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(IMU.name) == Some(20)
            && h.counter(MOTOR_STATE.name) == Some(5)
            && h.counter(FRAMES) == Some(3)
    });
    assert_eq!(beat.counter(EYE_COMMAND.name), Some(5));
    assert_eq!(beat.counter(DROPPED), Some(0));
    let p50 = beat.counter(W2W_P50_NS).unwrap();
    assert!((149_000..=151_000).contains(&p50), "p50 {p50}");

    let status = recorder
        .terminate(Duration::from_secs(20))
        .expect("recorder ignored SIGTERM");
    assert!(status.success(), "recorder exit: {status:?}");

    let bytes = std::fs::read(&out).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished file has a summary");
    let by_topic: HashMap<&str, &mcap::Channel> = summary
        .channels
        .values()
        .map(|c| (c.topic.as_str(), c.as_ref()))
        .collect();
    for topic in [
        "/imu",
        "/target",
        "/eye_command",
        "/neck_command",
        "/motor_state",
        "/health",
        "/truth",
        "/camera/left",
        "/camera/right",
    ] {
        let c = by_topic
            .get(topic)
            .unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(c.message_encoding, "json");
        let s = c.schema.as_ref().unwrap();
        assert_eq!(s.encoding, "jsonschema");
        let schema: serde_json::Value = serde_json::from_slice(&s.data).unwrap();
        assert_eq!(schema["type"], "object", "{topic}");
    }
    assert_eq!(
        by_topic["/camera/left"].schema.as_ref().unwrap().name,
        "foxglove.RawImage"
    );
    assert_eq!(
        by_topic["/imu"].schema.as_ref().unwrap().name,
        "gaze.ImuSample"
    );

    let mut counts: HashMap<String, usize> = HashMap::new();
    let mut imu_seen = Vec::new();
    let mut modes = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        match m.channel.topic.as_str() {
            "/imu" => {
                assert_eq!(m.log_time, v["t_ns"].as_u64().unwrap());
                imu_seen.push((v["seq"].as_u64().unwrap(), v["gyr"][0].as_f64().unwrap()));
            }
            "/eye_command" => modes.push(v["mode_name"].as_str().unwrap().to_string()),
            "/motor_state" => assert_eq!(v["wire_to_wire_us"], 150.0),
            "/truth" => assert_eq!(v["gaze_error"][1], 0.5),
            "/camera/left" => {
                use base64::Engine;
                let data = base64::engine::general_purpose::STANDARD
                    .decode(v["data"].as_str().unwrap())
                    .unwrap();
                assert_eq!(data, pixels);
                assert_eq!(v["encoding"], "yuyv");
                assert_eq!(v["step"], 640);
            }
            _ => {}
        }
    }
    assert_eq!(counts["/imu"], 20);
    assert_eq!(counts["/eye_command"], 5);
    assert_eq!(counts["/motor_state"], 5);
    assert_eq!(counts["/truth"], 1);
    assert_eq!(counts["/camera/left"], 3);
    assert!(counts["/health"] >= 2, "the recorder's own heartbeats");
    assert_eq!(imu_seen[6], (7, 0.07));
    assert_eq!(modes, ["full", "full", "full", "vor-only", "vor-only"]);
    drop((imu, cmd, motor, truth, cam, health, bus));
    let left = leftover_resources(&instance);
    assert!(left.is_empty(), "iceoryx2 resources left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
