//! What a step costs per frame: wall time and this thread's CPU time, and their p50 and p99.

use gaze_eval::percentiles::Percentiles;
use serde_json::json;
use std::time::Instant;

/// Wall and CPU ms of each timed call.
#[derive(Default)]
pub struct Cost {
    pub ms: Vec<f64>,
    pub cpu_ms: Vec<f64>,
}

impl Cost {
    /// Runs `f` and records what it took.
    pub fn time<T>(&mut self, f: impl FnOnce() -> T) -> T {
        let (t0, c0) = (Instant::now(), thread_cpu_ms());
        let out = f();
        self.ms.push(t0.elapsed().as_secs_f64() * 1e3);
        self.cpu_ms.push(thread_cpu_ms() - c0);
        out
    }

    /// The fraction of one core that two cameras at 30 fps need, from the median CPU ms per frame.
    pub fn core_fraction_2cams_30fps(&self) -> Option<f64> {
        Percentiles::of(&self.cpu_ms).map(|p| 60.0 * p.p50 / 1e3)
    }
}

/// `{"p50": …, "p99": …}` of `v` (nulls without a sample).
pub fn p50_p99(v: &[f64]) -> serde_json::Value {
    let p = Percentiles::of(v);
    json!({"p50": p.map(|p| p.p50), "p99": p.map(|p| p.p99)})
}

/// CPU time of this thread, ms: the tracker's cost without the time other processes took the core.
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes a timespec; CLOCK_THREAD_CPUTIME_ID exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_timed_call_adds_one_sample_of_each() {
        let mut c = Cost::default();
        assert_eq!(c.time(|| 7), 7);
        c.time(|| (0..200_000u64).map(std::hint::black_box).sum::<u64>());
        assert_eq!((c.ms.len(), c.cpu_ms.len()), (2, 2));
        assert!(c.ms.iter().chain(&c.cpu_ms).all(|v| *v >= 0.0));
    }

    #[test]
    fn two_cameras_at_30_fps_need_60_frames_of_the_median() {
        let c = Cost {
            ms: vec![],
            cpu_ms: vec![10.0, 2.0, 5.0],
        };
        assert_eq!(c.core_fraction_2cams_30fps(), Some(0.3));
        assert_eq!(Cost::default().core_fraction_2cams_30fps(), None);
    }

    #[test]
    fn p50_p99_are_null_without_samples() {
        assert_eq!(p50_p99(&[]), json!({"p50": null, "p99": null}));
        assert_eq!(p50_p99(&[3.0, 1.0, 2.0]), json!({"p50": 2.0, "p99": 3.0}));
    }
}
