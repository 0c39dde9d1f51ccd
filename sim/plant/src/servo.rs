//! One eye (or neck) joint: a Faulhaber MCDC 3003 in position mode driving a 1524E024SR motor through a 262:1
//! gearhead. The drive's profile generator turns each new target into a trapezoidal reference (speed and
//! acceleration limits, as set by `SP` and `AC`); a finite-bandwidth position loop makes the shaft follow that
//! reference. The encoder (IE-512, ×4 quadrature, on the motor shaft) reports whole counts. Between the motor
//! and the output sits the gearhead (`Gear`): its backlash, which the encoder does not see, and its friction.
//! An eye joint ends at the gimbal's mechanical stops (`with_stops`): the shaft stops dead there, however
//! far beyond them the drive is told to go. The profile generator does not know the stops: its reference
//! runs on towards the target, and the shaft leaves the stop once the reference has come back inside.
//!
//! The same model serves the offline runner and the live Faulhaber emulator; it has no clock: the caller
//! advances it by `dt`.

use gaze_common::config::{Invalid, Validate, in_range};
use serde::{Deserialize, Serialize};

/// Encoder counts per output revolution: 512 lines × 4 (quadrature) × 262 (gearhead).
pub const COUNTS_PER_REV: f64 = 512.0 * 4.0 * 262.0;

/// Parameters at the output shaft, radians.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoParams {
    /// Speed limit of the profile generator (and the motor's own saturation), rad/s.
    pub max_speed_rad_s: f64,
    /// Acceleration (= deceleration) limit of the profile generator, rad/s².
    pub max_accel_rad_s2: f64,
    /// −3 dB bandwidth of the position loop (2nd order, ζ = 1/√2), Hz.
    pub bandwidth_hz: f64,
    /// Encoder counts per radian at the output shaft.
    pub counts_per_rad: f64,
}

impl Default for ServoParams {
    /// The paper's joint (config/plant.toml gives the derivation of each figure).
    fn default() -> Self {
        Self {
            max_speed_rad_s: 3.0,
            max_accel_rad_s2: 100.0,
            bandwidth_hz: 8.0,
            counts_per_rad: COUNTS_PER_REV / std::f64::consts::TAU,
        }
    }
}

impl Validate for ServoParams {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("max_speed_rad_s", self.max_speed_rad_s, 0.01, 100.0)?;
        in_range("max_accel_rad_s2", self.max_accel_rad_s2, 0.1, 1e5)?;
        in_range("bandwidth_hz", self.bandwidth_hz, 0.1, 200.0)?;
        in_range("counts_per_rad", self.counts_per_rad, 1.0, 1e8)
    }
}

impl ServoParams {
    /// Delay of the loop at low frequency (group delay of the 2nd-order loop, 2ζ/ωn), s: what a controller
    /// must predict over for the shaft to arrive where it should.
    pub fn loop_delay_s(&self) -> f64 {
        std::f64::consts::SQRT_2 / (std::f64::consts::TAU * self.bandwidth_hz)
    }
}

/// The gearhead's imperfections at the output shaft. The default is an ideal gear.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Gear {
    /// Total play, rad: the output stays where it was left while the motor turns through it.
    pub backlash_rad: f64,
    /// Coulomb friction over the output inertia, rad/s²: the shaft moves off only when the loop's drive exceeds
    /// it, and it slows every motion.
    pub friction_rad_s2: f64,
}

/// Integration step inside `advance`, s: far below the loop's time constant (~20 ms at 8 Hz).
const SUBSTEP_S: f64 = 2.5e-4;

#[derive(Debug, Clone)]
pub struct Servo {
    params: ServoParams,
    gear: Gear,
    target: f64,
    /// Profile generator output.
    ref_pos: f64,
    ref_vel: f64,
    /// Motor shaft state (at the output's scale): what the loop moves and the encoder reads.
    pos: f64,
    vel: f64,
    /// Output shaft (the camera): within half the backlash of the motor.
    out: f64,
    out_vel: f64,
    /// The mechanical stops at ± this, rad (infinite: none).
    stop_rad: f64,
}

impl Servo {
    pub fn new(params: ServoParams, pos0: f64) -> Self {
        Self {
            params,
            gear: Gear::default(),
            target: pos0,
            ref_pos: pos0,
            ref_vel: 0.0,
            pos: pos0,
            vel: 0.0,
            out: pos0,
            out_vel: 0.0,
            stop_rad: f64::INFINITY,
        }
    }

