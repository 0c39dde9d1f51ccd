//! Beyond the eyes' range (docs/design.md, "What is measured"): a head that turns further than an eye can
//! (a long yaw turn, a spin) needs quick phases, fast movements that re-centre the eye as vestibular
//! nystagmus does, or the eye sits at its stop and the target leaves the image. From truth alone, whoever
//! produced it and whatever the law says it did: the quick phases (where an eye joint turns faster than
//! `quick_phase_rad_s`), the gaze error outside them (the slow phase), the time any eye joint spends at its
//! stop, and the time the target is outside either camera's image. Steady state only, as `metrics::compute`.

use gaze_common::geometry::{Intrinsics, JointOrder, Vec3, from_wxyz, geodesic};
use gaze_common::msg::Truth;
use serde::Serialize;

/// An eye joint turning faster than this is in a quick phase, deg/s: above every slow phase the stimuli ask
/// for (the spin's 30 °/s, the yaw turn's 38 °/s peak) and below the drives' 172 °/s.
pub const QUICK_PHASE_DEG_S: f64 = 100.0;
/// The slow phase leaves out this much on each side of a quick phase, s: the drive's loop settling (≈ 2/ωn
/// at 8 Hz) and a frame of the target's re-acquisition.
pub const QUICK_PHASE_MARGIN_S: f64 = 0.05;
/// A joint this close to its stop is at it, deg.
pub const AT_STOP_WITHIN_DEG: f64 = 0.5;

/// What to evaluate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeSpec {
    /// Samples before this time are the transient and not counted.
    pub steady_from_s: f64,
    /// The eyes' gimbal order (of `Truth::gaze_error_ypr`).
    pub order: JointOrder,
    /// The gimbals' stops, ± per joint, rad.
    pub stops_rad: [f64; 3],
    /// The cameras' image (believed intrinsics: the line of sight is the ray through their image centre).
    pub image: Intrinsics,
    pub quick_phase_rad_s: f64,
    pub margin_s: f64,
    pub at_stop_within_rad: f64,
}

impl RangeSpec {
    /// With the thresholds above.
    pub fn new(
        steady_from_s: f64,
        order: JointOrder,
        stops_rad: [f64; 3],
        image: Intrinsics,
    ) -> Self {
        Self {
            steady_from_s,
            order,
            stops_rad,
            image,
            quick_phase_rad_s: QUICK_PHASE_DEG_S.to_radians(),
            margin_s: QUICK_PHASE_MARGIN_S,
            at_stop_within_rad: AT_STOP_WITHIN_DEG.to_radians(),
        }
    }
}

/// One quick phase: from the first sample of its fast movement to the sample after its last fast step, s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct QuickPhase {
    pub from_s: f64,
    pub until_s: f64,
}

impl QuickPhase {
    pub fn duration_s(&self) -> f64 {
        self.until_s - self.from_s
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QuickPhaseSummary {
    pub count: usize,
    /// Null without a quick phase.
    pub mean_duration_s: Option<f64>,
    pub max_duration_s: Option<f64>,
}

/// The keys each mode of metrics.json gets.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RangeMetrics {
    /// The worse eye's RMS gaze error outside the quick phases (and their margins), deg.
    pub slow_phase_rms_deg: f64,
    /// `slow_phase_rms_deg` over the eyes-fixed residual (set by `with_baseline`).
    pub slow_phase_ratio: f64,
    /// The worse eye's angular speed in the world between slow-phase samples, RMS, deg/s: how fast the scene's
    /// image moves while the eye holds it (with the target out of reach the slow phase holds the world, not
    /// the target, and the error to the target says nothing of it).
    pub slow_phase_eye_speed_deg_s: f64,
    /// `slow_phase_eye_speed_deg_s` over the eyes-fixed run's (the head's own speed; set by `with_baseline`).
    pub slow_phase_eye_speed_ratio: f64,
    pub quick_phases: QuickPhaseSummary,
    /// Time any eye joint is within `at_stop_within_rad` of its stop, s.
    pub time_at_stop_s: f64,
    /// Time the target is outside the image of either camera (or behind it), s.
    pub time_lost_s: f64,
}

impl RangeMetrics {
    /// The ratios against the eyes-fixed run: its residual, deg, and its `slow_phase_eye_speed_deg_s`.
    pub fn with_baseline(mut self, off_rms_deg: f64, off_eye_speed_deg_s: f64) -> Self {
        let ratio = |x: f64, off: f64| if off > 0.0 { x / off } else { f64::NAN };
        self.slow_phase_ratio = ratio(self.slow_phase_rms_deg, off_rms_deg);
        self.slow_phase_eye_speed_ratio =
            ratio(self.slow_phase_eye_speed_deg_s, off_eye_speed_deg_s);
        self
    }
}

/// The steady samples of `truth`.
fn steady<'a>(truth: &'a [Truth], spec: &RangeSpec) -> Vec<&'a Truth> {
    truth
        .iter()
        .filter(|t| t.sim_time_s >= spec.steady_from_s)
        .collect()
}

