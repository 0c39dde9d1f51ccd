//! Eye orientations that look at a point: shared by the laws.

use gaze_common::geometry::{Rot, Vec3};

/// The orientation (in the frame of `dir` and `up`) whose +x points along `dir` and whose +z lies in the plane
/// of `dir` and `up`: the camera sees the target centred and upright. Falls back to `up` ⊥ anything when
/// `dir` is parallel to `up`.
pub fn upright_look(dir: &Vec3, up: &Vec3) -> Rot {
    let x = dir.normalize();
    let mut z = up - x * up.dot(&x);
    if z.norm() < 1e-9 {
        z = x.cross(&Vec3::y()).cross(&x);
    }
    let z = z.normalize();
    let y = z.cross(&x);
    Rot::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]))
}

/// Where the camera of an eye that takes orientation `r` points (its +x).
pub fn line_of_sight(r: &Rot) -> Vec3 {
    r * Vec3::x()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::{geodesic, look_rotation, rx};

    #[test]
    fn with_vertical_up_it_is_the_fick_look_rotation() {
        let d = Vec3::new(1.0, 0.2, -0.1);
        assert!(geodesic(&upright_look(&d, &Vec3::z()), &look_rotation(&d)) < 1e-12);
    }

    #[test]
    fn a_rolled_frame_gives_the_counter_rolled_eye() {
        // Head rolled by 0.2 rad: world up seen in the head is rx(-0.2)·z; looking straight ahead, the eye
        // must counter-roll by −0.2.
        let up = rx(-0.2) * Vec3::z();
        let r = upright_look(&Vec3::x(), &up);
        assert!(geodesic(&r, &rx(-0.2)) < 1e-12);
    }
}
