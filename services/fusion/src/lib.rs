//! gaze-fusion: the reflexes that hold the eyes on the target. This library is the control law, pure: no IO,
//! no clock. The live service and the offline runner feed it the same messages and publish what it returns.
//!
//! Schemes (`Scheme`): `off` (eyes fixed in the head), `okr` (vision alone), `vor` (aVOR + lVOR, no vision),
//! `paper` (Labutov et al. 2008 as written, `paper.rs`) and `best` (our estimator, `best.rs`). The service decides
//! from deadlines whether the IMU and vision are alive (`set_inputs`); the law degrades accordingly.

pub mod aim;
pub mod best;
pub mod config;
pub mod encoders;
pub mod paper;

pub use config::FusionConfig;

use best::{Best, ImuStep};
use encoders::EncoderHistory;
use gaze_common::geometry::{JointOrder, Rot, Vec3, from_wxyz};
use gaze_common::msg::{EyeAngles, EyeCommand, ImuSample, Mode, TargetObs, imu_flags};
use paper::{Okr, Paper};

/// Which law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheme {
    Off,
    Okr,
    Vor,
    Paper,
    Best,
}

impl Scheme {
    pub const ALL: [Scheme; 5] = [
        Scheme::Off,
        Scheme::Okr,
        Scheme::Vor,
        Scheme::Paper,
        Scheme::Best,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scheme::Off => "off",
            Scheme::Okr => "okr",
            Scheme::Vor => "vor",
            Scheme::Paper => "paper",
            Scheme::Best => "best",
        }
    }
}

impl std::fmt::Display for Scheme {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unknown scheme `{0}`: expected one of off, okr, vor, paper, best")]
pub struct UnknownScheme(String);

impl std::str::FromStr for Scheme {
    type Err = UnknownScheme;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Scheme::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownScheme(s.to_string()))
    }
}

/// Counters a service reports in its heartbeat.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FusionCounters {
    pub imu_rejected: u64,
    pub observations_rejected: u64,
    pub observations_stale: u64,
    pub commands_held_invalid: u64,
}

/// IMU frames lost on the line that are bridged at the current rate (0.25 s at 60 Hz); a longer outage is
/// not integrated.
const MAX_BRIDGE_PERIODS: u32 = 15;

pub struct Fusion {
    scheme: Scheme,
    order: JointOrder,
    nominal_dt: f64,
    latency_s: f64,
    limits: [f64; 3],
    imu_ok: bool,
    vision_ok: bool,
    best: Best,
    paper: Paper,
    okr: Okr,
    encoders: EncoderHistory,
    /// The eyes' pose at start (looking at the target), where `off` keeps them.
    home: [[f64; 3]; 2],
    last: [[f64; 3]; 2],
    /// Arrival time and sensor counter of the last IMU sample.
    last_imu: Option<(u64, u32)>,
    seq: u64,
    counters: FusionCounters,
}

impl Fusion {
    pub fn new(cfg: &FusionConfig, scheme: Scheme) -> Self {
        let okr = Okr::new(cfg);
        let home = okr.command();
        let mut best = Best::new(cfg);
        best.set_vision(scheme == Scheme::Best);
        Self {
            scheme,
            order: cfg.joint_order,
            nominal_dt: cfg.imu_period_s,
            latency_s: cfg.imu_latency_s,
            limits: cfg.limits_rad(),
            imu_ok: true,
            vision_ok: true,
            best,
            paper: Paper::new(cfg),
            okr,
            encoders: EncoderHistory::default(),
            home,
            last: home,
            last_imu: None,
            seq: 0,
            counters: FusionCounters::default(),
        }
    }

    pub fn scheme(&self) -> Scheme {
        self.scheme
    }

    pub fn counters(&self) -> FusionCounters {
        FusionCounters {
            observations_stale: self.best.stale_observations,
            ..self.counters
        }
    }

    /// The gyro bias `best` has estimated, rad/s (head frame).
    pub fn gyro_bias(&self) -> [f64; 3] {
        self.best.gyro_bias().into()
    }

