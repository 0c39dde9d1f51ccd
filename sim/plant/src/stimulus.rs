//! The motion imposed on the robot: neck roll/pitch/yaw (the paper's neck stimulus) and platform translation
//! (the Pioneer's oscillation), each a sum of sines, sweeps, steps and constant rates. Pure functions of time, so the IMU and
//! the truth can sample them anywhere.

use gaze_common::config::{Invalid, Validate, in_range};
use serde::Deserialize;

/// What a component moves. Angles are degrees in the file, lengths metres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    Roll,
    Pitch,
    Yaw,
    /// Platform along x (towards the target).
    ForeAft,
    /// Platform along y (to the left).
    Lateral,
    Vertical,
}

impl Channel {
    fn index(self) -> usize {
        self as usize
    }
    fn is_angle(self) -> bool {
        matches!(self, Channel::Roll | Channel::Pitch | Channel::Yaw)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Sine,
    /// Logarithmic chirp from `freq_hz` to `end_freq_hz` over the motion.
    Sweep,
    /// A smooth (raised-cosine) step of `amplitude` at `at_s`, rising over `rise_s`.
    Step,
    /// A constant rate of `amplitude` per second (°/s, m/s), faded in as the sines are (the experiment's
    /// `ramp_s`): a head that keeps turning, further than any eye can follow.
    Rate,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Component {
    pub channel: Channel,
    pub kind: Kind,
    /// Degrees (roll, pitch, yaw) or metres; per second for a rate.
    pub amplitude: f64,
    /// Sine and sweep start frequency; absent = the experiment's frequency (`--freq`).
    pub freq_hz: Option<f64>,
    #[serde(default)]
    pub phase_deg: f64,
    pub end_freq_hz: Option<f64>,
    #[serde(default)]
    pub at_s: f64,
    #[serde(default = "default_rise")]
    pub rise_s: f64,
}

fn default_rise() -> f64 {
    0.2
}

impl Component {
    /// A sine at the experiment's frequency, as a config file's `kind = "sine"` with only its amplitude.
    pub fn sine(channel: Channel, amplitude: f64) -> Self {
        Self {
            channel,
            kind: Kind::Sine,
            amplitude,
            freq_hz: None,
            phase_deg: 0.0,
            end_freq_hz: None,
            at_s: 0.0,
            rise_s: default_rise(),
        }
    }
}

impl Validate for Component {
    fn validate(&self) -> Result<(), Invalid> {
        let lim = if self.channel.is_angle() { 60.0 } else { 1.0 };
        in_range("amplitude", self.amplitude, -lim, lim)?;
        if let Some(f) = self.freq_hz {
            in_range("freq_hz", f, 0.001, 50.0)?;
        }
        if self.kind == Kind::Sweep {
            let f1 = self
                .end_freq_hz
                .ok_or_else(|| Invalid::new("end_freq_hz", "a sweep needs end_freq_hz"))?;
            in_range("end_freq_hz", f1, 0.001, 50.0)?;
        }
        in_range("at_s", self.at_s, 0.0, 1e5)?;
        in_range("rise_s", self.rise_s, 0.001, 100.0)
    }
}

/// A stimulus ready to evaluate: components with their frequency resolved, and the envelope.
#[derive(Debug, Clone, PartialEq)]
pub struct Stimulus {
    parts: Vec<Part>,
    /// Motion starts after `start_s` (the head is still before: start-up) and fades in over `ramp_s`.
    start_s: f64,
    ramp_s: f64,
    duration_s: f64,
}

#[derive(Debug, Clone, PartialEq)]
struct Part {
    channel: Channel,
    kind: Kind,
    amplitude: f64,
    f0: f64,
    f1: f64,
    phase: f64,
    at_s: f64,
    rise_s: f64,
}

/// Neck angles (roll, pitch, yaw; rad) and platform position (x, y, z; m) at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    pub neck_rpy: [f64; 3],
    pub platform: [f64; 3],
}

impl Stimulus {
    /// `freq_hz` fills components without their own; `amplitude_scale` multiplies sines and sweeps (the
    /// sweep keeps peak velocity constant above 1 Hz this way), not steps and rates.
    pub fn new(
        components: &[Component],
        freq_hz: f64,
        amplitude_scale: f64,
        start_s: f64,
        ramp_s: f64,
        duration_s: f64,
    ) -> Self {
        let parts = components
            .iter()
            .map(|c| {
                let unit = if c.channel.is_angle() {
                    std::f64::consts::PI / 180.0
                } else {
                    1.0
                };
                let scale = if matches!(c.kind, Kind::Step | Kind::Rate) {
                    1.0
                } else {
                    amplitude_scale
                };
                let f0 = c.freq_hz.unwrap_or(freq_hz);
                Part {
                    channel: c.channel,
                    kind: c.kind,
                    amplitude: c.amplitude * unit * scale,
                    f0,
                    f1: c.end_freq_hz.unwrap_or(f0),
                    phase: c.phase_deg.to_radians(),
                    at_s: c.at_s,
                    rise_s: c.rise_s,
                }
            })
            .collect();
        Self {
            parts,
            start_s,
            ramp_s,
            duration_s,
        }
    }