/// The fastest any eye joint turns from sample `a` to sample `b`, rad/s.
fn fastest_joint(a: &Truth, b: &Truth) -> f64 {
    let dt = b.sim_time_s - a.sim_time_s;
    if dt <= 0.0 {
        return 0.0;
    }
    (0..2)
        .flat_map(|e| (0..3).map(move |j| (b.eye_in_head[e][j] - a.eye_in_head[e][j]).abs() / dt))
        .fold(0.0, f64::max)
}

/// The quick phases of the steady part of `truth`, in time order: each a run of consecutive sample steps in
/// which some eye joint turns faster than `quick_phase_rad_s`.
pub fn quick_phases(truth: &[Truth], spec: &RangeSpec) -> Vec<QuickPhase> {
    let s = steady(truth, spec);
    let mut phases: Vec<QuickPhase> = Vec::new();
    let mut open: Option<QuickPhase> = None;
    for w in s.windows(2) {
        if fastest_joint(w[0], w[1]) > spec.quick_phase_rad_s {
            let p = open.get_or_insert(QuickPhase {
                from_s: w[0].sim_time_s,
                until_s: w[1].sim_time_s,
            });
            p.until_s = w[1].sim_time_s;
        } else if let Some(p) = open.take() {
            phases.push(p);
        }
    }
    phases.extend(open);
    phases
}

/// The faster eye's angular speed in the world from sample `a` to sample `b`, rad/s.
fn eye_speed_in_world(a: &Truth, b: &Truth) -> f64 {
    let dt = b.sim_time_s - a.sim_time_s;
    if dt <= 0.0 {
        return 0.0;
    }
    (0..2)
        .map(|e| geodesic(&from_wxyz(a.eye_quat[e]), &from_wxyz(b.eye_quat[e])) / dt)
        .fold(0.0, f64::max)
}

/// Whether the target is inside camera `e`'s image at sample `t`: its direction off the line of sight (the
/// gaze error's rotation) lands on the sensor.
fn target_in_image(t: &Truth, e: usize, spec: &RangeSpec) -> bool {
    let err = spec.order.compose(t.gaze_error_ypr[e]);
    let k = &spec.image;
    k.direction_to_pixel(&(err.inverse() * Vec3::x()))
        .is_some_and(|[u, v]| {
            (-0.5..=k.width as f64 - 0.5).contains(&u)
                && (-0.5..=k.height as f64 - 0.5).contains(&v)
        })
}

/// Whether some eye joint is at its stop at sample `t`.
fn at_stop(t: &Truth, spec: &RangeSpec) -> bool {
    t.eye_in_head.iter().any(|q| {
        q.iter()
            .zip(spec.stops_rad)
            .any(|(a, stop)| a.abs() >= stop - spec.at_stop_within_rad)
    })
}

/// The time the steady samples of `truth` for which `holds` is true stand for: each sample until the next.
fn time_where(s: &[&Truth], holds: impl Fn(&Truth) -> bool) -> f64 {
    s.windows(2)
        .filter(|w| holds(w[0]))
        .fold(0.0, |sum, w| sum + w[1].sim_time_s - w[0].sim_time_s)
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    if n == 0 { 0.0 } else { (s / n as f64).sqrt() }
}

