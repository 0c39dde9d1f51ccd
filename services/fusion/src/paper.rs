//! The paper's laws (Labutov et al. 2008), as written, so they can be compared with ours on the same plant.
//!
//! - aVOR (section III): each sample's ω·Δt as a Rodrigues increment counter-rotates each eye; the gimbal
//!   angles are read off the composed matrix (the paper adds Euler increments, Eq. 7; we decompose exactly).
//! - lVOR (section V, Fig. 2): the acceleration, gravity removed with the sensor's own orientation output, is
//!   integrated to velocity and displacement; the eye turns from the target vector R̂ to R̂ − Δx (Eq. 11).
//!   The velocity integrator leaks (the paper's "velocity-position integrator"; without a leak a bias runs away).
//! - OKR (section IV): R_osm · R_pix gives the target orientation in the head; each observation sets the eyes
//!   to it and resets the lVOR's displacement. The observation is applied when it arrives, not re-propagated
//!   over its delay: the paper's scheme does not know the frame's age.
//!
//! The eyes are counter-rotated as if they sat on the IMU: the lever arm is the paper's future work.

use crate::aim::upright_look;
use crate::best::{G, ImuStep, Startup};
use crate::config::FusionConfig;
use gaze_common::geometry::{JointOrder, Rot, Vec3, rodrigues};

/// Which of the paper's reflexes run (its experiments ran them apart: Fig. 6 the aVOR, Fig. 7 lVOR + OKR).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Reflexes {
    pub avor: bool,
    pub lvor: bool,
    pub okr: bool,
}

#[derive(Debug, Clone)]
pub struct Paper {
    order: JointOrder,
    reflexes: Reflexes,
    /// The gyro zeroed at start, head still, as any gyro is (the aVOR alone has no vision to correct a bias).
    startup: Startup,
    startup_s: f64,
    startup_max_rate_deg_s: f64,
    bias: Vec3,
    depth: f64,
    leak_s: f64,
    /// Eye-in-head orientation from the aVOR, per eye.
    eye: [Rot; 2],
    /// Vector from each eye to the target at the last reset, head frame.
    anchor: [Vec3; 2],
    /// lVOR integrators, world frame.
    vel: Vec3,
    disp: Vec3,
}

impl Paper {
    pub fn new(cfg: &FusionConfig, reflexes: Reflexes) -> Self {
        let p0 = cfg.initial_target();
        let anchor = [p0 - cfg.eye_offset(0), p0 - cfg.eye_offset(1)];
        Self {
            order: cfg.joint_order,
            reflexes,
            startup: Startup::default(),
            startup_s: cfg.best.startup_s,
            startup_max_rate_deg_s: cfg.best.startup_max_rate_deg_s,
            bias: Vec3::zeros(),
            depth: cfg.target_depth_m,
            leak_s: cfg.paper.velocity_leak_s,
            eye: anchor.map(|a| upright_look(&a, &Vec3::z())),
            anchor,
            vel: Vec3::zeros(),
            disp: Vec3::zeros(),
        }
    }

    /// `orientation`: the sensor's orientation output (world ← sensor), if it has one.
    pub fn step(&mut self, s: &ImuStep, orientation: Option<&Rot>) -> [[f64; 3]; 2] {
        if self.startup.running(self.startup_s)
            && let Some((gyr, _)) = self
                .startup
                .add(s, self.startup_s, self.startup_max_rate_deg_s)
        {
            self.bias = gyr;
        }
        let inv = rodrigues(&(s.gyr - self.bias), s.dt).inverse();
        for e in 0..2 {
            if self.reflexes.avor {
                self.eye[e] = inv * self.eye[e];
            }
            self.anchor[e] = inv * self.anchor[e];
        }
        if !self.reflexes.lvor {
            return self.eye.map(|r| self.order.decompose(&r).angles);
        }
        let world = orientation.copied().unwrap_or_else(Rot::identity);
        let a = world * s.acc - G * Vec3::z();
        self.vel = self.vel * (1.0 - (s.dt / self.leak_s).min(1.0)) + a * s.dt;
        self.disp += self.vel * s.dt;
        let d_head = world.inverse() * self.disp;
        std::array::from_fn(|e| {
            let a = self.anchor[e];
            let swing = Rot::rotation_between(&a, &(a - d_head)).unwrap_or_else(Rot::identity);
            self.order.decompose(&(swing * self.eye[e])).angles
        })
    }

    /// Starts from eyes oriented `eyes` (eye-in-head), each looking at a target at the configured depth.
    pub fn seed(&mut self, eyes: &[Rot; 2]) {
        for (e, r) in eyes.iter().enumerate() {
            self.eye[e] = *r;
            self.anchor[e] = self.depth * (r * Vec3::x());
        }
        self.vel = Vec3::zeros();
        self.disp = Vec3::zeros();
    }

    /// A camera's `measured` = R_osm · R_pix: the eye is reset to it and the displacement to zero.
    pub fn observe(&mut self, eye: usize, measured: &Rot, depth: Option<f64>) {
        if !self.reflexes.okr {
            return;
        }
        self.eye[eye] = *measured;
        self.anchor[eye] = depth.unwrap_or(self.depth) * (measured * Vec3::x());
        self.disp = Vec3::zeros();
    }
}

/// OKR alone: each observation sets the eye to the measured target orientation; nothing moves in between.
#[derive(Debug, Clone)]
pub struct Okr {
    order: JointOrder,
    eye: [Rot; 2],
}

impl Okr {
    pub fn new(cfg: &FusionConfig) -> Self {
        let p0 = cfg.initial_target();
        Self {
            order: cfg.joint_order,
            eye: [0, 1].map(|e| upright_look(&(p0 - cfg.eye_offset(e)), &Vec3::z())),
        }
    }

    pub fn observe(&mut self, eye: usize, measured: &Rot) {
        self.eye[eye] = *measured;
    }

    /// Starts from eyes oriented `eyes` (eye-in-head).
    pub fn seed(&mut self, eyes: &[Rot; 2]) {
        self.eye = *eyes;
    }

    pub fn command(&self) -> [[f64; 3]; 2] {
        self.eye.map(|r| self.order.decompose(&r).angles)
    }
}
