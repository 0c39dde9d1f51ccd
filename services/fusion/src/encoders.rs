//! A short history of the eyes' encoder angles, to know where an eye pointed when a frame was exposed.

use gaze_common::msg::{EYE_JOINT_BASE, MotorState};
use std::collections::VecDeque;

const CAPACITY: usize = 64;

#[derive(Debug, Clone, Default)]
pub struct EncoderHistory {
    /// (read time ns, angles per eye in joint order), oldest first.
    samples: VecDeque<(u64, [[f64; 3]; 2])>,
}

impl EncoderHistory {
    /// Records a state; states with non-finite angles or out-of-order times are skipped (returns false).
    pub fn push(&mut self, st: &MotorState) -> bool {
        let mut eyes = [[0.0; 3]; 2];
        let mut t = 0u64;
        for (angles, base) in eyes.iter_mut().zip(EYE_JOINT_BASE) {
            for (j, a) in angles.iter_mut().enumerate() {
                let js = &st.joints[base + j];
                if !js.angle.is_finite() {
                    return false;
                }
                *a = js.angle;
                t = t.max(js.read_ns);
            }
        }
        if self.samples.back().is_some_and(|(last, _)| *last >= t) {
            return false;
        }
        if self.samples.len() == CAPACITY {
            self.samples.pop_front();
        }
        self.samples.push_back((t, eyes));
        true
    }

    /// The newest read time, ns.
    pub fn newest_ns(&self) -> Option<u64> {
        self.samples.back().map(|s| s.0)
    }

    /// Angles of `eye` at `t_ns`, linearly interpolated; held at the ends; `None` before any state.
    pub fn at(&self, eye: usize, t_ns: u64) -> Option<[f64; 3]> {
        let first = self.samples.front()?;
        if t_ns <= first.0 {
            return Some(first.1[eye]);
        }
        let i = self.samples.partition_point(|(t, _)| *t <= t_ns);
        if i == self.samples.len() {
            return Some(self.samples.back()?.1[eye]);
        }
        let (t0, a0) = self.samples[i - 1];
        let (t1, a1) = self.samples[i];
        let w = (t_ns - t0) as f64 / (t1 - t0) as f64;
        Some(std::array::from_fn(|j| {
            a0[eye][j] + w * (a1[eye][j] - a0[eye][j])
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: u64, a: f64) -> MotorState {
        let mut st = MotorState::default();
        for j in st.joints.iter_mut() {
            j.angle = a;
            j.read_ns = t;
        }
        st
    }

    #[test]
    fn interpolates_and_holds_at_the_ends() {
        let mut h = EncoderHistory::default();
        assert!(h.at(0, 5).is_none());
        assert!(h.push(&state(100, 1.0)));
        assert!(h.push(&state(200, 3.0)));
        assert!(!h.push(&state(150, 9.0)), "out of order");
        assert!(!h.push(&state(300, f64::NAN)), "NaN");
        assert_eq!(h.at(1, 150).unwrap(), [2.0; 3]);
        assert_eq!(h.at(0, 50).unwrap(), [1.0; 3]);
        assert_eq!(h.at(0, 900).unwrap(), [3.0; 3]);
    }
}
