//! Every scheme of the control law on one experiment, offline or through the live set, and their metrics
//! against the eyes-fixed baseline (`off`, which always runs, first).

use crate::error::{LabError, io};
use crate::live::{self, LiveOptions};
use crate::rendered_vision::RenderedVision;
use crate::runner::{OfflineRun, RunOptions, metrics_spec, observation_model, run};
use gaze_common::bus::Instance;
use gaze_common::config::load;
use gaze_eval::metrics::{self, MetricsSpec, ModeMetrics};
use gaze_fusion::{FusionConfig, Scheme};
use gaze_plant::camera::Vision;
use gaze_plant::experiment::Experiment;
use gaze_plant::{PlantConfig, target_position};
use gaze_tracker::Algo;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One scheme's truth series.
pub type SchemeRun = (Scheme, OfflineRun);

/// The configurations of one experiment, as `scripts/gaze experiment NAME` runs it.
pub struct Setup {
    pub plant: PlantConfig,
    pub fusion: FusionConfig,
    pub exp: Experiment,
    pub exp_file: PathBuf,
    /// The directory with plant.toml, fusion.toml, sim.toml and experiments/.
    pub config: PathBuf,
    pub name: String,
    pub seed: u64,
    /// Offline: render the camera images and run this tracker on them instead of the observation model.
    pub render: Option<Algo>,
}

/// `off` first (the baseline), then the other schemes of `modes` in their order.
pub fn baseline_first(modes: &[Scheme]) -> Vec<Scheme> {
    let mut all = vec![Scheme::Off];
    all.extend(modes.iter().filter(|m| **m != Scheme::Off));
    all
}

impl Setup {
    /// Loads `config/experiments/NAME.toml` with the plant and fusion configurations beside it.
    pub fn load(
        config: &Path,
        name: &str,
        seed: u64,
        render: Option<Algo>,
    ) -> Result<Self, LabError> {
        let exp_file = config.join("experiments").join(format!("{name}.toml"));
        if !exp_file.exists() {
            return Err(LabError::NoExperiment {
                name: name.to_string(),
                path: exp_file,
            });
        }
        Ok(Self {
            plant: load(&config.join("plant.toml"))?,
            fusion: load(&config.join("fusion.toml"))?,
            exp: load(&exp_file)?,
            exp_file,
            config: config.to_path_buf(),
            name: name.to_string(),
            seed,
            render,
        })
    }

    pub fn spec(&self, freq: Option<f64>) -> MetricsSpec {
        metrics_spec(&self.exp, &self.plant, freq)
    }

    /// A run of this experiment at `freq` Hz, `scale` × its amplitude, for `duration` s, the IMU at `rate`
    /// (default: the plant's), truth every 5 ms.
    pub fn options(&self, freq: f64, scale: f64, duration: f64, rate: Option<f64>) -> RunOptions {
        RunOptions {
            freq_hz: freq,
            amplitude_scale: scale,
            duration_s: duration,
            seed: self.seed,
            imu_rate_hz: rate,
            truth_period_s: 0.005,
        }
    }

    /// The cameras of one offline run. The same camera noise for every scheme: the stream depends only on
    /// the seed.
    fn vision(&self) -> Box<dyn Vision> {
        match self.render {
            Some(algo) => Box::new(RenderedVision::new(
                &self.plant,
                &target_position(&self.plant, self.exp.target_distance_m),
                algo,
                self.seed,
            )),
            None => Box::new(observation_model(&self.plant, self.seed)),
        }
    }

    /// Every scheme of `modes` (and `off`) through the offline runner.
    pub fn run_all(&self, modes: &[Scheme], opts: &RunOptions) -> Vec<SchemeRun> {
        baseline_first(modes)
            .into_iter()
            .map(|scheme| {
                let mut vision = self.vision();
                let r = run(
                    &self.plant,
                    &self.fusion,
                    &self.exp,
                    opts,
                    scheme,
                    vision.as_mut(),
                );
                (scheme, r)
            })
            .collect()
    }

    /// Every scheme through the live set, one supervisor run each (logs in `out`); also the wire-to-wire
    /// latencies of them all, µs.
    pub fn run_all_live(
        &self,
        modes: &[Scheme],
        freq: f64,
        duration: f64,
        out: &Path,
    ) -> Result<(Vec<SchemeRun>, Vec<f64>), LabError> {
        let instance = Instance::from_env()?;
        let experiment = std::fs::canonicalize(&self.exp_file).map_err(io(&self.exp_file))?;
        let mut latencies = Vec::new();
        let mut runs = Vec::new();
        for scheme in baseline_first(modes) {
            println!("live: {} for {duration} s of stimulus ...", scheme.name());
            let r = live::run(
                &instance,
                &LiveOptions {
                    bin_dir: gaze_common::bin_dir::bin_dir(),
                    set: self.config.join("sim.toml"),
                    experiment: experiment.clone(),
                    freq_hz: freq,
                    duration_s: duration,
                    seed: self.seed,
                    scheme: scheme.name().to_string(),
                    log: out.join(format!("live-{}.log", scheme.name())),
                    start_timeout: Duration::from_secs(120),
                },
            )?;
            latencies.extend(r.wire_to_wire_us);
            runs.push((
                scheme,
                OfflineRun {
                    truth: r.truth,
                    law_range_m: Vec::new(),
                    law_actuation_delay_s: f64::NAN,
                    law_gyro_bias: Vec::new(),
                },
            ));
        }
        Ok((runs, latencies))
    }

    /// Each run's metrics, its residual ratio against the first run's (`off`).
    pub fn metrics(&self, runs: &[SchemeRun], freq: Option<f64>) -> Vec<(Scheme, ModeMetrics)> {
        let spec = self.spec(freq);
        let off = runs.first().map_or(f64::NAN, |(_, r)| {
            metrics::compute(&r.truth, &spec).residual_rms_deg
        });
        runs.iter()
            .map(|(s, r)| (*s, metrics::compute(&r.truth, &spec).with_baseline(off)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_runs_first_and_once() {
        assert_eq!(
            baseline_first(&[Scheme::Best, Scheme::Off, Scheme::Vor]),
            [Scheme::Off, Scheme::Best, Scheme::Vor]
        );
        assert_eq!(baseline_first(&[]), [Scheme::Off]);
    }

    #[test]
    fn a_missing_experiment_says_which_file() {
        let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let e = Setup::load(&config, "no-such", 1, None).err().unwrap();
        assert!(e.to_string().contains("experiments/no-such.toml"), "{e}");
        let s = Setup::load(&config, "combined", 1, None).unwrap();
        assert_eq!(s.spec(None).steady_from_s, s.exp.steady_after_s);
    }
}