pub fn compute(truth: &[Truth], spec: &RangeSpec) -> RangeMetrics {
    let s = steady(truth, spec);
    let phases = quick_phases(truth, spec);
    let in_quick_phase = |t: &Truth| {
        phases
            .iter()
            .any(|p| (p.from_s - spec.margin_s..=p.until_s + spec.margin_s).contains(&t.sim_time_s))
    };
    let slow: Vec<&&Truth> = s.iter().filter(|t| !in_quick_phase(t)).collect();
    let eye_rms = |e: usize| rms(slow.iter().map(|t| t.gaze_error[e]));
    let slow_speed = rms(s
        .windows(2)
        .filter(|w| !in_quick_phase(w[0]) && !in_quick_phase(w[1]))
        .map(|w| eye_speed_in_world(w[0], w[1])));
    let durations: Vec<f64> = phases.iter().map(QuickPhase::duration_s).collect();
    RangeMetrics {
        slow_phase_rms_deg: eye_rms(0).max(eye_rms(1)).to_degrees(),
        slow_phase_ratio: 1.0,
        slow_phase_eye_speed_deg_s: slow_speed.to_degrees(),
        slow_phase_eye_speed_ratio: 1.0,
        quick_phases: QuickPhaseSummary {
            count: phases.len(),
            mean_duration_s: (!durations.is_empty())
                .then(|| durations.iter().sum::<f64>() / durations.len() as f64),
            max_duration_s: durations.iter().copied().reduce(f64::max),
        },
        time_at_stop_s: time_where(&s, |t| at_stop(t, spec)),
        time_lost_s: time_where(&s, |t| (0..2).any(|e| !target_in_image(t, e, spec))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.005;

    fn spec() -> RangeSpec {
        RangeSpec::new(
            1.0,
            JointOrder::Zyx,
            [35f64.to_radians(), 30f64.to_radians(), 25f64.to_radians()],
            Intrinsics::from_hfov(320, 240, 45f64.to_radians()),
        )
    }

    /// 10 s of truth every 5 ms: both eyes at yaw `eye(t)` (the head still: in the world too) with a yaw gaze
    /// error `error(t)`, rad.
    fn trace(eye: impl Fn(f64) -> f64, error: impl Fn(f64) -> f64) -> Vec<Truth> {
        (0..2000)
            .map(|i| {
                let t = i as f64 * DT;
                let mut tr = Truth {
                    sim_time_s: t,
                    ..Truth::default()
                };
                for e in 0..2 {
                    tr.eye_in_head[e] = [eye(t), 0.0, 0.0];
                    tr.eye_quat[e] = [(eye(t) / 2.0).cos(), 0.0, 0.0, (eye(t) / 2.0).sin()];
                    tr.gaze_error_ypr[e] = [error(t), 0.0, 0.0];
                    tr.gaze_error[e] = error(t).abs();
                }
                tr
            })
            .collect()
    }

    /// A slow drift at 5°/s from −10°, reset by 20° at 150°/s at 5 s (a quick phase of 20/150 = 0.133 s),
    /// with a 3° error only during the reset and 0.1° outside it.
    fn nystagmus() -> Vec<Truth> {
        let (slow, fast) = (5f64.to_radians(), 150f64.to_radians());
        let reset = 20f64.to_radians() / fast;
        let eye = move |t: f64| {
            let base = -10f64.to_radians() + slow * t;
            if t < 5.0 {
                base
            } else if t < 5.0 + reset {
                base - fast * (t - 5.0)
            } else {
                base - fast * reset
            }
        };
        let error = move |t: f64| {
            if (5.0..5.0 + reset).contains(&t) {
                3f64.to_radians()
            } else {
                0.1f64.to_radians()
            }
        };
        trace(eye, error)
    }

    #[test]
    fn a_known_quick_phase_is_counted_once_with_its_duration_and_left_out_of_the_slow_phase() {
        let truth = nystagmus();
        let phases = quick_phases(&truth, &spec());
        let [p] = phases[..] else {
            panic!("{phases:?}")
        };
        // The reset's 20/150 s, to within the samples bracketing it.
        let want = 20.0 / 150.0;
        assert!((p.duration_s() - want).abs() <= DT + 1e-9, "{p:?}");
        assert!((p.from_s - 5.0).abs() <= DT + 1e-9, "{p:?}");
        let m = compute(&truth, &spec());
        assert_eq!(m.quick_phases.count, 1);
        assert_eq!(m.quick_phases.mean_duration_s, Some(p.duration_s()));
        assert_eq!(m.quick_phases.max_duration_s, Some(p.duration_s()));
        assert!((m.slow_phase_rms_deg - 0.1).abs() < 1e-9, "{m:?}");
        assert_eq!((m.time_at_stop_s, m.time_lost_s), (0.0, 0.0));
        // With the margin gone the reset's neighbours are slow phase, and the big error leaks in.
        let tight = RangeSpec {
            margin_s: -DT * 2.0,
            ..spec()
        };
        assert!(compute(&truth, &tight).slow_phase_rms_deg > 0.12);
        // Between the quick phases the eye drifts at 5°/s in the world; the reset's 150°/s is left out.
        assert!((m.slow_phase_eye_speed_deg_s - 5.0).abs() < 1e-6, "{m:?}");
        assert!(compute(&truth, &tight).slow_phase_eye_speed_deg_s > 5.5);
        let m = m.with_baseline(1.0, 50.0);
        assert!((m.slow_phase_ratio - 0.1).abs() < 1e-9);
        assert!((m.slow_phase_eye_speed_ratio - 0.1).abs() < 1e-6);
    }

    #[test]
    fn slow_motion_and_what_came_before_the_steady_time_are_no_quick_phase() {
        // 20° at 4.5 rad/s: 90°/s at its fastest, below the threshold; and a jump before the steady time.
        let slow = trace(|t| 20f64.to_radians() * (4.5 * t).sin(), |_| 0.0);
        let fast_before = trace(|t| if t < 0.5 { 0.0 } else { 0.2 }, |_| 0.0);
        for truth in [slow, fast_before] {
            let m = compute(&truth, &spec());
            assert_eq!(m.quick_phases.count, 0, "{m:?}");
            assert_eq!(m.quick_phases.mean_duration_s, None);
        }
    }

    #[test]
    fn an_eye_pinned_at_its_stop_counts_its_time_there_and_the_target_leaving_the_image() {
        // Yaw at the +35° stop from 4 s to 7 s (within 0.5°: 34.6°), elsewhere at 20°; the head goes on, so
        // the error grows from 0 at 4 s by 10°/s: past the half field (22.5°) at 6.25 s.
        let truth = trace(
            |t| {
                if (4.0..7.0).contains(&t) {
                    34.6f64.to_radians()
                } else {
                    20f64.to_radians()
                }
            },
            |t| {
                if (4.0..7.0).contains(&t) {
                    (10.0 * (t - 4.0)).to_radians()
                } else {
                    0.0
                }
            },
        );
        let m = compute(&truth, &spec());
        assert!((m.time_at_stop_s - 3.0).abs() < 1e-6, "{m:?}");
        assert!((m.time_lost_s - 0.75).abs() <= DT + 1e-6, "{m:?}");
        // Pitch counts at its own stop, and the other way.
        let pitched: Vec<Truth> = trace(|_| 0.0, |_| 0.0)
            .into_iter()
            .map(|mut t| {
                t.eye_in_head[1][1] = -29.8f64.to_radians();
                t
            })
            .collect();
        let m = compute(&pitched, &spec());
        // From the steady time to the last sample.
        assert!((m.time_at_stop_s - 8.995).abs() < 1e-6, "{m:?}");
        // Before the steady time nothing counts.
        assert!(pitched[0].sim_time_s < spec().steady_from_s);
    }

    #[test]
    fn a_target_behind_the_camera_is_lost() {
        let truth = trace(|_| 0.0, |_| 170f64.to_radians());
        let m = compute(&truth, &spec());
        assert!((m.time_lost_s - 8.995).abs() < 1e-6, "{m:?}");
    }
}
