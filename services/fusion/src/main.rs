//! gaze-fusion: the 60 Hz service around the control law.
//!
//! Sleeps in a WaitSet on the `imu` and `target` events, each with a deadline, and a tick at the idle rate;
//! `motor_state` and the supervisor's `active_tracker` are polled at every wake-up. What each wake-up does
//! is `gaze_fusion::service`.

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Ipc};
use gaze_common::clock::now_ns;
use gaze_common::service_loop;
use gaze_common::topics::{ACTIVE_TRACKER, EYE_COMMAND, HEALTH, IMU, MOTOR_STATE, TARGET};
use gaze_fusion::service::{FusionService, PROCESS};
use gaze_fusion::{Fusion, FusionConfig, Scheme, learnt};
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::{Duration, SystemTime};

/// The learnt state is written every this many heartbeats (a second).
const LEARNT_EVERY_BEATS: u64 = 10;

#[derive(Parser, Debug)]
#[command(about = "gaze-fusion: the reflexes as a 60 Hz service")]
struct Args {
    /// Control-law parameters.
    #[arg(long, default_value = "config/fusion.toml")]
    config: PathBuf,
    /// Scheme: off, okr, vor, paper, best (a live experiment sets GAZE_SCHEME for the whole set).
    #[arg(long, env = "GAZE_SCHEME", default_value = "best")]
    scheme: Scheme,
    /// The IMU is lost when no sample arrives for this long (3 periods at 60 Hz).
    #[arg(long, env = "GAZE_IMU_DEADLINE_MS", default_value_t = 50)]
    imu_deadline_ms: u64,
    /// Vision is lost when no observation arrives for this long (4 frame periods at 15 fps: a tracker swap,
    /// which pauses the stream for at most 2, never trips it). A tracker that publishes without finding the
    /// target is alive: the law counts its frames instead (`[vision] lost_after_frames` in the config).
    #[arg(long, env = "GAZE_VISION_DEADLINE_MS", default_value_t = 270)]
    vision_deadline_ms: u64,
    /// Commands in OKR-only and hold modes (no IMU to pace them) are issued at this rate.
    #[arg(long, default_value_t = 60.0)]
    idle_rate_hz: f64,
    /// No command goes out until a motor state tells where the drives hold the eyes, or for this long
    /// (10 of the motor's heartbeat periods: a running motor is heard from long before); then the first
    /// command starts from the home pose.
    #[arg(long, env = "GAZE_MOTOR_WAIT_MS", default_value_t = 1000)]
    motor_wait_ms: u64,
    /// Where `best` keeps what it has learnt of the robot (`gaze_fusion::learnt`): written once a second,
    /// taken over at start if it is under a minute old. None: every start learns afresh.
    #[arg(long)]
    learnt: Option<PathBuf>,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let cfg: FusionConfig = gaze_common::config::load(&args.config)?;
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, PROCESS)?;
    let imu = bus.subscriber(&IMU)?;
    let target = bus.subscriber(&TARGET)?;
    // Polled before every step (no listener): a listener would cost gaze-motor a notification per bus cycle
    // and wake fusion after each one for nothing.
    let motor = bus.polled_subscriber(&MOTOR_STATE)?;
    // Changes a few times a run: polled as well.
    let active_tracker = bus.polled_subscriber(&ACTIVE_TRACKER)?;
    let commands = bus.publisher(&EYE_COMMAND)?;
    let health_out = bus.publisher(&HEALTH)?;
    let mut fusion = Fusion::new(&cfg, args.scheme);
    if let Some(path) = &args.learnt {
        match learnt::read(path, SystemTime::now(), learnt::MAX_AGE) {
            Ok(Some(l)) if fusion.adopt(&l) => {
                tracing::info!(?l, "taking over what the last run learnt")
            }
            Ok(Some(l)) => tracing::warn!(?l, "a learnt state no robot has: learning afresh"),
            Ok(None) => {}
            Err(e) => tracing::warn!("{e}: learning afresh"),
        }
    }
    let motor_wait_ns = args.motor_wait_ms.saturating_mul(1_000_000);
    let mut svc = FusionService::new(fusion, &commands, &health_out, now_ns, motor_wait_ns);

    let ws = WaitSetBuilder::new().create::<Ipc>()?;
    let imu_guard =
        ws.attach_deadline(imu.listener(), Duration::from_millis(args.imu_deadline_ms))?;
    let target_guard = ws.attach_deadline(
        target.listener(),
        Duration::from_millis(args.vision_deadline_ms),
    )?;
    let idle_period = Duration::from_secs_f64(1.0 / args.idle_rate_hz.clamp(1.0, 1000.0));
    tracing::info!(scheme = ?args.scheme, instance = instance.name(), "fusion running");

    let writer = args
        .learnt
        .clone()
        .map(learnt::Writer::start)
        .transpose()
        .context("the learnt state's writer thread")?;
    let mut beats = 0u64;
    let result = service_loop::run(&ws, idle_period, &[&commands], |wake| {
        motor.drain(|st| svc.motor_state(&st))?;
        active_tracker.drain(|a| svc.active_tracker(&a))?;
        if wake.has_event_from(&imu_guard) {
            imu.drain(|s| svc.imu_sample(&s))?;
        } else if wake.has_missed_deadline(&imu_guard) {
            svc.imu_lost();
        }
        if wake.has_event_from(&target_guard) {
            target.drain(|obs| svc.observation(&obs))?;
        } else if wake.has_missed_deadline(&target_guard) {
            svc.vision_lost();
        }
        if let Some(tick) = wake.tick() {
            svc.tick(tick.now_ns);
            if tick.heartbeat {
                svc.beat()?;
                beats += 1;
                if let Some(w) = &writer
                    && beats.is_multiple_of(LEARNT_EVERY_BEATS)
                {
                    w.offer(svc.learnt());
                }
            }
        }
        anyhow::Ok(())
    });
    result.context("fusion loop")?;
    tracing::info!("fusion stopped");
    Ok(())
}
