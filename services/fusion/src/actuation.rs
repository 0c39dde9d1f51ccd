//! The actuation delay, measured: how long after a command is published the eyes' encoders are where it
//! said. The law predicts its command over this delay (`Best`), so a robot whose drives are faster or slower
//! than config/fusion.toml believes would be commanded too early or too late; this estimates it from the
//! law's own commands and the encoder readings that follow them (MotorState), on every joint.
//!
//! Model: each encoder follows the commands, a staircase the law holds for a period, as a continuous signal
//! delayed by `D` (the loop's lag, the bus and the profile, plus half the period of sample-and-hold). For a
//! read at `t` the error against the commands interpolated at their publication, `e = c(t) − θ(t)`, is then
//! `D · ċ(t)` plus an offset (friction and backlash hold a joint off by a constant that changes sign with the
//! motion): a least-squares line of `e` on `ċ` per joint, pooled, weighted by `ċ²`, forgotten over `memory_s`.
//! The prior (the configured delay) weighs as `prior_weight` reads at 1 rad/s; the estimate stays inside
//! `[0, 0.2]` s. (The shaft's lag is not a pure delay: the profile generator's grows with the speed. Unweighted,
//! the fit on slow motion found 10 ms less than the delay best on the paper's stimuli; weighted, 2–5 ms.)

use gaze_common::msg::{EYE_JOINT_BASE, MotorState, joint_status};
use std::collections::VecDeque;

/// Commands kept to interpolate the reads between: ≥ the longest delay measured (0.2 s) at 200 Hz.
const COMMANDS_KEPT: usize = 64;

/// Estimates of at most this, s: longer is a drive that does not follow (a fault), not a delay.
const MAX_DELAY_S: f64 = 0.2;

/// A read further than this from where the estimated delay puts it is not a delay: a drive that does not
/// follow (reset and not yet found, its counter at 0 while the commands move on; stalled; referenced off by
/// a degree), or a move at the drive's speed limit, where the lag is the profile's and grows with the step.
/// Above the offsets the fit allows for (backlash, friction: a tenth of a degree) and the error of a prior
/// off by half (20 ms at the stimuli's eye speeds of up to 0.5 rad/s: 0.6°).
const MAX_RESIDUAL_RAD: f64 = 1.0 * std::f64::consts::PI / 180.0;

#[derive(Debug, Clone)]
pub struct ActuationDelay {
    prior_s: f64,
    prior_weight: f64,
    memory_s: f64,
    /// (publication time ns, angles per eye), oldest first.
    commands: VecDeque<(u64, [[f64; 3]; 2])>,
    /// Per joint: its last read time, so that each read counts once.
    last_read_ns: [u64; 6],
    /// Forgetting sums of the regression: Σw, Σw·ċ, Σw·e, Σw·ċ², Σw·ċ·e.
    sums: [f64; 5],
    last_ns: Option<u64>,
}

impl ActuationDelay {
    pub fn new(prior_s: f64, prior_weight: f64, memory_s: f64) -> Self {
        Self {
            prior_s,
            prior_weight,
            memory_s,
            commands: VecDeque::with_capacity(COMMANDS_KEPT),
            last_read_ns: [0; 6],
            sums: [0.0; 5],
            last_ns: None,
        }
    }

    /// A command the law published at `t_ns`.
    pub fn command(&mut self, t_ns: u64, angles: [[f64; 3]; 2]) {
        if self.commands.back().is_some_and(|(t, _)| *t >= t_ns) {
            return;
        }
        if self.commands.len() == COMMANDS_KEPT {
            self.commands.pop_front();
        }
        self.commands.push_back((t_ns, angles));
    }

