//! The streaming reply parser on arbitrary bytes, fed whole and in two chunks: it never panics, the two
//! feedings agree, every reply came from a CR LF line, and nothing is counted twice.
#![no_main]

#[path = "../../../services/motor/src/codec.rs"]
#[allow(dead_code)]
mod codec;

use codec::{Command, CommandSplitter, Reply, ReplyParser};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&cut, bytes)) = data.split_first() else {
        return;
    };
    let mut whole = ReplyParser::new();
    let mut a: Vec<Reply> = Vec::new();
    whole.push(bytes, |r| a.push(r));
    let mut split = ReplyParser::new();
    let mut b: Vec<Reply> = Vec::new();
    let cut = usize::from(cut).min(bytes.len());
    split.push(&bytes[..cut], |r| b.push(r));
    split.push(&bytes[cut..], |r| b.push(r));
    assert_eq!(a, b, "chunking changed the replies");
    assert_eq!(whole.stats(), split.stats());
    let line_ends = bytes.windows(2).filter(|w| w == b"\r\n").count() as u64;
    let s = whole.stats();
    assert!(s.replies + s.garbage_lines <= line_ends);
    assert!(s.garbage_bytes <= bytes.len() as u64);
    assert_eq!(s.replies, a.len() as u64);
    // Every reply re-encodes to a line that parses back to itself.
    for r in &a {
        let mut p = ReplyParser::new();
        let mut again = Vec::new();
        p.push(&r.to_bytes(), |x| again.push(x));
        assert_eq!(again, [*r]);
    }
    // The drive side: the same bytes as commands never panic, and what parses re-encodes to itself.
    let mut sp = CommandSplitter::new();
    for line in bytes.iter().filter_map(|b| sp.push(*b)) {
        if let Ok(c) = Command::parse(&line) {
            let enc = c.to_bytes();
            assert_eq!(Command::parse(&enc[..enc.len() - 1]), Ok(c));
        }
    }
});
