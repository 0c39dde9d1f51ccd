//! `scripts/gaze robustness`: the control law, its config as it is, on N robots drawn from issue 16's
//! tolerance ranges × K seeds, on avor-roll 0.45 Hz, lvor-okr 0.25 Hz and combined 0.25 Hz, every mode,
//! offline and in parallel; writes robustness.json and a CDF plot per experiment (`gaze_lab::robustness`).

use anyhow::{Context, Result, bail};
use clap::Parser;
use gaze_fusion::Scheme;
use gaze_lab::robustness::{RobustnessOptions, robustness};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Monte Carlo over drawn robots: the residual ratio of every mode, p50/p90/max")]
struct Args {
    /// Robots drawn from the tolerance ranges.
    #[arg(long, default_value_t = 50)]
    plants: usize,
    /// Seeds 1..=K per robot (sensor noise and timing jitter).
    #[arg(long, default_value_t = 2)]
    seeds: u64,
    /// Seed of the robots' draw.
    #[arg(long, default_value_t = 1)]
    study_seed: u64,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Simulated duration of each run, s (default: each experiment's).
    #[arg(long)]
    duration: Option<f64>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Directory with plant.toml, fusion.toml and experiments/.
    #[arg(long, default_value = "config")]
    config: PathBuf,
    /// Schemes to run (comma separated); `off` always runs, it is the baseline.
    #[arg(long, value_delimiter = ',', default_value = "off,okr,vor,paper,best")]
    modes: Vec<Scheme>,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    if args.plants == 0 || args.seeds == 0 {
        bail!("--plants and --seeds must be at least 1");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let report = robustness(
        &RobustnessOptions {
            config: args.config,
            plants: args.plants,
            seeds: args.seeds,
            study_seed: args.study_seed,
            duration_s: args.duration,
            modes: args.modes,
            threads,
        },
        &args.out,
    )?;
    println!(
        "residual ratio over {} plants × {} seeds:",
        args.plants, args.seeds
    );
    for (stimulus, modes) in &report.experiments {
        for (mode, s) in modes {
            println!(
                "{stimulus:20} {mode:6} p50 {:7.4} p90 {:7.4} max {:7.4} n {}",
                s.p50, s.p90, s.max, s.n
            );
        }
    }
    println!(
        "wrote {} ({:.1} s wall)",
        args.out.join("robustness.json").display(),
        report.wall_time_s
    );
    Ok(())
}
