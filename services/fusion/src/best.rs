//! Our scheme: one estimator of where the target is relative to the head, propagated by every IMU sample and
//! corrected by each observation at the time its frame was exposed.
//!
//! State (head = IMU frame): the target's position `p` relative to the IMU, the IMU's velocity `v`, the world's
//! up direction `up`, and the gyro bias. Each eye looks from its own centre (`p − e_i`, the lever arm), so a
//! rotation about the neck that translates the eyes is compensated as well. Observations arrive late; the
//! estimator keeps the IMU steps of the last `history_s`, applies the correction to the state of the frame's
//! exposure time and re-propagates to now. The command is predicted over the IMU latency and the actuation delay.
//!
//! The range is the eyes' own measurement: where the two cameras' rays cross (`stereo`), a camera's older ray
//! carried to the newer one's exposure by the head's motion between; the configured target depth is only a
//! weak prior. The rays of two calibrated cameras meet; what keeps them apart (a vertical disparity) is
//! learnt as each camera's calibration error and taken out of its measurements and its eye's command.

use crate::aim::upright_look;
use crate::config::{BestConfig, FusionConfig, QuickPhaseConfig};
use gaze_common::geometry::{Axis, JointOrder, Rot, Vec3, rodrigues};
use std::collections::VecDeque;

/// The step of the finite differences that give each joint's rate from the state's, s: short, so that the
/// rotation's curvature stays local.
const SERVO_DERIVATIVE_STEP_S: f64 = 0.005;

/// The highest frequency a joint's motion is predicted at, rad/s (10 Hz: the roll-off is below it).
const MAX_PREDICTED_W: f64 = std::f64::consts::TAU * 10.0;

/// An observation exposed this far past the newest IMU step cannot be placed on the estimator's time axis
/// (the IMU is out): extrapolating the last rate over the gap would turn the state and learn a false bias.
const MAX_OBSERVATION_AHEAD_S: f64 = 0.1;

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

/// What `best` has learnt of the robot that a restarted fusion should not learn again: the gyro bias (which a
/// restart under motion cannot average at start-up, and vision takes tens of seconds to relearn) and each
/// camera's calibration error (`calibration_gain`: τ ≈ 7 s). Head frame and image axes, rad/s and rad.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Learnt {
    pub gyro_bias: [f64; 3],
    pub calibration: [[f64; 3]; 2],
}

impl Learnt {
    /// Finite, and a bias within what a gyro has (10 °/s) and a calibration within 10°: anything else is no
    /// robot's, and is not taken over.
    pub fn plausible(&self) -> bool {
        let finite = self
            .gyro_bias
            .iter()
            .chain(self.calibration.iter().flatten())
            .all(|v| v.is_finite());
        finite
            && Vec3::from(self.gyro_bias).norm() <= 10f64.to_radians()
            && self
                .calibration
                .iter()
                .all(|c| Vec3::from(*c).norm() <= 10f64.to_radians())
    }
}

/// A camera's line of sight to the target at its exposure `t`: from its eye's centre along `dir`, its image
/// axes `frame` (the measurement, calibrated), head frame at `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ray {
    t: f64,
    origin: Vec3,
    dir: Vec3,
    frame: Rot,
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
    /// Publication → the drive's position loop taking the target: the bus and the profile generator, s.
    actuation_s: f64,
    /// The position loop's lag, 2ζ/ωn, s, and its damping ζ: the command goes through the loop's inverse.
    servo_lag_s: f64,
    servo_damping: f64,
    /// config/fusion.toml's loop bandwidth, Hz.
    believed_bandwidth_hz: f64,
    /// The drives' speed and acceleration limits (their profile generators'), rad/s and rad/s².
    max_speed: f64,
    max_accel: f64,
    period_s: f64,
    state: State,
    /// Steps with the state after each, oldest first.
    history: VecDeque<(ImuStep, State)>,
    startup: Startup,
    vision: bool,
    /// The gyro bias is held, not learnt (`hold_bias`).
    bias_held: bool,
    /// After a seed: the torsion observations applied since (see `observe`); `None` once their gain is
    /// down to `torsion_gain`.
    torsion_relearned: Option<u32>,
    /// Each joint's predictor (`command`).
    harmonic: [[crate::predict::Harmonic; 3]; 2],
    /// Each camera's newest ray, until the other camera's pairs with it.
    rays: [Option<Ray>; 2],
    /// Each camera's calibration error as learnt: a rotation vector in its image axes (about y and z) that
    /// takes its measured line of sight onto where the pair's rays cross.
    calibration: [Vec3; 2],
    /// Observations older than the history or past the newest IMU step (dropped).
    pub stale_observations: u64,
    /// Each joint's stop, rad (`FusionConfig::limit_deg`), and the quick phases' settings and amplitude.
    limits: [f64; 3],
    quick: QuickPhaseConfig,
    quick_phase_rad: f64,
    /// During a slow phase away from the target: the world point the eyes hold, head frame (carried by the
    /// head's rotation as the anchor is, not corrected by vision: it is no target, only a place to look).
    fixation: Option<Vec3>,
    /// Data time until which the drives are still making the last quick phase, s.
    quick_phase_until: f64,
    /// Quick phases made, re-acquisitions included.
    pub quick_phases: u64,
}

