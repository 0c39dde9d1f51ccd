//! `gaze-top [--config FILE]`: the live dashboard of the set running on the instance `GAZE_INSTANCE` names
//! (`scripts/gaze top`). Keys: ↑/↓ select, `r` restart, `s` swap the tracker, `q` quit.
//! `gaze-top --remote tcp/<robot>:7447 --config <the robot's set>`: the set on another host, through the
//! robot's telemetry bridge (read-only; `gaze_top::remote`).

use anyhow::{Context as _, bail};
use clap::Parser;
use gaze_common::bus::Instance;
use gaze_common::clock::now_ns;
use gaze_common::msg::read_text;
use gaze_supervisor::control::{self, ControlError, StatusRow};
use gaze_top::control::{Answer, Control};
use gaze_top::figures::LiveWindow;
use gaze_top::follow::{Follow, Status};
use gaze_top::keys::{Command, Ui};
use gaze_top::link::Link;
use gaze_top::remote::{RemoteBridge, RobotClock};
use gaze_top::set::SetView;
use gaze_top::table;
use gaze_top::tty::{Input, Tty};
use gaze_top::view::{self, Screen};
use ratatui::DefaultTerminal;
use ratatui::crossterm::event::{self, Event, KeyEventKind};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    about = "Live dashboard of the running set (instance from GAZE_INSTANCE): processes, live figures, \
             keys to restart a process and swap the tracker"
)]
struct Cli {
    /// The set file the supervisor runs: where each process is meant to run, which requests it may get,
    /// the swap's algorithms.
    #[arg(long, default_value = "config/sim.toml")]
    config: PathBuf,
    /// Seconds of samples behind the live figures (1-600).
    #[arg(long, default_value_t = 5.0)]
    window_s: f64,
    /// A set on another host: the zenoh endpoint of its telemetry bridge (tcp/<ip>:<port>, the robot's
    /// `[bridge.telemetry]` listen address). Read-only: keys that send requests are refused.
    #[arg(long, value_name = "ENDPOINT")]
    remote: Option<String>,
    /// With --remote: the robot's instance (default: GAZE_INSTANCE's, `gaze` if unset).
    #[arg(long, requires = "remote")]
    peer_instance: Option<String>,
    /// With --remote: the bridge file whose `[bridge.viewer]` the dashboard runs.
    #[arg(long, default_value = "config/bridge.toml")]
    bridge_config: PathBuf,
}

/// Why a key that sends a request does nothing with --remote.
const REMOTE_READ_ONLY: &str = "read-only through the bridge: control requests do not leave the robot \
     (docs/security.md); on the robot, scripts/gaze restart|swap";

/// How long a key waits to be read: the ports are drained at least this often.
const POLL: Duration = Duration::from_millis(50);
const REDRAW: Duration = Duration::from_millis(250);

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if !(1.0..=600.0).contains(&cli.window_s) {
        bail!("--window-s {}: allowed are 1 to 600 seconds", cli.window_s);
    }
    let instance = Instance::from_env()?;
    let set = SetView::load(&cli.config, &instance)
        .with_context(|| format!("the set file {}", cli.config.display()))?;
    let remote = match &cli.remote {
        Some(endpoint) => {
            let peer = cli.peer_instance.as_deref().unwrap_or(instance.name());
            let bin = std::env::current_exe()?.with_file_name("gaze-bridge");
            Some(RemoteBridge::start(
                &bin,
                &cli.bridge_config,
                endpoint,
                peer,
            )?)
        }
        None => None,
    };
    // A signal ends the loop, which restores the terminal and lets go of the ports.
    let signalled = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, signalled.clone())?;
    }
    let mut source = match remote {
        Some(bridge) => Source::Remote {
            bridge,
            clock: RobotClock::default(),
            table_at: None,
        },
        None => Source::Local(Control::start(instance.clone())),
    };
    let input = Input::open()?;
    let mut terminal = ratatui::try_init()?;
    let mut top = Top::new(instance, set, cli.window_s);
    let mut result = top.run(&mut terminal, &input, &mut source, &signalled);
    if matches!(input.wait(Duration::ZERO), Ok(Tty::Gone)) {
        // Closed under the dashboard (a dropped ssh session): there is nothing to restore, ratatui's attempts
        // would only print their failures, and a failed draw was one of them.
        std::mem::forget(terminal);
        result = Ok(());
    } else {
        ratatui::restore();
        if let Some(what) = top.ui.pending() {
            eprintln!("gaze top: waiting for the supervisor's answer to {what}");
        }
    }
    if let Source::Local(control) = source {
        control.stop();
    }
    result
}

