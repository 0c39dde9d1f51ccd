//! Which commands may move the motors.
//!
//! - Who: eye commands are followed from one publisher at a time, the current fusion (`Gate`); another
//!   publisher's are ignored and counted, and so are the followed one's whose `seq` does not increase.
//! - What and when: a command is executed only if every value in it is finite and its origin time is
//!   within the deadline and not ahead of the motor's clock (`verdict`); otherwise the drives hold their
//!   last target.

use gaze_common::bus::PublisherId;
use gaze_common::msg::{EYE_JOINT_BASE, EyeCommand, JOINTS, NeckCommand};

/// How far ahead of the motor's clock a command's time may be. Every process stamps with the same
/// CLOCK_MONOTONIC, and a command's time is that of data read before it was sent, so a real command is
/// never ahead at all; a later one was made up, and would stretch its own freshness window.
pub const MAX_AHEAD_NS: u64 = 1_000_000;

/// What to do with a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Execute,
    /// Older than the deadline (age in ns): hold.
    Stale(u64),
    /// Stamped more than `MAX_AHEAD_NS` after now (by this many ns): hold.
    Future(u64),
    /// A non-finite angle or rate: hold.
    Invalid,
}

/// Checks `values` and the age of `t_ns` at `now_ns`. A zero time is maximally old.
pub fn verdict(
    values: impl IntoIterator<Item = f64>,
    t_ns: u64,
    now_ns: u64,
    deadline_ns: u64,
) -> Verdict {
    if values.into_iter().any(|v| !v.is_finite()) {
        return Verdict::Invalid;
    }
    if t_ns > now_ns.saturating_add(MAX_AHEAD_NS) {
        return Verdict::Future(t_ns - now_ns);
    }
    let age = now_ns.saturating_sub(t_ns);
    if age > deadline_ns {
        Verdict::Stale(age)
    } else {
        Verdict::Execute
    }
}

pub fn eye_verdict(c: &EyeCommand, now_ns: u64, deadline_ns: u64) -> Verdict {
    let values = c
        .eyes
        .iter()
        .flat_map(|e| e.angles.into_iter().chain(e.rates));
    verdict(values, c.t_ns, now_ns, deadline_ns)
}

pub fn neck_verdict(c: &NeckCommand, now_ns: u64, deadline_ns: u64) -> Verdict {
    verdict(c.angles, c.t_ns, now_ns, deadline_ns)
}

/// The joint targets an eye command sets (the neck's are left alone).
pub fn eye_targets(c: &EyeCommand, targets: &mut [Option<f64>; JOINTS]) {
    for (eye, base) in c.eyes.iter().zip(EYE_JOINT_BASE) {
        for (k, a) in eye.angles.iter().enumerate() {
            targets[base + k] = Some(*a);
        }
    }
}

/// The joint targets a neck command sets (joints 0..3).
pub fn neck_targets(c: &NeckCommand, targets: &mut [Option<f64>; JOINTS]) {
    for (t, a) in targets.iter_mut().zip(c.angles) {
        *t = Some(a);
    }
}

/// Whether an eye command may be looked at further (`verdict`), and why not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// From the publisher followed, with a higher `seq` than its last.
    Admit,
    /// The first command of a publisher followed from now on: none was, or the one followed is gone.
    Switch,
    /// Another publisher's, while the one followed is still there: ignored.
    Foreign,
    /// The followed publisher's, with a `seq` no higher than its last: ignored.
    OutOfOrder,
}

/// The publisher followed.
#[derive(Debug, Clone, Copy)]
struct Followed {
    publisher: PublisherId,
    last_seq: u64,
    /// When it was last known to be there: its last command, or the last check that found it.
    seen_ns: u64,
}

/// Which eye commands the motor follows: those of one publisher at a time, in increasing `seq`.
///
/// The first publisher heard from is followed. Another's commands are ignored while the followed one is
/// there; it is asked whether the followed one still publishes only once that one has been quiet for
/// `recheck_ns` (a fusion that commands is there), and again at most every `recheck_ns`. A publisher is
/// gone when its port was dropped or its process died and its node was cleaned up, as a restarted fusion
/// does when it starts: the next command, from whichever publisher, is then followed, its `seq` counted
/// afresh.
#[derive(Debug)]
pub struct Gate {
    followed: Option<Followed>,
    recheck_ns: u64,
    pub foreign: u64,
    pub out_of_order: u64,
}

