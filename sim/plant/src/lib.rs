//! gaze-plant: the simulated robot as pure code. The plant: a head on a neck on a moving platform, two eyes on
//! servo gimbals, an IMU off the eyes, cameras, and the target on a screen; the stimulus that moves it
//! (`stimulus`, from an `experiment` file), and where the target goes and when it is hidden (`target`, from
//! the same file); the camera renderer (`render`, `camera_render`). How one robot
//! differs from its drawings (`unit`: geometry, camera intrinsics, IMU axes, gear backlash and friction) and
//! the jitter of its data paths (`timing`) are drawn from the run's seed. No clock and no IO: the caller
//! advances it, so the lab's offline runner and the live simulator (gaze-sim) step the same model.
//!
//! World frame: origin at the neck pivot at t = 0, x towards the target, z up. Head frame = IMU frame
//! (x forward, y left, z up), rigidly offset from the neck pivot. The head is level at t = 0.

pub mod camera;
pub mod camera_render;
pub mod experiment;
pub mod imu;
pub mod render;
pub mod servo;
pub mod stimulus;
pub mod target;
pub mod timing;
pub mod unit;

use camera::{CameraParams, View};
use experiment::TargetChange;
use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::{
    Intrinsics, JointOrder, Rot, Vec3, look_rotation, rotation_angle, to_wxyz,
};
use gaze_common::msg::{Eye, Truth};
use imu::{ImuParams, ImuTruth};
use serde::Deserialize;
use servo::{Servo, ServoParams};
use stimulus::Stimulus;
use target::TargetPath;
use unit::{Tolerances, Unit};

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;
/// Simulated time 0 on the bus clock (ns), so no stamp is 0.
pub const T0_NS: u64 = 1_000_000_000;

pub fn to_ns(t: f64) -> u64 {
    T0_NS + (t * 1e9).round() as u64
}

pub fn from_ns(t_ns: u64) -> f64 {
    (t_ns as f64 - T0_NS as f64) * 1e-9
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    #[serde(default)]
    pub joint_order: JointOrder,
    pub geometry: Geometry,
    pub servo: ServoParams,
    pub bus: BusParams,
    pub imu: ImuParams,
    pub camera: CameraParams,
    pub tolerances: Tolerances,
}

impl PlantConfig {
    /// The same robot exactly as drawn, with no jitter on its data paths (its noise, delays and servo kept).
    pub fn as_drawn(&self) -> Self {
        let mut p = self.clone();
        p.tolerances = Tolerances::none();
        p.imu.frame_jitter_s = 0.0;
        p.bus.write_jitter_s = 0.0;
        p.camera.stamp_jitter_s = 0.0;
        p
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    /// IMU relative to the neck pivot, head frame, m.
    pub neck_to_imu_m: [f64; 3],
    /// Each eye's centre of rotation relative to the IMU, head frame, m (left, right).
    pub imu_to_eye_m: [[f64; 3]; 2],
    /// The eye gimbals' mechanical stops, ± per joint in gimbal order (yaw, pitch, torsion), degrees.
    pub eye_stops_deg: [f64; 3],
}

impl Geometry {
    /// The eye gimbals' stops, ± per joint, rad.
    pub fn eye_stops_rad(&self) -> [f64; 3] {
        self.eye_stops_deg.map(f64::to_radians)
    }
}

/// The Faulhaber daisy chain: commands go out one joint after another.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusParams {
    pub baud: f64,
    /// From the command's publication to its first byte on the wire (IPC + driver), s.
    pub base_delay_s: f64,
    /// Bytes written per joint per command (`3LA-12345\r3M\r`).
    pub command_bytes: f64,
    /// Bytes per joint to read the position back (`3POS\r` + `-123456\r\n`).
    pub readback_bytes: f64,
    /// A command's write starts up to this much later than `base_delay_s` (uniform), s.
    pub write_jitter_s: f64,
}

