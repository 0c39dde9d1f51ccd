//! `gaze-recorder report` on small recordings made with the recorder's own writer: metrics.json says what
//! the recordings hold (latency, modes, restarts, gaze error, rates, what each file covers, what was lost)
//! and the PNG plots are written.

use gaze_common::geometry::{rx, to_wxyz};
use gaze_common::health::Heartbeat;
use gaze_common::msg::*;
use gaze_recorder::channel::{Channel, Record};
use gaze_recorder::writer::{Durability, McapSink, RUN, START_NS, Shared, run};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const T0: u64 = 1_000_000_000_000;
const MS: u64 = 1_000_000;

/// 4 s at 60 Hz: head rolling ±10° at 0.5 Hz, the eyes counter-rolling with 10 % residual; a mode change to
/// VOR-only at 2 s and back at 3 s; the tracker restarted at 2.5 s; commands at 150 µs, one at 900 µs.
fn make_recording(path: &Path) {
    let (sink, _) = McapSink::create(path, &BTreeMap::new(), None).unwrap();
    let (tx, rx_) = std::sync::mpsc::sync_channel(100_000);
    let writer = std::thread::spawn(move || {
        run(sink, rx_, Durability::default(), &Shared::default()).unwrap()
    });
    let mut tracker_a = Heartbeat::new("tracker");
    for i in 0..240u64 {
        let t = T0 + i * 16_666_667;
        let t_s = i as f64 / 60.0;
        let head = (10f64.to_radians()) * (std::f64::consts::PI * t_s).sin();
        let eye_space = 0.1 * head;
        let q_head = to_wxyz(&rx(head));
        let q_eye = to_wxyz(&rx(eye_space));
        tx.send(Record::Truth(Truth {
            seq: i,
            t_ns: t,
            sim_time_s: t_s,
            head_quat: q_head,
            eye_quat: [q_eye, q_eye],
            // Gimbal order yaw, pitch, roll.
            eye_in_head: [[0.0, 0.0, eye_space - head]; 2],
            gaze_error: [eye_space.abs(), 2.0 * eye_space.abs()],
            gaze_error_ypr: [[0.0, 0.0, eye_space], [0.0, 0.0, 2.0 * eye_space]],
            retinal_slip_px_s: [40.0, 20.0],
            ..Default::default()
        }))
        .unwrap();
        let mode = if (120..180).contains(&i) {
            Mode::VorOnly
        } else {
            Mode::Full
        };
        tx.send(Record::EyeCommand(EyeCommand {
            seq: i,
            t_ns: t,
            mode: mode as u32,
            ..Default::default()
        }))
        .unwrap();
        let w2w = if i == 100 { 900_000 } else { 150_000 };
        tx.send(Record::MotorState(MotorState {
            seq: i,
            t_ns: t,
            written_ns: t + w2w,
            command_bytes: 47,
            outcome: motor_outcome::EXECUTED,
            ..Default::default()
        }))
        .unwrap();
        if i % 6 == 0 {
            let mut h = tracker_a.beat(ProcState::Running, 0, &[]);
            h.t_ns = t;
            if i >= 150 {
                h.pid += 1000; // the restarted tracker
            }
            tx.send(Record::Health(h)).unwrap();
        }
    }
    // A held command is counted, but is not a latency.
    tx.send(Record::MotorState(MotorState {
        seq: 999,
        t_ns: T0 + 3_990 * MS,
        written_ns: T0 + 3_990 * MS + 50_000_000,
        outcome: motor_outcome::STALE_HELD,
        ..Default::default()
    }))
    .unwrap();
    drop(tx);
    writer.join().unwrap();
}

