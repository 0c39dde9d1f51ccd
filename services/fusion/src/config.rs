//! `config/fusion.toml`: what the control law knows about the robot (geometry, timing) and its gains.
//! Angles in the file are degrees (the edge of the system); the law works in radians.

use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use gaze_common::geometry::{JointOrder, Vec3};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    /// Gimbal joint order of the OSMs (must match the motor service and the plant).
    #[serde(default)]
    pub joint_order: JointOrder,
    /// Nominal IMU period, s; used for the first sample and to bound a bad Δt.
    pub imu_period_s: f64,
    /// Distance from the eyes' midpoint to the target at start, m (the paper's screen at 1 m).
    pub target_depth_m: f64,
    /// Centre of rotation of each eye (left, right) in the head frame, relative to the IMU, m.
    pub eye_offset_m: [[f64; 3]; 2],
    /// The neck's pivot (where roll and pitch turn the head) relative to the IMU, head frame, m.
    pub neck_pivot_m: [f64; 3],
    /// Time from the end of the IMU's averaging window to the `t_ns` stamp of the sample (transmission), s.
    pub imu_latency_s: f64,
    /// Time from publishing a command to the drive's position loop taking it: the bus and the profile, s.
    pub actuation_delay_s: f64,
    /// The drives' position loop: −3 dB bandwidth, Hz, and damping (a 2nd-order loop), which the law
    /// commands through the inverse of; the measured delay (`best.actuation_memory_s`) replaces the bandwidth.
    pub servo_bandwidth_hz: f64,
    pub servo_damping: f64,
    /// The drives' speed and acceleration limits at the output (the profile generator's), rad/s, rad/s².
    pub servo_max_speed_rad_s: f64,
    pub servo_max_accel_rad_s2: f64,
    /// Joint limits per eye joint, degrees (in joint order), symmetric.
    pub limit_deg: [f64; 3],
    pub paper: PaperConfig,
    pub best: BestConfig,
    pub takeover: TakeoverConfig,
    pub vision: VisionConfig,
    pub quick_phase: QuickPhaseConfig,
}

/// `best`'s quick phases (vestibular nystagmus): when holding the gaze would drive a yaw or pitch joint into
/// its stop, a fast movement re-centres it and the gaze holds a point of the world there; the target is
/// re-acquired once it is back within reach.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuickPhaseConfig {
    /// A quick phase starts when a joint's predicted angle comes this close to its stop, degrees.
    pub stop_margin_deg: f64,
    /// Each quick phase is as long as the drives at their speed and acceleration limits cover in this time
    /// (its amplitude follows from it), s.
    pub duration_s: f64,
    /// The target is re-acquired once looking at it leaves every joint this much further from its stop than
    /// `stop_margin_deg`, degrees (so that the gaze does not hop between the target and the stop).
    pub reacquire_margin_deg: f64,
}

impl QuickPhaseConfig {
    /// The amplitude of a quick phase: 80 % of what a drive at `max_speed` (rad/s) and `max_accel` (rad/s²)
    /// covers from rest to rest in `duration_s` (the slow phase goes on under it), rad.
    pub fn amplitude_rad(&self, max_speed: f64, max_accel: f64) -> f64 {
        let t = self.duration_s;
        let reach = if t * max_accel > 2.0 * max_speed {
            max_speed * (t - max_speed / max_accel)
        } else {
            max_accel * (t / 2.0).powi(2)
        };
        0.8 * reach
    }
}

/// When vision stops counting though the tracker still publishes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// The target is lost (the law goes VOR-only) once this many frames of a camera have come since any
    /// camera last found it; it is back with the next frame that finds it.
    pub lost_after_frames: u32,
}

/// A fusion that starts while the drives hold the eyes (a restart) starts from their targets: how its
/// commands then join the law's.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TakeoverConfig {
    /// Per joint, how fast the commands may move towards the law's, deg/s (per command: this × the IMU
    /// period).
    pub rate_deg_s: f64,
    /// For at least this long, s, and after it until they have caught up: the law's first estimates, from
    /// where the eyes were held, are corrected by the first frames.
    pub min_s: f64,
}

/// The paper's scheme (section V): aVOR + lVOR integrators, each frame resets the lVOR.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperConfig {
    /// Leak of the lVOR velocity integrator, s: without one an accelerometer bias runs away.
    pub velocity_leak_s: f64,
}

