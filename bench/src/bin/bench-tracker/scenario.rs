//! The rendered sequence: where the camera and the target are at time t, the exposure's sub-poses (motion
//! blur), the sweeping shadow, and what counts as the target being in view.

use gaze_common::geometry::JointOrder;
use gaze_plant::render::Scene;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::f64::consts::TAU;

/// Frame rate of the sequence.
pub const FPS: f64 = 15.0;

/// Frames the renderer is timed on without motion blur.
pub const SHARP_FRAMES: usize = 100;

/// The camera's pose at time t: sway, slow turns and roll, and a small fast tremor.
pub fn camera_pose(t: f64) -> Isometry3<f64> {
    let s = |f: f64, ph: f64| (TAU * f * t + ph).sin();
    let yaw = 0.10 * s(0.11, 0.0) + 0.02 * s(3.0, 0.3);
    let pitch = 0.06 * s(0.09, 1.0) + 0.01 * s(2.3, 0.0);
    let roll = 0.25 * s(0.07, 2.0);
    let r = JointOrder::Zyx.compose([yaw, pitch, roll]);
    Isometry3::from_parts(
        Translation3::new(0.0, 0.04 * s(0.17, 0.5), 0.02 * s(0.13, 0.0)),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The target at time t: it slides and rotates on the screen.
pub fn scene(t: f64, visible: bool) -> Scene {
    let s = |f: f64, ph: f64| (TAU * f * t + ph).sin();
    Scene {
        visible,
        centre_m: [0.08 * s(0.13, 0.0), 0.05 * s(0.21, 1.0)],
        roll_rad: 0.6 * s(0.05, 0.7),
        ..Scene::default()
    }
}

/// Where the soft shadow edge is at time t: it sweeps back and forth across the target, m.
pub fn shadow_offset_m(t: f64) -> f64 {
    0.12 * (TAU * 0.04 * t).sin()
}

/// The times of the `samples` poses averaged over an exposure centred on `t` (at least one: `t` itself).
pub fn exposure_times(t: f64, exposure_s: f64, samples: usize) -> Vec<f64> {
    let n = samples.max(1);
    (0..n)
        .map(|j| {
            let f = if n == 1 {
                0.0
            } else {
                j as f64 / (n - 1) as f64 - 0.5
            };
            t + f * exposure_s
        })
        .collect()
}

/// A target corner at `pixel` is well inside a `width` × `height` image (5 px from every edge).
pub fn well_inside(pixel: [f64; 2], width: u32, height: u32) -> bool {
    pixel[0] > 4.0
        && pixel[1] > 4.0
        && pixel[0] < width as f64 - 5.0
        && pixel[1] < height as f64 - 5.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exposure_spans_its_duration_centred_on_the_frame_time() {
        assert_eq!(exposure_times(2.0, 0.5, 3), vec![1.75, 2.0, 2.25]);
        assert_eq!(
            exposure_times(2.0, 0.5, 5),
            vec![1.75, 1.875, 2.0, 2.125, 2.25]
        );
        assert_eq!(
            exposure_times(2.0, 0.5, 1),
            vec![2.0],
            "one sample: no blur"
        );
        assert_eq!(exposure_times(2.0, 0.5, 0), vec![2.0], "at least one pose");
    }

    #[test]
    fn in_view_means_five_pixels_from_every_edge() {
        assert!(well_inside([4.5, 4.5], 320, 240));
        assert!(well_inside([314.9, 234.9], 320, 240));
        assert!(!well_inside([4.0, 100.0], 320, 240));
        assert!(!well_inside([100.0, 4.0], 320, 240));
        assert!(!well_inside([315.0, 100.0], 320, 240));
        assert!(!well_inside([100.0, 235.0], 320, 240));
    }

    #[test]
    fn the_sequence_moves_and_the_shadow_sweeps() {
        assert_eq!(scene(0.0, true).centre_m[0], 0.0);
        assert!(!scene(1.0, false).visible);
        assert_ne!(scene(1.0, true).centre_m, scene(2.0, true).centre_m);
        assert_ne!(camera_pose(0.0), camera_pose(1.0 / FPS));
        assert_eq!(shadow_offset_m(0.0), 0.0);
        // A quarter period of 0.04 Hz: the edge at its far side.
        assert!((shadow_offset_m(6.25) - 0.12).abs() < 1e-12);
    }
}