    /// The same drive on a joint with mechanical stops at ±`stop_rad` (the output cannot pass them; the motor
    /// only by the play).
    pub fn with_stops(self, stop_rad: f64) -> Self {
        Self { stop_rad, ..self }
    }

    /// Where the stops are, ± rad (infinite: none).
    pub fn stop_rad(&self) -> f64 {
        self.stop_rad
    }

    /// The same drive behind an imperfect gear (the output starts in the middle of the play).
    pub fn with_gear(self, gear: Gear) -> Self {
        Self { gear, ..self }
    }

    pub fn params(&self) -> &ServoParams {
        &self.params
    }

    /// A new position target (the drive's `LA` + `M`). A non-finite target is ignored: the drive keeps the last.
    pub fn set_target(&mut self, rad: f64) {
        if rad.is_finite() {
            self.target = rad;
        }
    }

    pub fn target(&self) -> f64 {
        self.target
    }

    /// True output shaft angle, rad.
    pub fn position(&self) -> f64 {
        self.out
    }

    /// Motor shaft speed at the output's scale, rad/s (what the drive measures).
    pub fn velocity(&self) -> f64 {
        self.vel
    }

    /// True output shaft speed, rad/s.
    pub fn output_velocity(&self) -> f64 {
        self.out_vel
    }

    /// The encoder reading, whole counts (what `POS` returns): the motor side, before the backlash.
    pub fn encoder_counts(&self) -> i64 {
        (self.pos * self.params.counts_per_rad).round() as i64
    }

    /// The encoder reading as an angle, rad (quantized).
    pub fn encoder_angle(&self) -> f64 {
        self.encoder_counts() as f64 / self.params.counts_per_rad
    }

    /// Advances the drive by `dt` seconds.
    pub fn advance(&mut self, dt: f64) {
        // (NaN and non-positive steps do nothing.)
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        let n = (dt / SUBSTEP_S).ceil().max(1.0);
        let h = dt / n;
        for _ in 0..n as usize {
            self.step_profile(h);
            self.step_loop(h);
            self.step_play();
            self.step_stops();
        }
    }

    /// A shaft that reaches a stop stops dead (no bounce: the loop's drive holds it against the stop).
    fn step_stops(&mut self) {
        let out_stop = self.stop_rad;
        if self.out.abs() > out_stop {
            self.out = self.out.clamp(-out_stop, out_stop);
            self.out_vel = 0.0;
        }
        let motor_stop = out_stop + self.gear.backlash_rad / 2.0;
        if self.pos.abs() > motor_stop {
            self.pos = self.pos.clamp(-motor_stop, motor_stop);
            self.vel = 0.0;
        }
    }

    /// Trapezoidal profile: the fastest speed that can still stop at the target, within both limits.
    fn step_profile(&mut self, h: f64) {
        let p = &self.params;
        let e = self.target - self.ref_pos;
        let stop_speed = (2.0 * p.max_accel_rad_s2 * e.abs()).sqrt();
        // |e|/h lands exactly on the target instead of chattering around it.
        let want = e.signum() * p.max_speed_rad_s.min(stop_speed).min(e.abs() / h);
        let dv = (want - self.ref_vel).clamp(-p.max_accel_rad_s2 * h, p.max_accel_rad_s2 * h);
        self.ref_vel += dv;
        self.ref_pos += self.ref_vel * h;
    }

    /// Position loop with velocity damping: x'' = ωn²(r − x) − 2ζωn·x' (semi-implicit Euler), so it lags the
    /// reference by 2ζ/ωn at low frequency, as a drive tuned for no overshoot does; the motor saturates at max speed.
    /// Coulomb friction holds a shaft at rest until the drive exceeds it, and stops (never reverses) a moving one.
    fn step_loop(&mut self, h: f64) {
        let p = &self.params;
        let wn = std::f64::consts::TAU * p.bandwidth_hz;
        let zeta = std::f64::consts::FRAC_1_SQRT_2;
        let drive = wn * wn * (self.ref_pos - self.pos) - 2.0 * zeta * wn * self.vel;
        let f = self.gear.friction_rad_s2;
        if self.vel == 0.0 && drive.abs() <= f {
            return;
        }
        let moving = if self.vel != 0.0 { self.vel } else { drive };
        let vel = self.vel + (drive - f * moving.signum()) * h;
        let vel = if f > 0.0 && self.vel != 0.0 && vel.signum() != self.vel.signum() {
            0.0
        } else {
            vel
        };
        self.vel = vel.clamp(-p.max_speed_rad_s, p.max_speed_rad_s);
        self.pos += self.vel * h;
    }