/// Our estimator.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BestConfig {
    /// IMU history kept to re-apply delayed observations at their exposure time, s.
    pub history_s: f64,
    /// Share of a position innovation applied per observation (per camera).
    pub position_gain: f64,
    /// Share of the innovation, per frame period, fed into the velocity estimate.
    pub velocity_gain: f64,
    /// Share of a torsion innovation applied per observation.
    pub torsion_gain: f64,
    /// Gain from the angular innovation to the gyro bias, 1/s.
    pub bias_gain: f64,
    /// Frame period the velocity gain refers to, s.
    pub frame_period_s: f64,
    /// Time constant of the accelerometer's tilt correction, s.
    pub tilt_time_constant_s: f64,
    /// The same about the line of sight (vision's roll corrects that axis too), s.
    pub tilt_roll_time_constant_s: f64,
    /// Leak of the velocity estimate while vision is lost, s (bounds the lVOR's drift).
    pub velocity_leak_s: f64,
    /// Start-up window over which the gyro bias and the tilt are averaged (head still), s.
    pub startup_s: f64,
    /// The start-up estimate is discarded if any gyro axis moved more than this, deg/s.
    pub startup_max_rate_deg_s: f64,
    /// Share of a stereo pair's range innovation applied (the range where the two cameras' rays cross
    /// against the estimate's).
    pub range_gain: f64,
    /// Time constant of the range's pull to `target_depth_m` while vision is on, s: a weak prior for when
    /// the two cameras do not see the target together.
    pub range_prior_s: f64,
    /// An observation this far from where the estimate expects the target, degrees, re-acquires it at once
    /// (a saccade: the whole innovation, none of it as velocity).
    pub saccade_threshold_deg: f64,
    /// Window over which each joint's predictor averages its motion's centre, excursion and rate, s.
    pub prediction_window_s: f64,
    /// Above this share of the drives' loop bandwidth the commanded oscillation rolls off, to nothing at 1.5
    /// times it: the loop's phase there is beyond what its model knows.
    pub prediction_rolloff: f64,
    /// The actuation delay is measured from the commands and the encoders (`actuation`), forgetting over this
    /// long, s; absent: `actuation_delay_s` is used as configured.
    #[serde(default)]
    pub actuation_memory_s: Option<f64>,
    /// The configured delay's weight against the measurement: as many encoder reads at 1 rad/s.
    pub actuation_prior_weight: f64,
    /// Two cameras' frames exposed at most this far apart are a stereo pair, s.
    pub stereo_max_skew_s: f64,
    /// Share of each camera's offset from its pair's crossing learnt per pair as the camera's own
    /// calibration error (the rays of two calibrated cameras meet; a vertical disparity says they are not).
    pub disparity_gain: f64,
}

impl Validate for FusionConfig {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("imu_period_s", self.imu_period_s, 1e-3, 0.1)?;
        in_range("target_depth_m", self.target_depth_m, 0.05, 100.0)?;
        for (i, e) in self.eye_offset_m.iter().enumerate() {
            for (j, v) in e.iter().enumerate() {
                in_range(&format!("eye_offset_m[{i}][{j}]"), *v, -0.5, 0.5)?;
            }
        }
        for (j, v) in self.neck_pivot_m.iter().enumerate() {
            in_range(&format!("neck_pivot_m[{j}]"), *v, -0.5, 0.5)?;
        }
        in_range("imu_latency_s", self.imu_latency_s, 0.0, 0.2)?;
        in_range("actuation_delay_s", self.actuation_delay_s, 0.0, 0.3)?;
        in_range("servo_bandwidth_hz", self.servo_bandwidth_hz, 0.5, 200.0)?;
        in_range("servo_damping", self.servo_damping, 0.2, 2.0)?;
        in_range(
            "servo_max_speed_rad_s",
            self.servo_max_speed_rad_s,
            0.01,
            100.0,
        )?;
        in_range(
            "servo_max_accel_rad_s2",
            self.servo_max_accel_rad_s2,
            0.1,
            1e5,
        )?;
        for (j, v) in self.limit_deg.iter().enumerate() {
            in_range(&format!("limit_deg[{j}]"), *v, 1.0, 89.0)?;
        }
        in_range("velocity_leak_s", self.paper.velocity_leak_s, 0.05, 1e4)
            .map_err(|e| e.within("paper"))?;
        let t = &self.takeover;
        in_range("rate_deg_s", t.rate_deg_s, 1.0, 1000.0).map_err(|e| e.within("takeover"))?;
        in_range("min_s", t.min_s, 0.0, 10.0).map_err(|e| e.within("takeover"))?;
        in_range_u(
            "lost_after_frames",
            self.vision.lost_after_frames.into(),
            1,
            1000,
        )
        .map_err(|e| e.within("vision"))?;
        let q = &self.quick_phase;
        for (k, v, lo, hi) in [
            ("stop_margin_deg", q.stop_margin_deg, 0.0, 20.0),
            ("duration_s", q.duration_s, 0.01, 1.0),
            ("reacquire_margin_deg", q.reacquire_margin_deg, 0.0, 20.0),
        ] {
            in_range(k, v, lo, hi).map_err(|e| e.within("quick_phase"))?;
        }
        let b = &self.best;
        let checks = [
            ("history_s", b.history_s, 0.05, 5.0),
            ("position_gain", b.position_gain, 0.0, 1.0),
            ("velocity_gain", b.velocity_gain, 0.0, 1.0),
            ("torsion_gain", b.torsion_gain, 0.0, 1.0),
            ("bias_gain", b.bias_gain, 0.0, 10.0),
            ("frame_period_s", b.frame_period_s, 1e-3, 1.0),
            ("tilt_time_constant_s", b.tilt_time_constant_s, 0.1, 1e4),
            (
                "tilt_roll_time_constant_s",
                b.tilt_roll_time_constant_s,
                0.1,
                1e4,
            ),
            ("velocity_leak_s", b.velocity_leak_s, 0.05, 1e4),
            ("startup_s", b.startup_s, 0.0, 30.0),
            (
                "startup_max_rate_deg_s",
                b.startup_max_rate_deg_s,
                0.0,
                100.0,
            ),
            ("prediction_window_s", b.prediction_window_s, 0.1, 100.0),
            ("saccade_threshold_deg", b.saccade_threshold_deg, 0.1, 90.0),
            ("prediction_rolloff", b.prediction_rolloff, 0.1, 10.0),
            ("actuation_prior_weight", b.actuation_prior_weight, 0.0, 1e6),
            ("range_gain", b.range_gain, 0.0, 1.0),
            ("range_prior_s", b.range_prior_s, 0.1, 1e6),
            ("stereo_max_skew_s", b.stereo_max_skew_s, 0.0, 0.1),
            ("disparity_gain", b.disparity_gain, 0.0, 1.0),
        ];
        for (k, v, lo, hi) in checks {
            in_range(k, v, lo, hi).map_err(|e| e.within("best"))?;
        }
        if let Some(m) = b.actuation_memory_s {
            in_range("actuation_memory_s", m, 0.5, 1e4).map_err(|e| e.within("best"))?;
        }
        Ok(())
    }
}

