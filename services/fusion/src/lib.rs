//! gaze-fusion: the reflexes that hold the eyes on the target. This library is the control law, pure: no IO,
//! no clock. The live service (`service`: inputs, modes, counters) and the offline runner feed it the same
//! messages and publish what it returns.
//!
//! Schemes (`Scheme`): `off` (eyes fixed in the head), `okr` (vision alone), `vor` (aVOR + lVOR, no vision),
//! `paper` (Labutov et al. 2008 as written, `paper.rs`, all three reflexes), its configurations as the paper ran
//! them (`paper-fig6`: the aVOR alone; `paper-fig7`: the lVOR and the OKR) and `best` (our estimator,
//! `best.rs`). The service decides from deadlines whether the IMU and vision are alive (`set_inputs`); the law
//! itself counts the frames that do not find the target (`observe`: `[vision] lost_after_frames`); it degrades
//! accordingly.
//!
//! A law starts with the eyes at the home pose (looking at the configured target), or, taking over eyes the
//! drives hold (`Fusion::seed`: a restart), from where they are, its commands joining the law's at a bounded
//! rate.

pub mod actuation;
pub mod aim;
pub mod best;
pub mod config;
pub mod encoders;
pub mod learnt;
pub mod paper;
pub mod predict;
pub mod sample_clock;
pub mod service;

pub use config::FusionConfig;

use actuation::ActuationDelay;
pub use best::Learnt;
use best::{Best, ImuStep};
use encoders::EncoderHistory;
use gaze_common::geometry::{JointOrder, Rot, Vec3, from_wxyz};
use gaze_common::msg::{EyeAngles, EyeCommand, ImuSample, Mode, TargetObs, imu_flags};
use paper::{Okr, Paper};
use sample_clock::SampleClock;
use std::collections::VecDeque;

/// Which law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheme {
    Off,
    Okr,
    Vor,
    Paper,
    /// The paper's Fig. 6: the aVOR alone.
    PaperFig6,
    /// The paper's Fig. 7: the lVOR and the OKR.
    PaperFig7,
    Best,
}

impl Scheme {
    pub const ALL: [Scheme; 7] = [
        Scheme::Off,
        Scheme::Okr,
        Scheme::Vor,
        Scheme::Paper,
        Scheme::PaperFig6,
        Scheme::PaperFig7,
        Scheme::Best,
    ];

    /// The paper's reflexes this scheme runs (`None`: not the paper's law).
    fn paper_reflexes(self) -> Option<paper::Reflexes> {
        let all = paper::Reflexes {
            avor: true,
            lvor: true,
            okr: true,
        };
        match self {
            Scheme::Paper => Some(all),
            Scheme::PaperFig6 => Some(paper::Reflexes {
                lvor: false,
                okr: false,
                ..all
            }),
            Scheme::PaperFig7 => Some(paper::Reflexes { avor: false, ..all }),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Scheme::Off => "off",
            Scheme::Okr => "okr",
            Scheme::Vor => "vor",
            Scheme::Paper => "paper",
            Scheme::PaperFig6 => "paper-fig6",
            Scheme::PaperFig7 => "paper-fig7",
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
#[error("unknown scheme `{0}`: expected one of off, okr, vor, paper, paper-fig6, paper-fig7, best")]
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
    /// Times the target was lost: `lost_after_frames` frames with no camera finding it.
    pub target_losses: u64,
    /// `best`'s quick phases at the gimbal's stops (`[quick_phase]`), re-acquisitions included.
    pub quick_phases: u64,
    /// IMU outages after which `best` started again from where vision had moved the eyes.
    pub imu_resumes: u64,
    /// Commands from `best`'s last IMU step while the next sample was late (`Fusion::step_without_imu`).
    pub coasted_commands: u64,
    /// 1 once `best` took over what an earlier run learnt (`Fusion::adopt`).
    pub learnt_adopted: u64,
}

/// Observations that wait for the encoder reading of their exposure: four frames of both cameras (0.27 s at
/// 15 fps), within the estimator's history.
const MAX_WAITING_OBSERVATIONS: usize = 8;

/// A sample delivered late is commanded further ahead by its delay, up to this much: past it, a prediction
/// from the head's rate is no better than holding.
const MAX_EXTRA_HORIZON_S: f64 = 0.1;

pub struct Fusion {
    scheme: Scheme,
    order: JointOrder,
    nominal_dt: f64,
    latency_s: f64,
    limits: [f64; 3],
    imu_ok: bool,
    /// The IMU went out (`set_inputs`) after the law had run on it: its next sample resumes `best` from the
    /// eyes' pose (`Best::resume`).
    imu_out: bool,
    imu_seen: bool,
    vision_ok: bool,
    /// Frames that lose the target (`[vision] lost_after_frames`).
    lost_after_frames: u32,
    /// Per camera, its frames since any camera last found the target.
    unseen: [u32; 2],
    /// Vision is up but has not found the target for `lost_after_frames` frames: VOR only.
    target_lost: bool,
    best: Best,
    paper: Paper,
    okr: Okr,
    encoders: EncoderHistory,
    /// The delay from a command to the encoders, measured (`actuation`); `None`: the configured one is used.
    actuation: Option<ActuationDelay>,
    /// The eyes' pose at start (looking at the target), where `off` keeps them.
    home: [[f64; 3]; 2],
    last: [[f64; 3]; 2],
    /// Places each IMU sample on the sensor's time axis.
    clock: SampleClock,
    /// Observations newer than the newest encoder reading, oldest first.
    waiting: VecDeque<(usize, TargetObs)>,
    /// Observations that waited longer than `MAX_WAITING_OBSERVATIONS` frames for an encoder reading.
    observations_waited_out: u64,
    /// How fast a joint's command moves during a takeover, rad/s.
    takeover_rate: f64,
    /// The last IMU step and when its sample would have arrived undelayed, ns (`coast`).
    last_step: Option<(ImuStep, u64)>,
    /// During a takeover: when the last command was made, once one was.
    takeover_last_ns: Option<u64>,
    /// When the next command is made, by the caller's clock (`made_at`).
    made_ns: Option<u64>,
    /// Commands of a takeover's minimum length.
    takeover_commands: u32,
    /// During a takeover: the commands left of its minimum.
    takeover: Option<u32>,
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
            imu_out: false,
            imu_seen: false,
            vision_ok: true,
            lost_after_frames: cfg.vision.lost_after_frames,
            unseen: [0; 2],
            target_lost: false,
            best,
            paper: Paper::new(cfg, scheme.paper_reflexes().unwrap_or_default()),
            okr,
            encoders: EncoderHistory::default(),
            actuation: cfg.best.actuation_memory_s.map(|memory| {
                ActuationDelay::new(
                    cfg.actuation_delay_s + cfg.servo_lag_s() + cfg.imu_period_s / 2.0,
                    cfg.best.actuation_prior_weight,
                    memory,
                )
            }),
            home,
            last: home,
            clock: SampleClock::new(cfg.imu_period_s),
            waiting: VecDeque::new(),
            observations_waited_out: 0,
            takeover_rate: cfg.takeover.rate_deg_s.to_radians(),
            takeover_last_ns: None,
            made_ns: None,
            last_step: None,
            takeover_commands: (cfg.takeover.min_s / cfg.imu_period_s).ceil() as u32,
            takeover: None,
            seq: 0,
            counters: FusionCounters::default(),
        }
    }