fn is_png(path: &Path) -> bool {
    let bytes = std::fs::read(path).unwrap_or_default();
    bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

#[test]
fn report_writes_metrics_and_plots() {
    let dir = std::env::temp_dir().join(format!("gaze-report-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mcap = dir.join("run.mcap");
    make_recording(&mcap);
    let out = dir.join("report");
    let status = Command::new(env!("CARGO_BIN_EXE_gaze-recorder"))
        .args([
            "report",
            mcap.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--freq", "0.5", "--axis", "roll"])
        .args(["--baseline-rms-deg", "7.0710678", "--focal-px", "400"])
        .status()
        .unwrap();
    assert!(status.success());

    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let w = &m["wire_to_wire_us"];
    assert_eq!(w["count"], 240, "the held command is not a latency");
    assert!((w["p50"].as_f64().unwrap() - 150.0).abs() < 1.0, "{w}");
    assert!((w["max"].as_f64().unwrap() - 900.0).abs() < 2.0, "{w}");
    assert_eq!(m["motor_outcomes"]["stale_held"], 1);
    assert_eq!(m["motor_outcomes"]["executed"], 240);

    let modes: Vec<&str> = m["mode_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["to"].as_str().unwrap())
        .collect();
    assert_eq!(modes, ["full", "vor-only", "full"]);
    let vor_at = m["mode_changes"][1]["t_s"].as_f64().unwrap();
    assert!((vor_at - 2.0).abs() < 0.02, "{vor_at}");
    assert!((m["time_in_mode_s"]["vor-only"].as_f64().unwrap() - 1.0).abs() < 0.02);

    let restarts = m["restarts"].as_array().unwrap();
    assert_eq!(restarts.len(), 1);
    assert_eq!(restarts[0]["name"], "tracker");
    assert!((restarts[0]["t_s"].as_f64().unwrap() - 2.5).abs() < 0.02);

    let rate = m["channels"]["/truth"]["rate_hz"].as_f64().unwrap();
    assert!((rate - 60.0).abs() < 0.1, "{rate}");
    // Gaze error: 10 % of a 10° sine → RMS 1°/√2 (left), twice that (right).
    let rms_l = m["gaze_error_deg"]["left"]["rms"].as_f64().unwrap();
    let rms_r = m["gaze_error_deg"]["right"]["rms"].as_f64().unwrap();
    assert!((rms_l - 1.0 / 2f64.sqrt()).abs() < 0.02, "{rms_l}");
    assert!((rms_r / rms_l - 2.0).abs() < 1e-6);
    // gaze_eval::metrics on the recorded truth: the worse (right) eye's RMS, over the 10° RMS/√2 baseline.
    let s = &m["stabilization"];
    let residual = s["residual_rms_deg"].as_f64().unwrap();
    assert!((residual - 2f64.sqrt()).abs() < 0.03, "{s}");
    assert!(
        (s["residual_ratio"].as_f64().unwrap() - 0.2).abs() < 0.005,
        "{s}"
    );
    assert!(s["gain"].as_f64().is_some(), "{s}");
    // The worse eye's slip, 40 px/s, through 400 px per radian.
    let slip = s["retinal_slip_rms_deg_s"].as_f64().unwrap();
    assert!((slip - 0.1f64.to_degrees()).abs() < 1e-9, "{s}");
    assert_eq!(s["retinal_slip_p99_deg_s"].as_f64(), Some(slip));

    for png in ["timeseries.png", "gaze_error.png", "latency.png"] {
        assert!(is_png(&out.join(png)), "{png} missing or empty");
        assert!(m["plots"].as_array().unwrap().iter().any(|p| p == png));
    }
    assert_eq!(m["files"].as_array().unwrap().len(), 1);
    assert_eq!(m["files"][0]["finished"], true);
    assert_eq!(
        m["loss_total"]["seq_gaps"], 0,
        "a finished file says it lost nothing"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_recording_cut_short_is_reported_up_to_the_cut() {
    let dir = std::env::temp_dir().join(format!("gaze-report-cut-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mcap = dir.join("run.mcap");
    make_recording(&mcap);
    let bytes = std::fs::read(&mcap).unwrap();
    std::fs::write(&mcap, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let m = gaze_recorder::report::write_report(&[mcap], &dir, &Default::default()).unwrap();
    assert!(m.files[0].cut.is_some() && !m.files[0].finished);
    let truth = m.channels["/truth"].count;
    assert!(truth > 0 && truth < 240, "{truth}");
    let s = m.stabilization.as_ref().unwrap();
    assert!(
        s["retinal_slip_rms_deg_s"].is_null(),
        "no focal length given: px/s only: {s}"
    );
    assert!(dir.join("timeseries.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_on_a_file_that_is_not_mcap_fails_clearly() {
    let dir = std::env::temp_dir().join(format!("gaze-report-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_gaze-recorder"))
        .args(["report", bad.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.mcap") && err.contains("MCAP"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// One file of a run: `n` truth samples at 60 Hz from `from_ns`, with `gaps` skipped IMU seqs recorded;
/// finished by the writer, or `killed` (no flush after the samples, no summary: as a kill -9 leaves it,
/// once it has flushed its first half).
fn run_file(path: &Path, start_ns: u64, from_ns: u64, n: u64, gaps: u64, killed: bool) {
    let meta = BTreeMap::from([
        (RUN.to_string(), "boot/1/2".to_string()),
        (START_NS.to_string(), start_ns.to_string()),
    ]);
    let (mut sink, at) = McapSink::create(path, &meta, None).unwrap();
    assert_eq!(at, path);
    let shared = Shared::default();
    shared.loss.add_gaps(Channel::Imu, gaps);
    let truth = |i: u64| {
        Record::Truth(Truth {
            seq: i,
            t_ns: from_ns + i * 16_666_667,
            ..Default::default()
        })
    };
    for i in 0..n / 2 {
        sink.write(&truth(i)).unwrap();
    }
    sink.flush(&shared.loss.snapshot()).unwrap();
    for i in n / 2..n {
        sink.write(&truth(i)).unwrap();
    }
    if killed {
        std::mem::forget(sink);
    } else {
        sink.finish(&shared.loss.snapshot()).unwrap();
    }
}

#[test]
fn a_run_of_a_killed_and_a_restarted_recording_is_reported_as_one() {
    let dir = std::env::temp_dir().join(format!("gaze-report-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // 10 s recorded, killed; the restarted recorder's file from 11 s on, for 5 s.
    run_file(&dir.join("run.mcap"), T0, T0, 600, 28, true);
    run_file(
        &dir.join("run-1.mcap"),
        T0 + 11_000 * MS,
        T0 + 11_000 * MS,
        300,
        3,
        false,
    );
    let out = dir.join("report");
    let status = Command::new(env!("CARGO_BIN_EXE_gaze-recorder"))
        .args([
            "report",
            dir.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .status()
        .unwrap();
    assert!(status.success());
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let files = m["files"].as_array().unwrap();
    let names: Vec<PathBuf> = files
        .iter()
        .map(|f| PathBuf::from(f["path"].as_str().unwrap()))
        .collect();
    assert_eq!(names, [dir.join("run.mcap"), dir.join("run-1.mcap")]);
    assert_eq!(files[0]["finished"], false);
    assert!(files[0]["cut"].is_string());
    assert_eq!(files[1]["finished"], true);
    // The killed file gives at least what it flushed; each file's last loss counts add up.
    assert!(files[0]["messages"].as_u64().unwrap() >= 300);
    assert_eq!(files[0]["loss"]["/imu"]["seq_gaps"], 28);
    assert_eq!(m["loss"]["/imu"]["seq_gaps"], 31);
    assert_eq!(m["loss_total"]["seq_gaps"], 31);
    assert_eq!(m["loss_total"]["queue_dropped"], 0);
    assert_eq!(m["channels"]["/truth"]["count"].as_u64(), {
        let counted: u64 = files.iter().map(|f| f["messages"].as_u64().unwrap()).sum();
        Some(counted)
    });
    let d = m["duration_s"].as_f64().unwrap();
    assert!((d - (11.0 + 299.0 / 60.0)).abs() < 0.01, "{d}");
    let _ = std::fs::remove_dir_all(&dir);
}
