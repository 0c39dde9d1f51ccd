//! The camera service: streams one eye's frames from a source into its frame service, heartbeats with its
//! counters, and reopens a V4L2 device that goes away with exponential backoff (a file is replayed once).
//! Stops on SIGTERM/SIGINT.

use crate::config::{CameraConfig, ReopenConfig};
use crate::publish::{FramePublisher, PublishError};
use crate::source::{FrameSource, SourceError};
use crate::v4l_source::V4lSource;
use anyhow::{Context, Result};
use gaze_common::backoff::Backoff;
use gaze_common::bus::{FramePub, Pub};
use gaze_common::clock::now_ns;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{Eye, Health, ProcState};
use gaze_common::service_loop::{HeartbeatPacer, Pause};
use gaze_common::topics::heartbeat::camera as counter;
use std::time::Duration;

/// The process name of `eye`'s camera on the bus and in heartbeats.
pub fn process_name(eye: Eye) -> String {
    format!("camera-{}", eye.name())
}

#[derive(Debug, Default)]
struct Counters {
    frames: u64,
    bad_frames: u64,
    decode_errors: u64,
    timeouts: u64,
    reopens: u64,
}

/// One eye's camera service; `P` is how it sleeps and learns it must stop.
pub struct CameraService<'a, P> {
    eye: Eye,
    out: &'a FramePub,
    health: &'a Pub<Health>,
    pause: P,
    heartbeat: Heartbeat,
    pacer: HeartbeatPacer,
    counters: Counters,
}

impl<'a, P: Pause> CameraService<'a, P> {
    pub fn new(eye: Eye, out: &'a FramePub, health: &'a Pub<Health>, pause: P) -> Self {
        Self {
            eye,
            out,
            health,
            pause,
            heartbeat: Heartbeat::new(&process_name(eye)),
            pacer: HeartbeatPacer::new(0),
            counters: Counters::default(),
        }
    }

    /// Frames published so far.
    pub fn frames(&self) -> u64 {
        self.counters.frames
    }

    /// Streams a file of frames until its end or a termination request.
    pub fn replay(&mut self, source: &mut dyn FrameSource) -> Result<()> {
        let mut publisher = FramePublisher::new(self.eye, source.format());
        match self.stream(source, &mut publisher)? {
            None | Some(SourceError::End) => Ok(()),
            Some(e) => Err(e).context("frame file"),
        }
    }

    /// Captures from the device until a termination request, reopening it whenever it is lost. A device
    /// that cannot serve the configuration is an error: reopening would not help.
    pub fn capture(&mut self, cam: &CameraConfig, reopen: &ReopenConfig) -> Result<()> {
        let mut backoff = Backoff::new(reopen.min_backoff_ms, reopen.max_backoff_ms);
        let mut publisher: Option<FramePublisher> = None;
        loop {
            let mut source = match V4lSource::open(cam) {
                Ok(s) => s,
                Err(SourceError::Negotiation(e)) => {
                    return Err(e).with_context(|| {
                        format!("{}: cannot serve the config", cam.device.display())
                    });
                }
                Err(e) => {
                    let delay = backoff.next_delay_ms();
                    tracing::warn!(retry_ms = delay, "camera unavailable: {e}");
                    self.pacer.reset();
                    self.beat(
                        ProcState::Degraded,
                        publisher.as_ref().map_or(0, |p| p.dropped()),
                    )?;
                    if !self.pause.pause(Duration::from_millis(delay)) {
                        return Ok(());
                    }
                    continue;
                }
            };
            backoff.reset();
            let format = source.format();
            let eye = self.eye;
            let p = publisher.get_or_insert_with(|| FramePublisher::new(eye, format));
            p.source_restarted(format);
            match self.stream(&mut source, p)? {
                None => return Ok(()),
                Some(e) => {
                    self.counters.reopens += 1;
                    tracing::warn!("camera lost, reopening: {e}");
                }
            }
        }
    }

    /// Heartbeat if one is due. `dropped`: frames the source dropped, cumulative.
    fn beat(&mut self, state: ProcState, dropped: u64) -> Result<()> {
        if !self.pacer.due(now_ns()) {
            return Ok(());
        }
        let c = &self.counters;
        self.health.send(self.heartbeat.beat(
            state,
            0,
            &[
                (counter::FRAMES, c.frames),
                (counter::DROPPED, dropped),
                (counter::BAD_FRAMES, c.bad_frames),
                (counter::DECODE_ERRORS, c.decode_errors),
                (counter::TIMEOUTS, c.timeouts),
                (counter::REOPENS, c.reopens),
            ],
        ))?;
        Ok(())
    }

    /// Streams from one opened source until it fails (returned) or a termination request (Ok(None)).
    fn stream(
        &mut self,
        source: &mut dyn FrameSource,
        publisher: &mut FramePublisher,
    ) -> Result<Option<SourceError>> {
        loop {
            if !self.pause.pause(Duration::ZERO) {
                return Ok(None);
            }
            match source.next_frame() {
                Ok(Some(cap)) => match publisher.publish(&cap, self.out) {
                    Ok(_) => self.counters.frames += 1,
                    Err(PublishError::Decode(e)) => {
                        self.counters.decode_errors += 1;
                        tracing::warn!("frame skipped: {e}");
                    }
                    Err(PublishError::Bus(e)) => return Err(e.into()),
                },
                Ok(None) => self.counters.timeouts += 1,
                Err(SourceError::Frame(e)) => {
                    self.counters.bad_frames += 1;
                    tracing::warn!("frame skipped: {e}");
                }
                Err(e) => return Ok(Some(e)),
            }
            self.beat(ProcState::Running, publisher.dropped())?;
        }
    }
}
