//! Rate-limited logging: an event that can repeat every cycle (60 Hz) must not flood the log.

/// Lets an event through at most once per period and counts the ones it held back.
#[derive(Debug, Clone)]
pub struct LogLimit {
    period_ns: u64,
    last_ns: Option<u64>,
    since_last: u64,
}

impl LogLimit {
    pub const fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            last_ns: None,
            since_last: 0,
        }
    }

    /// Records one event at `now_ns`. `Some(n)` when it is to be logged: `n` events since the last one
    /// logged, this one included.
    pub fn hit(&mut self, now_ns: u64) -> Option<u64> {
        self.since_last += 1;
        if self
            .last_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < self.period_ns)
        {
            return None;
        }
        self.last_ns = Some(now_ns);
        Some(std::mem::take(&mut self.since_last))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logs_once_per_period_with_the_count_held_back() {
        let s = 1_000_000_000;
        let mut l = LogLimit::new(s);
        assert_eq!(l.hit(10 * s), Some(1), "the first event is logged");
        assert_eq!(l.hit(10 * s + 1), None);
        assert_eq!(l.hit(11 * s - 1), None);
        assert_eq!(l.hit(11 * s), Some(3), "two held back and this one");
        assert_eq!(l.hit(11 * s + s / 2), None);
        assert_eq!(
            l.hit(30 * s),
            Some(2),
            "a late event carries the held-back count"
        );
        assert_eq!(l.hit(31 * s), Some(1));
    }
}
