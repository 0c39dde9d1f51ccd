//! Rotations, the 3-joint gimbal, Rodrigues increments and the pinhole camera.
//!
//! Frames: head frame x forward (towards the target), y left, z up, right-handed. A camera looks along its
//! own +x; image u grows to the right (towards −y), v grows downwards (towards −z).
//!
//! Rotations do not commute: increments are composed as matrices, never added as Euler angles
//! (the paper's Eq. 7 adds them; `tests::euler_addition_drifts` shows what that costs).

use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

pub type Rot = Rotation3<f64>;
pub type Vec3 = Vector3<f64>;

/// Elementary rotation about x.
pub fn rx(a: f64) -> Rot {
    Rot::from_axis_angle(&Vector3::x_axis(), a)
}
/// Elementary rotation about y.
pub fn ry(a: f64) -> Rot {
    Rot::from_axis_angle(&Vector3::y_axis(), a)
}
/// Elementary rotation about z.
pub fn rz(a: f64) -> Rot {
    Rot::from_axis_angle(&Vector3::z_axis(), a)
}

/// A coordinate axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X = 0,
    Y = 1,
    Z = 2,
}

impl Axis {
    pub fn rot(self, a: f64) -> Rot {
        match self {
            Axis::X => rx(a),
            Axis::Y => ry(a),
            Axis::Z => rz(a),
        }
    }
    fn index(self) -> usize {
        self as usize
    }
}

/// The joint order of a 3-joint gimbal, outermost (attached to the head) first:
/// R = R_a(q0) · R_b(q1) · R_c(q2). The angles in messages follow this order.
///
/// The default is `Zyx` (yaw, pitch, roll): a Fick gimbal, vertical axis outermost, torsion about the line of
/// sight innermost. This is the matrix of the paper's Eq. 3; its Eq. 1 prints the product as Rx·Ry·Rz, which
/// does not expand to Eq. 3 and is not a Fick gimbal (docs/design.md, "Frames and angles").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JointOrder {
    Xyz,
    Xzy,
    Yxz,
    Yzx,
    Zxy,
    #[default]
    Zyx,
}

impl JointOrder {
    pub const ALL: [JointOrder; 6] = [
        JointOrder::Xyz,
        JointOrder::Xzy,
        JointOrder::Yxz,
        JointOrder::Yzx,
        JointOrder::Zxy,
        JointOrder::Zyx,
    ];

    pub fn axes(self) -> [Axis; 3] {
        use Axis::*;
        match self {
            JointOrder::Xyz => [X, Y, Z],
            JointOrder::Xzy => [X, Z, Y],
            JointOrder::Yxz => [Y, X, Z],
            JointOrder::Yzx => [Y, Z, X],
            JointOrder::Zxy => [Z, X, Y],
            JointOrder::Zyx => [Z, Y, X],
        }
    }

    /// +1 for cyclic orders (xyz, yzx, zxy), −1 otherwise.
    fn parity(self) -> f64 {
        match self {
            JointOrder::Xyz | JointOrder::Yzx | JointOrder::Zxy => 1.0,
            _ => -1.0,
        }
    }

    /// R = R_a(q[0]) · R_b(q[1]) · R_c(q[2]).
    pub fn compose(self, q: [f64; 3]) -> Rot {
        let [a, b, c] = self.axes();
        a.rot(q[0]) * b.rot(q[1]) * c.rot(q[2])
    }

    /// The exact inverse of `compose` for |q[1]| < π/2 and q[0], q[2] in (−π, π].
    ///
    /// At the singularity (|q[1]| = π/2, gimbal lock, cos q[1] < 1e-9) the outer and inner joints rotate
    /// about the same line; the inner angle is then defined as 0 and the whole rotation given to the outer
    /// joint. `Decomposition::singular` says when that happened.
    pub fn decompose(self, r: &Rot) -> Decomposition {
        let m: &Matrix3<f64> = r.matrix();
        let [a, b, c] = self.axes();
        let (i, j, k) = (a.index(), b.index(), c.index());
        let s = self.parity();
        let sin_mid = s * m[(i, k)];
        let cos_mid = (m[(i, i)].powi(2) + m[(i, j)].powi(2)).sqrt();
        let mid = sin_mid.atan2(cos_mid);
        if cos_mid < 1e-9 {
            // R = R_a(q0) R_b(±π/2): R·e_j = R_a(q0)·e_j = cos q0·e_j + s·sin q0·e_k.
            let outer = (s * m[(k, j)]).atan2(m[(j, j)]);
            return Decomposition {
                angles: [outer, mid, 0.0],
                singular: true,
            };
        }
        let outer = (-s * m[(j, k)]).atan2(m[(k, k)]);
        let inner = (-s * m[(i, j)]).atan2(m[(i, i)]);
        Decomposition {
            angles: [outer, mid, inner],
            singular: false,
        }
    }
}

