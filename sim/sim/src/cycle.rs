//! The simulator's real-time cycle: at each wake-up it moves the plant to the stimulus time, puts the eyes
//! where the emulated drives' shafts are, and does what is due: a `truth` sample with the neck command of the
//! stimulus, a camera exposure (captured now, published after its readout), a heartbeat.
//!
//! It reads no clock and opens no port: the caller passes the time and the drives' shafts and gives it an
//! `Outputs` to publish through (the bus in gaze-sim, a recorder in the tests).

use gaze_common::health::HEARTBEAT_PERIOD_NS;
use gaze_common::msg::{EYE_JOINT_BASE, Eye, JOINTS, NeckCommand, Truth};
use gaze_plant::Plant;
use gaze_plant::camera::View;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// When the stimulus started on the bus clock, shared by the cycle and the IMU emulator's thread. The
/// stimulus starts with the first eye command (the pipeline is up); until then the head rests at time 0.
#[derive(Debug, Clone, Default)]
pub struct StimulusClock(Arc<AtomicU64>);

impl StimulusClock {
    /// Starts the stimulus at `now_ns` (non-zero: 0 means "not started").
    pub fn start(&self, now_ns: u64) {
        self.0.store(now_ns.max(1), Ordering::Release);
    }

    pub fn started(&self) -> bool {
        self.0.load(Ordering::Acquire) != 0
    }

    /// Seconds of stimulus time at `now_ns` (0 until it starts).
    pub fn sim_time(&self, now_ns: u64) -> f64 {
        match self.0.load(Ordering::Acquire) {
            0 => 0.0,
            e => now_ns.saturating_sub(e) as f64 * 1e-9,
        }
    }
}

/// What the cycle has published so far (the simulator's heartbeat counters).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub truth: u64,
    pub frames: u64,
    pub neck_commands: u64,
}

/// The cycle's periods, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    pub truth_period_ns: u64,
    pub frame_period_ns: u64,
    /// From an exposure's middle to its frame's publication (sensor readout and USB transfer).
    pub readout_ns: u64,
    /// The first exposure's middle, after the cycle's start.
    pub first_frame_ns: u64,
}

impl Timing {
    /// Truth (and neck commands) at `truth_hz` (1..1000), frames at `fps` (1..120); negative times are 0.
    pub fn new(truth_hz: f64, fps: f64, readout_s: f64, first_frame_s: f64) -> Self {
        Self {
            truth_period_ns: (1e9 / truth_hz.clamp(1.0, 1000.0)) as u64,
            frame_period_ns: (1e9 / fps.clamp(1.0, 120.0)) as u64,
            readout_ns: (readout_s.max(0.0) * 1e9) as u64,
            first_frame_ns: (first_frame_s.max(0.0) * 1e9) as u64,
        }
    }
}

/// One camera exposure waiting for its readout.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exposure {
    pub eye: Eye,
    pub seq: u64,
    /// The exposure's middle: the frame's stamp.
    pub t_ns: u64,
    pub publish_ns: u64,
    /// What the camera saw at `t_ns`: its pose, and where the target was and whether it was hidden.
    pub view: View,
}

/// Where the cycle publishes.
pub trait Outputs {
    type Error;
    fn truth(&mut self, truth: Truth) -> Result<(), Self::Error>;
    fn neck_command(&mut self, command: NeckCommand) -> Result<(), Self::Error>;
    /// A frame whose readout is over: render it at the exposure's pose and publish it.
    fn frame(&mut self, exposure: &Exposure) -> Result<(), Self::Error>;
    fn heartbeat(&mut self, counters: &Counters, started: bool) -> Result<(), Self::Error>;
}

pub struct Cycle {
    plant: Plant,
    clock: StimulusClock,
    timing: Timing,
    next_truth: u64,
    next_exposure: [u64; 2],
    pending: [Option<Exposure>; 2],
    frame_seq: [u64; 2],
    next_beat: u64,
    counters: Counters,
}

