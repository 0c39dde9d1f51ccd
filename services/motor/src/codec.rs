//! The Faulhaber MCDC 300x RS232 ASCII protocol (Communication and Function Manual, MCBL/MCDC 300x RS;
//! docs/protocols.md). Pure: bytes in, values out; no IO and no clock.
//!
//! A command is `[node]CMD[arg]\r`: an optional decimal node number (absent = every drive on the line), a
//! mnemonic, an optional signed decimal argument, CR. Spaces are ignored and case does not matter. A reply is
//! ASCII + CR LF and carries no node number, so the host may have one query outstanding at a time.

use std::fmt;

/// The mnemonics gaze uses. Arguments are encoder quadcounts (positions), motor rpm (speeds) and motor
/// rev/s² (accelerations), as the drive takes them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cmd {
    /// Enable the drive (power stage on, position control holds the current target).
    En,
    /// Disable the drive.
    Di,
    /// Load an absolute target position; `M` starts the move.
    La(i32),
    /// Load a target relative to the last one.
    Lr(i32),
    /// Start the move to the loaded target.
    M,
    /// Velocity mode at this speed, rpm (`V0` stops).
    V(i32),
    /// Define home: the current position becomes the argument (0 if omitted).
    Ho(Option<i32>),
    /// Maximum speed, rpm.
    Sp(u32),
    /// Acceleration, rev/s².
    Ac(u32),
    /// Deceleration, rev/s².
    Dec(u32),
    /// Position limit; the sign selects the positive or negative one.
    Ll(i32),
    /// Activate (1) or deactivate (0) the position limits.
    Apl(bool),
    /// Answer mode: 0 = queries only, 1 = + asynchronous responses, 2 = + `OK` for every command.
    Answ(u8),
    /// Set the node number.
    NodeAdr(u8),
    /// Query: actual position, counts.
    Pos,
    /// Query: target position, counts.
    Tpos,
    /// Query: actual speed, rpm.
    Gn,
    /// Query: operation status bit field.
    Ost,
    /// Query: drive status.
    Gst,
    /// Query: configuration status bit field (`cst`).
    Cst,
    /// Query: firmware version (text).
    Ver,
    /// Query: drive type (text).
    Gtyp,
    /// Homing limit mask: the inputs that end the homing sequence (`home_input`).
    Hl(u8),
    /// Run the homing sequence; the drive sends `p` when it is done.
    GoHoSeq,
}

/// `OST` (operation status) bits this driver reads. Current limiting is in Ostantric and the MotionControl
/// builder; overtemperature is not in our sources (docs/protocols.md, conformance: check on the hardware).
pub mod ost {
    pub const CURRENT_LIMIT: i64 = 1 << 4;
    pub const OVERTEMPERATURE: i64 = 1 << 7;
}

/// `CST` (configuration status) bits this driver reads: power stage, position limits and confirmations are
/// the MotionControl builder's; asynchronous responses are not in our sources.
pub mod cst {
    pub const ASYNC: i64 = 1 << 1;
    pub const CONFIRM: i64 = 1 << 2;
    pub const POWER: i64 = 1 << 10;
    pub const LIMITS: i64 = 1 << 13;
}

/// `HL` mask bits (not in our sources: the reference gives `HL` only as "homing limit mask"): the limit
/// switch on digital input 1, the encoder's index pulse.
pub mod home_input {
    pub const LIMIT_SWITCH: u8 = 1 << 0;
    pub const INDEX: u8 = 1 << 7;
}

impl Cmd {
    /// Queries always answer with a value (or an error), whatever the answer mode.
    pub fn is_query(self) -> bool {
        matches!(
            self,
            Cmd::Pos | Cmd::Tpos | Cmd::Gn | Cmd::Ost | Cmd::Gst | Cmd::Cst | Cmd::Ver | Cmd::Gtyp
        )
    }

