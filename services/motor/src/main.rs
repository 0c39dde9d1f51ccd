//! gaze-motor: `eye_command` and `neck_command` in, the Faulhaber bus out, `motor_state` and `health` back.
//!
//! Sleeps in a WaitSet on the command listeners (with a deadline on the eye commands) and a heartbeat
//! interval; what each wake-up does is `gaze_motor::service`. On SIGTERM it leaves the drives enabled,
//! holding their last target. With `--safe-state` it only leaves every drive in that state and exits
//! (`gaze_motor::safe_state`).

use anyhow::Context;
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Ipc};
use gaze_common::clock::now_ns;
use gaze_common::health::HEARTBEAT_PERIOD_NS;
use gaze_common::service_loop;
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, NECK_COMMAND};
use gaze_motor::config::MotorConfig;
use gaze_motor::driver::Driver;
use gaze_motor::safe_state::{self, SafeState};
use gaze_motor::service::{Inbox, MotorService, PROCESS};
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "The Faulhaber MCDC 3003 motor bus service")]
struct Args {
    /// Motor bus configuration.
    #[arg(long, default_value = "config/devices/motors.toml")]
    config: PathBuf,
    /// Serial device, overriding the configuration's `port` (e.g. the emulator's RUN_DIR/motors.tty).
    #[arg(long)]
    port: Option<PathBuf>,
    /// Leaves every drive in this state and exits (0 when each confirmed it); the bus must be free.
    #[arg(long, value_enum)]
    safe_state: Option<SafeState>,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let mut cfg: MotorConfig = gaze_common::config::load(&args.config)?;
    if let Some(p) = args.port {
        cfg.port = p;
    }
    if let Some(state) = args.safe_state {
        return safe_state::run(&cfg, state);
    }
    let instance = Instance::from_env()?;
    let mut driver = Driver::open(&cfg)?;
    driver.init().context("initialising the drives")?;
    tracing::info!(port = %cfg.port.display(), baud = cfg.baud, drives = cfg.nodes.len(), "drives enabled");

    let bus = Bus::open(&instance, PROCESS)?;
    let (eye_sub, neck_sub) = (
        bus.subscriber(&EYE_COMMAND)?,
        bus.subscriber(&NECK_COMMAND)?,
    );
    let (mut eye, mut neck) = (&eye_sub, &neck_sub);
    let state_pub = bus.publisher(&MOTOR_STATE)?;
    let health_pub = bus.publisher(&HEALTH)?;
    let deadline_ns = cfg.deadline_ns();
    let mut svc = MotorService::new(driver, deadline_ns, &state_pub, &health_pub, now_ns);
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let g_eye = ws
        .attach_deadline(eye.listener(), Duration::from_nanos(deadline_ns))
        .map_err(|e| anyhow::anyhow!("attach eye_command: {e:?}"))?;
    let g_neck = ws
        .attach_notification(neck.listener())
        .map_err(|e| anyhow::anyhow!("attach neck_command: {e:?}"))?;

    let beat_period = Duration::from_nanos(HEARTBEAT_PERIOD_NS);
    let run = service_loop::run(&ws, beat_period, &[&state_pub], |wake| {
        if wake.has_event_from(&g_eye) {
            svc.eye_commands(&mut eye)?;
        } else if wake.has_missed_deadline(&g_eye) {
            svc.missed_deadline()?;
        }
        if wake.has_event_from(&g_neck)
            && let Some(c) = neck.newest()?
        {
            svc.neck_command(c.value)?;
        }
        if wake.tick().is_some_and(|t| t.heartbeat) {
            svc.beat();
        }
        anyhow::Ok(())
    });
    let run = run.context("motor bus")?;
    tracing::info!(
        ?run,
        "stopping: the drives stay enabled, holding their last target"
    );
    svc.beat();
    Ok(())
}
