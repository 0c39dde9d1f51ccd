//! When each IMU sample was taken, by the sensor's own clock rather than by when its bytes arrived.
//!
//! A frame's bytes can reach gaze-imu late: the kernel's tty layer hands serial data over from a worker
//! thread, which a loaded machine can delay by tens of milliseconds, and a delayed stretch of frames then
//! arrives in one burst, all with nearly the same arrival time. Stamped by arrival, the law would place that
//! head motion late on its time axis and compare it with camera frames exposed at other times. The sample
//! counter ticks once per period on the device; `arrival − k·period` is smallest for the frames nothing held
//! up, so its minimum over the last second places every sample where an undelayed frame would have arrived
//! (the device's clock drift over that second, ≈ 100 µs at 100 ppm, is the error left).

use std::collections::VecDeque;

/// Frames lost on the line that are bridged at the current rate (0.25 s at 60 Hz); a longer outage is
/// not integrated.
pub const MAX_BRIDGE_PERIODS: u32 = 15;

/// The offsets remembered: a second of samples at 60 Hz.
const WINDOW: usize = 60;

/// The timing of one sample as the law uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleTime {
    /// When the frame would have arrived undelayed, ns (CLOCK_MONOTONIC).
    pub t_ns: u64,
    /// How much later it did arrive, s (≥ 0).
    pub delay_s: f64,
    /// The motion this sample covers, s.
    pub dt: f64,
    /// It follows the previous sample with nothing unknown between (the same clock, no frame lost that was
    /// not bridged): the law's state, integrated up to it, is current whatever its delay.
    pub continuous: bool,
}

/// Why a sample has no place on the time axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Duplicate;

#[derive(Debug, Clone)]
pub struct SampleClock {
    period_ns: f64,
    /// Arrival and counter of the last sample.
    last: Option<(u64, u32)>,
    /// Sample index since the clock was last (re)started.
    k: u64,
    /// (k, arrival − k·period) of the recent samples, oldest first.
    offsets: VecDeque<(u64, f64)>,
    last_t_ns: u64,
}

impl SampleClock {
    pub fn new(period_s: f64) -> Self {
        Self {
            period_ns: period_s * 1e9,
            last: None,
            k: 0,
            offsets: VecDeque::with_capacity(WINDOW),
            last_t_ns: 0,
        }
    }

    /// Places a sample that arrived at `arrival_ns` with the device's 16-bit `counter`.
    pub fn place(&mut self, arrival_ns: u64, counter: u32) -> Result<SampleTime, Duplicate> {
        let nominal = self.period_ns * 1e-9;
        let (dt, continuous) = match self.last {
            None => {
                self.restart();
                (nominal, false)
            }
            Some((t0, c0)) => {
                let periods = counter.wrapping_sub(c0) & 0xffff;
                if (1..=MAX_BRIDGE_PERIODS).contains(&periods) {
                    // The sensor's clock: immune to delivery jitter; a frame lost on the line (counter jump) is
                    // bridged at the current rate.
                    self.k += u64::from(periods);
                    (f64::from(periods) * nominal, true)
                } else if arrival_ns > t0 {
                    // No counter, or a device restart: arrival times are all there is. After an outage the
                    // motion in between is unknown: integrate one nominal period only.
                    self.restart();
                    let dt = (arrival_ns - t0) as f64 * 1e-9;
                    if dt > 4.0 * nominal {
                        (nominal, false)
                    } else {
                        (dt, true)
                    }
                } else {
                    return Err(Duplicate);
                }
            }
        };
        self.last = Some((arrival_ns, counter));
        let offset = arrival_ns as f64 - self.k as f64 * self.period_ns;
        if self.offsets.len() == WINDOW {
            self.offsets.pop_front();
        }
        self.offsets.push_back((self.k, offset));
        let earliest = self
            .offsets
            .iter()
            .map(|o| o.1)
            .fold(f64::INFINITY, f64::min);
        let undelayed = (earliest + self.k as f64 * self.period_ns).round() as u64;
        // Never after the arrival, never before the previous sample.
        let t_ns = undelayed.min(arrival_ns).max(self.last_t_ns);
        self.last_t_ns = t_ns;
        Ok(SampleTime {
            t_ns,
            delay_s: (arrival_ns - t_ns) as f64 * 1e-9,
            dt,
            continuous,
        })
    }

    /// The counter no longer relates to the samples before: start a new alignment.
    fn restart(&mut self) {
        self.k = 0;
        self.offsets.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 16_666_667;

    #[test]
    fn a_delayed_burst_is_placed_where_its_frames_were_taken() {
        let mut c = SampleClock::new(P as f64 * 1e-9);
        let base = 5_000_000_000u64;
        for k in 0..30u64 {
            let t = c.place(base + k * P + 40_000, k as u32).unwrap();
            assert_eq!(t.t_ns, base + k * P + 40_000);
            assert_eq!(t.delay_s, 0.0);
        }
        // Frames 30..40 held up and delivered together with frame 40, in one read.
        let arrival = base + 40 * P + 40_000;
        for k in 30..=40u64 {
            let t = c.place(arrival, k as u32).unwrap();
            let want = base + k * P + 40_000;
            assert!(
                t.t_ns.abs_diff(want) <= 1,
                "frame {k}: {} vs {want}",
                t.t_ns
            );
            assert!((t.dt - P as f64 * 1e-9).abs() < 1e-12);
            assert!((t.delay_s - (arrival - want) as f64 * 1e-9).abs() < 1e-9);
        }
    }

    #[test]
    fn jitter_is_removed_and_the_counter_wraps() {
        let mut c = SampleClock::new(P as f64 * 1e-9);
        let base = 1_000_000_000u64;
        let mut prev = 0;
        for k in 0..200u64 {
            let jitter = (k * 7919 % 5) * 1_000_000;
            let counter = ((k + 65_500) & 0xffff) as u32;
            let t = c.place(base + k * P + jitter, counter).unwrap();
            assert!(t.t_ns >= prev, "monotonic");
            prev = t.t_ns;
            if k >= 5 {
                // Once a jitter-free frame has been seen, every frame is placed on the undelayed line.
                assert!(t.t_ns.abs_diff(base + k * P) <= 1, "frame {k}");
            }
        }
    }

    #[test]
    fn a_lost_stretch_is_bridged_and_a_restart_realigns() {
        let mut c = SampleClock::new(P as f64 * 1e-9);
        let base = 1_000_000_000u64;
        c.place(base, 10).unwrap();
        let t = c.place(base + 8 * P, 18).unwrap();
        assert!((t.dt - 8.0 * P as f64 * 1e-9).abs() < 1e-12);
        assert_eq!(t.t_ns, base + 8 * P);
        // The device restarted: its counter starts again; a second later, one nominal period is integrated.
        let t = c.place(base + 70 * P, 0).unwrap();
        assert!((t.dt - P as f64 * 1e-9).abs() < 1e-12);
        assert_eq!(t.t_ns, base + 70 * P);
        assert_eq!(t.delay_s, 0.0);
    }

    #[test]
    fn the_same_frame_twice_is_refused() {
        let mut c = SampleClock::new(P as f64 * 1e-9);
        c.place(1_000, 3).unwrap();
        assert_eq!(c.place(1_000, 3), Err(Duplicate));
        assert_eq!(c.place(900, 3), Err(Duplicate));
    }
}