    pub fn scheme(&self) -> Scheme {
        self.scheme
    }

    pub fn counters(&self) -> FusionCounters {
        FusionCounters {
            observations_stale: self.best.stale_observations + self.observations_waited_out,
            quick_phases: self.best.quick_phases,
            ..self.counters
        }
    }

    /// The gyro bias `best` has estimated, rad/s (head frame).
    pub fn gyro_bias(&self) -> [f64; 3] {
        self.best.gyro_bias().into()
    }

    /// The delay from publication to shaft `best` predicts over (`actuation_delay_s`: configured or
    /// measured), s.
    pub fn actuation_delay_s(&self) -> f64 {
        self.best.actuation_delay_s()
    }

    /// What `best` has learnt of the robot (`Learnt`): kept by the service, so that a restart goes on from it.
    pub fn learnt(&self) -> Learnt {
        self.best.learnt()
    }

    /// Takes over what an earlier run learnt, if it is plausible (`Learnt::plausible`); returns whether.
    pub fn adopt(&mut self, l: &Learnt) -> bool {
        if !l.plausible() {
            return false;
        }
        self.best.adopt(l);
        self.counters.learnt_adopted = 1;
        true
    }

    /// The target's distance from the eyes' midpoint as `best` has estimated it, m.
    pub fn target_range(&self) -> f64 {
        self.best.range()
    }

    /// Takes over eyes that the drives hold at `angles` (per eye, in joint order) instead of starting at
    /// the home pose. Every law starts from them (`Best::seed`, `Paper::seed`, `Okr::seed`), and the
    /// commands start there: for `takeover.min_s`, and after it until they have caught up, each joint's
    /// command moves at most `takeover.rate_deg_s` towards the law's; meanwhile the gyro bias is held
    /// (`Best::hold_bias`). `specific_force`: an IMU sample's (head frame), when one is at hand.
    pub fn seed(&mut self, angles: [[f64; 3]; 2], specific_force: Option<[f64; 3]>) {
        let angles =
            angles.map(|a| std::array::from_fn(|j| a[j].clamp(-self.limits[j], self.limits[j])));
        let eyes = angles.map(|a| self.order.compose(a));
        self.best.seed(&eyes, specific_force.map(Vec3::from));
        self.best.hold_bias(true);
        self.paper.seed(&eyes);
        self.okr.seed(&eyes);
        self.last = angles;
        self.takeover = Some(self.takeover_commands);
        self.takeover_last_ns = None;
    }

    pub fn set_inputs(&mut self, imu_ok: bool, vision_ok: bool) {
        if self.imu_ok && !imu_ok && self.scheme != Scheme::Okr {
            // OKR takes over from where the eyes are commanded, not from the last frame's target direction:
            // that is a frame and the tracker's latency behind a moving head, and a deadline missed for a
            // moment (a loaded host's serial path) would jump the eyes to it and back.
            let eyes = self.last.map(|a| self.order.compose(a));
            self.okr.seed(&eyes);
        }
        self.imu_out |= self.imu_seen && self.imu_ok && !imu_ok;
        self.imu_ok = imu_ok;
        self.vision_ok = vision_ok;
        self.best
            .set_vision(self.sees_target() && self.scheme == Scheme::Best);
    }

