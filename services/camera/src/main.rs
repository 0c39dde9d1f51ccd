//! gaze-camera: one eye's camera → `camera/left` or `camera/right`.
//!
//! Captures from the configured V4L2 device (or, with `--file`, replays a file of frames through the same
//! publishing path), publishes each frame in a slot loaned from shared memory, heartbeats on `health`, and
//! reopens a device that goes away with exponential backoff (`gaze_camera::service`). Stops cleanly on
//! SIGTERM/SIGINT.

use anyhow::Result;
use clap::Parser;
use gaze_camera::config::CamerasConfig;
use gaze_camera::device::kernel::KernelDevice;
use gaze_camera::service::{CameraService, process_name};
use gaze_camera::source::{Encoding, FileSource, StreamFormat};
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::msg::Eye;
use gaze_common::topics::HEALTH;
use std::path::PathBuf;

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
    let bus = Bus::open(&instance, &process_name(eye))?;
    let health = bus.publisher(&HEALTH)?;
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
    // The segment is sized for the configured frame as published (packed YUYV, whatever is captured: the
    // device must grant the configured size).
    let out = bus.frame_publisher(eye, format.published_bytes())?;
    let mut svc = CameraService::new(eye, &out, &health, now_ns);
    let mut pause = &bus;

    if let Some(path) = &args.file {
        let mut source = FileSource::open(path, format, cam.fps, args.repeat)?;
        tracing::info!(file = %path.display(), frames = source.frame_count(), service = out.service(), "replaying");
        svc.replay(&mut source, &mut pause)?;
    } else {
        svc.capture(&mut KernelDevice::default(), &cam, &cfg.reopen, &mut pause)?;
    }
    tracing::info!(frames = svc.frames(), "camera stopped");
    Ok(())
}
