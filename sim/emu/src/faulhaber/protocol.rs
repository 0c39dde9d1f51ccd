//! The emulated drive's reading of the RS232 ASCII syntax, written from the protocols reference
//! (docs/protocols.md, Faulhaber) and not from gaze-motor's codec, so that driver and emulator are two
//! readings of the manual and a gap in one shows against the other.
//!
//! A command line is `[node]MNEMONIC[argument]` ended by CR; spaces are ignored, case does not matter, LF
//! is dropped. An answer is ASCII ended by CR LF.

/// Every command the emulated MCDC 3003 knows (the conformance table in docs/protocols.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    En,
    Di,
    La,
    Lr,
    M,
    V,
    Ho,
    Sp,
    Gsp,
    Ac,
    Gac,
    Dec,
    Gdec,
    Ll,
    Apl,
    Gpl,
    Gnl,
    Answ,
    NodeAdr,
    GNodeAdr,
    Baud,
    Save,
    EepSav,
    Pos,
    Tpos,
    Gn,
    Gv,
    Ost,
    Cst,
    Gst,
    Ver,
    Gtyp,
    Gser,
    Np,
    NpOff,
    Nv,
    NvOff,
    Hl,
    GoHoSeq,
}

/// Whether a command takes an argument.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Arg {
    None,
    Optional,
    Required,
}

/// The mnemonics as the manual spells them.
const TABLE: [(&str, Op, Arg); 39] = [
    ("EN", Op::En, Arg::None),
    ("DI", Op::Di, Arg::None),
    ("LA", Op::La, Arg::Required),
    ("LR", Op::Lr, Arg::Required),
    ("M", Op::M, Arg::None),
    ("V", Op::V, Arg::Required),
    ("HO", Op::Ho, Arg::Optional),
    ("SP", Op::Sp, Arg::Required),
    ("GSP", Op::Gsp, Arg::None),
    ("AC", Op::Ac, Arg::Required),
    ("GAC", Op::Gac, Arg::None),
    ("DEC", Op::Dec, Arg::Required),
    ("GDEC", Op::Gdec, Arg::None),
    ("LL", Op::Ll, Arg::Required),
    ("APL", Op::Apl, Arg::Required),
    ("GPL", Op::Gpl, Arg::None),
    ("GNL", Op::Gnl, Arg::None),
    ("ANSW", Op::Answ, Arg::Required),
    ("NODEADR", Op::NodeAdr, Arg::Required),
    ("GNODEADR", Op::GNodeAdr, Arg::None),
    ("BAUD", Op::Baud, Arg::Required),
    ("SAVE", Op::Save, Arg::None),
    ("EEPSAV", Op::EepSav, Arg::None),
    ("POS", Op::Pos, Arg::None),
    ("TPOS", Op::Tpos, Arg::None),
    ("GN", Op::Gn, Arg::None),
    ("GV", Op::Gv, Arg::None),
    ("OST", Op::Ost, Arg::None),
    ("CST", Op::Cst, Arg::None),
    ("GST", Op::Gst, Arg::None),
    ("VER", Op::Ver, Arg::None),
    ("GTYP", Op::Gtyp, Arg::None),
    ("GSER", Op::Gser, Arg::None),
    ("NP", Op::Np, Arg::Optional),
    ("NPOFF", Op::NpOff, Arg::None),
    ("NV", Op::Nv, Arg::Required),
    ("NVOFF", Op::NvOff, Arg::None),
    ("HL", Op::Hl, Arg::Required),
    ("GOHOSEQ", Op::GoHoSeq, Arg::None),
];

impl Op {
    /// A query answers with its value in every answer mode; any other command is confirmed only in `ANSW2`.
    pub fn is_query(self) -> bool {
        matches!(
            self,
            Op::Gsp
                | Op::Gac
                | Op::Gdec
                | Op::Gpl
                | Op::Gnl
                | Op::GNodeAdr
                | Op::Pos
                | Op::Tpos
                | Op::Gn
                | Op::Gv
                | Op::Ost
                | Op::Cst
                | Op::Gst
                | Op::Ver
                | Op::Gtyp
                | Op::Gser
        )
    }
}