impl Gate {
    pub fn new(recheck_ns: u64) -> Self {
        Self {
            followed: None,
            recheck_ns,
            foreign: 0,
            out_of_order: 0,
        }
    }

    /// Decides on command `seq` of `publisher` at `now_ns`; `publishes(p)` says whether publisher `p` is
    /// still on the topic. Counts what it ignores.
    pub fn admit(
        &mut self,
        publisher: PublisherId,
        seq: u64,
        now_ns: u64,
        publishes: impl FnOnce(PublisherId) -> bool,
    ) -> Admission {
        let Some(f) = &mut self.followed else {
            self.follow(publisher, seq, now_ns);
            return Admission::Switch;
        };
        if f.publisher == publisher {
            f.seen_ns = now_ns;
            if seq <= f.last_seq {
                self.out_of_order += 1;
                return Admission::OutOfOrder;
            }
            f.last_seq = seq;
            return Admission::Admit;
        }
        if now_ns.saturating_sub(f.seen_ns) >= self.recheck_ns {
            if !publishes(f.publisher) {
                self.follow(publisher, seq, now_ns);
                return Admission::Switch;
            }
            f.seen_ns = now_ns;
        }
        self.foreign += 1;
        Admission::Foreign
    }

    fn follow(&mut self, publisher: PublisherId, seq: u64, now_ns: u64) {
        self.followed = Some(Followed {
            publisher,
            last_seq: seq,
            seen_ns: now_ns,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::EyeAngles;

    fn eye(t_ns: u64, a: f64) -> EyeCommand {
        EyeCommand {
            t_ns,
            eyes: [EyeAngles {
                angles: [a, 2.0 * a, 3.0 * a],
                rates: [0.0; 3],
            }; 2],
            ..Default::default()
        }
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn fresh_finite_commands_execute() {
        assert_eq!(
            eye_verdict(&eye(1_000, 0.1), 1_500, 1_000),
            Verdict::Execute
        );
        assert_eq!(
            eye_verdict(&eye(1_000, 0.1), 2_000, 1_000),
            Verdict::Execute
        );
        // Up to a millisecond ahead: age 0.
        assert_eq!(
            eye_verdict(&eye(10 * MS + MS, 0.1), 10 * MS, 50 * MS),
            Verdict::Execute
        );
    }

    #[test]
    fn a_command_stamped_more_than_a_millisecond_ahead_is_refused_however_fresh() {
        assert_eq!(
            eye_verdict(&eye(10 * MS + MS + 1, 0.1), 10 * MS, 50 * MS),
            Verdict::Future(MS + 1)
        );
        // Far ahead: it would otherwise stay "fresh" until long after its deadline.
        assert_eq!(
            eye_verdict(&eye(u64::MAX, 0.1), 10 * MS, 50 * MS),
            Verdict::Future(u64::MAX - 10 * MS)
        );
        let n = NeckCommand {
            t_ns: 20 * MS,
            angles: [0.1; 3],
            ..Default::default()
        };
        assert_eq!(neck_verdict(&n, 10 * MS, 50 * MS), Verdict::Future(10 * MS));
        // A non-finite value is invalid, whatever its time.
        let mut c = eye(u64::MAX, 0.1);
        c.eyes[0].angles[1] = f64::NAN;
        assert_eq!(eye_verdict(&c, 10 * MS, 50 * MS), Verdict::Invalid);
    }

    #[test]
    fn old_commands_are_stale() {
        assert_eq!(
            eye_verdict(&eye(1_000, 0.1), 2_001, 1_000),
            Verdict::Stale(1_001)
        );
        assert_eq!(
            eye_verdict(&eye(0, 0.1), 10_000_000_000, 50_000_000),
            Verdict::Stale(10_000_000_000)
        );
    }

    #[test]
    fn any_non_finite_value_is_invalid_even_when_stale() {
        let mut c = eye(1_000, 0.1);
        c.eyes[1].rates[2] = f64::NAN;
        assert_eq!(eye_verdict(&c, 1_000, 1_000), Verdict::Invalid);
        assert_eq!(
            eye_verdict(&eye(0, f64::INFINITY), 1_000_000, 1),
            Verdict::Invalid
        );
        let n = NeckCommand {
            t_ns: 10,
            angles: [0.0, f64::NAN, 0.0],
            ..Default::default()
        };
        assert_eq!(neck_verdict(&n, 10, 100), Verdict::Invalid);
    }

    #[test]
    fn targets_land_on_their_joints() {
        let mut t = [None; JOINTS];
        eye_targets(&eye(0, 0.1), &mut t);
        assert_eq!(&t[..3], &[None; 3]);
        assert_eq!(t[3], Some(0.1));
        assert_eq!(t[7], Some(0.2));
        neck_targets(
            &NeckCommand {
                angles: [1.0, 2.0, 3.0],
                ..Default::default()
            },
            &mut t,
        );
        assert_eq!(&t[..3], &[Some(1.0), Some(2.0), Some(3.0)]);
    }

    const FUSION: PublisherId = 7;
    const OTHER: PublisherId = 9;
    const RECHECK: u64 = 50 * MS;

    fn never_asked(_: PublisherId) -> bool {
        panic!("asked whether the followed publisher is there while it commands")
    }

    #[test]
    fn the_first_publisher_is_followed_in_increasing_seq() {
        let mut g = Gate::new(RECHECK);
        assert_eq!(g.admit(FUSION, 5, 0, never_asked), Admission::Switch);
        assert_eq!(g.admit(FUSION, 6, MS, never_asked), Admission::Admit);
        // A gap is fine: the newest of a burst is what runs.
        assert_eq!(g.admit(FUSION, 9, 2 * MS, never_asked), Admission::Admit);
        assert_eq!((g.foreign, g.out_of_order), (0, 0));
    }

    #[test]
    fn an_old_or_repeated_seq_is_refused_and_counted() {
        let mut g = Gate::new(RECHECK);
        g.admit(FUSION, 10, 0, never_asked);
        assert_eq!(g.admit(FUSION, 10, MS, never_asked), Admission::OutOfOrder);
        assert_eq!(
            g.admit(FUSION, 3, 2 * MS, never_asked),
            Admission::OutOfOrder
        );
        assert_eq!(g.out_of_order, 2);
        // The order goes on from the last admitted.
        assert_eq!(g.admit(FUSION, 11, 3 * MS, never_asked), Admission::Admit);
    }

    #[test]
    fn a_second_publisher_is_ignored_and_counted_while_the_followed_one_commands() {
        let mut g = Gate::new(RECHECK);
        g.admit(FUSION, 1, 0, never_asked);
        for k in 1..10 {
            // Interleaved with the followed one's, each within the recheck period of its last.
            assert_eq!(
                g.admit(OTHER, 1_000 + k, k * 10 * MS, never_asked),
                Admission::Foreign
            );
            assert_eq!(
                g.admit(FUSION, 1 + k, k * 10 * MS + MS, never_asked),
                Admission::Admit
            );
        }
        assert_eq!(g.foreign, 9);
    }

    #[test]
    fn a_quiet_followed_publisher_that_is_still_there_keeps_the_topic_and_is_asked_again_only_later()
     {
        let mut g = Gate::new(RECHECK);
        g.admit(FUSION, 1, 0, never_asked);
        let asked = std::cell::Cell::new(0);
        let there = |p: PublisherId| {
            assert_eq!(p, FUSION);
            asked.set(asked.get() + 1);
            true
        };
        assert_eq!(g.admit(OTHER, 1, RECHECK, there), Admission::Foreign);
        assert_eq!(
            g.admit(OTHER, 2, RECHECK + 10 * MS, there),
            Admission::Foreign
        );
        assert_eq!(asked.get(), 1, "asked once per recheck period");
        assert_eq!(g.admit(OTHER, 3, 2 * RECHECK, there), Admission::Foreign);
        assert_eq!(asked.get(), 2);
        assert_eq!(g.foreign, 3);
    }

    #[test]
    fn once_the_followed_publisher_is_gone_the_next_one_is_followed_with_its_own_seq() {
        let mut g = Gate::new(RECHECK);
        g.admit(FUSION, 500, 0, never_asked);
        // The old fusion died; a new one starts its seq at 1.
        const NEW: PublisherId = 8;
        assert_eq!(
            g.admit(NEW, 1, 300 * MS, |p| p != FUSION),
            Admission::Switch
        );
        assert_eq!(g.admit(NEW, 2, 310 * MS, never_asked), Admission::Admit);
        // The old one is not followed again.
        assert_eq!(
            g.admit(FUSION, 501, 320 * MS, never_asked),
            Admission::Foreign
        );
        assert_eq!((g.foreign, g.out_of_order), (1, 0));
    }
}
