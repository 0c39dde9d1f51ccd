//! The target's roll, measured in the frame of a Fick eye looking straight at it.
//!
//! For a target in direction d (camera frame), L = look_rotation(d) = Rz(yaw)·Ry(pitch) points +x at it with
//! no torsion. A direction r is mapped to the tangent plane of L (x = 1) and written as the complex number
//! w = z_L − i·y_L: "up" is the real axis, "right" (−y) the imaginary one. A target rolled by ρ about the line
//! of sight has its "up" vertex at arg w = ρ. Roll defined this way does not pick up the spurious
//! image rotation a yaw and pitch together cause in raw pixel coordinates.

use gaze_common::geometry::{Intrinsics, Rot, Vec3, look_rotation};

/// Maps camera-frame directions into the tangent plane of the line of sight to the target.
#[derive(Debug, Clone, Copy)]
pub struct TangentFrame {
    look_inv: Rot,
}

impl TangentFrame {
    pub fn new(centre_dir: &Vec3) -> Self {
        Self {
            look_inv: look_rotation(centre_dir).inverse(),
        }
    }

    /// (re, im) of w for a direction in the camera frame (need not be unit).
    #[inline]
    pub fn w(&self, dir: &Vec3) -> (f64, f64) {
        let r = self.look_inv * dir;
        (r.z / r.x, -r.y / r.x)
    }

    /// w of the ray through pixel (u, v).
    #[inline]
    pub fn w_pixel(&self, k: &Intrinsics, u: f64, v: f64) -> (f64, f64) {
        self.w(&Vec3::new(1.0, -(u - k.cx) / k.fx, -(v - k.cy) / k.fy))
    }
}

/// The roll of an equilateral triangle from the directions to its centroid and vertices:
/// arg(Σ ŵ_k³)/3, in (−60°, 60°] (the triangle looks the same every 120°).
pub fn roll_of_vertices(centre_dir: &Vec3, vertex_dirs: &[Vec3; 3]) -> f64 {
    let t = TangentFrame::new(centre_dir);
    let (mut re, mut im) = (0.0, 0.0);
    for d in vertex_dirs {
        let (a, b) = t.w(d);
        let n = (a * a + b * b).sqrt().max(1e-300);
        let (c3r, c3i) = cube(a / n, b / n);
        re += c3r;
        im += c3i;
    }
    im.atan2(re) / 3.0
}

/// (a + ib)³.
#[inline]
pub fn cube(a: f64, b: f64) -> (f64, f64) {
    let (a2, b2) = (a * a, b * b);
    (a * (a2 - 3.0 * b2), b * (3.0 * a2 - b2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::{rx, rz};

    /// A triangle on a plane facing the camera at distance 1, rolled by `roll` about the line of sight.
    fn triangle(dir: Vec3, roll: f64) -> (Vec3, [Vec3; 3]) {
        let l = look_rotation(&dir);
        let c = dir.normalize();
        let v = std::array::from_fn(|k| {
            let a = k as f64 * 2.0 * std::f64::consts::PI / 3.0;
            c + l * rx(roll) * Vec3::new(0.0, -0.05 * a.sin(), 0.05 * a.cos())
        });
        (c, v)
    }

    #[test]
    fn roll_is_recovered_on_and_off_axis_with_its_sign() {
        for dir in [Vec3::x(), Vec3::new(1.0, 0.25, -0.2)] {
            for roll in [-0.9, -0.2, 0.0, 0.1, 0.6] {
                let (c, v) = triangle(dir, roll);
                let got = roll_of_vertices(&c, &v);
                assert!((got - roll).abs() < 1e-9, "{dir:?} {roll} -> {got}");
            }
        }
    }

    #[test]
    fn camera_roll_appears_as_opposite_target_roll() {
        // An upright target straight ahead, seen by a camera rolled by +0.1 about its x axis.
        let cam = rx(0.1);
        let (c, v) = triangle(Vec3::x(), 0.0);
        let to_cam = |d: &Vec3| cam.inverse() * d;
        let got = roll_of_vertices(&to_cam(&c), &v.map(|d| to_cam(&d)));
        assert!((got + 0.1).abs() < 1e-9, "{got}");
        // A pure yaw of the camera does not roll the target.
        let cam = rz(0.3);
        let got = roll_of_vertices(&(cam.inverse() * c), &v.map(|d| cam.inverse() * d));
        assert!(got.abs() < 1e-9, "{got}");
    }

    #[test]
    fn cube_matches_complex_power() {
        let (a, b) = cube(0.3, -1.2);
        // (0.3 − 1.2i)³ = 0.027 − 3·0.09·1.2i − 3·0.3·1.44 + 1.728i
        assert!((a - (0.027 - 1.296)).abs() < 1e-12);
        assert!((b - (-0.324 + 1.728)).abs() < 1e-12);
    }
}
