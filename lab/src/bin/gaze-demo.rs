//! `scripts/gaze demo`: the whole simulated system in a few minutes.
//!
//! 1. Every scheme offline on the combined experiment (seconds): the table of modes.
//! 2. The live set (config/sim.toml under gaze-supervisor) in `best` for about a minute of the same stimulus,
//!    with a one-line status, and one hot swap of the tracker half way through (a fresh triangle tracker
//!    takes over from the running one, make before break).
//! 3. The recording of the live run turned into a report (gaze-recorder report), and a summary.
//!
//! The live residual ratio is taken against the offline `off` run: with the eyes held fixed in the head the
//! error is the head motion alone, which is the same plant and stimulus live and offline.

use anyhow::{Context, Result, bail};
use clap::Parser;
use gaze_common::bus::Instance;
use gaze_common::config::load;
use gaze_common::msg::Mode;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_sim::live::{self, LiveOptions};
use gaze_sim::metrics::{self, MetricsSpec};
use gaze_sim::plant::PlantConfig;
use gaze_sim::plant::camera::ObservationModel;
use gaze_sim::runner::{self, Experiment, RunOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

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

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let exp_file = args
        .config
        .join(format!("experiments/{}.toml", args.experiment));
    let plant: PlantConfig = load(&args.config.join("plant.toml"))?;
    let fusion: FusionConfig = load(&args.config.join("fusion.toml"))?;
    let exp: Experiment = load(&exp_file)?;
    let freq = exp.freq_hz;
    let spec = MetricsSpec {
        steady_from_s: exp.steady_after_s,
        freq_hz: exp
            .stimulus
            .iter()
            .all(|c| c.freq_hz.is_none())
            .then_some(freq),
        axis: exp.axis_index().unwrap_or(2),
        order: plant.joint_order,
    };

    println!("gaze demo: {} ({})", args.experiment, exp.description);
    println!(
        "[1/3] every scheme offline, {} s of stimulus ...",
        args.duration
    );
    let schemes = [
        Scheme::Off,
        Scheme::Okr,
        Scheme::Vor,
        Scheme::Paper,
        Scheme::Best,
    ];
    let opts = RunOptions {
        freq_hz: freq,
        amplitude_scale: 1.0,
        duration_s: args.duration,
        seed: args.seed,
        imu_rate_hz: None,
        truth_period_s: 1.0 / 60.0,
    };
    let offline: Vec<_> = schemes
        .iter()
        .map(|&s| {
            let mut vision = ObservationModel::new(
                plant.camera.clone(),
                ChaCha8Rng::seed_from_u64(args.seed ^ 0x5eed_ca3e),
            );
            (
                s,
                metrics::compute(
                    &runner::run(&plant, &fusion, &exp, &opts, s, &mut vision),
                    &spec,
                ),
            )
        })
        .collect();
    let off_rms = offline[0].1.residual_rms_deg;

    println!(
        "[2/3] the live set in `best`, {} s of stimulus, one tracker swap half way ...",
        args.duration
    );
    let instance = Instance::from_env()?;
    let bin_dir = live::own_bin_dir();
    let mut swapped = None;
    let mut last_line = -1.0;
    let run = live::run_with(
        &instance,
        &LiveOptions {
            bin_dir: bin_dir.clone(),
            set: args.config.join("sim.toml"),
            experiment: std::fs::canonicalize(&exp_file)?,
            freq_hz: freq,
            duration_s: args.duration,
            seed: args.seed,
            scheme: "best".into(),
            log: args.out.join("supervisor.log"),
            start_timeout: Duration::from_secs(120),
        },
        |t, so_far| {
            if t - last_line >= 1.0 {
                last_line = t;
                let err = so_far
                    .truth
                    .last()
                    .map_or(0.0, |tr| tr.gaze_error[0].max(tr.gaze_error[1]));
                let full = so_far.commands_per_mode[Mode::Full as usize];
                let all: u64 = so_far.commands_per_mode.iter().sum();
                print!(
                    "\r  t {t:5.1} s  gaze error {:6.3}°  commands {all:5} ({:5.1} % full)  {}",
                    err.to_degrees(),
                    100.0 * full as f64 / all.max(1) as f64,
                    if swapped.is_some() {
                        "tracker swapped"
                    } else {
                        ""
                    }
                );
                let _ = std::io::stdout().flush();
            }
            if swapped.is_none() && t >= args.duration / 2.0 {
                let out = Command::new(bin_dir.join("gaze-supervisor"))
                    .args(["ctl", "swap", "--algo", "triangle"])
                    .env("GAZE_INSTANCE", instance.name())
                    .output();
                swapped = Some(out.map(|o| o.status.success()).unwrap_or(false));
            }
        },
    )
    .with_context(|| {
        format!(
            "live run (supervisor log: {})",
            args.out.join("supervisor.log").display()
        )
    })?;
    println!();
    if swapped != Some(true) {
        bail!(
            "the tracker swap failed (supervisor log: {})",
            args.out.join("supervisor.log").display()
        );
    }
    let live_m = metrics::compute(&run.truth, &spec).with_baseline(off_rms);
    let mut lat = run.wire_to_wire_us.clone();
    lat.sort_by(f64::total_cmp);

    println!("[3/3] report from the recording ...");
    let recording = PathBuf::from(format!("/tmp/gaze-{}/run.mcap", instance.name()));
    let report_dir = args.out.join("report");
    let status = Command::new(bin_dir.join("gaze-recorder"))
        .arg("report")
        .arg(&recording)
        .arg("--out")
        .arg(&report_dir)
        .stdout(std::process::Stdio::null())
        .status()
        .context("gaze-recorder report")?;
    if !status.success() {
        bail!("gaze-recorder report {} failed", recording.display());
    }
    let _ = std::fs::copy(&recording, args.out.join("run.mcap"));

    println!();
    println!(
        "{:<8} {:>12} {:>10} {:>10}",
        "mode", "runner", "rms °", "ratio"
    );
    for (s, m) in &offline {
        let ratio = m.residual_rms_deg / off_rms;
        println!(
            "{:<8} {:>12} {:>10.3} {:>10.4}",
            s.name(),
            "offline",
            m.residual_rms_deg,
            ratio
        );
    }
    println!(
        "{:<8} {:>12} {:>10.3} {:>10.4}",
        "best", "live", live_m.residual_rms_deg, live_m.residual_ratio
    );
    println!(
        "wire-to-wire (IMU byte in → motor byte out): p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs over {} commands",
        percentile(&lat, 0.5),
        percentile(&lat, 0.99),
        lat.last().copied().unwrap_or(f64::NAN),
        lat.len()
    );
    let summary = json!({
        "experiment": args.experiment,
        "freq_hz": freq,
        "duration_s": args.duration,
        "offline": offline.iter().map(|(s, m)| (s.name().to_string(), json!({
            "residual_rms_deg": m.residual_rms_deg, "residual_ratio": m.residual_rms_deg / off_rms,
        }))).collect::<serde_json::Map<_, _>>(),
        "live_best": live_m,
        "wire_to_wire_us": { "p50": percentile(&lat, 0.5), "p99": percentile(&lat, 0.99),
                             "max": lat.last(), "count": lat.len() },
        "commands_per_mode": run.commands_per_mode,
    });
    let file = args.out.join("summary.json");
    std::fs::write(&file, serde_json::to_string_pretty(&summary)? + "\n")?;
    println!("summary: {}", file.display());
    println!("report:  {}", report_dir.display());
    Ok(())
}
