//! `scripts/gaze experiment NAME`: runs every scheme on one stimulus of `config/experiments/NAME.toml`
//! through the offline runner and writes `metrics.json` and plots (with `--sweep`, also `sweep.json` and
//! Bode plots, at the configured IMU rate and at `--fast-rate`).

use anyhow::{Context, Result, bail};
use clap::Parser;
use gaze_common::bus::Instance;
use gaze_common::config::load;
use gaze_common::msg::Truth;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_sim::live::{self, LiveOptions};
use gaze_sim::metrics::{self, MetricsSpec, ModeMetrics};
use gaze_sim::plant::camera::ObservationModel;
use gaze_sim::plant::camera::Vision;
use gaze_sim::plant::{PlantConfig, target_position};
use gaze_sim::plots;
use gaze_sim::runner::{Experiment, RunOptions, run};
use gaze_sim::vision::RenderedVision;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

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

/// One scheme's truth series.
type SchemeRun = (Scheme, Vec<Truth>);

struct Setup {
    plant: PlantConfig,
    fusion: FusionConfig,
    exp: Experiment,
    exp_file: PathBuf,
    config: PathBuf,
    name: String,
    seed: u64,
    render: Option<gaze_tracker::Algo>,
}

impl Setup {
    fn spec(&self, freq: Option<f64>) -> MetricsSpec {
        MetricsSpec {
            steady_from_s: self.exp.steady_after_s,
            freq_hz: freq,
            axis: self.exp.axis_index().unwrap_or(2),
            order: self.plant.joint_order,
        }
    }

    fn run_all(&self, modes: &[Scheme], opts: &RunOptions) -> Vec<(Scheme, Vec<Truth>)> {
        let mut all = vec![Scheme::Off];
        all.extend(modes.iter().filter(|m| **m != Scheme::Off));
        all.into_iter()
            .map(|scheme| {
                // The same camera noise for every scheme: the model's stream depends only on the seed.
                let mut vision: Box<dyn Vision> = match self.render {
                    Some(algo) => Box::new(RenderedVision::new(
                        &self.plant,
                        &target_position(&self.plant, self.exp.target_distance_m),
                        algo,
                        self.seed,
                    )),
                    None => Box::new(ObservationModel::new(
                        self.plant.camera.clone(),
                        ChaCha8Rng::seed_from_u64(self.seed ^ 0x5eed_ca3e),
                    )),
                };
                let truth = run(
                    &self.plant,
                    &self.fusion,
                    &self.exp,
                    opts,
                    scheme,
                    vision.as_mut(),
                );
                (scheme, truth)
            })
            .collect()
    }

    /// Every scheme through the live set, one supervisor run each; also the wire-to-wire latencies, µs.
    fn run_all_live(
        &self,
        modes: &[Scheme],
        freq: f64,
        duration: f64,
        out: &Path,
    ) -> Result<(Vec<SchemeRun>, Vec<f64>)> {
        let instance = Instance::from_env()?;
        let mut all = vec![Scheme::Off];
        all.extend(modes.iter().filter(|m| **m != Scheme::Off));
        let mut latencies = Vec::new();
        let mut runs = Vec::new();
        for scheme in all {
            println!("live: {} for {duration} s of stimulus ...", scheme.name());
            let r = live::run(
                &instance,
                &LiveOptions {
                    bin_dir: live::own_bin_dir(),
                    set: self.config.join("sim.toml"),
                    experiment: std::fs::canonicalize(&self.exp_file)?,
                    freq_hz: freq,
                    duration_s: duration,
                    seed: self.seed,
                    scheme: scheme.name().to_string(),
                    log: out.join(format!("live-{}.log", scheme.name())),
                    start_timeout: Duration::from_secs(120),
                },
            )?;
            latencies.extend(r.wire_to_wire_us);
            runs.push((scheme, r.truth));
        }
        Ok((runs, latencies))
    }

    fn metrics(
        &self,
        runs: &[(Scheme, Vec<Truth>)],
        freq: Option<f64>,
    ) -> Vec<(Scheme, ModeMetrics)> {
        let spec = self.spec(freq);
        let off = metrics::compute(&runs[0].1, &spec).residual_rms_deg;
        runs.iter()
            .map(|(s, tr)| (*s, metrics::compute(tr, &spec).with_baseline(off)))
            .collect()
    }
}

/// One frequency only if every sine and sweep follows the experiment's frequency.
fn single_frequency(exp: &Experiment) -> bool {
    exp.stimulus.iter().all(|c| c.freq_hz.is_none())
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let exp_file = args
        .config
        .join("experiments")
        .join(format!("{}.toml", args.name));
    if !exp_file.exists() {
        bail!(
            "no experiment {}: {} does not exist",
            args.name,
            exp_file.display()
        );
    }
    let setup = Setup {
        plant: load(&args.config.join("plant.toml"))?,
        fusion: load(&args.config.join("fusion.toml"))?,
        exp: load(&exp_file)?,
        exp_file: exp_file.clone(),
        config: args.config.clone(),
        name: args.name.clone(),
        seed: args.seed,
        render: args.render,
    };
    if args.live && args.sweep {
        bail!("--sweep runs offline only (a live sweep would take hours of real time)");
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&args.name));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    if args.sweep {
        sweep(&setup, &args, &out)
    } else {
        single(&setup, &args, &out)
    }
}

fn options(
    setup: &Setup,
    args: &Args,
    freq: f64,
    scale: f64,
    duration: f64,
    rate: Option<f64>,
) -> RunOptions {
    RunOptions {
        freq_hz: freq,
        amplitude_scale: scale,
        duration_s: duration,
        seed: setup.seed,
        imu_rate_hz: rate.or(args.rate),
        truth_period_s: 0.005,
    }
}

