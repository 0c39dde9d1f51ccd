//! Keys → control requests, the same ones `scripts/gaze restart|swap` sends (`gaze_supervisor::control`):
//! `r` restarts the selected process, with a confirmation, then the force flag, where its set marks it
//! `stop_request = "with-force"` (the CLI's `--force`); `s` swaps the tracker to an algorithm of the set's
//! `[swap.algos]`; `q` quits. Pure: a key and what is on screen in, a request out.

use crate::set::SetView;
use gaze_common::msg::{ControlKind, ControlRequest};
use gaze_supervisor::config::StopRequest;
use gaze_supervisor::control::{forced, request};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

/// What the dashboard asks before it sends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Prompt {
    /// A forced restart of this process, which its set allows only with the force flag.
    ConfirmForce(String),
    /// An algorithm for the swap: the index into `[swap.algos]` under the cursor.
    Algo(usize),
}

/// What a key asks of the caller.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Quit,
    /// Send `request`; `what` names it in the answer's note.
    Send {
        request: ControlRequest,
        what: String,
    },
}

/// The keyboard's state: the selected process, an open prompt, the request waiting for its answer, and the
/// last thing said.
#[derive(Debug, Clone, Default)]
pub struct Ui {
    selected: Option<String>,
    prompt: Option<Prompt>,
    pending: Option<String>,
    pub note: String,
}

impl Ui {
    /// The selected row of `names` (the status rows' order): the one chosen, else the first.
    pub fn selected(&self, names: &[String]) -> Option<usize> {
        let chosen = self.selected.as_ref();
        names
            .iter()
            .position(|n| Some(n) == chosen)
            .or((!names.is_empty()).then_some(0))
    }

    pub fn prompt(&self) -> Option<&Prompt> {
        self.prompt.as_ref()
    }

    /// The request sent and not answered yet.
    pub fn pending(&self) -> Option<&str> {
        self.pending.as_deref()
    }

    /// Handles one key press; `names`: the processes on screen.
    pub fn key(&mut self, key: KeyEvent, names: &[String], set: &SetView) -> Option<Command> {
        if key.modifiers.contains(KeyModifiers::CONTROL) && key.code == KeyCode::Char('c') {
            return Some(Command::Quit);
        }
        match self.prompt.take() {
            Some(Prompt::ConfirmForce(name)) => self.confirm(key, name),
            Some(Prompt::Algo(at)) => self.choose_algo(key, at, set),
            None => self.browse(key, names, set),
        }
    }

    fn browse(&mut self, key: KeyEvent, names: &[String], set: &SetView) -> Option<Command> {
        let at = self.selected(names);
        match key.code {
            KeyCode::Char('q') | KeyCode::Esc => return Some(Command::Quit),
            KeyCode::Up | KeyCode::Char('k') => {
                self.select(names, at.map(|i| i.saturating_sub(1)));
            }
            KeyCode::Down | KeyCode::Char('j') => {
                self.select(names, at.map(|i| (i + 1).min(names.len() - 1)));
            }
            KeyCode::Char('r') | KeyCode::Char('s') if self.pending.is_some() => {
                self.note = format!(
                    "waiting for the answer to {}",
                    self.pending.as_deref().unwrap_or_default()
                );
            }
            KeyCode::Char('r') => {
                let name = names.get(at?)?.clone();
                match set.process(&name) {
                    _ if name.contains('.') => {
                        self.note = format!(
                            "{name} is a swap's new tracker, not yet a process of the set: it cannot be restarted"
                        );
                    }
                    Some(p) if p.stop_request == StopRequest::WithForce => {
                        self.prompt = Some(Prompt::ConfirmForce(name));
                    }
                    // Allowed, refused or unknown to this file: the supervisor decides and says why.
                    _ => {
                        let what = format!("restart {name}");
                        return Some(self.send(request(ControlKind::Restart, &name), what));
                    }
                }
            }
            KeyCode::Char('s') => match &set.swap {
                Some(swap) if !swap.algos.is_empty() => self.prompt = Some(Prompt::Algo(0)),
                _ => {
                    self.note = format!(
                        "{} has no [swap.algos]: nothing to swap",
                        set.file.display()
                    )
                }
            },
            _ => {}
        }
        None
    }

