//! The live service around the control law: which inputs it trusts, the mode that follows, and what it
//! counts.
//!
//! Each IMU sample runs the law and publishes an `EyeCommand` carrying the sample's seq and time.
//! Observations are taken as they come, from the active tracker only. A stream that misses its deadline
//! switches the law to a degraded mode (no IMU → OKR only, no vision → VOR only, neither → hold), and back
//! when it returns: the IMU with its next sample, vision with its next observation that found the target.
//! An observation that did not find it keeps the vision deadline from passing (the tracker is alive), and
//! the law counts it: `[vision] lost_after_frames` of them with no camera finding the target are VOR only
//! too (`Fusion::observe`, the same in the offline runner), until one finds it again. Without the IMU to
//! pace them, commands are issued at the loop's tick.
//!
//! The active tracker: the supervisor publishes it on `active_tracker`, a topic only it can publish (see
//! gaze-supervisor's docs). Until a supervisor says so, observations from any tracker are accepted.
//!
//! Starting: no command goes out before a `MotorState` has come whose eye drives are all enabled, so that
//! a fusion that starts while the drives hold the eyes (a restart, under motion or not) takes over where
//! they are (`Fusion::seed`) instead of at the home pose. The motor publishes a state per bus cycle and the
//! topic keeps the last one for a late subscriber, so on a restart one comes at once. Where nothing has
//! moved the drives yet (the robot's first start: it sends no neck commands, and the motor runs cycles only
//! for commands) no state comes: after `motor_wait_ns` fusion starts from the home pose, as before.
//!
//! The deadlines are the binary's WaitSet; this module is told when one passed, and is generic over where
//! commands and heartbeats go and over the clock, so that it is tested without a bus.

use crate::Fusion;
use gaze_common::bus::BusError;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{
    ActiveTracker, EYE_JOINT_BASE, EyeCommand, Health, ImuSample, Mode, MotorState, ProcState,
    TargetObs, joint_status,
};
use gaze_common::service_loop::Publish;
use gaze_common::topics::heartbeat::{self, fusion as counter};

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "fusion";

/// Counters published in the heartbeat.
#[derive(Debug, Default)]
struct Counters {
    imu_samples: u64,
    imu_gaps: u64,
    observations: u64,
    foreign_observations: u64,
    commands: u64,
    imu_losses: u64,
    vision_losses: u64,
}

/// Whether commands go out yet.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Start {
    /// Until `until_ns`, for a motor state to start from: `held`, the eye drives' targets, once one came.
    Waiting {
        until_ns: u64,
        held: Option<[[f64; 3]; 2]>,
    },
    /// Commanding, from the drives' targets (`true`) or from the home pose.
    Commanding { from_motor: bool },
}

/// The fusion service: `E` where eye commands go, `H` where heartbeats go, `C` the clock (CLOCK_MONOTONIC
/// ns) that stamps each command's `published_ns`.
pub struct FusionService<E, H, C> {
    fusion: Fusion,
    commands: E,
    health: H,
    clock: C,
    heartbeat: Heartbeat,
    start: Start,
    motor_wait_ns: u64,
    imu_ok: bool,
    vision_ok: bool,
    last_imu_seq: Option<u64>,
    active_tracker: Option<u32>,
    counters: Counters,
}

