//! An experiment file (`config/experiments/NAME.toml`): the stimulus, its timing, the axis the metrics fit,
//! the target distance and the frequencies of a sweep. The live simulator plays its stimulus; the lab's
//! offline runner, live runs and sweeps read the rest.

use crate::stimulus::Component;
use gaze_common::config::{Invalid, Validate, in_range};
use serde::Deserialize;

/// `config/experiments/NAME.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    pub description: String,
    pub duration_s: f64,
    /// Head still at the start (sensor start-up), s.
    pub settle_s: f64,
    /// Fade-in of the motion, s.
    pub ramp_s: f64,
    /// Metrics count from here, s.
    pub steady_after_s: f64,
    /// Stimulated eye axis for gain and phase: "yaw", "pitch" or "roll".
    pub axis: String,
    pub target_distance_m: f64,
    /// Default stimulus frequency (`--freq` overrides it).
    pub freq_hz: f64,
    pub stimulus: Vec<Component>,
    pub sweep: Sweep,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    pub freqs_hz: Vec<f64>,
    /// Periods simulated per frequency after the settle time (bounded below and above).
    pub periods: f64,
    pub min_duration_s: f64,
    pub max_duration_s: f64,
    /// Above this frequency the amplitude scales as 1/f, keeping peak velocity constant, Hz.
    pub constant_velocity_above_hz: f64,
}

impl Validate for Experiment {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("duration_s", self.duration_s, 1.0, 36_000.0)?;
        in_range("settle_s", self.settle_s, 0.0, 60.0)?;
        in_range("ramp_s", self.ramp_s, 0.0, 60.0)?;
        in_range("steady_after_s", self.steady_after_s, 0.0, self.duration_s)?;
        in_range("target_distance_m", self.target_distance_m, 0.1, 100.0)?;
        in_range("freq_hz", self.freq_hz, 0.001, 50.0)?;
        if self.axis_index().is_none() {
            return Err(Invalid::new("axis", "expected yaw, pitch or roll"));
        }
        for (i, c) in self.stimulus.iter().enumerate() {
            c.validate()
                .map_err(|e| e.within(&format!("stimulus[{i}]")))?;
        }
        for (i, f) in self.sweep.freqs_hz.iter().enumerate() {
            in_range(&format!("sweep.freqs_hz[{i}]"), *f, 0.001, 50.0)?;
        }
        in_range("sweep.periods", self.sweep.periods, 1.0, 1000.0)?;
        in_range(
            "sweep.min_duration_s",
            self.sweep.min_duration_s,
            1.0,
            3600.0,
        )?;
        in_range(
            "sweep.max_duration_s",
            self.sweep.max_duration_s,
            self.sweep.min_duration_s,
            36_000.0,
        )?;
        in_range(
            "sweep.constant_velocity_above_hz",
            self.sweep.constant_velocity_above_hz,
            0.01,
            50.0,
        )
    }
}

impl Experiment {
    /// Index of the stimulated axis in the (default Zyx) joint order.
    pub fn axis_index(&self) -> Option<usize> {
        ["yaw", "pitch", "roll"]
            .iter()
            .position(|a| *a == self.axis)
    }

    /// Whether every sine and sweep follows the experiment's frequency (`freq_hz`, or `--freq`), so that
    /// gain and phase can be fitted at that one frequency.
    pub fn single_frequency(&self) -> bool {
        self.stimulus.iter().all(|c| c.freq_hz.is_none())
    }
}