    /// Whether the target is lost though vision is up (`[vision] lost_after_frames`).
    pub fn target_lost(&self) -> bool {
        self.target_lost
    }

    fn sees_target(&self) -> bool {
        self.vision_ok && !self.target_lost
    }

    pub fn mode(&self) -> Mode {
        let (imu, vision) = match self.scheme {
            Scheme::Off => (false, false),
            Scheme::Okr => (false, self.sees_target()),
            Scheme::Vor | Scheme::PaperFig6 => (self.imu_ok, false),
            Scheme::Paper | Scheme::PaperFig7 | Scheme::Best => (self.imu_ok, self.sees_target()),
        };
        match (imu, vision) {
            (true, true) => Mode::Full,
            (true, false) => Mode::VorOnly,
            (false, true) => Mode::OkrOnly,
            (false, false) => Mode::Hold,
        }
    }

    /// When the command of the next step is made (CLOCK_MONOTONIC ns), for a takeover's rate: a backlog of
    /// samples stepped at once makes its commands at once, whatever their stamps. Without it, the step's own
    /// time (the sample's, the timer's) stands in.
    pub fn made_at(&mut self, now_ns: u64) {
        self.made_ns = Some(now_ns);
    }

    /// Every IMU sample: propagate the inertial laws and command the eyes.
    pub fn step_imu(&mut self, imu: &ImuSample) -> EyeCommand {
        let finite = imu.gyr.iter().chain(&imu.acc).all(|v| v.is_finite());
        if !finite {
            self.counters.imu_rejected += 1;
            return self.hold_or_okr(imu.t_ns, imu.seq);
        }
        let Ok(time) = self.clock.place(imu.t_ns, imu.sensor_counter) else {
            self.counters.imu_rejected += 1;
            return self.hold_or_okr(imu.t_ns, imu.seq);
        };
        self.imu_seen = true;
        // Vision alone moved the eyes while the IMU was out; the state is as old as the outage, unless the
        // samples all came, late (a loaded host holds the serial path up past the deadline, then hands them
        // over at once): those are integrated through, and starting again would throw the state away.
        if self.imu_ok && std::mem::take(&mut self.imu_out) && !time.continuous {
            let eyes = self.last.map(|a| self.order.compose(a));
            self.best.resume(&eyes, Some(Vec3::from(imu.acc)));
            self.counters.imu_resumes += 1;
        }
        let dt = time.dt;
        let step = ImuStep {
            t: time.t_ns as f64 * 1e-9 - self.latency_s,
            dt,
            delay: time.delay_s.min(MAX_EXTRA_HORIZON_S),
            gyr: Vec3::from(imu.gyr),
            acc: Vec3::from(imu.acc),
        };
        let orientation = (imu.flags & imu_flags::HAS_ORIENTATION != 0
            && imu.quat.iter().all(|v| v.is_finite()))
        .then(|| from_wxyz(imu.quat));
        // Every law that may be asked for keeps its state current, so a mode change is seamless.
        self.last_step = Some((step, time.t_ns));
        let inertial = match self.scheme {
            Scheme::Best | Scheme::Vor => Some(self.best.step(&step)),
            Scheme::Paper | Scheme::PaperFig6 | Scheme::PaperFig7 => {
                Some(self.paper.step(&step, orientation.as_ref()))
            }
            Scheme::Off | Scheme::Okr => None,
        };
        match (self.mode(), inertial) {
            (Mode::Full | Mode::VorOnly, Some(angles)) => self.emit(angles, imu.t_ns, imu.seq, dt),
            _ => self.hold_or_okr(imu.t_ns, imu.seq),
        }
    }

    /// The service's timer when no IMU sample came: for `MAX_EXTRA_HORIZON_S` after the last sample, `best`'s
    /// prediction from it over the longer horizon (`Best::coast`: samples held up on the serial path come
    /// late, not lost, and vision alone is a frame and the tracker's latency behind a moving head); then OKR
    /// alone, from the last command, or hold.
    pub fn step_without_imu(&mut self, t_ns: u64) -> EyeCommand {
        if let Some(angles) = self.coast(t_ns) {
            let cmd = self.emit(angles, t_ns, 0, self.nominal_dt);
            let eyes = self.last.map(|a| self.order.compose(a));
            self.okr.seed(&eyes);
            self.counters.coasted_commands += 1;
            return cmd;
        }
        self.hold_or_okr(t_ns, 0)
    }

    /// The coasting command at `t_ns`, while the IMU is out and its last sample is recent enough.
    fn coast(&self, t_ns: u64) -> Option<[[f64; 3]; 2]> {
        let inertial = matches!(self.scheme, Scheme::Best | Scheme::Vor);
        let (step, placed_ns) = self.last_step.filter(|_| inertial && !self.imu_ok)?;
        let delay = t_ns.checked_sub(placed_ns)? as f64 * 1e-9;
        (delay <= MAX_EXTRA_HORIZON_S).then(|| self.best.coast(&step, delay))
    }

    fn hold_or_okr(&mut self, t_ns: u64, imu_seq: u64) -> EyeCommand {
        let angles = match (self.scheme, self.mode()) {
            (_, Mode::OkrOnly) => self.okr.command(),
            (Scheme::Off, _) => self.home,
            _ => self.last,
        };
        self.emit(angles, t_ns, imu_seq, self.nominal_dt)
    }

