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
    /// Write metrics.json and PNG plots from a recording.
    Report {
        /// The recording (.mcap).
        recording: PathBuf,
        /// Output directory (default: the recording's directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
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
        Some(Command::Report { recording, out }) => {
            let out = out.unwrap_or_else(|| {
                recording
                    .parent()
                    .map(PathBuf::from)
                    .unwrap_or_else(|| PathBuf::from("."))
            });
            let m = gaze_recorder::report::write_report(&recording, &out)?;
            print_report(&m, &out);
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

fn print_report(m: &gaze_recorder::report::Metrics, out: &std::path::Path) {
    println!("recording {} ({:.1} s)", m.recording, m.duration_s);
    for (topic, c) in &m.channels {
        println!("  {topic:16} {:8} messages {:8.2} Hz", c.count, c.rate_hz);
    }
    if let Some(l) = &m.wire_to_wire_us {
        println!(
            "  wire-to-wire µs: p50 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  ({} commands)",
            l.p50, l.p99, l.p999, l.max, l.count
        );
    }
    if let Some(g) = &m.gaze_error_deg {
        for (eye, e) in g {
            println!(
                "  gaze error {eye:5} deg: rms {:.3}  max {:.3}",
                e.rms, e.max
            );
        }
    }
    println!(
        "  mode changes {}, restarts {}",
        m.mode_changes.len(),
        m.restarts.len()
    );
    println!("report: {}", out.join("metrics.json").display());
    for p in &m.plots {
        println!("plot:   {}", out.join(p).display());
    }
}
