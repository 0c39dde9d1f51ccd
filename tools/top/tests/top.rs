//! `gaze-top` against the simulated set under the real supervisor, in a real terminal (tmux, on a server
//! of the test's own): every process is on screen with its supervisor's pid and state, the live figures
//! fill in, `r` on a process its set marks `stop_request = "with-force"` asks first and sends nothing on a
//! no, `r` on the tracker restarts it (a new pid in the supervisor's status), and `q` quits and leaves
//! nothing on the instance.

use gaze_test_support::live_set::{LiveSet, config_file, wait_for};
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::Duration;

/// A tmux server of this test's own (its socket in the temp dir), killed on drop; a failing test prints the
/// last screen and what the command wrote to `stderr` first.
struct Tmux {
    socket: PathBuf,
    stderr: PathBuf,
}

const SESSION: &str = "top";

impl Tmux {
    fn run(&self, args: &[&str]) -> Output {
        Command::new("tmux")
            .arg("-S")
            .arg(&self.socket)
            .args(args)
            .output()
            .expect("tmux runs")
    }

    /// Starts `command` (a shell command line) in a 200 × 50 terminal, its stderr into a file.
    fn start(tag: &str, command: &str) -> Self {
        let t = Tmux {
            socket: std::env::temp_dir().join(format!("{tag}.tmux")),
            stderr: std::env::temp_dir().join(format!("{tag}.stderr")),
        };
        let command = format!("{command} 2>{}", t.stderr.display());
        let out = t.run(&[
            "new-session",
            "-d",
            "-x",
            "200",
            "-y",
            "50",
            "-s",
            SESSION,
            &command,
        ]);
        assert!(out.status.success(), "tmux new-session: {out:?}");
        t
    }

    fn screen(&self) -> String {
        String::from_utf8_lossy(&self.run(&["capture-pane", "-p", "-t", SESSION]).stdout)
            .into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", SESSION];
        args.extend_from_slice(keys);
        assert!(self.run(&args).status.success(), "send-keys {keys:?}");
    }

    fn alive(&self) -> bool {
        self.run(&["has-session", "-t", SESSION]).status.success()
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "last screen:\n{}\nstderr:\n{}",
                self.screen(),
                std::fs::read_to_string(&self.stderr).unwrap_or_default()
            );
        }
        self.run(&["kill-server"]);
        let _ = std::fs::remove_file(&self.socket);
        let _ = std::fs::remove_file(&self.stderr);
    }
}

fn tmux_installed() -> bool {
    Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The cells of the screen line that shows process `name`, split at blanks and the table's borders.
fn row_of(screen: &str, name: &str) -> Option<Vec<String>> {
    screen.lines().find_map(|l| {
        let cells: Vec<String> = l
            .split(|c: char| c.is_whitespace() || c == '│')
            .filter(|c| !c.is_empty())
            .map(String::from)
            .collect();
        (cells.first().map(String::as_str) == Some(name)).then_some(cells)
    })
}

/// Whether every process of `status` is on `screen` with its pid and state.
fn shows_every_process(screen: &str, status: &[Value]) -> bool {
    !status.is_empty()
        && status.iter().all(|p| {
            let name = p["name"].as_str().unwrap();
            row_of(screen, name).is_some_and(|cells| {
                cells.get(1) == Some(&p["pid"].to_string())
                    && cells.get(2).map(String::as_str) == p["state"].as_str()
            })
        })
}

fn line_with<'a>(screen: &'a str, label: &str) -> &'a str {
    screen
        .lines()
        .find(|l| l.contains(label))
        .unwrap_or_default()
}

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
    wait_for(
        "every process on screen with its pid and state",
        limit,
        || shows_every_process(&tmux.screen(), &set.status()),
    );
    // The sim publishes truth, fusion commands, gaze-motor writes them and heartbeats its bus counters.
    wait_for("the live figures", limit, || {
        let s = tmux.screen();
        !line_with(&s, "fusion mode").contains("n/a")
            && line_with(&s, "wire to wire").contains("p99")
            && line_with(&s, "gaze error").contains("° RMS")
            && line_with(&s, "retinal slip").contains("px/s RMS")
            && line_with(&s, "motor bus").contains("% of the control period")
    });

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
