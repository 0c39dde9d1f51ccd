//! The Faulhaber codec against byte sequences written out by hand (from the manual's syntax and examples),
//! and properties: no byte stream panics the parsers, and replies embedded in line noise are all recovered.

use gaze_motor::codec::{Cmd, Command, CommandSplitter, DriveError, Reply, ReplyParser};
use proptest::prelude::*;

fn replies(bytes: &[u8]) -> (Vec<Reply>, ReplyParser) {
    let mut p = ReplyParser::new();
    let mut v = Vec::new();
    p.push(bytes, |r| v.push(r));
    (v, p)
}

#[test]
fn command_bytes_as_on_the_wire() {
    // `[node]CMD[arg]CR`, CR = 0x0D.
    assert_eq!(
        Command::to(1, Cmd::La(8540)).to_bytes(),
        [0x31, 0x4C, 0x41, 0x38, 0x35, 0x34, 0x30, 0x0D]
    );
    assert_eq!(Command::broadcast(Cmd::M).to_bytes(), [0x4D, 0x0D]);
    assert_eq!(Command::to(2, Cmd::Answ(0)).to_bytes(), *b"2ANSW0\x0D");
    assert_eq!(
        Command::to(3, Cmd::NodeAdr(4)).to_bytes(),
        *b"3NODEADR4\x0D"
    );
    assert_eq!(Command::to(1, Cmd::Sp(7500)).to_bytes(), *b"1SP7500\x0D");
    assert_eq!(Command::to(1, Cmd::Ac(4170)).to_bytes(), *b"1AC4170\x0D");
    assert_eq!(Command::to(1, Cmd::Dec(4170)).to_bytes(), *b"1DEC4170\x0D");
    assert_eq!(
        Command::to(1, Cmd::Ll(-44714)).to_bytes(),
        *b"1LL-44714\x0D"
    );
    assert_eq!(Command::to(5, Cmd::Lr(-3)).to_bytes(), *b"5LR-3\x0D");
    assert_eq!(Command::broadcast(Cmd::V(0)).to_bytes(), *b"V0\x0D");
    assert_eq!(Command::to(1, Cmd::Ho(Some(0))).to_bytes(), *b"1HO0\x0D");
    for (cmd, text) in [
        (Cmd::En, "EN"),
        (Cmd::Di, "DI"),
        (Cmd::Pos, "POS"),
        (Cmd::Tpos, "TPOS"),
        (Cmd::Gn, "GN"),
        (Cmd::Ost, "OST"),
        (Cmd::Gst, "GST"),
    ] {
        assert_eq!(
            Command::to(9, cmd).to_bytes(),
            format!("9{text}\r").into_bytes()
        );
    }
}

#[test]
fn commands_as_a_terminal_user_types_them() {
    // "Spaces are ignored and case does not matter."
    assert_eq!(
        Command::parse(b"1 la 100").unwrap(),
        Command::to(1, Cmd::La(100))
    );
    assert_eq!(Command::parse(b"en").unwrap(), Command::broadcast(Cmd::En));
    // A UC3M-style `LA5\n\r`: the LF is dropped by the splitter.
    let mut s = CommandSplitter::new();
    let lines: Vec<Vec<u8>> = b"LA5\n\r".iter().filter_map(|b| s.push(*b)).collect();
    assert_eq!(lines, [b"LA5".to_vec()]);
}

#[test]
fn replies_as_on_the_wire() {
    // `POS\r` → `98956\r\n` (the manual's example).
    let (r, _) = replies(&[0x39, 0x38, 0x39, 0x35, 0x36, 0x0D, 0x0A]);
    assert_eq!(r, [Reply::Value(98956)]);
    let (r, p) = replies(
        b"OK\r\nUnknown command\r\nInvalid parameter\r\nCommand not available\r\n\
          Overtemperature - drive disabled\r\n-12\r\np\r\nv\r\n",
    );
    assert_eq!(
        r,
        [
            Reply::Ok,
            Reply::Error(DriveError::UnknownCommand),
            Reply::Error(DriveError::InvalidParameter),
            Reply::Error(DriveError::CommandNotAvailable),
            Reply::Error(DriveError::Overtemperature),
            Reply::Value(-12),
            Reply::Notify(b'p'),
            Reply::Notify(b'v'),
        ]
    );
    assert_eq!(p.stats().garbage_lines, 0);
}

#[test]
fn a_collision_is_garbage_and_the_next_reply_is_clean() {
    let (r, p) = replies(b"\xff\xff\xff\xff\xff\xff\r\n4711\r\n");
    assert_eq!(r, [Reply::Value(4711)]);
    assert_eq!(p.stats().garbage_lines, 1);
    assert_eq!(p.stats().garbage_bytes, 8);
}

fn reply() -> impl Strategy<Value = Reply> {
    prop_oneof![
        Just(Reply::Ok),
        any::<i32>().prop_map(|v| Reply::Value(v.into())),
        prop_oneof![Just(b'p'), Just(b'v')].prop_map(Reply::Notify),
        (0..4usize).prop_map(|i| Reply::Error(DriveError::ALL[i])),
    ]
}

/// Line noise that cannot end a line (no LF), so every reply after it stays readable.
fn noise() -> impl Strategy<Value = Vec<u8>> {
    proptest::collection::vec(any::<u8>().prop_filter("no LF", |b| *b != b'\n'), 0..80)
}

proptest! {
    #[test]
    fn any_bytes_never_panic_the_parsers(bytes in proptest::collection::vec(any::<u8>(), 0..600), cut in 0usize..600) {
        let mut p = ReplyParser::new();
        let cut = cut.min(bytes.len());
        p.push(&bytes[..cut], |_| {});
        p.push(&bytes[cut..], |_| {});
        let s = p.stats();
        prop_assert!(s.garbage_bytes <= bytes.len() as u64);
        let mut sp = CommandSplitter::new();
        for line in bytes.iter().filter_map(|b| sp.push(*b)) {
            let _ = Command::parse(&line);
        }
    }

    /// Each reply preceded by noise and a CR LF (the resync point) is recovered, in order, whatever the
    /// chunking.
    #[test]
    fn replies_in_noise_are_all_recovered(items in proptest::collection::vec((noise(), reply()), 1..20), chunk in 1usize..40) {
        let mut bytes = Vec::new();
        for (n, r) in &items {
            bytes.extend_from_slice(n);
            bytes.extend_from_slice(b"\r\n");
            r.encode(&mut bytes);
        }
        let mut p = ReplyParser::new();
        let mut got = Vec::new();
        for c in bytes.chunks(chunk) {
            p.push(c, |r| got.push(r));
        }
        let want: Vec<Reply> = items.iter().map(|(_, r)| *r).collect();
        // A noise line can itself read as a reply (noise "12" is a value): the real replies are the
        // subsequence at the end of each item.
        let mut it = got.iter();
        for w in &want {
            prop_assert!(it.any(|g| g == w), "{w:?} lost: got {got:?}");
        }
    }

    #[test]
    fn commands_round_trip(node in proptest::option::of(any::<u8>()), v in any::<i32>()) {
        for cmd in [Cmd::La(v), Cmd::Lr(v), Cmd::V(v), Cmd::Ll(v)] {
            let c = Command { node, cmd };
            let b = c.to_bytes();
            prop_assert_eq!(Command::parse(&b[..b.len() - 1]), Ok(c));
        }
    }
}
