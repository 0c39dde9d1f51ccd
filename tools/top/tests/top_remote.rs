//! `gaze top --remote` across real network namespaces (issue 18): the simulated set and its telemetry bridge
//! in the robot's namespace, the dashboard in the other's, in a real terminal (tmux), joined only by zenoh
//! over a veth pair. Every process is on screen with the robot supervisor's pid and state, the live figures
//! fill in on the robot's clock, a key that would send a request is refused, a cut link is said on screen and
//! the table is fresh again once it is back; a terminal closed under it ends it and leaves no bridge behind.
//!
//! Needs root, `ip` (iproute2) and tmux (scripts/test installs both); without them the test says so and
//! passes without running, except on CI, where it must run.

use gaze_common::bus::Instance;
use gaze_test_support::live_set::{LiveSet, config_file, wait_for};
use gaze_test_support::netns::{Namespaces, ROBOT_IP};
use gaze_test_support::tmux::{Tmux, row_of, tmux_installed, wait_for_the_set_and_its_figures};
use gaze_test_support::{binary, live_set};
use std::process::Command;
use std::time::{Duration, Instant};

const PORT: u16 = 7447;

/// Whether a gaze-bridge importing from `robot`'s keys (the dashboard's) runs on this machine.
/// gaze-top's pid: the pane's process, or its child where the shell tmux starts it with did not exec it.
fn gaze_top_pid(pane: u32) -> u32 {
    let comm = |pid: u32| std::fs::read_to_string(format!("/proc/{pid}/comm")).unwrap_or_default();
    if comm(pane).trim() == "gaze-top" {
        return pane;
    }
    let out = Command::new("pgrep")
        .args(["-P", &pane.to_string(), "-x", "gaze-top"])
        .output()
        .expect("pgrep runs");
    let text = String::from_utf8_lossy(&out.stdout);
    text.trim().parse().unwrap_or_else(|_| {
        panic!(
            "no gaze-top in pane process {pane} ({}) or its children",
            comm(pane).trim()
        )
    })
}

/// `pid` is there and not a zombie.
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit(')')
            .next()
            .and_then(|f| f.split_whitespace().next())
            != Some("Z")
    })
}

