//! The plant's cameras through the renderer: each camera's renderer, a view rendered (the target where the
//! view has it, on a screen at its distance, not drawn while hidden), a view's pose as the renderer takes
//! it, and the poses over its exposure (motion blur). The live simulator publishes what they render; the
//! lab's rendered vision hands it to the real tracker in process.

use crate::PlantConfig;
use crate::camera::View;
use crate::render::{RenderConfig, RenderError, Renderer, Scene};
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

/// The paper's target (a triangle with a red dot at its centroid) where the view has it, shown unless the
/// view hides it.
pub fn scene(view: &View) -> Scene {
    Scene {
        visible: view.target_visible,
        centre_m: [view.target.y, view.target.z],
        ..Scene::default()
    }
}

/// Renders the exposure of `view` seen from `poses` (its `camera_pose`, or its `exposure_poses`) into
/// `out`: the screen stands at the target's distance (a target that steps nearer brings its screen along)
/// with the target on it where the view has it.
pub fn render_view(
    renderer: &mut Renderer,
    view: &View,
    poses: &[Isometry3<f64>],
    out: &mut [u8],
) -> Result<(), RenderError> {
    renderer.set_screen_distance(view.target.x);
    renderer.render_exposure_yuyv(poses, &scene(view), out)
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
            target_visible: true,
            t_ns: 0,
            frame_seq: 0,
            intrinsics: Intrinsics::from_hfov(320, 240, 45f64.to_radians()),
            angular_velocity,
            velocity: Vec3::zeros(),
        }
    }

    /// Pixels of the centre row that are red (the target's dot).
    fn red_on_centre_row(r: &mut Renderer, view: &View) -> usize {
        let mut f = vec![0u8; r.frame_bytes()];
        render_view(r, view, &[camera_pose(view)], &mut f).unwrap();
        let k = r.config().intrinsics;
        let (w, v) = (k.width as usize, k.cy.round() as usize);
        (0..w)
            .filter(|&u| f[(v * w + (u & !1)) * 2 + 3] > 150)
            .count()
    }

    #[test]
    fn a_rendered_view_brings_the_screen_to_the_target_and_hides_what_the_view_hides() {
        let mut r = Renderer::new(RenderConfig {
            noise_luma: 0.0,
            noise_chroma: 0.0,
            ..RenderConfig::default()
        });
        let far = red_on_centre_row(&mut r, &view(Vec3::zeros()));
        let near = red_on_centre_row(
            &mut r,
            &View {
                target: Vec3::new(0.5, 0.0, 0.0),
                ..view(Vec3::zeros())
            },
        );
        // The dot (2.5 cm across) spans 9.7 px at 1 m and 19.3 px at 0.5 m (fx 386 px), give or take the
        // pixel pair that shares a chroma sample at each edge.
        assert!(
            (8..=13).contains(&far) && (17..=22).contains(&near),
            "{far} {near}"
        );
        let hidden = View {
            target_visible: false,
            ..view(Vec3::zeros())
        };
        assert_eq!(red_on_centre_row(&mut r, &hidden), 0);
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
