//! The plant's cameras through the renderer: each camera's renderer, the screen with the target on it, a
//! view's pose as the renderer takes it. The live simulator publishes what they render; the lab's rendered
//! vision hands it to the real tracker in process.

use crate::PlantConfig;
use crate::camera::View;
use crate::render::{RenderConfig, Renderer, Scene};
use gaze_common::geometry::Vec3;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// The renderer of one camera of the plant, seeing the screen the target is on.
pub fn renderer(plant: &PlantConfig, target: &Vec3, seed: u64) -> Renderer {
    let mut rc = RenderConfig {
        intrinsics: plant.camera.intrinsics(),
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
    Isometry3::from_parts(
        Translation3::from(view.position),
        UnitQuaternion::from_rotation_matrix(&view.camera),
    )
}
