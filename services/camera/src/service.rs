//! The camera service: streams one eye's frames from a source into its frame service and heartbeats with
//! its counters; a file is replayed once, a V4L2 device is reopened when it goes away.
//!
//! Capture: open the device (`Camera::open`) and stream. No frame for `timeout_ms` is counted as a timeout
//! and the stream kept (a first frame can take longer), up to `after_silence_ms` without one, when the
//! device is closed and reopened as if lost (a camera whose firmware hung); a stream that broke and was
//! restarted in place is counted; a lost device is closed and reopened after a backoff that doubles from `min_backoff_ms` to
//! `max_backoff_ms` and starts over only once a frame has been published since the last open, so a device
//! that opens but cannot stream (ENOSPC) is retried ever more slowly. Health says degraded whenever frames
//! are not flowing: before the first frame, after a timeout, while reopening. A device that cannot be this
//! eye's camera as configured (`OpenError::Refused`) ends the service at the first open; after that, the
//! path may hold another device for a while (replugged elsewhere), which is refused until this eye's camera
//! is back.
//!
//! Generic over the device, the ports, the pause and the clock, so that the whole state machine runs
//! against a scripted driver on a fake clock in the tests.

use crate::camera::Camera;
use crate::config::{CameraConfig, ReopenConfig};
use crate::device::V4l2;
use crate::publish::{FramePublisher, FrameSink, PublishError};
use crate::setup::OpenError;
use crate::source::{FileSource, FrameSource, Next, SourceError};
use anyhow::{Context, Result, bail};
use gaze_common::backoff::Backoff;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{Eye, Health, ProcState};
use gaze_common::service_loop::{HeartbeatPacer, Pause, Publish};
use gaze_common::topics::heartbeat::camera as counter;
use std::time::Duration;

/// The process name of `eye`'s camera on the bus and in heartbeats.
pub fn process_name(eye: Eye) -> String {
    format!("camera-{}", eye.name())
}

#[derive(Debug, Default)]
struct Counters {
    frames: u64,
    dropped: u64,
    bad_frames: u64,
    decode_errors: u64,
    timeouts: u64,
    reopens: u64,
    restarts: u64,
}

/// One eye's camera service: `F` where frames go, `H` where heartbeats go, `C` the clock
/// (CLOCK_MONOTONIC ns).
pub struct CameraService<F, H, C> {
    eye: Eye,
    frames: F,
    health: H,
    clock: C,
    heartbeat: Heartbeat,
    pacer: HeartbeatPacer,
    counters: Counters,
    /// The last wait for a frame gave one (health says running).
    flowing: bool,
}

impl<F: FrameSink, H: Publish<Health>, C: Fn() -> u64> CameraService<F, H, C> {
    pub fn new(eye: Eye, frames: F, health: H, clock: C) -> Self {
        Self {
            eye,
            frames,
            health,
            clock,
            heartbeat: Heartbeat::new(&process_name(eye)),
            pacer: HeartbeatPacer::new(0),
            counters: Counters::default(),
            flowing: false,
        }
    }

    /// Frames published so far.
    pub fn frames(&self) -> u64 {
        self.counters.frames
    }

    /// Streams a file of frames until its end or a termination request.
    pub fn replay(&mut self, source: &mut FileSource, pause: &mut impl Pause) -> Result<()> {
        let mut publisher = FramePublisher::new(self.eye, source.format());
        match self.stream(source, &mut publisher, pause, u64::MAX, u64::MAX)? {
            None | Some(SourceError::End) => Ok(()),
            Some(e) => Err(e).context("frame file"),
        }
    }

    /// Captures from the device until a termination request (see the module comment).
    pub fn capture<D: V4l2>(
        &mut self,
        dev: &mut D,
        cam: &CameraConfig,
        reopen: &ReopenConfig,
        pause: &mut impl Pause,
    ) -> Result<()> {
        let path = cam.device.display();
        let timeout_ns = cam.timeout_ms * 1_000_000;
        let silence_ns = reopen.after_silence_ms * 1_000_000;
        let mut backoff = Backoff::new(reopen.min_backoff_ms, reopen.max_backoff_ms);
        // This eye's camera: configured, or the one found at the first open.
        let mut bus_info = cam.bus_info.clone();
        let mut publisher: Option<FramePublisher> = None;
        loop {
            match Camera::open(dev, cam, bus_info.as_deref()) {
                Ok(mut camera) => {
                    let caps = camera.caps();
                    tracing::info!(
                        device = %path,
                        card = caps.card,
                        driver = caps.driver,
                        bus_info = caps.bus_info,
                        format = ?camera.format(),
                        exposure = ?camera.exposure(),
                        soe_stamp = ?camera.soe_stamp(),
                        "camera opened"
                    );
                    bus_info.get_or_insert_with(|| caps.bus_info.clone());
                    let format = camera.format();
                    let p = publisher.get_or_insert_with(|| FramePublisher::new(self.eye, format));
                    p.source_restarted(format);
                    let frames_before = self.counters.frames;
                    let Some(e) = self.stream(&mut camera, p, pause, timeout_ns, silence_ns)?
                    else {
                        return Ok(());
                    };
                    self.counters.reopens += 1;
                    if self.counters.frames > frames_before {
                        backoff.reset();
                    }
                    tracing::warn!("camera lost, reopening: {e}");
                }
                Err(OpenError::Refused(why)) if publisher.is_none() => bail!("{path}: {why}"),
                Err(OpenError::Refused(why)) => {
                    tracing::error!("{path}: {why}; waiting for this eye's camera")
                }
                Err(e @ OpenError::Failed { .. }) => tracing::warn!("{path}: {e}"),
            }
            self.set_flowing(false);
            if !self.wait(pause, backoff.next_delay_ms())? {
                return Ok(());
            }
        }
    }

