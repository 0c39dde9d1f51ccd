//! Heartbeats: every process publishes one on `health` at a few hertz with its named counters.

use crate::clock::now_ns;
use crate::msg::{Counter, HEALTH_COUNTERS, Health, Name32, ProcState};

/// Builds successive `Health` messages for one process.
#[derive(Debug, Clone)]
pub struct Heartbeat {
    name: Name32,
    pid: u32,
    seq: u64,
}

/// How often processes send heartbeats. The supervisor calls a process hung when its last heartbeat is older
/// than the set's `heartbeat_timeout_ms` (1 s in the shipped sets), not after one period.
pub const HEARTBEAT_PERIOD_NS: u64 = 100_000_000;

impl Heartbeat {
    pub fn new(process: &str) -> Self {
        Self {
            name: Name32::new(process),
            pid: std::process::id(),
            seq: 0,
        }
    }

    /// The next heartbeat with `counters` (at most `HEALTH_COUNTERS`, the rest are dropped; a debug build
    /// panics instead, so a counter added past the limit does not vanish unnoticed).
    pub fn beat(&mut self, state: ProcState, mode: u32, counters: &[(&str, u64)]) -> Health {
        debug_assert!(
            counters.len() <= HEALTH_COUNTERS,
            "{} counters, a heartbeat holds {HEALTH_COUNTERS}",
            counters.len()
        );
        self.seq += 1;
        let mut h = Health {
            seq: self.seq,
            t_ns: now_ns(),
            name: self.name,
            pid: self.pid,
            state: state as u32,
            mode,
            ..Health::default()
        };
        for (slot, (name, value)) in h.counters.iter_mut().zip(counters.iter()) {
            *slot = Counter {
                name: Name32::new(name),
                value: *value,
            };
        }
        h.n_counters = counters.len().min(HEALTH_COUNTERS) as u32;
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beats_count_up_and_carry_counters() {
        let mut hb = Heartbeat::new("imu");
        let a = hb.beat(ProcState::Running, 0, &[("frames", 3), ("errors", 1)]);
        let b = hb.beat(ProcState::Degraded, 2, &[]);
        assert_eq!((a.seq, b.seq), (1, 2));
        assert_eq!(a.counter("errors"), Some(1));
        assert_eq!(b.counter("frames"), None);
        assert_eq!(a.name.as_str(), "imu");
        assert_eq!(b.state, ProcState::Degraded as u32);
    }
}
