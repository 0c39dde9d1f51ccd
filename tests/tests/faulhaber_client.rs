//! An independent client against the emulated MCDC 3003 bus: `tests/clients/mcdc_sync_move.py`, a Python
//! program written from the manual alone (not from gaze-motor's codec), runs the synchronous two-node move
//! a driver of these drives uses (`LR` on each node, `NP` on one, `ANSW0` on the other, broadcast `M`,
//! wait for `p`) at 9600 baud with confirmations, against `gaze-emu-faulhaber` on a pty.

use gaze_test_support::{ChildGuard, binary};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn a_client_written_from_the_manual_runs_a_synchronous_move_on_two_nodes() {
    let dir = std::env::temp_dir().join(format!("gaze-fh-client-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("motors.tty");
    // Nodes 1 and 2 of the shipped bus, at the drives' default rate.
    let mut emu = ChildGuard::new(
        Command::new(binary("gaze-emu-faulhaber"))
            .arg("--config")
            .arg(repo().join("config/devices/motors.toml"))
            .args(["--motors", "2", "--baud", "9600", "--link"])
            .arg(&link)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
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
        assert!(emu.try_wait().unwrap().is_none(), "the emulator exited");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (steps1, steps2) = (3000, -2000);
    let out = Command::new("python3")
        .arg(repo().join("tests/clients/mcdc_sync_move.py"))
        .arg("--port")
        .arg(&link)
        .args(["--baud", "9600", "--nodes", "1", "2", "--steps"])
        .args([steps1.to_string(), steps2.to_string()])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "no JSON summary ({e}): {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(out.status.success(), "{summary:#}");
    assert_eq!(
        summary["notified"], true,
        "the asynchronous p came: {summary:#}"
    );
    assert_eq!(summary["unknown_command"], 0, "{summary:#}");
    assert_eq!(summary["refused"], serde_json::json!([]), "{summary:#}");
    assert_eq!(
        summary["m_confirmations"], 1,
        "only node 1 confirms M: {summary:#}"
    );
    for (node, steps) in [("1", steps1), ("2", steps2)] {
        let start = summary["start"][node].as_i64().unwrap();
        let reached = summary["end"][node].as_i64().unwrap();
        assert!(
            (reached - (start + steps)).abs() <= 10,
            "node {node} reached {reached} from {start} by {steps}: {summary:#}"
        );
    }
    // The p is the last answer before the position queries: nothing collided on the line.
    let received: Vec<&str> = summary["received"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(received.contains(&"p"), "{received:?}");
    assert!(
        received.iter().all(|l| l.is_ascii()),
        "garbage on the line: {received:?}"
    );
    emu.terminate(Duration::from_secs(10))
        .expect("the emulator stops on SIGTERM");
    let _ = std::fs::remove_dir_all(&dir);
}
