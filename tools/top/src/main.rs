//! `gaze-top [--config FILE]`: the live dashboard of the set running on the instance `GAZE_INSTANCE` names
//! (`scripts/gaze top`). Keys: ↑/↓ select, `r` restart, `s` swap the tracker, `q` quit.

use anyhow::{Context as _, bail};
use clap::Parser;
use gaze_common::bus::Instance;
use gaze_common::clock::now_ns;
use gaze_supervisor::control::{ControlError, StatusRow};
use gaze_top::control::{Answer, Control};
use gaze_top::figures::LiveWindow;
use gaze_top::follow::{Follow, Status};
use gaze_top::keys::{Command, Ui};
use gaze_top::link::Link;
use gaze_top::proc::observe;
use gaze_top::set::SetView;
use gaze_top::table::{self, Observed};
use gaze_top::view::{self, Screen};
use ratatui::DefaultTerminal;
use ratatui::crossterm::event::{self, Event, KeyEventKind};
use std::collections::HashMap;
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
    /// A set on another host, through the network bridge: not yet.
    #[arg(long, value_name = "PEER")]
    remote: Option<String>,
}

/// How long a key waits to be read: the ports are drained at least this often.
const POLL: Duration = Duration::from_millis(50);
const REDRAW: Duration = Duration::from_millis(250);

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    if let Some(peer) = cli.remote {
        bail!(
            "--remote {peer}: not yet: gaze top watches the set on this host; watching one through the \
             network bridge waits for the bridge (issue 18)"
        );
    }
    if !(1.0..=600.0).contains(&cli.window_s) {
        bail!("--window-s {}: allowed are 1 to 600 seconds", cli.window_s);
    }
    let instance = Instance::from_env()?;
    let set = SetView::load(&cli.config, &instance)
        .with_context(|| format!("the set file {}", cli.config.display()))?;
    // A signal ends the loop, which restores the terminal and lets go of the ports.
    let signalled = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, signalled.clone())?;
    }
    let mut control = Control::start(instance.clone());
    let mut terminal = ratatui::try_init()?;
    let mut top = Top::new(instance, set, cli.window_s);
    let result = top.run(&mut terminal, &mut control, &signalled);
    ratatui::restore();
    if let Some(what) = top.ui.pending() {
        eprintln!("gaze top: waiting for the supervisor's answer to {what}");
    }
    control.stop();
    result
}

/// The dashboard's state between frames.
struct Top {
    instance: Instance,
    set: SetView,
    ui: Ui,
    window: LiveWindow,
    follow: Follow,
    link: Option<Link>,
    rows: Vec<StatusRow>,
    observed: HashMap<u32, Observed>,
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
            observed: HashMap::new(),
            said: "waiting for the supervisor's first answer".into(),
        }
    }

    fn run(
        &mut self,
        terminal: &mut DefaultTerminal,
        control: &mut Control,
        signalled: &AtomicBool,
    ) -> anyhow::Result<()> {
        let mut drawn: Option<Instant> = None;
        while !signalled.load(Ordering::Relaxed) {
            for a in control.answers() {
                self.answer(a);
            }
            self.follow_the_set();
            if drawn.is_none_or(|t| t.elapsed() >= REDRAW) {
                let screen = self.screen();
                terminal.draw(|f| view::draw(f, &screen))?;
                drawn = Some(Instant::now());
            }
            if !event::poll(POLL)? {
                continue;
            }
            match event::read()? {
                Event::Key(key) if key.kind == KeyEventKind::Press => {
                    let names: Vec<String> = self.rows.iter().map(|r| r.name.clone()).collect();
                    match self.ui.key(key, &names, &self.set) {
                        Some(Command::Quit) => return Ok(()),
                        Some(Command::Send { request, what }) => control.send(request, what),
                        None => {}
                    }
                    drawn = None;
                }
                Event::Resize(..) => drawn = None,
                _ => {}
            }
        }
        Ok(())
    }

    fn answer(&mut self, a: Answer) {
        let status = match a {
            Answer::Request { what, result } => return self.ui.answered(&what, result),
            Answer::Status(Ok(status)) => {
                self.rows = status.rows;
                self.observed = self
                    .rows
                    .iter()
                    .filter(|r| r.pid != 0)
                    .map(|r| (r.pid, observe(r.pid)))
                    .collect();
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
            (true, false) => match Link::open(&self.instance) {
                Ok(link) => self.link = Some(link),
                Err(e) => self.said = format!("cannot open the ports: {e}"),
            },
            (false, true) => self.link = None,
            _ => {}
        }
        let Some(link) = &self.link else { return };
        match link.drain(&mut self.window) {
            Ok(false) => {}
            Ok(true) => {
                self.follow = self.follow.supervisor_stopping();
                self.link = None;
            }
            Err(e) => {
                self.said = format!("reading the ports: {e}");
                self.link = None;
            }
        }
    }

    fn screen(&mut self) -> Screen {
        let names: Vec<String> = self.rows.iter().map(|r| r.name.clone()).collect();
        Screen {
            title: format!(
                "gaze top   instance {}   set {}   {}",
                self.instance.name(),
                self.set.file.display(),
                self.said
            ),
            rows: self
                .rows
                .iter()
                .map(|r| table::cells(r, self.observed.get(&r.pid), &self.set))
                .collect(),
            selected: self.ui.selected(&names),
            figures: self
                .window
                .figures(now_ns(), &self.set.motor_period_ms)
                .lines(),
            prompt: self.ui.prompt_text(&self.set),
            note: self.ui.note.clone(),
        }
    }
}