    /// The encoders' reading: every eye joint enabled and freshly read adds to the fit, unless it is far
    /// from where the estimate expects it (`MAX_RESIDUAL_RAD`).
    pub fn motor_state(&mut self, st: &MotorState) {
        let delay = self.estimate_s();
        for (e, base) in EYE_JOINT_BASE.iter().enumerate() {
            for j in 0..3 {
                let js = &st.joints[base + j];
                let k = e * 3 + j;
                let usable = js.status & joint_status::ENABLED != 0
                    && js.status & joint_status::FRESH != 0
                    && js.angle.is_finite()
                    && js.read_ns > self.last_read_ns[k];
                if !usable {
                    continue;
                }
                self.last_read_ns[k] = js.read_ns;
                if let Some((c, rate)) = self.commanded(js.read_ns, e, j)
                    && (c - js.angle - delay * rate).abs() <= MAX_RESIDUAL_RAD
                {
                    self.add(js.read_ns, rate, c - js.angle);
                }
            }
        }
    }

    /// The commands of eye `e`, joint `j`, interpolated at `t_ns` (past the newest, extrapolated for up to
    /// a period: a read follows the command it answers), and their slope (rad, rad/s); `None` outside.
    fn commanded(&self, t_ns: u64, e: usize, j: usize) -> Option<(f64, f64)> {
        let n = self.commands.len();
        let i = self.commands.partition_point(|(t, _)| *t <= t_ns);
        if i == 0 || n < 2 {
            return None;
        }
        let i = i.min(n - 1);
        let (t0, a0) = self.commands[i - 1];
        let (t1, a1) = self.commands[i];
        if t_ns > t1 + (t1 - t0) {
            return None;
        }
        let span = (t1 - t0) as f64 * 1e-9;
        let rate = (a1[e][j] - a0[e][j]) / span;
        Some((a0[e][j] + rate * (t_ns as f64 - t0 as f64) * 1e-9, rate))
    }

    fn add(&mut self, t_ns: u64, rate: f64, err: f64) {
        let dt = self
            .last_ns
            .map_or(0.0, |t| t_ns.saturating_sub(t) as f64 * 1e-9);
        self.last_ns = Some(self.last_ns.map_or(t_ns, |t| t.max(t_ns)));
        let keep = (-dt / self.memory_s).exp();
        for s in &mut self.sums {
            *s *= keep;
        }
        for (s, v) in self.sums.iter_mut().zip({
            // Weighted by ċ²: where a delay costs most (slow motion is where the profile generator's and
            // the loop's lag are shortest, and a delay fitted there commands fast motion late).
            let w = rate * rate;
            [w, w * rate, w * err, w * rate * rate, w * rate * err]
        }) {
            *s += v;
        }
    }