impl FusionConfig {
    /// The drives' position loop's lag at low frequency, 2ζ/ωn, s.
    pub fn servo_lag_s(&self) -> f64 {
        2.0 * self.servo_damping / (std::f64::consts::TAU * self.servo_bandwidth_hz)
    }

    pub fn eye_offset(&self, eye: usize) -> Vec3 {
        Vec3::from(self.eye_offset_m[eye])
    }

    /// Where the target is at start in the head (IMU) frame: straight ahead of the eyes' midpoint.
    pub fn initial_target(&self) -> Vec3 {
        (self.eye_offset(0) + self.eye_offset(1)) / 2.0 + Vec3::new(self.target_depth_m, 0.0, 0.0)
    }

    pub fn limits_rad(&self) -> [f64; 3] {
        self.limit_deg.map(f64::to_radians)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::config::{ConfigError, parse};
    use std::path::Path;

    const FILE: &str = "config/fusion.toml";

    /// The shipped file with `from` replaced by `to` (which must be there), parsed.
    fn edited(from: &str, to: &str) -> Result<FusionConfig, ConfigError> {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../..")
                .join(FILE),
        )
        .unwrap();
        assert!(text.contains(from), "{from:?} is not in {FILE}");
        parse(&text.replacen(from, to, 1), Path::new(FILE))
    }

    #[test]
    fn bad_values_name_the_file_the_key_and_what_is_allowed() {
        edited("", "").expect("the shipped file loads");
        let cases = [
            // Unknown key (a typo in a section): named, with the keys that are allowed.
            (
                "position_gain =",
                "position_gian =",
                "best.position_gian",
                "position_gain",
            ),
            // Wrong type.
            (
                "target_depth_m = 1.0",
                "target_depth_m = \"far\"",
                "target_depth_m",
                "expected f64",
            ),
            // Out of range, and NaN.
            (
                "position_gain = 0.2",
                "position_gain = 1.5",
                "best.position_gain",
                "allowed 0 to 1",
            ),
            (
                "imu_period_s = 0.016666667",
                "imu_period_s = nan",
                "imu_period_s",
                "allowed 0.001 to 0.1",
            ),
            // An array of the wrong length.
            (
                "limit_deg = [30.0, 30.0, 20.0]",
                "limit_deg = [30.0, 30.0]",
                "limit_deg",
                "expected an array of length 3",
            ),
            // A missing key.
            (
                "target_depth_m = 1.0",
                "",
                "(top level)",
                "missing field `target_depth_m`",
            ),
            // Frames to lose the target: at least one, a whole number.
            (
                "lost_after_frames = 4",
                "lost_after_frames = 0",
                "vision.lost_after_frames",
                "allowed 1 to 1000",
            ),
            (
                "lost_after_frames = 4",
                "lost_after_frames = 2.5",
                "vision.lost_after_frames",
                "expected u32",
            ),
        ];
        for (from, to, key, allowed) in cases {
            let e = edited(from, to).unwrap_err();
            let s = e.to_string();
            assert!(s.starts_with(FILE), "{to:?}: {s}");
            assert_eq!(e.key(), Some(key), "{to:?}: {s}");
            assert!(s.contains(allowed), "{to:?} says {allowed}: {s}");
        }
    }
}