/// Where the process table comes from.
enum Source {
    /// The supervisor on this host, asked once a second; keys send its requests.
    Local(Control),
    /// The robot's published table, through the dashboard's bridge into its private instance.
    Remote {
        bridge: RemoteBridge,
        clock: RobotClock,
        /// When the newest table arrived.
        table_at: Option<Instant>,
    },
}

/// A table older than this says the link or the robot is silent (it comes with every heartbeat).
const TABLE_SILENCE: Duration = Duration::from_secs(2);

/// The dashboard's state between frames.
struct Top {
    instance: Instance,
    set: SetView,
    ui: Ui,
    window: LiveWindow,
    follow: Follow,
    link: Option<Link>,
    rows: Vec<StatusRow>,
    /// What the supervisor last said, or why it said nothing.
    said: String,
}

impl Top {
    fn new(instance: Instance, set: SetView, window_s: f64) -> Self {
        Self {
            instance,
            set,
            ui: Ui::default(),
            window: LiveWindow::new((window_s * 1e9) as u64),
            follow: Follow::start(),
            link: None,
            rows: Vec::new(),
            said: "waiting for the supervisor's first answer".into(),
        }
    }

    fn run(
        &mut self,
        terminal: &mut DefaultTerminal,
        input: &Input,
        source: &mut Source,
        signalled: &AtomicBool,
    ) -> anyhow::Result<()> {
        let mut drawn: Option<Instant> = None;
        while !signalled.load(Ordering::Relaxed) {
            match source {
                Source::Local(control) => {
                    for a in control.answers() {
                        self.answer(a);
                    }
                    self.follow_the_set();
                }
                Source::Remote {
                    bridge,
                    clock,
                    table_at,
                } => self.follow_the_robot(bridge, clock, table_at),
            }
            if drawn.is_none_or(|t| t.elapsed() >= REDRAW) {
                let screen = self.screen(source);
                terminal.draw(|f| view::draw(f, &screen))?;
                drawn = Some(Instant::now());
            }
            match input.wait(POLL)? {
                Tty::Quiet => continue,
                // Nobody to show anything to: the terminal was closed under the dashboard.
                Tty::Gone => return Ok(()),
                Tty::Input => {}
            }
            // (A resize is drawn at the next redraw: ratatui sizes the frame to the terminal each time.)
            while event::poll(Duration::ZERO)? {
                if let Event::Key(key) = event::read()?
                    && key.kind == KeyEventKind::Press
                {
                    let names: Vec<String> = self.rows.iter().map(|r| r.name.clone()).collect();
                    match self.ui.key(key, &names, &self.set) {
                        Some(Command::Quit) => return Ok(()),
                        Some(Command::Send { request, what }) => match source {
                            Source::Local(control) => control.send(request, what),
                            Source::Remote { .. } => {
                                self.ui.answered(&what, Err(REMOTE_READ_ONLY.into()))
                            }
                        },
                        None => {}
                    }
                    drawn = None;
                }
            }
        }
        Ok(())
    }