    /// Waits `ms` before the next open, heartbeating (degraded, the first at once); false on a termination
    /// request.
    fn wait(&mut self, pause: &mut impl Pause, ms: u64) -> Result<bool> {
        self.pacer.reset();
        self.beat()?;
        let until = (self.clock)() + ms * 1_000_000;
        loop {
            let left = until.saturating_sub((self.clock)());
            if left == 0 {
                return Ok(true);
            }
            if !pause.pause(Duration::from_nanos(left.min(HEARTBEAT_PERIOD_NS))) {
                return Ok(false);
            }
            self.beat()?;
        }
    }

    /// Frames start or stop flowing: the next heartbeat says so at once.
    fn set_flowing(&mut self, flowing: bool) {
        if flowing != self.flowing {
            self.pacer.reset();
        }
        self.flowing = flowing;
    }

    /// Heartbeat if one is due: running while frames flow, else degraded.
    fn beat(&mut self) -> Result<()> {
        if !self.pacer.due((self.clock)()) {
            return Ok(());
        }
        let state = if self.flowing {
            ProcState::Running
        } else {
            ProcState::Degraded
        };
        let c = &self.counters;
        self.health.publish(self.heartbeat.beat(
            state,
            0,
            &[
                (counter::FRAMES, c.frames),
                (counter::DROPPED, c.dropped),
                (counter::BAD_FRAMES, c.bad_frames),
                (counter::DECODE_ERRORS, c.decode_errors),
                (counter::TIMEOUTS, c.timeouts),
                (counter::REOPENS, c.reopens),
                (counter::RESTARTS, c.restarts),
            ],
        ))?;
        Ok(())
    }

    /// Streams from one opened source until it fails or gives no frame for `silence_ns` (returned), or a
    /// termination request (Ok(None)). Waits for a frame in slices of a heartbeat period, so heartbeats go
    /// on whatever `timeout_ns` is.
    fn stream(
        &mut self,
        source: &mut impl FrameSource,
        publisher: &mut FramePublisher,
        pause: &mut impl Pause,
        timeout_ns: u64,
        silence_ns: u64,
    ) -> Result<Option<SourceError>> {
        let mut deadline = (self.clock)().saturating_add(timeout_ns);
        // When the stream began, or its last frame came.
        let mut heard_ns = (self.clock)();
        loop {
            if !pause.pause(Duration::ZERO) {
                return Ok(None);
            }
            let now = (self.clock)();
            let wait = deadline.saturating_sub(now).min(HEARTBEAT_PERIOD_NS);
            match source.next_frame(Duration::from_nanos(wait)) {
                Ok(Next::Frame(cap)) => {
                    heard_ns = (self.clock)();
                    deadline = heard_ns.saturating_add(timeout_ns);
                    match publisher.publish(&cap, &mut self.frames) {
                        Ok(_) => {
                            self.counters.frames += 1;
                            self.set_flowing(true);
                        }
                        Err(PublishError::Decode(e)) => {
                            self.counters.decode_errors += 1;
                            tracing::warn!("frame skipped: {e}");
                        }
                        Err(PublishError::Bus(e)) => return Err(e.into()),
                    }
                    self.counters.dropped = publisher.dropped();
                }
                Ok(Next::Idle) => {
                    let now = (self.clock)();
                    if now >= deadline {
                        self.counters.timeouts += 1;
                        self.set_flowing(false);
                        deadline = now.saturating_add(timeout_ns);
                    }
                    if now.saturating_sub(heard_ns) >= silence_ns {
                        return Ok(Some(SourceError::Silent(silence_ns / 1_000_000)));
                    }
                }
                Ok(Next::Restarted(e)) => {
                    self.counters.restarts += 1;
                    self.set_flowing(false);
                    deadline = (self.clock)().saturating_add(timeout_ns);
                    tracing::warn!("stream restarted after: {e}");
                }
                Err(SourceError::Frame(e)) => {
                    self.counters.bad_frames += 1;
                    tracing::warn!("frame skipped: {e}");
                }
                Err(e) => return Ok(Some(e)),
            }
            self.beat()?;
        }
    }
}

#[cfg(test)]
mod tests;