fn single(setup: &Setup, args: &Args, out: &Path) -> Result<()> {
    let freq = args.freq.unwrap_or(setup.exp.freq_hz);
    let duration = args.duration.unwrap_or(setup.exp.duration_s);
    let opts = options(setup, args, freq, 1.0, duration, None);
    let started = Instant::now();
    let (runs, latencies) = if args.live {
        setup.run_all_live(&args.modes, freq, duration, out)?
    } else {
        (setup.run_all(&args.modes, &opts), Vec::new())
    };
    let wall = started.elapsed().as_secs_f64();
    let fit = single_frequency(&setup.exp).then_some(freq);
    let m = setup.metrics(&runs, fit);
    let modes: serde_json::Map<String, Value> = m
        .iter()
        .map(|(s, mm)| {
            (
                s.to_string(),
                serde_json::to_value(mm).unwrap_or(Value::Null),
            )
        })
        .collect();
    let mut doc = json!({
        "experiment": setup.name,
        "runner": if args.live { "live" } else if args.render.is_some() { "offline-rendered" } else { "offline" },
        "freq_hz": freq,
        "seed": setup.seed,
        "duration_s": duration,
        "imu_rate_hz": opts.imu_rate_hz.unwrap_or(setup.plant.imu.rate_hz),
        "steady_after_s": setup.exp.steady_after_s,
        "wall_time_s": wall,
        "modes": modes,
    });
    if args.live {
        doc["wire_to_wire_us"] = percentiles(latencies);
    }
    let file = out.join("metrics.json");
    std::fs::write(&file, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("writing {}", file.display()))?;
    for (s, mm) in &m {
        println!(
            "{:6} residual {:8.4}° ratio {:7.4} gain {:>7} phase {:>7} max {:7.3}° slip {:7.2} px/s",
            s.name(),
            mm.residual_rms_deg,
            mm.residual_ratio,
            mm.gain.map(|g| format!("{g:.3}")).unwrap_or("-".into()),
            mm.phase_deg
                .map(|p| format!("{p:.1}°"))
                .unwrap_or("-".into()),
            mm.max_error_deg,
            mm.retinal_slip_rms_px_s
        );
    }
    let series: Vec<(&str, &[Truth])> =
        runs.iter().map(|(s, t)| (s.name(), t.as_slice())).collect();
    let title = format!("{} at {freq} Hz ({})", setup.name, setup.exp.description);
    plots::time_series(
        &out.join("angles.png"),
        &title,
        &series,
        setup.plant.joint_order,
    )?;
    plots::gaze_error(&out.join("gaze_error.png"), &title, &series)?;
    println!(
        "wrote {} ({wall:.1} s wall for {} runs of {duration} s)",
        file.display(),
        runs.len()
    );
    Ok(())
}

/// p50, p99, max and count of latencies, µs.
fn percentiles(mut v: Vec<f64>) -> Value {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        v.get(((v.len() as f64 - 1.0) * q).round() as usize)
            .copied()
    };
    json!({ "p50": at(0.5), "p99": at(0.99), "max": v.last(), "count": v.len() })
}

fn sweep(setup: &Setup, args: &Args, out: &Path) -> Result<()> {
    let sw = &setup.exp.sweep;
    let base_rate = args.rate.unwrap_or(setup.plant.imu.rate_hz);
    let mut rows = Vec::new();
    for rate in [base_rate, args.fast_rate] {
        for &f in &sw.freqs_hz {
            let scale = (sw.constant_velocity_above_hz / f).min(1.0);
            let duration = (setup.exp.steady_after_s + sw.periods / f)
                .clamp(sw.min_duration_s, sw.max_duration_s);
            let opts = options(setup, args, f, scale, duration, Some(rate));
            let runs = setup.run_all(&args.modes, &opts);
            for (s, mm) in setup.metrics(&runs, Some(f)) {
                println!(
                    "{rate:5} Hz imu  f {f:5.2} Hz {:6} ratio {:7.4} gain {:>6} phase {:>7}",
                    s.name(),
                    mm.residual_ratio,
                    mm.gain.map(|g| format!("{g:.3}")).unwrap_or("-".into()),
                    mm.phase_deg
                        .map(|p| format!("{p:.1}"))
                        .unwrap_or("-".into())
                );
                rows.push(json!({
                    "freq_hz": f, "mode": s.name(), "imu_rate_hz": rate, "amplitude_scale": scale,
                    "duration_s": duration, "metrics": mm,
                }));
            }
        }
    }
    let doc =
        json!({ "experiment": setup.name, "runner": "offline", "seed": setup.seed, "rows": rows });
    let file = out.join("sweep.json");
    std::fs::write(&file, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("writing {}", file.display()))?;
    let curves = |key: &str| -> Vec<plots::Curve> {
        let mut c = Vec::new();
        for rate in [base_rate, args.fast_rate] {
            for s in Scheme::ALL.iter().filter(|s| **s != Scheme::Off) {
                let points: Vec<(f64, f64)> = rows
                    .iter()
                    .filter(|r| r["mode"] == s.name() && r["imu_rate_hz"] == rate)
                    .filter_map(|r| Some((r["freq_hz"].as_f64()?, r["metrics"][key].as_f64()?)))
                    .collect();
                if !points.is_empty() {
                    c.push(plots::Curve {
                        name: format!("{} @{rate} Hz", s.name()),
                        points,
                    });
                }
            }
        }
        c
    };
    plots::bode(
        &out.join("bode.png"),
        &format!("{} sweep", setup.name),
        &[
            ("residual ratio", true, curves("residual_ratio")),
            ("gain", false, curves("gain")),
            ("phase (deg)", false, curves("phase_deg")),
        ],
    )?;
    println!("wrote {}", file.display());
    Ok(())
}
