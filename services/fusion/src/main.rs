//! gaze-fusion: the 60 Hz service around the control law.
//!
//! Sleeps in a WaitSet on the `imu` and `target` events, each with a deadline. Each IMU sample runs the law
//! and publishes an `EyeCommand` carrying the sample's seq and time. Observations are taken as they come,
//! from the active tracker only. A stream that misses its deadline switches the law to a degraded mode
//! (no IMU → OKR only, no vision → VOR only, neither → hold), and back when it returns; the mode is in every
//! command and in the heartbeat.
//!
//! The active tracker: the supervisor publishes it as the `active_tracker` counter of its heartbeat (see
//! gaze-supervisor's docs). Until a supervisor says so, observations from any tracker are accepted.

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Ipc, run_waitset};
use gaze_common::clock::now_ns;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::ProcState;
use gaze_common::topics::{EYE_COMMAND, HEALTH, IMU, MOTOR_STATE, TARGET, heartbeat};
use gaze_fusion::{Fusion, FusionConfig, Scheme};
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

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
    /// which pauses the stream for at most 2, never trips it).
    #[arg(long, env = "GAZE_VISION_DEADLINE_MS", default_value_t = 270)]
    vision_deadline_ms: u64,
    /// Commands in OKR-only and hold modes (no IMU to pace them) are issued at this rate.
    #[arg(long, default_value_t = 60.0)]
    idle_rate_hz: f64,
}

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

struct Service {
    fusion: Fusion,
    imu_ok: bool,
    vision_ok: bool,
    last_imu_seq: Option<u64>,
    active_tracker: Option<u32>,
    counters: Counters,
}

impl Service {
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

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let cfg: FusionConfig = gaze_common::config::load(&args.config)?;
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, "fusion")?;
    let imu = bus.subscriber(&IMU)?;
    let target = bus.subscriber(&TARGET)?;
    // Polled before every step (no listener): a listener would cost gaze-motor a notification per bus cycle
    // and wake fusion after each one for nothing.
    let motor = bus.polled_subscriber(&MOTOR_STATE)?;
    let health_in = bus.subscriber(&HEALTH)?;
    let commands = bus.publisher(&EYE_COMMAND)?;
    let health_out = bus.publisher(&HEALTH)?;
    let mut heartbeat = Heartbeat::new("fusion");

    let mut svc = Service {
        fusion: Fusion::new(&cfg, args.scheme),
        // Start degraded: nothing has been seen yet; the first sample of each stream brings it in.
        imu_ok: false,
        vision_ok: false,
        last_imu_seq: None,
        active_tracker: None,
        counters: Counters::default(),
    };
    svc.fusion.set_inputs(false, false);

    let ws = WaitSetBuilder::new().create::<Ipc>()?;
    let imu_guard =
        ws.attach_deadline(imu.listener(), Duration::from_millis(args.imu_deadline_ms))?;
    let target_guard = ws.attach_deadline(
        target.listener(),
        Duration::from_millis(args.vision_deadline_ms),
    )?;
    let health_guard = ws.attach_notification(health_in.listener())?;
    let idle_period = Duration::from_secs_f64(1.0 / args.idle_rate_hz.clamp(1.0, 1000.0));
    let tick_guard = ws.attach_interval(idle_period)?;
    let mut last_beat = 0u64;
    tracing::info!(scheme = ?args.scheme, instance = instance.name(), "fusion running");

    let result = run_waitset(&ws, |id| -> anyhow::Result<()> {
        motor.drain(|st| svc.fusion.motor_state(&st))?;
        if id.has_event_from(&imu_guard) {
            imu.drain(|s| {
                if let Some(prev) = svc.last_imu_seq
                    && s.seq != prev + 1
                {
                    svc.counters.imu_gaps += 1;
                }
                svc.last_imu_seq = Some(s.seq);
                svc.counters.imu_samples += 1;
                if !svc.imu_ok {
                    svc.set_inputs(true, svc.vision_ok);
                }
                let mut cmd = svc.fusion.step_imu(&s);
                cmd.published_ns = now_ns();
                if commands.send(cmd).is_ok() {
                    svc.counters.commands += 1;
                }
            })?;
        } else if id.has_missed_deadline(&imu_guard) {
            svc.set_inputs(false, svc.vision_ok);
        }
        if id.has_event_from(&target_guard) {
            target.drain(|obs| {
                if svc.active_tracker.is_some_and(|a| a != obs.tracker_id) {
                    svc.counters.foreign_observations += 1;
                    return;
                }
                svc.counters.observations += 1;
                if obs.found && !svc.vision_ok {
                    svc.set_inputs(svc.imu_ok, true);
                }
                svc.fusion.observe(&obs);
            })?;
        } else if id.has_missed_deadline(&target_guard) {
            svc.set_inputs(svc.imu_ok, false);
        }
        if id.has_event_from(&health_guard) {
            health_in.drain(|h| {
                if h.name.as_str() == heartbeat::SUPERVISOR
                    && let Some(a) = h.counter(heartbeat::ACTIVE_TRACKER)
                {
                    svc.active_tracker = Some(a as u32);
                }
            })?;
        }
        if id.has_event_from(&tick_guard) {
            let now = now_ns();
            if !svc.imu_ok {
                let mut cmd = svc.fusion.step_without_imu(now);
                cmd.published_ns = now;
                if commands.send(cmd).is_ok() {
                    svc.counters.commands += 1;
                }
            }
            if now.saturating_sub(last_beat) >= HEARTBEAT_PERIOD_NS {
                last_beat = now;
                let mode = svc.fusion.mode();
                let state = if svc.imu_ok && svc.vision_ok {
                    ProcState::Running
                } else {
                    ProcState::Degraded
                };
                let c = &svc.counters;
                let beat = heartbeat.beat(
                    state,
                    mode as u32,
                    &[
                        ("imu_samples", c.imu_samples),
                        ("imu_gaps", c.imu_gaps),
                        ("observations", c.observations),
                        ("foreign_obs", c.foreign_observations),
                        ("commands", c.commands),
                        ("imu_losses", c.imu_losses),
                        ("vision_losses", c.vision_losses),
                        (
                            heartbeat::ACTIVE_TRACKER,
                            svc.active_tracker.map_or(u64::MAX, u64::from),
                        ),
                    ],
                );
                health_out.send(beat)?;
                // Late subscribers (a restarted recorder) are connected at the heartbeat rate.
                commands.update_connections()?;
            }
        }
        Ok(())
    });
    result.context("fusion loop")?;
    tracing::info!("fusion stopped");
    Ok(())
}
