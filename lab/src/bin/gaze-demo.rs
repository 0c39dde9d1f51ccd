//! `scripts/gaze demo`: the whole simulated system in a few minutes: every scheme offline, the live set in
//! `best` with a tracker swap half way, a report from the recording and a summary (`gaze_lab::demo`).

use anyhow::Result;
use clap::Parser;
use gaze_lab::demo::{self, DemoOptions};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Run the simulated gaze system end to end and write a report")]
struct Args {
    /// Stimulus duration of the live run, s.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    #[arg(long, default_value = "combined")]
    experiment: String,
    #[arg(long, default_value = "config")]
    config: PathBuf,
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    demo::run(&DemoOptions {
        duration_s: args.duration,
        experiment: args.experiment,
        config: args.config,
        out: args.out,
        seed: args.seed,
    })?;
    Ok(())
}