    fn answer(&mut self, a: Answer) {
        let status = match a {
            Answer::Request { what, result } => return self.ui.answered(&what, result),
            Answer::Status(Ok(status)) => {
                self.rows = status.rows;
                self.said = match status.message {
                    m if m.is_empty() => format!("{} processes", self.rows.len()),
                    m => m,
                };
                Status::Answered
            }
            Answer::Status(Err(e @ ControlError::NoSupervisor(_))) => {
                self.rows.clear();
                self.said = e.to_string();
                Status::NoSupervisor
            }
            Answer::Status(Err(e)) => {
                self.said = format!("status: {e}");
                Status::Failed
            }
        };
        self.follow = self.follow.status(status);
    }

    /// Takes or drops the ports as the set comes and goes, and drains them.
    fn follow_the_set(&mut self) {
        match (self.follow.holds_ports(), self.link.is_some()) {
            (true, false) => match Link::open(&self.instance, false) {
                Ok(link) => self.link = Some(link),
                Err(e) => self.said = format!("cannot open the ports: {e}"),
            },
            (false, true) => self.link = None,
            _ => {}
        }
        let Some(link) = &self.link else { return };
        match link.drain(&mut self.window) {
            Ok(d) if !d.stopping => {}
            Ok(_) => {
                self.follow = self.follow.supervisor_stopping();
                self.link = None;
            }
            Err(e) => {
                self.said = format!("reading the ports: {e}");
                self.link = None;
            }
        }
    }

    /// The robot's set through the bridge: the ports on the private instance are ours and stay open while
    /// the robot's sets come and go; the table is the newest one published.
    fn follow_the_robot(
        &mut self,
        bridge: &mut RemoteBridge,
        clock: &mut RobotClock,
        table_at: &mut Option<Instant>,
    ) {
        if let Some(why) = bridge.ended() {
            self.said = why;
            self.link = None;
            return;
        }
        if self.link.is_none() {
            match Link::open(&bridge.instance, true) {
                Ok(link) => self.link = Some(link),
                Err(e) => {
                    self.said = format!("cannot open the bridge's ports: {e}");
                    return;
                }
            }
        }
        let drained = match self.link.as_ref().map(|l| l.drain(&mut self.window)) {
            Some(Ok(d)) => d,
            Some(Err(e)) => {
                self.said = format!("reading the bridge's ports: {e}");
                self.link = None;
                return;
            }
            None => return,
        };
        if let Some(table) = drained.table {
            clock.seen(table.t_ns, now_ns());
            *table_at = Some(Instant::now());
            self.rows = control::rows(table.processes());
            let message = read_text(&table.message);
            self.said = match message {
                "" => format!("{} processes", self.rows.len()),
                m => m.to_string(),
            };
        }
        if drained.stopping {
            self.said = "the robot's supervisor is stopping its set".into();
        }
        match table_at {
            None => {
                self.said = format!(
                    "waiting for the robot's process table from {}",
                    bridge.endpoint
                )
            }
            Some(t) if t.elapsed() > TABLE_SILENCE => {
                self.said = format!(
                    "nothing from {} for {:.0} s: the table is as it was then",
                    bridge.endpoint,
                    t.elapsed().as_secs_f64()
                )
            }
            Some(_) => {}
        }
    }

    fn screen(&mut self, source: &Source) -> Screen {
        let names: Vec<String> = self.rows.iter().map(|r| r.name.clone()).collect();
        let (whose, now) = match source {
            Source::Local(_) => (format!("instance {}", self.instance.name()), Some(now_ns())),
            Source::Remote { bridge, clock, .. } => (
                format!("remote {} (read-only)", bridge.endpoint),
                clock.now(now_ns()),
            ),
        };
        Screen {
            title: format!(
                "gaze top   {whose}   set {}   {}",
                self.set.file.display(),
                self.said
            ),
            rows: self
                .rows
                .iter()
                .map(|r| table::cells(r, &self.set))
                .collect(),
            selected: self.ui.selected(&names),
            // Before the robot's first stamp, a window that ends at 0 holds nothing.
            figures: self
                .window
                .figures(now.unwrap_or(0), &self.set.motor_period_ms)
                .lines(),
            prompt: self.ui.prompt_text(&self.set),
            note: self.ui.note.clone(),
        }
    }
}
