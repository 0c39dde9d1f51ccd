//! The plant's cameras through the renderer: each camera's renderer, the screen with the target on it, a
//! view's pose as the renderer takes it, and the poses over its exposure (motion blur). The live simulator
//! publishes what they render; the lab's rendered vision hands it to the real tracker in process.

use crate::PlantConfig;
use crate::camera::View;
use crate::render::{RenderConfig, Renderer, Scene};
use gaze_common::geometry::{Intrinsics, Rot, Vec3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// The renderer of one camera of the plant as drawn, seeing the screen the target is on.
pub fn renderer(plant: &PlantConfig, target: &Vec3, seed: u64) -> Renderer {
    camera_renderer(plant, plant.camera.intrinsics(), target, seed)
}

/// The renderer of a camera with these (true) intrinsics.
pub fn camera_renderer(
    plant: &PlantConfig,
    intrinsics: Intrinsics,
    target: &Vec3,
    seed: u64,
) -> Renderer {
    let mut rc = RenderConfig {
        intrinsics,
        exposure_s: plant.camera.exposure_s,
        seed,
        ..RenderConfig::default()
    };
    rc.screen.distance_m = target.x;
    Renderer::new(rc)
}

/// The paper's target (a triangle with a red dot at its centroid) at the plant's target position.
pub fn scene(target: &Vec3) -> Scene {
    Scene {
        centre_m: [target.y, target.z],
        ..Scene::default()
    }
}

/// A camera pose as the renderer takes it.
pub fn camera_pose(view: &View) -> Isometry3<f64> {
    pose(&view.camera, &view.position)
}

fn pose(camera: &Rot, position: &Vec3) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*position),
        UnitQuaternion::from_rotation_matrix(camera),
    )
}

/// Image travel between two of the poses of an exposure, px: finer than the tracker's sub-pixel centroid.
const BLUR_STEP_PX: f64 = 0.25;
/// At most this many poses per exposure.
const MAX_BLUR_POSES: usize = 16;

/// The camera's poses over an exposure of `exposure_s` centred on the view, evenly spaced, as many as its
/// image motion needs (one when it stands still): the camera turns and moves at the view's rates throughout.
pub fn exposure_poses(view: &View, exposure_s: f64) -> Vec<Isometry3<f64>> {
    let depth = (view.target - view.position).norm().max(1e-3);
    let rad_s = view.angular_velocity.norm() + view.velocity.norm() / depth;
    let travel_px = rad_s * exposure_s * view.intrinsics.fx.max(view.intrinsics.fy);
    let n = ((travel_px / BLUR_STEP_PX).ceil() as usize + 1).clamp(1, MAX_BLUR_POSES);
    if n == 1 {
        return vec![camera_pose(view)];
    }
    (0..n)
        .map(|i| {
            let s = (i as f64 / (n - 1) as f64 - 0.5) * exposure_s;
            let turn = Rot::new(view.angular_velocity * s);
            pose(&(turn * view.camera), &(view.position + view.velocity * s))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::Eye;

    fn view(angular_velocity: Vec3) -> View {
        View {
            eye: Eye::Left,
            camera: Rot::identity(),
            position: Vec3::zeros(),
            target: Vec3::new(1.0, 0.0, 0.0),
            t_ns: 0,
            frame_seq: 0,
            intrinsics: Intrinsics::from_hfov(320, 240, 45f64.to_radians()),
            angular_velocity,
            velocity: Vec3::zeros(),
        }
    }

    #[test]
    fn a_still_camera_has_one_pose_and_a_turning_one_spans_its_exposure() {
        assert_eq!(exposure_poses(&view(Vec3::zeros()), 0.01).len(), 1);
        // 30°/s about z for 10 ms: 0.3°, ≈ 2 px at fx = 386: poses every 0.25 px or finer.
        let w = 30f64.to_radians();
        let poses = exposure_poses(&view(Vec3::new(0.0, 0.0, w)), 0.01);
        assert!(
            poses.len() >= 9 && poses.len() <= MAX_BLUR_POSES,
            "{}",
            poses.len()
        );
        let yaw = |p: &Isometry3<f64>| p.rotation.scaled_axis().z;
        assert!((yaw(&poses[0]) + w * 0.005).abs() < 1e-12);
        assert!((yaw(poses.last().unwrap()) - w * 0.005).abs() < 1e-12);
    }
}
