//! Stabilization metrics (docs/design.md, "What is measured") from sampled truth, independent of who produced
//! it (the lab's offline and live runs, the recorder's report of a recording).
//!
//! Gaze error: the rotation between each camera's true orientation and the one that holds the target centred
//! and upright (`Truth::gaze_error`, parts in `gaze_error_ypr`); the worse eye counts. Steady state: samples
//! from `steady_from_s`. Gain and phase: eye-in-head on the stimulated axis against the ideal compensatory
//! eye-in-head rotation on that axis (for neck roll that is −head roll; for translation, atan(x/D)), fitted at
//! the stimulus frequency: gain 1, phase 0 is perfect. Retinal slip: the target's image velocity
//! (`Truth::retinal_slip_px_s`), the worse eye's, in px/s and, through the cameras' focal length, in °/s.
//!
//! A run whose target is hidden or steps (`TargetEvent`, from the experiment's `[[target_change]]`) is also
//! judged per change (`target_events`): how fast the error grows while the target is hidden, and how long
//! until it is back within twice the steady residual. A run whose IMU falls silent (`ImuOutageEvent`, from
//! the experiment's `[[imu_outage]]`) is judged per outage (`imu_outages`) the same way: the error during
//! it, the residual in the second after it against the steady one, and the time back within twice that.

use crate::percentiles::nearest_rank;
use gaze_common::geometry::{JointOrder, Rot, geodesic};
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
    /// The cameras' focal length, px per radian at the image centre, to give the slip in °/s (`None`: px/s
    /// only).
    pub focal_px: Option<f64>,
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
            focal_px: None,
        }
    }

    /// The same, for eyes whose gimbals turn in `order`.
    pub fn with_order(self, order: JointOrder) -> Self {
        Self { order, ..self }
    }

    /// The same, for cameras of focal length `focal_px` (px per radian at the image centre).
    pub fn with_focal_px(self, focal_px: f64) -> Self {
        Self {
            focal_px: Some(focal_px),
            ..self
        }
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
    /// The worse eye's (by RMS).
    pub retinal_slip_rms_px_s: f64,
    /// The same in °/s, and its 99th percentile (null without the focal length).
    pub retinal_slip_rms_deg_s: Option<f64>,
    pub retinal_slip_p99_deg_s: Option<f64>,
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

/// RMS gaze error (deg) of the samples in [from_s, to_s) of the stimulus: a window of a run (before and
/// after a fault, say) instead of its whole steady state.
pub fn residual_rms_between(truth: &[Truth], spec: &MetricsSpec, from_s: f64, to_s: f64) -> f64 {
    let window: Vec<Truth> = truth
        .iter()
        .filter(|t| t.sim_time_s < to_s)
        .copied()
        .collect();
    let spec = MetricsSpec {
        steady_from_s: from_s,
        ..*spec
    };
    compute(&window, &spec).residual_rms_deg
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
    let slip_eye = if slip(1) > slip(0) { 1 } else { 0 };
    let mut slips: Vec<f64> = steady
        .iter()
        .map(|t| t.retinal_slip_px_s[slip_eye])
        .collect();
    slips.sort_by(f64::total_cmp);
    let px_to_deg = |px: f64| spec.focal_px.map(|f| (px / f).to_degrees());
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
        retinal_slip_rms_px_s: slip(slip_eye),
        retinal_slip_rms_deg_s: px_to_deg(slip(slip_eye)),
        retinal_slip_p99_deg_s: nearest_rank(&slips, 0.99).and_then(px_to_deg),
        max_error_deg: max_error.to_degrees(),
        samples: steady.len(),
    }
}

/// A change of the target in a run: at `at_s` it moved, or was hidden for `hidden_s` (0: it only moved),
/// or both.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetEvent {
    pub at_s: f64,
    pub hidden_s: f64,
}

impl TargetEvent {
    /// When the target is seen again (at once for a change that hides nothing).
    pub fn seen_again_s(&self) -> f64 {
        self.at_s + self.hidden_s
    }
}

/// The error counts as back to steady once its RMS over this long from then on is within
/// `RECOVERED_WITHIN` × the steady residual: long enough (three frames at 15 fps) that one sample's noise
/// does not decide it.
pub const RECOVERY_WINDOW_S: f64 = 0.2;
pub const RECOVERED_WITHIN: f64 = 2.0;