impl BusParams {
    fn byte_s(&self) -> f64 {
        10.0 / self.baud
    }
    /// When the `k`-th joint written (0..6) receives its command, after publication, s.
    pub fn command_delay_s(&self, k: usize) -> f64 {
        self.base_delay_s + (k + 1) as f64 * self.command_bytes * self.byte_s()
    }
    /// When the encoders of all six eye joints have been read back, after publication, s.
    pub fn readback_delay_s(&self) -> f64 {
        self.command_delay_s(5) + 6.0 * self.readback_bytes * self.byte_s()
    }
}

impl Validate for PlantConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let g = &self.geometry;
        for (j, v) in g.neck_to_imu_m.iter().enumerate() {
            in_range(&format!("geometry.neck_to_imu_m[{j}]"), *v, -0.5, 0.5)?;
        }
        for (i, e) in g.imu_to_eye_m.iter().enumerate() {
            for (j, v) in e.iter().enumerate() {
                in_range(&format!("geometry.imu_to_eye_m[{i}][{j}]"), *v, -0.5, 0.5)?;
            }
        }
        for (j, v) in g.eye_stops_deg.iter().enumerate() {
            in_range(&format!("geometry.eye_stops_deg[{j}]"), *v, 1.0, 90.0)?;
        }
        self.servo.validate().map_err(|e| e.within("servo"))?;
        let b = &self.bus;
        in_range("bus.baud", b.baud, 1200.0, 1e7)?;
        in_range("bus.base_delay_s", b.base_delay_s, 0.0, 0.1)?;
        in_range("bus.command_bytes", b.command_bytes, 1.0, 100.0)?;
        in_range("bus.readback_bytes", b.readback_bytes, 1.0, 100.0)?;
        in_range("bus.write_jitter_s", b.write_jitter_s, 0.0, 0.01)?;
        self.imu.validate().map_err(|e| e.within("imu"))?;
        self.camera.validate().map_err(|e| e.within("camera"))?;
        self.tolerances
            .validate()
            .map_err(|e| e.within("tolerances"))
    }
}

pub struct Plant {
    cfg: PlantConfig,
    unit: Unit,
    stimulus: Stimulus,
    target: TargetPath,
    /// Each camera's true intrinsics.
    k: [Intrinsics; 2],
    /// Each camera's line of sight in its own frame: the ray through the image centre the tracker aims at
    /// (believed intrinsics' principal point, seen through the true ones). Identity for an exact camera.
    line_of_sight: [Rot; 2],
    servos: [[Servo; 3]; 2],
    t: f64,
    last_pixel: [Option<[f64; 2]>; 2],
    /// Where the target was at the last truth sample: a step of the target is no slip of the image.
    last_truth_target: Vec3,
    last_truth_t: f64,
    truth_seq: u64,
    /// Live simulation: the emulated Faulhaber drives move the eyes, not `servos`.
    driven_eyes: Option<[[f64; 3]; 2]>,
}

/// The eyes' midpoint at rest as drawn (world frame): where the target's distance and directions are seen
/// from.
pub fn rest_midpoint(cfg: &PlantConfig) -> Vec3 {
    let neck = Vec3::from(cfg.geometry.neck_to_imu_m);
    let eye = |e: usize| neck + Vec3::from(cfg.geometry.imu_to_eye_m[e]);
    (eye(0) + eye(1)) / 2.0
}

/// The target, `target_distance_m` ahead of the eyes' midpoint at rest (world frame).
pub fn target_position(cfg: &PlantConfig, target_distance_m: f64) -> Vec3 {
    rest_midpoint(cfg) + Vec3::new(target_distance_m, 0.0, 0.0)
}

/// Each eye's true centre relative to the IMU: the drawing plus the unit's error, head frame, m.
fn true_eye_offset(cfg: &PlantConfig, unit: &Unit, e: usize) -> Vec3 {
    Vec3::from(cfg.geometry.imu_to_eye_m[e]) + Vec3::from(unit.eye_offset_error_m[e])
}

impl Plant {
    /// A robot exactly as drawn; the eyes start on the target, `target_distance_m` ahead of their midpoint.
    pub fn new(cfg: PlantConfig, stimulus: Stimulus, target_distance_m: f64) -> Self {
        Self::with_unit(cfg, Unit::exact(), stimulus, target_distance_m)
    }