    /// A tracker's observation, stamped at its frame's exposure. One that does not find the target (or
    /// whose values are not finite) counts towards losing it.
    pub fn observe(&mut self, obs: &TargetObs) {
        let finite = obs.direction.iter().all(|v| v.is_finite()) && obs.depth_m.is_finite();
        let Some(eye) = gaze_common::msg::Eye::from_u32(obs.camera) else {
            self.counters.observations_rejected += 1;
            return;
        };
        let e = eye.index();
        self.count_frame(e, obs.found && finite);
        if !obs.found || !finite {
            self.counters.observations_rejected += 1;
            return;
        }
        // Where the eye pointed at the exposure must be known, not guessed from an older reading: vision
        // compared with stale proprioception turns the eye's own motion into a target motion, and the loop
        // that corrects it oscillates. A frame that is newer than the last encoder reading waits for one.
        if self.encoders.newest_ns(e).is_some_and(|t| t < obs.t_ns) {
            if self.waiting.len() == MAX_WAITING_OBSERVATIONS {
                self.waiting.pop_front();
                self.observations_waited_out += 1;
            }
            self.waiting.push_back((e, *obs));
            return;
        }
        self.apply(e, obs);
    }

    /// A frame of camera `e`, `found` or not: the target is lost once `lost_after_frames` frames of one
    /// camera have come since any camera found it (so a camera that stops publishing cannot hold it), and is
    /// back with the next found.
    fn count_frame(&mut self, e: usize, found: bool) {
        if found {
            self.unseen = [0; 2];
        } else {
            self.unseen[e] = self.unseen[e].saturating_add(1);
        }
        let lost = self.unseen.iter().any(|&n| n >= self.lost_after_frames);
        if lost != self.target_lost {
            self.target_lost = lost;
            self.counters.target_losses += u64::from(lost);
            self.set_inputs(self.imu_ok, self.vision_ok);
        }
    }

    fn apply(&mut self, e: usize, obs: &TargetObs) {
        let osm = self.encoders.at(e, obs.t_ns).unwrap_or(self.last[e]);
        let [yaw, pitch, roll] = obs.direction;
        let roll = if obs.has_roll { roll } else { 0.0 };
        let measured: Rot = self.order.compose(osm) * JointOrder::Zyx.compose([yaw, pitch, roll]);
        let depth = (obs.depth_m > 0.0).then_some(obs.depth_m);
        self.okr.observe(e, &measured);
        match self.scheme {
            Scheme::Paper | Scheme::PaperFig7 => self.paper.observe(e, &measured, depth),
            Scheme::Best => self
                .best
                .observe(e, obs.t_ns as f64 * 1e-9, &measured, obs.has_roll),
            _ => {}
        }
    }

