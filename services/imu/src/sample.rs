//! From a decoded MTData to an `ImuSample`: plausibility checks and sensor-counter gaps.

use crate::config::Limits;
use crate::mtdata::MtData;
use gaze_common::msg::{ImuSample, imu_flags};

/// Why a measurement is not published.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejected {
    #[error("a value is NaN or infinite")]
    NonFinite,
    #[error("a value is beyond the sensor's physical range")]
    OutOfRange,
    #[error("the configuration sends no calibrated acceleration and rate of turn")]
    Incomplete,
}

fn check(v: [f32; 3], max: f64) -> Result<[f64; 3], Rejected> {
    let v = v.map(f64::from);
    if v.iter().any(|x| !x.is_finite()) {
        Err(Rejected::NonFinite)
    } else if v.iter().any(|x| x.abs() > max) {
        Err(Rejected::OutOfRange)
    } else {
        Ok(v)
    }
}

/// The bus message for `m`, without `seq`, `t_ns` and the gap flag (the driver's business).
pub fn to_imu_sample(m: &MtData, limits: &Limits) -> Result<ImuSample, Rejected> {
    let (Some(acc), Some(gyr)) = (m.acc, m.gyr) else {
        return Err(Rejected::Incomplete);
    };
    let mut s = ImuSample {
        acc: check(acc, limits.max_acc_m_s2)?,
        gyr: check(gyr, limits.max_gyr_rad_s)?,
        quat: [1.0, 0.0, 0.0, 0.0],
        sensor_counter: m.counter.map_or(0, u32::from),
        ..ImuSample::default()
    };
    if let Some(mag) = m.mag {
        s.mag = check(mag, limits.max_mag)?;
        s.flags |= imu_flags::HAS_MAG;
    }
    if let Some(o) = m.orientation {
        let raw: &[f32] = match &o {
            crate::mtdata::Orientation::Quaternion(q) => q,
            crate::mtdata::Orientation::Euler(e) => e,
            crate::mtdata::Orientation::Matrix(r) => r,
        };
        if raw.iter().any(|x| !x.is_finite()) {
            return Err(Rejected::NonFinite);
        }
        if let crate::mtdata::Orientation::Quaternion(q) = o {
            let norm = q.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > limits.quat_norm_tolerance {
                return Err(Rejected::OutOfRange);
            }
        }
        s.quat = o.to_wxyz().ok_or(Rejected::OutOfRange)?;
        s.flags |= imu_flags::HAS_ORIENTATION;
    }
    Ok(s)
}

/// Follows the 16-bit sample counter and says how many samples went missing before each one.
#[derive(Debug, Clone, Default)]
pub struct CounterTracker {
    last: Option<u16>,
}

impl CounterTracker {
    /// Forget the previous sample (after a reconfiguration the device restarts its counter).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Samples lost between the previous counter and `counter` (wrapping at 65535).
    pub fn missed(&mut self, counter: u16) -> u16 {
        let missed = self
            .last
            .map_or(0, |last| counter.wrapping_sub(last).wrapping_sub(1));
        self.last = Some(counter);
        missed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mtdata::Orientation;

    const LIMITS: Limits = Limits {
        max_acc_m_s2: 200.0,
        max_gyr_rad_s: 40.0,
        max_mag: 20.0,
        quat_norm_tolerance: 0.01,
    };

    fn good() -> MtData {
        MtData {
            acc: Some([0.0, 0.0, 9.81]),
            gyr: Some([0.1, 0.0, 0.0]),
            mag: Some([0.4, 0.0, -0.9]),
            orientation: Some(Orientation::Quaternion([1.0, 0.0, 0.0, 0.0])),
            counter: Some(7),
            ..MtData::default()
        }
    }

    #[test]
    fn a_good_measurement_converts() {
        let s = to_imu_sample(&good(), &LIMITS).unwrap();
        assert_eq!(s.acc, [0.0, 0.0, 9.8100004196167]);
        assert_eq!(s.sensor_counter, 7);
        assert_eq!(s.flags, imu_flags::HAS_MAG | imu_flags::HAS_ORIENTATION);
    }

    #[test]
    fn nan_and_impossible_values_are_rejected() {
        let mut m = good();
        m.gyr = Some([f32::NAN, 0.0, 0.0]);
        assert_eq!(to_imu_sample(&m, &LIMITS), Err(Rejected::NonFinite));
        let mut m = good();
        m.acc = Some([0.0, 0.0, 1e6]);
        assert_eq!(to_imu_sample(&m, &LIMITS), Err(Rejected::OutOfRange));
        let mut m = good();
        m.mag = Some([f32::INFINITY, 0.0, 0.0]);
        assert_eq!(to_imu_sample(&m, &LIMITS), Err(Rejected::NonFinite));
        let mut m = good();
        m.orientation = Some(Orientation::Quaternion([2.0, 0.0, 0.0, 0.0]));
        assert_eq!(to_imu_sample(&m, &LIMITS), Err(Rejected::OutOfRange));
        let mut m = good();
        m.orientation = Some(Orientation::Euler([0.0, f32::NAN, 0.0]));
        assert_eq!(to_imu_sample(&m, &LIMITS), Err(Rejected::NonFinite));
        let mut m = good();
        m.gyr = None;
        assert_eq!(to_imu_sample(&m, &LIMITS), Err(Rejected::Incomplete));
    }

    #[test]
    fn counter_gaps_wrap_at_16_bits() {
        let mut t = CounterTracker::default();
        assert_eq!(t.missed(65534), 0);
        assert_eq!(t.missed(65535), 0);
        assert_eq!(t.missed(0), 0);
        assert_eq!(t.missed(3), 2);
        t.reset();
        assert_eq!(t.missed(100), 0);
    }
}