    pub fn set_inputs(&mut self, imu_ok: bool, vision_ok: bool) {
        self.imu_ok = imu_ok;
        self.vision_ok = vision_ok;
        self.best
            .set_vision(vision_ok && self.scheme == Scheme::Best);
    }

    pub fn mode(&self) -> Mode {
        let (imu, vision) = match self.scheme {
            Scheme::Off => (false, false),
            Scheme::Okr => (false, self.vision_ok),
            Scheme::Vor => (self.imu_ok, false),
            Scheme::Paper | Scheme::Best => (self.imu_ok, self.vision_ok),
        };
        match (imu, vision) {
            (true, true) => Mode::Full,
            (true, false) => Mode::VorOnly,
            (false, true) => Mode::OkrOnly,
            (false, false) => Mode::Hold,
        }
    }

    /// Every IMU sample: propagate the inertial laws and command the eyes.
    pub fn step_imu(&mut self, imu: &ImuSample) -> EyeCommand {
        let finite = imu.gyr.iter().chain(&imu.acc).all(|v| v.is_finite());
        if !finite {
            self.counters.imu_rejected += 1;
            return self.hold_or_okr(imu.t_ns, imu.seq);
        }
        let dt = match self.last_imu {
            Some((t0, c0)) if imu.t_ns > t0 => {
                // The sensor's own clock first: counter periods are immune to transport jitter, and a frame lost
                // on the line (counter jump) is bridged at the current rate. A stream without a counter, or a
                // restart, falls back to arrival times.
                let periods = imu.sensor_counter.wrapping_sub(c0) & 0xffff;
                if (1..=MAX_BRIDGE_PERIODS).contains(&periods) {
                    f64::from(periods) * self.nominal_dt
                } else {
                    let dt = (imu.t_ns - t0) as f64 * 1e-9;
                    // After an outage the motion in between is unknown: integrate one nominal period only.
                    if dt > 4.0 * self.nominal_dt {
                        self.nominal_dt
                    } else {
                        dt
                    }
                }
            }
            Some(_) => {
                self.counters.imu_rejected += 1;
                return self.hold_or_okr(imu.t_ns, imu.seq);
            }
            None => self.nominal_dt,
        };
        self.last_imu = Some((imu.t_ns, imu.sensor_counter));
        let step = ImuStep {
            t: imu.t_ns as f64 * 1e-9 - self.latency_s,
            dt,
            gyr: Vec3::from(imu.gyr),
            acc: Vec3::from(imu.acc),
        };
        let orientation = (imu.flags & imu_flags::HAS_ORIENTATION != 0
            && imu.quat.iter().all(|v| v.is_finite()))
        .then(|| from_wxyz(imu.quat));
        // Every law that may be asked for keeps its state current, so a mode change is seamless.
        let inertial = match self.scheme {
            Scheme::Best | Scheme::Vor => Some(self.best.step(&step)),
            Scheme::Paper => Some(self.paper.step(&step, orientation.as_ref())),
            Scheme::Off | Scheme::Okr => None,
        };
        match (self.mode(), inertial) {
            (Mode::Full | Mode::VorOnly, Some(angles)) => self.emit(angles, imu.t_ns, imu.seq, dt),
            _ => self.hold_or_okr(imu.t_ns, imu.seq),
        }
    }

    /// The service's timer when no IMU sample came: OKR alone, or hold.
    pub fn step_without_imu(&mut self, t_ns: u64) -> EyeCommand {
        self.hold_or_okr(t_ns, 0)
    }

    fn hold_or_okr(&mut self, t_ns: u64, imu_seq: u64) -> EyeCommand {
        let angles = match (self.scheme, self.mode()) {
            (_, Mode::OkrOnly) => self.okr.command(),
            (Scheme::Off, _) => self.home,
            _ => self.last,
        };
        self.emit(angles, t_ns, imu_seq, self.nominal_dt)
    }

