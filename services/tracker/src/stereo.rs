//! Target depth from the two eyes' directions to it and their gimbal angles (triangulation).
//!
//! Head frame (x forward, y left, z up); the eyes sit at ±baseline/2 along y. Each ray is the target
//! direction in its camera, turned into the head frame by the eye's gimbal rotation. Depth is the distance
//! from the midpoint between the eyes to the midpoint of the rays' closest approach.

use gaze_common::geometry::{JointOrder, Vec3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoRig {
    pub baseline_m: f64,
    pub order: JointOrder,
}

/// Depths outside this range are reported as unknown (rays almost parallel, or crossing behind the eyes).
const DEPTH_RANGE_M: (f64, f64) = (0.05, 50.0);

impl StereoRig {
    /// `dirs[e]`: direction to the target in eye e's camera frame (0 = left); `eye_angles[e]`: its gimbal
    /// angles in `order`. `None` if the rays do not meet in front of the head.
    pub fn depth(&self, dirs: [Vec3; 2], eye_angles: [[f64; 3]; 2]) -> Option<f64> {
        let origin = [
            Vec3::new(0.0, self.baseline_m / 2.0, 0.0),
            Vec3::new(0.0, -self.baseline_m / 2.0, 0.0),
        ];
        let ray = |e: usize| (self.order.compose(eye_angles[e]) * dirs[e]).normalize();
        let (d0, d1) = (ray(0), ray(1));
        // Closest points p0 + s·d0 and p1 + t·d1.
        let w = origin[0] - origin[1];
        let b = d0.dot(&d1);
        let (d, e) = (d0.dot(&w), d1.dot(&w));
        let denom = 1.0 - b * b;
        if denom < 1e-12 {
            return None;
        }
        let s = (b * e - d) / denom;
        let t = (e - b * d) / denom;
        if s <= 0.0 || t <= 0.0 {
            return None;
        }
        let mid = (origin[0] + d0 * s + origin[1] + d1 * t) / 2.0;
        let depth = mid.norm();
        (depth.is_finite() && depth >= DEPTH_RANGE_M.0 && depth <= DEPTH_RANGE_M.1).then_some(depth)
    }
}

/// Pairs the latest observation of each eye with the latest eye angles to give a depth for each new
/// observation. What it holds is only the latest of each stream, so a fresh instance has it back after one
/// frame of each eye.
#[derive(Debug, Clone)]
pub struct DepthEstimator {
    rig: StereoRig,
    max_skew_ns: u64,
    /// Per eye: exposure time and direction in the camera frame of its latest found target.
    latest: [Option<(u64, Vec3)>; 2],
    /// Per eye: gimbal angles from the latest motor state.
    eye_angles: Option<[[f64; 3]; 2]>,
}

impl DepthEstimator {
    pub fn new(rig: StereoRig, max_skew_s: f64) -> Self {
        Self {
            rig,
            max_skew_ns: (max_skew_s * 1e9) as u64,
            latest: [None; 2],
            eye_angles: None,
        }
    }

    /// The eyes' encoder angles (from `MotorState`, joints `EYE_JOINT_BASE[e]..+3`).
    pub fn set_eye_angles(&mut self, angles: [[f64; 3]; 2]) {
        if angles.iter().flatten().all(|a| a.is_finite()) {
            self.eye_angles = Some(angles);
        }
    }

    /// Records eye `eye`'s observation (`None`: target not found) and returns the depth if the other eye
    /// saw the target within the allowed skew.
    pub fn observe(&mut self, eye: usize, t_ns: u64, dir: Option<Vec3>) -> Option<f64> {
        self.latest[eye] = dir.map(|d| (t_ns, d));
        let (_, mine) = self.latest[eye]?;
        let (t_other, other) = self.latest[1 - eye]?;
        if t_ns.abs_diff(t_other) > self.max_skew_ns {
            return None;
        }
        let mut dirs = [mine, other];
        if eye == 1 {
            dirs.swap(0, 1);
        }
        self.rig.depth(dirs, self.eye_angles?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::yaw_pitch;

    #[test]
    fn estimator_pairs_close_observations_only() {
        let mut est = DepthEstimator::new(rig(), 0.02);
        let target = Vec3::new(0.8, 0.0, 0.0);
        let left = target - Vec3::new(0.0, 0.035, 0.0);
        let right = target + Vec3::new(0.0, 0.035, 0.0);
        // No eye angles yet: no depth.
        assert_eq!(est.observe(0, 1_000_000, Some(left)), None);
        est.set_eye_angles([[0.0; 3]; 2]);
        let d = est.observe(1, 1_010_000, Some(right)).unwrap();
        assert!((d - 0.8).abs() < 1e-9, "{d}");
        // Long after the other eye's latest: too far apart.
        assert_eq!(est.observe(0, 1_040_000_000, Some(left)), None);
        // Lost in one eye: no depth until it is seen again.
        assert_eq!(est.observe(1, 1_041_000_000, None), None);
        assert_eq!(est.observe(0, 1_042_000_000, Some(left)), None);
        // NaN angles are ignored, the last good ones stay.
        est.set_eye_angles([[f64::NAN; 3]; 2]);
        assert!(est.observe(1, 1_043_000_000, Some(right)).is_some());
    }

    fn rig() -> StereoRig {
        StereoRig {
            baseline_m: 0.07,
            order: JointOrder::default(),
        }
    }

    #[test]
    fn converged_eyes_give_the_target_distance() {
        let target = Vec3::new(1.0, 0.1, -0.05);
        let mut angles = [[0.0; 3]; 2];
        let mut dirs = [Vec3::x(); 2];
        for (e, y) in [0.035, -0.035].into_iter().enumerate() {
            let (yaw, pitch) = yaw_pitch(&(target - Vec3::new(0.0, y, 0.0)));
            // Eyes turned most of the way towards the target; the rest is seen in the image.
            angles[e] = [0.8 * yaw, 0.8 * pitch, 0.05];
            let r = rig().order.compose(angles[e]);
            dirs[e] = r.inverse() * (target - Vec3::new(0.0, y, 0.0));
        }
        let d = rig().depth(dirs, angles).unwrap();
        assert!((d - target.norm()).abs() < 1e-9, "{d}");
    }

    #[test]
    fn parallel_or_diverging_rays_have_no_depth() {
        assert_eq!(rig().depth([Vec3::x(); 2], [[0.0; 3]; 2]), None);
        // Left eye looking left, right eye looking right: the rays meet behind the head.
        assert_eq!(
            rig().depth(
                [Vec3::new(1.0, 0.1, 0.0), Vec3::new(1.0, -0.1, 0.0)],
                [[0.0; 3]; 2]
            ),
            None
        );
    }
}