    /// Encoder feedback from the motor service; applies the observations that waited for it.
    pub fn motor_state(&mut self, st: &gaze_common::msg::MotorState) {
        if let Some(a) = &mut self.actuation {
            a.motor_state(st);
            // The measured delay includes the half period that the law adds for sample-and-hold.
            self.best
                .set_measured_delay(a.estimate_s() - self.nominal_dt / 2.0);
        }
        if !self.encoders.push(st) {
            return;
        }
        while let Some((e, obs)) = self.waiting.front().copied()
            && self.encoders.newest_ns(e).is_some_and(|t| obs.t_ns <= t)
        {
            self.waiting.pop_front();
            self.apply(e, &obs);
        }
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
        let made_ns = self.made_ns.take().unwrap_or(t_ns);
        if let Some(left) = self.takeover {
            // The rate is over the times the commands are made, not per command: samples that a loaded
            // serial path hands over at once, or that queued while the service started, make commands
            // within one bus cycle, of which the motor runs the newest; per command they would add up to one
            // step of several.
            let span = match self.takeover_last_ns {
                None => self.nominal_dt,
                // At most two periods' worth: the motor held meanwhile, and steps from where it held.
                Some(t0) => (made_ns.saturating_sub(t0) as f64 * 1e-9).min(2.0 * self.nominal_dt),
            };
            self.takeover_last_ns = Some(made_ns);
            let max_step = self.takeover_rate * span;
            let mut caught_up = true;
            for (o, last) in out.iter_mut().flatten().zip(self.last.iter().flatten()) {
                let d = *o - last;
                if d.abs() > max_step {
                    *o = last + max_step.copysign(d);
                    caught_up = false;
                }
            }
            self.takeover = (left > 1 || !caught_up).then(|| left.saturating_sub(1));
            self.best.hold_bias(self.takeover.is_some());
        }
        let eyes = std::array::from_fn(|e| EyeAngles {
            angles: out[e],
            rates: std::array::from_fn(|j| (out[e][j] - self.last[e][j]) / dt),
        });
        self.last = out;
        if let Some(a) = &mut self.actuation {
            a.command(t_ns, out);
        }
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

    /// `sample` with the sensor's counter, arriving `late_ns` after its time.
    fn counted(k: u64, dt: f64, gyr: Vec3, acc: Vec3, late_ns: u64) -> ImuSample {
        let s = sample(k, dt, gyr, acc);
        ImuSample {
            sensor_counter: k as u32,
            t_ns: s.t_ns + late_ns,
            ..s
        }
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

    /// A frame of `camera` at `t_ns` that found the target or not.
    fn frame(camera: u32, found: bool, t_ns: u64) -> TargetObs {
        TargetObs {
            t_ns,
            camera,
            found,
            ..TargetObs::default()
        }
    }

    #[test]
    fn frames_that_do_not_find_the_target_go_vor_only_and_a_found_one_comes_back() {
        let cfg = config();
        let n = u64::from(cfg.vision.lost_after_frames);
        for scheme in [Scheme::Best, Scheme::Paper] {
            let mut f = Fusion::new(&cfg, scheme);
            // Both cameras miss it, frame after frame: lost with the n-th frame, not before.
            for k in 1..n {
                for camera in [0, 1] {
                    f.observe(&frame(camera, false, k * 66_666_667));
                    assert_eq!(f.mode(), Mode::Full, "{scheme}: frame {k}");
                }
            }
            f.observe(&frame(0, false, n * 66_666_667));
            assert_eq!(f.mode(), Mode::VorOnly, "{scheme}");
            assert!(f.target_lost());
            f.observe(&frame(1, false, (n + 1) * 66_666_667));
            assert_eq!(f.counters().target_losses, 1, "one loss, however long");
            f.observe(&frame(1, true, (n + 2) * 66_666_667));
            assert_eq!(f.mode(), Mode::Full, "{scheme}: found again");
            // The tracker stopping (the service's deadline) still degrades on its own.
            f.set_inputs(true, false);
            assert_eq!(f.mode(), Mode::VorOnly);
            f.set_inputs(true, true);
            assert_eq!(f.mode(), Mode::Full);
        }
        // OKR alone has nothing else: it holds while the target is lost.
        let mut okr = Fusion::new(&cfg, Scheme::Okr);
        for k in 1..=n {
            okr.observe(&frame(0, false, k));
        }
        assert_eq!(okr.mode(), Mode::Hold);
    }

    /// An IMU outage: the frames that come meanwhile are newer than any IMU step and are not applied to the
    /// inertial state (that would carry the last rate over the gap); the eyes move by vision alone (OKR), and
    /// the first sample after it starts `best` again from where they are, its gyro bias as it was.
    #[test]
    fn after_an_imu_outage_best_starts_again_from_the_eyes_with_its_bias() {
        let cfg = config();
        let dt = cfg.imu_period_s;
        let mut f = Fusion::new(&cfg, Scheme::Best);
        let gyr = Vec3::new(0.0, 0.0, 10f64.to_radians());
        let up = Vec3::new(0.0, 0.0, best::G);
        for k in 1..=120 {
            f.step_imu(&sample(k, dt, gyr, up));
        }
        let before = f.gyro_bias();
        let held = f.step_imu(&sample(121, dt, gyr, up)).eyes;
        f.set_inputs(false, true);
        assert_eq!(f.mode(), Mode::OkrOnly);
        let stale = f.counters().observations_stale;
        // One second without the IMU; both cameras keep finding the target.
        let mut okr = held;
        for k in 122..=181 {
            let t_ns = sample(k, dt, gyr, up).t_ns;
            for camera in [0, 1] {
                f.observe(&TargetObs {
                    direction: [0.01, 0.0, 0.0],
                    ..frame(camera, true, t_ns)
                });
            }
            okr = f.step_without_imu(t_ns).eyes;
        }
        assert!(
            f.counters().observations_stale >= stale + 100,
            "not applied to the state"
        );
        f.set_inputs(true, true);
        let resumed = f.step_imu(&sample(182, dt, gyr, up)).eyes;
        assert_eq!(f.counters().imu_resumes, 1);
        assert_eq!(f.gyro_bias(), before);
        // From where vision left the eyes, not where the state of a second ago would have them (20° apart).
        for e in 0..2 {
            let (from_okr, from_held) = (
                (resumed[e].angles[0] - okr[e].angles[0]).abs(),
                (resumed[e].angles[0] - held[e].angles[0]).abs(),
            );
            assert!(
                from_okr < 1.5f64.to_radians(),
                "eye {e}: {from_okr} rad from the OKR's"
            );
            assert!(
                from_held > 5f64.to_radians(),
                "eye {e}: {from_held} rad from the held"
            );
        }
    }

    /// The IMU out while the head turns: OKR goes on from the eyes as they were commanded, not from the last
    /// frame's view of the target (a frame and the tracker's delay behind); its next frame moves it.
    #[test]
    fn okr_takes_over_from_the_last_command_when_the_imu_goes_out() {
        let cfg = config();
        let dt = cfg.imu_period_s;
        let mut f = Fusion::new(&cfg, Scheme::Best);
        let gyr = Vec3::new(0.0, 0.0, 30f64.to_radians());
        let up = Vec3::new(0.0, 0.0, best::G);
        let mut last = f.step_imu(&sample(1, dt, gyr, up)).eyes;
        for k in 2..=60u64 {
            if k % 4 == 0 {
                // A frame that saw the target straight ahead, as it was 0.1 s before.
                for camera in [0, 1] {
                    f.observe(&TargetObs {
                        direction: [1.0, 0.0, 0.0],
                        ..frame(camera, true, sample(k.saturating_sub(6), dt, gyr, up).t_ns)
                    });
                }
            }
            last = f.step_imu(&sample(k, dt, gyr, up)).eyes;
        }
        f.set_inputs(false, true);
        // Past the coast (`MAX_EXTRA_HORIZON_S` after the last sample).
        let after_coast = sample(60, dt, gyr, up).t_ns + 150_000_000;
        let okr = f.step_without_imu(after_coast).eyes;
        for e in 0..2 {
            for j in 0..3 {
                let jump = (okr[e].angles[j] - last[e].angles[j]).abs();
                assert!(
                    jump < 1e-9,
                    "eye {e} joint {j}: {jump} rad from the last command"
                );
            }
        }
    }

    /// The IMU late while the head turns at a constant rate: for `MAX_EXTRA_HORIZON_S` each command is where
    /// the command of the sample then due would have been (`best`'s last step predicted further), then OKR
    /// holds from the last of them; the samples, when they come, are integrated as if they had not been late.
    #[test]
    fn a_late_imu_is_coasted_through_then_okr_takes_over_from_the_last_coasted_command() {
        let cfg = config();
        let dt = cfg.imu_period_s;
        // 15° of head turn in the 3 s before: the eyes well inside their stops (no quick phase).
        let rate = 5f64.to_radians();
        let gyr = Vec3::new(0.0, 0.0, rate);
        let up = Vec3::new(0.0, 0.0, best::G);
        let counted = |k: u64| counted(k, dt, gyr, up, 0);
        // Samples 182..=185 late (due 17 to 67 ms after 181, within the coast), then all of them at once.
        let run = |late: bool| {
            let mut f = Fusion::new(&cfg, Scheme::Best);
            f.set_inputs(true, false);
            for k in 1..=181 {
                f.step_imu(&counted(k));
            }
            let mut coasted = Vec::new();
            if late {
                f.set_inputs(false, false);
                for k in 182..=185 {
                    coasted.push(f.step_without_imu(counted(k).t_ns).eyes[1].angles[0]);
                }
                f.set_inputs(true, false);
            }
            let yaws: Vec<f64> = (182..=200)
                .map(|k| f.step_imu(&counted(k)).eyes[1].angles[0])
                .collect();
            (f, coasted, yaws)
        };
        let (f, coasted, late) = run(true);
        assert_eq!(f.counters().coasted_commands, 4);
        let (_, _, on_time) = run(false);
        // Each coasted command within a quarter of a period's head turn of the on-time one (holding would
        // be one, two, three and four turns off).
        let off: Vec<f64> = coasted
            .iter()
            .zip(&on_time)
            .map(|(c, o)| (c - o).abs() / (rate * dt))
            .collect();
        assert!(
            off.iter().all(|x| *x < 0.25),
            "coasted commands off by {off:?} periods' turns"
        );
        assert!(
            late.iter().zip(&on_time).all(|(l, o)| (l - o).abs() < 1e-9),
            "late samples integrated as on time: {late:?} against {on_time:?}"
        );
        // Past the coast: OKR holds where the last coasted command left the eyes.
        let (mut f, _, _) = run(false);
        f.set_inputs(false, true);
        let t = counted(200).t_ns;
        let coast = f.step_without_imu(t + 90_000_000).eyes[1].angles[0];
        let okr = f.step_without_imu(t + 120_000_000);
        assert_eq!(okr.mode, Mode::OkrOnly as u32);
        assert_eq!(
            okr.eyes[1].angles[0], coast,
            "OKR from the last coasted command"
        );
        assert_eq!(f.counters().coasted_commands, 1);
    }

    /// The IMU's samples held up past the deadline and then handed over at once, none lost (a loaded host's
    /// serial path): the state is integrated through them, not started again.
    #[test]
    fn samples_late_past_the_deadline_but_all_there_do_not_start_best_again() {
        let cfg = config();
        let dt = cfg.imu_period_s;
        let mut f = Fusion::new(&cfg, Scheme::Best);
        let gyr = Vec3::new(0.0, 0.0, 10f64.to_radians());
        let up = Vec3::new(0.0, 0.0, best::G);
        let counted = |k: u64, late_ns: u64| counted(k, dt, gyr, up, late_ns);
        for k in 1..=120 {
            f.step_imu(&counted(k, 0));
        }
        // 100 ms without a sample: the deadline says the IMU is out.
        f.set_inputs(false, true);
        assert_eq!(f.mode(), Mode::OkrOnly);
        f.step_without_imu(counted(126, 0).t_ns);
        // Then the six held up, at once, and the stream goes on.
        f.set_inputs(true, true);
        for k in 121..=126 {
            f.step_imu(&counted(k, (126 - k) * 16_000_000 + 2_000_000));
        }
        for k in 127..=140 {
            f.step_imu(&counted(k, 0));
        }
        assert_eq!(f.counters().imu_resumes, 0);
        assert_eq!(f.mode(), Mode::Full);

        // A stream that comes back with more samples lost than the clock bridges: started again.
        f.set_inputs(false, true);
        f.set_inputs(true, true);
        f.step_imu(&counted(
            140 + u64::from(sample_clock::MAX_BRIDGE_PERIODS) + 2,
            0,
        ));
        assert_eq!(f.counters().imu_resumes, 1);
    }

    /// One camera that still finds the target keeps vision (the other may have it at its image's edge); a
    /// camera that falls silent cannot keep the target found.
    #[test]
    fn the_target_is_lost_only_when_no_camera_finds_it() {
        let cfg = config();
        let n = u64::from(cfg.vision.lost_after_frames);
        let mut f = Fusion::new(&cfg, Scheme::Best);
        for k in 1..=3 * n {
            f.observe(&frame(0, false, k));
            f.observe(&frame(1, true, k));
        }
        assert_eq!(f.mode(), Mode::Full);
        for k in 1..=n {
            assert_eq!(f.mode(), Mode::Full, "frame {k}");
            f.observe(&frame(0, false, 3 * n + k));
        }
        assert_eq!(f.mode(), Mode::VorOnly, "the right camera is silent");
        assert_eq!(f.counters().target_losses, 1);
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
        // Past the coast (`MAX_EXTRA_HORIZON_S` after the last sample).
        let held = f.step_without_imu(last.t_ns + 110_000_000);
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
        let okr = f.step_without_imu(last.t_ns + 120_000_000);
        assert_eq!(okr.mode, Mode::OkrOnly as u32);
        // No encoder feedback yet: the eye was where it was last commanded; it turns by the seen offset.
        let want = cfg.joint_order.compose(last.eyes[1].angles)
            * JointOrder::Zyx.compose([0.05, -0.02, 0.0]);
        assert!(geodesic(&cfg.joint_order.compose(okr.eyes[1].angles), &want) < 1e-12);
    }

    /// What one run learnt is taken over by the next (a restart) and kept through its seed; what no robot
    /// has is refused.
    #[test]
    fn a_restart_takes_over_the_learnt_bias_and_calibration() {
        let cfg = config();
        let l = Learnt {
            gyro_bias: [0.002, -0.001, 0.004],
            calibration: [[0.0, 0.001, 0.0], [0.0, 0.0, -0.002]],
        };
        let mut f = Fusion::new(&cfg, Scheme::Best);
        assert!(f.adopt(&l));
        let home = f.home;
        f.seed(home, None);
        assert_eq!(f.learnt(), l);
        assert_eq!(f.counters().learnt_adopted, 1);
        let mut g = Fusion::new(&cfg, Scheme::Best);
        let fresh = g.learnt();
        for bad in [
            Learnt {
                gyro_bias: [f64::NAN, 0.0, 0.0],
                ..l
            },
            Learnt {
                gyro_bias: [0.5, 0.0, 0.0],
                ..l
            },
            Learnt {
                calibration: [[0.0, 0.3, 0.0], [0.0; 3]],
                ..l
            },
        ] {
            assert!(!g.adopt(&bad), "{bad:?}");
        }
        assert_eq!(g.learnt(), fresh);
        assert_eq!(g.counters().learnt_adopted, 0);
    }

    /// Seeded away from what the law commands (`off` holds the home pose), the commands start at the seed and
    /// move to the law's at the takeover rate, each joint on its own, none overshooting.
    #[test]
    fn a_takeover_starts_at_the_seed_and_joins_the_law_at_the_takeover_rate() {
        let cfg = config();
        let step = cfg.takeover.rate_deg_s.to_radians() * cfg.imu_period_s;
        let mut f = Fusion::new(&cfg, Scheme::Off);
        let home = f.home;
        let seed = [
            [home[0][0] + 0.1, home[0][1] - 0.04, 0.02],
            [home[1][0] + 0.1, home[1][1] - 0.04, 0.0],
        ];
        f.seed(seed, None);
        let mut prev = seed;
        let mut n = 0;
        while prev != home {
            let c = f.step_without_imu(1_000_000_000 + n * 16_666_667);
            let now = c.eyes.map(|e| e.angles);
            for e in 0..2 {
                for j in 0..3 {
                    let d = now[e][j] - prev[e][j];
                    assert!(
                        d.abs() <= step + 1e-9,
                        "command {n}: {d} rad on eye {e} joint {j}"
                    );
                    assert!((now[e][j] - home[e][j]).abs() <= (prev[e][j] - home[e][j]).abs());
                }
            }
            prev = now;
            n += 1;
            assert!(n < 100, "never reached the law's command");
        }
        assert_eq!(
            n,
            (0.1 / step).ceil() as u64,
            "the largest gap at full rate"
        );
    }

    /// Commands made at once (a backlog of IMU samples stepped together, whatever their stamps) move a
    /// takeover by the time they span, not a step each: the motor runs the newest of them, and would step by
    /// their sum.
    #[test]
    fn a_burst_of_commands_moves_a_takeover_by_its_time_not_by_its_count() {
        let cfg = config();
        let rate = cfg.takeover.rate_deg_s.to_radians();
        let step = rate * cfg.imu_period_s;
        let mut f = Fusion::new(&cfg, Scheme::Off);
        let home = f.home;
        let seed = home.map(|e| [e[0] + 0.1, e[1], e[2]]);
        f.seed(seed, None);
        let yaw = |c: EyeCommand| c.eyes[0].angles[0];
        let up = Vec3::new(0.0, 0.0, best::G);
        let made = 5_000_000_000;
        f.made_at(made);
        let first = yaw(f.step_imu(&sample(1, cfg.imu_period_s, Vec3::zeros(), up)));
        assert!((seed[0][0] - first - step).abs() < 1e-12, "one step first");
        // Five more samples, stamped a period apart, stepped within half a millisecond: together they move
        // by that half millisecond's worth.
        let mut last = first;
        for k in 1..=5 {
            f.made_at(made + k * 100_000);
            let s = sample(1 + k, cfg.imu_period_s, Vec3::zeros(), up);
            last = yaw(f.step_imu(&s));
        }
        assert!(
            (first - last - rate * 500e-6).abs() < 1e-12,
            "the burst moved {} rad",
            first - last
        );
        // A command a second later (the service's timer: its own time) moves by two periods' worth at most:
        // the motor held meanwhile.
        let later = yaw(f.step_without_imu(made + 1_000_000_000));
        assert!(
            (last - later - 2.0 * step).abs() < 1e-12,
            "{}",
            last - later
        );
    }

    /// For its minimum length a takeover also slows what the law's first frames correct; after it, once
    /// caught up, the law's commands go out as they are.
    #[test]
    fn a_takeover_lasts_its_minimum_then_ends_once_caught_up() {
        let cfg = config();
        let step = cfg.takeover.rate_deg_s.to_radians() * cfg.imu_period_s;
        let min_commands = (cfg.takeover.min_s / cfg.imu_period_s).ceil() as u64;
        let mut f = Fusion::new(&cfg, Scheme::Okr);
        let start = f.okr.command();
        f.seed(start, None);
        let seen = |f: &mut Fusion, yaw: f64, t_ns: u64| {
            f.observe(&TargetObs {
                t_ns,
                camera: 1,
                found: true,
                direction: [yaw, 0.0, 0.0],
                ..TargetObs::default()
            })
        };
        seen(&mut f, 0.1, 1_000_000_000);
        let mut prev = start[1][0];
        for k in 0..min_commands {
            let yaw = f.step_without_imu(1_000_000_000 + k * 16_666_667).eyes[1].angles[0];
            assert!((yaw - prev).abs() <= step + 1e-9, "command {k}");
            prev = yaw;
        }
        assert!(
            (prev - (start[1][0] + 0.1)).abs() < 1e-9,
            "caught up: {prev}"
        );
        seen(&mut f, 0.1, 2_000_000_000);
        let yaw = f.step_without_imu(2_010_000_000).eyes[1].angles[0];
        assert!(
            (yaw - prev - 0.1).abs() < 1e-9,
            "the law's own step: {}",
            yaw - prev
        );
    }

    /// A frame newer than the last encoder reading is not matched with that reading: it waits, and is applied
    /// with the eye's angle at its exposure once a reading after it arrives.
    #[test]
    fn an_observation_waits_for_the_encoders_of_its_exposure() {
        let cfg = config();
        let mut f = Fusion::new(&cfg, Scheme::Okr);
        let state = |t_ns: u64, yaw: f64| {
            let mut st = gaze_common::msg::MotorState::default();
            for j in st.joints.iter_mut() {
                j.read_ns = t_ns;
            }
            st.joints[gaze_common::msg::EYE_JOINT_BASE[1]].angle = yaw;
            st
        };
        f.motor_state(&state(1_000_000_000, 0.0));
        let obs = TargetObs {
            t_ns: 1_100_000_000,
            camera: 1,
            found: true,
            direction: [0.05, 0.0, 0.0],
            ..TargetObs::default()
        };
        let before = f.step_without_imu(1_110_000_000).eyes[1].angles;
        f.observe(&obs);
        let waiting = f.step_without_imu(1_120_000_000).eyes[1].angles;
        assert_eq!(
            waiting, before,
            "applied before the eye's pose at its exposure was known"
        );
        // The eye turned by 0.1 rad between the readings: at the exposure (halfway) it pointed 0.05 rad over.
        f.motor_state(&state(1_200_000_000, 0.1));
        let applied = f.step_without_imu(1_210_000_000).eyes[1].angles;
        let want =
            cfg.joint_order.compose([0.05, 0.0, 0.0]) * JointOrder::Zyx.compose([0.05, 0.0, 0.0]);
        assert!(geodesic(&cfg.joint_order.compose(applied), &want) < 1e-9);
        assert_eq!(f.counters().observations_stale, 0);
    }

    /// Frames that never get an encoder reading after them are dropped and counted, not kept forever.
    #[test]
    fn observations_waiting_too_long_are_counted_stale() {
        let cfg = config();
        let mut f = Fusion::new(&cfg, Scheme::Best);
        let mut st = gaze_common::msg::MotorState::default();
        for j in st.joints.iter_mut() {
            j.read_ns = 1;
        }
        f.motor_state(&st);
        for k in 0..MAX_WAITING_OBSERVATIONS as u64 + 3 {
            f.observe(&TargetObs {
                t_ns: 1_000 + k,
                found: true,
                ..TargetObs::default()
            });
        }
        assert_eq!(f.counters().observations_stale, 3);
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
        // A loop that follows at once (its lag 1.1 ms, which the command leads by), and no measuring of it.
        cfg.servo_bandwidth_hz = 200.0;
        cfg.best.actuation_memory_s = None;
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
            // Ours aims half a held command period and the loop's lag ahead (at the last rate).
            let t = 119.0 * dt;
            let w = Vec3::new(0.6 * (3.0 * t).cos(), 0.3 * (2.0 * t).sin(), 0.2);
            if scheme == Scheme::Vor {
                head *= rodrigues(&w, dt / 2.0 + cfg.servo_lag_s());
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
