//! Our scheme: one estimator of where the target is relative to the head, propagated by every IMU sample and
//! corrected by each observation at the time its frame was exposed.
//!
//! State (head = IMU frame): the target's position `p` relative to the IMU, the IMU's velocity `v`, the world's
//! up direction `up`, and the gyro bias. Each eye looks from its own centre (`p − e_i`, the lever arm), so a
//! rotation about the neck that translates the eyes is compensated as well. Observations arrive late; the
//! estimator keeps the IMU steps of the last `history_s`, applies the correction to the state of the frame's
//! exposure time and re-propagates to now. The command is predicted over the IMU latency and the actuation delay.

use crate::aim::upright_look;
use crate::config::{BestConfig, FusionConfig};
use gaze_common::geometry::{JointOrder, Rot, Vec3, rodrigues};
use std::collections::VecDeque;

/// Time constant of the angular acceleration's low-pass, s: passes the head's motion (≤ 5 Hz), not the gyro
/// noise differentiated at 60 Hz.
const ANGULAR_ACCEL_FILTER_S: f64 = 0.01;

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;

/// One IMU sample as the laws use it: the motion over `dt` ending at `t` (data time, s), delivered `delay`
/// seconds later than an undelayed frame would have been (see `sample_clock`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuStep {
    pub t: f64,
    pub dt: f64,
    pub delay: f64,
    pub gyr: Vec3,
    pub acc: Vec3,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    p: Vec3,
    /// Where the target would be had the head only turned about the neck since the last observation: what
    /// the lVOR decays to without vision (an accelerometer is trusted for a second only).
    anchor: Vec3,
    v: Vec3,
    up: Vec3,
    bias: Vec3,
}

#[derive(Debug, Clone)]
pub struct Best {
    cfg: BestConfig,
    order: JointOrder,
    eyes: [Vec3; 2],
    /// The configured target distance: the prior on the range, which two eyes 7 cm apart barely observe.
    depth: f64,
    /// The neck's pivot relative to the IMU, head frame.
    pivot: Vec3,
    latency_s: f64,
    actuation_s: f64,
    period_s: f64,
    state: State,
    /// Steps with the state after each, oldest first.
    history: VecDeque<(ImuStep, State)>,
    startup: Startup,
    vision: bool,
    last_gyr: Option<Vec3>,
    angular_accel: Vec3,
    /// Observations older than the history (dropped).
    pub stale_observations: u64,
}

#[derive(Debug, Clone, Default)]
struct Startup {
    elapsed: f64,
    n: f64,
    gyr_sum: Vec3,
    acc_sum: Vec3,
    max_rate: f64,
    done: bool,
}

impl Best {
    pub fn new(cfg: &FusionConfig) -> Self {
        Self {
            cfg: cfg.best.clone(),
            order: cfg.joint_order,
            eyes: [cfg.eye_offset(0), cfg.eye_offset(1)],
            depth: cfg.target_depth_m,
            pivot: Vec3::from(cfg.neck_pivot_m),
            latency_s: cfg.imu_latency_s,
            actuation_s: cfg.actuation_delay_s,
            period_s: cfg.imu_period_s,
            state: State {
                p: cfg.initial_target(),
                anchor: cfg.initial_target(),
                v: Vec3::zeros(),
                up: Vec3::z(),
                bias: Vec3::zeros(),
            },
            history: VecDeque::new(),
            startup: Startup::default(),
            vision: true,
            last_gyr: None,
            angular_accel: Vec3::zeros(),
            stale_observations: 0,
        }
    }

    /// Vision available: the velocity leak is off and the bias is learnt; without it the bias is held.
    pub fn set_vision(&mut self, ok: bool) {
        self.vision = ok;
    }

    pub fn gyro_bias(&self) -> Vec3 {
        self.state.bias
    }

    /// Propagates by one IMU step and returns the eye angles to command now.
    pub fn step(&mut self, s: &ImuStep) -> [[f64; 3]; 2] {
        if !self.startup.done && self.cfg.startup_s > 0.0 {
            self.accumulate_startup(s);
        } else {
            self.state = self.propagate(&self.state, s);
        }
        self.history.push_back((*s, self.state));
        while self
            .history
            .front()
            .is_some_and(|(h, _)| h.t < s.t - self.cfg.history_s)
        {
            self.history.pop_front();
        }
        self.track_angular_accel(s);
        self.command(s)
    }

