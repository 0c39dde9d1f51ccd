//! `scripts/gaze demo`: the whole simulated system in a few minutes.
//!
//! 1. Every scheme offline on the combined experiment (seconds): the table of modes, on the robot exactly as
//!    drawn (no unit errors, no jitter: `PlantConfig::as_drawn`), which is the robot gaze-sim plays live, so
//!    that the two rows of `best` compare like with like (the README's table is on drawn robots).
//! 2. The live set (config/sim.toml under gaze-supervisor) in `best` for about a minute of the same stimulus,
//!    with a one-line status, and one hot swap of the tracker half way through (a fresh triangle tracker
//!    takes over from the running one, make before break).
//! 3. The recording of the live run turned into a report (gaze-recorder report), and a summary.
//!
//! The live residual ratio is taken against the offline `off` run: with the eyes held fixed in the head the
//! error is the head motion alone, which is the same plant and stimulus live and offline.

use crate::error::{LabError, io, write_json};
use crate::live::{self, LiveOptions, LiveRun};
use crate::runner::{self, RunOptions, metrics_spec, observation_model};
use gaze_common::bus::Instance;
use gaze_common::config::load;
use gaze_common::msg::Mode;
use gaze_eval::metrics::{self, ModeMetrics};
use gaze_eval::percentiles::Percentiles;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_plant::PlantConfig;
use gaze_plant::experiment::Experiment;
use serde_json::json;
use std::io::Write;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Stimulus duration of each run, s.
    pub duration_s: f64,
    /// `config/experiments/NAME.toml`.
    pub experiment: String,
    pub config: PathBuf,
    pub out: PathBuf,
    pub seed: u64,
}

const SCHEMES: [Scheme; 5] = [
    Scheme::Off,
    Scheme::Okr,
    Scheme::Vor,
    Scheme::Paper,
    Scheme::Best,
];

pub fn run(o: &DemoOptions) -> Result<(), LabError> {
    std::fs::create_dir_all(&o.out).map_err(io(&o.out))?;
    let exp_file = o.config.join(format!("experiments/{}.toml", o.experiment));
    let plant: PlantConfig = load(&o.config.join("plant.toml"))?;
    let fusion: FusionConfig = load(&o.config.join("fusion.toml"))?;
    let exp: Experiment = load(&exp_file)?;
    let freq = exp.freq_hz;
    let spec = metrics_spec(&exp, &plant, exp.single_frequency().then_some(freq));

    println!("gaze demo: {} ({})", o.experiment, exp.description);
    println!(
        "[1/3] every scheme offline, {} s of stimulus ...",
        o.duration_s
    );
    let opts = RunOptions {
        freq_hz: freq,
        amplitude_scale: 1.0,
        duration_s: o.duration_s,
        seed: o.seed,
        imu_rate_hz: None,
        truth_period_s: 1.0 / 60.0,
    };
    let offline: Vec<(Scheme, ModeMetrics)> = SCHEMES
        .iter()
        .map(|&s| {
            let mut vision = observation_model(&plant, o.seed);
            let run = runner::run(&plant.as_drawn(), &fusion, &exp, &opts, s, &mut vision);
            (s, metrics::compute(&run.truth, &spec))
        })
        .collect();
    let off_rms = offline[0].1.residual_rms_deg;

    println!(
        "[2/3] the live set in `best`, {} s of stimulus, one tracker swap half way ...",
        o.duration_s
    );
    let instance = Instance::from_env()?;
    let experiment = std::fs::canonicalize(&exp_file).map_err(io(&exp_file))?;
    let run = live_run(o, &instance, experiment, freq)?;
    let live_m = metrics::compute(&run.truth, &spec).with_baseline(off_rms);
    let lat = Percentiles::of(&run.wire_to_wire_us);

    println!("[3/3] report from the recording ...");
    let report_dir = report(o, &instance)?;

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
    match &lat {
        Some(p) => println!(
            "wire-to-wire (IMU byte in → motor byte out): p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs over {} commands",
            p.p50, p.p99, p.max, p.count
        ),
        None => println!("wire-to-wire (IMU byte in → motor byte out): no command executed"),
    }
    let summary = json!({
        "experiment": o.experiment,
        "freq_hz": freq,
        "duration_s": o.duration_s,
        "offline": offline.iter().map(|(s, m)| (s.name().to_string(), json!({
            "residual_rms_deg": m.residual_rms_deg, "residual_ratio": m.residual_rms_deg / off_rms,
        }))).collect::<serde_json::Map<_, _>>(),
        "live_best": live_m,
        "wire_to_wire_us": lat,
        "commands_per_mode": run.commands_per_mode,
    });
    let file = o.out.join("summary.json");
    write_json(&file, &summary)?;
    println!("summary: {}", file.display());
    println!("report:  {}", report_dir.display());
    Ok(())
}

/// The live set in `best` with a status line every second of stimulus and the tracker swapped half way.
fn live_run(
    o: &DemoOptions,
    instance: &Instance,
    experiment: PathBuf,
    freq: f64,
) -> Result<LiveRun, LabError> {
    let bin_dir = gaze_common::bin_dir::bin_dir();
    let log = o.out.join("supervisor.log");
    let mut swapped = None;
    let mut last_line = -1.0;
    let run = live::run_with(
        instance,
        &LiveOptions {
            bin_dir: bin_dir.clone(),
            set: o.config.join("sim.toml"),
            experiment,
            freq_hz: freq,
            duration_s: o.duration_s,
            seed: o.seed,
            scheme: "best".into(),
            log: log.clone(),
            start_timeout: Duration::from_secs(120),
        },
        |t, so_far| {
            if t - last_line >= 1.0 {
                last_line = t;
                status_line(t, so_far, swapped.is_some());
            }
            if swapped.is_none() && t >= o.duration_s / 2.0 {
                let out = Command::new(bin_dir.join("gaze-supervisor"))
                    .args(["ctl", "swap", "--algo", "triangle"])
                    .env("GAZE_INSTANCE", instance.name())
                    .output();
                swapped = Some(out.map(|o| o.status.success()).unwrap_or(false));
            }
        },
    )?;
    println!();
    if swapped != Some(true) {
        return Err(LabError::Failed(format!(
            "the tracker swap failed (supervisor log: {})",
            log.display()
        )));
    }
    Ok(run)
}

/// `t 12.0 s  gaze error 0.021°  commands   720 (100.0 % full)`, over the previous one.
fn status_line(t: f64, so_far: &LiveRun, swapped: bool) {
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
        if swapped { "tracker swapped" } else { "" }
    );
    let _ = std::io::stdout().flush();
}

/// `gaze-recorder report` of the live run's recording into `OUT/report`; the recording is copied to
/// `OUT/run.mcap`. Returns the report's directory.
fn report(o: &DemoOptions, instance: &Instance) -> Result<PathBuf, LabError> {
    let recording = gaze_common::runtime_dir::run_dir(instance).join("run.mcap");
    let report_dir = o.out.join("report");
    let recorder = gaze_common::bin_dir::bin_dir().join("gaze-recorder");
    let status = Command::new(&recorder)
        .arg("report")
        .arg(&recording)
        .arg("--out")
        .arg(&report_dir)
        .stdout(std::process::Stdio::null())
        .status()
        .map_err(io(&recorder))?;
    if !status.success() {
        return Err(LabError::Failed(format!(
            "gaze-recorder report {} failed",
            recording.display()
        )));
    }
    let _ = std::fs::copy(&recording, o.out.join("run.mcap"));
    Ok(report_dir)
}