/// How a run took one target change. The error is the worse eye's at each sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TargetEventMetrics {
    pub at_s: f64,
    pub hidden_s: f64,
    /// RMS error from the steady time to the run's first change, deg: what recovery is judged against.
    pub steady_rms_deg: f64,
    /// While hidden: the furthest the gaze error got from its value when the target was hidden (the
    /// rotation between the two), per second hidden, deg/s; null for a change that hides nothing.
    pub error_growth_deg_s: Option<f64>,
    /// From when the target is seen again (at once for a step) until the error's RMS over the next
    /// `RECOVERY_WINDOW_S` is within `RECOVERED_WITHIN` × `steady_rms_deg`, s; null if not before the run
    /// (or the next change) ends.
    pub recovery_s: Option<f64>,
    /// The largest error from the change to the end of the window that showed it recovered (or to the end
    /// of the run or the next change), deg.
    pub max_error_deg: f64,
}

/// Each of `events` (in time order) that the run `truth` reached, judged on it; `spec` gives the steady
/// time and the gimbal order.
pub fn target_events(
    truth: &[Truth],
    spec: &MetricsSpec,
    events: &[TargetEvent],
) -> Vec<TargetEventMetrics> {
    let error = worse_error_deg;
    let first = events.first().map_or(f64::INFINITY, |e| e.at_s);
    let steady_rms_deg = rms(truth
        .iter()
        .filter(|t| t.sim_time_s >= spec.steady_from_s && t.sim_time_s < first)
        .map(error));
    let end_s = truth.last().map_or(f64::NEG_INFINITY, |t| t.sim_time_s);
    events
        .iter()
        .enumerate()
        .filter(|(_, ev)| ev.at_s <= end_s)
        .map(|(i, ev)| {
            let until = events.get(i + 1).map_or(f64::INFINITY, |n| n.at_s);
            let during = |from: f64, to: f64| {
                truth
                    .iter()
                    .filter(move |t| t.sim_time_s >= from && t.sim_time_s < to)
            };
            let error_growth_deg_s = (ev.hidden_s > 0.0)
                .then(|| {
                    let mut hidden = during(ev.at_s, ev.seen_again_s());
                    let start = hidden.next()?;
                    let at_start = error_rotations(start, spec.order);
                    let furthest = hidden
                        .map(|t| {
                            let now = error_rotations(t, spec.order);
                            geodesic(&now[0], &at_start[0]).max(geodesic(&now[1], &at_start[1]))
                        })
                        .fold(0.0, f64::max);
                    Some(furthest.to_degrees() / ev.hidden_s)
                })
                .flatten();
            let after: Vec<&Truth> = during(ev.seen_again_s(), until).collect();
            let recovered = recovered_at(&after, steady_rms_deg);
            let recovery_s = recovered.map(|k| after[k].sim_time_s - ev.seen_again_s());
            let looked_until = recovered.map_or(until, |k| after[k].sim_time_s + RECOVERY_WINDOW_S);
            TargetEventMetrics {
                at_s: ev.at_s,
                hidden_s: ev.hidden_s,
                steady_rms_deg,
                error_growth_deg_s,
                recovery_s,
                max_error_deg: during(ev.at_s, looked_until).map(error).fold(0.0, f64::max),
            }
        })
        .collect()
}

/// The worse eye's gaze error at a sample, deg.
fn worse_error_deg(t: &Truth) -> f64 {
    t.gaze_error[0].max(t.gaze_error[1]).to_degrees()
}

/// The first of `after` (samples in time order) from which the error's RMS over `RECOVERY_WINDOW_S` is within
/// `RECOVERED_WITHIN` × `steady_rms_deg` (the window whole inside `after`).
fn recovered_at(after: &[&Truth], steady_rms_deg: f64) -> Option<usize> {
    (0..after.len()).find(|&k| {
        let window_end = after[k].sim_time_s + RECOVERY_WINDOW_S;
        let window = after[k..]
            .iter()
            .take_while(|t| t.sim_time_s < window_end)
            .map(|t| worse_error_deg(t));
        after.last().is_some_and(|l| l.sim_time_s >= window_end)
            && rms(window) <= RECOVERED_WITHIN * steady_rms_deg
    })
}

/// An interval of a run in which the IMU sent nothing (an experiment's `[[imu_outage]]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuOutageEvent {
    pub at_s: f64,
    pub duration_s: f64,
}

impl ImuOutageEvent {
    /// When the IMU sends again.
    pub fn until_s(&self) -> f64 {
        self.at_s + self.duration_s
    }
}

/// The residual after an outage is judged over this long from the IMU's return, s.
pub const AFTER_OUTAGE_S: f64 = 1.0;

