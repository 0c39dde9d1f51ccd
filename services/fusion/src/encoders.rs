//! A short history of the eyes' encoder angles, to know where an eye pointed when a frame was exposed.
//!
//! Each joint's reads are kept on their own times: the motor reads its drives one after another, a few per
//! bus cycle, so a state holds joints read up to several cycles apart (and, when the bus is held up, a
//! tenth of a second or more). Taken as one reading at its newest joint's time, a state's older angles
//! stand for a later instant than theirs, and the eye's own motion since (15 °/s × 0.1 s) reads as a target
//! motion to vision.

use gaze_common::msg::{EYE_JOINT_BASE, MotorState};
use std::collections::VecDeque;

/// Reads kept per joint: two seconds at a read per bus cycle at 30 Hz.
const CAPACITY: usize = 64;

#[derive(Debug, Clone, Default)]
pub struct EncoderHistory {
    /// Per eye and joint (in joint order): (read time ns, angle), oldest first.
    joints: [[VecDeque<(u64, f64)>; 3]; 2],
}

impl EncoderHistory {
    /// Records the reads of a state that are new (a later read time than the joint's last) and finite;
    /// returns whether there was one.
    pub fn push(&mut self, st: &MotorState) -> bool {
        let mut any = false;
        for (eye, base) in self.joints.iter_mut().zip(EYE_JOINT_BASE) {
            for (j, reads) in eye.iter_mut().enumerate() {
                let js = &st.joints[base + j];
                if !js.angle.is_finite() || reads.back().is_some_and(|(t, _)| *t >= js.read_ns) {
                    continue;
                }
                if reads.len() == CAPACITY {
                    reads.pop_front();
                }
                reads.push_back((js.read_ns, js.angle));
                any = true;
            }
        }
        any
    }

    /// Up to when every joint of `eye` has been read: the oldest of their newest read times, ns.
    pub fn newest_ns(&self, eye: usize) -> Option<u64> {
        self.joints[eye]
            .iter()
            .map(|r| r.back().map(|(t, _)| *t))
            .min()
            .flatten()
    }

    /// Angles of `eye` at `t_ns`, each joint linearly interpolated between its own reads; held at the ends;
    /// `None` before every joint of the eye has a read.
    pub fn at(&self, eye: usize, t_ns: u64) -> Option<[f64; 3]> {
        let mut out = [0.0; 3];
        for (a, reads) in out.iter_mut().zip(&self.joints[eye]) {
            *a = interpolate(reads, t_ns)?;
        }
        Some(out)
    }
}

fn interpolate(reads: &VecDeque<(u64, f64)>, t_ns: u64) -> Option<f64> {
    let &(t_first, a_first) = reads.front()?;
    if t_ns <= t_first {
        return Some(a_first);
    }
    let i = reads.partition_point(|(t, _)| *t <= t_ns);
    let Some(&(t1, a1)) = reads.get(i) else {
        return reads.back().map(|(_, a)| *a);
    };
    let (t0, a0) = reads[i - 1];
    Some(a0 + (t_ns - t0) as f64 / (t1 - t0) as f64 * (a1 - a0))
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
        assert_eq!(h.newest_ns(0), Some(200));
    }

    /// A state whose joints were read at different times: each angle is placed at its own read, and the
    /// eye counts as read only up to its least recently read joint.
    #[test]
    fn each_joint_is_placed_at_its_own_read() {
        let mut h = EncoderHistory::default();
        assert!(h.push(&state(100, 0.0)));
        // Joint 0 of the left eye read again at 200 (angle 1), its other joints not since 100.
        let mut st = state(100, 0.0);
        st.joints[EYE_JOINT_BASE[0]].angle = 1.0;
        st.joints[EYE_JOINT_BASE[0]].read_ns = 200;
        assert!(h.push(&st));
        assert!(!h.push(&st), "nothing new");
        assert_eq!(h.newest_ns(0), Some(100), "two joints not read since 100");
        assert_eq!(h.newest_ns(1), Some(100));
        // Joints 1 and 2 read at 300 (angle 2): at 200 they are halfway, joint 0 is at its read.
        st.joints[EYE_JOINT_BASE[0] + 1].angle = 2.0;
        st.joints[EYE_JOINT_BASE[0] + 1].read_ns = 300;
        st.joints[EYE_JOINT_BASE[0] + 2].angle = 2.0;
        st.joints[EYE_JOINT_BASE[0] + 2].read_ns = 300;
        assert!(h.push(&st));
        assert_eq!(h.at(0, 200).unwrap(), [1.0, 1.0, 1.0]);
        assert_eq!(h.newest_ns(0), Some(200));
        assert_eq!(
            h.at(1, 200).unwrap(),
            [0.0; 3],
            "the other eye held at its only read"
        );
    }
}
