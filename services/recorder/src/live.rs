//! Live metrics of a running recorder, published in its heartbeat.
//!
//! The heartbeat carries the count of each service (rates follow from two successive heartbeats:
//! Δcount / Δt_ns), the IMU rate over the last heartbeat period (the one rate that says at a glance whether
//! the pipeline runs), what the recording lacks (`crate::loss`: seq gaps and records dropped on the way
//! to disk), how far the file is flushed, and the wire-to-wire latency percentiles since start
//! (`MotorState::written_ns − t_ns`).

use crate::channel::Channel;
use crate::loss::ChannelLoss;
use gaze_common::msg::{HEALTH_COUNTERS, MotorState};
use hdrhistogram::Histogram;

/// The channels that have a counter of their own, named after their service: every message channel. The two
/// cameras share the counter `frames`.
const COUNTED: [Channel; Channel::ALL.len() - 2] = {
    let mut out = [Channel::Imu; Channel::ALL.len() - 2];
    let mut i = 0;
    while i < out.len() {
        out[i] = Channel::ALL[i];
        i += 1;
    }
    out
};

/// How many counters the recorder's heartbeat carries.
pub const LIVE_COUNTERS: usize = COUNTED.len() + 7;
const _: () = assert!(LIVE_COUNTERS <= HEALTH_COUNTERS);

/// The counters after the per-service counts, in heartbeat order.
pub const FRAMES: &str = "frames";
/// Records the writer could not take, every channel together.
pub const DROPPED: &str = "dropped";
/// Messages skipped in their publisher's seq, every channel together.
pub const SEQ_GAPS: &str = "seq_gaps";
/// The newest log time (CLOCK_MONOTONIC ns) in the file as flushed: a kill -9 loses nothing up to it.
pub const FLUSHED_NS: &str = "flushed_ns";
pub const IMU_MHZ: &str = "imu_mhz";
pub const W2W_P50_NS: &str = "w2w_p50_ns";
pub const W2W_P99_NS: &str = "w2w_p99_ns";

/// Latencies above this are clamped (a stalled pipeline, not a latency).
const MAX_LATENCY_NS: u64 = 10_000_000_000;

#[derive(Debug)]
pub struct LiveStats {
    counts: [u64; Channel::ALL.len()],
    latency_ns: Histogram<u64>,
    imu_at_last_beat: u64,
    last_beat_ns: Option<u64>,
    imu_mhz: u64,
}

impl Default for LiveStats {
    fn default() -> Self {
        Self::new()
    }
}

impl LiveStats {
    pub fn new() -> Self {
        Self {
            counts: [0; Channel::ALL.len()],
            // Bounded and pre-sized: recording never allocates.
            latency_ns: Histogram::new_with_bounds(1, MAX_LATENCY_NS, 3)
                .expect("static histogram bounds are valid"),
            imu_at_last_beat: 0,
            last_beat_ns: None,
            imu_mhz: 0,
        }
    }

    pub fn count(&mut self, channel: Channel) {
        self.counts[channel.index()] += 1;
    }

    pub fn motor_state(&mut self, m: &MotorState) {
        if let Some(ns) = m.wire_to_wire_ns() {
            self.latency_ns
                .saturating_record(ns.clamp(1, MAX_LATENCY_NS));
        }
    }

    pub fn received(&self, channel: Channel) -> u64 {
        self.counts[channel.index()]
    }

    fn latency_percentile(&self, q: f64) -> u64 {
        if self.latency_ns.is_empty() {
            0
        } else {
            self.latency_ns.value_at_quantile(q)
        }
    }

    /// The heartbeat counters at time `now_ns`, with the recording's `loss` and `flushed_ns` so far; also
    /// advances the IMU rate window.
    pub fn counters(
        &mut self,
        now_ns: u64,
        loss: ChannelLoss,
        flushed_ns: u64,
    ) -> [(&'static str, u64); LIVE_COUNTERS] {
        let imu = self.received(Channel::Imu);
        if let Some(last) = self.last_beat_ns.filter(|&l| now_ns > l) {
            self.imu_mhz = (imu - self.imu_at_last_beat) * 1_000_000_000_000 / (now_ns - last);
        }
        self.imu_at_last_beat = imu;
        self.last_beat_ns = Some(now_ns);
        let c = |ch: Channel| self.counts[ch.index()];
        let rest = [
            (FRAMES, c(Channel::CameraLeft) + c(Channel::CameraRight)),
            (DROPPED, loss.queue_dropped),
            (SEQ_GAPS, loss.seq_gaps),
            (FLUSHED_NS, flushed_ns),
            (IMU_MHZ, self.imu_mhz),
            (W2W_P50_NS, self.latency_percentile(0.5)),
            (W2W_P99_NS, self.latency_percentile(0.99)),
        ];
        std::array::from_fn(|i| match COUNTED.get(i) {
            Some(&ch) => (ch.service(), c(ch)),
            None => rest[i - COUNTED.len()],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(c: &[(&str, u64)], name: &str) -> u64 {
        c.iter().find(|(n, _)| *n == name).unwrap().1
    }

    #[test]
    fn counts_rates_and_latency_percentiles() {
        let mut s = LiveStats::new();
        let c = s.counters(1_000_000_000, ChannelLoss::default(), 0);
        assert_eq!(get(&c, "w2w_p50_ns"), 0, "no latency yet");
        for i in 0..60 {
            s.count(Channel::Imu);
            let m = MotorState {
                t_ns: 1_000,
                written_ns: 1_000 + if i < 59 { 100_000 } else { 5_000_000 },
                command_bytes: 47,
                ..Default::default()
            };
            s.motor_state(&m);
        }
        s.count(Channel::CameraLeft);
        s.count(Channel::CameraRight);
        let loss = ChannelLoss {
            seq_gaps: 3,
            queue_dropped: 7,
        };
        let c = s.counters(2_000_000_000, loss, 1_500_000_000);
        assert_eq!(get(&c, "imu"), 60);
        assert_eq!(get(&c, "imu_mhz"), 60_000);
        assert_eq!(get(&c, "frames"), 2);
        assert_eq!(get(&c, "dropped"), 7);
        assert_eq!(get(&c, "seq_gaps"), 3);
        assert_eq!(get(&c, "flushed_ns"), 1_500_000_000);
        let p50 = get(&c, "w2w_p50_ns");
        assert!((99_000..=101_000).contains(&p50), "{p50}");
        let p99 = get(&c, "w2w_p99_ns");
        assert!((4_990_000..=5_010_000).contains(&p99), "{p99}");
        // No IMU in the next second: the rate says so.
        let c = s.counters(3_000_000_000, loss, 1_500_000_000);
        assert_eq!(get(&c, "imu_mhz"), 0);
    }
}