/// One parsed command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Request {
    /// `None`: every drive on the line.
    pub node: Option<u8>,
    pub op: Op,
    pub arg: Option<i64>,
}

/// The error answers of the manual ("ANSW2").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    UnknownCommand,
    InvalidParameter,
    NotAvailable,
    Overtemperature,
}

impl Refusal {
    /// The manual prints the overtemperature text with an en dash; a drive's line is ASCII, so the
    /// emulator sends a hyphen (gaze-motor accepts either).
    pub fn text(self) -> &'static str {
        match self {
            Refusal::UnknownCommand => "Unknown command",
            Refusal::InvalidParameter => "Invalid parameter",
            Refusal::NotAvailable => "Command not available",
            Refusal::Overtemperature => "Overtemperature - drive disabled",
        }
    }
}

/// A line that did not parse, and the node it names if that much was readable (that drive answers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unparsed {
    pub node: Option<u8>,
    pub refusal: Refusal,
}

/// Arguments are at most 10 digits and a sign, as the drive's 32-bit parameters need.
const MAX_ARG_CHARS: usize = 11;

/// Parses one line (without its CR).
pub fn parse(line: &[u8]) -> Result<Request, Unparsed> {
    let text: Vec<u8> = line
        .iter()
        .filter(|b| **b != b' ')
        .map(u8::to_ascii_uppercase)
        .collect();
    let digits = text.iter().take_while(|b| b.is_ascii_digit()).count();
    let node = match digits {
        0 => None,
        _ => match number(&text[..digits]).and_then(|n| u8::try_from(n).ok()) {
            Some(n) => Some(n),
            None => {
                return Err(Unparsed {
                    node: None,
                    refusal: Refusal::InvalidParameter,
                });
            }
        },
    };
    let refuse = |refusal| Unparsed { node, refusal };
    let rest = &text[digits..];
    let letters = rest.iter().take_while(|b| b.is_ascii_alphabetic()).count();
    let (name, arg_text) = rest.split_at(letters);
    let &(_, op, rule) = TABLE
        .iter()
        .find(|(n, _, _)| n.as_bytes() == name)
        .ok_or(refuse(Refusal::UnknownCommand))?;
    let arg = match arg_text {
        [] => None,
        t => Some(number(t).ok_or(refuse(Refusal::InvalidParameter))?),
    };
    match (rule, arg) {
        (Arg::None, Some(_)) | (Arg::Required, None) => Err(refuse(Refusal::InvalidParameter)),
        _ => Ok(Request { node, op, arg }),
    }
}

fn number(s: &[u8]) -> Option<i64> {
    if s.len() > MAX_ARG_CHARS {
        return None;
    }
    std::str::from_utf8(s).ok()?.parse().ok()
}

/// What a drive sends back.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Answer {
    Ok,
    Value(i64),
    Text(String),
    /// An asynchronous response: `p` (position reached, homing done), `v` (speed reached).
    Notify(u8),
    Refusal(Refusal),
    /// `SAVE`/`EEPSAV` done.
    EepromDone,
}

impl Answer {
    /// Appends the line with its CR LF.
    pub fn write(&self, out: &mut Vec<u8>) {
        match self {
            Answer::Ok => out.extend_from_slice(b"OK"),
            Answer::Value(v) => out.extend_from_slice(v.to_string().as_bytes()),
            Answer::Text(t) => out.extend_from_slice(t.as_bytes()),
            Answer::Notify(c) => out.push(*c),
            Answer::Refusal(r) => out.extend_from_slice(r.text().as_bytes()),
            Answer::EepromDone => out.extend_from_slice(b"EEPROM writing done"),
        }
        out.extend_from_slice(b"\r\n");
    }
}

/// Longest command line a drive takes (emulator: the reference gives none); a longer one is dropped whole.
pub const MAX_LINE: usize = 32;

/// Cuts the host's bytes into lines at CR, dropping LF (some drivers send `LA5\n\r`) and overlong lines.
#[derive(Debug, Default)]
pub struct LineSplitter {
    line: Vec<u8>,
    overlong: bool,
}

