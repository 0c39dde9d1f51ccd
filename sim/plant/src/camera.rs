//! What the cameras report: the `Vision` trait stands between the true poses and the controller, so a renderer
//! and a real tracker can replace the observation model without touching the runner. A view carries the
//! camera's true intrinsics; the tracker turns pixels into directions with the believed ones
//! (`CameraParams::intrinsics`, config/tracker.toml's), so a camera's calibration error reaches the law.

use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::{Intrinsics, JointOrder, Rot, Vec3, look_rotation};
use gaze_common::msg::{Eye, TargetObs};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    pub hfov_deg: f64,
    /// Exposure time, s; `TargetObs::t_ns` is its middle.
    pub exposure_s: f64,
    /// From the end of the exposure to the observation reaching the fusion (readout, USB, tracker), s.
    pub processing_delay_s: f64,
    /// First exposure middle after the start, s (cameras are not synchronised with the IMU).
    pub first_frame_s: f64,
    pub pixel_noise_px: f64,
    /// The tracker reports positions on this grid, px (1 = whole pixels).
    pub pixel_quantum_px: f64,
    pub roll_noise_deg: f64,
    /// A frame's stamp − its exposure's true middle: normal, this σ, s.
    pub stamp_jitter_s: f64,
    /// Rendered frames average the camera's poses over the exposure.
    pub motion_blur: bool,
}

impl Validate for CameraParams {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("fps", self.fps, 0.5, 240.0)?;
        in_range("width", self.width as f64, 16.0, 8192.0)?;
        in_range("height", self.height as f64, 16.0, 8192.0)?;
        in_range("hfov_deg", self.hfov_deg, 5.0, 170.0)?;
        in_range("exposure_s", self.exposure_s, 0.0, 0.5)?;
        in_range("processing_delay_s", self.processing_delay_s, 0.0, 1.0)?;
        in_range("first_frame_s", self.first_frame_s, 0.0, 10.0)?;
        in_range("pixel_noise_px", self.pixel_noise_px, 0.0, 20.0)?;
        in_range("pixel_quantum_px", self.pixel_quantum_px, 0.0, 10.0)?;
        in_range("roll_noise_deg", self.roll_noise_deg, 0.0, 20.0)?;
        in_range("stamp_jitter_s", self.stamp_jitter_s, 0.0, 0.05)
    }
}

impl CameraParams {
    /// The intrinsics the tracker believes: the ideal pinhole of `hfov_deg`.
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics::from_hfov(self.width, self.height, self.hfov_deg.to_radians())
    }
}

/// One camera's view at the middle of an exposure: its true orientation, position, motion and intrinsics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub eye: Eye,
    pub camera: Rot,
    pub position: Vec3,
    pub target: Vec3,
    /// False while the experiment hides the target: no camera finds it.
    pub target_visible: bool,
    /// The frame's stamp (the exposure's middle, as the camera reports it).
    pub t_ns: u64,
    pub frame_seq: u64,
    /// The camera's true intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's angular velocity, world frame, rad/s.
    pub angular_velocity: Vec3,
    /// The camera's velocity, world frame, m/s.
    pub velocity: Vec3,
}

/// Anything that turns a view into what a tracker would publish (`None`: no observation at all).
pub trait Vision {
    fn observe(&mut self, view: &View) -> Option<TargetObs>;
}

/// The camera + tracker as a measurement model: pinhole projection through the camera's true intrinsics,
/// pixel noise and quantization, back to a direction through the believed ones, a noisy roll of the triangle;
/// `found = false` when the target leaves the image or is hidden.
pub struct ObservationModel {
    p: CameraParams,
    k: Intrinsics,
    rng: ChaCha8Rng,
    seq: u64,
}

impl ObservationModel {
    pub fn new(p: CameraParams, rng: ChaCha8Rng) -> Self {
        Self {
            k: p.intrinsics(),
            p,
            rng,
            seq: 0,
        }
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }
}

/// The target's direction (yaw, pitch) and image roll in a camera: R_pix = Rz·Ry·Rx of these is the rotation
/// from the camera to the orientation that would see the target centred and upright.
pub fn target_in_camera(view: &View) -> [f64; 3] {
    let reference = look_rotation(&(view.target - view.position));
    JointOrder::Zyx
        .decompose(&(view.camera.inverse() * reference))
        .angles
}

