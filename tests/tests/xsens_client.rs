//! gaze-emu-xsens against a client no part of gaze wrote: `tests/clients/xsens_mt.py`, Python 3 with its
//! standard library only, written from the MT manual's description of the protocol. It configures itself
//! from ReqConfiguration as a third-party driver does, so what it reads is the emulator measured by another
//! reading of the manual than gaze-imu's.

use gaze_common::bus::Instance;
use gaze_test_support::{ChildGuard, ScratchInstance, binary};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The emulator binary on a pty behind `link`, in its own scratch instance (its heartbeats go there).
struct Emulator {
    dir: PathBuf,
    _process: ChildGuard,
    _instance: ScratchInstance,
}

impl Emulator {
    fn start() -> Self {
        let instance = ScratchInstance::new("xc").unwrap();
        let dir = std::env::temp_dir().join(format!("gaze-xsens-client-{}", instance.name()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("imu.tty");
        let child = Command::new(binary("gaze-emu-xsens"))
            .arg("--link")
            .arg(&link)
            .env(Instance::ENV, instance.name())
            .env("RUST_LOG", "warn")
            .spawn()
            .expect("start gaze-emu-xsens");
        let process = ChildGuard::with_grace(child, Duration::from_secs(5));
        let deadline = Instant::now() + Duration::from_secs(20);
        while !link.exists() {
            assert!(Instant::now() < deadline, "no {} in time", link.display());
            std::thread::sleep(Duration::from_millis(20));
        }
        Self {
            dir,
            _process: process,
            _instance: instance,
        }
    }

    fn link(&self) -> PathBuf {
        self.dir.join("imu.tty")
    }

    /// Runs the client with `args`; its exit status and its JSON summary.
    fn client(&self, args: &[&str]) -> (bool, Value) {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/xsens_mt.py");
        let out = Command::new("python3")
            .arg(script)
            .arg("--port")
            .arg(self.link())
            .args(args)
            .output()
            .expect("python3 runs (scripts/test installs it on a fresh Debian machine)");
        let stdout = String::from_utf8_lossy(&out.stdout);
        let summary = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
            panic!(
                "no JSON from the client ({e}): {stdout}\n{}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
        (out.status.success(), summary)
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Runs the client, which must succeed; its summary.
fn read(emu: &Emulator, args: &[&str]) -> Value {
    let (ok, summary) = emu.client(args);
    assert!(ok, "the client failed: {summary}");
    summary
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {v}"))
}

/// Every frame checked and kept, the counter one run from 0, gravity and a rotation in the values.
fn assert_clean_stream(s: &Value, frames: u64) {
    assert_eq!(s["frames"], frames, "{s}");
    for key in [
        "bad_checksums",
        "skipped_bytes",
        "length_mismatches",
        "counter_gaps",
    ] {
        assert_eq!(s[key], 0, "{key}: {s}");
    }
    assert_eq!(s["first_counter"], 0, "{s}");
    assert_eq!(s["last_counter"], frames - 1, "{s}");
    // The Configuration's data length is the manual's layout for the mode and settings it reports.
    assert_eq!(s["layout_length"], s["configuration"]["data_length"], "{s}");
    assert!((num(s, "acc_norm_min") - 9.81).abs() < 1e-4, "{s}");
    assert!((num(s, "acc_norm_max") - 9.81).abs() < 1e-4, "{s}");
    assert!(num(s, "orientation_error") < 1e-4, "{s}");
    // The orientation turns the measured specific force up: both describe one sensor.
    assert!(num(s, "up_error") < 1e-3, "{s}");
}

#[test]
fn a_client_that_configures_itself_from_req_configuration_reads_the_stream() {
    let emu = Emulator::start();
    let s = read(&emu, &["--frames", "120"]);
    let c = &s["configuration"];
    assert_eq!(s["device_id"], "00500A1B");
    assert_eq!(c["device_id"], "00500A1B");
    assert_eq!(c["master_id"], "00500A1B");
    assert_eq!(c["devices"], 1);
    // The power-on output: calibrated data, quaternion, sample counter at 100 Hz (1152 ticks).
    assert_eq!(
        (c["mode"].clone(), c["settings"].clone()),
        (6.into(), 1.into())
    );
    assert_eq!(
        (c["period"].clone(), c["skip_factor"].clone()),
        (1152.into(), 0.into())
    );
    assert_eq!(c["data_length"], 54);
    assert_eq!(s["orientation"], "quaternion");
    assert_eq!(s["polled"], false);
    // The rate is the period the Configuration reports (asserted above); the client's wall-clock `rate_hz`
    // is a figure, not asserted: a stall of the shared machine bunches or spreads 1.2 s of arrivals.
    assert_clean_stream(&s, 120);
}

#[test]
fn a_client_switches_the_line_to_921600_and_reads_fixed_point_matrices_then_polls() {
    let emu = Emulator::start();
    // Temp | Calib | Orient | Status; 12.20 fixed point, matrix, sample counter; 120 Hz.
    let s = read(
        &emu,
        &[
            "--frames",
            "240",
            "--switch-baud",
            "921600",
            "--mode",
            "0x0807",
            "--settings",
            "0x0109",
            "--period",
            "960",
        ],
    );
    assert_eq!(s["baud"], 921_600);
    let c = &s["configuration"];
    assert_eq!(
        (c["mode"].clone(), c["settings"].clone()),
        (0x0807.into(), 0x0109.into())
    );
    assert_eq!(c["period"], 960, "120 Hz, as asked");
    // Temp 4 + calibrated 36 + matrix 36 + status 1 + counter 2.
    assert_eq!(c["data_length"], 79);
    assert_eq!(s["orientation"], "matrix");
    assert_clean_stream(&s, 240);

    // The device kept the rate: the next client finds it at 921 600, and polls with ReqData.
    let s = read(
        &emu,
        &[
            "--baud",
            "921600",
            "--frames",
            "30",
            "--skip-factor",
            "65535",
        ],
    );
    assert_eq!(s["polled"], true, "{s}");
    assert_eq!(s["configuration"]["skip_factor"], 65535);
    assert_clean_stream(&s, 30);
}

#[test]
fn what_an_mtx_refuses_the_client_sees_refused() {
    let emu = Emulator::start();
    for (args, error) in [
        (
            &["--mode", "0x0010"][..],
            "message 0xD0 refused with error 0x21",
        ),
        (&["--period", "100"], "message 0x04 refused with error 0x03"),
    ] {
        let (ok, s) = emu.client(args);
        assert!(!ok, "{args:?}: {s}");
        assert_eq!(s["error"], error, "{args:?}");
    }
}