    /// Backlash: the motor pushes the output only once it has turned through the play.
    fn step_play(&mut self) {
        let half = self.gear.backlash_rad / 2.0;
        let out = self.out.clamp(self.pos - half, self.pos + half);
        // Pushed: it turns with the motor; inside the play: at rest.
        self.out_vel = if out != self.out { self.vel } else { 0.0 };
        self.out = out;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(s: &mut Servo, secs: f64, dt: f64, mut each: impl FnMut(&Servo)) {
        for _ in 0..(secs / dt).round() as usize {
            s.advance(dt);
            each(s);
        }
    }

    #[test]
    fn counts_match_the_encoder_and_gearhead() {
        let p = ServoParams::default();
        let s = Servo::new(p, std::f64::consts::TAU);
        assert_eq!(s.encoder_counts(), 536_576);
        // One count is 11.7 µrad: quantization never costs more than half of it.
        let s = Servo::new(p, 0.123_456_7);
        assert!((s.encoder_angle() - 0.123_456_7).abs() <= 0.5 / p.counts_per_rad + 1e-15);
    }

    #[test]
    fn large_step_respects_speed_and_accel_limits_and_settles() {
        let p = ServoParams::default();
        let mut s = Servo::new(p, 0.0);
        s.set_target(1.0);
        let dt = 1e-3;
        let mut last_v = 0.0;
        let mut max_v: f64 = 0.0;
        let mut max_ref_a: f64 = 0.0;
        run(&mut s, 2.0, dt, |s| {
            max_v = max_v.max(s.velocity().abs());
            max_ref_a = max_ref_a.max((s.ref_vel - last_v).abs() / dt);
            last_v = s.ref_vel;
        });
        assert!(max_v <= p.max_speed_rad_s + 1e-12, "speed {max_v}");
        assert!(
            max_v > 0.9 * p.max_speed_rad_s,
            "a 1 rad step reaches the speed limit: {max_v}"
        );
        assert!(
            max_ref_a <= p.max_accel_rad_s2 * 1.000_001,
            "accel {max_ref_a}"
        );
        assert!(
            (s.position() - 1.0).abs() < 1e-4,
            "settled at {}",
            s.position()
        );
        // Minimum time for 1 rad at 3 rad/s, 100 rad/s²: 1/3 + 3/100 = 0.363 s; it cannot be there sooner.
        let mut s = Servo::new(p, 0.0);
        s.set_target(1.0);
        run(&mut s, 0.3, dt, |_| {});
        assert!(s.position() < 0.95, "too fast: {}", s.position());
    }

    #[test]
    fn small_sine_is_followed_with_the_loop_bandwidth() {
        // 1 Hz, 2°: well inside the limits; the 8 Hz loop lags by about 2ζ·f/fb·360°/(2π) = 10°.
        let p = ServoParams::default();
        let mut s = Servo::new(p, 0.0);
        let (f, a, dt) = (1.0, 2f64.to_radians(), 1e-3);
        let (mut c, mut q) = (0.0, 0.0);
        let mut t = 0.0;
        let total = 4.0;
        while t < total {
            s.set_target(a * (std::f64::consts::TAU * f * t).sin());
            s.advance(dt);
            t += dt;
            if t > 1.0 {
                let w = std::f64::consts::TAU * f * t;
                c += s.position() * w.sin();
                q += s.position() * w.cos();
            }
        }
        let n = (total - 1.0) / dt;
        let (c, q) = (2.0 * c / n, 2.0 * q / n);
        let gain = (c * c + q * q).sqrt() / a;
        let lag_deg = -(q.atan2(c)).to_degrees();
        assert!((gain - 1.0).abs() < 0.05, "gain {gain}");
        assert!(lag_deg > 5.0 && lag_deg < 16.0, "lag {lag_deg}°");
    }

    #[test]
    fn backlash_lets_the_camera_trail_the_encoder_by_half_the_play() {
        let b = 0.1f64.to_radians();
        let gear = Gear {
            backlash_rad: b,
            friction_rad_s2: 0.0,
        };
        let mut s = Servo::new(ServoParams::default(), 0.0).with_gear(gear);
        // A slow ramp up, then down (0.02 rad/s): the motor pushes the camera from behind each way.
        let ramp = |s: &mut Servo, rate: f64| {
            for _ in 0..500 {
                s.set_target(s.target() + rate * 1e-3);
                s.advance(1e-3);
                assert!((s.encoder_angle() - s.position()).abs() <= b / 2.0 + 1e-5);
            }
        };
        ramp(&mut s, 0.02);
        assert!((s.encoder_angle() - s.position() - b / 2.0).abs() < 1e-5);
        assert_eq!(s.output_velocity(), s.velocity());
        ramp(&mut s, -0.02);
        assert!((s.position() - s.encoder_angle() - b / 2.0).abs() < 1e-5);
        // Settled, then back up by less than the play: the camera does not move.
        s.advance(1.0);
        let at = s.position();
        s.set_target(s.target() + b / 4.0);
        s.advance(1.0);
        assert_eq!(s.position(), at);
        assert_eq!(s.output_velocity(), 0.0);
    }

    #[test]
    fn friction_holds_a_small_step_and_stops_a_larger_one_near_its_target() {
        let p = ServoParams::default();
        let wn2 = (std::f64::consts::TAU * p.bandwidth_hz).powi(2);
        let f = 0.9;
        let gear = Gear {
            backlash_rad: 0.0,
            friction_rad_s2: f,
        };
        // The loop's drive on a step e is ωn²·e: below f it never breaks the shaft away.
        let mut s = Servo::new(p, 0.0).with_gear(gear);
        s.set_target(0.5 * f / wn2);
        s.advance(1.0);
        assert_eq!(s.position(), 0.0);
        let mut s = Servo::new(p, 0.0).with_gear(gear);
        s.set_target(0.01);
        s.advance(2.0);
        // Stuck where the drive fell below the friction (past the target after the loop's overshoot, or short).
        let off = (0.01 - s.position()).abs();
        assert!(off > 0.0 && off <= f / wn2 * 1.000_001, "off by {off}");
        assert_eq!(s.velocity(), 0.0, "stuck, not creeping");
    }

    #[test]
    fn an_ideal_gear_changes_nothing() {
        let mut a = Servo::new(ServoParams::default(), 0.1);
        let mut b = Servo::new(ServoParams::default(), 0.1).with_gear(Gear::default());
        for k in 0..500 {
            let t = (k as f64 * 0.013).sin() * 0.3;
            a.set_target(t);
            b.set_target(t);
            a.advance(0.004);
            b.advance(0.004);
            assert_eq!(
                (a.position(), a.velocity(), a.encoder_counts()),
                (b.position(), b.velocity(), b.encoder_counts())
            );
            assert_eq!(b.output_velocity(), b.velocity());
        }
    }

    #[test]
    fn a_stop_holds_the_shaft_however_far_beyond_it_the_target_is_and_lets_it_come_back() {
        let stop = 35f64.to_radians();
        let gear = Gear {
            backlash_rad: 0.05f64.to_radians(),
            friction_rad_s2: 0.9,
        };
        let mut s = Servo::new(ServoParams::default(), 0.5)
            .with_gear(gear)
            .with_stops(stop);
        assert_eq!(s.stop_rad(), stop);
        s.set_target(1.2);
        let mut furthest: f64 = 0.0;
        run(&mut s, 1.0, 1e-3, |s| furthest = furthest.max(s.position()));
        assert_eq!(furthest, stop, "at the stop, never past it");
        assert_eq!((s.position(), s.output_velocity()), (stop, 0.0));
        assert!(s.encoder_angle() <= stop + gear.backlash_rad / 2.0 + 1e-5);
        // Told back inside, it stays until the profile's reference, which ran on to 1.2 rad, is back inside
        // (0.59 rad at 3 rad/s after braking: ≈ 0.26 s), then leaves.
        s.set_target(0.3);
        s.advance(0.1);
        assert_eq!(s.position(), stop, "the reference is still beyond the stop");
        s.advance(0.4);
        assert!(s.position() < stop - 0.01, "{}", s.position());
        s.set_target(-1.2);
        s.advance(1.0);
        assert_eq!(s.position(), -stop, "the other stop");
        let free = Servo::new(ServoParams::default(), 0.0);
        assert_eq!(free.stop_rad(), f64::INFINITY);
    }

    #[test]
    fn non_finite_target_is_ignored() {
        let mut s = Servo::new(ServoParams::default(), 0.2);
        s.set_target(f64::NAN);
        s.set_target(f64::INFINITY);
        s.advance(0.1);
        assert_eq!(s.target(), 0.2);
        assert!((s.position() - 0.2).abs() < 1e-12);
    }
}
