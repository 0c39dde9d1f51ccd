//! The screen: a title line, the process table, the live figures, and a line for prompts and answers.
//! Draws what it is given, reads nothing.

use crate::table::HEADER;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Row, Table};

/// Everything one frame shows.
#[derive(Debug, Clone, Default)]
pub struct Screen {
    /// Instance, set file and what the supervisor last said (or why it says nothing).
    pub title: String,
    pub rows: Vec<[String; 8]>,
    pub selected: Option<usize>,
    pub figures: Vec<(&'static str, String)>,
    /// An open prompt; else the last note.
    pub prompt: Option<String>,
    pub note: String,
}

pub const KEYS: &str = "↑/↓ select   r restart   s swap the tracker   q quit";

pub fn draw(frame: &mut Frame, s: &Screen) {
    let [title, table, figures, note, keys] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(s.rows.len() as u16 + 3),
        Constraint::Length(s.figures.len() as u16 + 2),
        Constraint::Length(1),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    frame.render_widget(
        Line::from(s.title.as_str()).style(Style::new().add_modifier(Modifier::BOLD)),
        title,
    );
    let rows = s.rows.iter().enumerate().map(|(i, cells)| {
        let row = Row::new(cells.iter().map(String::as_str));
        if Some(i) == s.selected {
            row.style(Style::new().add_modifier(Modifier::REVERSED))
        } else {
            row
        }
    });
    let widths = [
        Constraint::Length(14),
        Constraint::Length(8),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(6),
        Constraint::Length(8),
        Constraint::Length(11),
        Constraint::Fill(1),
    ];
    frame.render_widget(
        Table::new(rows, widths)
            .header(Row::new(HEADER).style(Style::new().add_modifier(Modifier::BOLD)))
            .block(Block::bordered().title(" processes ")),
        table,
    );
    let label_width = s.figures.iter().map(|(l, _)| l.len()).max().unwrap_or(0);
    let lines: Vec<Line> = s
        .figures
        .iter()
        .map(|(label, value)| Line::from(format!("{label:<label_width$}  {value}")))
        .collect();
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" live ")),
        figures,
    );
    let said = s.prompt.as_deref().unwrap_or(&s.note);
    let style = if s.prompt.is_some() {
        Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED)
    } else {
        Style::new()
    };
    frame.render_widget(Line::from(said).style(style), note);
    frame.render_widget(Line::from(KEYS), keys);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn text(s: &Screen) -> Vec<String> {
        let mut t = Terminal::new(TestBackend::new(120, 20)).unwrap();
        t.draw(|f| draw(f, s)).unwrap();
        let buf = t.backend().buffer().clone();
        (0..buf.area.height)
            .map(|y| {
                (0..buf.area.width)
                    .map(|x| buf[(x, y)].symbol())
                    .collect::<String>()
            })
            .collect()
    }

    #[test]
    fn every_row_figure_and_the_prompt_are_on_screen() {
        let cells = |name: &str, pid: &str| {
            [
                name,
                pid,
                "running",
                "0",
                "1.2",
                "9.5",
                "40 ms ago",
                "cpu 1 fifo 31",
            ]
            .map(String::from)
        };
        let s = Screen {
            title: "gaze top  instance gaze".into(),
            rows: vec![cells("imu", "101"), cells("fusion", "102")],
            selected: Some(1),
            figures: vec![
                ("wire to wire", "p50 40 µs".into()),
                ("gaze error", "n/a".into()),
            ],
            prompt: Some("Restart fusion with force? [y/N]".into()),
            note: "not shown while a prompt is open".into(),
        };
        let lines = text(&s);
        let find = |what: &str| {
            lines
                .iter()
                .find(|l| l.contains(what))
                .unwrap_or_else(|| panic!("{what} not on screen:\n{}", lines.join("\n")))
                .clone()
        };
        assert!(find("NAME").contains("PLACEMENT"));
        let imu = find("imu");
        for cell in ["101", "running", "40 ms ago", "cpu 1 fifo 31"] {
            assert!(imu.contains(cell), "{imu}");
        }
        assert!(find("fusion").contains("102"));
        assert!(find("wire to wire").contains("p50 40 µs"));
        assert!(find("gaze error").contains("n/a"));
        find("Restart fusion with force? [y/N]");
        assert!(!lines.iter().any(|l| l.contains("not shown")));
        find(KEYS);
    }
}
