//! Watching the drives while the bus runs, holding included: which drive's status register is read next,
//! when, and what a reading says.
//!
//! A drive that gaze-motor set up runs with its power stage on, its position limits active and answer mode
//! 0 (`Driver::init`). A reset (a brown-out, a power cycle) loses all of it, and its counter with it; an
//! overheated drive turns its power stage off; a drive limiting its current says so. One register is read
//! per period, `OST`, `CST` then `TPOS` of each drive in turn, so each `CST` is judged with the `OST` read
//! just before it: a power stage that is off without an overtemperature is a reset. `TPOS` shows whether
//! the drive took the last target it was sent (a command a line fault garbled is lost without a word in
//! answer mode 0); the driver compares it with what it sent.

use crate::codec::{cst, ost};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Register {
    Ost,
    Cst,
    Tpos,
}

/// The registers read of each drive, in turn.
const ROTATION: [Register; 3] = [Register::Ost, Register::Cst, Register::Tpos];

/// What a drive reports about itself in `OST`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Condition {
    pub overtemperature: bool,
    pub current_limit: bool,
}

impl Condition {
    pub fn from_ost(v: i64) -> Self {
        Self {
            overtemperature: v & ost::OVERTEMPERATURE != 0,
            current_limit: v & ost::CURRENT_LIMIT != 0,
        }
    }

    /// The drive cannot be trusted to follow.
    pub fn is_fault(&self) -> bool {
        self.overtemperature || self.current_limit
    }
}

/// What a reading means for its drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Finding {
    /// The drive's condition now (all clear: whatever it had is over).
    Condition(Condition),
    /// The drive lost the settings it was given: it was reset, and its counter with them.
    Reset,
}

/// The schedule of status reads and the last `OST` condition of each drive.
#[derive(Debug, Clone)]
pub struct Watch {
    period_ns: u64,
    next_ns: u64,
    /// Which read is next: drive `turn / 3`, register `ROTATION[turn % 3]`.
    turn: usize,
    last: Vec<Condition>,
}

impl Watch {
    /// `drives` drives, one read per `period_ns`, the first one period after `now_ns`.
    pub fn new(drives: usize, period_ns: u64, now_ns: u64) -> Self {
        Self {
            period_ns,
            next_ns: now_ns + period_ns,
            turn: 0,
            last: vec![Condition::default(); drives],
        }
    }

    /// The read due at `now_ns`, if one is: (drive, register).
    pub fn due(&self, now_ns: u64) -> Option<(usize, Register)> {
        if now_ns < self.next_ns || self.last.is_empty() {
            return None;
        }
        let n = ROTATION.len();
        Some((self.turn / n, ROTATION[self.turn % n]))
    }

    /// The due read was made (or its drive had nothing to read): the next is a period from now.
    pub fn done(&mut self, now_ns: u64) {
        self.turn = (self.turn + 1) % (ROTATION.len() * self.last.len());
        self.next_ns = now_ns + self.period_ns;
    }

    /// Drive `i` may have been reset (its counter read 0 from elsewhere): its `OST` and `CST` are read
    /// next, at once, instead of at its turn a second or more away (one register per period, three per
    /// drive). The rotation goes on from there, so every drive still has its turn.
    pub fn suspect(&mut self, i: usize, now_ns: u64) {
        let n = ROTATION.len();
        // Its OST or CST already next: at most a period away.
        let pending = self.turn / n == i && self.turn % n < 2;
        if i < self.last.len() && !pending {
            self.turn = i * n;
            self.next_ns = now_ns;
        }
    }

    /// Judges drive `i`'s status register `r` reading `value`; `None` when it says nothing new (and for
    /// `TPOS`, which the driver judges against the target it sent).
    pub fn reading(&mut self, i: usize, r: Register, value: i64) -> Option<Finding> {
        match r {
            Register::Ost => {
                let c = Condition::from_ost(value);
                self.last[i] = c;
                Some(Finding::Condition(c))
            }
            Register::Cst => {
                let lost_settings =
                    value & cst::LIMITS == 0 || value & (cst::ASYNC | cst::CONFIRM) != 0;
                let power_lost = value & cst::POWER == 0 && !self.last[i].overtemperature;
                (lost_settings || power_lost).then_some(Finding::Reset)
            }
            Register::Tpos => None,
        }
    }

    /// Drive `i` reported overtemperature some other way (an error answer).
    pub fn overheated(&mut self, i: usize) {
        self.last[i].overtemperature = true;
    }

