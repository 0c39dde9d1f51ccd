//! gaze-camera: one eye's camera → `camera/left` or `camera/right`.
//!
//! Captures from the configured V4L2 device (or, with `--file`, replays a file of frames through the same
//! publishing path), publishes each frame in a slot loaned from shared memory, heartbeats on `health`, and
//! reopens a device that goes away with exponential backoff. Stops cleanly on SIGTERM/SIGINT.

use anyhow::{Context, Result};
use clap::Parser;
use gaze_camera::buffer::Backoff;
use gaze_camera::config::CamerasConfig;
use gaze_camera::publish::{FramePublisher, PublishError};
use gaze_camera::source::{Encoding, FileSource, FrameSource, SourceError, StreamFormat};
use gaze_camera::v4l_source::V4lSource;
use gaze_common::bus::{Bus, FramePub, Instance, Pub};
use gaze_common::clock::now_ns;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{Eye, Health, ProcState};
use gaze_common::topics::HEALTH;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "gaze-camera: V4L2 capture published on the camera services")]
struct Args {
    #[arg(long, value_enum)]
    eye: EyeArg,
    #[arg(long, default_value = "config/cameras.toml")]
    config: PathBuf,
    /// Replay this file of frames instead of capturing (size and rate from the eye's config).
    #[arg(long)]
    file: Option<PathBuf>,
    /// Encoding of `--file`: raw YUYV frames back to back, or a Motion-JPEG stream.
    #[arg(long, value_enum, default_value = "yuyv")]
    file_format: FileFormat,
    /// Start the file over at its end (else exit when it is done).
    #[arg(long)]
    repeat: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum EyeArg {
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum FileFormat {
    Yuyv,
    Mjpg,
}

#[derive(Debug, Default)]
struct Counters {
    frames: u64,
    bad_frames: u64,
    decode_errors: u64,
    timeouts: u64,
    reopens: u64,
}

struct Service {
    bus: Bus,
    eye: Eye,
    health: Pub<Health>,
    heartbeat: Heartbeat,
    last_beat: u64,
    counters: Counters,
}

impl Service {
    /// Heartbeat if one is due. `dropped`: frames the source dropped, cumulative.
    fn beat(&mut self, state: ProcState, dropped: u64) -> Result<()> {
        let now = now_ns();
        if now.saturating_sub(self.last_beat) < HEARTBEAT_PERIOD_NS {
            return Ok(());
        }
        self.last_beat = now;
        let c = &self.counters;
        self.health.send(self.heartbeat.beat(
            state,
            0,
            &[
                ("frames", c.frames),
                ("dropped", dropped),
                ("bad_frames", c.bad_frames),
                ("decode_errors", c.decode_errors),
                ("timeouts", c.timeouts),
                ("reopens", c.reopens),
            ],
        ))?;
        Ok(())
    }

    /// False once SIGTERM/SIGINT arrived; otherwise sleeps up to `d` (in steps, to stay responsive).
    fn wait(&self, d: Duration) -> bool {
        self.bus.node().wait(d).is_ok()
    }

    /// Streams from one opened source until it fails (returned) or a termination request (Ok(None)).
    fn stream(
        &mut self,
        source: &mut dyn FrameSource,
        publisher: &mut FramePublisher,
        out: &FramePub,
    ) -> Result<Option<SourceError>> {
        loop {
            if !self.wait(Duration::ZERO) {
                return Ok(None);
            }
            match source.next_frame() {
                Ok(Some(cap)) => match publisher.publish(&cap, out) {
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

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let cfg: CamerasConfig = gaze_common::config::load(&args.config)?;
    let eye = match args.eye {
        EyeArg::Left => Eye::Left,
        EyeArg::Right => Eye::Right,
    };
    let cam = cfg.camera(eye).clone();
    let instance = Instance::from_env()?;
    let name = format!("camera-{}", eye.name());
    let bus = Bus::open(&instance, &name)?;
    let health = bus.publisher(&HEALTH)?;
    let mut svc = Service {
        bus,
        eye,
        health,
        heartbeat: Heartbeat::new(&name),
        last_beat: 0,
        counters: Counters::default(),
    };
    // The segment is sized for the configured frame: YUYV at 2 bytes a pixel (MJPG is decoded to it).
    let out = svc
        .bus
        .frame_publisher(eye, cam.width as usize * cam.height as usize * 2)?;

    if let Some(path) = &args.file {
        let encoding = match args.file_format {
            FileFormat::Yuyv => Encoding::Yuyv {
                stride: 2 * cam.width,
            },
            FileFormat::Mjpg => Encoding::Mjpg,
        };
        let format = StreamFormat {
            width: cam.width,
            height: cam.height,
            encoding,
        };
        let mut source = FileSource::open(path, format, cam.fps, args.repeat)?;
        let mut publisher = FramePublisher::new(svc.eye, format);
        tracing::info!(file = %path.display(), frames = source.frame_count(), service = out.service(), "replaying");
        match svc.stream(&mut source, &mut publisher, &out)? {
            None | Some(SourceError::End) => {}
            Some(e) => return Err(e).context("frame file"),
        }
        tracing::info!(frames = svc.counters.frames, "camera stopped");
        return Ok(());
    }

    let mut backoff = Backoff::new(cfg.reopen.min_backoff_ms, cfg.reopen.max_backoff_ms);
    let mut publisher: Option<FramePublisher> = None;
    loop {
        let mut source = match V4lSource::open(&cam) {
            Ok(s) => s,
            Err(SourceError::Negotiation(e)) => {
                return Err(e)
                    .with_context(|| format!("{}: cannot serve the config", cam.device.display()));
            }
            Err(e) => {
                let delay = backoff.next_delay_ms();
                tracing::warn!(retry_ms = delay, "camera unavailable: {e}");
                svc.last_beat = 0;
                svc.beat(
                    ProcState::Degraded,
                    publisher.as_ref().map_or(0, |p| p.dropped()),
                )?;
                if !svc.wait(Duration::from_millis(delay)) {
                    break;
                }
                continue;
            }
        };
        backoff.reset();
        let format = source.format();
        let p = publisher.get_or_insert_with(|| FramePublisher::new(eye, format));
        p.source_restarted(format);
        let ended = svc.stream(&mut source, p, &out)?;
        match ended {
            None => break,
            Some(e) => {
                svc.counters.reopens += 1;
                tracing::warn!("camera lost, reopening: {e}");
            }
        }
    }
    tracing::info!(frames = svc.counters.frames, "camera stopped");
    Ok(())
}