    pub fn at(&self, t: f64) -> Motion {
        let mut v = [0.0; 6];
        let tm = t - self.start_s;
        let pi = std::f64::consts::PI;
        let env = if tm <= 0.0 {
            0.0
        } else if tm >= self.ramp_s {
            1.0
        } else {
            0.5 - 0.5 * (pi * tm / self.ramp_s).cos()
        };
        // The envelope's integral: how far a rate faded in by it has gone (in seconds at the full rate).
        let env_integral = if tm <= 0.0 {
            0.0
        } else if tm >= self.ramp_s {
            tm - self.ramp_s / 2.0
        } else {
            tm / 2.0 - self.ramp_s / (2.0 * pi) * (pi * tm / self.ramp_s).sin()
        };
        let span = (self.duration_s - self.start_s).max(1e-9);
        for p in &self.parts {
            let x = match p.kind {
                Kind::Sine => {
                    env * p.amplitude * (std::f64::consts::TAU * p.f0 * tm.max(0.0) + p.phase).sin()
                }
                Kind::Sweep => {
                    // Phase of a log chirp: 2π f0 T/ln(k) (k^(t/T) − 1), k = f1/f0.
                    let tt = tm.max(0.0);
                    let k = p.f1 / p.f0;
                    let phase = if (k - 1.0).abs() < 1e-12 {
                        std::f64::consts::TAU * p.f0 * tt
                    } else {
                        std::f64::consts::TAU * p.f0 * span / k.ln() * (k.powf(tt / span) - 1.0)
                    };
                    env * p.amplitude * (phase + p.phase).sin()
                }
                Kind::Step => {
                    let s = ((t - p.at_s) / p.rise_s).clamp(0.0, 1.0);
                    p.amplitude * (0.5 - 0.5 * (pi * s).cos())
                }
                Kind::Rate => p.amplitude * env_integral,
            };
            v[p.channel.index()] += x;
        }
        Motion {
            neck_rpy: [v[0], v[1], v[2]],
            platform: [v[3], v[4], v[5]],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_has_its_amplitude_after_the_ramp_and_nothing_before() {
        let s = Stimulus::new(
            &[
                Component::sine(Channel::Roll, 10.0),
                Component::sine(Channel::Lateral, 0.1),
            ],
            0.5,
            1.0,
            2.0,
            1.0,
            60.0,
        );
        assert_eq!(s.at(1.0), Motion::default());
        let peak = (0..4000)
            .map(|i| s.at(10.0 + i as f64 * 1e-3).neck_rpy[0])
            .fold(0.0f64, f64::max);
        assert!((peak - 10f64.to_radians()).abs() < 1e-5, "{peak}");
        // 0.5 Hz: 2.5 s after the start (1.25 periods, past the 1 s ramp) is a peak.
        assert!((s.at(2.0 + 2.5).platform[1] - 0.1).abs() < 1e-12);
    }

    #[test]
    fn step_rises_smoothly_to_its_amplitude() {
        let mut c = Component::sine(Channel::Yaw, 5.0);
        c.kind = Kind::Step;
        c.at_s = 1.0;
        c.rise_s = 0.5;
        let s = Stimulus::new(&[c], 1.0, 1.0, 0.0, 0.1, 10.0);
        assert_eq!(s.at(0.9).neck_rpy[2], 0.0);
        assert!((s.at(1.25).neck_rpy[2] - 2.5f64.to_radians()).abs() < 1e-12);
        assert!((s.at(2.0).neck_rpy[2] - 5f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn a_rate_fades_in_without_a_jump_then_turns_at_its_rate() {
        let mut c = Component::sine(Channel::Yaw, 30.0);
        c.kind = Kind::Rate;
        let s = Stimulus::new(&[c], 0.1, 5.0, 2.0, 1.0, 30.0);
        let yaw = |t: f64| s.at(t).neck_rpy[2];
        assert_eq!(yaw(2.0), 0.0);
        // The rate, by differences: from nothing, smoothly, to 30°/s once the ramp is over (the scale is not
        // applied to a rate).
        let rate = |t: f64| (yaw(t + 1e-6) - yaw(t - 1e-6)) / 2e-6;
        assert!(rate(2.001).abs() < 0.01f64.to_radians(), "{}", rate(2.001));
        assert!((rate(2.5) - 15f64.to_radians()).abs() < 1e-6);
        for t in [3.0, 10.0, 29.0] {
            assert!((rate(t) - 30f64.to_radians()).abs() < 1e-6, "{t}");
        }
        // The ramp costs half its length: at 22.5 s, 20.5 s after the start, 20 s' worth of turn.
        assert!((yaw(22.5) - 600f64.to_radians()).abs() < 1e-9);
    }
}
