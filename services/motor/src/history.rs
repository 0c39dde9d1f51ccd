//! Where a joint stood when a reset took its counter: what the driver remembers of one drive's position
//! reads, for referencing a `current` joint again (docs/protocols.md, Faulhaber: referencing).
//!
//! A reset drive comes back disabled, so its shaft stays where the power went, and its counter restarts
//! at 0 there: every read after the reset gives the same value. The driver only learns of the reset at the
//! drive's next `CST` read, and meanwhile it went on reading (and sending targets). So the position to
//! restore is the last read before the trailing run of equal reads, if that run began after the last
//! `CST` that showed the drive as it was set up; if the run began before, the counter read the same
//! across the reset, and the run's value is the answer.
//!
//! That is where the joint stood only if it was at rest when read: reads go round the drives and a loaded
//! host skips some, so a joint reset mid-move, or soon after one before it was read again, is referenced
//! off by as far as it moved since its last read. A joint that must not be off uses `limit` or `index`.

/// Reads within this many counts are the same value (encoder jitter at rest).
const SAME_COUNTS: i64 = 3;

/// A read at the power-up count (0) right after one at least this far from it looks like a reset: a
/// moving joint that crosses 0 lands within `SAME_COUNTS` of it about once in a thousand crossings
/// (thousands of counts per read at speed), and a joint at rest near 0 never moves this far between reads.
const RESET_JUMP_COUNTS: i64 = 100;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadHistory {
    /// The value of the trailing run of equal reads, and when its first read was made.
    run_value: i64,
    run_start_ns: u64,
    /// The last read before that run.
    before_run: Option<i64>,
    /// When the drive was last seen as it was set up (its set-up, or a `CST` read without a reset).
    confirmed_ns: u64,
}

impl ReadHistory {
    /// A drive just set up, its counter at `counts`.
    pub fn new(counts: i64, now_ns: u64) -> Self {
        Self {
            run_value: counts,
            run_start_ns: now_ns,
            before_run: None,
            confirmed_ns: now_ns,
        }
    }

    /// A position read; whether it looks like the counter of a drive just reset (at 0, from elsewhere):
    /// its status is then worth reading at once rather than at its turn.
    pub fn read(&mut self, counts: i64, now_ns: u64) -> bool {
        let looks_reset =
            counts.abs() <= SAME_COUNTS && (counts - self.run_value).abs() >= RESET_JUMP_COUNTS;
        if (counts - self.run_value).abs() > SAME_COUNTS {
            self.before_run = Some(self.run_value);
            self.run_value = counts;
            self.run_start_ns = now_ns;
        }
        looks_reset
    }

    /// The drive's `CST` showed it as it was set up.
    pub fn confirmed(&mut self, now_ns: u64) {
        self.confirmed_ns = now_ns;
    }

    /// Where the joint stood when the reset found now took its counter, counts in the old frame.
    pub fn before_reset(&self) -> i64 {
        match self.before_run {
            Some(v) if self.run_start_ns > self.confirmed_ns => v,
            _ => self.run_value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Reads every 20 ms from `t0` ms, of `values`.
    fn reads(h: &mut ReadHistory, t0: u64, values: &[i64]) -> u64 {
        let mut t = t0;
        for &v in values {
            t += 20;
            h.read(v, t * MS);
        }
        t
    }

    #[test]
    fn a_moving_joint_is_restored_at_its_last_read_before_the_reset() {
        let mut h = ReadHistory::new(0, 0);
        let t = reads(&mut h, 0, &[100, 200, 300]);
        h.confirmed(t * MS);
        reads(&mut h, t, &[400, 500, 0, 0, 1, 0]);
        assert_eq!(h.before_reset(), 500);
    }

    #[test]
    fn a_joint_held_still_is_restored_where_it_was_held() {
        let mut h = ReadHistory::new(0, 0);
        let t = reads(&mut h, 0, &[8540, 8541, 8540]);
        h.confirmed(t * MS);
        reads(&mut h, t, &[8540, 8539, 0, 0]);
        assert_eq!(h.before_reset(), 8540);
    }

    #[test]
    fn a_joint_at_the_counters_zero_before_and_after_stays_there() {
        let mut h = ReadHistory::new(500, 0);
        let t = reads(&mut h, 0, &[0, 1, 0]);
        h.confirmed(t * MS);
        reads(&mut h, t, &[0, 0, 0]);
        assert_eq!(h.before_reset(), 0, "not the 500 it left long before");
    }

    /// Only a read that comes to 0 from elsewhere looks like a reset: not one that stays there, not a
    /// joint moving past 0 between reads.
    #[test]
    fn a_read_that_drops_to_the_power_up_count_looks_like_a_reset() {
        let mut h = ReadHistory::new(0, 0);
        assert!(!h.read(2, MS), "at rest at 0");
        assert!(!h.read(-5083, 2 * MS));
        assert!(h.read(0, 3 * MS), "from -5083 to 0");
        assert!(!h.read(1, 4 * MS), "still there");
        assert!(!h.read(3400, 5 * MS));
        assert!(!h.read(-3300, 6 * MS), "moving past 0");
    }

    #[test]
    fn a_reset_before_any_read_restores_the_set_up_position() {
        let mut h = ReadHistory::new(-700, 0);
        h.confirmed(10 * MS);
        reads(&mut h, 10, &[0, 0]);
        assert_eq!(h.before_reset(), -700);
    }
}
