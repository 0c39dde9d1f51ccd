//! One robot off the line: how its geometry, cameras, IMU and joints differ from the drawings in
//! config/plant.toml, which are also what the control law believes (config/fusion.toml). A run draws its
//! unit once from its seed within the `[tolerances]` of the plant file (`Unit::draw`); the robustness study
//! draws units from wider ranges of its own and hands them to the runner.

use crate::servo::Gear;
use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::{Intrinsics, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// `[tolerances]` of config/plant.toml: how far one robot may be from its drawings. A σ is of a normal
/// distribution; a "±" or a maximum bounds a uniform one.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// Both eyes' centres of rotation together relative to the IMU (where the IMU sits on the head), per
    /// axis, m (σ).
    pub imu_to_eyes_sigma_m: f64,
    /// Each eye's centre relative to the other's (both gimbals on one part), per eye and axis, m (σ).
    pub eye_to_eye_sigma_m: f64,
    /// Each camera's focal length, as a fraction of the believed one (σ).
    pub focal_sigma: f64,
    /// Each camera's principal point, per axis, px (σ).
    pub principal_point_sigma_px: f64,
    /// Each gyro axis's scale factor, as a fraction (σ).
    pub gyro_scale_sigma: f64,
    /// How far each gyro axis leans towards each of the other two, degrees (±).
    pub gyro_misalignment_deg: f64,
    /// Each accelerometer axis's scale factor, as a fraction (σ).
    pub acc_scale_sigma: f64,
    /// How far each accelerometer axis leans towards each of the other two, degrees (±).
    pub acc_misalignment_deg: f64,
    /// Each joint's backlash at the output, degrees (uniform from 0 to this).
    pub backlash_max_deg: f64,
    /// Coulomb friction of every joint over its output inertia, rad/s².
    pub friction_rad_s2: f64,
}

impl Tolerances {
    /// A robot exactly as drawn.
    pub fn none() -> Self {
        Self {
            imu_to_eyes_sigma_m: 0.0,
            eye_to_eye_sigma_m: 0.0,
            focal_sigma: 0.0,
            principal_point_sigma_px: 0.0,
            gyro_scale_sigma: 0.0,
            gyro_misalignment_deg: 0.0,
            acc_scale_sigma: 0.0,
            acc_misalignment_deg: 0.0,
            backlash_max_deg: 0.0,
            friction_rad_s2: 0.0,
        }
    }
}

impl Validate for Tolerances {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("imu_to_eyes_sigma_m", self.imu_to_eyes_sigma_m, 0.0, 0.05)?;
        in_range("eye_to_eye_sigma_m", self.eye_to_eye_sigma_m, 0.0, 0.05)?;
        in_range("focal_sigma", self.focal_sigma, 0.0, 0.2)?;
        in_range(
            "principal_point_sigma_px",
            self.principal_point_sigma_px,
            0.0,
            50.0,
        )?;
        in_range("gyro_scale_sigma", self.gyro_scale_sigma, 0.0, 0.1)?;
        in_range(
            "gyro_misalignment_deg",
            self.gyro_misalignment_deg,
            0.0,
            5.0,
        )?;
        in_range("acc_scale_sigma", self.acc_scale_sigma, 0.0, 0.1)?;
        in_range("acc_misalignment_deg", self.acc_misalignment_deg, 0.0, 5.0)?;
        in_range("backlash_max_deg", self.backlash_max_deg, 0.0, 5.0)?;
        in_range("friction_rad_s2", self.friction_rad_s2, 0.0, 1000.0)
    }
}

/// A camera's true intrinsics against the believed ones.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct CameraError {
    /// True focal length = believed · (1 + this), both axes.
    pub focal: f64,
    /// True principal point − believed, px (u, v).
    pub principal_point_px: [f64; 2],
}

impl CameraError {
    /// The true intrinsics of a camera believed to be `k`.
    pub fn apply(&self, k: &Intrinsics) -> Intrinsics {
        Intrinsics {
            fx: k.fx * (1.0 + self.focal),
            fy: k.fy * (1.0 + self.focal),
            cx: k.cx + self.principal_point_px[0],
            cy: k.cy + self.principal_point_px[1],
            ..*k
        }
    }
}

/// A sensor triad's scale factors and axis misalignment: it reads (I + diag(scale))·(I + M)·v, M with a
/// zero diagonal (`misalignment_rad[i][j]`: how far axis i leans towards axis j).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct AxisError {
    pub scale: [f64; 3],
    pub misalignment_rad: [[f64; 3]; 3],
}

impl AxisError {
    /// What the triad reads for the true vector `v`.
    pub fn apply(&self, v: &Vec3) -> Vec3 {
        Vec3::from_fn(|i, _| {
            let m = &self.misalignment_rad[i];
            let lean: f64 = (0..3).filter(|j| *j != i).map(|j| m[j] * v[j]).sum();
            (1.0 + self.scale[i]) * (v[i] + lean)
        })
    }
}

/// How one robot differs from its drawings.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Unit {
    /// True eye centre − drawn, head frame, m (left, right).
    pub eye_offset_error_m: [[f64; 3]; 2],
    /// Left, right.
    pub cameras: [CameraError; 2],
    pub gyro: AxisError,
    pub acc: AxisError,
    /// Per eye (left, right), per joint in gimbal order.
    pub joints: [[Gear; 3]; 2],
}

/// The unit's own stream of the run's seed: drawing it moves no other stream (IMU noise is stream 0).
const UNIT_STREAM: u64 = 1;

fn normal(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let z: f64 = StandardNormal.sample(rng);
    z * sigma
}

/// Uniform in [lo, hi] (lo = hi gives lo).
pub fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

