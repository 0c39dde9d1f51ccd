//! What goes on the bus in one control cycle, and the safety rules on the way: a target outside a joint's
//! limits is clamped (and reported), a non-finite one is refused, a joint that may not move (not referenced,
//! or held for a fault) is sent nothing, and only joints whose target changed are sent, followed by one
//! broadcast `M` so that every drive starts its move at the same instant.
//! Position reads are handed out round-robin so every joint is read back in turn.

use crate::budget::BusBudget;
use crate::codec::{Cmd, Command};
use crate::config::MotorConfig;
use gaze_common::msg::JOINTS;

/// One drive as the planner sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub address: u8,
    /// Index into `MotorState::joints`.
    pub joint: usize,
    pub counts_per_rad: f64,
    pub min_counts: i32,
    pub max_counts: i32,
}

impl Joint {
    /// The target in counts, clamped to the limits; `true` if it had to be clamped.
    /// `None` for a non-finite angle: that never reaches a drive.
    pub fn counts(&self, rad: f64) -> Option<(i32, bool)> {
        if !rad.is_finite() {
            return None;
        }
        let c = (rad * self.counts_per_rad).round();
        let clamped = c.clamp(self.min_counts as f64, self.max_counts as f64);
        Some((clamped as i32, clamped != c))
    }

    pub fn angle(&self, counts: i64) -> f64 {
        counts as f64 / self.counts_per_rad
    }
}

/// A command had a non-finite target: nothing of it was planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("joint {joint} has a non-finite target")]
pub struct NonFinite {
    pub joint: usize,
}

/// The bytes of one cycle and what they do.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cycle {
    /// The targets and the broadcast start, ready to write (empty when nothing changed).
    pub bytes: Vec<u8>,
    /// (index into `BusPlan::joints`, target counts) of every target sent.
    pub sent: Vec<(usize, i32)>,
    /// Indices into `BusPlan::joints` whose target was clamped to a limit.
    pub clamped: Vec<usize>,
}

#[derive(Debug, Clone)]
pub struct BusPlan {
    joints: Vec<Joint>,
    budget: BusBudget,
    /// The last target sent to each joint; `None` until one is (or when a resend is needed).
    sent: Vec<Option<i32>>,
    /// Whether each joint may be sent targets; none may until it is set up and referenced.
    movable: Vec<bool>,
    next_read: usize,
}

impl BusPlan {
    pub fn new(cfg: &MotorConfig, budget: BusBudget) -> Self {
        let joints: Vec<Joint> = cfg
            .nodes
            .iter()
            .map(|n| {
                let (min_counts, max_counts) = n.limit_counts();
                Joint {
                    address: n.address,
                    joint: n.joint,
                    counts_per_rad: n.counts_per_rad,
                    min_counts,
                    max_counts,
                }
            })
            .collect();
        let sent = vec![None; joints.len()];
        let movable = vec![false; joints.len()];
        Self {
            joints,
            budget,
            sent,
            movable,
            next_read: 0,
        }
    }

    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    pub fn budget(&self) -> &BusBudget {
        &self.budget
    }

    /// The last target sent to drive `i`, counts.
    pub fn last_sent(&self, i: usize) -> Option<i32> {
        self.sent[i]
    }

    /// Records a target the drive already has (set at initialisation), so it is not sent again.
    pub fn assume_sent(&mut self, i: usize, counts: i32) {
        self.sent[i] = Some(counts);
    }

    /// Forces drive `i`'s next target out even if unchanged (after it failed to answer).
    pub fn resend(&mut self, i: usize) {
        self.sent[i] = None;
    }

    /// Lets drive `i` be sent targets, or stops it (it keeps the target it has).
    pub fn set_movable(&mut self, i: usize, movable: bool) {
        self.movable[i] = movable;
    }

    pub fn is_movable(&self, i: usize) -> bool {
        self.movable[i]
    }

    /// Plans the cycle for `targets` (radians by joint index; `None` = no new target for that joint).
    /// All-or-nothing: a non-finite target refuses the whole command.
    pub fn cycle(&mut self, targets: &[Option<f64>; JOINTS]) -> Result<Cycle, NonFinite> {
        if let Some(joint) = targets
            .iter()
            .position(|t| t.is_some_and(|v| !v.is_finite()))
        {
            return Err(NonFinite { joint });
        }
        let mut c = Cycle::default();
        for (i, j) in self.joints.iter().enumerate() {
            let Some(rad) = targets[j.joint].filter(|_| self.movable[i]) else {
                continue;
            };
            let (counts, clamped) = j.counts(rad).ok_or(NonFinite { joint: j.joint })?;
            if clamped {
                c.clamped.push(i);
            }
            if self.sent[i] != Some(counts) {
                Command::to(j.address, Cmd::La(counts)).encode(&mut c.bytes);
                c.sent.push((i, counts));
            }
        }
        if !c.sent.is_empty() {
            Command::broadcast(Cmd::M).encode(&mut c.bytes);
        }
        for &(i, counts) in &c.sent {
            self.sent[i] = Some(counts);
        }
        Ok(c)
    }

    /// The drives to read after a cycle that wrote `written` bytes (and makes a status read if `status`),
    /// in round-robin order. Call `read_done` with how many were actually read.
    pub fn reads(&self, written: usize, status: bool) -> Vec<usize> {
        let n = self.joints.len();
        let k = self.budget.reads_after(written, status, n);
        (0..k).map(|r| (self.next_read + r) % n).collect()
    }