    /// A tracker's observation, stamped at its frame's exposure.
    pub fn observe(&mut self, obs: &TargetObs) {
        let finite = obs.direction.iter().all(|v| v.is_finite()) && obs.depth_m.is_finite();
        let Some(eye) = obs
            .found
            .then(|| gaze_common::msg::Eye::from_u32(obs.camera))
            .flatten()
        else {
            self.counters.observations_rejected += 1;
            return;
        };
        if !finite {
            self.counters.observations_rejected += 1;
            return;
        }
        let e = eye.index();
        let osm = self.encoders.at(e, obs.t_ns).unwrap_or(self.last[e]);
        let [yaw, pitch, roll] = obs.direction;
        let roll = if obs.has_roll { roll } else { 0.0 };
        let measured: Rot = self.order.compose(osm) * JointOrder::Zyx.compose([yaw, pitch, roll]);
        let depth = (obs.depth_m > 0.0).then_some(obs.depth_m);
        self.okr.observe(e, &measured);
        match self.scheme {
            Scheme::Paper => self.paper.observe(e, &measured, depth),
            Scheme::Best => {
                self.best
                    .observe(e, obs.t_ns as f64 * 1e-9, &measured, obs.has_roll, depth)
            }
            _ => {}
        }
    }

    /// Encoder feedback from the motor service.
    pub fn motor_state(&mut self, st: &gaze_common::msg::MotorState) {
        self.encoders.push(st);
    }