impl Cycle {
    /// A cycle starting at `start_ns`: truth and a heartbeat at once, the first exposures `first_frame_ns`
    /// later.
    pub fn new(plant: Plant, clock: StimulusClock, timing: Timing, start_ns: u64) -> Self {
        Self {
            plant,
            clock,
            timing,
            next_truth: start_ns,
            next_exposure: [start_ns + timing.first_frame_ns; 2],
            pending: [None; 2],
            frame_seq: [0; 2],
            next_beat: start_ns,
            counters: Counters::default(),
        }
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// When anything is next due.
    pub fn next_wake(&self) -> u64 {
        [
            self.next_truth,
            self.next_exposure[0],
            self.next_exposure[1],
            self.next_beat,
        ]
        .into_iter()
        .chain(self.pending.iter().flatten().map(|p| p.publish_ns))
        .min()
        .unwrap_or(self.next_truth)
    }

    /// One pass at `now_ns`. `eye_command_seen`: an eye command has arrived (the first starts the
    /// stimulus). `shafts`: the emulated drives' joint angles; a joint without one keeps the plant's own.
    pub fn step<O: Outputs>(
        &mut self,
        now_ns: u64,
        eye_command_seen: bool,
        shafts: &[Option<f64>; JOINTS],
        out: &mut O,
    ) -> Result<(), O::Error> {
        let now = now_ns;
        if eye_command_seen && !self.clock.started() {
            self.clock.start(now);
            tracing::info!("first eye command: stimulus starts");
        }
        let t = self.clock.sim_time(now);
        self.plant.advance_to(t);
        let eyes = [0, 1].map(|e| {
            let base = EYE_JOINT_BASE[e];
            let q = self.plant.eye_in_head(e);
            std::array::from_fn(|j| shafts[base + j].unwrap_or(q[j]))
        });
        self.plant.drive_eyes(eyes);

        if now >= self.next_truth {
            self.next_truth += self.timing.truth_period_ns;
            let mut tr = self.plant.truth();
            tr.t_ns = now;
            out.truth(tr)?;
            // Neck joints 0, 1, 2 are yaw, pitch, roll (pan, tilt, roll: the plant's Zyx head).
            let [roll, pitch, yaw] = self.plant.motion(t).neck_rpy;
            out.neck_command(NeckCommand {
                seq: self.counters.neck_commands,
                t_ns: now,
                angles: [yaw, pitch, roll],
            })?;
            self.counters.truth += 1;
            self.counters.neck_commands += 1;
        }
        for eye in Eye::BOTH {
            let e = eye.index();
            if now >= self.next_exposure[e] {
                // The exposure's middle is now: capture the pose; the frame appears after its readout.
                self.pending[e] = Some(Exposure {
                    eye,
                    seq: self.frame_seq[e],
                    t_ns: now,
                    publish_ns: now + self.timing.readout_ns,
                    view: self.plant.view(eye, now, self.frame_seq[e]),
                });
                self.frame_seq[e] += 1;
                self.next_exposure[e] += self.timing.frame_period_ns;
            }
            if let Some(exposure) = self.pending[e]
                && now >= exposure.publish_ns
            {
                self.pending[e] = None;
                out.frame(&exposure)?;
                self.counters.frames += 1;
            }
        }
        if now >= self.next_beat {
            self.next_beat += HEARTBEAT_PERIOD_NS;
            out.heartbeat(&self.counters, self.clock.started())?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_plant::PlantConfig;
    use gaze_plant::stimulus::{Channel, Component, Stimulus};

    /// What the cycle published, in order.
    #[derive(Debug, Default)]
    struct Recorded {
        truth: Vec<Truth>,
        neck: Vec<NeckCommand>,
        frames: Vec<(Exposure, u64)>,
        beats: Vec<(Counters, bool)>,
        now: u64,
    }

    impl Outputs for Recorded {
        type Error = std::convert::Infallible;
        fn truth(&mut self, truth: Truth) -> Result<(), Self::Error> {
            self.truth.push(truth);
            Ok(())
        }
        fn neck_command(&mut self, command: NeckCommand) -> Result<(), Self::Error> {
            self.neck.push(command);
            Ok(())
        }
        fn frame(&mut self, exposure: &Exposure) -> Result<(), Self::Error> {
            self.frames.push((*exposure, self.now));
            Ok(())
        }
        fn heartbeat(&mut self, counters: &Counters, started: bool) -> Result<(), Self::Error> {
            self.beats.push((*counters, started));
            Ok(())
        }
    }

    const START: u64 = 1_000_000_000;
    const MS: u64 = 1_000_000;

    fn plant() -> Plant {
        let cfg: PlantConfig = gaze_common::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/plant.toml"
        )))
        .unwrap();
        // 10° of neck roll at 0.5 Hz, no settle or ramp.
        let roll = Stimulus::new(
            &[Component::sine(Channel::Roll, 10.0)],
            0.5,
            1.0,
            0.0,
            0.0,
            100.0,
        );
        Plant::new(cfg, roll, 1.0)
    }

