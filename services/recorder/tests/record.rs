//! The real gaze-recorder process against known messages on a private instance: what is published is what
//! the MCAP file holds, with viewer-readable schemas, and SIGTERM leaves a complete (indexed) file; what a
//! stopped recorder misses is counted, in its heartbeat and in the file; a kill -9 keeps what was flushed,
//! and the restarted recorder writes a new file beside it; the file holds what the live view shows, in
//! Foxglove's schemas under the view's topics.

use foxglove::Decode;
use foxglove::messages::{FrameTransforms, ImageAnnotations, RawImage};
use gaze_common::bus::*;
use gaze_common::clock::now_ns;
use gaze_common::msg::*;
use gaze_common::topics::*;
use gaze_recorder::live::{DROPPED, FLUSHED_NS, FRAMES, SEQ_GAPS, W2W_P50_NS};
use gaze_recorder::loss;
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

fn start_recorder_with(instance: &Instance, args: &[&str]) -> ChildGuard {
    let child = Command::new(env!("CARGO_BIN_EXE_gaze-recorder"))
        .args(args)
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
            ..FrameHeader::yuyv(320, 240)
        };
        cam.send_with(header, |buf| buf.copy_from_slice(&pixels))
            .unwrap();
        // Frames have a 2-deep subscriber queue: the recorder takes each one before the next is sent (one
        // sent over it would be lost, and counted: `a_stopped_recorder_counts_what_it_missed`).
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
    assert_eq!(beat.counter(SEQ_GAPS), Some(0));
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
    let camera = by_topic["/camera/left"];
    let schema = camera.schema.as_ref().unwrap();
    assert_eq!(
        (
            camera.message_encoding.as_str(),
            schema.name.as_str(),
            schema.encoding.as_str()
        ),
        ("protobuf", "foxglove.RawImage", "protobuf")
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
        if m.channel.message_encoding != "json" {
            if m.channel.topic == "/camera/left" {
                let img = RawImage::decode(&m.data[..]).unwrap();
                assert_eq!(&img.data[..], &pixels[..]);
                assert_eq!((img.encoding.as_str(), img.step), ("yuyv", 640));
                assert_eq!(img.timestamp.unwrap().total_nanos(), m.log_time);
            }
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        match m.channel.topic.as_str() {
            "/imu" => {
                assert_eq!(m.log_time, v["t_ns"].as_u64().unwrap());
                imu_seen.push((v["seq"].as_u64().unwrap(), v["gyr"][0].as_f64().unwrap()));
            }
            "/eye_command" => modes.push(v["mode_name"].as_str().unwrap().to_string()),
            "/motor_state" => assert_eq!(v["wire_to_wire_us"], 150.0),
            "/truth" => assert_eq!(v["gaze_error"][1], 0.5),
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

/// The last loss record of a recording, by `<topic>/<count>`.
fn loss_record(bytes: &[u8]) -> std::collections::BTreeMap<String, String> {
    let summary = mcap::Summary::read(bytes)
        .unwrap()
        .expect("a finished file has a summary");
    let index = summary
        .metadata_indexes
        .iter()
        .rfind(|i| i.name == loss::METADATA_NAME)
        .expect("a loss record");
    mcap::read::metadata(bytes, index).unwrap().metadata
}

fn imu_sample(seq: u64) -> ImuSample {
    ImuSample {
        seq,
        t_ns: now_ns(),
        ..Default::default()
    }
}

/// A recorder held stopped (SIGSTOP) while more is published than its subscriber buffers hold: the
/// overwritten samples are counted as seq gaps, exactly, in its heartbeat and in the file, and it records
/// on after SIGCONT.
#[test]
fn a_stopped_recorder_counts_what_it_missed() {
    let instance = unique_instance();
    let dir = tmp_dir("stop");
    let out = dir.join("run.mcap");
    let bus = Bus::open(&instance, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let imu = bus.publisher(&IMU).unwrap();
    let cam = bus.frame_publisher(Eye::Left, 64).unwrap();
    let frame = |seq: u64| {
        let header = FrameHeader {
            seq,
            t_ns: now_ns(),
            ..FrameHeader::yuyv(8, 4)
        };
        cam.send_with(header, |buf| buf.fill(seq as u8)).unwrap();
    };
    let mut recorder = start_recorder(&instance, &out, "1000");
    recorder_beat(&health, Duration::from_secs(20), |_| true);
    // One of each taken, so that the recorder knows where each stream is.
    imu.send(imu_sample(1)).unwrap();
    frame(1);
    recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(IMU.name) == Some(1) && h.counter(FRAMES) == Some(1)
    });

    // Stopped: 40 samples into a 32-deep buffer, 3 frames into a 2-deep one.
    recorder.suspend(Duration::from_secs(20));
    let imu_buffer = IMU.qos.subscriber_buffer as u64;
    let frame_buffer = CAMERA[0].qos.subscriber_buffer as u64;
    for seq in 2..=41 {
        imu.send(imu_sample(seq)).unwrap();
    }
    for seq in 2..=4 {
        frame(seq);
    }
    recorder.signal(libc::SIGCONT);
    let lost_imu = 40 - imu_buffer;
    let lost_frames = 3 - frame_buffer;
    let beat = recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(IMU.name) == Some(1 + imu_buffer) && h.counter(FRAMES) == Some(1 + frame_buffer)
    });
    assert_eq!(beat.counter(SEQ_GAPS), Some(lost_imu + lost_frames));
    assert_eq!(beat.counter(DROPPED), Some(0));
    // It records on: the next sample continues the stream without a gap.
    imu.send(imu_sample(42)).unwrap();
    recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(IMU.name) == Some(2 + imu_buffer)
    });
    let status = recorder
        .terminate(Duration::from_secs(20))
        .expect("recorder ignored SIGTERM");
    assert!(status.success(), "recorder exit: {status:?}");

    let bytes = std::fs::read(&out).unwrap();
    let l = loss_record(&bytes);
    assert_eq!(l["/imu/seq_gaps"], lost_imu.to_string());
    assert_eq!(l["/camera/left/seq_gaps"], lost_frames.to_string());
    assert_eq!(l["/imu/queue_dropped"], "0");
    let mut seqs = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/imu" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            seqs.push(v["seq"].as_u64().unwrap());
        }
    }
    let first_kept = 42 - imu_buffer;
    let expected: Vec<u64> = std::iter::once(1).chain(first_kept..=42).collect();
    assert_eq!(
        seqs, expected,
        "the newest samples were kept, the oldest overwritten"
    );
    drop((imu, cam, health, bus));
    let _ = std::fs::remove_dir_all(&dir);
}