impl<E, H, C> FusionService<E, H, C>
where
    E: Publish<EyeCommand>,
    H: Publish<Health>,
    C: Fn() -> u64,
{
    /// Starts degraded: nothing has been seen yet; the first sample of each stream brings it in. Commands
    /// start from the first motor state with the eye drives enabled, or from the home pose if none came
    /// within `motor_wait_ns`.
    pub fn new(mut fusion: Fusion, commands: E, health: H, clock: C, motor_wait_ns: u64) -> Self {
        fusion.set_inputs(false, false);
        let until_ns = clock().saturating_add(motor_wait_ns);
        Self {
            fusion,
            commands,
            health,
            clock,
            heartbeat: Heartbeat::new(PROCESS),
            start: Start::Waiting {
                until_ns,
                held: None,
            },
            motor_wait_ns,
            imu_ok: false,
            vision_ok: false,
            last_imu_seq: None,
            active_tracker: None,
            counters: Counters::default(),
        }
    }

    pub fn mode(&self) -> Mode {
        self.fusion.mode()
    }

    pub fn learnt(&self) -> crate::Learnt {
        self.fusion.learnt()
    }

    pub fn motor_state(&mut self, st: &MotorState) {
        self.fusion.motor_state(st);
        if let Start::Waiting { held, .. } = &mut self.start
            && let Some(targets) = held_targets(st)
        {
            *held = Some(targets);
        }
    }

    pub fn imu_sample(&mut self, s: &ImuSample) {
        if let Some(prev) = self.last_imu_seq
            && s.seq != prev + 1
        {
            self.counters.imu_gaps += 1;
        }
        self.last_imu_seq = Some(s.seq);
        self.counters.imu_samples += 1;
        if !self.imu_ok {
            self.set_inputs(true, self.vision_ok);
        }
        if !self.commanding(Some(s.acc)) {
            return;
        }
        self.fusion.made_at((self.clock)());
        let mut cmd = self.fusion.step_imu(s);
        cmd.published_ns = (self.clock)();
        self.send(cmd);
    }

    /// No IMU sample within the deadline.
    pub fn imu_lost(&mut self) {
        self.set_inputs(false, self.vision_ok);
    }

    pub fn observation(&mut self, obs: &TargetObs) {
        if self.active_tracker.is_some_and(|a| a != obs.tracker_id) {
            self.counters.foreign_observations += 1;
            return;
        }
        self.counters.observations += 1;
        if obs.found && !self.vision_ok {
            self.set_inputs(self.imu_ok, true);
        }
        let lost = self.fusion.target_lost();
        self.fusion.observe(obs);
        if self.fusion.target_lost() != lost {
            tracing::info!(
                target_lost = !lost,
                mode = self.fusion.mode().name(),
                "mode change"
            );
        }
    }

    /// No observation within the deadline.
    pub fn vision_lost(&mut self) {
        self.set_inputs(self.imu_ok, false);
    }

    /// The supervisor names the active tracker.
    pub fn active_tracker(&mut self, a: &ActiveTracker) {
        self.active_tracker = Some(a.tracker_id);
    }

    /// The loop's tick at `now_ns`: without the IMU, it paces the commands.
    pub fn tick(&mut self, now_ns: u64) {
        if !self.imu_ok && self.commanding(None) {
            let mut cmd = self.fusion.step_without_imu(now_ns);
            cmd.published_ns = now_ns;
            self.send(cmd);
        }
    }

    /// Sends the heartbeat, with the mode: starting until it commands, then running only with both inputs
    /// and the target found.
    pub fn beat(&mut self) -> Result<(), BusError> {
        let (state, from_motor) = match self.start {
            Start::Waiting { .. } => (ProcState::Starting, false),
            Start::Commanding { from_motor }
                if self.imu_ok && self.vision_ok && !self.fusion.target_lost() =>
            {
                (ProcState::Running, from_motor)
            }
            Start::Commanding { from_motor } => (ProcState::Degraded, from_motor),
        };
        let c = &self.counters;
        let beat = self.heartbeat.beat(
            state,
            self.fusion.mode() as u32,
            &[
                (counter::IMU_SAMPLES, c.imu_samples),
                (counter::IMU_GAPS, c.imu_gaps),
                (counter::OBSERVATIONS, c.observations),
                (counter::FOREIGN_OBS, c.foreign_observations),
                (counter::COMMANDS, c.commands),
                (counter::IMU_LOSSES, c.imu_losses),
                (counter::VISION_LOSSES, c.vision_losses),
                (
                    heartbeat::ACTIVE_TRACKER,
                    self.active_tracker.map_or(u64::MAX, u64::from),
                ),
                (counter::STARTED_FROM_MOTOR, u64::from(from_motor)),
                (counter::TARGET_LOSSES, self.fusion.counters().target_losses),
                (counter::QUICK_PHASES, self.fusion.counters().quick_phases),
                (counter::IMU_RESUMES, self.fusion.counters().imu_resumes),
                (counter::COASTED, self.fusion.counters().coasted_commands),
                (
                    counter::STARTED_FROM_LEARNT,
                    self.fusion.counters().learnt_adopted,
                ),
                (
                    counter::TARGET_RANGE_MM,
                    (self.fusion.target_range() * 1e3).round() as u64,
                ),
                (
                    counter::ACTUATION_DELAY_US,
                    (self.fusion.actuation_delay_s() * 1e6).round() as u64,
                ),
            ],
        );
        self.health.publish(beat)
    }

    /// Whether commands may go out: once a motor state came (the law is seeded from it, with the specific
    /// force of the IMU sample at hand), or the wait for one is over.
    fn commanding(&mut self, specific_force: Option<[f64; 3]>) -> bool {
        let Start::Waiting { until_ns, held } = self.start else {
            return true;
        };
        if let Some(targets) = held {
            self.fusion.seed(targets, specific_force);
            tracing::info!(?targets, "taking over the eyes where the drives hold them");
        } else if (self.clock)() >= until_ns {
            tracing::warn!(
                wait_ms = self.motor_wait_ns / 1_000_000,
                "no motor state with the eye drives enabled: starting from the home pose"
            );
        } else {
            return false;
        }
        self.start = Start::Commanding {
            from_motor: held.is_some(),
        };
        true
    }

    fn send(&mut self, cmd: EyeCommand) {
        if self.commands.publish(cmd).is_ok() {
            self.counters.commands += 1;
        }
    }

    fn set_inputs(&mut self, imu_ok: bool, vision_ok: bool) {
        if (imu_ok, vision_ok) == (self.imu_ok, self.vision_ok) {
            return;
        }
        if self.imu_ok && !imu_ok {
            self.counters.imu_losses += 1;
        }
        if self.vision_ok && !vision_ok {
            self.counters.vision_losses += 1;
        }
        self.imu_ok = imu_ok;
        self.vision_ok = vision_ok;
        self.fusion.set_inputs(imu_ok, vision_ok);
        tracing::info!(
            imu_ok,
            vision_ok,
            mode = self.fusion.mode().name(),
            "mode change"
        );
    }
}