impl Vision for ObservationModel {
    fn observe(&mut self, view: &View) -> Option<TargetObs> {
        // Draw every frame's noise whether or not the target is seen: the stream stays aligned across runs.
        let noise = [self.normal(), self.normal(), self.normal()];
        self.seq += 1;
        let d = view.camera.inverse() * (view.target - view.position);
        let mut obs = TargetObs {
            seq: self.seq,
            t_ns: view.t_ns,
            frame_seq: view.frame_seq,
            camera: view.eye as u32,
            ..TargetObs::default()
        };
        if !view.target_visible {
            return Some(obs);
        }
        let Some(px) = view.intrinsics.direction_to_pixel(&d) else {
            return Some(obs);
        };
        let q = self.p.pixel_quantum_px;
        let px: [f64; 2] = std::array::from_fn(|i| {
            let v = px[i] + self.p.pixel_noise_px * noise[i];
            if q > 0.0 { (v / q).round() * q } else { v }
        });
        if px[0] < 0.0
            || px[1] < 0.0
            || px[0] > self.k.width as f64 - 1.0
            || px[1] > self.k.height as f64 - 1.0
        {
            return Some(obs);
        }
        let dir = self.k.pixel_to_direction(px);
        let (yaw, pitch) = gaze_common::geometry::yaw_pitch(&dir);
        let roll = target_in_camera(view)[2] + self.p.roll_noise_deg.to_radians() * noise[2];
        obs.found = true;
        obs.has_roll = true;
        obs.pixel = px;
        obs.direction = [yaw, pitch, roll];
        obs.confidence = 1.0;
        Some(obs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::{rx, rz};
    use rand::SeedableRng;

    fn params(noise: f64, quantum: f64) -> CameraParams {
        CameraParams {
            fps: 15.0,
            width: 320,
            height: 240,
            hfov_deg: 45.0,
            exposure_s: 0.01,
            processing_delay_s: 0.06,
            first_frame_s: 0.0,
            pixel_noise_px: noise,
            pixel_quantum_px: quantum,
            roll_noise_deg: 0.0,
            stamp_jitter_s: 0.0,
            motion_blur: false,
        }
    }

    fn view(camera: Rot) -> View {
        View {
            eye: Eye::Left,
            camera,
            position: Vec3::zeros(),
            target: Vec3::new(1.0, 0.0, 0.0),
            target_visible: true,
            t_ns: 5,
            frame_seq: 1,
            intrinsics: params(0.0, 0.0).intrinsics(),
            angular_velocity: Vec3::zeros(),
            velocity: Vec3::zeros(),
        }
    }

    #[test]
    fn noiseless_observation_is_the_true_direction_and_roll() {
        let mut m = ObservationModel::new(params(0.0, 0.0), ChaCha8Rng::seed_from_u64(1));
        // Camera turned 2° left and rolled 3°: the target appears 2° to the right, rolled −3°.
        let o = m.observe(&view(rz(0.035) * rx(0.05))).unwrap();
        assert!(o.found);
        let truth = target_in_camera(&view(rz(0.035) * rx(0.05)));
        for i in 0..3 {
            assert!(
                (o.direction[i] - truth[i]).abs() < 1e-9,
                "{:?} {:?}",
                o.direction,
                truth
            );
        }
        assert!(o.direction[0] < 0.0 && (o.direction[2] + 0.05).abs() < 1e-3);
        assert_eq!(o.t_ns, 5);
    }

    #[test]
    fn pixel_noise_and_quantization_have_their_statistics() {
        let mut m = ObservationModel::new(params(0.5, 1.0), ChaCha8Rng::seed_from_u64(2));
        let k = params(0.0, 0.0).intrinsics();
        let n = 5000;
        let (mut sum, mut sq) = (0.0, 0.0);
        for _ in 0..n {
            let o = m.observe(&view(rz(0.01))).unwrap();
            assert_eq!(o.pixel[0].fract(), 0.0, "whole pixels");
            let e = o.pixel[0]
                - k.direction_to_pixel(&(rz(0.01).inverse() * Vec3::x()))
                    .unwrap()[0];
            sum += e;
            sq += e * e;
        }
        let sd = (sq / n as f64 - (sum / n as f64).powi(2)).sqrt();
        // √(0.5² + 1/12) = 0.577 px.
        assert!((sd - 0.577).abs() < 0.05, "σ {sd}");
    }

    #[test]
    fn a_camera_off_its_believed_intrinsics_reports_the_direction_the_tracker_computes() {
        use crate::unit::CameraError;
        let mut m = ObservationModel::new(params(0.0, 0.0), ChaCha8Rng::seed_from_u64(1));
        let believed = params(0.0, 0.0).intrinsics();
        let mut v = view(Rot::identity());
        // The principal point 3 px to the right: a target on the optical axis is seen 3 believed px right.
        v.intrinsics = CameraError {
            focal: 0.0,
            principal_point_px: [3.0, 0.0],
        }
        .apply(&believed);
        let o = m.observe(&v).unwrap();
        assert!(
            (o.direction[0] + (3.0 / believed.fx).atan()).abs() < 1e-9,
            "{o:?}"
        );
        // A focal length 5 % long: a target 2° off the axis is seen 5 % further off.
        v.intrinsics = CameraError {
            focal: 0.05,
            principal_point_px: [0.0; 2],
        }
        .apply(&believed);
        let a = 2f64.to_radians();
        let o = m.observe(&view_of(v, rz(a))).unwrap();
        assert!(
            ((-o.direction[0]).tan() / a.tan() - 1.05).abs() < 1e-9,
            "{o:?}"
        );
    }

    /// `v` with the camera turned to `camera`.
    fn view_of(v: View, camera: Rot) -> View {
        View { camera, ..v }
    }

    #[test]
    fn target_behind_or_outside_is_not_found() {
        let mut m = ObservationModel::new(params(0.0, 0.0), ChaCha8Rng::seed_from_u64(3));
        assert!(!m.observe(&view(rz(1.0))).unwrap().found);
        assert!(!m.observe(&view(rz(3.0))).unwrap().found);
    }

    /// A hidden target in the middle of the image is not found, and hiding it does not shift the noise of
    /// the frames after it.
    #[test]
    fn a_hidden_target_is_not_found_and_the_noise_stream_goes_on() {
        let mut hidden = ObservationModel::new(params(0.5, 0.0), ChaCha8Rng::seed_from_u64(4));
        let mut seen = ObservationModel::new(params(0.5, 0.0), ChaCha8Rng::seed_from_u64(4));
        let v = view(Rot::identity());
        let o = hidden
            .observe(&View {
                target_visible: false,
                ..v
            })
            .unwrap();
        assert!(!o.found && o.t_ns == 5, "{o:?}");
        seen.observe(&v).unwrap();
        assert_eq!(hidden.observe(&v), seen.observe(&v));
    }
}
