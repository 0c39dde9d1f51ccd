//! A short soak (about two minutes): `gaze-soak` runs the soak set under a real supervisor, kills each
//! process in turn, garbles and silences the serial line, restarts subscribers under running publishers,
//! while the stubs send NaN, infinite and wrong-size samples. Asserts what must hold however slow the
//! machine is; timing figures are only reported (scripts/soak).
//!
//! The binaries come from the target directory this test runs in (`scripts/test` builds them all first).

use gaze_common::topics::{self, Instance};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// target/<profile>: the grandparent of target/<profile>/deps/soak-HASH.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

fn binary(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: build the workspace's binaries first (cargo build --workspace --bins)",
        p.display()
    );
    p
}

/// Kills (SIGTERM: its supervisor and emulator die with it) and reaps gaze-soak if the test fails early.
struct Soak(Child);

impl Drop for Soak {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            // SAFETY: our own unreaped child.
            unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
            std::thread::sleep(Duration::from_secs(2));
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

#[test]
fn short_soak_keeps_every_invariant() {
    for b in [
        "gaze-stub",
        "gaze-emu-faulhaber",
        "gaze-motor",
        "gaze-tracker",
        "gaze-fusion",
    ] {
        binary(b);
    }
    let out = std::env::temp_dir().join(format!("gaze-soak-test-{}", std::process::id()));
    let set = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/soak.toml");
    let mut soak = Soak(
        Command::new(binary("gaze-soak"))
            .args(["--minutes", "1.5", "--kill-every", "8", "--out"])
            .arg(&out)
            .arg("--set")
            .arg(&set)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .expect("start gaze-soak"),
    );
    // 90 s of faults, start-up, the last restarts and the shutdown; generous for a loaded machine.
    let start = Instant::now();
    let status = loop {
        if let Some(s) = soak.0.try_wait().expect("wait gaze-soak") {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "gaze-soak still running after 300 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let text = std::fs::read_to_string(out.join("soak.json"))
        .unwrap_or_else(|e| panic!("no soak.json ({e}); gaze-soak exited {status}"));
    let r: Value = serde_json::from_str(&text).expect("soak.json is JSON");
    let n = |k: &str| {
        r[k].as_u64()
            .unwrap_or_else(|| panic!("{k} missing in {text}"))
    };
    assert_eq!(n("stale_commands_executed"), 0, "{text}");
    assert_eq!(n("nan_commands"), 0, "{text}");
    // 11 faults in 90 s: kill -9 of imu, cameras, motor, tracker, fusion and the bus, and the serial,
    // subscriber and freeze faults between; every kill was followed by a restart (a new pid's first heartbeat).
    assert!(n("kills") >= 5, "{text}");
    assert!(r["not_restarted"].as_array().unwrap().is_empty(), "{text}");
    let restarts = &r["restarts_by_process"];
    for (p, kills) in r["kills_by_process"].as_object().unwrap() {
        assert!(
            restarts[p].as_u64().unwrap() >= kills.as_u64().unwrap(),
            "{p}: {text}"
        );
    }
    assert!(
        r["restart_ms"]["count"].as_u64().unwrap() >= n("kills"),
        "{text}"
    );
    // The pipeline kept running between the faults: well over half of 60 Hz × 90 s commands.
    assert!(n("cycles") > 2000, "{text}");
    // The freeze (SIGSTOP for 0.4 s, then SIGCONT) of fusion: the same process went on.
    let freezes = &r["freezes"];
    assert!(freezes["injected"].as_u64().unwrap() >= 1, "{text}");
    assert_eq!(freezes["survived"], freezes["injected"], "{text}");
    assert!(freezes["ended"].as_array().unwrap().is_empty(), "{text}");
    assert_eq!(r["iceoryx2_resources"]["after"], 0, "{text}");
    assert!(r["processes_left"].as_array().unwrap().is_empty(), "{text}");
    assert!(status.success(), "gaze-soak exited {status}: {text}");
    let instance = Instance::new(r["instance"].as_str().unwrap()).unwrap();
    assert!(topics::leftover_resources(&instance).is_empty());
    let _ = std::fs::remove_dir_all(&out);
    if let Some(run_dir) = r["run_dir"].as_str() {
        let _ = std::fs::remove_dir_all(run_dir);
    }
}