/// Gimbal angles read off a rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decomposition {
    pub angles: [f64; 3],
    pub singular: bool,
}

/// The paper's Eq. 4–6: the rotation over Δt at constant angular velocity ω (axis ω/|ω|, angle |ω|·Δt),
/// by Rodrigues' formula. Exact for constant ω; below 1e-12 rad it is the identity to machine precision.
pub fn rodrigues(omega: &Vec3, dt: f64) -> Rot {
    let rate = omega.norm();
    let phi = rate * dt;
    if phi.abs() < 1e-12 {
        return Rot::identity();
    }
    let n = omega / rate;
    let (s, c) = phi.sin_cos();
    let v = 1.0 - c;
    let m = Matrix3::new(
        c + n.x * n.x * v,
        n.x * n.y * v - n.z * s,
        n.x * n.z * v + n.y * s,
        n.y * n.x * v + n.z * s,
        c + n.y * n.y * v,
        n.y * n.z * v - n.x * s,
        n.z * n.x * v - n.y * s,
        n.z * n.y * v + n.x * s,
        c + n.z * n.z * v,
    );
    Rot::from_matrix_unchecked(m)
}

/// Geodesic angle between two rotations, radians (0..π).
pub fn geodesic(a: &Rot, b: &Rot) -> f64 {
    rotation_angle(&(a.inverse() * b))
}

/// Angle of a rotation, accurate near zero (acos of the trace loses half the digits there).
pub fn rotation_angle(r: &Rot) -> f64 {
    let m = r.matrix();
    let sin = 0.5
        * Vec3::new(
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        )
        .norm();
    let cos = 0.5 * (m.trace() - 1.0);
    sin.atan2(cos)
}

/// Quaternion (w, x, y, z) of a rotation, for messages.
pub fn to_wxyz(r: &Rot) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(r);
    [q.w, q.i, q.j, q.k]
}

