//! gaze-tracker: the tracker service. Reads frames in place from `camera/left` and `camera/right`, publishes
//! a `TargetObs` per frame on `target` (`gaze_tracker::service`) and heartbeats on `health`. Stops cleanly
//! on SIGTERM/SIGINT (the WaitSet returns a termination request).

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Ipc};
use gaze_common::clock::now_ns;
use gaze_common::health::HEARTBEAT_PERIOD_NS;
use gaze_common::msg::Eye;
use gaze_common::service_loop;
use gaze_common::topics::{HEALTH, MOTOR_STATE, TARGET};
use gaze_tracker::service::TrackerService;
use gaze_tracker::stereo::{DepthEstimator, StereoRig};
use gaze_tracker::{Algo, Tracker, TrackerConfig};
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

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let cfg: TrackerConfig = gaze_common::config::load(&args.config)?;
    let intrinsics = match args.size {
        Some((w, h)) => cfg.intrinsics.scaled(w, h),
        None => cfg.intrinsics,
    };
    let id = args.id.unwrap_or(args.algo.default_id());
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
    let rig = StereoRig {
        baseline_m: cfg.stereo.baseline_m,
        order: cfg.stereo.joint_order,
    };
    let mut svc = TrackerService::new(
        Tracker::new(args.algo, intrinsics, id),
        DepthEstimator::new(rig, cfg.stereo.max_skew_s),
        &process,
        &target,
        &health,
        now_ns,
    );

    let ws = WaitSetBuilder::new().create::<Ipc>()?;
    let frame_guards = frames
        .iter()
        .map(|(_, s)| ws.attach_notification(s.listener()))
        .collect::<Result<Vec<_>, _>>()?;
    tracing::info!(
        algo = args.algo.name(),
        id,
        instance = instance.name(),
        ?intrinsics,
        "tracker running"
    );

    let beat_period = Duration::from_nanos(HEARTBEAT_PERIOD_NS);
    let result = service_loop::run(&ws, beat_period, &[&target], |wake| {
        motor.drain(|m| svc.motor_state(&m))?;
        for ((eye, sub), guard) in frames.iter().zip(&frame_guards) {
            if !wake.has_event_from(guard) {
                continue;
            }
            let mut send_err = None;
            sub.drain(|hdr, pixels| {
                if let Err(e) = svc.frame(*eye, hdr, pixels) {
                    send_err = Some(e);
                }
            })?;
            if let Some(e) = send_err {
                return Err(e.into());
            }
        }
        if wake.tick().is_some_and(|t| t.heartbeat) {
            svc.beat()?;
        }
        anyhow::Ok(())
    });
    result.context("tracker loop")?;
    let (frames, rejected) = svc.frames();
    tracing::info!(frames, rejected, "tracker stopped");
    Ok(())
}