/// How a run took one IMU outage. The error is the worse eye's at each sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImuOutageMetrics {
    pub at_s: f64,
    pub duration_s: f64,
    /// RMS error from the steady time to the run's first outage, deg.
    pub steady_rms_deg: f64,
    /// RMS error while the IMU was silent, deg.
    pub during_rms_deg: f64,
    /// The largest error while it was silent, deg.
    pub during_max_error_deg: f64,
    /// RMS error over `AFTER_OUTAGE_S` from its return, deg, and that over `steady_rms_deg`.
    pub after_rms_deg: f64,
    pub after_ratio: f64,
    /// From its return until the error's RMS over the next `RECOVERY_WINDOW_S` is within `RECOVERED_WITHIN` ×
    /// `steady_rms_deg`, s; null if not before the run (or the next outage) ends.
    pub recovery_s: Option<f64>,
}

/// Each of `outages` (in time order) that the run `truth` reached, judged on it; `spec` gives the steady time.
pub fn imu_outages(
    truth: &[Truth],
    spec: &MetricsSpec,
    outages: &[ImuOutageEvent],
) -> Vec<ImuOutageMetrics> {
    let first = outages.first().map_or(f64::INFINITY, |o| o.at_s);
    let between = |from: f64, to: f64| {
        truth
            .iter()
            .filter(move |t| t.sim_time_s >= from && t.sim_time_s < to)
    };
    let steady_rms_deg = rms(between(spec.steady_from_s, first).map(worse_error_deg));
    let end_s = truth.last().map_or(f64::NEG_INFINITY, |t| t.sim_time_s);
    outages
        .iter()
        .enumerate()
        .filter(|(_, o)| o.at_s <= end_s)
        .map(|(i, o)| {
            let until = outages.get(i + 1).map_or(f64::INFINITY, |n| n.at_s);
            let back = o.until_s();
            let after_rms_deg =
                rms(between(back, (back + AFTER_OUTAGE_S).min(until)).map(worse_error_deg));
            let after: Vec<&Truth> = between(back, until).collect();
            ImuOutageMetrics {
                at_s: o.at_s,
                duration_s: o.duration_s,
                steady_rms_deg,
                during_rms_deg: rms(between(o.at_s, back).map(worse_error_deg)),
                during_max_error_deg: between(o.at_s, back)
                    .map(worse_error_deg)
                    .fold(0.0, f64::max),
                after_rms_deg,
                after_ratio: after_rms_deg / steady_rms_deg,
                recovery_s: recovered_at(&after, steady_rms_deg)
                    .map(|k| after[k].sim_time_s - back),
            }
        })
        .collect()
}

