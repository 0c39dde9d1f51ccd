//! Which commands may move the motors: a command is executed only if every value in it is finite and its
//! origin time is within the deadline; otherwise the drives hold their last target.

use gaze_common::msg::{EYE_JOINT_BASE, EyeCommand, JOINTS, NeckCommand};

/// What to do with a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Execute,
    /// Older than the deadline (age in ns): hold.
    Stale(u64),
    /// A non-finite angle or rate: hold.
    Invalid,
}

/// Checks `values` and the age of `t_ns` at `now_ns`. A time in the future counts as age 0 (same clock
/// on one machine, so only by a few ns); a zero time is maximally old.
pub fn verdict(
    values: impl IntoIterator<Item = f64>,
    t_ns: u64,
    now_ns: u64,
    deadline_ns: u64,
) -> Verdict {
    if values.into_iter().any(|v| !v.is_finite()) {
        return Verdict::Invalid;
    }
    let age = now_ns.saturating_sub(t_ns);
    if age > deadline_ns {
        Verdict::Stale(age)
    } else {
        Verdict::Execute
    }
}

pub fn eye_verdict(c: &EyeCommand, now_ns: u64, deadline_ns: u64) -> Verdict {
    let values = c
        .eyes
        .iter()
        .flat_map(|e| e.angles.into_iter().chain(e.rates));
    verdict(values, c.t_ns, now_ns, deadline_ns)
}

pub fn neck_verdict(c: &NeckCommand, now_ns: u64, deadline_ns: u64) -> Verdict {
    verdict(c.angles, c.t_ns, now_ns, deadline_ns)
}

/// The joint targets an eye command sets (the neck's are left alone).
pub fn eye_targets(c: &EyeCommand, targets: &mut [Option<f64>; JOINTS]) {
    for (eye, base) in c.eyes.iter().zip(EYE_JOINT_BASE) {
        for (k, a) in eye.angles.iter().enumerate() {
            targets[base + k] = Some(*a);
        }
    }
}

/// The joint targets a neck command sets (joints 0..3).
pub fn neck_targets(c: &NeckCommand, targets: &mut [Option<f64>; JOINTS]) {
    for (t, a) in targets.iter_mut().zip(c.angles) {
        *t = Some(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::EyeAngles;

    fn eye(t_ns: u64, a: f64) -> EyeCommand {
        EyeCommand {
            t_ns,
            eyes: [EyeAngles {
                angles: [a, 2.0 * a, 3.0 * a],
                rates: [0.0; 3],
            }; 2],
            ..Default::default()
        }
    }

    #[test]
    fn fresh_finite_commands_execute() {
        assert_eq!(
            eye_verdict(&eye(1_000, 0.1), 1_500, 1_000),
            Verdict::Execute
        );
        assert_eq!(
            eye_verdict(&eye(1_000, 0.1), 2_000, 1_000),
            Verdict::Execute
        );
        // From the future (another process's clock read a moment later): age 0.
        assert_eq!(
            eye_verdict(&eye(5_000, 0.1), 2_000, 1_000),
            Verdict::Execute
        );
    }

    #[test]
    fn old_commands_are_stale() {
        assert_eq!(
            eye_verdict(&eye(1_000, 0.1), 2_001, 1_000),
            Verdict::Stale(1_001)
        );
        assert_eq!(
            eye_verdict(&eye(0, 0.1), 10_000_000_000, 50_000_000),
            Verdict::Stale(10_000_000_000)
        );
    }

    #[test]
    fn any_non_finite_value_is_invalid_even_when_stale() {
        let mut c = eye(1_000, 0.1);
        c.eyes[1].rates[2] = f64::NAN;
        assert_eq!(eye_verdict(&c, 1_000, 1_000), Verdict::Invalid);
        assert_eq!(
            eye_verdict(&eye(0, f64::INFINITY), 1_000_000, 1),
            Verdict::Invalid
        );
        let n = NeckCommand {
            t_ns: 10,
            angles: [0.0, f64::NAN, 0.0],
            ..Default::default()
        };
        assert_eq!(neck_verdict(&n, 10, 100), Verdict::Invalid);
    }

    #[test]
    fn targets_land_on_their_joints() {
        let mut t = [None; JOINTS];
        eye_targets(&eye(0, 0.1), &mut t);
        assert_eq!(&t[..3], &[None; 3]);
        assert_eq!(t[3], Some(0.1));
        assert_eq!(t[7], Some(0.2));
        neck_targets(
            &NeckCommand {
                angles: [1.0, 2.0, 3.0],
                ..Default::default()
            },
            &mut t,
        );
        assert_eq!(&t[..3], &[Some(1.0), Some(2.0), Some(3.0)]);
    }
}
