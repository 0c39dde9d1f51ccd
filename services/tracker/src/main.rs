//! gaze-tracker: the tracker service. Reads frames in place from `camera/left` and `camera/right`, publishes
//! a `TargetObs` per frame on `target` (found or not), with depth when both eyes see the target, and
//! heartbeats on `health`. Frames of the wrong size or format are rejected and counted. Stops cleanly on
//! SIGTERM/SIGINT (the WaitSet returns a termination request).

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Ipc, run_waitset};
use gaze_common::clock::now_ns;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{EYE_JOINT_BASE, Eye, ProcState};
use gaze_common::topics::{HEALTH, MOTOR_STATE, TARGET};
use gaze_tracker::stereo::{DepthEstimator, StereoRig};
use gaze_tracker::{Algo, FrameError, Tracker, TrackerConfig};
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "gaze-tracker: finds the target in camera frames and publishes TargetObs")]
struct Args {
    #[arg(long, value_enum, default_value = "triangle")]
    algo: Algo,
    /// Tracker id on the bus (default: 1 for centroid, 2 for triangle).
    #[arg(long)]
    id: Option<u32>,
    #[arg(long, default_value = "config/tracker.toml")]
    config: PathBuf,
    /// Cameras to track: left, right or both (both also gives depth).
    #[arg(long, default_value = "both")]
    cameras: Cameras,
    /// Frames arrive at this size instead of the calibrated one (the same camera, scaled readout), WxH.
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Cameras {
    Left,
    Right,
    Both,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or("expected WxH, e.g. 640x480")?;
    let w: u32 = w.parse().map_err(|e| format!("width: {e}"))?;
    let h: u32 = h.parse().map_err(|e| format!("height: {e}"))?;
    if w < 2 || h < 1 || !w.is_multiple_of(2) {
        return Err("width must be even and at least 2, height at least 1".into());
    }
    Ok((w, h))
}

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

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let cfg: TrackerConfig = gaze_common::config::load(&args.config)?;
    let intrinsics = match args.size {
        Some((w, h)) => cfg.intrinsics.scaled(w, h),
        None => cfg.intrinsics,
    };
    let id = args.id.unwrap_or(args.algo.default_id());
    let tracker = Tracker::new(args.algo, intrinsics, id);
    let eyes: &[Eye] = match args.cameras {
        Cameras::Left => &[Eye::Left],
        Cameras::Right => &[Eye::Right],
        Cameras::Both => &Eye::BOTH,
    };

    let instance = Instance::from_env()?;
    let process = format!("tracker-{}-{id}", args.algo.name());
    let bus = Bus::open(&instance, &process)?;
    let frames: Vec<_> = eyes
        .iter()
        .map(|&e| bus.frame_subscriber(e).map(|s| (e, s)))
        .collect::<Result<_, _>>()?;
    // Polled at every wake-up (the latest encoder angles are all it needs): a listener would cost gaze-motor
    // a notification per cycle and wake this process at 60 Hz for nothing.
    let motor = bus.polled_subscriber(&MOTOR_STATE)?;
    let target = bus.publisher(&TARGET)?;
    let health = bus.publisher(&HEALTH)?;
    let mut heartbeat = Heartbeat::new(&process);
    let mut depth = DepthEstimator::new(
        StereoRig {
            baseline_m: cfg.stereo.baseline_m,
            order: cfg.stereo.joint_order,
        },
        cfg.stereo.max_skew_s,
    );

    let ws = WaitSetBuilder::new().create::<Ipc>()?;
    let frame_guards = frames
        .iter()
        .map(|(_, s)| ws.attach_notification(s.listener()))
        .collect::<Result<Vec<_>, _>>()?;
    let beat_guard = ws.attach_interval(Duration::from_nanos(HEARTBEAT_PERIOD_NS))?;
    let mut counters = Counters::default();
    let mut seq = 0u64;
    tracing::info!(
        algo = args.algo.name(),
        id,
        instance = instance.name(),
        ?intrinsics,
        "tracker running"
    );

    let result = run_waitset(&ws, |att| -> anyhow::Result<()> {
        motor.drain(|m| {
            depth.set_eye_angles(EYE_JOINT_BASE.map(|b| {
                [
                    m.joints[b].angle,
                    m.joints[b + 1].angle,
                    m.joints[b + 2].angle,
                ]
            }))
        })?;
        for ((eye, sub), guard) in frames.iter().zip(&frame_guards) {
            if !att.has_event_from(guard) {
                continue;
            }
            let mut send_err = None;
            sub.drain(|hdr, pixels| {
                let start = now_ns();
                counters.frames += 1;
                let mut obs = match tracker.process(hdr, pixels) {
                    Ok(obs) => obs,
                    Err(e) => {
                        counters.reject(&e);
                        if counters.rejected().is_power_of_two() {
                            tracing::warn!(
                                camera = eye.name(),
                                rejected = counters.rejected(),
                                "frame rejected: {e}"
                            );
                        }
                        return;
                    }
                };
                obs.camera = eye.index() as u32;
                let dir = obs.found.then(|| intrinsics.pixel_to_direction(obs.pixel));
                if let Some(d) = depth.observe(eye.index(), obs.t_ns, dir) {
                    obs.depth_m = d;
                    counters.with_depth += 1;
                }
                if obs.found {
                    counters.found += 1;
                } else {
                    counters.lost += 1;
                }
                seq += 1;
                obs.seq = seq;
                obs.processing_ns = now_ns().saturating_sub(start);
                if let Err(e) = target.send(obs) {
                    send_err = Some(e);
                }
            })?;
            if let Some(e) = send_err {
                return Err(e.into());
            }
        }
        if att.has_event_from(&beat_guard) {
            let c = &counters;
            let state = if c.frames > 0 {
                ProcState::Running
            } else {
                ProcState::Starting
            };
            health.send(heartbeat.beat(
                state,
                0,
                &[
                    ("tracker_id", id as u64),
                    ("frames", c.frames),
                    ("found", c.found),
                    ("lost", c.lost),
                    ("rejected", c.rejected()),
                    ("bad_format", c.bad_format),
                    ("bad_size", c.bad_size),
                    ("bad_layout", c.bad_layout),
                    ("with_depth", c.with_depth),
                ],
            ))?;
            // Late subscribers (a restarted fusion or recorder) are connected at the heartbeat rate.
            target.update_connections()?;
        }
        Ok(())
    });
    result.context("tracker loop")?;
    tracing::info!(
        frames = counters.frames,
        rejected = counters.rejected(),
        "tracker stopped"
    );
    Ok(())
}