impl LineSplitter {
    /// Feeds one byte; a finished line (without its CR) when this byte ends one.
    pub fn push(&mut self, b: u8) -> Option<Vec<u8>> {
        match b {
            b'\r' => {
                let line = std::mem::take(&mut self.line);
                (!std::mem::take(&mut self.overlong)).then_some(line)
            }
            b'\n' => None,
            _ if self.line.len() >= MAX_LINE => {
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

    fn req(node: Option<u8>, op: Op, arg: Option<i64>) -> Result<Request, Unparsed> {
        Ok(Request { node, op, arg })
    }

    #[test]
    fn node_mnemonic_and_argument_with_spaces_in_any_case() {
        assert_eq!(parse(b"3LA-1200"), req(Some(3), Op::La, Some(-1200)));
        assert_eq!(parse(b" 1 np "), req(Some(1), Op::Np, None));
        assert_eq!(parse(b"np 1000"), req(None, Op::Np, Some(1000)));
        assert_eq!(parse(b"2npoff"), req(Some(2), Op::NpOff, None));
        assert_eq!(parse(b"GOHOSEQ"), req(None, Op::GoHoSeq, None));
        assert_eq!(parse(b"12gnodeadr"), req(Some(12), Op::GNodeAdr, None));
        assert_eq!(parse(b"BAUD19200"), req(None, Op::Baud, Some(19200)));
        assert_eq!(parse(b"1ho"), req(Some(1), Op::Ho, None));
        assert_eq!(parse(b"1HO-5"), req(Some(1), Op::Ho, Some(-5)));
    }

    #[test]
    fn refusals_name_the_node_they_came_for() {
        let unknown = |node| {
            Err(Unparsed {
                node,
                refusal: Refusal::UnknownCommand,
            })
        };
        let invalid = |node| {
            Err(Unparsed {
                node,
                refusal: Refusal::InvalidParameter,
            })
        };
        assert_eq!(parse(b"1GU"), unknown(Some(1)));
        assert_eq!(parse(b"FOO"), unknown(None));
        assert_eq!(parse(b"1LA"), invalid(Some(1)), "argument required");
        assert_eq!(parse(b"1EN5"), invalid(Some(1)), "no argument taken");
        assert_eq!(parse(b"1LA12x"), invalid(Some(1)));
        assert_eq!(parse(b"1LA999999999999"), invalid(Some(1)));
        assert_eq!(parse(b"300POS"), invalid(None), "no such node number");
    }

    #[test]
    fn every_mnemonic_parses_to_its_op() {
        for (name, op, rule) in TABLE {
            let line = match rule {
                Arg::Required => format!("7{name}1"),
                _ => format!("7{name}"),
            };
            assert_eq!(parse(line.as_bytes()).map(|r| r.op), Ok(op), "{line}");
        }
    }

    #[test]
    fn answers_end_in_cr_lf() {
        let all = [
            (Answer::Ok, "OK\r\n"),
            (Answer::Value(-98956), "-98956\r\n"),
            (Answer::Text("MCDC3003S".into()), "MCDC3003S\r\n"),
            (Answer::Notify(b'p'), "p\r\n"),
            (
                Answer::Refusal(Refusal::NotAvailable),
                "Command not available\r\n",
            ),
            (Answer::EepromDone, "EEPROM writing done\r\n"),
        ];
        for (a, text) in all {
            let mut out = Vec::new();
            a.write(&mut out);
            assert_eq!(String::from_utf8(out).unwrap(), text);
        }
    }

    #[test]
    fn the_splitter_cuts_at_cr_drops_lf_and_overlong_lines() {
        let mut s = LineSplitter::default();
        let mut input = b"1LA5\n\r2POS\r".to_vec();
        input.extend([b'9'; 40]);
        input.extend_from_slice(b"\rM\r");
        let lines: Vec<Vec<u8>> = input.into_iter().filter_map(|b| s.push(b)).collect();
        assert_eq!(lines, [b"1LA5".to_vec(), b"2POS".to_vec(), b"M".to_vec()]);
    }
}
