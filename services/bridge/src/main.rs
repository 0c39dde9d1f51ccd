//! `gaze-bridge --bridge NAME [--config FILE]` runs bridge NAME of the file on the instance named by
//! `GAZE_INSTANCE` until SIGTERM/SIGINT. `--listen`, `--connect` and `--peer-instance` (or
//! `GAZE_BRIDGE_LISTEN`, `GAZE_BRIDGE_CONNECT`, comma-separated, and `GAZE_BRIDGE_PEER_INSTANCE`, for a
//! bridge a process set starts; `GAZE_BRIDGE_STATS` likewise for `--stats`) replace the file's, checked as the file is, so one file serves every host.

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use gaze_bridge::bridge::{self, Options};
use gaze_bridge::config::BridgeFile;
use gaze_common::bus::Instance;
use gaze_common::config::Validate;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "gaze-bridge: topics of an instance to zenoh and back")]
struct Args {
    #[arg(long, default_value = "config/bridge.toml")]
    config: PathBuf,
    /// Which `[bridge.NAME]` of the file to run.
    #[arg(long)]
    bridge: String,
    /// Listen here instead of the file's endpoints (repeat for more), tcp/<ip>:<port>.
    #[arg(long, env = "GAZE_BRIDGE_LISTEN", value_delimiter = ',')]
    listen: Vec<String>,
    /// Connect here instead of the file's endpoints (repeat for more), tcp/<ip>:<port>.
    #[arg(long, env = "GAZE_BRIDGE_CONNECT", value_delimiter = ',')]
    connect: Vec<String>,
    /// Import from this instance's keys instead of the file's `peer_instance`.
    #[arg(long, env = "GAZE_BRIDGE_PEER_INSTANCE")]
    peer_instance: Option<String>,
    /// Publish imported observations as this tracker's (the set's `${TRACKER_ID}`).
    #[arg(long)]
    tracker_id: Option<u32>,
    /// Write each route's figures here at exit (JSON).
    #[arg(long, env = "GAZE_BRIDGE_STATS")]
    stats: Option<PathBuf>,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let file: BridgeFile = gaze_common::config::load(&args.config)?;
    let mut cfg = file
        .get(&args.bridge)
        .map_err(|e| anyhow!("{}: {e}", args.config.display()))?
        .clone();
    if !args.listen.is_empty() {
        cfg.listen = args.listen;
    }
    if !args.connect.is_empty() {
        cfg.connect = args.connect;
    }
    if args.peer_instance.is_some() {
        cfg.peer_instance = args.peer_instance;
    }
    cfg.validate().map_err(|e| {
        anyhow!(
            "{} with the command line's --listen/--connect/--peer-instance: bridge.{}.{}: {}",
            args.config.display(),
            args.bridge,
            e.key,
            e.message
        )
    })?;
    let opts = Options {
        name: args.bridge,
        cfg,
        tracker_id: args.tracker_id,
        stats: args.stats,
    };
    bridge::run(&Instance::from_env()?, &opts).context("bridge")?;
    Ok(())
}
