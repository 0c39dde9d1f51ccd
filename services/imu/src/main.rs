//! gaze-imu: the Xsens MTx driver. Opens the serial port, configures the device, and publishes an
//! `ImuSample` on `imu` for every MTData frame (`gaze_imu::service`); a device that vanishes or falls silent
//! is reopened with backoff. Stops on SIGTERM/SIGINT.

use anyhow::Result;
use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::topics::{HEALTH, IMU};
use gaze_imu::config::XsensConfig;
use gaze_imu::service::{ImuService, PROCESS, SerialDevice};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Xsens MTx driver: serial MT binary protocol → ImuSample on the bus")]
struct Cli {
    /// Device file (port, baud, output, limits, timing).
    #[arg(long, default_value = "config/devices/xsens.toml")]
    config: PathBuf,
    /// Serial device, instead of the file's `port` (the simulator passes its symlink).
    #[arg(long)]
    port: Option<String>,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    let mut cfg: XsensConfig = gaze_common::config::load(&cli.config)?;
    if let Some(port) = cli.port {
        cfg.port = port;
    }
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, PROCESS)?;
    let (imu, health) = (bus.publisher(&IMU)?, bus.publisher(&HEALTH)?);
    let mut device = SerialDevice {
        port: cfg.port.clone(),
        baud: cfg.baud,
        poll_ms: cfg.timing.poll_ms,
    };
    let mut svc = ImuService::new(cfg, &imu, &health, now_ns);
    tracing::info!(instance = instance.name(), "gaze-imu starting");
    svc.run(&mut device, &mut &bus);
    let published = svc.stop();
    tracing::info!(published, "gaze-imu stopped");
    Ok(())
}
