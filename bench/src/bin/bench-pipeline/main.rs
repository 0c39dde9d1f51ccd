//! `scripts/bench pipeline [--seconds N] [--out DIR]` → `DIR/bench.json`: how fast the pipeline is against
//! what this machine allows, measured with the simulated set running (both cameras streaming, recorder on).
//!
//! 1. The set (`--set`, default config/sim.toml) runs `--experiment` under gaze-supervisor in each
//!    placement (`pipeline::SetPlacement`: as configured, one CPU, split, unpinned, no FIFO, idle CPUs
//!    sleeping instead of polling), one live run
//!    each. A window of `--pipeline-seconds` measures every executed command's wire-to-wire latency (IMU
//!    frame's last byte in gaze-imu → command's last byte written in gaze-motor) and its two stages, each
//!    process's CPU, memory and placement, the motor bus and deadline misses.
//! 2. In the configured run, after its window and under the running pipeline, the transport floors
//!    (`floors`: iceoryx2 and UDS two-hop relays, in every placement; the headline is the one equal to the
//!    pipeline's imu → fusion → motor CPUs) and frame transport (`frames`: 320×240 and 1280×720 YUYV to 1
//!    and 3 consumers, placed as the cameras and their consumers are, and unpinned).
//!
//! The top-level pipeline fields are the configured placement's; `pipeline_by_placement` compares them all,
//! and `targets` checks the performance targets (docs/performance.md) against what was measured. `run`
//! drives the live runs, `report` assembles bench.json and `print` the figures printed on the way.

#[cfg(test)]
mod fixtures;
mod floors;
mod frames;
mod pipeline;
mod print;
mod probe;
mod report;
mod roles;
mod run;
mod stats;
mod targets;

use crate::probe::Probe;
use anyhow::{Context, ensure};
use clap::{Parser, Subcommand};
use gaze_common::rt::allowed_cpus;
use pipeline::SetPlacement;
use report::{BenchJson, Conditions};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    about = "Latency and cost of the gaze pipeline against the transport floors of this machine",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    role: Option<RoleCmd>,
    /// Seconds per floor measurement (each placement, each transport).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Probe rate of the floor relays, Hz (the pipeline runs at 60; faster gives more samples per second
    /// while still letting the CPUs go idle between probes, as they do in the pipeline).
    #[arg(long, default_value_t = 200.0)]
    rate: f64,
    /// Frames per frame-transport case.
    #[arg(long, default_value_t = 150)]
    frames: u64,
    /// Frame rate of the frame-transport cases, Hz.
    #[arg(long, default_value_t = 30.0)]
    frame_rate: f64,
    /// Output directory for bench.json (and the placements' set files and logs).
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// The experiment the live set runs (config/experiments/NAME.toml).
    #[arg(long, default_value = "avor-roll")]
    experiment: String,
    /// Fusion scheme of the live set.
    #[arg(long, default_value = "best")]
    scheme: String,
    /// The process set whose placements are measured.
    #[arg(long, default_value = "config/sim.toml")]
    set: PathBuf,
    /// Measured seconds of the running pipeline in each placement.
    #[arg(long, default_value_t = 30.0)]
    pipeline_seconds: f64,
    /// Placements to compare with the configured one.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "one-cpu,split,unpinned,no-fifo,idle-sleep"
    )]
    placements: Vec<SetPlacement>,
}

#[derive(Subcommand)]
enum RoleCmd {
    /// Internal: one process of a measurement.
    #[command(hide = true)]
    Role {
        #[command(subcommand)]
        role: roles::Role,
    },
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    if let Some(RoleCmd::Role { role }) = cli.role {
        return roles::run(role);
    }
    ensure!(
        cli.seconds > 0.0 && cli.rate > 0.0 && cli.frame_rate > 0.0 && cli.pipeline_seconds > 0.0,
        "durations and rates must be > 0"
    );
    ensure!(cli.frames > 0, "--frames must be > 0");
    let conditions = Conditions {
        allowed_cpus: allowed_cpus().context("reading the CPU affinity mask")?,
        set: cli.set,
        experiment: cli.experiment,
        scheme: cli.scheme,
        pipeline_seconds: cli.pipeline_seconds,
        seconds_per_floor: cli.seconds,
        probe_rate_hz: cli.rate,
        probe_bytes: std::mem::size_of::<Probe>(),
        frames_per_case: cli.frames,
        frame_rate_hz: cli.frame_rate,
    };
    let runs = run::all(&conditions, &cli.placements, &cli.out)?;
    let json = BenchJson::new(runs, conditions);
    print!("{}", print::summary(&json));
    std::fs::create_dir_all(&cli.out).with_context(|| format!("creating {}", cli.out.display()))?;
    let path = cli.out.join("bench.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