/// The start-up average of the gyro and the accelerometer, head still.
#[derive(Debug, Clone, Default)]
pub(crate) struct Startup {
    elapsed: f64,
    n: f64,
    gyr_sum: Vec3,
    acc_sum: Vec3,
    done: bool,
}

impl Startup {
    /// Adds a sample of the `window_s` average; `Some((gyro mean, specific force mean))` at the sample that
    /// completes it. A sample that turns faster than `max_rate_deg_s` ends it unlearnt at once (`done`): the
    /// head moves, and a law that starts under motion (a restart) must follow it from the first sample.
    pub(crate) fn add(
        &mut self,
        s: &ImuStep,
        window_s: f64,
        max_rate_deg_s: f64,
    ) -> Option<(Vec3, Vec3)> {
        if s.gyr.amax().to_degrees() > max_rate_deg_s {
            self.done = true;
            return None;
        }
        self.elapsed += s.dt;
        self.n += 1.0;
        self.gyr_sum += s.gyr;
        self.acc_sum += s.acc;
        if self.elapsed < window_s {
            return None;
        }
        self.done = true;
        Some((self.gyr_sum / self.n, self.acc_sum / self.n))
    }

    /// Still averaging: the head has been still since the start and the window is not over.
    pub(crate) fn running(&self, window_s: f64) -> bool {
        !self.done && window_s > 0.0
    }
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
            servo_lag_s: cfg.servo_lag_s(),
            servo_damping: cfg.servo_damping,
            believed_bandwidth_hz: cfg.servo_bandwidth_hz,
            max_speed: cfg.servo_max_speed_rad_s,
            max_accel: cfg.servo_max_accel_rad_s2,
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
            bias_held: false,
            torsion_relearned: None,
            harmonic: Default::default(),
            rays: [None; 2],
            calibration: [Vec3::zeros(); 2],
            stale_observations: 0,
            limits: cfg.limits_rad(),
            quick: cfg.quick_phase.clone(),
            quick_phase_rad: cfg
                .quick_phase
                .amplitude_rad(cfg.servo_max_speed_rad_s, cfg.servo_max_accel_rad_s2),
            fixation: None,
            quick_phase_until: f64::NEG_INFINITY,
            quick_phases: 0,
        }
    }

    /// Starts from eyes that look along `eyes` (eye-in-head orientations: the drives' targets) instead of at
    /// the configured target: the target where their lines of sight meet (`eyes_crossing`), at rest
    /// relative to the head; the world's up in the plane of each eye's line of sight and image up (an
    /// upright image holds it there: that is the eye's torsion), at the angle to the line of sight that
    /// `specific_force` (an IMU sample's, head frame) gives when it is about 1 g, else perpendicular to it.
    /// The start-up average still runs if the head is still (it ends at the first sample that is not). The
    /// gyro bias is what it was (zero, or learnt before). The eyes held the images upright as they were when
    /// the drives last moved: the torsion observations that follow are applied as an average, not by
    /// `torsion_gain`, until their weight is down to it.
    pub fn seed(&mut self, eyes: &[Rot; 2], specific_force: Option<Vec3>) {
        self.seed_at(eyes, specific_force, self.depth);
    }

    /// After an IMU outage: the eyes were moved by vision alone, and the state (the target relative to the
    /// head, the head's velocity and tilt) is as old as the outage. Starts again from where the eyes look,
    /// at the range measured before, as `seed` does; the gyro bias is kept as it was.
    pub fn resume(&mut self, eyes: &[Rot; 2], specific_force: Option<Vec3>) {
        self.seed_at(eyes, specific_force, self.range());
    }

    fn seed_at(&mut self, eyes: &[Rot; 2], specific_force: Option<Vec3>, depth: f64) {
        let p = eyes_crossing(self.eyes, eyes, depth);
        let gravity_up = specific_force
            .filter(|f| f.norm() > 0.5 * G && f.norm() < 1.5 * G)
            .map(|f| f.normalize());
        let up: Vec3 = eyes
            .iter()
            .map(|r| {
                let (sight, image_up) = (r * Vec3::x(), r * Vec3::z());
                let along = gravity_up.map_or(0.0, |g| g.dot(&sight).clamp(-0.9, 0.9));
                along * sight + (1.0 - along * along).sqrt() * image_up
            })
            .sum();
        self.state = State {
            p,
            anchor: p,
            v: Vec3::zeros(),
            up: up.normalize(),
            bias: self.state.bias,
        };
        self.history.clear();
        self.torsion_relearned = Some(0);
        self.rays = [None; 2];
        self.harmonic = Default::default();
        self.fixation = None;
    }

    /// Holds the gyro bias (its integrators learn nothing) while `held`: after a seed, the first corrections
    /// are of the eyes' stale pose, which an integrator would take for a bias and unlearn only over tens of
    /// seconds.
    pub fn hold_bias(&mut self, held: bool) {
        self.bias_held = held;
    }

    /// Vision available: the velocity leak is off and the bias is learnt; without it the bias is held.
    pub fn set_vision(&mut self, ok: bool) {
        self.vision = ok;
    }

    pub fn gyro_bias(&self) -> Vec3 {
        self.state.bias
    }

    pub fn learnt(&self) -> Learnt {
        Learnt {
            gyro_bias: self.state.bias.into(),
            calibration: self.calibration.map(Into::into),
        }
    }

    /// Takes over what an earlier run of the law learnt (before its `seed`, which keeps the bias). A still
    /// head's start-up average still replaces the bias.
    pub fn adopt(&mut self, l: &Learnt) {
        self.state.bias = Vec3::from(l.gyro_bias);
        self.calibration = l.calibration.map(Vec3::from);
    }

    /// The measured delay from a command's publication to the shaft, beyond the half period of
    /// sample-and-hold, s: what `actuation_delay_s` (the bus and the profile) leaves of it is the position
    /// loop's lag, 2ζ/ωn, taken within a factor of 4 of the believed loop's (a drive that does not follow,
    /// clipped at its limits, measures no loop at all).
    pub fn set_measured_delay(&mut self, s: f64) {
        let believed =
            2.0 * self.servo_damping / (std::f64::consts::TAU * self.believed_bandwidth_hz);
        self.servo_lag_s = (s - self.actuation_s).clamp(believed / 4.0, 4.0 * believed);
    }

    /// Publication to shaft as the law commands for it (the bus, the profile and the loop's lag), s.
    pub fn actuation_delay_s(&self) -> f64 {
        self.actuation_s + self.servo_lag_s
    }

    /// The drives' position loop as the law models it: −3 dB bandwidth (ωn for its damping), Hz.
    pub fn servo_bandwidth_hz(&self) -> f64 {
        2.0 * self.servo_damping / self.servo_lag_s / std::f64::consts::TAU
    }

    /// The estimated distance from the eyes' midpoint to the target, m.
    pub fn range(&self) -> f64 {
        (self.state.p - self.midpoint()).norm()
    }

    fn midpoint(&self) -> Vec3 {
        (self.eyes[0] + self.eyes[1]) / 2.0
    }

    /// Propagates by one IMU step and returns the eye angles to command now.
    pub fn step(&mut self, s: &ImuStep) -> [[f64; 3]; 2] {
        let still = self.startup.running(self.cfg.startup_s) && self.accumulate_startup(s);
        if !still {
            self.fixation = self
                .fixation
                .map(|f| self.turned_about_neck(&self.state, f, s));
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

    /// Averages the gyro and the accelerometer over the start-up window (`Startup`), holding the state
    /// still; true while it does.
    fn accumulate_startup(&mut self, s: &ImuStep) -> bool {
        let (window, max_rate) = (self.cfg.startup_s, self.cfg.startup_max_rate_deg_s);
        let learnt = self.startup.add(s, window, max_rate);
        if let Some((gyr, acc)) = learnt {
            self.state.bias = gyr;
            self.state.up = acc.normalize();
            // Older states know nothing of this: an observation must not re-propagate from them.
            self.history.clear();
        }
        learnt.is_some() || !self.startup.done
    }

    fn propagate(&self, x: &State, s: &ImuStep) -> State {
        let w = s.gyr - x.bias;
        let inv = rodrigues(&w, s.dt).inverse();
        // Specific force = acceleration − gravity; gravity is −G·up in the head frame. The IMU's mean specific
        // force belongs to the middle of the step: take up there (a quarter degree at 28°/s is 0.04 m/s²).
        let a = s.acc - G * (rodrigues(&w, s.dt / 2.0).inverse() * x.up);
        let mut v = inv * (x.v + a * s.dt);
        let mut p = inv * (x.p - x.v * s.dt - 0.5 * a * s.dt * s.dt);
        let anchor = self.turned_about_neck(x, x.anchor, s);
        let k = (s.dt / self.cfg.velocity_leak_s).min(1.0);
        if self.vision {
            // The range is measured by the pairs (`observe`); only its velocity, which no frame measures, leaks,
            // and the range itself only slowly to the prior (for when the cameras do not see it together).
            let mid = self.midpoint();
            let sight = (p - mid).normalize();
            let range = (p - mid).norm();
            p += (s.dt / self.cfg.range_prior_s).min(1.0) * (self.depth - range) * sight;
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
            if !self.bias_held {
                bias += s.dt / 4.0 * (kp * kp * e_other + kr * kr * e_sight);
            }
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

    /// A world-fixed `point` (head frame) one step `s` later as the gyro alone sees it from state `x`: the
    /// head turns about the neck, which moves the IMU too (the lever arm), and the accelerometer, which
    /// drifts, is not trusted for it.
    fn turned_about_neck(&self, x: &State, point: Vec3, s: &ImuStep) -> Vec3 {
        rodrigues(&(s.gyr - x.bias), s.dt).inverse() * (point - self.pivot) + self.pivot
    }

    /// The command: each joint's desired angle predicted to when the drive's loop takes the command
    /// (`predict::Harmonic`), through the loop's inverse (a 2nd-order loop θ = ωn²/(s² + 2ζωn s + ωn²) c is
    /// followed exactly by c = θ + (2ζ/ωn) θ' + θ''/ωn²), the derivatives those of the prediction. Where the
    /// drive cannot follow, the oscillation is commanded smaller and in phase (`within_reach`): the error is then
    /// at most the motion's.
    fn command(&mut self, s: &ImuStep) -> [[f64; 3]; 2] {
        let h = self.horizon(s.delay);
        self.quick_phase(s, h);
        let (now, rate) = self.joint_motion(s);
        for (e, harmonic) in self.harmonic.iter_mut().enumerate() {
            for (j, hj) in harmonic.iter_mut().enumerate() {
                hj.update(now[e][j], rate[e][j], s.dt, self.cfg.prediction_window_s);
            }
        }
        self.predicted(&now, &rate, h)
    }

    /// The command `delay` after step `s` arrived, no sample having come since (the IMU's bytes held up):
    /// `s`'s prediction over the longer horizon. Nothing of the state changes: the samples, when they come,
    /// are integrated as they are.
    pub fn coast(&self, s: &ImuStep, delay: f64) -> [[f64; 3]; 2] {
        let (now, rate) = self.joint_motion(s);
        self.predicted(&now, &rate, self.horizon(delay))
    }

    /// How far ahead of a step's motion its command aims: the command is held for a period, so at the
    /// middle of it; a sample that came late is that much older when its command is sent.
    fn horizon(&self, delay: f64) -> f64 {
        self.latency_s + delay + self.actuation_s + self.period_s / 2.0
    }

    /// Each joint's angle and rate at the step: the gyro's mean over the period is the rate half a period
    /// ago.
    fn joint_motion(&self, s: &ImuStep) -> ([[f64; 3]; 2], [[f64; 3]; 2]) {
        let d = SERVO_DERIVATIVE_STEP_S;
        let base = -self.period_s / 2.0;
        let [before, now, after] = [base - d, base, base + d].map(|h| self.angles_at(s, h));
        let rate = std::array::from_fn(|e| {
            std::array::from_fn(|j| (after[e][j] - before[e][j]) / (2.0 * d))
        });
        (now, rate)
    }

    /// The joints' commands `h` ahead of their motion (`now`, `rate`: half a period before the step),
    /// through the inverse of the drives' loop, each within reach.
    fn predicted(&self, now: &[[f64; 3]; 2], rate: &[[f64; 3]; 2], h: f64) -> [[f64; 3]; 2] {
        let lag = self.servo_lag_s;
        let inv_w2 = (lag / (2.0 * self.servo_damping)).powi(2);
        let base = -self.period_s / 2.0;
        std::array::from_fn(|e| {
            std::array::from_fn(|j| {
                let hj = self.harmonic[e][j];
                let p = hj.predict(now[e][j], rate[e][j], h - base, MAX_PREDICTED_W);
                let c = p.angle + lag * p.rate + inv_w2 * p.accel;
                let centre = hj.centre();
                centre + self.within_reach(&hj) * (c - centre)
            })
        })
    }

    /// The share of a joint's oscillation to command: all of it where the drive follows; less where its speed
    /// or acceleration limit would clip the command (with a 20 % margin: a clipped profile lags, and a late
    /// eye adds to the motion); nothing where the loop's phase is beyond what its model knows (above
    /// `prediction_rolloff` of the loop's bandwidth, the believed one or the measured if lower, falling to
    /// zero at 1.5 times that).
    fn within_reach(&self, h: &crate::predict::Harmonic) -> f64 {
        let (w, amp) = (h.frequency(MAX_PREDICTED_W), h.amplitude());
        // The loop's inverse commands this many times the motion.
        let wn = 2.0 * self.servo_damping / self.servo_lag_s;
        let inverse = (1.0 - (w / wn).powi(2)).hypot(2.0 * self.servo_damping * w / wn);
        let reach = amp * inverse;
        let limits = if reach > 0.0 && w > 0.0 {
            (0.8 * self.max_speed / (w * reach)).min(0.8 * self.max_accel / (w * w * reach))
        } else {
            1.0
        };
        let bandwidth = self.servo_bandwidth_hz().min(self.believed_bandwidth_hz);
        let band = std::f64::consts::TAU * bandwidth * self.cfg.prediction_rolloff;
        let phase = (1.0 - (w - band) / (0.5 * band)).clamp(0.0, 1.0);
        limits.min(phase).min(1.0)
    }

    /// Quick phases and the way back to the target (`QuickPhaseConfig`), decided on where the joints will be
    /// when this step's command arrives (`h` on). Where looking at the target or the fixation would bring a
    /// yaw or pitch joint within `stop_margin_deg` of its stop, the gaze turns by the quick phase's amplitude
    /// towards the centre and holds the world point there; once looking at the target leaves every joint
    /// `reacquire_margin_deg` further inside, it goes back to the target, a quick phase at a time. Each one
    /// starts the predictors afresh (a jump is no oscillation) and waits for the drives to make it.
    fn quick_phase(&mut self, s: &ImuStep, h: f64) {
        if s.t < self.quick_phase_until {
            return;
        }
        let stop = self.quick.stop_margin_deg.to_radians();
        let reacquire = stop + self.quick.reacquire_margin_deg.to_radians();
        let target = self.state.p;
        let look = self.fixation.unwrap_or(target);
        let amplitude = self.quick_phase_rad;
        let fixation = if let Some((j, angle)) = self.nearest_stop(s, h, look, stop) {
            Some(self.turn_gaze(look, j, -amplitude.copysign(angle)))
        } else if let Some(f) = self.fixation
            && self.nearest_stop(s, h, target, reacquire).is_none()
        {
            let mid = self.midpoint();
            let (from, to) = (f - mid, target - mid);
            let angle = from.angle(&to);
            (angle > amplitude).then(|| {
                let axis = nalgebra::Unit::new_normalize(from.cross(&to));
                let share = amplitude / angle;
                let range = from.norm() + share * (to.norm() - from.norm());
                mid + range * (Rot::from_axis_angle(&axis, amplitude) * from.normalize())
            })
        } else {
            return;
        };
        self.fixation = fixation;
        self.harmonic = Default::default();
        self.quick_phase_until = s.t + self.quick.duration_s + h;
        self.quick_phases += 1;
    }

    /// Of the yaw and pitch joints of both eyes looking at `point` (head frame) `h` on, the one furthest past
    /// `margin` inside its stop, with its angle (torsion, about the line of sight, holds the image upright and
    /// only turns with the head's roll: it is clamped, not reset).
    fn nearest_stop(&self, s: &ImuStep, h: f64, point: Vec3, margin: f64) -> Option<(usize, f64)> {
        let axes = self.order.axes();
        self.look_angles(s, h, point)
            .iter()
            .flat_map(|eye| eye.iter().copied().enumerate())
            .filter(|&(j, a)| axes[j] != Axis::X && a.abs() > self.limits[j] - margin)
            .max_by(|(i, a), (j, b)| {
                (a.abs() - self.limits[*i]).total_cmp(&(b.abs() - self.limits[*j]))
            })
    }

    /// `point` (head frame) as seen from the eyes' midpoint after joint `j` of the gaze turns by `delta`, rad.
    fn turn_gaze(&self, point: Vec3, j: usize, delta: f64) -> Vec3 {
        let mid = self.midpoint();
        let d = point - mid;
        let mut angles = self
            .order
            .decompose(&upright_look(&d, &self.state.up))
            .angles;
        angles[j] += delta;
        mid + d.norm() * (self.order.compose(angles) * Vec3::x())
    }

    /// The eye angles for the state moved `h` on at the step's rates (the predictor works in joint space).
    fn angles_at(&self, s: &ImuStep, h: f64) -> [[f64; 3]; 2] {
        self.look_angles(s, h, self.fixation.unwrap_or(self.state.p))
    }

    /// The eye angles that look at `point` (head frame now) `h` on, the head moving at the step's rates.
    fn look_angles(&self, s: &ImuStep, h: f64, point: Vec3) -> [[f64; 3]; 2] {
        let x = &self.state;
        let w = s.gyr - x.bias;
        let a = s.acc - G * x.up;
        let inv = Rot::new(w * h).inverse();
        let p = inv * (point - x.v * h - 0.5 * a * h * h);
        let up = inv * x.up;
        std::array::from_fn(|e| {
            // The camera sees the target centred when its eye looks off by its calibration error.
            let look =
                upright_look(&(p - self.eyes[e]), &up) * Rot::new(self.calibration[e]).inverse();
            self.order.decompose(&look).angles
        })
    }

    /// Applies a camera's measurement of the eye-in-head orientation that would hold the target centred and
    /// upright (`measured` = R_osm · R_pix at exposure), valid at data time `t`.
    pub fn observe(&mut self, eye: usize, t: f64, measured: &Rot, has_roll: bool) {
        let Some(k) = self.history.iter().rposition(|(h, _)| h.t <= t) else {
            self.stale_observations += 1;
            return;
        };
        if t - self.history[k].0.t > MAX_OBSERVATION_AHEAD_S {
            self.stale_observations += 1;
            return;
        }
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
        let measured = &(measured * Rot::new(self.calibration[eye]));
        let c = &self.cfg;
        let u = at_exposure.p - self.eyes[eye];
        let m = measured * Vec3::x();
        let dp = self.eyes[eye] + u.norm() * m - at_exposure.p;
        // A target seen far from where it was expected (it jumped, or came back after an occlusion) is
        // re-acquired at once, as a saccade: the estimate moves onto it, and the jump is not a velocity.
        let saccade = m.angle(&u) > c.saccade_threshold_deg.to_radians();
        let mut x = base;
        x.p += if saccade { 1.0 } else { c.position_gain } * dp;
        let ray = Ray {
            t,
            origin: self.eyes[eye],
            dir: m,
            frame: *measured,
        };
        let pair = self.rays[1 - eye]
            .take()
            .filter(|r| (t - r.t).abs() <= c.stereo_max_skew_s);
        self.rays[eye] = Some(ray);
        if let Some(older) = pair {
            // The other camera's ray, carried to this exposure (a world-fixed line, the head turning and moving
            // at the rates of this step over the skew).
            let older = carry(
                &older,
                next.gyr - at_exposure.bias,
                at_exposure.v,
                t - older.t,
            );
            if let Some(crossing) = ray_crossing(&[older, ray], self.depth) {
                let mid = self.midpoint();
                let (range, sight) = (
                    (at_exposure.p - mid).norm(),
                    (at_exposure.p - mid).normalize(),
                );
                // (A saccade takes the range too: a target that jumped nearer or further is where the rays cross.)
                let gain = if saccade { 1.0 } else { c.range_gain };
                x.p += gain * ((crossing - mid).norm() - range) * sight;
                for (e, r) in [(1 - eye, older), (eye, ray)] {
                    // The rotation in the image axes that takes the ray onto the crossing.
                    let to = r.frame.inverse() * (crossing - r.origin).normalize();
                    let off = Vec3::x().cross(&to);
                    self.calibration[e] += c.disparity_gain * Vec3::new(0.0, off.y, off.z);
                }
            }
        }
        x.anchor = x.p;
        if !saccade {
            x.v -= c.velocity_gain / c.frame_period_s * dp;
        }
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
            // After a seed, the k-th observation weighs 1/(k + 1) against the seeded torsion (a running
            // average: the seed is off by the head's roll while the drives held), until that is down to
            // the steady gain, which is set for the triangle's noise.
            let gain = match self.torsion_relearned {
                Some(k) if 1.0 / f64::from(k + 2) > c.torsion_gain => {
                    self.torsion_relearned = Some(k + 1);
                    1.0 / f64::from(k + 2)
                }
                _ => {
                    self.torsion_relearned = None;
                    c.torsion_gain
                }
            };
            x.up = Rot::from_axis_angle(&nalgebra::Unit::new_unchecked(axis), gain * roll) * x.up;
            // (Not while the torsion is relearnt after a seed: those innovations are of the seed's pose.)
            if self.vision && !self.bias_held && self.torsion_relearned.is_none() {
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

/// `ray` carried `dt` later: a line fixed in the world, seen from a head that turns at `w` and moves at `v`
/// (head frame).
fn carry(ray: &Ray, w: Vec3, v: Vec3, dt: f64) -> Ray {
    let inv = rodrigues(&w, dt).inverse();
    Ray {
        t: ray.t + dt,
        origin: inv * (ray.origin - v * dt),
        dir: inv * ray.dir,
        frame: inv * ray.frame,
    }
}

/// Where eyes centred at `centres` and oriented `eyes` look (their +x): `ray_crossing` of their lines of
/// sight, or `depth` ahead of the centres' midpoint along their mean sight where vergence says nothing.
fn eyes_crossing(centres: [Vec3; 2], eyes: &[Rot; 2], depth: f64) -> Vec3 {
    let rays = [0, 1].map(|e| Ray {
        t: 0.0,
        origin: centres[e],
        dir: eyes[e] * Vec3::x(),
        frame: eyes[e],
    });
    ray_crossing(&rays, depth).unwrap_or_else(|| {
        (centres[0] + centres[1]) / 2.0 + depth * (rays[0].dir + rays[1].dir).normalize()
    })
}

/// The middle of the shortest segment between two rays; `None` when they are (nearly) parallel, or meet
/// behind the eyes or beyond ten times `depth`, where vergence says nothing.
fn ray_crossing(rays: &[Ray; 2], depth: f64) -> Option<Vec3> {
    let [(o0, d0), (o1, d1)] = rays.map(|r| (r.origin, r.dir));
    let w = o0 - o1;
    let b = d0.dot(&d1);
    let det = 1.0 - b * b;
    if det < 1e-12 {
        return None;
    }
    let (t0, t1) = (
        (b * d1.dot(&w) - d0.dot(&w)) / det,
        (d1.dot(&w) - b * d0.dot(&w)) / det,
    );
    let range = (t0 + t1) / 2.0;
    (range > 0.1 * depth && range < 10.0 * depth).then(|| (o0 + t0 * d0 + o1 + t1 * d1) / 2.0)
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
    fn lines_of_sight_meet_at_the_point_both_eyes_look_at() {
        let cfg = config();
        let centres = [cfg.eye_offset(0), cfg.eye_offset(1)];
        let at = |p: Vec3| centres.map(|c| upright_look(&(p - c), &Vec3::z()));
        for p in [
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.4, 0.15, -0.1),
            Vec3::new(3.0, -0.5, 0.4),
        ] {
            let got = eyes_crossing(centres, &at(p), cfg.target_depth_m);
            assert!((got - p).norm() < 1e-9, "{p:?}: {got:?}");
        }
        // Parallel, or diverging: the configured depth along the mean sight.
        let ahead = [Rot::identity(); 2];
        let mid = (centres[0] + centres[1]) / 2.0;
        let got = eyes_crossing(centres, &ahead, 1.5);
        assert!((got - (mid + Vec3::new(1.5, 0.0, 0.0))).norm() < 1e-9);
        let apart = [
            Rot::from_scaled_axis(Vec3::new(0.0, 0.0, 0.05)),
            Rot::identity(),
        ];
        let got = eyes_crossing(centres, &apart, 1.5);
        assert!(((got - mid).norm() - 1.5).abs() < 1e-9, "{got:?}");
    }

    /// Seeded with eyes that look at a point with a rolled head, the law commands those eyes again: its
    /// target, up and velocity start where the eyes are, so nothing of it jumps.
    #[test]
    fn a_seeded_law_commands_the_eyes_it_was_seeded_with() {
        let cfg = config();
        // At the configured range, which the range prior keeps while vision is on.
        let mid = (cfg.eye_offset(0) + cfg.eye_offset(1)) / 2.0;
        let target = mid + cfg.target_depth_m * Vec3::new(0.9, 0.12, -0.05).normalize();
        let up = Rot::from_scaled_axis(Vec3::new(0.15, -0.05, 0.0)) * Vec3::z();
        let eyes = [0, 1].map(|e| upright_look(&(target - cfg.eye_offset(e)), &up));
        let mut b = Best::new(&cfg);
        b.seed(&eyes, Some(G * up));
        assert!((b.state.p - target).norm() < 1e-9, "{:?}", b.state.p);
        assert!((b.state.up - up).norm() < 1e-9, "{:?}", b.state.up);
        let dt = cfg.imu_period_s;
        for k in 1..20 {
            let got = b.step(&ImuStep {
                t: k as f64 * dt,
                dt,
                delay: 0.0,
                gyr: Vec3::zeros(),
                acc: G * up,
            });
            for e in 0..2 {
                let want = cfg.joint_order.decompose(&eyes[e]).angles;
                for j in 0..3 {
                    assert!(
                        (got[e][j] - want[j]).abs() < 1e-6,
                        "step {k} eye {e}: {got:?}"
                    );
                }
            }
        }
        // The head is still: the start-up average runs, holding the state.
        assert!(!b.startup.done && b.startup.n == 19.0);
    }

    /// A head that turns during the start-up window ends it at once: the law follows from that sample on
    /// (a fusion restarted under motion must not hold the eyes for the window).
    #[test]
    fn the_start_up_average_ends_at_the_first_sample_that_turns() {
        let cfg = config();
        let mut b = Best::new(&cfg);
        let dt = cfg.imu_period_s;
        let still = |k: u32| ImuStep {
            t: f64::from(k) * dt,
            dt,
            delay: 0.0,
            gyr: Vec3::zeros(),
            acc: Vec3::new(0.0, 0.0, G),
        };
        for k in 1..10 {
            b.step(&still(k));
        }
        assert!(!b.startup.done);
        let p0 = b.state.p;
        let w = (2.0 * cfg.best.startup_max_rate_deg_s).to_radians();
        b.step(&ImuStep {
            gyr: Vec3::new(0.0, 0.0, w),
            ..still(10)
        });
        assert!(b.startup.done);
        assert_eq!(b.gyro_bias(), Vec3::zeros(), "nothing learnt");
        let turned = (p0.y.atan2(p0.x) - b.state.p.y.atan2(b.state.p.x)).abs();
        assert!((turned - w * dt).abs() < 1e-9, "{turned} rad");
    }

    /// A head that yaws 180° at 30°/s and back, far past the eyes' ±30°: the eyes never reach a stop; between
    /// quick phases they hold their gaze still in the world (the slow phase), each quick phase turns it by at
    /// most its amplitude, and once the head is back the eyes look at the target again.
    #[test]
    fn the_eyes_make_quick_phases_at_the_stops_and_come_back_to_the_target() {
        let cfg = config();
        let mut b = Best::new(&cfg);
        b.set_vision(false);
        let dt = cfg.imu_period_s;
        let rate = 30f64.to_radians();
        let (limit, amplitude) = (cfg.limits_rad()[0], b.quick_phase_rad);
        let (mut head, mut last_gaze, mut last_count, mut since) = (0.0, None, 0, 0.0);
        for k in 1..=900 {
            // 6 s one way, 6 s back, 3 s still.
            let w = match k {
                ..=360 => rate,
                361..=720 => -rate,
                _ => 0.0,
            };
            let cmd = b.step(&ImuStep {
                t: f64::from(k) * dt,
                dt,
                delay: 0.0,
                gyr: Vec3::new(0.0, 0.0, w),
                acc: Vec3::new(0.0, 0.0, G),
            });
            head += w * dt;
            let eye_yaw = cmd[0][0];
            assert!(
                eye_yaw.abs() < limit - 0.5f64.to_radians(),
                "step {k}: {eye_yaw}"
            );
            // Where the left eye looks in the world, its yaw in the head plus the head's.
            let gaze = head + eye_yaw;
            // (The lead overshoots where the head's rate steps, as any prediction does: not a slow phase's fault.)
            let steady = b.quick_phases == last_count && !matches!(k, 361 | 721);
            since = if steady { since + dt } else { 0.0 };
            if let Some(g) = last_gaze {
                let moved: f64 = gaze - g;
                if since > 0.2 {
                    assert!(
                        moved.abs() < 0.05f64.to_radians(),
                        "step {k}: slow phase moved {moved}"
                    );
                }
                assert!(moved.abs() < amplitude + 0.02, "step {k}: jumped {moved}");
            }
            (last_gaze, last_count) = (Some(gaze), b.quick_phases);
        }
        // 180° at 80 % of 12° per quick phase, out and back.
        assert!(b.quick_phases >= 20, "{} quick phases", b.quick_phases);
        assert!(b.fixation.is_none(), "the target is re-acquired");
        let ahead = b.step(&ImuStep {
            t: 901.0 * dt,
            dt,
            delay: 0.0,
            gyr: Vec3::zeros(),
            acc: Vec3::new(0.0, 0.0, G),
        });
        let want = upright_look(&(cfg.initial_target() - cfg.eye_offset(0)), &Vec3::z());
        let want = cfg.joint_order.decompose(&want).angles;
        assert!(
            (ahead[0][0] - want[0]).abs() < 0.2f64.to_radians(),
            "{ahead:?} {want:?}"
        );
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
                    b.observe(e, t - 0.07, &m, true);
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
                    b.observe(e, t - 0.07, &m, true);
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
                on_time.observe(0, t_exp, &measured, true);
                t_late = Some(s.t + 0.15);
            }
            if t_late.is_some_and(|t| s.t >= t) {
                late.observe(0, t_exp, &measured, true);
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
