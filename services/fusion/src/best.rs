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

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;

/// One IMU sample as the laws use it: the motion over `dt` ending at `t` (data time, s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuStep {
    pub t: f64,
    pub dt: f64,
    pub gyr: Vec3,
    pub acc: Vec3,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    p: Vec3,
    v: Vec3,
    up: Vec3,
    bias: Vec3,
}

#[derive(Debug, Clone)]
pub struct Best {
    cfg: BestConfig,
    order: JointOrder,
    eyes: [Vec3; 2],
    latency_s: f64,
    actuation_s: f64,
    state: State,
    /// Steps with the state after each, oldest first.
    history: VecDeque<(ImuStep, State)>,
    startup: Startup,
    vision: bool,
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
            latency_s: cfg.imu_latency_s,
            actuation_s: cfg.actuation_delay_s,
            state: State {
                p: cfg.initial_target(),
                v: Vec3::zeros(),
                up: Vec3::z(),
                bias: Vec3::zeros(),
            },
            history: VecDeque::new(),
            startup: Startup::default(),
            vision: true,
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
            }
        }
    }

    fn propagate(&self, x: &State, s: &ImuStep) -> State {
        let w = s.gyr - x.bias;
        let inv = rodrigues(&w, s.dt).inverse();
        // Specific force = acceleration − gravity; gravity is −G·up in the head frame.
        let a = s.acc - G * x.up;
        let mut v = inv * (x.v + a * s.dt);
        if !self.vision {
            v *= 1.0 - (s.dt / self.cfg.velocity_leak_s).min(1.0);
        }
        let p = inv * (x.p - x.v * s.dt - 0.5 * a * s.dt * s.dt);
        // Tilt: the specific force points up on average; trust it only slowly (it also carries acceleration).
        let mut up = inv * x.up;
        let f = s.acc.norm();
        if f > 0.5 * G && f < 1.5 * G {
            let k = (s.dt / self.cfg.tilt_time_constant_s).min(1.0);
            up += k * (s.acc / f - up);
        }
        State {
            p,
            v,
            up: up.normalize(),
            bias: x.bias,
        }
    }

    /// Eye angles for the state predicted to when the command takes effect.
    fn command(&self, s: &ImuStep) -> [[f64; 3]; 2] {
        let h = self.latency_s + self.actuation_s;
        let x = &self.state;
        let w = s.gyr - x.bias;
        let a = s.acc - G * x.up;
        let inv = rodrigues(&w, h).inverse();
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
        let at_exposure = match self.history.get(k + 1) {
            Some((next, _)) => self.propagate(
                &base,
                &ImuStep {
                    dt: t - self.history[k].0.t,
                    ..*next
                },
            ),
            None => base,
        };
        let c = &self.cfg;
        let u = at_exposure.p - self.eyes[eye];
        let m = measured * Vec3::x();
        let range = depth.unwrap_or(u.norm());
        let dp = self.eyes[eye] + range * m - at_exposure.p;
        let mut x = base;
        x.p += c.position_gain * dp;
        x.v -= c.velocity_gain / c.frame_period_s * dp;
        // The rotation that would explain the direction error, and the torsion about the line of sight.
        let mut dtheta = u.cross(&dp) / u.norm_squared();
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
            dtheta += roll * axis;
        }
        if self.vision {
            // A bias b turns the estimate by −b·t relative to the truth: the measurement appears turned by +b·t.
            x.bias += c.bias_gain * c.frame_period_s * dtheta;
        }
        self.history[k].1 = x;
        for i in k + 1..self.history.len() {
            let prev = self.history[i - 1].1;
            self.history[i].1 = self.propagate(&prev, &self.history[i].0);
        }
        self.state = self.history.back().map(|h| h.1).unwrap_or(x);
    }
}
