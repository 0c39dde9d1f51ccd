//! `gaze-view [--config FILE]` serves the instance named by `GAZE_INSTANCE` to Foxglove or Lichtblick until
//! SIGTERM/SIGINT.

use anyhow::Result;
use clap::Parser;
use gaze_common::bus::Instance;
use gaze_view::config::ViewConfig;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "gaze-view: the running set on a Foxglove WebSocket server")]
struct Args {
    #[arg(long, default_value = "config/view.toml")]
    config: PathBuf,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let cfg: ViewConfig = gaze_common::config::load(&args.config)?;
    gaze_view::live::serve(&Instance::from_env()?, &cfg)?;
    Ok(())
}
