//! The two sides of the cross-process round trip (the gaze-roundtrip binary runs one; tests/tests/roundtrip.rs
//! starts both).
//!
//! `check` subscribes to every topic, serves the control service and, woken by events in a WaitSet, verifies
//! every message of a round field by field and in order, then acknowledges the round on `health`.
//! `send` waits for the checker, then sends one message of every type per round and waits for the ack,
//! so no subscriber buffer can overflow and any loss is a failure.

mod check;
mod expect;
mod send;

pub use check::check;
pub use send::send;

use gaze_common::msg::{Health, Name32};
use std::time::Duration;

/// How long either side waits for the other within one round.
const TIMEOUT: Duration = Duration::from_secs(20);
/// The checker's name on the bus and in its acknowledgements.
const CHECKER: &str = "roundtrip-check";

/// The checker's acknowledgement of `round` on `health` (round 0 = ready).
fn ack(round: u64) -> Health {
    Health {
        seq: round,
        name: Name32::new(CHECKER),
        ..Health::default()
    }
}

/// `h` is the checker's acknowledgement of `round` (the sender's own health messages share the topic).
fn acknowledges(h: &Health, round: u64) -> bool {
    h.name.as_str() == CHECKER && h.seq == round
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ack_is_the_checkers_and_for_its_round_only() {
        assert!(acknowledges(&ack(0), 0));
        assert!(acknowledges(&ack(7), 7));
        assert!(!acknowledges(&ack(7), 8));
        let sender = crate::health(7);
        assert_eq!(sender.seq, 7);
        assert!(
            !acknowledges(&sender, 7),
            "the sender's health message is no ack"
        );
    }
}
