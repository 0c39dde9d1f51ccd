//! The command's prediction per joint: where a joint's desired angle will be when the drive's loop takes the
//! command, and its rate and acceleration then (the loop's inverse needs them; `Best::command`).
//!
//! A Taylor extrapolation of the head's motion (rate and differentiated gyro over the ≈ 27 ms to the loop)
//! followed by the loop's inverse (another 28 ms of lead at 8 Hz) overshoots above ~2 Hz: its magnitude grows
//! as (ωh)², and at 5 Hz it commanded 2.6 times the head's motion. Each joint's desired angle is predicted
//! instead as the oscillation it is locally: about a slowly moving centre `m`, at the frequency its own
//! rate and excursion say (ω² = E[θ̇²] / E[(θ − m)²], over `window_s`),
//! θ(t + τ) = m + (θ − m) cos ωτ + θ̇ sin(ωτ)/ω, which is exact for a sinusoid, bounded for any motion, and
//! the constant-acceleration extrapolation (with θ̈ = −ω²(θ − m), not differentiated noise) as ω → 0.

/// One joint's predictor.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Harmonic {
    centre: f64,
    excursion2: f64,
    rate2: f64,
    started: bool,
    /// How long it has averaged, s: until its window is full, its frequency counts only once it has seen a
    /// whole period at it (a law started under motion, a restart, would otherwise read its first steps'
    /// excursion from where it started as a fast oscillation and hold the eyes: that reading is ω ≈ √3/t,
    /// always more than t per period), and the prediction is a constant rate's.
    elapsed: f64,
    window_s: f64,
}

/// A joint's predicted angle, rate and acceleration (rad, rad/s, rad/s²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Predicted {
    pub angle: f64,
    pub rate: f64,
    pub accel: f64,
}

impl Harmonic {
    /// Adds the desired angle and rate now, `dt` after the last; `window_s` is the averaging window of the
    /// frequency estimate and of the centre.
    pub fn update(&mut self, angle: f64, rate: f64, dt: f64, window_s: f64) {
        if !self.started {
            *self = Self {
                centre: angle,
                started: true,
                ..Self::default()
            };
            return;
        }
        self.elapsed += dt;
        self.window_s = window_s;
        let k = (dt / window_s).min(1.0);
        self.centre += k * (angle - self.centre);
        let x = angle - self.centre;
        self.excursion2 += k * (x * x - self.excursion2);
        self.rate2 += k * (rate * rate - self.rate2);
    }

    /// The centre the joint oscillates about, rad.
    pub fn centre(&self) -> f64 {
        self.centre
    }

    /// The amplitude of the joint's oscillation (√2 × its RMS excursion), rad.
    pub fn amplitude(&self) -> f64 {
        (2.0 * self.excursion2).sqrt()
    }

    /// The frequency of the joint's motion as its rate and excursion say, rad/s, within `[0, max]`; 0 until a
    /// window is full or a period at it has been seen.
    pub fn frequency(&self, max: f64) -> f64 {
        if self.excursion2 <= 0.0 {
            return 0.0;
        }
        let w = (self.rate2 / self.excursion2).sqrt().min(max);
        if self.elapsed < self.window_s && self.elapsed * w < std::f64::consts::TAU {
            return 0.0;
        }
        w
    }

    /// The joint `tau` ahead of `angle`, `rate` (now), at the estimated frequency (at most `max_w`).
    pub fn predict(&self, angle: f64, rate: f64, tau: f64, max_w: f64) -> Predicted {
        let w = self.frequency(max_w);
        let x = angle - self.centre;
        let (s, c) = (w * tau).sin_cos();
        // sin(wτ)/w → τ as w → 0.
        let sinc = if w * tau < 1e-6 { tau } else { s / w };
        let ahead = x * c + rate * sinc;
        Predicted {
            angle: self.centre + ahead,
            rate: -x * w * s + rate * c,
            accel: -w * w * ahead,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a sinusoid the prediction is the sinusoid ahead, at any frequency: the estimate finds ω.
    #[test]
    fn a_sinusoid_is_predicted_ahead_exactly_at_its_frequency() {
        for f in [0.3, 2.0, 5.0] {
            let w = std::f64::consts::TAU * f;
            let (a, c0) = (0.1, 0.05);
            let mut h = Harmonic::default();
            let dt = 1.0 / 240.0;
            let mut t = 0.0;
            while t < 60.0 {
                h.update(c0 + a * (w * t).sin(), a * w * (w * t).cos(), dt, 10.0);
                t += dt;
            }
            assert!(
                (h.frequency(100.0) / w - 1.0).abs() < 0.02,
                "{f} Hz: {}",
                h.frequency(100.0)
            );
            let tau = 0.05;
            let p = h.predict(c0 + a * (w * t).sin(), a * w * (w * t).cos(), tau, 100.0);
            let want = c0 + a * (w * (t + tau)).sin();
            assert!(
                (p.angle - want).abs() < 0.03 * a,
                "{f} Hz: {p:?} want {want}"
            );
            assert!((p.rate - a * w * (w * (t + tau)).cos()).abs() < 0.05 * a * w);
        }
    }

    /// Started under motion (a restart), the predictor is a constant rate's until its window is full: its first
    /// steps' excursion is not a fast oscillation (read as one, it held the restarted law's eyes still).
    #[test]
    fn started_under_motion_it_extrapolates_the_rate_until_its_window_is_full() {
        let (w, a, dt) = (std::f64::consts::TAU * 0.25, 0.2, 1.0 / 60.0);
        let mut h = Harmonic::default();
        let mut t = 21.0;
        for _ in 0..30 {
            h.update(a * (w * t).sin(), a * w * (w * t).cos(), dt, 3.0);
            t += dt;
        }
        assert_eq!(h.frequency(100.0), 0.0);
        let (x, v) = (a * (w * t).sin(), a * w * (w * t).cos());
        let p = h.predict(x, v, 0.05, 100.0);
        assert!(
            (p.angle - (x + 0.05 * v)).abs() < 1e-12 && p.rate == v,
            "{p:?}"
        );
        for _ in 0..200 {
            h.update(a * (w * t).sin(), a * w * (w * t).cos(), dt, 3.0);
            t += dt;
        }
        assert!(h.frequency(100.0) > 0.0);
    }

    /// A joint at rest predicts rest; a joint moving steadily, a line (no curvature from noise).
    #[test]
    fn rest_stays_and_a_ramp_is_extrapolated_as_a_line_while_its_excursion_grows() {
        let mut h = Harmonic::default();
        for _ in 0..100 {
            h.update(0.2, 0.0, 0.01, 2.0);
        }
        let p = h.predict(0.2, 0.0, 0.05, 60.0);
        assert!((p.angle - 0.2).abs() < 1e-12 && p.rate == 0.0);
        // Never amplify: the prediction moves at most as far as the rate alone would.
        let p = h.predict(0.2, 1.0, 0.05, 60.0);
        assert!(p.angle - 0.2 <= 0.05 + 1e-12, "{p:?}");
    }
}