    fn accumulate_startup(&mut self, s: &ImuStep) {
        let st = &mut self.startup;
        st.elapsed += s.dt;
        st.n += 1.0;
        st.gyr_sum += s.gyr;
        st.acc_sum += s.acc;
        st.max_rate = st.max_rate.max(s.gyr.amax());
        if st.elapsed >= self.cfg.startup_s {
            st.done = true;
            if st.max_rate.to_degrees() <= self.cfg.startup_max_rate_deg_s {
                self.state.bias = st.gyr_sum / st.n;
                self.state.up = (st.acc_sum / st.n).normalize();
                // Older states know nothing of this: an observation must not re-propagate from them.
                self.history.clear();
            }
        }
    }

    fn propagate(&self, x: &State, s: &ImuStep) -> State {
        let w = s.gyr - x.bias;
        let inv = rodrigues(&w, s.dt).inverse();
        // Specific force = acceleration − gravity; gravity is −G·up in the head frame. The IMU's mean specific
        // force belongs to the middle of the step: take up there (a quarter degree at 28°/s is 0.04 m/s²).
        let a = s.acc - G * (rodrigues(&w, s.dt / 2.0).inverse() * x.up);
        let mut v = inv * (x.v + a * s.dt);
        let mut p = inv * (x.p - x.v * s.dt - 0.5 * a * s.dt * s.dt);
        // The head turns about the neck: without the accelerometer, that still moves the IMU (lever arm).
        let anchor = inv * (x.anchor - self.pivot) + self.pivot;
        let k = (s.dt / self.cfg.velocity_leak_s).min(1.0);
        if self.vision {
            // The range is seen only through vergence (7 cm baseline): leak it, and its velocity, to the prior.
            let mid = (self.eyes[0] + self.eyes[1]) / 2.0;
            let sight = (p - mid).normalize();
            let range = (p - mid).norm();
            p += k * (self.depth - range) * sight;
            v -= k * v.dot(&sight) * sight;
        } else {
            // A second-order complementary filter: the accelerometer above 1/τ, the anchor below (so a bias
            // cannot run away, and the neck's lever arm, which the anchor carries, is not high-passed away).
            let tau = self.cfg.velocity_leak_s;
            let e = anchor - p;
            p += (2.0 * s.dt / tau) * e;
            v -= (s.dt / (tau * tau)) * e;
        }
        // Tilt: the specific force points up on average; trust it only slowly, as it also carries the head's
        // acceleration. A PI loop, critically damped (k_i = k_p²/4), whose integral is the gyro bias about the
        // horizontal axes. About the line of sight (where a lateral acceleration tilts it, and where an error is
        // eye torsion) it is slower still: there the triangle's roll corrects it.
        let mut up = inv * x.up;
        let mut bias = x.bias;
        let f = s.acc.norm();
        if f > 0.5 * G && f < 1.5 * G {
            let sight = (p - (self.eyes[0] + self.eyes[1]) / 2.0).normalize();
            let e = up.cross(&(s.acc / f));
            let e_sight = e.dot(&sight) * sight;
            let e_other = e - e_sight;
            let (kp, kr) = (
                1.0 / self.cfg.tilt_time_constant_s,
                1.0 / self.cfg.tilt_roll_time_constant_s,
            );
            bias += s.dt / 4.0 * (kp * kp * e_other + kr * kr * e_sight);
            up = Rot::new(s.dt * (kp * e_other + kr * e_sight)) * up;
        }
        State {
            p,
            anchor,
            v,
            up: up.normalize(),
            bias,
        }
    }

    /// Eye angles for the state predicted to when the command takes effect.
    /// Low-passed angular acceleration from successive gyro samples (their difference alone is mostly noise).
    fn track_angular_accel(&mut self, s: &ImuStep) {
        if let Some(prev) = self.last_gyr {
            let k = (s.dt / ANGULAR_ACCEL_FILTER_S).min(1.0);
            self.angular_accel += k * ((s.gyr - prev) / s.dt - self.angular_accel);
        }
        self.last_gyr = Some(s.gyr);
    }

