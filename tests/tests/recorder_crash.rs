//! The recorder of the live set (issue 15, item 6) under the faults that used to cost a recording its end:
//! held stopped for a second (well over its subscriber buffers at 60 Hz) and then killed with SIGKILL
//! under motion. What it missed is counted in the file it leaves, that file covers the run up to the
//! last flush before the kill, the recorder the supervisor restarts writes a new file beside it, and
//! `gaze-recorder report` on the run directory reads both as one run.
//!
//! The set is config/sim.toml with a private run directory and a heartbeat timeout of 5 s, so that the
//! one-second stop is a stop and not a hang (the supervisor would restart a recorder silent for 1 s). Every
//! step waits for what the recorder's heartbeat says (`seq_gaps`, `flushed_ns`), not for a time; the one
//! timing bound (the file reaches to within 3 s of the kill, for a flush period of 1 s) is wide on purpose.

use gaze_common::bus::{Bus, Sub};
use gaze_common::clock::now_ns;
use gaze_common::msg::Health;
use gaze_common::topics::HEALTH;
use gaze_recorder::live::{FLUSHED_NS, SEQ_GAPS};
use gaze_test_support::binary;
use gaze_test_support::live_set::{LiveSet, repo_root, wait_for};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// config/sim.toml with `run_dir` set to `run_dir`, `${CONFIG_DIR}` to the repository's config, and a
/// heartbeat timeout of 5 s; written into `dir`.
fn set_file(dir: &Path, run_dir: &Path) -> PathBuf {
    let config = repo_root().join("config").canonicalize().unwrap();
    let sim = std::fs::read_to_string(config.join("sim.toml")).unwrap();
    let (mut run_dirs, mut timeouts) = (0, 0);
    let lines: Vec<String> = sim
        .lines()
        .map(|l| {
            if l.starts_with("run_dir =") {
                run_dirs += 1;
                format!("run_dir = \"{}\"", run_dir.display())
            } else if l.starts_with("heartbeat_timeout_ms =") {
                timeouts += 1;
                "heartbeat_timeout_ms = 5000".to_string()
            } else {
                l.replace("${CONFIG_DIR}", config.to_str().unwrap())
            }
        })
        .collect();
    assert_eq!((run_dirs, timeouts), (1, 1), "sim.toml changed shape");
    let path = dir.join("set.toml");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    path
}

/// The recorder's pid once the supervisor reports every process running.
fn running_recorder(set: &LiveSet) -> Option<i32> {
    let s = set.status();
    if s.is_empty() || s.iter().any(|p| p["state"] != "running") {
        return None;
    }
    let r = s.iter().find(|p| p["name"] == "recorder")?;
    r["pid"].as_i64().map(|p| p as i32)
}

/// The newest heartbeat of recorder `pid` that satisfies `ok`, reading every heartbeat, within `limit`.
fn recorder_beat(
    health: &Sub<Health>,
    pid: i32,
    limit: Duration,
    ok: impl Fn(&Health) -> bool,
) -> Health {
    let deadline = Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "no such heartbeat from recorder {pid}");
        if let Some(h) = health.receive_timeout(left).unwrap()
            && h.name.as_str() == "recorder"
            && h.pid as i32 == pid
            && ok(&h)
        {
            return h;
        }
    }
}

fn process_state(pid: i32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit(')').next()?.trim_start().chars().next()
}

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: kill(2) on a pid of the set this test started.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill -{sig} {pid}");
}

#[test]
fn a_stopped_then_killed_recorder_counts_its_loss_and_keeps_the_run_up_to_the_kill() {
    let inst_dir = std::env::temp_dir().join(format!("gaze-rcrash-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&inst_dir);
    std::fs::create_dir_all(&inst_dir).unwrap();
    let run_dir = inst_dir.join("run");
    let set_path = set_file(&inst_dir, &run_dir);
    let mut set = LiveSet::spawn("rcrash", &set_path, &[]);
    let dir = inst_dir;
    let mut pid = None;
    wait_for("every process running", Duration::from_secs(90), || {
        pid = running_recorder(&set);
        pid.is_some()
    });
    let pid = pid.unwrap();
    let bus = Bus::open(&set.inst, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let long = Duration::from_secs(60);
    recorder_beat(&health, pid, long, |h| {
        h.counter(FLUSHED_NS).is_some_and(|f| f > 0)
    });

    // One second stopped: 60 IMU samples into a 32-deep buffer, 60 commands into an 8-deep one.
    signal(pid, libc::SIGSTOP);
    wait_for("the recorder stopped", long, || {
        process_state(pid) == Some('T')
    });
    std::thread::sleep(Duration::from_secs(1));
    signal(pid, libc::SIGCONT);
    let gapped = recorder_beat(&health, pid, long, |h| {
        h.counter(SEQ_GAPS).is_some_and(|g| g > 0)
    });
    // Once records newer than that heartbeat are flushed, so is a loss record that holds its gaps.
    let flushed = recorder_beat(&health, pid, long, |h| {
        h.counter(FLUSHED_NS).is_some_and(|f| f >= gapped.t_ns)
    })
    .counter(FLUSHED_NS)
    .unwrap();
    signal(pid, libc::SIGKILL);
    let kill_ns = now_ns();

    // The supervisor restarts it; the new recorder writes its own file.
    let mut new_pid = None;
    wait_for("the recorder restarted", long, || {
        new_pid = running_recorder(&set).filter(|&p| p != pid);
        new_pid.is_some()
    });
    recorder_beat(&health, new_pid.unwrap(), long, |h| {
        h.counter(FLUSHED_NS).is_some_and(|f| f > kill_ns)
    });
    set.ctl(&["shutdown"]);
    wait_for("supervisor exit", long, || {
        set.sup.try_wait().unwrap().is_some()
    });
    drop((health, bus));

    let report = dir.join("report");
    let out = Command::new(binary("gaze-recorder"))
        .arg("report")
        .arg(&run_dir)
        .arg("--out")
        .arg(&report)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "report: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(report.join("metrics.json")).unwrap()).unwrap();
    let files = m["files"].as_array().unwrap();
    assert_eq!(files.len(), 2, "{files:?}");
    let (killed, restarted) = (&files[0], &files[1]);
    assert_eq!(killed["path"], run_dir.join("run.mcap").to_str().unwrap());
    assert_eq!(killed["finished"], false, "{killed}");
    assert_eq!(restarted["finished"], true, "{restarted}");

    // Everything the heartbeat said was flushed is in the killed file, and it reaches close to the kill.
    let last_ns = killed["last_ns"].as_u64().unwrap();
    assert!(last_ns >= flushed, "{last_ns} < flushed {flushed}");
    let short_s = (kill_ns.saturating_sub(last_ns)) as f64 / 1e9;
    assert!(
        short_s < 3.0,
        "the killed file ends {short_s:.2} s before the kill"
    );
    // The stop's loss is in the file the kill left, and in the run's figures.
    let gaps_in_killed: u64 = killed["loss"]
        .as_object()
        .expect("the killed file has loss counts")
        .values()
        .map(|c| c["seq_gaps"].as_u64().unwrap())
        .sum();
    assert!(gaps_in_killed > 0, "{}", killed["loss"]);
    assert!(
        m["loss_total"]["seq_gaps"].as_u64().unwrap() >= gaps_in_killed,
        "{}",
        m["loss_total"]
    );
    let restarts = m["restarts"].as_array().unwrap();
    assert!(
        restarts.iter().any(|r| r["name"] == "recorder"),
        "{restarts:?}"
    );
    eprintln!(
        "killed file ends {short_s:.2} s before the kill; loss {}",
        m["loss"]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
