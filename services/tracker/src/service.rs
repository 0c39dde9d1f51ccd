//! The tracker service: a `TargetObs` on `target` for every frame (found or not), with depth when both eyes
//! see the target; frames of the wrong size or format are rejected and counted by kind. Generic over where
//! observations and heartbeats go and over the clock (`processing_ns`), so that it is tested without a bus.

use crate::stereo::DepthEstimator;
use crate::{FrameError, Tracker};
use gaze_common::bus::BusError;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{
    EYE_JOINT_BASE, Eye, FrameHeader, Health, MotorState, ProcState, TargetObs,
};
use gaze_common::service_loop::Publish;
use gaze_common::topics::heartbeat::tracker as counter;

/// Counters published in the heartbeat.
#[derive(Debug, Default)]
struct Counters {
    frames: u64,
    found: u64,
    lost: u64,
    bad_format: u64,
    bad_size: u64,
    bad_layout: u64,
    with_depth: u64,
}

impl Counters {
    fn reject(&mut self, e: &FrameError) {
        match e {
            FrameError::Format(_) => self.bad_format += 1,
            FrameError::Size { .. } => self.bad_size += 1,
            FrameError::Stride { .. } | FrameError::Truncated { .. } => self.bad_layout += 1,
        }
    }

    fn rejected(&self) -> u64 {
        self.bad_format + self.bad_size + self.bad_layout
    }
}

/// The tracker service: `T` where observations go, `H` where heartbeats go, `C` the clock (ns).
pub struct TrackerService<T, H, C> {
    tracker: Tracker,
    depth: DepthEstimator,
    target: T,
    health: H,
    clock: C,
    heartbeat: Heartbeat,
    counters: Counters,
    seq: u64,
}

