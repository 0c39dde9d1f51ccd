//! The engine on a fake clock with fake children: spawns "succeed" with made-up pids (a program named
//! `/missing` fails to start), exits and heartbeats are fed by hand.

use crate::config;
use crate::control;
use crate::engine::{Action, Beat, Engine, Event, Paths, Reply, RequestId, Sig};
use crate::spawn::Launch;
use gaze_common::msg::{ControlKind, ControlRequest, ProcState, ProcessStatus};
use std::collections::VecDeque;
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::ExitStatus;

pub const MS: u64 = 1_000_000;

/// Timeouts and backoff of every test set (ms): heartbeat 1000, ready 5000, stop 1000; backoff 100
/// doubling to 400; at most 3 restarts in 60 s. Ends inside `[supervisor]`, so a test may add keys.
pub const HEAD: &str = r#"
[supervisor]
heartbeat_timeout_ms = 1000
ready_timeout_ms = 5000
stop_timeout_ms = 1000
backoff_initial_ms = 100
backoff_max_ms = 400
restart_limit = 3
restart_window_s = 60
"#;

/// sim → imu → fusion, each `after` the one before.
pub const THREE: &str = r#"
[[process]]
name = "sim"
cmd = ["sim", "--tty", "${RUN_DIR}/imu.tty", "--name", "${NAME}"]
cpus = [0]
fifo_priority = 10
[[process]]
name = "imu"
cmd = ["imu"]
after = ["sim"]
env = { IMU_PORT = "7" }
[[process]]
name = "fusion"
cmd = ["fusion"]
after = ["imu"]
"#;

pub struct Rig {
    pub engine: Engine,
    now: u64,
    next_pid: u32,
    next_request: RequestId,
    /// Every spawn asked for, with its pid (None: it failed).
    pub launches: Vec<(Launch, Option<u32>)>,
}

impl Rig {
    /// `set` after `HEAD`.
    pub fn new(set: &str) -> Self {
        Self::from_text(&format!("{HEAD}{set}"))
    }

    pub fn from_text(text: &str) -> Self {
        let set = config::parse(text, Path::new("test.toml")).unwrap();
        let paths = Paths {
            instance: "t".into(),
            run_dir: "/run/t".into(),
            config_dir: "/cfg".into(),
            bin_dir: "/bin".into(),
        };
        Self {
            engine: Engine::new(set, paths, 100).unwrap(),
            now: 0,
            next_pid: 100,
            next_request: 0,
            launches: Vec::new(),
        }
    }

    pub fn now_ms(&self) -> u64 {
        self.now / MS
    }

    /// Feeds `event`; answers spawns as the driver does. Returns the other actions.
    pub fn feed(&mut self, event: Event) -> Vec<Action> {
        let mut todo = VecDeque::from(self.engine.handle(self.now, event));
        let mut out = Vec::new();
        while let Some(a) = todo.pop_front() {
            let Action::Spawn { ticket, launch } = a else {
                out.push(a);
                continue;
            };
            let result = if launch.argv[0] == "/missing" {
                Err("cannot start \"/missing\": not found".to_string())
            } else {
                self.next_pid += 1;
                Ok(self.next_pid)
            };
            self.launches.push((launch, result.as_ref().ok().copied()));
            todo.extend(
                self.engine
                    .handle(self.now, Event::Spawned { ticket, result }),
            );
        }
        out
    }

    pub fn tick(&mut self) -> Vec<Action> {
        self.feed(Event::Tick)
    }

    /// Moves the clock to `ms` and ticks.
    pub fn at(&mut self, ms: u64) -> Vec<Action> {
        assert!(ms * MS >= self.now, "time runs forward");
        self.now = ms * MS;
        self.tick()
    }

    /// Ticks every 20 ms (as the driver does) for `ms`, each time with a heartbeat from the `beating` rows.
    pub fn run(&mut self, ms: u64, beating: &[&str]) -> Vec<Action> {
        let end = self.now + ms * MS;
        let mut out = Vec::new();
        while self.now < end {
            self.now = (self.now + 20 * MS).min(end);
            for name in beating {
                if let Some(row) = self.row_opt(name).filter(|r| r.pid != 0) {
                    out.extend(self.beat_pid(row.pid, name));
                }
            }
            out.extend(self.tick());
        }
        out
    }

    pub fn status(&self) -> Vec<ProcessStatus> {
        self.engine.status(self.now)
    }

    fn row_opt(&self, name: &str) -> Option<ProcessStatus> {
        self.status().into_iter().find(|r| r.name.as_str() == name)
    }

