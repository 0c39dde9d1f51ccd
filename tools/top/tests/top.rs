//! `gaze-top` against the simulated set under the real supervisor, in a real terminal (tmux, on a server
//! of the test's own): every process is on screen with its supervisor's pid and state, the live figures
//! fill in, `r` on a process its set marks `stop_request = "with-force"` asks first and sends nothing on a
//! no, `r` on the tracker restarts it (a new pid in the supervisor's status), and `q` quits and leaves
//! nothing on the instance.

use gaze_test_support::live_set::{LiveSet, config_file, wait_for};
use gaze_test_support::tmux::{Tmux, row_of, tmux_installed, wait_for_the_set_and_its_figures};
use std::time::Duration;

#[test]
fn top_shows_the_set_and_restarts_a_process() {
    if !tmux_installed() {
        // CI must run it: scripts/test installs tmux.
        assert!(
            std::env::var_os("CI").is_none(),
            "tmux is not installed, and on CI this test must run: scripts/test installs it"
        );
        eprintln!(
            "SKIPPED top_shows_the_set_and_restarts_a_process: tmux is not installed (scripts/test installs it)"
        );
        return;
    }
    let set = LiveSet::sim("top", &[]);
    let command = format!(
        "env GAZE_INSTANCE={} {} --config {}",
        set.inst.name(),
        env!("CARGO_BIN_EXE_gaze-top"),
        config_file("sim.toml").display(),
    );
    let tmux = Tmux::start(set.inst.name(), &command);
    let limit = Duration::from_secs(60);
    wait_for_the_set_and_its_figures(&tmux, || set.status());

    let status = set.status();
    let names: Vec<&str> = status.iter().map(|p| p["name"].as_str().unwrap()).collect();
    let select = |name: &str| {
        tmux.keys(&vec!["Up"; names.len()]);
        let at = names.iter().position(|n| *n == name).unwrap();
        if at > 0 {
            tmux.keys(&vec!["Down"; at]);
        }
    };

    // The critical path: asked first, and a no sends nothing.
    let motor = set.process("motor");
    select("motor");
    tmux.keys(&["r"]);
    wait_for("the confirmation for motor", limit, || {
        tmux.screen().contains("Restart motor with force? [y/N]")
    });
    tmux.keys(&["n"]);
    wait_for("the cancellation", limit, || {
        tmux.screen().contains("restart of motor cancelled")
    });
    let after = set.process("motor");
    assert_eq!(
        (&after["pid"], &after["restarts"]),
        (&motor["pid"], &motor["restarts"]),
        "motor restarted on a no"
    );

    // r on the tracker restarts it: a new pid in the supervisor's status, and on screen.
    let tracker = set.process("tracker");
    select("tracker");
    tmux.keys(&["r"]);
    wait_for("the tracker under a new pid", limit, || {
        let p = set.process("tracker");
        p["state"] == "running"
            && p["pid"] != tracker["pid"]
            && p["restarts"].as_u64() > tracker["restarts"].as_u64()
    });
    let new_pid = set.process("tracker")["pid"].to_string();
    wait_for("the answer and the new pid on screen", limit, || {
        let s = tmux.screen();
        s.contains("restart tracker: tracker: running")
            && row_of(&s, "tracker").is_some_and(|c| c.get(1) == Some(&new_pid))
    });

    tmux.keys(&["q"]);
    wait_for("gaze-top to quit", limit, || !tmux.alive());
    let stderr = std::fs::read_to_string(&tmux.stderr).unwrap_or_default();
    assert!(stderr.is_empty(), "gaze-top's stderr: {stderr}");
    drop(tmux);
    // Nothing of gaze-top is left on the instance either.
    set.shut_down_clean();
}