    fn confirm(&mut self, key: KeyEvent, name: String) -> Option<Command> {
        if matches!(key.code, KeyCode::Char('y') | KeyCode::Char('Y')) {
            let what = format!("restart {name} (forced)");
            return Some(self.send(forced(ControlKind::Restart, &name), what));
        }
        self.note = format!("restart of {name} cancelled");
        None
    }

    fn choose_algo(&mut self, key: KeyEvent, at: usize, set: &SetView) -> Option<Command> {
        let algos = set.swap.as_ref().map_or(&[][..], |s| &s.algos[..]);
        let chosen = match key.code {
            KeyCode::Up | KeyCode::Char('k') => {
                self.prompt = Some(Prompt::Algo(at.saturating_sub(1)));
                return None;
            }
            KeyCode::Down | KeyCode::Char('j') => {
                self.prompt = Some(Prompt::Algo((at + 1).min(algos.len().saturating_sub(1))));
                return None;
            }
            KeyCode::Enter => algos.get(at),
            KeyCode::Char(c @ '1'..='9') => algos.get(c as usize - '1' as usize),
            _ => None,
        };
        let Some(algo) = chosen else {
            self.note = "swap cancelled".into();
            return None;
        };
        let process = set.swap.as_ref().map_or("tracker", |s| &s.process);
        let what = format!("swap {process} to {algo}");
        Some(self.send(request(ControlKind::SwapTracker, algo), what))
    }

    fn select(&mut self, names: &[String], at: Option<usize>) {
        if let Some(name) = at.and_then(|i| names.get(i)) {
            self.selected = Some(name.clone());
        }
    }

    fn send(&mut self, request: ControlRequest, what: String) -> Command {
        self.note = format!("{what}: sent, waiting for the supervisor");
        self.pending = Some(what.clone());
        Command::Send { request, what }
    }

    /// The answer to the request sent as `what`: the supervisor's message, or why there is none.
    pub fn answered(&mut self, what: &str, result: Result<String, String>) {
        self.pending = None;
        self.note = match result {
            Ok(msg) => format!("{what}: {msg}"),
            Err(why) => format!("{what}: refused or failed: {why}"),
        };
    }