    fn mnemonic(self) -> &'static str {
        match self {
            Cmd::En => "EN",
            Cmd::Di => "DI",
            Cmd::La(_) => "LA",
            Cmd::Lr(_) => "LR",
            Cmd::M => "M",
            Cmd::V(_) => "V",
            Cmd::Ho(_) => "HO",
            Cmd::Sp(_) => "SP",
            Cmd::Ac(_) => "AC",
            Cmd::Dec(_) => "DEC",
            Cmd::Ll(_) => "LL",
            Cmd::Apl(_) => "APL",
            Cmd::Answ(_) => "ANSW",
            Cmd::NodeAdr(_) => "NODEADR",
            Cmd::Pos => "POS",
            Cmd::Tpos => "TPOS",
            Cmd::Gn => "GN",
            Cmd::Ost => "OST",
            Cmd::Gst => "GST",
            Cmd::Cst => "CST",
            Cmd::Ver => "VER",
            Cmd::Gtyp => "GTYP",
            Cmd::Hl(_) => "HL",
            Cmd::GoHoSeq => "GOHOSEQ",
        }
    }

    fn arg(self) -> Option<i64> {
        match self {
            Cmd::La(v) | Cmd::Lr(v) | Cmd::V(v) | Cmd::Ll(v) => Some(v.into()),
            Cmd::Ho(v) => v.map(Into::into),
            Cmd::Sp(v) | Cmd::Ac(v) | Cmd::Dec(v) => Some(v.into()),
            Cmd::Apl(on) => Some(on.into()),
            Cmd::Answ(v) | Cmd::NodeAdr(v) | Cmd::Hl(v) => Some(v.into()),
            _ => None,
        }
    }
}

/// A command to one node, or to every node on the line (`node: None`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Command {
    pub node: Option<u8>,
    pub cmd: Cmd,
}

impl Command {
    pub fn to(node: u8, cmd: Cmd) -> Self {
        Self {
            node: Some(node),
            cmd,
        }
    }

    pub fn broadcast(cmd: Cmd) -> Self {
        Self { node: None, cmd }
    }

    /// Appends the shortest wire form, e.g. `3LA-1200\r`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        use std::io::Write;
        if let Some(n) = self.node {
            let _ = write!(out, "{n}");
        }
        out.extend_from_slice(self.cmd.mnemonic().as_bytes());
        if let Some(a) = self.cmd.arg() {
            let _ = write!(out, "{a}");
        }
        out.push(b'\r');
    }

    /// The wire form as a new buffer.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(12);
        self.encode(&mut v);
        v
    }

    /// Parses one command line (without its CR) as a drive does: spaces ignored, any case.
    pub fn parse(line: &[u8]) -> Result<Command, DriveError> {
        let text: Vec<u8> = line
            .iter()
            .filter(|b| **b != b' ')
            .map(|b| b.to_ascii_uppercase())
            .collect();
        let digits = text.iter().take_while(|b| b.is_ascii_digit()).count();
        let node = match digits {
            0 => None,
            _ => Some(
                ascii_number(&text[..digits])
                    .and_then(|n| u8::try_from(n).ok())
                    .ok_or(DriveError::InvalidParameter)?,
            ),
        };
        let rest = &text[digits..];
        let letters = rest.iter().take_while(|b| b.is_ascii_uppercase()).count();
        let (name, arg) = rest.split_at(letters);
        let arg = if arg.is_empty() {
            None
        } else {
            Some(ascii_number(arg).ok_or(DriveError::InvalidParameter)?)
        };
        let cmd = cmd_from(name, arg)?;
        Ok(Command { node, cmd })
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let b = self.to_bytes();
        write!(f, "{}", String::from_utf8_lossy(&b[..b.len() - 1]))
    }
}

fn ascii_number(s: &[u8]) -> Option<i64> {
    // At most 10 digits and a sign keep every accepted value inside i64 and every useful one inside i32.
    if s.len() > 11 {
        return None;
    }
    std::str::from_utf8(s).ok()?.parse().ok()
}