    /// Drive `i` was set up again: what was known of it is past.
    pub fn forget(&mut self, i: usize) {
        self.last[i] = Condition::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const SET_UP: i64 = cst::POWER | cst::LIMITS;

    #[test]
    fn one_register_per_period_ost_cst_then_tpos_drive_after_drive() {
        let mut w = Watch::new(2, 50 * MS, 0);
        assert_eq!(w.due(49 * MS), None);
        let mut order = Vec::new();
        let mut t = 50 * MS;
        for _ in 0..7 {
            order.push(w.due(t).unwrap());
            w.done(t);
            assert_eq!(w.due(t + 49 * MS), None, "not before a period has passed");
            t += 50 * MS;
        }
        use Register::*;
        assert_eq!(
            order,
            [
                (0, Ost),
                (0, Cst),
                (0, Tpos),
                (1, Ost),
                (1, Cst),
                (1, Tpos),
                (0, Ost)
            ]
        );
        // A read that had to wait (no room in the cycles) stays due.
        assert_eq!(w.due(t + 500 * MS), Some((0, Cst)));
    }

    /// A suspected drive's OST and CST come next, one period apart, and the rotation goes on after them.
    #[test]
    fn a_suspected_drive_is_read_next() {
        use Register::*;
        let mut w = Watch::new(3, 50 * MS, 0);
        w.suspect(2, 10 * MS);
        assert_eq!(w.due(10 * MS), Some((2, Ost)), "at once");
        w.done(10 * MS);
        w.suspect(2, 20 * MS);
        assert_eq!(w.due(20 * MS), None, "its CST stays next, a period on");
        assert_eq!(w.due(60 * MS), Some((2, Cst)));
        w.done(60 * MS);
        assert_eq!(w.due(110 * MS), Some((2, Tpos)));
        w.done(110 * MS);
        assert_eq!(w.due(160 * MS), Some((0, Ost)), "then the rotation goes on");
    }

    #[test]
    fn ost_gives_the_condition() {
        let mut w = Watch::new(1, MS, 0);
        let hot = Condition {
            overtemperature: true,
            current_limit: false,
        };
        let limiting = Condition {
            overtemperature: false,
            current_limit: true,
        };
        assert_eq!(
            w.reading(0, Register::Ost, (1 << 16) | ost::OVERTEMPERATURE),
            Some(Finding::Condition(hot))
        );
        assert_eq!(
            w.reading(0, Register::Ost, ost::CURRENT_LIMIT),
            Some(Finding::Condition(limiting))
        );
        assert_eq!(
            w.reading(0, Register::Ost, 1 << 16),
            Some(Finding::Condition(Condition::default()))
        );
        assert!(hot.is_fault() && limiting.is_fault() && !Condition::default().is_fault());
    }

    #[test]
    fn lost_settings_or_a_power_stage_off_without_overtemperature_is_a_reset() {
        let mut w = Watch::new(1, MS, 0);
        assert_eq!(
            w.reading(0, Register::Cst, SET_UP),
            None,
            "as it was set up"
        );
        // The power-on state: confirmations on, limits off, power stage off.
        assert_eq!(
            w.reading(0, Register::Cst, cst::ASYNC | cst::CONFIRM),
            Some(Finding::Reset)
        );
        assert_eq!(
            w.reading(0, Register::Cst, cst::POWER),
            Some(Finding::Reset)
        );
        assert_eq!(
            w.reading(0, Register::Cst, SET_UP | cst::ASYNC),
            Some(Finding::Reset),
            "answer mode back to a saved one"
        );
        // Limits and answer mode saved in the drive: only the power stage shows the reset.
        assert_eq!(
            w.reading(0, Register::Cst, cst::LIMITS),
            Some(Finding::Reset)
        );
    }

    #[test]
    fn an_overheated_drive_that_turned_its_power_stage_off_was_not_reset() {
        let mut w = Watch::new(1, MS, 0);
        w.reading(0, Register::Ost, ost::OVERTEMPERATURE);
        assert_eq!(w.reading(0, Register::Cst, cst::LIMITS), None);
        w.forget(0);
        assert_eq!(
            w.reading(0, Register::Cst, cst::LIMITS),
            Some(Finding::Reset)
        );
        w.overheated(0);
        assert_eq!(w.reading(0, Register::Cst, cst::LIMITS), None);
    }
}