    /// 60 Hz truth, 30 fps, 30 ms readout, first exposure 10 ms after the start.
    fn cycle() -> (Cycle, StimulusClock) {
        let clock = StimulusClock::default();
        let timing = Timing::new(60.0, 30.0, 0.03, 0.01);
        (Cycle::new(plant(), clock.clone(), timing, START), clock)
    }

    /// Drives the cycle as gaze-sim does, waking at each `next_wake`, up to `until` (exclusive); an eye
    /// command arrives from `command_at` on.
    fn run(c: &mut Cycle, out: &mut Recorded, until: u64, command_at: Option<u64>) {
        loop {
            let now = c.next_wake();
            if now >= until {
                return;
            }
            out.now = now;
            let seen = command_at.is_some_and(|t| now >= t);
            c.step(now, seen, &[None; JOINTS], out).unwrap();
        }
    }

    #[test]
    fn truth_and_neck_commands_come_at_the_truth_rate_stamped_with_the_bus_time() {
        let (mut c, _) = cycle();
        let mut out = Recorded::default();
        run(&mut c, &mut out, START + 990 * MS, None);
        assert_eq!(out.truth.len(), 60);
        assert_eq!(out.neck.len(), 60);
        let period = 1_000 * MS / 60;
        for (k, (tr, neck)) in out.truth.iter().zip(&out.neck).enumerate() {
            assert_eq!(tr.t_ns, START + k as u64 * period);
            assert_eq!((neck.seq, neck.t_ns), (k as u64, tr.t_ns));
        }
        let n = c.counters();
        assert_eq!((n.truth, n.neck_commands), (60, 60));
    }

    #[test]
    fn the_head_rests_until_the_first_eye_command_then_the_stimulus_plays_from_it() {
        let (mut c, clock) = cycle();
        let mut out = Recorded::default();
        let command_at = START + 500 * MS;
        run(&mut c, &mut out, START + 1_000 * MS, Some(command_at));
        let (before, after): (Vec<&Truth>, Vec<&Truth>) =
            out.truth.iter().partition(|t| t.t_ns < command_at);
        assert!(before.iter().all(|t| t.sim_time_s == 0.0), "{before:?}");
        assert!(
            out.neck
                .iter()
                .filter(|n| n.t_ns < command_at)
                .all(|n| n.angles == [0.0; 3]),
            "the neck rests"
        );
        assert!(clock.started());
        // Stimulus time counts from the first pass that saw the command: the heartbeat's, due at 500 ms.
        for t in &after {
            let expect = (t.t_ns - command_at) as f64 * 1e-9;
            assert!((t.sim_time_s - expect).abs() < 1e-9, "{t:?}");
        }
        // Half a second later the neck is rolled: 10° · sin(2π · 0.5 Hz · 0.5 s) = 10°.
        let late = out.neck.last().unwrap();
        assert!(late.angles[2] > 9f64.to_radians(), "{late:?}");
        assert!(out.beats.last().unwrap().1, "the heartbeat says started");
        assert!(!out.beats[0].1);
    }

    #[test]
    fn each_frame_is_published_one_readout_after_its_exposure_in_order_per_eye() {
        let (mut c, _) = cycle();
        let mut out = Recorded::default();
        run(&mut c, &mut out, START + 990 * MS, None);
        let period = 1_000 * MS / 30;
        for eye in Eye::BOTH {
            let frames: Vec<_> = out.frames.iter().filter(|(x, _)| x.eye == eye).collect();
            // Exposures at 10 ms + k·33.3 ms: those up to 943 ms are published before 990 ms.
            assert_eq!(frames.len(), 29, "{eye:?}");
            for (k, (x, published_at)) in frames.iter().enumerate() {
                assert_eq!(x.seq, k as u64);
                assert_eq!(x.t_ns, START + 10 * MS + k as u64 * period);
                assert_eq!(*published_at, x.t_ns + 30 * MS);
            }
        }
        assert_eq!(c.counters().frames, 58);
    }