fn cmd_from(name: &[u8], arg: Option<i64>) -> Result<Cmd, DriveError> {
    use DriveError::InvalidParameter as Bad;
    let i32_arg = || arg.and_then(|a| i32::try_from(a).ok()).ok_or(Bad);
    let u32_arg = || arg.and_then(|a| u32::try_from(a).ok()).ok_or(Bad);
    let u8_arg = || arg.and_then(|a| u8::try_from(a).ok()).ok_or(Bad);
    let none = |c: Cmd| if arg.is_none() { Ok(c) } else { Err(Bad) };
    match name {
        b"EN" => none(Cmd::En),
        b"DI" => none(Cmd::Di),
        b"LA" => Ok(Cmd::La(i32_arg()?)),
        b"LR" => Ok(Cmd::Lr(i32_arg()?)),
        b"M" => none(Cmd::M),
        b"V" => Ok(Cmd::V(i32_arg()?)),
        b"HO" => match arg {
            None => Ok(Cmd::Ho(None)),
            Some(_) => Ok(Cmd::Ho(Some(i32_arg()?))),
        },
        b"SP" => Ok(Cmd::Sp(u32_arg()?)),
        b"AC" => Ok(Cmd::Ac(u32_arg()?)),
        b"DEC" => Ok(Cmd::Dec(u32_arg()?)),
        b"LL" => Ok(Cmd::Ll(i32_arg()?)),
        b"APL" => match u8_arg()? {
            0 => Ok(Cmd::Apl(false)),
            1 => Ok(Cmd::Apl(true)),
            _ => Err(Bad),
        },
        b"ANSW" => match u8_arg()? {
            a @ 0..=2 => Ok(Cmd::Answ(a)),
            _ => Err(Bad),
        },
        b"NODEADR" => Ok(Cmd::NodeAdr(u8_arg()?)),
        b"POS" => none(Cmd::Pos),
        b"TPOS" => none(Cmd::Tpos),
        b"GN" => none(Cmd::Gn),
        b"OST" => none(Cmd::Ost),
        b"GST" => none(Cmd::Gst),
        b"CST" => none(Cmd::Cst),
        b"VER" => none(Cmd::Ver),
        b"GTYP" => none(Cmd::Gtyp),
        b"HL" => Ok(Cmd::Hl(u8_arg()?)),
        b"GOHOSEQ" => none(Cmd::GoHoSeq),
        _ => Err(DriveError::UnknownCommand),
    }
}

/// The error strings a drive sends back (manual, "ANSW2").
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DriveError {
    #[error("Unknown command")]
    UnknownCommand,
    #[error("Invalid parameter")]
    InvalidParameter,
    #[error("Command not available")]
    CommandNotAvailable,
    /// The manual prints an en dash; drives on the wire are ASCII, so the hyphen form is what we send and
    /// either is accepted.
    #[error("Overtemperature - drive disabled")]
    Overtemperature,
}

impl DriveError {
    pub const ALL: [DriveError; 4] = [
        DriveError::UnknownCommand,
        DriveError::InvalidParameter,
        DriveError::CommandNotAvailable,
        DriveError::Overtemperature,
    ];
}

/// One line from the drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// `OK` (answer mode 2).
    Ok,
    /// A query's value.
    Value(i64),
    /// Asynchronous notification: `p` (position reached), `v` (speed reached).
    Notify(u8),
    Error(DriveError),
    /// Any other line of printable ASCII: a text answer (`VER`, `GTYP`).
    Text(Text),
}

/// A text answer, held inline so that a `Reply` stays `Copy`.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Text {
    len: u8,
    bytes: [u8; MAX_REPLY_LINE],
}

impl Text {
    /// A non-empty line of printable ASCII that fits a reply line.
    pub fn new(line: &[u8]) -> Option<Text> {
        if line.is_empty()
            || line.len() > MAX_REPLY_LINE
            || !line.iter().all(|b| (0x20..0x7F).contains(b))
        {
            return None;
        }
        let mut bytes = [0; MAX_REPLY_LINE];
        bytes[..line.len()].copy_from_slice(line);
        Some(Text {
            len: line.len() as u8,
            bytes,
        })
    }

    pub fn as_str(&self) -> &str {
        // Only printable ASCII gets in.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or_default()
    }
}

impl fmt::Debug for Text {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl fmt::Display for Text {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Reply {
    /// Appends the wire form with its CR LF.
    pub fn encode(&self, out: &mut Vec<u8>) {
        use std::io::Write;
        let _ = match self {
            Reply::Ok => write!(out, "OK"),
            Reply::Value(v) => write!(out, "{v}"),
            Reply::Notify(c) => write!(out, "{}", *c as char),
            Reply::Error(e) => write!(out, "{e}"),
            Reply::Text(t) => write!(out, "{t}"),
        };
        out.extend_from_slice(b"\r\n");
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(12);
        self.encode(&mut v);
        v
    }