    /// The robot `unit` (its true geometry, cameras and gears); the target where the drawing puts it.
    pub fn with_unit(
        cfg: PlantConfig,
        unit: Unit,
        stimulus: Stimulus,
        target_distance_m: f64,
    ) -> Self {
        let neck = Vec3::from(cfg.geometry.neck_to_imu_m);
        let target = target_position(&cfg, target_distance_m);
        let believed = cfg.camera.intrinsics();
        let k = [0, 1].map(|e| unit.cameras[e].apply(&believed));
        let line_of_sight =
            k.map(|k| look_rotation(&k.pixel_to_direction([believed.cx, believed.cy])));
        let servos = [0, 1].map(|e| {
            let eye = neck + true_eye_offset(&cfg, &unit, e);
            let aim = look_rotation(&(target - eye)) * line_of_sight[e].inverse();
            let q = cfg.joint_order.decompose(&aim).angles;
            let stops = cfg.geometry.eye_stops_rad();
            std::array::from_fn(|j| {
                Servo::new(cfg.servo, q[j])
                    .with_gear(unit.joints[e][j])
                    .with_stops(stops[j])
            })
        });
        Self {
            k,
            line_of_sight,
            cfg,
            unit,
            stimulus,
            target: TargetPath::still(target),
            servos,
            t: 0.0,
            last_pixel: [None; 2],
            last_truth_target: target,
            last_truth_t: 0.0,
            truth_seq: 0,
            driven_eyes: None,
        }
    }

    /// The target moves and hides as `changes` say (an experiment's `target_change`, validated: in time
    /// order), from where it starts.
    pub fn with_target_changes(mut self, changes: &[TargetChange]) -> Self {
        self.target = TargetPath::new(rest_midpoint(&self.cfg), self.target.start(), changes);
        self
    }

    /// Hands the eyes to an outside actuator (the live simulator's emulated drives): from now on the true
    /// gimbal angles are the ones given here, and the plant's own servos are not used.
    pub fn drive_eyes(&mut self, eye_in_head: [[f64; 3]; 2]) {
        self.driven_eyes = Some(eye_in_head);
    }

    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    pub fn unit(&self) -> &Unit {
        &self.unit
    }

    pub fn time(&self) -> f64 {
        self.t
    }

    /// Where the target is now.
    pub fn target(&self) -> Vec3 {
        self.target.at(self.t).position
    }

    /// Whether the cameras can see the target now (a change may hide it).
    pub fn target_visible(&self) -> bool {
        self.target.at(self.t).visible
    }

    /// The stimulus (neck angles, platform position) at `t`.
    pub fn motion(&self, t: f64) -> stimulus::Motion {
        self.stimulus.at(t)
    }

    /// Head orientation (world ← head) and IMU position at `t`.
    pub fn head_pose(&self, t: f64) -> (Rot, Vec3) {
        let m = self.motion(t);
        let [roll, pitch, yaw] = m.neck_rpy;
        let r = JointOrder::Zyx.compose([yaw, pitch, roll]);
        (
            r,
            Vec3::from(m.platform) + r * Vec3::from(self.cfg.geometry.neck_to_imu_m),
        )
    }

    fn eye_position(&self, head: &(Rot, Vec3), e: usize) -> Vec3 {
        head.1 + head.0 * true_eye_offset(&self.cfg, &self.unit, e)
    }

    /// The true motion of the IMU over `[t_end − period, t_end]`.
    pub fn imu_truth(&self, t_end: f64, period: f64) -> ImuTruth {
        let (r0, _) = self.head_pose(t_end - period);
        let (r1, _) = self.head_pose(t_end);
        let mean_rate = (r0.inverse() * r1).scaled_axis() / period;
        // Mean acceleration = Δvelocity / period; velocities by central differences of the position.
        let h = 1e-4;
        let vel = |t: f64| (self.head_pose(t + h).1 - self.head_pose(t - h).1) / (2.0 * h);
        let acc = (vel(t_end) - vel(t_end - period)) / period;
        let (rm, _) = self.head_pose(t_end - period / 2.0);
        ImuTruth {
            mean_rate,
            mean_specific_force: rm.inverse() * (acc + Vec3::new(0.0, 0.0, G)),
            orientation: r1,
        }
    }