impl<T, H, C> TrackerService<T, H, C>
where
    T: Publish<TargetObs>,
    H: Publish<Health>,
    C: Fn() -> u64,
{
    /// A service that heartbeats as `process`.
    pub fn new(
        tracker: Tracker,
        depth: DepthEstimator,
        process: &str,
        target: T,
        health: H,
        clock: C,
    ) -> Self {
        Self {
            tracker,
            depth,
            target,
            health,
            clock,
            heartbeat: Heartbeat::new(process),
            counters: Counters::default(),
            seq: 0,
        }
    }

    /// The latest encoder angles, for depth.
    pub fn motor_state(&mut self, m: &MotorState) {
        self.depth.set_eye_angles(EYE_JOINT_BASE.map(|b| {
            [
                m.joints[b].angle,
                m.joints[b + 1].angle,
                m.joints[b + 2].angle,
            ]
        }));
    }

    /// One frame of `eye`'s camera, read in place.
    pub fn frame(&mut self, eye: Eye, hdr: &FrameHeader, pixels: &[u8]) -> Result<(), BusError> {
        let start = (self.clock)();
        self.counters.frames += 1;
        let mut obs = match self.tracker.process(hdr, pixels) {
            Ok(obs) => obs,
            Err(e) => {
                self.counters.reject(&e);
                if self.counters.rejected().is_power_of_two() {
                    tracing::warn!(
                        camera = eye.name(),
                        rejected = self.counters.rejected(),
                        "frame rejected: {e}"
                    );
                }
                return Ok(());
            }
        };
        obs.camera = eye.index() as u32;
        let dir = obs
            .found
            .then(|| self.tracker.intrinsics.pixel_to_direction(obs.pixel));
        if let Some(d) = self.depth.observe(eye.index(), obs.t_ns, dir) {
            obs.depth_m = d;
            self.counters.with_depth += 1;
        }
        if obs.found {
            self.counters.found += 1;
        } else {
            self.counters.lost += 1;
        }
        self.seq += 1;
        obs.seq = self.seq;
        obs.processing_ns = (self.clock)().saturating_sub(start);
        self.target.publish(obs)
    }

    /// Sends the heartbeat: starting until the first frame.
    pub fn beat(&mut self) -> Result<(), BusError> {
        let c = &self.counters;
        let state = if c.frames > 0 {
            ProcState::Running
        } else {
            ProcState::Starting
        };
        self.health.publish(self.heartbeat.beat(
            state,
            0,
            &[
                (counter::TRACKER_ID, self.tracker.id as u64),
                (counter::FRAMES, c.frames),
                (counter::FOUND, c.found),
                (counter::LOST, c.lost),
                (counter::REJECTED, c.rejected()),
                (counter::BAD_FORMAT, c.bad_format),
                (counter::BAD_SIZE, c.bad_size),
                (counter::BAD_LAYOUT, c.bad_layout),
                (counter::WITH_DEPTH, c.with_depth),
            ],
        ))
    }

    /// Frames seen and rejected, for the log line at exit.
    pub fn frames(&self) -> (u64, u64) {
        (self.counters.frames, self.counters.rejected())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Algo;
    use crate::stereo::StereoRig;
    use gaze_common::geometry::{Intrinsics, JointOrder};
    use gaze_common::msg::{FOURCC_MJPG, FOURCC_YUYV};
    use std::cell::Cell;
    use std::rc::Rc;

    const W: u32 = 32;
    const H: u32 = 24;

    type Service = TrackerService<Vec<TargetObs>, Vec<Health>, Box<dyn Fn() -> u64>>;

    /// A service whose clock moves 5 µs each time it is read.
    fn service() -> Service {
        let now = Rc::new(Cell::new(0u64));
        let clock = move || {
            now.set(now.get() + 5_000);
            now.get()
        };
        let rig = StereoRig {
            baseline_m: 0.07,
            order: JointOrder::default(),
        };
        TrackerService::new(
            Tracker::new(Algo::Centroid, Intrinsics::from_hfov(W, H, 0.9), 7),
            DepthEstimator::new(rig, 0.01),
            "tracker-centroid-7",
            Vec::new(),
            Vec::new(),
            Box::new(clock),
        )
    }

    fn header(width: u32, fourcc: u32) -> FrameHeader {
        FrameHeader {
            seq: 3,
            t_ns: 42,
            width,
            height: H,
            stride: 2 * width,
            fourcc,
            bytes_used: 2 * width * H,
            ..Default::default()
        }
    }

    fn beat(svc: &mut Service) -> Health {
        svc.beat().unwrap();
        *svc.health.last().unwrap()
    }

    #[test]
    fn every_good_frame_is_an_observation_found_or_not() {
        let mut svc = service();
        assert_eq!(beat(&mut svc).state, ProcState::Starting as u32);
        let dark = vec![0u8; (2 * W * H) as usize];
        svc.frame(Eye::Right, &header(W, FOURCC_YUYV), &dark)
            .unwrap();
        svc.frame(Eye::Right, &header(W, FOURCC_YUYV), &dark)
            .unwrap();
        let o = svc.target[1];
        assert_eq!(
            (o.seq, o.frame_seq, o.t_ns, o.camera, o.tracker_id),
            (2, 3, 42, 1, 7)
        );
        assert!(!o.found);
        assert_eq!(o.processing_ns, 5_000);
        let h = beat(&mut svc);
        assert_eq!(h.state, ProcState::Running as u32);
        assert_eq!(
            (h.counter(counter::FRAMES), h.counter(counter::LOST)),
            (Some(2), Some(2))
        );
    }

    #[test]
    fn wrong_frames_are_not_published_and_are_counted_by_kind() {
        let mut svc = service();
        let px = vec![0u8; (2 * W * H) as usize];
        svc.frame(Eye::Left, &header(W, FOURCC_MJPG), &px).unwrap();
        svc.frame(Eye::Left, &header(W / 2, FOURCC_YUYV), &px)
            .unwrap();
        svc.frame(Eye::Left, &header(W, FOURCC_YUYV), &px[..10])
            .unwrap();
        assert!(svc.target.is_empty());
        let h = beat(&mut svc);
        let c = |n| h.counter(n).unwrap();
        assert_eq!(
            (
                c(counter::BAD_FORMAT),
                c(counter::BAD_SIZE),
                c(counter::BAD_LAYOUT)
            ),
            (1, 1, 1)
        );
        assert_eq!((c(counter::REJECTED), c(counter::FRAMES)), (3, 3));
        assert_eq!(svc.frames(), (3, 3));
    }
}