    /// Parses one reply line without its CR LF.
    pub fn parse(line: &[u8]) -> Option<Reply> {
        match line {
            b"OK" => return Some(Reply::Ok),
            [c @ (b'p' | b'v')] => return Some(Reply::Notify(*c)),
            _ => {}
        }
        if let Some(v) = ascii_number(line) {
            return Some(Reply::Value(v));
        }
        if line.starts_with(b"Overtemperature") {
            return Some(Reply::Error(DriveError::Overtemperature));
        }
        DriveError::ALL
            .into_iter()
            .find(|e| e.to_string().as_bytes() == line)
            .map(Reply::Error)
            .or_else(|| Text::new(line).map(Reply::Text))
    }

    /// The answer as text, whatever its form (a drive's type may come as a number).
    pub fn text(&self) -> String {
        let mut b = self.to_bytes();
        b.truncate(b.len() - 2);
        String::from_utf8_lossy(&b).into_owned()
    }
}

/// Longest reply line the parser accepts (the longest drive string is 34 bytes in UTF-8); longer is garbage.
pub const MAX_REPLY_LINE: usize = 48;

/// Counts of what the reply parser threw away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplyStats {
    pub replies: u64,
    /// Lines that ended in CR LF but were not a reply, or were too long.
    pub garbage_lines: u64,
    /// Bytes discarded (in garbage lines, or overlong runs).
    pub garbage_bytes: u64,
}

/// Streaming reply parser: feed it any chunks; it yields a reply per CR LF line and resynchronises on the next
/// CR LF after anything it cannot read.
#[derive(Debug, Default)]
pub struct ReplyParser {
    line: Vec<u8>,
    /// The current line is overlong: skip to its CR LF.
    skipping: bool,
    stats: ReplyStats,
}

impl ReplyParser {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn stats(&self) -> ReplyStats {
        self.stats
    }

    /// True when no partial line is buffered.
    pub fn is_idle(&self) -> bool {
        self.line.is_empty() && !self.skipping
    }

    /// Drops any partial line (before a new query, so stale bytes cannot answer it); counted as garbage.
    pub fn reset(&mut self) {
        if !self.is_idle() {
            self.stats.garbage_lines += 1;
            self.stats.garbage_bytes += self.line.len() as u64;
        }
        self.line.clear();
        self.skipping = false;
    }

    /// Feeds bytes; calls `f` for each complete reply, in order.
    pub fn push(&mut self, bytes: &[u8], mut f: impl FnMut(Reply)) {
        for &b in bytes {
            if b == b'\n' && self.line.last() == Some(&b'\r') {
                self.line.pop();
                if self.skipping {
                    self.stats.garbage_lines += 1;
                    self.stats.garbage_bytes += self.line.len() as u64 + 2;
                } else if let Some(r) = Reply::parse(&self.line) {
                    self.stats.replies += 1;
                    f(r);
                } else {
                    self.stats.garbage_lines += 1;
                    self.stats.garbage_bytes += self.line.len() as u64 + 2;
                }
                self.line.clear();
                self.skipping = false;
                continue;
            }
            if self.line.len() > MAX_REPLY_LINE {
                // Keep only the last byte, which may be the CR of the line end.
                self.skipping = true;
                self.stats.garbage_bytes += self.line.len() as u64 - 1;
                let last = self.line[self.line.len() - 1];
                self.line.clear();
                self.line.push(last);
            }
            self.line.push(b);
        }
    }
}

/// Counts of what the command splitter threw away (the drive side).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CommandStats {
    pub lines: u64,
    pub overlong: u64,
}

/// Longest command line a drive accepts; longer lines are dropped whole.
pub const MAX_COMMAND_LINE: usize = 32;

/// Splits the host's byte stream into command lines at CR (what a drive does). LF is ignored, so `LA5\n\r`
/// (as some drivers send) works.
#[derive(Debug, Default)]
pub struct CommandSplitter {
    line: Vec<u8>,
    overlong: bool,
    stats: CommandStats,
}

impl CommandSplitter {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn stats(&self) -> CommandStats {
        self.stats
    }

