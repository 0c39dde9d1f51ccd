//! What the benchmarks share: gaze-motor's own bus figures, read from its heartbeats.

use anyhow::Context;
use gaze_common::bus::Sub;
use gaze_common::msg::Health;
use gaze_common::topics::heartbeat::motor;
use serde::Serialize;
use std::time::{Duration, Instant};

/// The first heartbeat of `process` to arrive within `wait` (heartbeats come every 100 ms).
pub fn next_health(sub: &Sub<Health>, process: &str, wait: Duration) -> anyhow::Result<Health> {
    let end = Instant::now() + wait;
    let mut last = None;
    while last.is_none() && Instant::now() < end {
        sub.drain(|h| {
            if h.name.as_str() == process {
                last = Some(h);
            }
        })?;
        if last.is_none() {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    last.with_context(|| format!("no heartbeat from {process}"))
}

/// How much a counter grew between two heartbeats of one process (0 if either lacks it).
pub fn counter_growth(before: &Health, after: &Health, name: &str) -> u64 {
    after
        .counter(name)
        .unwrap_or(0)
        .saturating_sub(before.counter(name).unwrap_or(0))
}

/// The Faulhaber bus per control cycle, from two of gaze-motor's heartbeats: bytes both ways on the line and
/// the time from a cycle's first command byte to its last reply byte.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MotorBus {
    pub bytes_per_cycle: f64,
    pub wire_ms_per_cycle: f64,
    /// Wire time over the control period.
    pub utilization: f64,
    pub cycles: u64,
}

impl MotorBus {
    pub fn between(before: &Health, after: &Health, period_ms: f64) -> anyhow::Result<Self> {
        let cycles = counter_growth(before, after, motor::CYCLES);
        anyhow::ensure!(cycles > 0, "gaze-motor ran no cycles");
        let per = |name| counter_growth(before, after, name) as f64 / cycles as f64;
        let wire_ms_per_cycle = per(motor::BUS_US) / 1e3;
        Ok(Self {
            bytes_per_cycle: round(per(motor::BUS_BYTES), 1),
            wire_ms_per_cycle: round(wire_ms_per_cycle, 3),
            utilization: round(wire_ms_per_cycle / period_ms, 3),
            cycles,
        })
    }
}

pub fn round(v: f64, digits: i32) -> f64 {
    let m = 10f64.powi(digits);
    (v * m).round() / m
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::health::Heartbeat;
    use gaze_common::msg::ProcState;

    #[test]
    fn bus_figures_are_per_cycle_growth() {
        let mut hb = Heartbeat::new("motor");
        let counters = |cycles, bytes, us| {
            [
                (motor::CYCLES, cycles),
                (motor::BUS_BYTES, bytes),
                (motor::BUS_US, us),
            ]
        };
        let a = hb.beat(ProcState::Running, 0, &counters(100, 10_000, 1_000_000));
        let b = hb.beat(ProcState::Running, 0, &counters(160, 17_200, 1_600_000));
        let m = MotorBus::between(&a, &b, 16.667).unwrap();
        assert_eq!(m.cycles, 60);
        assert_eq!(m.bytes_per_cycle, 120.0);
        assert_eq!(m.wire_ms_per_cycle, 10.0);
        assert_eq!(m.utilization, 0.6);
        assert!(MotorBus::between(&b, &b, 16.667).is_err());
        assert_eq!(counter_growth(&a, &b, "missing"), 0);
    }
}