    /// The experiment's target changes play on stimulus time: an exposure while the target is hidden
    /// carries it hidden (the renderer leaves it out), and after a step truth and frames have it moved.
    #[test]
    fn frames_and_truth_follow_the_target_changes_on_stimulus_time() {
        use gaze_plant::experiment::TargetChange;
        let changes = [TargetChange {
            at_s: 0.3,
            distance_m: Some(0.5),
            yaw_deg: None,
            pitch_deg: None,
            hidden_s: Some(0.3),
        }];
        let clock = StimulusClock::default();
        let timing = Timing::new(60.0, 30.0, 0.03, 0.01);
        let mid = gaze_plant::rest_midpoint(plant().config());
        let mut c = Cycle::new(plant().with_target_changes(&changes), clock, timing, START);
        let mut out = Recorded::default();
        // At a heartbeat's time, so the stimulus starts exactly then.
        let command_at = START + 100 * MS;
        run(&mut c, &mut out, START + 1_000 * MS, Some(command_at));
        let sim_s = |t_ns: u64| t_ns.saturating_sub(command_at) as f64 * 1e-9;
        let (mut hidden, mut seen_after) = (0, 0);
        for (x, _) in &out.frames {
            let t = sim_s(x.t_ns);
            let inside = x.t_ns >= command_at && (0.3..0.6).contains(&t);
            assert_eq!(x.view.target_visible, !inside, "exposure at {t} s");
            hidden += usize::from(inside);
            if t >= 0.6 {
                assert!(((x.view.target - mid).norm() - 0.5).abs() < 1e-9, "{x:?}");
                seen_after += 1;
            }
        }
        assert!(hidden >= 16 && seen_after >= 10, "{hidden} {seen_after}");
        let last = out.truth.last().unwrap();
        let at = gaze_common::geometry::Vec3::from(last.target_pos);
        assert!(((at - mid).norm() - 0.5).abs() < 1e-9, "{last:?}");
    }

    #[test]
    fn the_eyes_are_where_the_drives_shafts_are_and_keep_their_own_angle_without_one() {
        let (mut c, _) = cycle();
        let mut out = Recorded::default();
        let mut shafts = [None; JOINTS];
        let left = EYE_JOINT_BASE[0];
        shafts[left] = Some(0.1);
        shafts[left + 2] = Some(-0.05);
        c.step(START, false, &shafts, &mut out).unwrap();
        let tr = &out.truth[0];
        assert_eq!(tr.eye_in_head[0][0], 0.1);
        assert_eq!(tr.eye_in_head[0][2], -0.05);
        let own = plant().eye_in_head(0)[1];
        assert_eq!(
            tr.eye_in_head[0][1], own,
            "a joint without a shaft keeps the plant's angle"
        );
        assert_eq!(tr.eye_in_head[1], plant().eye_in_head(1));
    }

    #[test]
    fn heartbeats_come_every_period_with_the_counts_so_far() {
        let (mut c, _) = cycle();
        let mut out = Recorded::default();
        run(&mut c, &mut out, START + 3 * HEARTBEAT_PERIOD_NS, None);
        assert_eq!(out.beats.len(), 3);
        let (first, last) = (out.beats[0].0, out.beats[2].0);
        assert_eq!(
            first.truth, 1,
            "the first beat follows the first truth sample"
        );
        let at = |t: u64| out.truth.iter().filter(|x| x.t_ns <= t).count() as u64;
        assert_eq!(last.truth, at(START + 2 * HEARTBEAT_PERIOD_NS));
    }

    #[test]
    fn the_next_wake_is_the_earliest_thing_due_pending_frames_included() {
        let (mut c, _) = cycle();
        assert_eq!(c.next_wake(), START);
        let mut out = Recorded::default();
        c.step(START, false, &[None; JOINTS], &mut out).unwrap();
        // Next: the exposures at 10 ms (truth at 16.7 ms, heartbeat at 100 ms).
        assert_eq!(c.next_wake(), START + 10 * MS);
        c.step(START + 10 * MS, false, &[None; JOINTS], &mut out)
            .unwrap();
        // Truth at 16.7 ms comes before the pending frames' publication at 40 ms.
        let truth_period = 1_000 * MS / 60;
        assert_eq!(c.next_wake(), START + truth_period);
        c.step(START + truth_period, false, &[None; JOINTS], &mut out)
            .unwrap();
        assert_eq!(c.next_wake(), START + 2 * truth_period, "truth at 33.3 ms");
        c.step(START + 2 * truth_period, false, &[None; JOINTS], &mut out)
            .unwrap();
        assert_eq!(c.next_wake(), START + 40 * MS, "the frames' publication");
    }
}