/// What the eye drives of `st` hold, per eye in joint order: their targets, if every one is enabled. Not
/// the encoder angles: under motion those lag the targets by the servo's error and the read's age, most of
/// a degree at the stimuli's rates, and the drives go to the targets whatever was read.
fn held_targets(st: &MotorState) -> Option<[[f64; 3]; 2]> {
    let mut held = [[0.0; 3]; 2];
    for (eye, base) in held.iter_mut().zip(EYE_JOINT_BASE) {
        for (k, a) in eye.iter_mut().enumerate() {
            let j = &st.joints[base + k];
            if j.status & joint_status::ENABLED == 0 || !j.target.is_finite() {
                return None;
            }
            *a = j.target;
        }
    }
    Some(held)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FusionConfig, Scheme};
    use gaze_common::geometry::Vec3;
    use std::cell::Cell;
    use std::rc::Rc;

    type Service = FusionService<Vec<EyeCommand>, Vec<Health>, Box<dyn Fn() -> u64>>;

    const MS: u64 = 1_000_000;

    fn config() -> FusionConfig {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/fusion.toml");
        let text = std::fs::read_to_string(path).unwrap();
        gaze_common::config::parse(&text, std::path::Path::new("config/fusion.toml")).unwrap()
    }

    /// A service that does not wait for the motor's state: it commands from the home pose at once.
    fn service() -> (Service, Rc<Cell<u64>>) {
        service_waiting(0)
    }

    /// A service that waits up to `wait_ns` for the motor's state before it commands.
    fn service_waiting(wait_ns: u64) -> (Service, Rc<Cell<u64>>) {
        let now = Rc::new(Cell::new(1_000 * MS));
        let clock = now.clone();
        let svc = FusionService::new(
            Fusion::new(&config(), Scheme::Best),
            Vec::new(),
            Vec::new(),
            Box::new(move || clock.get()) as Box<dyn Fn() -> u64>,
            wait_ns,
        );
        (svc, now)
    }

    fn imu(seq: u64) -> ImuSample {
        ImuSample {
            seq,
            t_ns: 900 * MS + seq * 16 * MS,
            acc: [0.0, 0.0, 9.81],
            quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    fn obs(tracker_id: u32, found: bool) -> TargetObs {
        TargetObs {
            tracker_id,
            found,
            t_ns: 990 * MS,
            ..Default::default()
        }
    }

    fn supervisor_says(tracker_id: u32) -> ActiveTracker {
        ActiveTracker {
            tracker_id,
            ..Default::default()
        }
    }

    /// The heartbeat the service sends now.
    fn beat(svc: &mut Service) -> Health {
        svc.beat().unwrap();
        *svc.health.last().unwrap()
    }

    fn count(h: &Health, name: &str) -> u64 {
        h.counter(name).unwrap()
    }

    #[test]
    fn it_starts_holding_and_each_stream_brings_its_reflex_in() {
        let (mut svc, _) = service();
        assert_eq!(svc.mode(), Mode::Hold);
        let h = beat(&mut svc);
        assert_eq!(
            (h.state, h.mode),
            (ProcState::Starting as u32, Mode::Hold as u32)
        );
        svc.imu_sample(&imu(1));
        assert_eq!(svc.mode(), Mode::VorOnly);
        svc.observation(&obs(2, true));
        assert_eq!(svc.mode(), Mode::Full);
        let h = beat(&mut svc);
        assert_eq!(
            (h.state, h.mode),
            (ProcState::Running as u32, Mode::Full as u32)
        );
        assert_eq!(
            (
                count(&h, counter::IMU_LOSSES),
                count(&h, counter::VISION_LOSSES)
            ),
            (0, 0)
        );
    }

    #[test]
    fn each_imu_sample_publishes_a_command_stamped_when_it_was_sent() {
        let (mut svc, now) = service();
        svc.imu_sample(&imu(1));
        now.set(now.get() + 3 * MS);
        svc.imu_sample(&imu(2));
        let c = &svc.commands;
        assert_eq!(c.len(), 2);
        assert_eq!((c[1].origin_imu_seq, c[1].t_ns), (2, imu(2).t_ns));
        assert_eq!(c[1].published_ns, 1_003 * MS);
        assert_eq!(c[1].mode, Mode::VorOnly as u32);
        // With the IMU up, the tick issues nothing.
        svc.tick(now.get());
        assert_eq!(svc.commands.len(), 2);
        let h = beat(&mut svc);
        assert_eq!(
            (
                count(&h, counter::IMU_SAMPLES),
                count(&h, counter::COMMANDS)
            ),
            (2, 2)
        );
    }

    #[test]
    fn the_imu_deadline_degrades_to_okr_the_tick_paces_commands_and_a_sample_recovers() {
        let (mut svc, _) = service();
        svc.imu_sample(&imu(1));
        svc.observation(&obs(2, true));
        svc.imu_lost();
        assert_eq!(svc.mode(), Mode::OkrOnly);
        svc.imu_lost();
        svc.tick(1_234 * MS);
        let idle = *svc.commands.last().unwrap();
        assert_eq!(
            (idle.published_ns, idle.mode),
            (1_234 * MS, Mode::OkrOnly as u32)
        );
        let h = beat(&mut svc);
        assert_eq!(h.state, ProcState::Degraded as u32);
        assert_eq!(count(&h, counter::IMU_LOSSES), 1, "one loss, however long");
        svc.imu_sample(&imu(2));
        assert_eq!(svc.mode(), Mode::Full);
        assert_eq!(count(&beat(&mut svc), counter::IMU_LOSSES), 1);
    }

    #[test]
    fn the_vision_deadline_degrades_to_vor_and_an_observation_that_finds_the_target_recovers() {
        let (mut svc, _) = service();
        svc.imu_sample(&imu(1));
        svc.observation(&obs(2, true));
        svc.vision_lost();
        svc.vision_lost();
        assert_eq!(svc.mode(), Mode::VorOnly);
        assert_eq!(count(&beat(&mut svc), counter::VISION_LOSSES), 1);
        // Not found: counted and given to the law, but vision stays out.
        svc.observation(&obs(2, false));
        assert_eq!(svc.mode(), Mode::VorOnly);
        svc.observation(&obs(2, true));
        assert_eq!(svc.mode(), Mode::Full);
        // One frame that misses the target is not a loss.
        svc.observation(&obs(2, false));
        assert_eq!(svc.mode(), Mode::Full);
        let h = beat(&mut svc);
        assert_eq!(
            (
                count(&h, counter::OBSERVATIONS),
                count(&h, counter::VISION_LOSSES)
            ),
            (4, 1)
        );
    }

    /// A tracker that goes on publishing without finding the target keeps the stream alive, but after
    /// `lost_after_frames` frames the law is VOR only, the heartbeat degraded and the loss counted; the next
    /// frame that finds it brings full mode back.
    #[test]
    fn frames_that_do_not_find_the_target_degrade_to_vor_and_a_found_one_recovers() {
        let (mut svc, _) = service();
        svc.imu_sample(&imu(1));
        svc.observation(&obs(2, true));
        let n = config().vision.lost_after_frames;
        for k in 1..=n {
            assert_eq!(svc.mode(), Mode::Full, "frame {k}");
            svc.observation(&obs(2, false));
        }
        assert_eq!(svc.mode(), Mode::VorOnly);
        svc.imu_sample(&imu(2));
        assert_eq!(svc.commands.last().unwrap().mode, Mode::VorOnly as u32);
        let h = beat(&mut svc);
        assert_eq!(h.state, ProcState::Degraded as u32);
        assert_eq!(
            (
                count(&h, counter::TARGET_LOSSES),
                count(&h, counter::VISION_LOSSES)
            ),
            (1, 0),
            "the stream never stopped"
        );
        // What the law measures is in the heartbeat: the range (its prior, 1 m, so early) and the delay.
        assert_eq!(count(&h, counter::TARGET_RANGE_MM), 1000);
        let delay = count(&h, counter::ACTUATION_DELAY_US) as f64 * 1e-6;
        let cfg = config();
        assert!(
            (delay - (cfg.actuation_delay_s + cfg.servo_lag_s())).abs() < 1e-5,
            "{delay}"
        );
        svc.observation(&obs(2, true));
        assert_eq!(svc.mode(), Mode::Full);
        svc.imu_sample(&imu(3));
        assert_eq!(svc.commands.last().unwrap().mode, Mode::Full as u32);
        let h = beat(&mut svc);
        assert_eq!(
            (h.state, count(&h, counter::TARGET_LOSSES)),
            (ProcState::Running as u32, 1)
        );
    }

    #[test]
    fn observations_of_a_tracker_other_than_the_active_one_are_ignored_and_counted() {
        let (mut svc, _) = service();
        svc.imu_sample(&imu(1));
        // Before the supervisor names one, any tracker is taken.
        assert_eq!(count(&beat(&mut svc), heartbeat::ACTIVE_TRACKER), u64::MAX);
        svc.observation(&obs(1, true));
        svc.vision_lost();
        svc.active_tracker(&supervisor_says(2));
        svc.observation(&obs(1, true));
        assert_eq!(
            svc.mode(),
            Mode::VorOnly,
            "a foreign observation brings nothing back"
        );
        svc.observation(&obs(2, true));
        assert_eq!(svc.mode(), Mode::Full);
        let h = beat(&mut svc);
        assert_eq!(count(&h, counter::FOREIGN_OBS), 1);
        assert_eq!(count(&h, counter::OBSERVATIONS), 2);
        assert_eq!(count(&h, heartbeat::ACTIVE_TRACKER), 2);
    }

    /// A motor state whose eye drives hold `targets` with `status`.
    fn holding(targets: [[f64; 3]; 2], status: u32) -> MotorState {
        let mut st = MotorState::default();
        for (eye, base) in targets.iter().zip(EYE_JOINT_BASE) {
            for (k, a) in eye.iter().enumerate() {
                st.joints[base + k] = gaze_common::msg::JointState {
                    angle: *a,
                    target: *a,
                    read_ns: 950 * MS,
                    status,
                    _pad: 0,
                };
            }
        }
        st
    }

    #[test]
    fn no_command_goes_out_before_a_motor_state_and_the_first_starts_where_the_drives_hold() {
        let (mut svc, now) = service_waiting(1_000 * MS);
        svc.imu_sample(&imu(1));
        svc.imu_lost();
        svc.tick(now.get());
        assert!(svc.commands.is_empty());
        let h = beat(&mut svc);
        assert_eq!(h.state, ProcState::Starting as u32);
        assert_eq!(count(&h, counter::STARTED_FROM_MOTOR), 0);
        // A stub's state (no drive enabled) is no pose to start from.
        // Eyes that look at a point 0.8 m away, up and to the left (as a law would have sent them).
        let cfg = config();
        let point = Vec3::new(0.8, 0.2, -0.1);
        let held: [[f64; 3]; 2] = std::array::from_fn(|e| {
            let look = crate::aim::upright_look(&(point - cfg.eye_offset(e)), &Vec3::z());
            cfg.joint_order.decompose(&look).angles
        });
        svc.motor_state(&holding(held, 0));
        svc.imu_sample(&imu(2));
        assert!(svc.commands.is_empty());
        svc.motor_state(&holding(held, joint_status::ENABLED));
        for seq in 3..40 {
            svc.imu_sample(&imu(seq));
        }
        // The law starts from the drives' targets (the head is still): the first command is there, and the
        // law moves on from there without a jump.
        let angles: Vec<[[f64; 3]; 2]> = svc
            .commands
            .iter()
            .map(|c| c.eyes.map(|e| e.angles))
            .collect();
        let apart = |a: &[[f64; 3]; 2], b: &[[f64; 3]; 2]| {
            a.iter()
                .flatten()
                .zip(b.iter().flatten())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        assert!(
            apart(&angles[0], &held) < 1e-4,
            "{:?} vs {held:?}",
            angles[0]
        );
        for w in angles.windows(2) {
            assert!(apart(&w[0], &w[1]) < 1e-4, "{w:?}");
        }
        let h = beat(&mut svc);
        assert_eq!(
            (h.state, count(&h, counter::STARTED_FROM_MOTOR)),
            (ProcState::Degraded as u32, 1)
        );
        assert_eq!(count(&h, counter::COMMANDS), 37);
    }

    #[test]
    fn without_a_motor_state_it_starts_from_the_home_pose_once_the_wait_is_over() {
        let (mut svc, now) = service_waiting(1_000 * MS);
        let home = Fusion::new(&config(), Scheme::Okr).step_without_imu(0).eyes;
        svc.tick(now.get());
        now.set(now.get() + 999 * MS);
        svc.tick(now.get());
        assert!(svc.commands.is_empty());
        now.set(now.get() + MS);
        svc.tick(now.get());
        assert_eq!(
            svc.commands[0].eyes.map(|e| e.angles),
            home.map(|e| e.angles)
        );
        let h = beat(&mut svc);
        assert_eq!(
            (h.state, count(&h, counter::STARTED_FROM_MOTOR)),
            (ProcState::Degraded as u32, 0)
        );
        // A state that comes later changes nothing of how it started.
        svc.motor_state(&holding([[0.3; 3]; 2], joint_status::ENABLED));
        svc.tick(now.get() + 20 * MS);
        assert_eq!(
            svc.commands[1].eyes.map(|e| e.angles),
            home.map(|e| e.angles)
        );
    }

    #[test]
    fn a_break_in_the_imu_sequence_counts_as_a_gap() {
        let (mut svc, _) = service();
        for seq in [1, 2, 4, 5, 9] {
            svc.imu_sample(&imu(seq));
        }
        assert_eq!(count(&beat(&mut svc), counter::IMU_GAPS), 2);
    }
}