    pub fn row(&self, name: &str) -> ProcessStatus {
        self.row_opt(name)
            .unwrap_or_else(|| panic!("no row {name}: {:?}", self.status()))
    }

    pub fn pid(&self, name: &str) -> u32 {
        let pid = self.row(name).pid;
        assert_ne!(pid, 0, "{name} has no pid");
        pid
    }

    pub fn state(&self, name: &str) -> &'static str {
        state_name(&self.row(name))
    }

    pub fn restarts(&self, name: &str) -> u32 {
        self.row(name).restarts
    }

    /// A heartbeat from the row's process (`tracker.next` is the swap candidate), under its own name.
    pub fn beat(&mut self, row: &str) -> Vec<Action> {
        let pid = self.pid(row);
        self.beat_pid(pid, row)
    }

    pub fn beat_pid(&mut self, pid: u32, row: &str) -> Vec<Action> {
        let name = row.trim_end_matches(".next").to_string();
        self.feed(Event::Heartbeat { pid, name })
    }

    pub fn target(&mut self, tracker_id: u32) -> Vec<Action> {
        self.feed(Event::Target { tracker_id })
    }

    /// The row's process exits with `code`.
    pub fn exit(&mut self, row: &str, code: i32) -> Vec<Action> {
        let pid = self.pid(row);
        self.exit_pid(pid, ExitStatus::from_raw(code << 8))
    }

    /// The row's process dies of signal `sig`.
    pub fn killed(&mut self, row: &str, sig: i32) -> Vec<Action> {
        let pid = self.pid(row);
        self.exit_pid(pid, ExitStatus::from_raw(sig))
    }

    pub fn exit_pid(&mut self, pid: u32, status: ExitStatus) -> Vec<Action> {
        self.feed(Event::Exited { pid, status })
    }

    /// Sends a request; returns its id and the actions it caused at once.
    pub fn request(&mut self, kind: ControlKind, name: &str) -> (RequestId, Vec<Action>) {
        self.send(control::request(kind, name))
    }

    /// Sends `request` as it is; returns its id and the actions it caused at once.
    pub fn send(&mut self, request: ControlRequest) -> (RequestId, Vec<Action>) {
        let id = self.next_request;
        self.next_request += 1;
        let request = Box::new(request);
        (id, self.feed(Event::Request { id, request }))
    }

    /// A request answered at once (in the tick that follows it at the latest).
    pub fn ask(&mut self, kind: ControlKind, name: &str) -> Reply {
        self.ask_with(control::request(kind, name))
    }

    pub fn ask_with(&mut self, request: ControlRequest) -> Reply {
        let (id, mut actions) = self.send(request);
        actions.extend(self.tick());
        reply(&actions, id).unwrap_or_else(|| panic!("no answer to {request:?}: {actions:?}"))
    }

    /// The names of the processes launched so far, in order.
    pub fn launched(&self) -> Vec<&str> {
        self.launches.iter().map(|(l, _)| l.name.as_str()).collect()
    }

    pub fn last_launch(&self) -> &Launch {
        &self.launches.last().expect("a launch").0
    }
}

pub fn state_name(row: &ProcessStatus) -> &'static str {
    ProcState::from_u32(row.state).map_or("?", ProcState::name)
}

pub fn reply(actions: &[Action], id: RequestId) -> Option<Reply> {
    actions.iter().find_map(|a| match a {
        Action::Reply { id: i, reply } if *i == id => Some(reply.clone()),
        _ => None,
    })
}

pub fn replies(actions: &[Action]) -> Vec<RequestId> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Reply { id, .. } => Some(*id),
            _ => None,
        })
        .collect()
}

pub fn signals(actions: &[Action]) -> Vec<(u32, Sig)> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Signal { pid, sig } => Some((*pid, *sig)),
            _ => None,
        })
        .collect()
}

pub fn beats(actions: &[Action]) -> Vec<Beat> {
    actions
        .iter()
        .filter_map(|a| match a {
            Action::Beat(b) => Some(*b),
            _ => None,
        })
        .collect()
}

pub fn exits(actions: &[Action]) -> bool {
    actions.iter().any(|a| matches!(a, Action::Exit))
}

/// Every process of the set started and heartbeated once (in dependency order).
pub fn all_up(r: &mut Rig, names: &[&str]) {
    for _ in names {
        r.tick();
        for n in names {
            if r.state(n) == "starting" && r.row(n).pid != 0 {
                r.beat(n);
            }
        }
    }
    r.tick();
    for n in names {
        assert_eq!(r.state(n), "running", "{n}");
    }
}
