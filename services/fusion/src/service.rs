//! The live service around the control law: which inputs it trusts, the mode that follows, and what it
//! counts.
//!
//! Each IMU sample runs the law and publishes an `EyeCommand` carrying the sample's seq and time.
//! Observations are taken as they come, from the active tracker only. A stream that misses its deadline
//! switches the law to a degraded mode (no IMU → OKR only, no vision → VOR only, neither → hold), and back
//! when it returns: the IMU with its next sample, vision with its next observation that found the target
//! (one that did not still counts, and still keeps the vision deadline from passing). Without the IMU to
//! pace them, commands are issued at the loop's tick.
//!
//! The active tracker: the supervisor publishes it as the `ACTIVE_TRACKER` counter of its heartbeat (see
//! gaze-supervisor's docs). Until a supervisor says so, observations from any tracker are accepted.
//!
//! The deadlines are the binary's WaitSet; this module is told when one passed, and is generic over where
//! commands and heartbeats go and over the clock, so that it is tested without a bus.

use crate::Fusion;
use gaze_common::bus::BusError;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{EyeCommand, Health, ImuSample, Mode, MotorState, ProcState, TargetObs};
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

/// The fusion service: `E` where eye commands go, `H` where heartbeats go, `C` the clock (CLOCK_MONOTONIC
/// ns) that stamps each command's `published_ns`.
pub struct FusionService<E, H, C> {
    fusion: Fusion,
    commands: E,
    health: H,
    clock: C,
    heartbeat: Heartbeat,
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
    /// Starts degraded: nothing has been seen yet; the first sample of each stream brings it in.
    pub fn new(mut fusion: Fusion, commands: E, health: H, clock: C) -> Self {
        fusion.set_inputs(false, false);
        Self {
            fusion,
            commands,
            health,
            clock,
            heartbeat: Heartbeat::new(PROCESS),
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

    pub fn motor_state(&mut self, st: &MotorState) {
        self.fusion.motor_state(st);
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
        self.fusion.observe(obs);
    }

    /// No observation within the deadline.
    pub fn vision_lost(&mut self) {
        self.set_inputs(self.imu_ok, false);
    }

    /// A heartbeat on `health`: the supervisor's names the active tracker.
    pub fn health(&mut self, h: &Health) {
        if h.name.as_str() == heartbeat::SUPERVISOR
            && let Some(a) = h.counter(heartbeat::ACTIVE_TRACKER)
        {
            self.active_tracker = Some(a as u32);
        }
    }

    /// The loop's tick at `now_ns`: without the IMU, it paces the commands.
    pub fn tick(&mut self, now_ns: u64) {
        if !self.imu_ok {
            let mut cmd = self.fusion.step_without_imu(now_ns);
            cmd.published_ns = now_ns;
            self.send(cmd);
        }
    }

    /// Sends the heartbeat, with the mode: running only with both inputs.
    pub fn beat(&mut self) -> Result<(), BusError> {
        let state = if self.imu_ok && self.vision_ok {
            ProcState::Running
        } else {
            ProcState::Degraded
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
            ],
        );
        self.health.publish(beat)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FusionConfig, Scheme};
    use std::cell::Cell;
    use std::rc::Rc;

    type Service = FusionService<Vec<EyeCommand>, Vec<Health>, Box<dyn Fn() -> u64>>;

    const MS: u64 = 1_000_000;

    fn service() -> (Service, Rc<Cell<u64>>) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/fusion.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let cfg: FusionConfig =
            gaze_common::config::parse(&text, std::path::Path::new("config/fusion.toml")).unwrap();
        let now = Rc::new(Cell::new(1_000 * MS));
        let clock = now.clone();
        let svc = FusionService::new(
            Fusion::new(&cfg, Scheme::Best),
            Vec::new(),
            Vec::new(),
            Box::new(move || clock.get()) as Box<dyn Fn() -> u64>,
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

    fn supervisor_says(active: u64) -> Health {
        Heartbeat::new(heartbeat::SUPERVISOR).beat(
            ProcState::Running,
            0,
            &[(heartbeat::ACTIVE_TRACKER, active)],
        )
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
            (ProcState::Degraded as u32, Mode::Hold as u32)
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
        // Once vision is up, only the deadline takes it down: losing the target does not.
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

    #[test]
    fn observations_of_a_tracker_other_than_the_active_one_are_ignored_and_counted() {
        let (mut svc, _) = service();
        svc.imu_sample(&imu(1));
        // Before the supervisor names one, any tracker is taken.
        assert_eq!(count(&beat(&mut svc), heartbeat::ACTIVE_TRACKER), u64::MAX);
        svc.observation(&obs(1, true));
        svc.vision_lost();
        svc.health(&supervisor_says(2));
        // Only the supervisor's heartbeat names it.
        let mut other = supervisor_says(1);
        other.name = gaze_common::msg::Name32::new("tracker");
        svc.health(&other);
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

    #[test]
    fn a_break_in_the_imu_sequence_counts_as_a_gap() {
        let (mut svc, _) = service();
        for seq in [1, 2, 4, 5, 9] {
            svc.imu_sample(&imu(seq));
        }
        assert_eq!(count(&beat(&mut svc), counter::IMU_GAPS), 2);
    }
}
