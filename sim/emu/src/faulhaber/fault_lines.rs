//! Faults typed as text, one per line: `garbage [TEXT]`, `silence N`, `answer N`, `lose-target N`,
//! `overtemp N`, `cool N`, `power-cycle N`, `current-limit N`, `current-ok N` (N = node number).
//! gaze-emu-faulhaber reads them on its stdin, gaze-sim on the fault pipe in its run dir.

use super::{FaulhaberBus, Fault};
use std::io::BufRead;
use std::sync::Weak;

/// What a line that names no fault is told.
pub const USAGE: &str = "use garbage [TEXT], silence N, answer N, lose-target N, overtemp N, cool N, \
                         power-cycle N, current-limit N or current-ok N";

/// The fault a line names, if it names one.
pub fn parse(line: &str) -> Option<Fault> {
    let mut words = line.split_whitespace();
    let verb = words.next()?;
    if verb == "garbage" {
        let text: Vec<&str> = words.collect();
        let bytes = if text.is_empty() {
            b"\x00\xff#garbage\r\n".to_vec()
        } else {
            text.join(" ").into_bytes()
        };
        return Some(Fault::Garbage(bytes));
    }
    let node: u8 = words.next()?.parse().ok()?;
    if words.next().is_some() {
        return None;
    }
    match verb {
        "silence" => Some(Fault::Silence(node)),
        "answer" => Some(Fault::Answer(node)),
        "lose-target" => Some(Fault::LoseTarget(node)),
        "overtemp" => Some(Fault::Overtemperature(node)),
        "cool" => Some(Fault::Cool(node)),
        "power-cycle" => Some(Fault::PowerCycle(node)),
        "current-limit" => Some(Fault::CurrentLimit(node)),
        "current-ok" => Some(Fault::CurrentNormal(node)),
        _ => None,
    }
}

/// Injects the fault of every line `lines` gives into `bus` (while it lives), logging each; a line that
/// names none is logged with the usage and skipped. Returns when `lines` ends.
pub fn serve(lines: impl BufRead, bus: Weak<FaulhaberBus>) {
    for line in lines.lines().map_while(Result::ok) {
        match parse(&line) {
            Some(f) => {
                tracing::info!(?f, "fault injected");
                if let Some(bus) = bus.upgrade() {
                    bus.inject(f);
                }
            }
            None if line.trim().is_empty() => {}
            None => tracing::warn!(line, "unknown fault; {USAGE}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fault_has_its_line() {
        for (line, fault) in [
            ("silence 2", Fault::Silence(2)),
            ("answer 2", Fault::Answer(2)),
            ("lose-target 2", Fault::LoseTarget(2)),
            ("overtemp 3", Fault::Overtemperature(3)),
            ("cool 3", Fault::Cool(3)),
            ("power-cycle 4", Fault::PowerCycle(4)),
            ("  current-limit 5 ", Fault::CurrentLimit(5)),
            ("current-ok 5", Fault::CurrentNormal(5)),
            ("garbage 12 x", Fault::Garbage(b"12 x".to_vec())),
        ] {
            assert_eq!(parse(line), Some(fault), "{line}");
        }
        assert_eq!(parse("power-cycle"), None, "a node is needed");
        assert_eq!(parse("power-cycle 300"), None, "node numbers are bytes");
        assert_eq!(parse("power-cycle 2 3"), None, "one node a line");
        assert_eq!(parse("explode 1"), None);
    }
}