impl AxisError {
    fn draw(rng: &mut ChaCha8Rng, scale_sigma: f64, misalignment_deg: f64) -> Self {
        let scale = std::array::from_fn(|_| normal(rng, scale_sigma));
        let lean = misalignment_deg.to_radians();
        Self {
            scale,
            misalignment_rad: Self::leaning(rng, -lean, lean),
        }
    }

    /// Off-diagonal leans uniform in [`lo_rad`, `hi_rad`], zero diagonal.
    pub fn leaning(rng: &mut ChaCha8Rng, lo_rad: f64, hi_rad: f64) -> [[f64; 3]; 3] {
        std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                if i == j {
                    0.0
                } else {
                    uniform(rng, lo_rad, hi_rad)
                }
            })
        })
    }
}

impl Unit {
    /// A robot exactly as drawn.
    pub fn exact() -> Self {
        Self::default()
    }

    /// The unit of a run with this seed, within `tol`.
    pub fn draw(tol: &Tolerances, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(UNIT_STREAM);
        let rng = &mut rng;
        let common: [f64; 3] = std::array::from_fn(|_| normal(rng, tol.imu_to_eyes_sigma_m));
        let eye_offset_error_m = std::array::from_fn(|_| {
            std::array::from_fn(|i| common[i] + normal(rng, tol.eye_to_eye_sigma_m))
        });
        let cameras = std::array::from_fn(|_| CameraError {
            focal: normal(rng, tol.focal_sigma),
            principal_point_px: std::array::from_fn(|_| normal(rng, tol.principal_point_sigma_px)),
        });
        let gyro = AxisError::draw(rng, tol.gyro_scale_sigma, tol.gyro_misalignment_deg);
        let acc = AxisError::draw(rng, tol.acc_scale_sigma, tol.acc_misalignment_deg);
        let joints = std::array::from_fn(|_| {
            std::array::from_fn(|_| Gear {
                backlash_rad: uniform(rng, 0.0, tol.backlash_max_deg.to_radians()),
                friction_rad_s2: tol.friction_rad_s2,
            })
        });
        Self {
            eye_offset_error_m,
            cameras,
            gyro,
            acc,
            joints,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tolerances() -> Tolerances {
        Tolerances {
            imu_to_eyes_sigma_m: 0.002,
            eye_to_eye_sigma_m: 0.0003,
            focal_sigma: 0.02,
            principal_point_sigma_px: 3.0,
            gyro_scale_sigma: 0.002,
            gyro_misalignment_deg: 0.1,
            acc_scale_sigma: 0.002,
            acc_misalignment_deg: 0.1,
            backlash_max_deg: 0.05,
            friction_rad_s2: 0.9,
        }
    }

    #[test]
    fn a_unit_is_a_function_of_its_seed_and_stays_within_its_tolerances() {
        let t = tolerances();
        assert_eq!(Unit::draw(&t, 5), Unit::draw(&t, 5));
        assert_ne!(Unit::draw(&t, 5), Unit::draw(&t, 6));
        let units: Vec<Unit> = (0..500).map(|s| Unit::draw(&t, s)).collect();
        let lean = t.gyro_misalignment_deg.to_radians();
        let backlash = t.backlash_max_deg.to_radians();
        for u in &units {
            for i in 0..3 {
                assert_eq!(u.gyro.misalignment_rad[i][i], 0.0);
                assert!(u.gyro.misalignment_rad[i].iter().all(|m| m.abs() <= lean));
            }
            for g in u.joints.iter().flatten() {
                assert!((0.0..=backlash).contains(&g.backlash_rad), "{g:?}");
                assert_eq!(g.friction_rad_s2, t.friction_rad_s2);
            }
        }
        // The normal draws have their σ (500 units × 3 axes): both eyes move together by the IMU's, apart by
        // the eye-to-eye one.
        let sd = |f: &dyn Fn(&Unit, usize) -> f64| {
            let v: Vec<f64> = units.iter().flat_map(|u| (0..3).map(|i| f(u, i))).collect();
            (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
        };
        let e = |u: &Unit, eye: usize, i: usize| u.eye_offset_error_m[eye][i];
        let together = sd(&|u, i| (e(u, 0, i) + e(u, 1, i)) / 2.0);
        let apart = sd(&|u, i| e(u, 0, i) - e(u, 1, i));
        assert!((together - 0.002).abs() < 0.0002, "σ {together}");
        assert!((apart - 0.0003 * 2f64.sqrt()).abs() < 0.00004, "σ {apart}");
        assert_eq!(Unit::draw(&Tolerances::none(), 5), Unit::exact());
    }

    #[test]
    fn a_triad_reads_its_scale_and_its_lean() {
        let mut e = AxisError::default();
        let v = Vec3::new(1.0, 2.0, -3.0);
        assert_eq!(e.apply(&v), v, "an exact triad reads the truth");
        e.scale = [0.01, 0.0, 0.0];
        e.misalignment_rad[1][0] = 0.001; // y leans towards x: it sees 0.1 % of x
        let r = e.apply(&v);
        assert!(
            (r.x - 1.01).abs() < 1e-12 && (r.y - 2.001).abs() < 1e-12 && r.z == -3.0,
            "{r}"
        );
    }

    #[test]
    fn a_camera_error_moves_the_focal_length_and_the_principal_point() {
        let k = Intrinsics::from_hfov(320, 240, 45f64.to_radians());
        let e = CameraError {
            focal: 0.05,
            principal_point_px: [2.0, -1.0],
        };
        let t = e.apply(&k);
        assert!((t.fx / k.fx - 1.05).abs() < 1e-12 && (t.fy / k.fy - 1.05).abs() < 1e-12);
        assert_eq!((t.cx, t.cy, t.width), (k.cx + 2.0, k.cy - 1.0, k.width));
        assert_eq!(CameraError::default().apply(&k), k);
    }
}
