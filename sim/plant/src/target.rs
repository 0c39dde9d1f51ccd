//! Where the target is over a run, and whether the cameras can see it: where it starts, then each of the
//! experiment's `[[target_change]]`s (`crate::experiment::TargetChange`) from its time on. Pure: a function
//! of time, so the offline runner and the live simulator see the same target.

use crate::experiment::TargetChange;
use gaze_common::geometry::Vec3;

/// The target at one instant (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetState {
    pub position: Vec3,
    /// False while a change hides it: the cameras report it not found.
    pub visible: bool,
}

/// The target from one time on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    from_s: f64,
    position: Vec3,
    hidden_until_s: f64,
}

/// The target's positions and hidden intervals over a run.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetPath {
    /// In time order; the first holds from the start.
    segments: Vec<Segment>,
}

impl TargetPath {
    /// A target that stays at `start`, always seen.
    pub fn still(start: Vec3) -> Self {
        Self {
            segments: vec![Segment {
                from_s: f64::NEG_INFINITY,
                position: start,
                hidden_until_s: f64::NEG_INFINITY,
            }],
        }
    }

    /// The target at `start`, then each of `changes` (in time order, as a validated experiment has them)
    /// applied at its time. Each change's distance and angles are seen from `origin`, the eyes' midpoint at
    /// rest: a distance moves the target along the line from there; a yaw turns its direction about the
    /// world's z (left positive), a pitch raises it (up positive), at the same distance.
    pub fn new(origin: Vec3, start: Vec3, changes: &[TargetChange]) -> Self {
        let mut path = Self::still(start);
        let mut p = start;
        for c in changes {
            let mut d = p - origin;
            if let Some(r) = c.distance_m {
                d = d.normalize() * r;
            }
            if c.yaw_deg.is_some() || c.pitch_deg.is_some() {
                let r = d.norm();
                let azimuth = d.y.atan2(d.x) + c.yaw_deg.unwrap_or(0.0).to_radians();
                let elevation = d.z.atan2(d.x.hypot(d.y)) + c.pitch_deg.unwrap_or(0.0).to_radians();
                d = r * Vec3::new(
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                );
            }
            p = origin + d;
            path.segments.push(Segment {
                from_s: c.at_s,
                position: p,
                hidden_until_s: c.visible_again_s(),
            });
        }
        path
    }

    /// The target at time `t`, s.
    pub fn at(&self, t: f64) -> TargetState {
        let s = self
            .segments
            .iter()
            .rev()
            .find(|s| s.from_s <= t)
            .unwrap_or(&self.segments[0]);
        TargetState {
            position: s.position,
            visible: t >= s.hidden_until_s,
        }
    }

    /// Where the target starts.
    pub fn start(&self) -> Vec3 {
        self.segments[0].position
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn change(at_s: f64) -> TargetChange {
        TargetChange {
            at_s,
            distance_m: None,
            yaw_deg: None,
            pitch_deg: None,
            hidden_s: None,
        }
    }

    const ORIGIN: Vec3 = Vec3::new(0.07, 0.0, 0.06);

    fn start() -> Vec3 {
        ORIGIN + Vec3::new(1.0, 0.0, 0.0)
    }

    /// The angle between two points as seen from the origin, degrees.
    fn apart_deg(a: Vec3, b: Vec3) -> f64 {
        (a - ORIGIN).angle(&(b - ORIGIN)).to_degrees()
    }

    #[test]
    fn a_distance_moves_the_target_along_its_line_and_it_stays_there() {
        let path = TargetPath::new(
            ORIGIN,
            start(),
            &[TargetChange {
                distance_m: Some(0.5),
                ..change(20.0)
            }],
        );
        assert_eq!(path.at(19.999).position, start());
        let moved = path.at(20.0);
        assert!(moved.visible);
        assert!(
            (moved.position - (ORIGIN + Vec3::new(0.5, 0.0, 0.0))).norm() < 1e-12,
            "{moved:?}"
        );
        assert_eq!(path.at(1e6), moved);
    }

    #[test]
    fn yaw_and_pitch_turn_its_direction_at_the_same_distance_and_steps_add_up() {
        let path = TargetPath::new(
            ORIGIN,
            start(),
            &[
                TargetChange {
                    yaw_deg: Some(5.0),
                    ..change(10.0)
                },
                TargetChange {
                    pitch_deg: Some(-3.0),
                    ..change(12.0)
                },
                TargetChange {
                    yaw_deg: Some(-5.0),
                    distance_m: Some(2.0),
                    ..change(14.0)
                },
            ],
        );
        let left = path.at(10.5).position;
        assert!((apart_deg(left, start()) - 5.0).abs() < 1e-9);
        assert!(left.y > start().y, "yaw positive is to the left");
        assert!(((left - ORIGIN).norm() - 1.0).abs() < 1e-12);
        let down = path.at(12.5).position;
        assert!((apart_deg(down, left) - 3.0).abs() < 1e-9);
        assert!(down.z < left.z, "pitch negative is down");
        // Back to straight ahead in azimuth, still 3° down, now 2 m away.
        let last = path.at(20.0).position - ORIGIN;
        assert!(last.y.abs() < 1e-12, "{last:?}");
        assert!((last.z.atan2(last.x).to_degrees() + 3.0).abs() < 1e-9);
        assert!((last.norm() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_hidden_target_is_not_visible_for_exactly_its_interval() {
        let path = TargetPath::new(
            ORIGIN,
            start(),
            &[TargetChange {
                hidden_s: Some(2.0),
                ..change(20.0)
            }],
        );
        assert!(path.at(19.99).visible);
        assert!(!path.at(20.0).visible);
        assert!(!path.at(21.99).visible);
        assert!(path.at(22.0).visible);
        assert_eq!(path.at(21.0).position, start(), "hidden, not moved");
        assert!(TargetPath::still(start()).at(-5.0).visible);
    }
}