/// kill -9 of a recorder whose heartbeat says it flushed everything published: the file it leaves holds
/// all of it; the recorder started again on the same `--out` writes a new file and leaves that one as it
/// was; the report on the directory reads both as one run.
#[test]
fn a_killed_recorder_keeps_what_it_flushed_and_its_restart_writes_a_new_file() {
    let instance = unique_instance();
    let dir = tmp_dir("kill");
    let out = dir.join("run.mcap");
    let out_arg = out.to_str().unwrap();
    let bus = Bus::open(&instance, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let imu = bus.publisher(&IMU).unwrap();
    let args = ["--out", out_arg, "--frame-hz", "0", "--flush-ms", "200"];
    let mut first = start_recorder_with(&instance, &args);
    recorder_beat(&health, Duration::from_secs(20), |_| true);
    for seq in 1..=20 {
        imu.send(imu_sample(seq)).unwrap();
    }
    // Its heartbeat after the last sample was taken; once a record that new is flushed, so are the samples
    // (the writer takes records in order, and nothing else publishes here).
    let taken = recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(IMU.name) == Some(20)
    });
    recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(FLUSHED_NS).is_some_and(|f| f >= taken.t_ns)
    });
    first.signal(libc::SIGKILL);
    first
        .wait_timeout(Duration::from_secs(20))
        .expect("kill -9");
    let killed = std::fs::read(&out).unwrap();

    let mut second = start_recorder_with(&instance, &args);
    let new_pid = second.id();
    recorder_beat(&health, Duration::from_secs(20), |h| h.pid == new_pid);
    for seq in 21..=30 {
        imu.send(imu_sample(seq)).unwrap();
    }
    // Handed the topic's history first (sample 20, which the report does not count twice), then the ten.
    recorder_beat(&health, Duration::from_secs(20), |h| {
        h.pid == new_pid && h.counter(IMU.name) == Some(11)
    });
    let status = second
        .terminate(Duration::from_secs(20))
        .expect("recorder ignored SIGTERM");
    assert!(status.success(), "recorder exit: {status:?}");
    assert_eq!(
        std::fs::read(&out).unwrap(),
        killed,
        "the restart left the killed recorder's file as it was"
    );
    assert!(dir.join("run-1.mcap").exists());

    let report = dir.join("report");
    let status = Command::new(env!("CARGO_BIN_EXE_gaze-recorder"))
        .args([
            "report",
            dir.to_str().unwrap(),
            "--out",
            report.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(report.join("metrics.json")).unwrap()).unwrap();
    let files = m["files"].as_array().unwrap();
    assert_eq!(files.len(), 2, "{files:?}");
    assert_eq!(files[0]["path"], out_arg);
    assert_eq!(
        files[0]["finished"], false,
        "a killed recorder writes no summary"
    );
    assert_eq!(files[1]["finished"], true);
    assert_eq!(files[0]["run"], files[1]["run"], "one parent, one run");
    assert_eq!(
        m["channels"]["/imu"]["count"], 30,
        "every sample, none twice"
    );
    assert!(
        m["restarts"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["name"] == "recorder"),
        "{}",
        m["restarts"]
    );
    drop((imu, health, bus));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A short run recorded with the view's config: the file has the live view's Foxglove topics, each message
/// decodable in its schema and derived from what was published: the image, the observation's annotations on
/// it, the transforms from the encoder angles, and the derived JSON metrics.
#[test]
fn the_recording_has_the_live_views_foxglove_topics() {
    let instance = unique_instance();
    let dir = tmp_dir("foxglove");
    let out = dir.join("run.mcap");
    let bus = Bus::open(&instance, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let target = bus.publisher(&TARGET).unwrap();
    let cmd = bus.publisher(&EYE_COMMAND).unwrap();
    let motor = bus.publisher(&MOTOR_STATE).unwrap();
    let truth = bus.publisher(&TRUTH).unwrap();
    let cam = bus.frame_publisher(Eye::Left, 32 * 24 * 2).unwrap();
    let view_config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/view.toml");
    let args = [
        "--out",
        out.to_str().unwrap(),
        "--frame-hz",
        "1000",
        "--view-config",
        view_config,
    ];
    let mut recorder = start_recorder_with(&instance, &args);
    recorder_beat(&health, Duration::from_secs(20), |_| true);

    let base = 7_000_000_000u64;
    let header = FrameHeader {
        seq: 1,
        t_ns: base,
        ..FrameHeader::yuyv(32, 24)
    };
    cam.send_with(header, |buf| buf.fill(77)).unwrap();
    // The frame first: an observation is annotated on the size of its camera's last frame.
    recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(FRAMES) == Some(1)
    });
    target
        .send(TargetObs {
            seq: 1,
            t_ns: base,
            camera: 0,
            tracker_id: 1,
            found: true,
            pixel: [20.5, 5.5],
            confidence: 0.8,
            ..Default::default()
        })
        .unwrap();
    cmd.send(EyeCommand {
        seq: 1,
        t_ns: base + 1_000,
        mode: Mode::VorOnly as u32,
        ..Default::default()
    })
    .unwrap();
    let mut state = MotorState {
        seq: 1,
        t_ns: base + 2_000,
        written_ns: base + 3_000,
        ..Default::default()
    };
    // The left eye yawed 0.25 rad, read at base + 2.5 ms.
    state.joints[EYE_JOINT_BASE[0]] = JointState {
        angle: 0.25,
        read_ns: base + 2_500,
        ..Default::default()
    };
    motor.send(state).unwrap();
    truth
        .send(Truth {
            seq: 1,
            t_ns: base + 4_000,
            gaze_error: [0.01, 0.02],
            ..Default::default()
        })
        .unwrap();
    recorder_beat(&health, Duration::from_secs(20), |h| {
        h.counter(TARGET.name) == Some(1)
            && h.counter(EYE_COMMAND.name) == Some(1)
            && h.counter(MOTOR_STATE.name) == Some(1)
            && h.counter(TRUTH.name) == Some(1)
    });
    let status = recorder
        .terminate(Duration::from_secs(20))
        .expect("recorder ignored SIGTERM");
    assert!(status.success(), "recorder exit: {status:?}");

    let bytes = std::fs::read(&out).unwrap();
    // Every topic of the presentation is a channel, in its encoding and schema.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    for t in gaze_present::Topic::ALL {
        let c = summary
            .channels
            .values()
            .find(|c| c.topic == t.name())
            .unwrap_or_else(|| panic!("no channel {}", t.name()));
        let (encoding, schema) = t.encoding();
        assert_eq!(c.message_encoding, encoding, "{}", t.name());
        assert_eq!(
            c.schema.as_ref().map(|s| s.name.clone()),
            schema.map(|s| s.name),
            "{}",
            t.name()
        );
    }
    let mut by_topic: HashMap<String, Vec<(u64, Vec<u8>)>> = HashMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        by_topic
            .entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.data.into_owned()));
    }
    let one = |topic: &str| {
        let m = by_topic.get(topic).unwrap_or_else(|| panic!("no {topic}"));
        assert_eq!(m.len(), 1, "{topic}");
        m[0].clone()
    };

    let (t, data) = one("/camera/left");
    let img = RawImage::decode(&data[..]).unwrap();
    assert_eq!((t, img.width, img.height), (base, 32, 24));
    assert!(img.data.iter().all(|&b| b == 77));

    let (t, data) = one("/camera/left/annotations");
    let a = ImageAnnotations::decode(&data[..]).unwrap();
    assert_eq!(t, base);
    assert_eq!(a.timestamp.unwrap().total_nanos(), base);
    let circle = a.circles[0].position.unwrap();
    assert_eq!(
        (circle.x, circle.y),
        (21.0, 6.0),
        "the estimate, half a pixel on"
    );
    // The image centre's cross, on the 32×24 frame.
    let cross = &a.points[0].points;
    assert_eq!((cross[0].x + cross[1].x) / 2.0, 16.0);
    assert_eq!((cross[2].y + cross[3].y) / 2.0, 12.0);

    let (t, data) = one("/tf");
    let tf = FrameTransforms::decode(&data[..]).unwrap().transforms;
    assert_eq!(t, base + 2_500, "the time the angles were read");
    let children: Vec<_> = tf.iter().map(|t| t.child_frame_id.as_str()).collect();
    assert_eq!(children, ["head", "eye_left", "eye_right"]);
    // The left eye's yaw (zyx in config/view.toml) is a turn about z by 0.25 rad: w = cos(θ/2), z = sin(θ/2).
    let q = tf[1].rotation.unwrap();
    assert!((q.w - 0.125f64.cos()).abs() < 1e-12 && (q.z - 0.125f64.sin()).abs() < 1e-12);
    assert_eq!(
        tf[1].translation.map(|v| (v.x, v.y, v.z)),
        Some((0.05, 0.035, -0.04)),
        "config/view.toml's left eye offset"
    );

    let json = |data: &[u8]| serde_json::from_slice::<serde_json::Value>(data).unwrap();
    let (t, data) = one("/gaze/error");
    let e = json(&data);
    assert_eq!(t, base + 4_000);
    assert!((e["worse_eye_deg"].as_f64().unwrap() - 0.02f64.to_degrees()).abs() < 1e-9);
    // The mode at its change, then with the summaries (the recording's first and later times).
    let modes = &by_topic["/gaze/mode"];
    assert!(
        modes
            .iter()
            .any(|(_, m)| json(m)["mode_name"] == "vor-only"),
        "{:?}",
        modes.len()
    );
    let health_tables = &by_topic["/gaze/health"];
    let last = json(&health_tables.last().unwrap().1);
    assert!(
        last["processes"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["name"] == "recorder"),
        "{last}"
    );
    drop((target, cmd, motor, truth, cam, health, bus));
    let _ = std::fs::remove_dir_all(&dir);
}