    /// Feeds one byte; returns a finished line (without CR) when this byte ends one.
    pub fn push(&mut self, b: u8) -> Option<Vec<u8>> {
        match b {
            b'\r' => {
                let line = std::mem::take(&mut self.line);
                if std::mem::take(&mut self.overlong) {
                    self.stats.overlong += 1;
                    None
                } else {
                    self.stats.lines += 1;
                    Some(line)
                }
            }
            b'\n' => None,
            _ if self.line.len() >= MAX_COMMAND_LINE => {
                self.overlong = true;
                None
            }
            _ => {
                self.line.push(b);
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse_all(p: &mut ReplyParser, bytes: &[u8]) -> Vec<Reply> {
        let mut v = Vec::new();
        p.push(bytes, |r| v.push(r));
        v
    }

    #[test]
    fn commands_encode_as_the_manual_writes_them() {
        assert_eq!(Command::to(3, Cmd::La(-1200)).to_bytes(), b"3LA-1200\r");
        assert_eq!(Command::broadcast(Cmd::M).to_bytes(), b"M\r");
        assert_eq!(Command::to(12, Cmd::Pos).to_bytes(), b"12POS\r");
        assert_eq!(Command::to(1, Cmd::Answ(0)).to_bytes(), b"1ANSW0\r");
        assert_eq!(Command::to(1, Cmd::Ho(None)).to_bytes(), b"1HO\r");
        assert_eq!(Command::to(1, Cmd::Apl(true)).to_bytes(), b"1APL1\r");
        assert_eq!(Command::broadcast(Cmd::V(0)).to_string(), "V0");
    }

    #[test]
    fn commands_parse_with_spaces_and_any_case() {
        let c = Command::parse(b"3 la -1200").unwrap();
        assert_eq!(c, Command::to(3, Cmd::La(-1200)));
        assert_eq!(
            Command::parse(b"pos").unwrap(),
            Command::broadcast(Cmd::Pos)
        );
        assert_eq!(
            Command::parse(b"2NODEADR7").unwrap(),
            Command::to(2, Cmd::NodeAdr(7))
        );
        assert_eq!(Command::parse(b"1DEC300").unwrap().cmd, Cmd::Dec(300));
        assert_eq!(Command::parse(b"1XYZ"), Err(DriveError::UnknownCommand));
        assert_eq!(Command::parse(b"1LA"), Err(DriveError::InvalidParameter));
        assert_eq!(Command::parse(b"1LA12x"), Err(DriveError::InvalidParameter));
        assert_eq!(Command::parse(b"1EN5"), Err(DriveError::InvalidParameter));
        assert_eq!(Command::parse(b"1ANSW3"), Err(DriveError::InvalidParameter));
        assert_eq!(Command::parse(b"300POS"), Err(DriveError::InvalidParameter));
        assert_eq!(
            Command::parse(b"1LA99999999999"),
            Err(DriveError::InvalidParameter)
        );
    }

    #[test]
    fn every_command_round_trips() {
        let all = [
            Cmd::En,
            Cmd::Di,
            Cmd::La(i32::MIN),
            Cmd::Lr(7),
            Cmd::M,
            Cmd::V(-300),
            Cmd::Ho(Some(-5)),
            Cmd::Ho(None),
            Cmd::Sp(8000),
            Cmd::Ac(500),
            Cmd::Dec(400),
            Cmd::Ll(-44000),
            Cmd::Apl(false),
            Cmd::Answ(2),
            Cmd::NodeAdr(255),
            Cmd::Pos,
            Cmd::Tpos,
            Cmd::Gn,
            Cmd::Ost,
            Cmd::Gst,
            Cmd::Cst,
            Cmd::Ver,
            Cmd::Gtyp,
            Cmd::Hl(home_input::INDEX),
            Cmd::GoHoSeq,
        ];
        for cmd in all {
            for node in [None, Some(0), Some(9), Some(255)] {
                let c = Command { node, cmd };
                let b = c.to_bytes();
                assert_eq!(b.last(), Some(&b'\r'));
                assert_eq!(Command::parse(&b[..b.len() - 1]), Ok(c), "{c}");
            }
        }
    }

    #[test]
    fn replies_from_the_manual() {
        let mut p = ReplyParser::new();
        // `POS\r` → `98956\r\n` (manual example).
        assert_eq!(parse_all(&mut p, b"98956\r\n"), [Reply::Value(98956)]);
        assert_eq!(
            parse_all(&mut p, b"OK\r\n-42\r\np\r\nUnknown command\r\n"),
            [
                Reply::Ok,
                Reply::Value(-42),
                Reply::Notify(b'p'),
                Reply::Error(DriveError::UnknownCommand)
            ]
        );
        // The manual's own spelling with an en dash (UTF-8 E2 80 93).
        assert_eq!(
            parse_all(&mut p, "Overtemperature – drive disabled\r\n".as_bytes()),
            [Reply::Error(DriveError::Overtemperature)]
        );
        assert_eq!(p.stats().garbage_lines, 0);
        assert_eq!(p.stats().replies, 6);
    }

    #[test]
    fn reply_encoding_parses_back() {
        for r in [
            Reply::Ok,
            Reply::Value(i32::MIN.into()),
            Reply::Notify(b'v'),
            Reply::Error(DriveError::CommandNotAvailable),
            Reply::Error(DriveError::Overtemperature),
            Reply::Error(DriveError::InvalidParameter),
        ] {
            let mut p = ReplyParser::new();
            assert_eq!(parse_all(&mut p, &r.to_bytes()), [r]);
        }
    }

    #[test]
    fn text_answers_are_kept_and_unprintable_lines_are_garbage() {
        let mut p = ReplyParser::new();
        let got = parse_all(&mut p, b"MCDC3003S\r\nVersion 3.1\r\n\x01x\r\n");
        assert_eq!(got.len(), 2, "{got:?}");
        assert_eq!(got[0].text(), "MCDC3003S");
        assert!(matches!(got[1], Reply::Text(t) if t.as_str() == "Version 3.1"));
        assert_eq!(p.stats().garbage_lines, 1);
        assert_eq!(
            Reply::Value(-42).text(),
            "-42",
            "a type may come as a number"
        );
        assert_eq!(Command::to(2, Cmd::GoHoSeq).to_bytes(), b"2GOHOSEQ\r");
        assert_eq!(Command::to(2, Cmd::Hl(1)).to_bytes(), b"2HL1\r");
    }

    #[test]
    fn replies_split_across_chunks() {
        let mut p = ReplyParser::new();
        let mut got = Vec::new();
        for b in b"123\r\n-7\r\n" {
            p.push(&[*b], |r| got.push(r));
        }
        assert_eq!(got, [Reply::Value(123), Reply::Value(-7)]);
        assert!(p.is_idle());
    }

    #[test]
    fn garbage_is_counted_and_the_stream_resyncs() {
        let mut p = ReplyParser::new();
        let got = parse_all(&mut p, b"\x00\xff12\r\n\r55\r\n");
        // `\0\xff12` is not a reply; `\r55` is not either (a stray CR); the stream is clean from there.
        assert_eq!(got, []);
        assert_eq!(p.stats().garbage_lines, 2);
        assert_eq!(parse_all(&mut p, b"OK\r\n"), [Reply::Ok]);
        // A lone LF does not end a line; the CR LF after it does.
        assert_eq!(parse_all(&mut p, b"1\n2\r\n3\r\n"), [Reply::Value(3)]);
        assert_eq!(p.stats().garbage_lines, 3);
    }

    #[test]
    fn overlong_line_is_skipped_whole() {
        let mut p = ReplyParser::new();
        let mut bytes = vec![b'7'; 500];
        bytes.extend_from_slice(b"\r\n42\r\n");
        assert_eq!(parse_all(&mut p, &bytes), [Reply::Value(42)]);
        assert_eq!(p.stats().garbage_lines, 1);
        assert_eq!(p.stats().garbage_bytes, 502);
    }

    #[test]
    fn overlong_line_ending_at_the_boundary_still_resyncs() {
        let mut p = ReplyParser::new();
        let mut bytes = vec![b'x'; MAX_REPLY_LINE + 1];
        bytes.extend_from_slice(b"\r\n9\r\n");
        assert_eq!(parse_all(&mut p, &bytes), [Reply::Value(9)]);
    }

    #[test]
    fn reset_drops_a_partial_line() {
        let mut p = ReplyParser::new();
        assert_eq!(parse_all(&mut p, b"12"), []);
        p.reset();
        assert_eq!(parse_all(&mut p, b"34\r\n"), [Reply::Value(34)]);
        assert_eq!(p.stats().garbage_lines, 1);
    }

    #[test]
    fn splitter_cuts_at_cr_and_drops_overlong_lines() {
        let mut s = CommandSplitter::new();
        let mut lines = Vec::new();
        let mut input = b"1LA5\n\r2POS\r".to_vec();
        input.extend(vec![b'9'; 100]);
        input.extend_from_slice(b"\rM\r");
        for b in input {
            lines.extend(s.push(b));
        }
        assert_eq!(lines, [b"1LA5".to_vec(), b"2POS".to_vec(), b"M".to_vec()]);
        assert_eq!(s.stats().overlong, 1);
    }
}
