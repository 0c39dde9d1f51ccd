//! Exponential backoff between attempts to reopen a device (the IMU's serial port, a camera).

#[derive(Debug, Clone)]
pub struct Backoff {
    min_ms: u64,
    max_ms: u64,
    next_ms: u64,
}

impl Backoff {
    pub fn new(min_ms: u64, max_ms: u64) -> Self {
        Self {
            min_ms,
            max_ms,
            next_ms: min_ms,
        }
    }

    /// The delay before the next attempt; doubles each time up to the maximum.
    pub fn next_delay_ms(&mut self) -> u64 {
        let d = self.next_ms;
        self.next_ms = (self.next_ms * 2).min(self.max_ms);
        d
    }

    /// After a success.
    pub fn reset(&mut self) {
        self.next_ms = self.min_ms;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_to_its_limit_and_resets() {
        let mut b = Backoff::new(100, 700);
        let seq: Vec<u64> = (0..5).map(|_| b.next_delay_ms()).collect();
        assert_eq!(seq, [100, 200, 400, 700, 700]);
        b.reset();
        assert_eq!(b.next_delay_ms(), 100);
    }
}