    /// Advances the servos to `t` (never backwards).
    pub fn advance_to(&mut self, t: f64) {
        let dt = t - self.t;
        if dt > 0.0 {
            for s in self.servos.iter_mut().flatten() {
                s.advance(dt);
            }
            self.t = t;
        }
    }

    pub fn set_joint_target(&mut self, eye: usize, joint: usize, rad: f64) {
        self.servos[eye][joint].set_target(rad);
    }

    /// True gimbal angles of an eye.
    pub fn eye_in_head(&self, eye: usize) -> [f64; 3] {
        match self.driven_eyes {
            Some(angles) => angles[eye],
            None => std::array::from_fn(|j| self.servos[eye][j].position()),
        }
    }

    /// Encoder angles of an eye (quantized).
    pub fn encoder_angles(&self, eye: usize) -> [f64; 3] {
        std::array::from_fn(|j| self.servos[eye][j].encoder_angle())
    }

    pub fn servo_targets(&self, eye: usize) -> [f64; 3] {
        std::array::from_fn(|j| self.servos[eye][j].target())
    }

    fn camera(&self, head: &(Rot, Vec3), e: usize) -> (Rot, Vec3) {
        self.camera_at(head, e, self.eye_in_head(e))
    }

    fn camera_at(&self, head: &(Rot, Vec3), e: usize, eye_in_head: [f64; 3]) -> (Rot, Vec3) {
        (
            head.0 * self.cfg.joint_order.compose(eye_in_head),
            self.eye_position(head, e),
        )
    }

    /// True gimbal rates of an eye, rad/s (zero when the live simulator's drives move the eyes).
    fn eye_rates(&self, e: usize) -> [f64; 3] {
        match self.driven_eyes {
            Some(_) => [0.0; 3],
            None => std::array::from_fn(|j| self.servos[e][j].output_velocity()),
        }
    }

    /// What camera `eye` sees now (at the plant's time), its frame stamped `t_ns`.
    pub fn view(&self, eye: Eye, t_ns: u64, frame_seq: u64) -> View {
        let e = eye.index();
        let head = self.head_pose(self.t);
        let (camera, position) = self.camera(&head, e);
        // The camera's motion now, by central differences: the head's from the stimulus, the eye's from its joints.
        let h = 1e-4;
        let (q, dq) = (self.eye_in_head(e), self.eye_rates(e));
        let at = |s: f64| {
            let head = self.head_pose(self.t + s);
            self.camera_at(&head, e, std::array::from_fn(|j| q[j] + dq[j] * s))
        };
        let (before, after) = (at(-h), at(h));
        let target = self.target.at(self.t);
        View {
            eye,
            camera,
            position,
            target: target.position,
            target_visible: target.visible,
            t_ns,
            frame_seq,
            intrinsics: self.k[e],
            angular_velocity: (after.0 * before.0.inverse()).scaled_axis() / (2.0 * h),
            velocity: (after.1 - before.1) / (2.0 * h),
        }
    }

