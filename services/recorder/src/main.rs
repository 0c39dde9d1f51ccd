//! `gaze-recorder [record] [--out FILE]` records the instance named by `GAZE_INSTANCE` until SIGTERM;
//! `gaze-recorder report RUN.mcap… | RUN_DIR [--out DIR]` writes metrics.json and plots from the
//! recordings of a run.

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use gaze_common::bus::Instance;
use gaze_present::frames::FramesOfView;
use gaze_recorder::recorder::{RecordOptions, record};
use gaze_recorder::report::{StabilizationSpec, write_report};
use gaze_recorder::summary;
use gaze_recorder::writer::Durability;
use std::path::PathBuf;
use std::time::Duration;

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
    /// Write metrics.json and PNG plots from the recordings of a run.
    Report {
        /// The run's recordings (.mcap, a restarted recorder writes a new one), or its run directory (the
        /// recordings of its latest run are taken).
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
        /// Output directory (default: the run directory, or the first recording's directory).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Simulated seconds of transient before the stabilization figures count.
        #[arg(long, default_value_t = 0.0)]
        steady_from: f64,
        /// Stimulus frequency, Hz, for gain and phase.
        #[arg(long)]
        freq: Option<f64>,
        /// Stimulated eye axis.
        #[arg(long, value_enum, default_value_t = Axis::Roll)]
        axis: Axis,
        /// Residual RMS (deg) of the eyes-fixed run of the same stimulus, for the residual ratio.
        #[arg(long)]
        baseline_rms_deg: Option<f64>,
        /// The cameras' focal length, px per radian at the image centre (config/tracker.toml `fx`), for
        /// the retinal slip in °/s.
        #[arg(long)]
        focal_px: Option<f64>,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Axis {
    Yaw,
    Pitch,
    Roll,
}

impl Axis {
    /// Joint index in the default (yaw, pitch, roll) gimbal order.
    fn joint(self) -> usize {
        self as usize
    }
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
    /// The live view's config (config/view.toml), whose `[frames]` give the transforms on /tf, as the view
    /// serves them (without it the recording has no /tf).
    #[arg(long)]
    view_config: Option<PathBuf>,
    /// A record is handed to the kernel (its chunk closed) at most this long after it is written: what a
    /// kill -9 can lose.
    #[arg(long, default_value_t = 1000)]
    flush_ms: u64,
    /// Flushed data is put on the disk (sync_data) at most this long after the flush: what a power cut
    /// can lose beyond that.
    #[arg(long, default_value_t = 5000)]
    sync_ms: u64,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    match cli.command {
        None => run_record(cli.record),
        Some(Command::Record(args)) => run_record(args),
        Some(Command::Report {
            recordings,
            out,
            steady_from,
            freq,
            axis,
            baseline_rms_deg,
            focal_px,
        }) => {
            let out = out.unwrap_or_else(|| {
                let first = &recordings[0];
                if first.is_dir() {
                    first.clone()
                } else {
                    first
                        .parent()
                        .filter(|d| !d.as_os_str().is_empty())
                        .map_or_else(|| PathBuf::from("."), PathBuf::from)
                }
            });
            let spec = StabilizationSpec {
                steady_from_s: steady_from,
                freq_hz: freq,
                axis: axis.joint(),
                baseline_rms_deg,
                focal_px,
            };
            let m = write_report(&recordings, &out, &spec)?;
            summary::print(&m, &out);
            Ok(())
        }
    }
}

fn run_record(args: RecordArgs) -> anyhow::Result<()> {
    let instance = Instance::from_env()?;
    anyhow::ensure!(args.queue > 0, "--queue must be at least 1");
    anyhow::ensure!(
        args.frame_hz >= 0.0 && args.frame_hz.is_finite(),
        "--frame-hz must be ≥ 0"
    );
    anyhow::ensure!(args.flush_ms > 0, "--flush-ms must be at least 1 (got 0)");
    anyhow::ensure!(
        args.sync_ms >= args.flush_ms,
        "--sync-ms must be at least --flush-ms (got {} < {}): only flushed data can be synced",
        args.sync_ms,
        args.flush_ms
    );
    let out = args.out.unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        PathBuf::from(format!("runs/{}/recording-{secs}.mcap", instance.name()))
    });
    let frames = args
        .view_config
        .map(|file| gaze_common::config::load::<FramesOfView>(&file).map(|v| v.frames))
        .transpose()?;
    let opts = RecordOptions {
        out: out.clone(),
        frame_hz: args.frame_hz,
        queue_capacity: args.queue,
        frames,
        durability: Durability {
            flush_every: Duration::from_millis(args.flush_ms),
            sync_every: Duration::from_millis(args.sync_ms),
        },
    };
    let s = record(&instance, &opts).with_context(|| format!("recording to {}", out.display()))?;
    tracing::info!(
        received = s.received,
        written = s.written,
        seq_gaps = s.loss.seq_gaps,
        dropped = s.loss.queue_dropped,
        out = %s.path.display(),
        "recording finished"
    );
    Ok(())
}
