//! Stabilization metrics (docs/design.md, "What is measured") from sampled truth, independent of who produced
//! it (the lab's offline and live runs, the recorder's report of a recording).
//!
//! Gaze error: the rotation between each camera's true orientation and the one that holds the target centred
//! and upright (`Truth::gaze_error`, parts in `gaze_error_ypr`); the worse eye counts. Steady state: samples
//! from `steady_from_s`. Gain and phase: eye-in-head on the stimulated axis against the ideal compensatory
//! eye-in-head rotation on that axis (for neck roll that is −head roll; for translation, atan(x/D)), fitted at
//! the stimulus frequency: gain 1, phase 0 is perfect.

use gaze_common::geometry::JointOrder;
use gaze_common::msg::Truth;
use serde::Serialize;

/// What to evaluate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsSpec {
    /// Samples before this time (`Truth::sim_time_s`) are the transient and not counted.
    pub steady_from_s: f64,
    /// Stimulus frequency for gain and phase; `None` skips them (e.g. sums of sines).
    pub freq_hz: Option<f64>,
    /// Stimulated joint index in `order` (for Zyx: 0 yaw, 1 pitch, 2 roll).
    pub axis: usize,
    pub order: JointOrder,
}

impl MetricsSpec {
    /// Counts from `steady_from_s`, fits gain and phase at `freq_hz` (if any) on joint `axis` of the default
    /// (Zyx) gimbal order.
    pub fn new(steady_from_s: f64, freq_hz: Option<f64>, axis: usize) -> Self {
        Self {
            steady_from_s,
            freq_hz,
            axis,
            order: JointOrder::Zyx,
        }
    }

    /// The same, for eyes whose gimbals turn in `order`.
    pub fn with_order(self, order: JointOrder) -> Self {
        Self { order, ..self }
    }
}