    /// The truth now: poses, gaze error of each eye and retinal slip since the last call.
    pub fn truth(&mut self) -> Truth {
        let head = self.head_pose(self.t);
        let o = self.cfg.joint_order;
        let target = self.target();
        let mut tr = Truth {
            seq: self.truth_seq,
            t_ns: to_ns(self.t),
            sim_time_s: self.t,
            head_quat: to_wxyz(&head.0),
            head_pos: head.1.into(),
            target_pos: target.into(),
            ..Truth::default()
        };
        if target != self.last_truth_target {
            self.last_pixel = [None; 2];
            self.last_truth_target = target;
        }
        let ypr = JointOrder::Zyx.decompose(&head.0).angles;
        tr.head_rpy = [ypr[2], ypr[1], ypr[0]];
        let dt = self.t - self.last_truth_t;
        for e in 0..2 {
            let (cam, pos) = self.camera(&head, e);
            let reference = look_rotation(&(target - pos));
            let err = reference.inverse() * cam * self.line_of_sight[e];
            tr.eye_quat[e] = to_wxyz(&cam);
            tr.eye_in_head[e] = self.eye_in_head(e);
            tr.gaze_error[e] = rotation_angle(&err);
            tr.gaze_error_ypr[e] = o.decompose(&err).angles;
            let px = self.k[e].direction_to_pixel(&(cam.inverse() * (target - pos)));
            tr.retinal_slip_px_s[e] = match (px, self.last_pixel[e]) {
                (Some(a), Some(b)) if dt > 0.0 => ((a[0] - b[0]).hypot(a[1] - b[1])) / dt,
                _ => 0.0,
            };
            self.last_pixel[e] = px;
        }
        self.last_truth_t = self.t;
        self.truth_seq += 1;
        tr
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stimulus::{Channel, Component};

    fn config() -> PlantConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/plant.toml"
        ))
        .unwrap();
        gaze_common::config::parse(&text, std::path::Path::new("config/plant.toml")).unwrap()
    }

    #[test]
    fn imu_sees_the_rate_gravity_and_the_acceleration_of_its_own_point() {
        let f = 0.5;
        let w = std::f64::consts::TAU * f;
        let lateral = Plant::new(
            config(),
            Stimulus::new(
                &[Component::sine(Channel::Lateral, 0.1)],
                f,
                1.0,
                0.0,
                0.0,
                100.0,
            ),
            1.0,
        );
        // y = 0.1 sin ωt: the mean acceleration over a short period is −0.1 ω² sin ωt.
        let t = 10.3;
        let tr = lateral.imu_truth(t, 1e-3);
        assert!(
            (tr.mean_specific_force.y + 0.1 * w * w * (w * (t - 5e-4)).sin()).abs() < 1e-4,
            "{tr:?}"
        );
        assert!((tr.mean_specific_force.z - G).abs() < 1e-6);
        assert!(tr.mean_rate.norm() < 1e-12);

        let roll = Plant::new(
            config(),
            Stimulus::new(
                &[Component::sine(Channel::Roll, 10.0)],
                f,
                1.0,
                0.0,
                0.0,
                100.0,
            ),
            1.0,
        );
        let tr = roll.imu_truth(t, 1e-3);
        let rate = 10f64.to_radians() * w * (w * (t - 5e-4)).cos();
        assert!((tr.mean_rate.x - rate).abs() < 1e-5, "{tr:?}");
        // The IMU sits 10 cm above the roll pivot: it swings sideways, tangentially.
        let angle_acc = -10f64.to_radians() * w * w * (w * t).sin();
        let (r, _) = roll.head_pose(t);
        let gravity_y = (r.inverse() * Vec3::new(0.0, 0.0, G)).y;
        assert!(
            (tr.mean_specific_force.y - gravity_y + 0.10 * angle_acc).abs() < 2e-3,
            "{tr:?}"
        );
    }

    #[test]
    fn a_unit_off_its_drawing_starts_with_its_line_of_sight_on_the_target() {
        use camera::{ObservationModel, Vision};
        use rand::SeedableRng;
        let still = || Stimulus::new(&[], 1.0, 1.0, 0.0, 0.0, 10.0);
        let mut unit = Unit::exact();
        unit.eye_offset_error_m[0] = [0.0, 0.01, 0.0]; // the left eye 1 cm further left than drawn
        unit.cameras[0].principal_point_px = [4.0, 0.0]; // its principal point 4 px right of the believed
        let exact = Plant::new(config(), still(), 1.0);
        let mut p = Plant::with_unit(config(), unit, still(), 1.0);
        assert!(p.truth().gaze_error[0] < 1e-9);
        // From 1 cm further left the target is atan(0.01/1) further right; the believed image centre is
        // atan(4/fx) left of the true optical axis: the eye turns right by both.
        let fx = config().camera.intrinsics().fx;
        let turn = p.eye_in_head(0)[0] - exact.eye_in_head(0)[0];
        let want = -(0.01f64.atan() + (4.0 / fx).atan());
        assert!((turn - want).abs() < 2e-4, "{turn} vs {want}");
        // And the camera sees the target at the believed image centre.
        let mut cam = config().camera;
        (cam.pixel_noise_px, cam.pixel_quantum_px, cam.roll_noise_deg) = (0.0, 0.0, 0.0);
        let mut vision = ObservationModel::new(cam, rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let obs = vision.observe(&p.view(Eye::Left, 0, 0)).unwrap();
        assert!(
            obs.direction[0].abs() < 1e-9 && obs.direction[1].abs() < 1e-9,
            "{obs:?}"
        );
    }

    #[test]
    fn a_view_moves_with_the_head_when_the_eyes_are_held() {
        let f = 0.5;
        let mut p = Plant::new(
            config(),
            Stimulus::new(
                &[Component::sine(Channel::Roll, 10.0)],
                f,
                1.0,
                0.0,
                0.0,
                100.0,
            ),
            1.0,
        );
        let held = [p.eye_in_head(0), p.eye_in_head(1)];
        p.drive_eyes(held);
        p.advance_to(10.3);
        let v = p.view(Eye::Left, 0, 0);
        let w = std::f64::consts::TAU * f;
        let roll_rate = 10f64.to_radians() * w * (w * 10.3).cos();
        // World-frame rate of a head rolling about its own x, which at this roll is still nearly world x.
        let (head, _) = p.head_pose(10.3);
        assert!(
            (v.angular_velocity - head * Vec3::new(roll_rate, 0.0, 0.0)).norm() < 1e-6,
            "{v:?}"
        );
        assert!(
            v.velocity.norm() > 0.0,
            "the eye, off the roll axis, swings"
        );
    }

    /// A target that steps nearer mid-run: truth, views and the error are of where it is now; the eyes that
    /// stay put are off by the vergence the step asks for, and the step itself is no retinal slip.
    #[test]
    fn a_target_change_moves_what_the_truth_and_the_cameras_see() {
        use experiment::TargetChange;
        let change = |at_s, distance_m, hidden_s| TargetChange {
            at_s,
            distance_m,
            yaw_deg: None,
            pitch_deg: None,
            hidden_s,
        };
        let mut p = Plant::new(config(), Stimulus::new(&[], 1.0, 1.0, 0.0, 0.0, 10.0), 1.0)
            .with_target_changes(&[change(1.0, Some(0.5), None), change(2.0, None, Some(0.5))]);
        let far = p.target();
        p.advance_to(0.995);
        let before = p.truth();
        assert!(before.gaze_error.iter().all(|e| *e < 1e-12));
        p.advance_to(1.0);
        let after = p.truth();
        let mid = rest_midpoint(&config());
        assert!((p.target() - (mid + Vec3::new(0.5, 0.0, 0.0))).norm() < 1e-12);
        assert_eq!(after.target_pos, <[f64; 3]>::from(p.target()));
        assert_ne!(p.target(), far);
        // Each eye 3.5 cm off the midline now converges on 0.5 m instead of 1 m: atan(0.035/0.5) − atan(0.035/1).
        let want = 0.07f64.atan() - 0.035f64.atan();
        for e in 0..2 {
            assert!((after.gaze_error[e] - want).abs() < 1e-3, "{after:?}");
            assert_eq!(after.retinal_slip_px_s[e], 0.0, "a step is not slip");
        }
        assert!(p.view(Eye::Left, 0, 0).target_visible);
        p.advance_to(2.2);
        assert!(!p.target_visible() && !p.view(Eye::Right, 0, 0).target_visible);
        p.advance_to(2.5);
        assert!(p.target_visible());
    }

    #[test]
    fn eyes_start_on_the_target_and_the_error_is_the_rotation_off_it() {
        let mut p = Plant::new(config(), Stimulus::new(&[], 1.0, 1.0, 0.0, 0.0, 10.0), 1.0);
        let t0 = p.truth();
        assert!(t0.gaze_error.iter().all(|e| *e < 1e-12), "{t0:?}");
        // Turn the left eye's yaw joint by 1°: that eye's error is 1°, all in yaw.
        p.set_joint_target(0, 0, p.eye_in_head(0)[0] + 1f64.to_radians());
        p.advance_to(2.0);
        let t1 = p.truth();
        assert!((t1.gaze_error[0].to_degrees() - 1.0).abs() < 1e-3, "{t1:?}");
        assert!((t1.gaze_error_ypr[0][0].to_degrees() - 1.0).abs() < 1e-3);
        assert!(t1.gaze_error[1] < 1e-12);
    }
}
