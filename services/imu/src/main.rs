//! gaze-imu: the Xsens MTx driver. Opens the serial port, configures the device, and publishes an
//! `ImuSample` on `imu` for every MTData frame (`gaze_imu::service`); a device that vanishes or falls silent
//! is reopened with backoff. Stops on SIGTERM/SIGINT.

use anyhow::Result;
use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::topics::{HEALTH, IMU};
use gaze_imu::config::{OrientationForm, Overrides, XsensConfig};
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
    /// Line rate, instead of the file's `baud` (the simulated set passes none: set it in the environment).
    #[arg(long, env = "GAZE_IMU_BAUD")]
    baud: Option<u32>,
    /// Output rate, instead of the file's `output.rate_hz`.
    #[arg(long, env = "GAZE_IMU_RATE_HZ")]
    rate_hz: Option<f64>,
    /// Orientation form, instead of the file's `output.orientation`.
    #[arg(long, env = "GAZE_IMU_ORIENTATION", value_enum)]
    orientation: Option<OrientationForm>,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    let overrides = Overrides {
        port: cli.port,
        baud: cli.baud,
        rate_hz: cli.rate_hz,
        orientation: cli.orientation,
    };
    let cfg = XsensConfig::load_with(&cli.config, &overrides)?;
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, PROCESS)?;
    let (imu, health) = (bus.publisher(&IMU)?, bus.publisher(&HEALTH)?);
    let mut device = SerialDevice {
        port: cfg.port.clone(),
        poll_ms: cfg.timing.poll_ms,
    };
    let mut svc = ImuService::new(cfg, &imu, &health, now_ns);
    tracing::info!(instance = instance.name(), "gaze-imu starting");
    svc.run(&mut device, &mut &bus);
    let published = svc.stop();
    tracing::info!(published, "gaze-imu stopped");
    Ok(())
}