/// Rotation of a (w, x, y, z) quaternion; normalises, so a slightly denormalised input is fine.
pub fn from_wxyz(q: [f64; 4]) -> Rot {
    let q = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl crate::config::Validate for Intrinsics {
    fn validate(&self) -> Result<(), crate::config::Invalid> {
        use crate::config::in_range;
        in_range("width", self.width as f64, 2.0, 4096.0)?;
        in_range("height", self.height as f64, 1.0, 4096.0)?;
        in_range("fx", self.fx, 1.0, 1e5)?;
        in_range("fy", self.fy, 1.0, 1e5)?;
        in_range("cx", self.cx, -0.5, self.width as f64)?;
        in_range("cy", self.cy, -0.5, self.height as f64)
    }
}

impl Intrinsics {
    /// A centred camera with the given horizontal field of view.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let fx = (width as f64 / 2.0) / (hfov_rad / 2.0).tan();
        Self {
            width,
            height,
            fx,
            fy: fx,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    }

    /// The same camera at another resolution (a scaled sensor readout).
    pub fn scaled(&self, width: u32, height: u32) -> Self {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Self {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// Unit direction in the camera frame of the ray through pixel (u, v).
    pub fn pixel_to_direction(&self, px: [f64; 2]) -> Vec3 {
        Vec3::new(
            1.0,
            -(px[0] - self.cx) / self.fx,
            -(px[1] - self.cy) / self.fy,
        )
        .normalize()
    }

    /// Pixel where a direction in the camera frame lands; `None` if it points behind the camera.
    pub fn direction_to_pixel(&self, d: &Vec3) -> Option<[f64; 2]> {
        if d.x <= 1e-9 {
            return None;
        }
        Some([self.cx - self.fx * d.y / d.x, self.cy - self.fy * d.z / d.x])
    }
}

/// Yaw (about z) and pitch (about y) that turn +x onto `d`: Rz(yaw)·Ry(pitch)·x̂ = d/|d|.
pub fn yaw_pitch(d: &Vec3) -> (f64, f64) {
    let yaw = d.y.atan2(d.x);
    let pitch = (-d.z).atan2((d.x * d.x + d.y * d.y).sqrt());
    (yaw, pitch)
}

/// The rotation that points +x along `dir` with no torsion about it relative to the frame's "up":
/// Rz(yaw)·Ry(pitch), the orientation an ideal Fick eye takes to look at `dir`.
pub fn look_rotation(dir: &Vec3) -> Rot {
    let (yaw, pitch) = yaw_pitch(dir);
    rz(yaw) * ry(pitch)
}

/// Unit axis helper for callers that need one.
pub fn unit(v: Vec3) -> Unit<Vec3> {
    Unit::new_normalize(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn angle3() -> impl Strategy<Value = [f64; 3]> {
        (
            -PI + 1e-6..PI - 1e-6,
            -FRAC_PI_2 + 1e-4..FRAC_PI_2 - 1e-4,
            -PI + 1e-6..PI - 1e-6,
        )
            .prop_map(|(a, b, c)| [a, b, c])
    }

    fn order() -> impl Strategy<Value = JointOrder> {
        prop::sample::select(JointOrder::ALL.to_vec())
    }

    proptest! {
        #[test]
        fn decomposition_inverts_composition(o in order(), q in angle3()) {
            let r = o.compose(q);
            let d = o.decompose(&r);
            prop_assert!(!d.singular);
            for i in 0..3 {
                prop_assert!((d.angles[i] - q[i]).abs() < 1e-9, "{:?} {:?} -> {:?}", o, q, d.angles);
            }
        }

        #[test]
        fn composition_inverts_decomposition_for_any_rotation(o in order(), axis in prop::array::uniform3(-1.0f64..1.0), angle in -PI..PI) {
            let v = Vec3::from(axis);
            prop_assume!(v.norm() > 1e-3);
            let r = Rot::from_axis_angle(&unit(v), angle);
            let d = o.decompose(&r);
            prop_assert!(geodesic(&o.compose(d.angles), &r) < 1e-9);
        }

        #[test]
        fn rodrigues_matches_axis_angle(w in prop::array::uniform3(-20.0f64..20.0), dt in 0.0f64..0.1) {
            let w = Vec3::from(w);
            let ours = rodrigues(&w, dt);
            let reference = Rot::new(w * dt);
            prop_assert!(geodesic(&ours, &reference) < 1e-12);
            prop_assert!((ours.matrix().determinant() - 1.0).abs() < 1e-12);
        }

        /// The property that makes the aVOR exact: with the eye counter-rotated by the exact compensation, its
        /// orientation in space does not move, whatever the head does, to 1e-9 rad.
        #[test]
        fn exact_compensation_holds_gaze_in_space(
            o in order(),
            start in prop::array::uniform3(-0.3f64..0.3),
            omegas in prop::collection::vec(prop::array::uniform3(-3.0f64..3.0), 50..200),
        ) {
            let dt = 1.0 / 60.0;
            let mut head = Rot::identity();
            let mut eye = start;
            let gaze0 = head * o.compose(eye);
            for w in &omegas {
                let inc = rodrigues(&Vec3::from(*w), dt);
                head *= inc;
                // Counter-rotate: head·R_eye' = head_old·R_eye  =>  R_eye' = inc⁻¹·R_eye.
                eye = o.decompose(&(inc.inverse() * o.compose(eye))).angles;
            }
            let gaze = head * o.compose(eye);
            prop_assert!(geodesic(&gaze, &gaze0) < 1e-9, "drift {}", geodesic(&gaze, &gaze0));
        }
    }

    /// The paper's Eq. 7 adds the Euler angles of each increment to the eye's angles. Rotations do not
    /// commute, so on a head motion about two axes at once the eye drifts off the target.
    #[test]
    fn euler_addition_drifts() {
        let o = JointOrder::default();
        let dt = 1.0 / 60.0;
        let mut head = Rot::identity();
        let mut exact = [0.0; 3];
        let mut added = [0.0; 3];
        let gaze0 = o.compose(exact);
        for n in 0..600 {
            let t = n as f64 * dt;
            // Roll and pitch sinusoids, 10° amplitude: the paper's neck stimuli, together.
            let w = Vec3::new(
                0.175 * 2.0 * PI * 0.45 * (2.0 * PI * 0.45 * t).cos(),
                0.175 * 2.0 * PI * 0.3 * (2.0 * PI * 0.3 * t).cos(),
                0.1,
            );
            let inc = rodrigues(&w, dt);
            head *= inc;
            exact = o.decompose(&(inc.inverse() * o.compose(exact))).angles;
            let d = o.decompose(&inc.inverse()).angles;
            for i in 0..3 {
                added[i] += d[i];
            }
        }
        let exact_err = geodesic(&(head * o.compose(exact)), &gaze0);
        let added_err = geodesic(&(head * o.compose(added)), &gaze0);
        assert!(exact_err < 1e-9, "exact {exact_err}");
        assert!(
            added_err > 1e-3,
            "Euler addition should drift, got {added_err}"
        );
    }

    #[test]
    fn singularity_is_defined_and_exact() {
        for o in JointOrder::ALL {
            for mid in [FRAC_PI_2, -FRAC_PI_2] {
                let r = o.compose([0.7, mid, 0.0]);
                let d = o.decompose(&r);
                assert!(d.singular, "{o:?}");
                assert_eq!(d.angles[2], 0.0);
                assert!(geodesic(&o.compose(d.angles), &r) < 1e-9, "{o:?} {d:?}");
                // A rotation split between outer and inner joints is given wholly to the outer one.
                let r = o.compose([0.2, mid, 0.5]);
                let d = o.decompose(&r);
                assert!(geodesic(&o.compose(d.angles), &r) < 1e-9, "{o:?} {d:?}");
            }
        }
    }

    #[test]
    fn default_order_is_the_papers_eq3() {
        // Eq. 3: r31 = −sin θ, r21 = sin φ cos θ, r32 = cos θ sin ψ, with φ yaw, θ pitch, ψ roll.
        let (phi, theta, psi) = (0.3, -0.2, 0.1);
        let m = JointOrder::default().compose([phi, theta, psi]);
        let m = m.matrix();
        assert!((m[(2, 0)] + theta.sin()).abs() < 1e-15);
        assert!((m[(1, 0)] - phi.sin() * theta.cos()).abs() < 1e-15);
        assert!((m[(2, 1)] - theta.cos() * psi.sin()).abs() < 1e-15);
    }

    #[test]
    fn pixel_direction_round_trip_and_conventions() {
        let k = Intrinsics::from_hfov(320, 240, 50f64.to_radians());
        let centre = k.pixel_to_direction([k.cx, k.cy]);
        assert!((centre - Vec3::x()).norm() < 1e-15);
        // A point to the left (+y) lands left of centre (smaller u); above (+z) lands higher (smaller v).
        let p = k.direction_to_pixel(&Vec3::new(1.0, 0.1, 0.05)).unwrap();
        assert!(p[0] < k.cx && p[1] < k.cy);
        for px in [[0.0, 0.0], [319.0, 239.0], [100.3, 17.9]] {
            let d = k.pixel_to_direction(px);
            let back = k.direction_to_pixel(&d).unwrap();
            assert!((back[0] - px[0]).abs() < 1e-9 && (back[1] - px[1]).abs() < 1e-9);
        }
        assert!(k.direction_to_pixel(&Vec3::new(-1.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn yaw_pitch_points_x_along_direction() {
        let d = Vec3::new(0.8, 0.3, -0.4).normalize();
        let r = look_rotation(&d);
        assert!((r * Vec3::x() - d).norm() < 1e-12);
        let (yaw, pitch) = yaw_pitch(&d);
        assert!(yaw > 0.0, "left is positive yaw");
        assert!(pitch > 0.0, "down is positive pitch");
    }

    #[test]
    fn scaled_intrinsics_keep_angles() {
        let k = Intrinsics::from_hfov(320, 240, 0.9);
        let k2 = k.scaled(640, 480);
        let d = Vec3::new(1.0, 0.07, -0.03).normalize();
        let p = k.direction_to_pixel(&d).unwrap();
        let p2 = k2.direction_to_pixel(&d).unwrap();
        assert!(((p2[0] + 0.5) - 2.0 * (p[0] + 0.5)).abs() < 1e-9);
        assert!(((p2[1] + 0.5) - 2.0 * (p[1] + 0.5)).abs() < 1e-9);
    }

    #[test]
    fn quaternion_round_trip() {
        let r = JointOrder::Zyx.compose([0.4, -0.3, 1.2]);
        assert!(geodesic(&from_wxyz(to_wxyz(&r)), &r) < 1e-12);
    }
}