    fn emit(&mut self, angles: [[f64; 3]; 2], t_ns: u64, imu_seq: u64, dt: f64) -> EyeCommand {
        let mut out = [[0.0; 3]; 2];
        let mut valid = true;
        for e in 0..2 {
            for j in 0..3 {
                let a = angles[e][j];
                valid &= a.is_finite();
                out[e][j] = a.clamp(-self.limits[j], self.limits[j]);
            }
        }
        if !valid {
            self.counters.commands_held_invalid += 1;
            out = self.last;
        }
        let eyes = std::array::from_fn(|e| EyeAngles {
            angles: out[e],
            rates: std::array::from_fn(|j| (out[e][j] - self.last[e][j]) / dt),
        });
        self.last = out;
        self.seq += 1;
        EyeCommand {
            seq: self.seq,
            t_ns,
            origin_imu_seq: imu_seq,
            published_ns: 0,
            mode: self.mode() as u32,
            _pad: 0,
            eyes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::geometry::{geodesic, rodrigues};

    fn config() -> FusionConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/fusion.toml"
        ))
        .unwrap();
        gaze_common::config::parse(&text, std::path::Path::new("config/fusion.toml")).unwrap()
    }

    fn sample(k: u64, dt: f64, gyr: Vec3, acc: Vec3) -> ImuSample {
        ImuSample {
            seq: k,
            t_ns: 1_000_000_000 + (k as f64 * dt * 1e9) as u64,
            gyr: gyr.into(),
            acc: acc.into(),
            quat: [1.0, 0.0, 0.0, 0.0],
            flags: imu_flags::HAS_ORIENTATION,
            ..ImuSample::default()
        }
    }

    #[test]
    fn scheme_names_round_trip() {
        for s in Scheme::ALL {
            assert_eq!(s.to_string().parse::<Scheme>().unwrap(), s);
        }
        assert!("fast".parse::<Scheme>().is_err());
    }

    #[test]
    fn degraded_modes_follow_the_inputs() {
        let cfg = config();
        let mut f = Fusion::new(&cfg, Scheme::Best);
        assert_eq!(f.mode(), Mode::Full);
        f.set_inputs(true, false);
        assert_eq!(f.mode(), Mode::VorOnly);
        f.set_inputs(false, true);
        assert_eq!(f.mode(), Mode::OkrOnly);
        f.set_inputs(false, false);
        assert_eq!(f.mode(), Mode::Hold);
        assert_eq!(Fusion::new(&cfg, Scheme::Off).mode(), Mode::Hold);
        assert_eq!(Fusion::new(&cfg, Scheme::Okr).mode(), Mode::OkrOnly);
        assert_eq!(Fusion::new(&cfg, Scheme::Vor).mode(), Mode::VorOnly);
    }

    #[test]
    fn hold_keeps_the_last_command_and_okr_only_follows_vision() {
        let cfg = config();
        let dt = cfg.imu_period_s;
        let mut f = Fusion::new(&cfg, Scheme::Best);
        let g = Vec3::new(0.0, 0.0, best::G);
        let mut last = EyeCommand::default();
        for k in 1..150 {
            last = f.step_imu(&sample(k, dt, Vec3::new(0.0, 0.0, 0.2), g));
        }
        f.set_inputs(false, false);
        let held = f.step_without_imu(last.t_ns + 10_000_000);
        assert_eq!(held.mode, Mode::Hold as u32);
        for e in 0..2 {
            assert_eq!(held.eyes[e].angles, last.eyes[e].angles);
        }
        f.set_inputs(false, true);
        let obs = TargetObs {
            t_ns: last.t_ns,
            camera: 1,
            found: true,
            direction: [0.05, -0.02, 0.0],
            ..TargetObs::default()
        };
        f.observe(&obs);
        let okr = f.step_without_imu(last.t_ns + 20_000_000);
        assert_eq!(okr.mode, Mode::OkrOnly as u32);
        // No encoder feedback yet: the eye was where it was last commanded; it turns by the seen offset.
        let want = cfg.joint_order.compose(last.eyes[1].angles)
            * JointOrder::Zyx.compose([0.05, -0.02, 0.0]);
        assert!(geodesic(&cfg.joint_order.compose(okr.eyes[1].angles), &want) < 1e-12);
    }

    #[test]
    fn nan_in_never_comes_out() {
        let cfg = config();
        let dt = cfg.imu_period_s;
        for scheme in Scheme::ALL {
            let mut f = Fusion::new(&cfg, scheme);
            let g = Vec3::new(0.0, 0.0, best::G);
            for k in 1..100 {
                let mut s = sample(k, dt, Vec3::new(0.1, 0.0, 0.0), g);
                if k % 7 == 0 {
                    s.gyr[1] = f64::NAN;
                }
                if k % 11 == 0 {
                    s.quat[0] = f64::NAN;
                }
                let c = f.step_imu(&s);
                let obs = TargetObs {
                    t_ns: s.t_ns,
                    found: true,
                    direction: [f64::NAN, 0.0, 0.0],
                    ..TargetObs::default()
                };
                f.observe(&obs);
                assert!(
                    c.eyes
                        .iter()
                        .all(|e| e.angles.iter().chain(&e.rates).all(|v| v.is_finite())),
                    "{scheme}: {c:?}"
                );
            }
            assert!(f.counters().imu_rejected >= 14, "{scheme}");
            assert_eq!(f.counters().observations_rejected, 99, "{scheme}");
        }
    }

    /// The sensor's clock, not arrival times: with frames arriving late by up to 6 ms and a burst of 7 lost on
    /// the line, the paper's aVOR still integrates exactly the rotation that happened (constant rate).
    #[test]
    fn integration_follows_the_sensor_counter() {
        let mut cfg = config();
        cfg.imu_latency_s = 0.0;
        cfg.limit_deg = [80.0; 3];
        let dt = cfg.imu_period_s;
        let w = Vec3::new(0.0, 0.0, 0.5);
        let mut f = Fusion::new(&cfg, Scheme::Paper);
        let g = Vec3::new(0.0, 0.0, best::G);
        let mut first = sample(1, dt, w, g);
        first.sensor_counter = 1;
        let mut last = f.step_imu(&first);
        let gaze0 = cfg.joint_order.compose(last.eyes[0].angles);
        let mut head = Rot::identity();
        for k in 2..90u64 {
            head *= rodrigues(&w, dt);
            if (40..47).contains(&k) {
                continue; // lost on the line
            }
            let mut s = sample(k, dt, w, g);
            s.sensor_counter = k as u32;
            s.t_ns += (k * 7919 % 6) * 1_000_000; // delivery jitter, 0..5 ms
            last = f.step_imu(&s);
        }
        let gaze = head * cfg.joint_order.compose(last.eyes[0].angles);
        assert!(
            geodesic(&gaze, &gaze0) < 1e-9,
            "{}",
            geodesic(&gaze, &gaze0)
        );
    }

    /// aVOR with a perfect gyro, rotating about the IMU: the paper's eyes (which it treats as sitting on the IMU)
    /// keep their orientation in space exactly; ours look at the target from where the eyes really went.
    #[test]
    fn avor_holds_gaze_under_pure_rotation() {
        let mut cfg = config();
        cfg.best.startup_s = 0.0;
        cfg.neck_pivot_m = [0.0; 3];
        cfg.imu_latency_s = 0.0;
        cfg.actuation_delay_s = 0.0;
        cfg.limit_deg = [80.0; 3];
        let dt = cfg.imu_period_s;
        let g_world = Vec3::new(0.0, 0.0, best::G);
        for scheme in [Scheme::Paper, Scheme::Vor] {
            let mut f = Fusion::new(&cfg, scheme);
            let mut head = Rot::identity();
            let start = f.step_imu(&sample(1, dt, Vec3::zeros(), g_world));
            let gaze0 = cfg.joint_order.compose(start.eyes[0].angles);
            let mut c = start;
            for k in 2..120 {
                let t = k as f64 * dt;
                let w = Vec3::new(0.6 * (3.0 * t).cos(), 0.3 * (2.0 * t).sin(), 0.2);
                // The IMU reports the mean specific force over the period: gravity seen at its middle.
                let mid = head * rodrigues(&w, dt / 2.0);
                head *= rodrigues(&w, dt);
                let mut s = sample(k, dt, w, mid.inverse() * g_world);
                // (The paper removes gravity with the device's orientation: give it the one that matches.)
                s.quat = gaze_common::geometry::to_wxyz(&mid);
                c = f.step_imu(&s);
            }
            // Ours aims half a held command period ahead (at the last rate).
            let t = 119.0 * dt;
            let w = Vec3::new(0.6 * (3.0 * t).cos(), 0.3 * (2.0 * t).sin(), 0.2);
            if scheme == Scheme::Vor {
                head *= rodrigues(&w, dt / 2.0);
            }
            let gaze = head * cfg.joint_order.compose(c.eyes[0].angles);
            let want = match scheme {
                Scheme::Paper => gaze0,
                _ => gaze_common::geometry::look_rotation(
                    &(cfg.initial_target() - head * cfg.eye_offset(0)),
                ),
            };
            // Ours integrates the accelerometer too (second-order terms of the mean over a period): 0.02°.
            let tol = if scheme == Scheme::Paper { 1e-6 } else { 4e-4 };
            assert!(
                geodesic(&gaze, &want) < tol,
                "{scheme}: {}",
                geodesic(&gaze, &want)
            );
        }
    }

    /// A static lateral displacement x of the head turns each eye by atan(x/D) towards the target (lVOR).
    #[test]
    fn lvor_angle_is_atan_of_displacement_over_depth() {
        let mut cfg = config();
        cfg.best.startup_s = 0.0;
        cfg.best.velocity_leak_s = 1e4;
        cfg.paper.velocity_leak_s = 1e4;
        // The accelerometer's tilt correction would take the acceleration for a tilt: not what is tested here.
        cfg.best.tilt_time_constant_s = 1e4;
        cfg.best.tilt_roll_time_constant_s = 1e4;
        let dt = cfg.imu_period_s;
        let x = 0.05;
        let move_s = 1.0;
        for scheme in [Scheme::Paper, Scheme::Vor] {
            let mut f = Fusion::new(&cfg, scheme);
            let mut c = EyeCommand::default();
            for k in 1..=(2.0 * move_s / dt).round() as u64 {
                let t = k as f64 * dt;
                // A raised-cosine move over `move_s`: the IMU reports its mean acceleration over each period.
                let vel = |t: f64| {
                    let t = t.clamp(0.0, move_s);
                    x / move_s * (1.0 - (std::f64::consts::TAU * t / move_s).cos())
                };
                let acc = (vel(t) - vel(t - dt)) / dt;
                c = f.step_imu(&sample(k, dt, Vec3::zeros(), Vec3::new(0.0, acc, best::G)));
            }
            for e in 0..2 {
                let eye = cfg.eye_offset(e) + Vec3::new(0.0, x, 0.0);
                let d = cfg.initial_target() - eye;
                let want = d.y.atan2(d.x);
                let got = c.eyes[e].angles[0];
                assert!(
                    (got - want).abs() < 2e-4,
                    "{scheme} eye {e}: {got} vs {want}"
                );
            }
        }
    }
}