    /// The delay from publication to the encoders, s: the regression's slope, pulled to the prior by its
    /// weight.
    pub fn estimate_s(&self) -> f64 {
        let [n, x, y, xx, xy] = self.sums;
        if n < 2.0 {
            return self.prior_s;
        }
        // Centred: the offset (friction, backlash) is not a delay.
        let (sxx, sxy) = (xx - x * x / n, xy - x * y / n);
        let w = self.prior_weight;
        ((sxy + w * self.prior_s) / (sxx + w)).clamp(0.0, MAX_DELAY_S)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::JointState;

    /// Encoders that follow a sine command 30 ms late, 0.01 rad off: the estimate finds 30 ms, not the
    /// prior, and not the offset.
    #[test]
    fn the_delay_of_encoders_that_follow_the_commands_late_is_measured() {
        let mut d = ActuationDelay::new(0.06, 0.01, 10.0);
        let period_ns = 16_666_667u64;
        let angle = |t: f64| 0.2 * (2.0 * std::f64::consts::PI * 0.5 * t).sin();
        for k in 0..600u64 {
            let t_ns = 1_000_000_000 + k * period_ns;
            let t = t_ns as f64 * 1e-9;
            d.command(t_ns, [[angle(t); 3]; 2]);
            let read_ns = t_ns + 3_000_000;
            let mut st = MotorState::default();
            for base in EYE_JOINT_BASE {
                for j in 0..3 {
                    st.joints[base + j] = JointState {
                        angle: angle(read_ns as f64 * 1e-9 - 0.03) - 0.01,
                        target: 0.0,
                        read_ns,
                        status: joint_status::ENABLED | joint_status::FRESH,
                        _pad: 0,
                    };
                }
            }
            d.motor_state(&st);
        }
        let est = d.estimate_s();
        assert!((est - 0.03).abs() < 0.002, "{est}");
    }

    /// Encoders 30 ms late, but one joint's drive is reset at 10 s and found 1.3 s later (as a status read
    /// at its turn found it): meanwhile its counter reads 0 while its commands move on, and it says it is
    /// enabled. Judged just after, where its reads weigh most: the five others' 30 ms (the stuck reads, fitted,
    /// pulled it to 27 ms here; in a live set's recording, with the law's own commands, from 50 to 19 ms).
    #[test]
    fn a_joint_that_does_not_follow_is_left_out() {
        let mut d = ActuationDelay::new(0.04, 0.01, 10.0);
        let period_ns = 16_666_667u64;
        let angle = |t: f64| 0.1 * (2.0 * std::f64::consts::PI * 0.25 * t).sin() + 0.05;
        for k in 0..700u64 {
            let t_ns = 1_000_000_000 + k * period_ns;
            d.command(t_ns, [[angle(t_ns as f64 * 1e-9); 3]; 2]);
            let read_ns = t_ns + 3_000_000;
            let mut st = MotorState::default();
            for base in EYE_JOINT_BASE {
                for j in 0..3 {
                    st.joints[base + j] = JointState {
                        angle: angle(read_ns as f64 * 1e-9 - 0.03),
                        target: 0.0,
                        read_ns,
                        status: joint_status::ENABLED | joint_status::FRESH,
                        _pad: 0,
                    };
                }
            }
            // Referenced a tenth of a degree off when found.
            let stuck = st.joints[EYE_JOINT_BASE[0] + 1].angle;
            st.joints[EYE_JOINT_BASE[0] + 1].angle = match t_ns {
                ..10_000_000_000 => stuck,
                10_000_000_000..11_300_000_000 => 0.0,
                _ => stuck + 0.1f64.to_radians(),
            };
            d.motor_state(&st);
        }
        let est = d.estimate_s();
        assert!((est - 0.03).abs() < 0.001, "{est}");
    }

    /// 100 commands `command(k)`, each followed by a read of every joint at `angle(k)` with `status`.
    fn fed(
        command: impl Fn(u64) -> f64,
        angle: impl Fn(u64) -> f64,
        status: u32,
    ) -> ActuationDelay {
        let mut d = ActuationDelay::new(0.05, 0.01, 10.0);
        for k in 0..100u64 {
            let t_ns = 1_000_000_000 + k * 16_666_667;
            d.command(t_ns, [[command(k); 3]; 2]);
            let mut st = MotorState::default();
            for js in st.joints.iter_mut() {
                js.read_ns = t_ns + 1;
                js.angle = angle(k);
                js.status = status;
            }
            d.motor_state(&st);
        }
        d
    }

    /// No motion, no information: the prior stays. Reads that are not fresh are not used, however far behind
    /// a moving command they are (the same reads, fresh, pull the estimate off the prior).
    #[test]
    fn without_motion_or_usable_reads_the_prior_stays() {
        let moving = |k: u64| 0.2 * (k as f64 * 0.1).sin();
        let late = |k: u64| 0.2 * ((k as f64 - 6.0) * 0.1).sin();
        let stale = fed(moving, late, joint_status::ENABLED);
        assert_eq!(stale.estimate_s(), 0.05);
        let fresh = fed(moving, late, joint_status::ENABLED | joint_status::FRESH);
        assert!(
            (fresh.estimate_s() - 0.05).abs() > 0.02,
            "{}",
            fresh.estimate_s()
        );
        let still = fed(
            |_| 0.1,
            |_| 0.1,
            joint_status::ENABLED | joint_status::FRESH,
        );
        assert!((still.estimate_s() - 0.05).abs() < 1e-9);
    }
}