    fn command(&self, s: &ImuStep) -> [[f64; 3]; 2] {
        // The command is held for a period: aim at the middle of it. A sample that came late is that much older
        // when its command is sent.
        let h = self.latency_s + s.delay + self.actuation_s + self.period_s / 2.0;
        let x = &self.state;
        let w = s.gyr - x.bias;
        let a = s.acc - G * x.up;
        // Constant angular acceleration over the horizon: at 0.45 Hz, 10° a constant rate would miss by 0.1°.
        // The gyro's mean over a period is the rate half a period before its end.
        let rate = w + self.angular_accel * (self.period_s / 2.0);
        let inv = Rot::new(rate * h + 0.5 * self.angular_accel * h * h).inverse();
        let p = inv * (x.p - x.v * h - 0.5 * a * h * h);
        let up = inv * x.up;
        std::array::from_fn(|e| {
            self.order
                .decompose(&upright_look(&(p - self.eyes[e]), &up))
                .angles
        })
    }

    /// Applies a camera's measurement of the eye-in-head orientation that would hold the target centred and
    /// upright (`measured` = R_osm · R_pix at exposure), valid at data time `t`.
    pub fn observe(
        &mut self,
        eye: usize,
        t: f64,
        measured: &Rot,
        has_roll: bool,
        depth: Option<f64>,
    ) {
        let Some(k) = self.history.iter().rposition(|(h, _)| h.t <= t) else {
            self.stale_observations += 1;
            return;
        };
        // The state at exposure: from the last step before it, over the part of the next step before `t`.
        let base = self.history[k].1;
        // (Past the newest step, extrapolate with its rates.)
        let last = self.history[k].0;
        let next = self.history.get(k + 1).map_or(last, |h| h.0);
        let at_exposure = self.propagate(
            &base,
            &ImuStep {
                dt: t - last.t,
                ..next
            },
        );
        let c = &self.cfg;
        let u = at_exposure.p - self.eyes[eye];
        let m = measured * Vec3::x();
        let range = depth.unwrap_or(u.norm());
        let dp = self.eyes[eye] + range * m - at_exposure.p;
        let mut x = base;
        x.p += c.position_gain * dp;
        x.anchor = x.p;
        x.v -= c.velocity_gain / c.frame_period_s * dp;
        // Torsion about the line of sight: corrects `up`, and its persistent part is gyro bias. (A yaw or pitch
        // bias looks like a constant velocity to the position estimate, which the velocity state absorbs; feeding
        // those innovations to the bias too would make two integrators fight.)
        if has_roll {
            let predicted = upright_look(&u, &at_exposure.up);
            let roll = self
                .order
                .decompose(&(predicted.inverse() * measured))
                .angles[2];
            let axis = u.normalize();
            x.up =
                Rot::from_axis_angle(&nalgebra::Unit::new_unchecked(axis), c.torsion_gain * roll)
                    * x.up;
            if self.vision {
                // A bias b turns the estimate by −b·t against the truth: the measurement appears turned by +b·t.
                x.bias += c.bias_gain * c.frame_period_s * roll * axis;
            }
        }
        self.history[k].1 = x;
        for i in k + 1..self.history.len() {
            let prev = self.history[i - 1].1;
            self.history[i].1 = self.propagate(&prev, &self.history[i].0);
        }
        self.state = self.history.back().map(|h| h.1).unwrap_or(x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn config() -> FusionConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/fusion.toml"
        ))
        .unwrap();
        gaze_common::config::parse(&text, std::path::Path::new("config/fusion.toml")).unwrap()
    }

    #[test]
    fn startup_learns_the_gyro_bias_and_the_tilt() {
        let cfg = config();
        let mut b = Best::new(&cfg);
        let bias = Vec3::new(0.01, -0.008, 0.005);
        let tilt = Rot::from_scaled_axis(Vec3::new(0.02, 0.0, 0.0));
        let f = tilt.inverse() * Vec3::new(0.0, 0.0, G);
        let dt = cfg.imu_period_s;
        for k in 1..200 {
            b.step(&ImuStep {
                t: k as f64 * dt,
                dt,
                delay: 0.0,
                gyr: bias,
                acc: f,
            });
        }
        assert!((b.gyro_bias() - bias).norm() < 1e-9, "{:?}", b.gyro_bias());
        assert!((b.state.up - f.normalize()).norm() < 1e-9);
        // Held still with its bias removed, the target stays where it was.
        assert!(
            (b.state.p - cfg.initial_target()).norm() < 1e-9,
            "{:?}",
            b.state.p
        );
    }

    #[test]
    fn observations_pull_the_target_estimate_onto_the_truth() {
        let cfg = config();
        let mut b = Best::new(&cfg);
        let truth = cfg.initial_target() + Vec3::new(0.0, 0.03, -0.01);
        let f = Vec3::new(0.0, 0.0, G);
        let dt = cfg.imu_period_s;
        for k in 1..600 {
            let t = k as f64 * dt;
            b.step(&ImuStep {
                t,
                dt,
                delay: 0.0,
                gyr: Vec3::zeros(),
                acc: f,
            });
            if k % 4 == 0 {
                for e in 0..2 {
                    let m = upright_look(&(truth - b.eyes[e]), &Vec3::z());
                    b.observe(e, t - 0.07, &m, true, None);
                }
            }
        }
        for e in 0..2 {
            let err = (b.state.p - b.eyes[e]).angle(&(truth - b.eyes[e]));
            // The range is barely observable (7 cm baseline): a direction error of 0.02° remains.
            assert!(err < 4e-4, "eye {e}: {err} rad");
        }
        assert!(b.state.v.norm() < 1e-3, "{:?}", b.state.v);
    }

    #[test]
    fn vision_bounds_an_accelerometer_bias() {
        let cfg = config();
        let mut b = Best::new(&cfg);
        let truth = cfg.initial_target();
        let f = Vec3::new(0.02, 0.02, G);
        let dt = cfg.imu_period_s;
        let mut worst: f64 = 0.0;
        for k in 1..1200 {
            let t = k as f64 * dt;
            b.step(&ImuStep {
                t,
                dt,
                delay: 0.0,
                gyr: Vec3::zeros(),
                acc: f,
            });
            if k % 4 == 0 {
                for e in 0..2 {
                    let m = upright_look(&(truth - b.eyes[e]), &Vec3::z());
                    b.observe(e, t - 0.07, &m, true, None);
                }
            }
            if k > 300 {
                worst = worst.max((b.state.p - b.eyes[0]).angle(&(truth - b.eyes[0])));
            }
        }
        // A 0.028 m/s² bias (1.4× the MTx's) costs less than 0.2°.
        assert!(worst < 3.5e-3, "{worst} rad");
    }

    /// The same observation, once applied as the frame is exposed and once 150 ms later with its exposure
    /// stamp, leaves the estimator in the same state: the delay costs nothing.
    #[test]
    fn a_delayed_observation_is_applied_at_its_exposure_time() {
        let cfg = config();
        let mut on_time = Best::new(&cfg);
        let mut late = Best::new(&cfg);
        let dt = cfg.imu_period_s;
        let f = Vec3::new(0.0, 0.0, G);
        let gyr = |k: usize| {
            Vec3::new(
                0.0,
                0.1 * (k as f64 * 0.05).sin(),
                0.3 * (k as f64 * 0.03).cos(),
            )
        };
        let measured = upright_look(&Vec3::new(1.0, 0.05, 0.02), &Vec3::z());
        let (t_exp, mut t_late) = (2.0 + 0.3 * dt, None);
        for k in 1..200 {
            let s = ImuStep {
                t: k as f64 * dt,
                dt,
                delay: 0.0,
                gyr: gyr(k),
                acc: f,
            };
            on_time.step(&s);
            late.step(&s);
            if t_late.is_none() && s.t >= t_exp {
                on_time.observe(0, t_exp, &measured, true, None);
                t_late = Some(s.t + 0.15);
            }
            if t_late.is_some_and(|t| s.t >= t) {
                late.observe(0, t_exp, &measured, true, None);
                t_late = Some(f64::INFINITY);
            }
        }
        assert!(t_late == Some(f64::INFINITY), "both observed");
        assert!(
            (on_time.state.p - late.state.p).norm() < 1e-9,
            "{:?} {:?}",
            on_time.state.p,
            late.state.p
        );
        assert!((on_time.state.v - late.state.v).norm() < 1e-9);
        assert!((on_time.state.up - late.state.up).norm() < 1e-9);
        // And the observation did move the estimate.
        let mut none = Best::new(&cfg);
        for k in 1..200 {
            none.step(&ImuStep {
                t: k as f64 * dt,
                dt,
                delay: 0.0,
                gyr: gyr(k),
                acc: f,
            });
        }
        assert!((none.state.p - late.state.p).norm() > 1e-3);
    }
}
