//! `gaze-recorder [record] [--out FILE]` records the instance named by `GAZE_INSTANCE` until SIGTERM;
//! `gaze-recorder report RUN.mcap [--out DIR]` writes metrics.json and plots from a recording.

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use gaze_common::topics::Instance;
use gaze_recorder::recorder::{RecordOptions, record};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    about = "Records a gaze instance to MCAP; reports on a recording",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    record: RecordArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Record until SIGTERM/SIGINT (the default).
    Record(RecordArgs),
}

#[derive(Args, Clone)]
struct RecordArgs {
    /// Output file (default: runs/<instance>/recording-<unix seconds>.mcap).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Camera frames recorded per second and camera (0: none).
    #[arg(long, default_value_t = 2.0)]
    frame_hz: f64,
    /// Records the writer may fall behind by before the recorder drops (and counts) them.
    #[arg(long, default_value_t = 4096)]
    queue: usize,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    match cli.command {
        None => run_record(cli.record),
        Some(Command::Record(args)) => run_record(args),
    }
}

fn run_record(args: RecordArgs) -> anyhow::Result<()> {
    let instance = Instance::from_env()?;
    anyhow::ensure!(args.queue > 0, "--queue must be at least 1");
    anyhow::ensure!(
        args.frame_hz >= 0.0 && args.frame_hz.is_finite(),
        "--frame-hz must be ≥ 0"
    );
    let out = args.out.unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        PathBuf::from(format!("runs/{}/recording-{secs}.mcap", instance.name()))
    });
    let opts = RecordOptions {
        out: out.clone(),
        frame_hz: args.frame_hz,
        queue_capacity: args.queue,
    };
    let s = record(&instance, &opts).with_context(|| format!("recording to {}", out.display()))?;
    tracing::info!(received = s.received, written = s.written, dropped = s.dropped, out = %out.display(), "recording finished");
    Ok(())
}