    /// The open prompt's text.
    pub fn prompt_text(&self, set: &SetView) -> Option<String> {
        Some(match self.prompt.as_ref()? {
            Prompt::ConfirmForce(name) => format!(
                "{name} is on the critical path: its set allows a restart only with force. \
                 Restart {name} with force? [y/N]"
            ),
            Prompt::Algo(at) => {
                let algos = set.swap.as_ref().map_or(&[][..], |s| &s.algos[..]);
                let list: Vec<String> = algos
                    .iter()
                    .enumerate()
                    .map(|(i, a)| {
                        let cursor = if i == *at { ">" } else { " " };
                        format!("{cursor}{} {a}", i + 1)
                    })
                    .collect();
                format!(
                    "swap the tracker to: {}   (a number, or ↑/↓ and Enter; Esc cancels)",
                    list.join("  ")
                )
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::CONTROL_FORCE;
    use gaze_supervisor::config;
    use gaze_supervisor::control::{Request, parse};
    use std::path::Path;

    fn set() -> SetView {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim.toml");
        SetView::new(
            Path::new("sim.toml"),
            &config::load(&file).unwrap(),
            Ok(16.7),
        )
    }

    fn names() -> Vec<String> {
        ["recorder", "sim", "motor", "imu", "tracker", "fusion"]
            .map(String::from)
            .to_vec()
    }

    fn press(ui: &mut Ui, code: KeyCode) -> Option<Command> {
        ui.key(KeyEvent::from(code), &names(), &set())
    }

    fn sent(c: Option<Command>) -> (ControlRequest, String) {
        match c {
            Some(Command::Send { request, what }) => (request, what),
            other => panic!("no request sent: {other:?}"),
        }
    }

    /// Moves the selection to `name` with the arrow keys.
    fn select(ui: &mut Ui, name: &str) {
        for _ in 0..names().len() {
            press(ui, KeyCode::Up);
        }
        let at = names().iter().position(|n| n == name).unwrap();
        for _ in 0..at {
            press(ui, KeyCode::Char('j'));
        }
        assert_eq!(ui.selected(&names()), Some(at));
    }

    #[test]
    fn r_restarts_the_selected_process_as_the_cli_does() {
        let mut ui = Ui::default();
        assert_eq!(
            ui.selected(&names()),
            Some(0),
            "the first row to start with"
        );
        select(&mut ui, "tracker");
        let (req, what) = sent(press(&mut ui, KeyCode::Char('r')));
        assert_eq!(
            parse(&req),
            Ok(Request::Restart {
                name: "tracker",
                force: false
            })
        );
        assert_eq!(what, "restart tracker");
        // One request at a time.
        assert_eq!(press(&mut ui, KeyCode::Char('r')), None);
        assert_eq!(ui.note, "waiting for the answer to restart tracker");
        ui.answered(&what, Ok("tracker: running".into()));
        assert_eq!(ui.note, "restart tracker: tracker: running");
        assert!(press(&mut ui, KeyCode::Char('r')).is_some());
    }

    #[test]
    fn a_process_marked_with_force_is_restarted_only_after_a_yes() {
        let mut ui = Ui::default();
        select(&mut ui, "motor");
        assert_eq!(press(&mut ui, KeyCode::Char('r')), None);
        assert_eq!(ui.prompt(), Some(&Prompt::ConfirmForce("motor".into())));
        assert!(ui.prompt_text(&set()).unwrap().ends_with("[y/N]"));
        // Anything but y cancels, and sends nothing.
        assert_eq!(press(&mut ui, KeyCode::Char('n')), None);
        assert_eq!(
            (ui.prompt(), &*ui.note),
            (None, "restart of motor cancelled")
        );
        press(&mut ui, KeyCode::Char('r'));
        let (req, what) = sent(press(&mut ui, KeyCode::Char('y')));
        assert_eq!(req.flags, CONTROL_FORCE);
        assert_eq!(
            parse(&req),
            Ok(Request::Restart {
                name: "motor",
                force: true
            })
        );
        assert_eq!(what, "restart motor (forced)");
    }

    #[test]
    fn s_swaps_to_an_algorithm_of_the_set() {
        let mut ui = Ui::default();
        assert_eq!(press(&mut ui, KeyCode::Char('s')), None);
        assert_eq!(ui.prompt(), Some(&Prompt::Algo(0)));
        press(&mut ui, KeyCode::Down);
        press(&mut ui, KeyCode::Down);
        assert_eq!(ui.prompt(), Some(&Prompt::Algo(1)), "two algorithms");
        assert!(
            ui.prompt_text(&set())
                .unwrap()
                .contains(" 1 centroid  >2 triangle")
        );
        let (req, what) = sent(press(&mut ui, KeyCode::Enter));
        assert_eq!(parse(&req), Ok(Request::Swap("triangle")));
        assert_eq!(what, "swap tracker to triangle");
        ui.answered(&what, Err("a swap is in progress".into()));
        // By number; a number past the list cancels.
        let (req, _) = sent({
            press(&mut ui, KeyCode::Char('s'));
            press(&mut ui, KeyCode::Char('1'))
        });
        assert_eq!(parse(&req), Ok(Request::Swap("centroid")));
        ui.answered("swap", Ok(String::new()));
        press(&mut ui, KeyCode::Char('s'));
        assert_eq!(press(&mut ui, KeyCode::Char('3')), None);
        assert_eq!(ui.note, "swap cancelled");
    }

    #[test]
    fn a_set_without_swap_says_so_and_q_quits() {
        let mut no_swap = set();
        no_swap.swap = None;
        let mut ui = Ui::default();
        let s = KeyEvent::from(KeyCode::Char('s'));
        assert_eq!(ui.key(s, &names(), &no_swap), None);
        assert_eq!(ui.note, "sim.toml has no [swap.algos]: nothing to swap");
        assert_eq!(press(&mut ui, KeyCode::Char('q')), Some(Command::Quit));
        let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
        press(&mut ui, KeyCode::Char('s'));
        assert_eq!(ui.key(ctrl_c, &names(), &set()), Some(Command::Quit));
    }

    #[test]
    fn a_swap_candidate_is_not_sent_for_a_restart() {
        let mut ui = Ui::default();
        let rows = vec!["tracker".to_string(), "tracker.next".to_string()];
        ui.key(KeyEvent::from(KeyCode::Down), &rows, &set());
        assert_eq!(
            ui.key(KeyEvent::from(KeyCode::Char('r')), &rows, &set()),
            None
        );
        assert!(ui.note.starts_with("tracker.next is a swap's new tracker"));
    }
}