fn viewer_bridge_runs(robot: &Instance) -> bool {
    let pattern = format!(
        "gaze-bridge --bridge viewer .*--peer-instance {}",
        robot.name()
    );
    Command::new("pgrep")
        .args(["-f", &pattern])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn top_on_another_host_shows_the_robot_s_set_through_the_bridge_and_follows_a_cut_link() {
    let ready = match tmux_installed() {
        true => Namespaces::create(),
        false => Err("tmux is not installed".into()),
    };
    let ns = match ready {
        Ok(ns) => ns,
        Err(why) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "on CI this test must run (scripts/test installs tmux and iproute2, as root): {why}"
            );
            eprintln!("SKIPPED: {why}");
            return;
        }
    };
    binary("gaze-bridge");
    let dir = std::env::temp_dir().join(format!("top-remote-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let supervisor = ns.supervisor_dir(&dir, &[]).join("gaze-supervisor");
    let set = LiveSet::spawn_with(&supervisor, "topr", &config_file("sim.toml"), &[]);
    set.wait_all_running(live_set::SIM_SET_PROCESSES);
    let robot = Instance::new(set.inst.name()).unwrap();
    let endpoint = format!("tcp/{ROBOT_IP}:{PORT}");
    let bridge_config = config_file("bridge.toml");
    let telemetry = ns.on_robot(
        &robot,
        "gaze-bridge",
        &[
            "--bridge",
            "telemetry",
            "--config",
            bridge_config.to_str().unwrap(),
            "--listen",
            &endpoint,
        ],
        &dir.join("telemetry-bridge.log"),
    );

    // The dashboard reads the set from a copy that asks for fusion on cpu 0 while the robot's runs it on cpu 1:
    // the difference is on its screen only if the robot's table carries where fusion really runs (this
    // side's /proc knows nothing of the robot's pids).
    let asks_cpu_0 = fusion_asked_on_cpu_0(&dir);
    let command = format!(
        "{} {} --config {} --bridge-config {} --remote {endpoint} --peer-instance {}",
        ns.host_prefix(),
        env!("CARGO_BIN_EXE_gaze-top"),
        asks_cpu_0.display(),
        bridge_config.display(),
        robot.name(),
    );
    let tmux = Tmux::start(&format!("{}-remote", robot.name()), &command);
    let limit = Duration::from_secs(60);
    // The figures' window is the robot's last seconds: on this host's clock it would hold nothing.
    wait_for_the_set_and_its_figures(&tmux, || set.status());
    let screen = tmux.screen();
    let fusion = row_of(&screen, "fusion").unwrap();
    assert!(
        fusion.iter().any(|c| c == "cpu") && screen.contains("remote tcp/"),
        "the set's placement and the remote source on screen:\n{screen}"
    );
    // Where the robot's fusion runs, as its supervisor read it from /proc on the robot, beside what the
    // dashboard's copy of the set asks.
    wait_for("the remote table to say where fusion runs", limit, || {
        row_of(&tmux.screen(), "fusion")
            .is_some_and(|c| c.join(" ").contains("cpu 0 fifo 31, but runs cpus 1"))
    });

    // Read-only: r on the tracker is refused on screen and restarts nothing.
    let tracker = set.process("tracker");
    let names: Vec<String> = set
        .status()
        .iter()
        .map(|p| p["name"].as_str().unwrap().to_string())
        .collect();
    tmux.keys(&vec!["Up"; names.len()]);
    let at = names.iter().position(|n| n == "tracker").unwrap();
    tmux.keys(&vec!["Down"; at]);
    tmux.keys(&["r"]);
    wait_for("the refusal", limit, || {
        tmux.screen().contains("read-only through the bridge")
    });
    let after = set.process("tracker");
    assert_eq!(
        (&after["pid"], &after["restarts"]),
        (&tracker["pid"], &tracker["restarts"]),
        "a key through the bridge restarted the tracker"
    );

    // The link cut for longer than the bridges' lease (2 s) and zenoh's default wait before it closes a session
    // whose sends are blocked (5 s): the screen says the robot is silent, and once the link is back the viewer's
    // bridge finds the robot's again by itself and the table is fresh (recovery times: scripts/bench remote).
    ns.set_link(false);
    wait_for("the silence on screen", limit, || {
        tmux.screen()
            .contains(&format!("nothing from {endpoint} for"))
    });
    std::thread::sleep(Duration::from_secs(7));
    ns.set_link(true);
    let back = Instant::now();
    wait_for("the robot's table fresh again", limit, || {
        !tmux.screen().contains("nothing from")
    });
    eprintln!(
        "the table fresh {:?} after the link's return",
        back.elapsed()
    );

    // The terminal closed under it (a dropped ssh session): gaze-top ends, and its bridge with it.
    let pid = gaze_top_pid(tmux.pid());
    tmux.hang_up();
    wait_for("gaze-top to end with its terminal", limit, || !running(pid));
    wait_for("its bridge to stop with it", limit, || {
        !viewer_bridge_runs(&robot)
    });
    let stderr = std::fs::read_to_string(&tmux.stderr).unwrap_or_default();
    assert!(stderr.is_empty(), "gaze-top's stderr: {stderr}");
    drop(tmux);
    drop(telemetry);
    set.shut_down_clean();
}

/// A copy of config/sim.toml in `dir`/config (the other files of config/ linked beside it, for the ones it
/// names) in which fusion asks for cpu 0 instead of cpu 1.
fn fusion_asked_on_cpu_0(dir: &std::path::Path) -> std::path::PathBuf {
    let shipped = config_file("sim.toml");
    let copy_dir = dir.join("config");
    // (A directory left by an earlier run of the same pid.)
    let _ = std::fs::remove_dir_all(&copy_dir);
    std::fs::create_dir_all(&copy_dir).unwrap();
    for entry in std::fs::read_dir(shipped.parent().unwrap()).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap();
        if name != "sim.toml" {
            std::os::unix::fs::symlink(&path, copy_dir.join(name)).unwrap();
        }
    }
    let text = std::fs::read_to_string(&shipped).unwrap();
    let (head, fusion) = text.split_at(text.find("name = \"fusion\"").unwrap());
    let asked = format!("{head}{}", fusion.replacen("cpus = [1]", "cpus = [0]", 1));
    assert_ne!(asked, text, "fusion's cpus = [1] in {}", shipped.display());
    let copy = copy_dir.join("sim.toml");
    std::fs::write(&copy, asked).unwrap();
    copy
}
