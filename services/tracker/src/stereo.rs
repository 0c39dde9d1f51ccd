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

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::yaw_pitch;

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