/// Each eye's gaze error as a rotation.
fn error_rotations(t: &Truth, order: JointOrder) -> [Rot; 2] {
    [0, 1].map(|e| order.compose(t.gaze_error_ypr[e]))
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

    #[test]
    fn slip_in_degrees_per_second_is_the_worse_eyes_through_the_focal_length() {
        // Left eye 0..99 px/s, right eye half that: with 400 px per radian, 100 px/s is 14.3°/s.
        let truth: Vec<Truth> = (0..100)
            .map(|i| {
                let mut t = sample(i as f64 * 0.01, 0.0, 0.0);
                t.retinal_slip_px_s = [i as f64, i as f64 / 2.0];
                t
            })
            .collect();
        let plain = compute(&truth, &MetricsSpec::default());
        assert_eq!(
            (plain.retinal_slip_rms_deg_s, plain.retinal_slip_p99_deg_s),
            (None, None)
        );
        let m = compute(&truth, &MetricsSpec::default().with_focal_px(400.0));
        let rms_px = (truth
            .iter()
            .map(|t| t.retinal_slip_px_s[0].powi(2))
            .sum::<f64>()
            / 100.0)
            .sqrt();
        assert_eq!(m.retinal_slip_rms_px_s, rms_px);
        let deg = |px: f64| (px / 400.0).to_degrees();
        assert!((m.retinal_slip_rms_deg_s.unwrap() - deg(rms_px)).abs() < 1e-12);
        // Nearest rank: the 99th of 100 samples, 98 px/s.
        assert!((m.retinal_slip_p99_deg_s.unwrap() - deg(98.0)).abs() < 1e-12);
    }

    /// 40 s of truth whose gaze error is all yaw, `error(t)` rad, in both eyes.
    fn run_with(error: impl Fn(f64) -> f64) -> Vec<Truth> {
        (0..8000)
            .map(|i| {
                let t = i as f64 * 0.005;
                let mut tr = sample(t, 0.0, 0.0);
                for e in 0..2 {
                    tr.gaze_error_ypr[e] = [error(t), 0.0, 0.0];
                    tr.gaze_error[e] = error(t).abs();
                }
                tr
            })
            .collect()
    }

    #[test]
    fn a_hidden_target_and_a_step_are_judged_by_growth_and_time_back_to_steady() {
        let steady = 0.1f64.to_radians();
        // Hidden from 20 s to 22 s: the error runs away at 1°/s, then takes 0.3 s to come back. A step at
        // 30 s: 5° off for 0.25 s.
        let truth = run_with(|t| {
            if (20.0..22.0).contains(&t) {
                steady + (t - 20.0).to_radians()
            } else if (22.0..22.3).contains(&t) {
                3f64.to_radians()
            } else if (30.0..30.25).contains(&t) {
                5f64.to_radians()
            } else {
                steady
            }
        });
        let events = [
            TargetEvent {
                at_s: 20.0,
                hidden_s: 2.0,
            },
            TargetEvent {
                at_s: 30.0,
                hidden_s: 0.0,
            },
            TargetEvent {
                at_s: 50.0,
                hidden_s: 1.0,
            },
        ];
        let m = target_events(&truth, &MetricsSpec::new(5.0, None, 2), &events);
        assert_eq!(m.len(), 2, "the run ends before the third: {m:?}");
        let (hidden, step) = (&m[0], &m[1]);
        assert!((hidden.steady_rms_deg - 0.1).abs() < 1e-9, "{hidden:?}");
        // The furthest: 1.995° from where it was, in 2 s.
        let growth = hidden.error_growth_deg_s.unwrap();
        assert!((growth - 1.995 / 2.0).abs() < 1e-6, "{hidden:?}");
        assert!(
            (hidden.recovery_s.unwrap() - 0.3).abs() < 1e-6,
            "{hidden:?}"
        );
        assert!((hidden.max_error_deg - 3.0).abs() < 1e-9, "{hidden:?}");
        assert_eq!(step.error_growth_deg_s, None);
        assert!((step.recovery_s.unwrap() - 0.25).abs() < 1e-6, "{step:?}");
        assert!((step.max_error_deg - 5.0).abs() < 1e-9);
        // Never back within twice the steady residual: no recovery time.
        let lost = run_with(|t| if t < 20.0 { steady } else { 3.0 * steady });
        let m = target_events(&lost, &MetricsSpec::new(5.0, None, 2), &events[..1]);
        assert_eq!(m[0].recovery_s, None);
    }

    #[test]
    fn an_imu_outage_is_judged_by_the_error_during_it_the_second_after_and_the_time_back() {
        let steady = 0.1f64.to_radians();
        // Silent from 20 s to 25 s: the error grows to 1° (linearly), is 0.4° for 0.5 s after, then steady.
        let truth = run_with(|t| {
            if (20.0..25.0).contains(&t) {
                steady + (0.9 * (t - 20.0) / 5.0).to_radians()
            } else if (25.0..25.5).contains(&t) {
                0.4f64.to_radians()
            } else {
                steady
            }
        });
        let outages = [
            ImuOutageEvent {
                at_s: 20.0,
                duration_s: 5.0,
            },
            ImuOutageEvent {
                at_s: 60.0,
                duration_s: 1.0,
            },
        ];
        let m = imu_outages(&truth, &MetricsSpec::new(5.0, None, 2), &outages);
        let [o] = &m[..] else {
            panic!("the run ends before the second: {m:?}")
        };
        assert!((o.steady_rms_deg - 0.1).abs() < 1e-9, "{o:?}");
        assert!((o.during_max_error_deg - 0.9998).abs() < 1e-3, "{o:?}");
        assert!(o.during_rms_deg > 0.5 && o.during_rms_deg < 0.7, "{o:?}");
        // Half the second after at 0.4°, half at 0.1°: √((0.16 + 0.01)/2).
        let after = (0.085f64).sqrt();
        assert!((o.after_rms_deg - after).abs() < 1e-3, "{o:?}");
        assert!((o.after_ratio - after / 0.1).abs() < 1e-2, "{o:?}");
        // Back once the next 0.2 s hold at most 8 samples of 0.4° in 40: √((8·0.16 + 32·0.01)/40) = 0.2°.
        assert!((o.recovery_s.unwrap() - 0.46).abs() < 1e-6, "{o:?}");
    }
}