    pub fn read_done(&mut self, count: usize) {
        self.next_read = (self.next_read + count) % self.joints.len();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::tests::config;

    /// Every joint set up and movable.
    fn plan(n: usize) -> BusPlan {
        let c = config(n, 115200).unwrap();
        let b = BusBudget::new(&c).unwrap();
        let mut p = BusPlan::new(&c, b);
        for i in 0..n {
            p.set_movable(i, true);
        }
        p
    }

    fn targets(v: &[(usize, f64)]) -> [Option<f64>; JOINTS] {
        let mut t = [None; JOINTS];
        for &(j, r) in v {
            t[j] = Some(r);
        }
        t
    }

    #[test]
    fn targets_then_one_broadcast_start() {
        let mut p = plan(3);
        let c = p.cycle(&targets(&[(0, 0.1), (1, -0.2), (2, 0.0)])).unwrap();
        // 0.1 rad × 85398.6 = 8539.86 → 8540.
        assert_eq!(c.bytes, b"1LA8540\r2LA-17080\r3LA0\rM\r");
        assert_eq!(c.sent, [(0, 8540), (1, -17080), (2, 0)]);
        assert!(c.clamped.is_empty());
    }

    #[test]
    fn unchanged_targets_are_not_resent_and_nothing_changed_sends_nothing() {
        let mut p = plan(2);
        p.cycle(&targets(&[(0, 0.1), (1, 0.1)])).unwrap();
        let c = p.cycle(&targets(&[(0, 0.1), (1, 0.2)])).unwrap();
        assert_eq!(c.bytes, b"2LA17080\rM\r");
        let c = p.cycle(&targets(&[(0, 0.1), (1, 0.2)])).unwrap();
        assert!(c.bytes.is_empty());
        p.resend(0);
        let c = p.cycle(&targets(&[(0, 0.1), (1, 0.2)])).unwrap();
        assert_eq!(c.bytes, b"1LA8540\rM\r");
    }

    #[test]
    fn out_of_range_is_clamped_to_the_limit_and_reported() {
        let mut p = plan(2);
        let c = p.cycle(&targets(&[(0, 2.0), (1, -1e9)])).unwrap();
        assert_eq!(c.bytes, b"1LA44714\r2LA-44714\rM\r");
        assert_eq!(c.clamped, [0, 1]);
        let c = p.cycle(&targets(&[(0, f64::MAX)])).unwrap();
        assert_eq!(c.clamped, [0]);
        assert!(c.bytes.is_empty(), "same clamped target as before");
    }

    #[test]
    fn a_non_finite_target_refuses_the_whole_command() {
        let mut p = plan(3);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let e = p.cycle(&targets(&[(0, 0.1), (2, bad)])).unwrap_err();
            assert_eq!(e, NonFinite { joint: 2 });
            assert_eq!(p.last_sent(0), None, "the good joint was not sent either");
        }
    }

    #[test]
    fn a_joint_that_may_not_move_is_sent_nothing_and_keeps_its_target() {
        let mut p = plan(2);
        p.cycle(&targets(&[(0, 0.1), (1, 0.1)])).unwrap();
        p.set_movable(1, false);
        let c = p.cycle(&targets(&[(0, 0.2), (1, 0.2)])).unwrap();
        assert_eq!(c.bytes, b"1LA17080\rM\r");
        let c = p.cycle(&targets(&[(1, 0.3)])).unwrap();
        assert!(c.bytes.is_empty(), "nothing, not even the start");
        assert_eq!(p.last_sent(1), Some(8540));
        p.set_movable(1, true);
        let c = p.cycle(&targets(&[(1, 0.3)])).unwrap();
        assert_eq!(c.bytes, b"2LA25620\rM\r");
        let mut fresh = BusPlan::new(&config(1, 115200).unwrap(), *p.budget());
        assert!(
            fresh.cycle(&targets(&[(0, 0.1)])).unwrap().bytes.is_empty(),
            "not set up yet"
        );
    }

    #[test]
    fn joints_not_on_the_bus_are_ignored() {
        let mut p = plan(2);
        let c = p.cycle(&targets(&[(5, 0.3)])).unwrap();
        assert!(c.bytes.is_empty());
    }

    #[test]
    fn reads_go_round_robin_within_the_budget() {
        let mut p = plan(9);
        let c = p
            .cycle(&targets(&(0..9).map(|j| (j, -0.5)).collect::<Vec<_>>()))
            .unwrap();
        // 9 × `nLA-42699\r` + `M\r` = 92 bytes; 153 − 92 = 61 → 4 reads of 14.
        assert_eq!(c.bytes.len(), 92);
        assert_eq!(p.reads(c.bytes.len(), false), [0, 1, 2, 3]);
        p.read_done(4);
        assert_eq!(p.reads(c.bytes.len(), false), [4, 5, 6, 7]);
        p.read_done(2);
        assert_eq!(p.reads(c.bytes.len(), false), [6, 7, 8, 0]);
        p.read_done(4);
        assert_eq!(p.reads(0, false), [1, 2, 3, 4, 5, 6, 7, 8, 0]);
        // A status read takes the room of one position read here (17 bytes of the 61 left).
        assert_eq!(p.reads(c.bytes.len(), true), [1, 2, 3]);
    }
}
