//! `scripts/gaze experiment NAME`: runs every scheme on one stimulus of `config/experiments/NAME.toml`
//! through the offline runner and writes `metrics.json` and plots (with `--sweep`, also `sweep.json` and
//! Bode plots, at the configured IMU rate and at `--fast-rate`). The runs are `gaze_lab::single` and
//! `gaze_lab::sweep`; this file parses the arguments.

use anyhow::{Context, Result, bail};
use clap::Parser;
use gaze_fusion::Scheme;
use gaze_lab::schemes::Setup;
use gaze_lab::single::{SingleOptions, single};
use gaze_lab::sweep::{SweepOptions, sweep};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Run a gaze experiment offline: every scheme on the same plant and stimulus")]
struct Args {
    /// Experiment name: a file config/experiments/NAME.toml.
    name: String,
    /// Stimulus frequency, Hz (default: the experiment's).
    #[arg(long)]
    freq: Option<f64>,
    /// Sweep the experiment's frequencies instead of one run.
    #[arg(long)]
    sweep: bool,
    /// The offline runner: plant and control law in one process, faster than real time (the default).
    #[arg(long, conflicts_with = "live")]
    offline: bool,
    /// Through the live process set instead (config/sim.toml under gaze-supervisor), once per scheme, in
    /// real time; the same metrics.json.
    #[arg(long)]
    live: bool,
    /// Offline: render the camera images and run this tracker on them (centroid or triangle) instead of the
    /// camera's observation model.
    #[arg(long)]
    render: Option<gaze_tracker::Algo>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Offline: the target this far from the eyes instead of the experiment's target_distance_m, m (the law
    /// is not told: its config/fusion.toml target_depth_m is a prior).
    #[arg(long, conflicts_with = "live")]
    distance: Option<f64>,
    /// Output directory (default: out/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Simulated duration, s (default: the experiment's).
    #[arg(long)]
    duration: Option<f64>,
    /// IMU and command rate, Hz (default: config/plant.toml's).
    #[arg(long)]
    rate: Option<f64>,
    /// The sweep's second rate, Hz (6 eye motors fit at 120 Hz on the 115 200 baud bus).
    #[arg(long, default_value_t = 120.0)]
    fast_rate: f64,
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
    let mut setup = Setup::load(&args.config, &args.name, args.seed, args.render)?;
    if let Some(d) = args.distance {
        if !(0.1..=100.0).contains(&d) {
            bail!("--distance {d}: expected 0.1 to 100 m (an experiment's target_distance_m)");
        }
        setup.exp.target_distance_m = d;
    }
    if args.live && args.sweep {
        bail!("--sweep runs offline only (a live sweep would take hours of real time)");
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&args.name));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    if args.sweep {
        let o = SweepOptions {
            rate_hz: args.rate,
            fast_rate_hz: args.fast_rate,
            modes: args.modes,
        };
        sweep(&setup, &o, &out)?;
    } else {
        let o = SingleOptions {
            freq_hz: args.freq,
            duration_s: args.duration,
            rate_hz: args.rate,
            live: args.live,
            modes: args.modes,
        };
        single(&setup, &o, &out)?;
    }
    Ok(())
}