impl Default for MetricsSpec {
    /// Every sample, no gain or phase, roll (the axis most experiments stimulate) in Zyx order.
    fn default() -> Self {
        Self::new(0.0, None, 2)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisRms {
    pub yaw: f64,
    pub pitch: f64,
    pub roll: f64,
}

/// The per-mode object of metrics.json.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModeMetrics {
    pub residual_rms_deg: f64,
    /// `residual_rms_deg` over the same figure with the eyes fixed in the head (set by `with_baseline`).
    pub residual_ratio: f64,
    pub gain: Option<f64>,
    pub phase_deg: Option<f64>,
    pub per_axis_rms_deg: AxisRms,
    pub retinal_slip_rms_px_s: f64,
    pub max_error_deg: f64,
    pub samples: usize,
}

impl ModeMetrics {
    pub fn with_baseline(mut self, off_rms_deg: f64) -> Self {
        self.residual_ratio = if off_rms_deg > 0.0 {
            self.residual_rms_deg / off_rms_deg
        } else {
            f64::NAN
        };
        self
    }
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    if n == 0 { 0.0 } else { (s / n as f64).sqrt() }
}

/// Amplitude and phase of the best fit a·sin(ωt) + b·cos(ωt) + c.
fn fit_sine(t: &[f64], y: &[f64], f: f64) -> (f64, f64) {
    let w = std::f64::consts::TAU * f;
    let mut a = nalgebra::Matrix3::<f64>::zeros();
    let mut r = nalgebra::Vector3::<f64>::zeros();
    for (&t, &y) in t.iter().zip(y) {
        let x = nalgebra::Vector3::new((w * t).sin(), (w * t).cos(), 1.0);
        a += x * x.transpose();
        r += x * y;
    }
    let s = a.lu().solve(&r).unwrap_or_else(nalgebra::Vector3::zeros);
    (s[0].hypot(s[1]), s[1].atan2(s[0]))
}

/// The ideal eye-in-head angles of a truth sample: R_eih · E⁻¹ with E the gaze error rotation.
fn required_in_head(t: &Truth, e: usize, o: JointOrder) -> [f64; 3] {
    let eih = o.compose(t.eye_in_head[e]);
    let err = o.compose(t.gaze_error_ypr[e]);
    o.decompose(&(eih * err.inverse())).angles
}

pub fn compute(truth: &[Truth], spec: &MetricsSpec) -> ModeMetrics {
    let steady: Vec<&Truth> = truth
        .iter()
        .filter(|t| t.sim_time_s >= spec.steady_from_s)
        .collect();
    let eye_rms = |e: usize| rms(steady.iter().map(|t| t.gaze_error[e]));
    let worse = if eye_rms(1) > eye_rms(0) { 1 } else { 0 };
    let axis_rms = |k: usize| rms(steady.iter().map(|t| t.gaze_error_ypr[worse][k])).to_degrees();
    let slip = |e: usize| rms(steady.iter().map(|t| t.retinal_slip_px_s[e]));
    let max_error = steady
        .iter()
        .flat_map(|t| t.gaze_error)
        .fold(0.0f64, f64::max);
    let (gain, phase_deg) = match spec.freq_hz {
        Some(f) if steady.len() > 10 => {
            let ts: Vec<f64> = steady.iter().map(|t| t.sim_time_s).collect();
            let eye: Vec<f64> = steady
                .iter()
                .map(|t| t.eye_in_head[worse][spec.axis])
                .collect();
            let req: Vec<f64> = steady
                .iter()
                .map(|t| required_in_head(t, worse, spec.order)[spec.axis])
                .collect();
            let (ae, pe) = fit_sine(&ts, &eye, f);
            let (ar, pr) = fit_sine(&ts, &req, f);
            let mut dp = (pe - pr).to_degrees();
            while dp > 180.0 {
                dp -= 360.0;
            }
            while dp <= -180.0 {
                dp += 360.0;
            }
            if ar > 0.0 {
                (Some(ae / ar), Some(dp))
            } else {
                (None, None)
            }
        }
        _ => (None, None),
    };
    ModeMetrics {
        residual_rms_deg: eye_rms(worse).to_degrees(),
        residual_ratio: 1.0,
        gain,
        phase_deg,
        per_axis_rms_deg: AxisRms {
            yaw: axis_rms(0),
            pitch: axis_rms(1),
            roll: axis_rms(2),
        },
        retinal_slip_rms_px_s: slip(0).max(slip(1)),
        max_error_deg: max_error.to_degrees(),
        samples: steady.len(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, eye_roll: f64, err_roll: f64) -> Truth {
        let mut tr = Truth {
            sim_time_s: t,
            ..Truth::default()
        };
        for e in 0..2 {
            tr.eye_in_head[e] = [0.0, 0.0, eye_roll];
            tr.gaze_error_ypr[e] = [0.0, 0.0, err_roll];
            tr.gaze_error[e] = err_roll.abs();
        }
        tr
    }

    #[test]
    fn half_compensation_has_gain_half_and_rms_of_the_remainder() {
        // Required eye roll −0.2 sin ωt; the eye does −0.1 sin ωt; the error is +0.1 sin ωt.
        let f = 0.5;
        let w = std::f64::consts::TAU * f;
        let truth: Vec<Truth> = (0..4000)
            .map(|i| {
                let t = i as f64 * 0.005;
                sample(t, -0.1 * (w * t).sin(), 0.1 * (w * t).sin())
            })
            .collect();
        let spec = MetricsSpec::new(2.0, Some(f), 2);
        let m = compute(&truth, &spec).with_baseline(0.2f64.to_degrees() / 2f64.sqrt());
        assert!((m.gain.unwrap() - 0.5).abs() < 1e-3, "{m:?}");
        assert!(m.phase_deg.unwrap().abs() < 0.5, "{m:?}");
        assert!(
            (m.residual_rms_deg - 0.1f64.to_degrees() / 2f64.sqrt()).abs() < 0.01,
            "{m:?}"
        );
        assert!((m.residual_ratio - 0.5).abs() < 0.01);
        assert!((m.per_axis_rms_deg.roll - m.residual_rms_deg).abs() < 1e-9);
        assert!((m.max_error_deg - 0.1f64.to_degrees()).abs() < 0.01);
    }
}
