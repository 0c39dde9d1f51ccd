//! A terminal for the tests of `gaze top`: a tmux server of the test's own, the screen as text, keys; and
//! how a test reads the dashboard's table off the screen.

use crate::live_set::wait_for;
use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::Duration;

/// A tmux server of the test's own (its socket in the temp dir), killed on drop; a failing test prints the
/// last screen and what the command wrote to `stderr` first.
pub struct Tmux {
    socket: PathBuf,
    /// What the command wrote to stderr.
    pub stderr: PathBuf,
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
    pub fn start(tag: &str, command: &str) -> Self {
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

    pub fn screen(&self) -> String {
        String::from_utf8_lossy(&self.run(&["capture-pane", "-p", "-t", SESSION]).stdout)
            .into_owned()
    }

    pub fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", SESSION];
        args.extend_from_slice(keys);
        assert!(self.run(&args).status.success(), "send-keys {keys:?}");
    }

    pub fn alive(&self) -> bool {
        self.run(&["has-session", "-t", SESSION]).status.success()
    }

    /// The pid of the pane's process: the command, or the shell tmux runs it with.
    pub fn pid(&self) -> u32 {
        let out = self.run(&["display-message", "-p", "-t", SESSION, "#{pane_pid}"]);
        let text = String::from_utf8_lossy(&out.stdout);
        text.trim()
            .parse()
            .unwrap_or_else(|_| panic!("tmux pane_pid: {text:?}"))
    }

    /// Closes the terminal under the command, as a dropped ssh session does: the server and its ptys go.
    pub fn hang_up(&self) {
        assert!(
            self.run(&["kill-server"]).status.success(),
            "tmux kill-server"
        );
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

pub fn tmux_installed() -> bool {
    Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The cells of the screen line that shows process `name`, split at blanks and the table's borders.
pub fn row_of(screen: &str, name: &str) -> Option<Vec<String>> {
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
pub fn shows_every_process(screen: &str, status: &[Value]) -> bool {
    !status.is_empty()
        && status.iter().all(|p| {
            let name = p["name"].as_str().unwrap();
            row_of(screen, name).is_some_and(|cells| {
                cells.get(1) == Some(&p["pid"].to_string())
                    && cells.get(2).map(String::as_str) == p["state"].as_str()
            })
        })
}

pub fn line_with<'a>(screen: &'a str, label: &str) -> &'a str {
    screen
        .lines()
        .find(|l| l.contains(label))
        .unwrap_or_default()
}

/// Waits (60 s at most each) until every process of `status` (the supervisor's, asked again each time) is on
/// the dashboard with its pid and state, and the live figures of the simulated set have filled in: truth,
/// fusion's commands, gaze-motor's writes and its bus counters.
pub fn wait_for_the_set_and_its_figures(tmux: &Tmux, mut status: impl FnMut() -> Vec<Value>) {
    let limit = Duration::from_secs(60);
    wait_for(
        "every process on screen with its pid and state",
        limit,
        || shows_every_process(&tmux.screen(), &status()),
    );
    wait_for("the live figures", limit, || {
        let s = tmux.screen();
        !line_with(&s, "fusion mode").contains("n/a")
            && line_with(&s, "wire to wire").contains("p99")
            && line_with(&s, "gaze error").contains("° RMS")
            && line_with(&s, "retinal slip").contains("px/s RMS")
            && line_with(&s, "motor bus").contains("% of the control period")
    });
}
