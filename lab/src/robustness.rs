//! `scripts/gaze robustness`: the control law on robots that are not its model. N plants are drawn from
//! tolerance ranges (`Ranges`: issue 16's), each is run with K seeds on avor-roll 0.45 Hz, lvor-okr 0.25 Hz
//! and combined 0.25 Hz in every mode through the offline runner, in parallel over the cores. Writes
//! `robustness.json` (per experiment and mode the p50, p90 and max of the residual ratio and the number of
//! runs; the ranges; every drawn plant; every run) and a CDF plot per experiment.
//!
//! The law's config is never touched (config/fusion.toml: what it believes): it is not told the drawn target
//! distance (its `target_depth_m` is a prior) and measures it; each run records its estimate.

use crate::depth::depth_estimate;
use crate::error::{LabError, write_json};
use crate::runner::{RunOptions, observation_model, run_unit};
use crate::schemes::{Setup, baseline_first};
use gaze_eval::percentiles::Percentiles;
use gaze_eval::plots::cdf;
use gaze_fusion::Scheme;
use gaze_plant::PlantConfig;
use gaze_plant::experiment::Experiment;
use gaze_plant::unit::{AxisError, Tolerances, Unit, uniform};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The study's stimuli: experiment and frequency.
pub const STIMULI: [(&str, f64); 3] = [("avor-roll", 0.45), ("lvor-okr", 0.25), ("combined", 0.25)];

/// Where each drawn quantity lies: uniform in [lo, hi].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ranges {
    /// Every joint's position loop.
    pub servo_bandwidth_hz: [f64; 2],
    pub imu_latency_s: [f64; 2],
    pub camera_processing_delay_s: [f64; 2],
    /// Both eyes' centres together against the IMU, per axis, on top of the plant's eye-to-eye tolerance.
    pub eye_offset_m: [f64; 2],
    /// Each camera's focal length error, fraction.
    pub focal: [f64; 2],
    /// Each gyro axis's scale factor error, fraction.
    pub gyro_scale: [f64; 2],
    /// Each gyro and accelerometer axis's lean towards each other axis, degrees.
    pub misalignment_deg: [f64; 2],
    /// Each joint's backlash, degrees.
    pub backlash_deg: [f64; 2],
    pub target_distance_m: [f64; 2],
}

impl Ranges {
    /// Issue 16's tolerances around `plant`: servo 6–30 Hz, IMU latency ±50 %, camera delay ±30 ms, eye
    /// offset ±1 cm, focal length ±5 %, gyro scale ±1 %, misalignment ±0.5°, backlash 0–0.1°, target 0.4–2 m.
    pub fn issue16(plant: &PlantConfig) -> Self {
        let latency = plant.imu.latency_s;
        let delay = plant.camera.processing_delay_s;
        Self {
            servo_bandwidth_hz: [6.0, 30.0],
            imu_latency_s: [0.5 * latency, 1.5 * latency],
            camera_processing_delay_s: [delay - 0.03, delay + 0.03],
            eye_offset_m: [-0.01, 0.01],
            focal: [-0.05, 0.05],
            gyro_scale: [-0.01, 0.01],
            misalignment_deg: [-0.5, 0.5],
            backlash_deg: [0.0, 0.1],
            target_distance_m: [0.4, 2.0],
        }
    }
}

/// One robot of the study. What the ranges leave alone (principal points, accelerometer scale, eye-to-eye
/// offsets, friction, the jitter) is drawn from config/plant.toml's tolerances, as in every run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DrawnPlant {
    pub index: usize,
    pub servo_bandwidth_hz: f64,
    pub imu_latency_s: f64,
    pub camera_processing_delay_s: f64,
    pub target_distance_m: f64,
    pub unit: Unit,
}

fn within(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    uniform(rng, lo, hi)
}

/// Plant `index` of the study with seed `study_seed`: a function of these alone (its own stream).
pub fn draw_plant(r: &Ranges, tol: &Tolerances, study_seed: u64, index: usize) -> DrawnPlant {
    let mut rng = ChaCha8Rng::seed_from_u64(study_seed);
    rng.set_stream(index as u64);
    let rng = &mut rng;
    let own = Tolerances {
        imu_to_eyes_sigma_m: 0.0,
        ..tol.clone()
    };
    let mut unit = Unit::draw(&own, rng.random());
    let common: [f64; 3] = std::array::from_fn(|_| within(rng, r.eye_offset_m));
    for eye in &mut unit.eye_offset_error_m {
        for (e, c) in eye.iter_mut().zip(common) {
            *e += c;
        }
    }
    for c in &mut unit.cameras {
        c.focal = within(rng, r.focal);
    }
    unit.gyro.scale = std::array::from_fn(|_| within(rng, r.gyro_scale));
    let [lo, hi] = r.misalignment_deg.map(f64::to_radians);
    unit.gyro.misalignment_rad = AxisError::leaning(rng, lo, hi);
    unit.acc.misalignment_rad = AxisError::leaning(rng, lo, hi);
    for g in unit.joints.iter_mut().flatten() {
        g.backlash_rad = within(rng, r.backlash_deg).to_radians();
    }
    DrawnPlant {
        index,
        servo_bandwidth_hz: within(rng, r.servo_bandwidth_hz),
        imu_latency_s: within(rng, r.imu_latency_s),
        camera_processing_delay_s: within(rng, r.camera_processing_delay_s),
        target_distance_m: within(rng, r.target_distance_m),
        unit,
    }
}

impl DrawnPlant {
    /// The plant file's robot with this one's servo, IMU latency and camera delay.
    pub fn plant(&self, base: &PlantConfig) -> PlantConfig {
        let mut p = base.clone();
        p.servo.bandwidth_hz = self.servo_bandwidth_hz;
        p.imu.latency_s = self.imu_latency_s;
        p.camera.processing_delay_s = self.camera_processing_delay_s;
        p
    }

    /// The experiment with this plant's target distance.
    pub fn experiment(&self, base: &Experiment) -> Experiment {
        Experiment {
            target_distance_m: self.target_distance_m,
            ..base.clone()
        }
    }
}

/// One run of the study: a plant, a seed, a stimulus, every mode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunRow {
    pub plant: usize,
    pub seed: u64,
    pub experiment: String,
    pub freq_hz: f64,
    pub target_distance_m: f64,
    /// `best`'s estimate of the target's distance over the steady part of the run, mean, m.
    pub law_range_m: f64,
    /// Residual ratio per mode (`off` is the baseline, 1).
    pub residual_ratio: BTreeMap<String, f64>,
}

/// The residual ratio of one mode over the runs of one experiment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub p50: f64,
    pub p90: f64,
    pub max: f64,
    pub n: usize,
}

/// `experiments` of robustness.json: per stimulus (`STIMULI` key) and mode.
pub type Summaries = BTreeMap<String, BTreeMap<String, Summary>>;

/// A stimulus's key in robustness.json and its CDF file's stem.
pub fn stimulus_key(name: &str, freq_hz: f64) -> String {
    format!("{name} {freq_hz} Hz")
}

/// Per stimulus and mode, the percentiles of the residual ratio over `rows` (a mode with no finite ratio
/// is left out).
pub fn summarize(rows: &[RunRow]) -> Summaries {
    let mut ratios: BTreeMap<String, BTreeMap<String, Vec<f64>>> = BTreeMap::new();
    for r in rows {
        let key = stimulus_key(&r.experiment, r.freq_hz);
        for (mode, ratio) in &r.residual_ratio {
            let modes = ratios.entry(key.clone()).or_default();
            modes.entry(mode.clone()).or_default().push(*ratio);
        }
    }
    ratios
        .into_iter()
        .map(|(key, modes)| {
            let modes = modes
                .into_iter()
                .filter_map(|(mode, v)| {
                    let p = Percentiles::of(&v)?;
                    Some((
                        mode,
                        Summary {
                            p50: p.p50,
                            p90: p.p90,
                            max: p.max,
                            n: p.count,
                        },
                    ))
                })
                .collect();
            (key, modes)
        })
        .collect()
}

#[derive(Debug, Clone)]
pub struct RobustnessOptions {
    /// The directory with plant.toml, fusion.toml and experiments/.
    pub config: PathBuf,
    pub plants: usize,
    /// Seeds 1..=seeds for every plant (the noise and jitter of a run).
    pub seeds: u64,
    /// Seed of the plants' draw.
    pub study_seed: u64,
    /// Simulated duration of each run, s (default: each experiment's).
    pub duration_s: Option<f64>,
    pub modes: Vec<Scheme>,
    /// Worker threads.
    pub threads: usize,
}

/// What the study found (also in robustness.json).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub experiments: Summaries,
    pub ranges: Ranges,
    pub plants: Vec<DrawnPlant>,
    pub runs: Vec<RunRow>,
    pub study_seed: u64,
    pub seeds: Vec<u64>,
    pub modes: Vec<String>,
    pub wall_time_s: f64,
}

struct Job {
    plant: usize,
    seed: u64,
    stimulus: usize,
}

/// One run: every mode of `modes` (`off` first) on `drawn`'s robot.
fn run_job(
    setup: &Setup,
    drawn: &DrawnPlant,
    freq: f64,
    seed: u64,
    duration: f64,
    modes: &[Scheme],
) -> RunRow {
    let plant = drawn.plant(&setup.plant);
    let exp = drawn.experiment(&setup.exp);
    let opts = RunOptions {
        seed,
        ..setup.options(freq, 1.0, duration, None)
    };
    let runs: Vec<_> = modes
        .iter()
        .map(|&scheme| {
            let mut vision = observation_model(&plant, seed);
            let run = run_unit(
                &plant,
                &drawn.unit,
                &setup.fusion,
                &exp,
                &opts,
                scheme,
                &mut vision,
            );
            (scheme, run)
        })
        .collect();
    let fit = exp.single_frequency().then_some(freq);
    let law_range_m = runs
        .iter()
        .find(|(s, _)| *s == Scheme::Best)
        .and_then(|(_, r)| depth_estimate(r, &plant, exp.steady_after_s))
        .map_or(f64::NAN, |d| d.mean_m);
    RunRow {
        plant: drawn.index,
        seed,
        experiment: setup.name.clone(),
        freq_hz: freq,
        target_distance_m: drawn.target_distance_m,
        law_range_m,
        residual_ratio: setup
            .metrics(&runs, fit)
            .into_iter()
            .map(|(s, m)| (s.to_string(), m.residual_ratio))
            .collect(),
    }
}

/// Runs the study and writes robustness.json and `cdf-NAME-FREQ.png` per stimulus into `out`.
pub fn robustness(o: &RobustnessOptions, out: &Path) -> Result<Report, LabError> {
    let setups = STIMULI
        .iter()
        .map(|(name, _)| Setup::load(&o.config, name, 1, None))
        .collect::<Result<Vec<_>, _>>()?;
    let base = &setups[0].plant;
    let ranges = Ranges::issue16(base);
    let plants: Vec<DrawnPlant> = (0..o.plants)
        .map(|i| draw_plant(&ranges, &base.tolerances, o.study_seed, i))
        .collect();
    let seeds: Vec<u64> = (1..=o.seeds).collect();
    let jobs: Vec<Job> = (0..o.plants)
        .flat_map(|plant| {
            seeds.iter().flat_map(move |&seed| {
                (0..STIMULI.len()).map(move |stimulus| Job {
                    plant,
                    seed,
                    stimulus,
                })
            })
        })
        .collect();
    let modes = baseline_first(&o.modes);
    let started = Instant::now();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let every = (jobs.len() / 20).max(1);
    let work = || {
        let mut mine = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(job) = jobs.get(i) else {
                return mine;
            };
            let setup = &setups[job.stimulus];
            let duration = o.duration_s.unwrap_or(setup.exp.duration_s);
            let freq = STIMULI[job.stimulus].1;
            let row = run_job(setup, &plants[job.plant], freq, job.seed, duration, &modes);
            mine.push((i, row));
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if d.is_multiple_of(every) || d == jobs.len() {
                println!(
                    "robustness: {d}/{} runs ({:.0} %), {:.1} s",
                    jobs.len(),
                    100.0 * d as f64 / jobs.len() as f64,
                    started.elapsed().as_secs_f64()
                );
            }
        }
    };
    let mut rows: Vec<(usize, RunRow)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..o.threads.max(1)).map(|_| s.spawn(work)).collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    rows.sort_by_key(|(i, _)| *i);
    let runs: Vec<RunRow> = rows.into_iter().map(|(_, r)| r).collect();
    let report = Report {
        experiments: summarize(&runs),
        ranges,
        plants,
        runs,
        study_seed: o.study_seed,
        seeds,
        modes: modes.iter().map(|m| m.to_string()).collect(),
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    write_json(&out.join("robustness.json"), &report)?;
    for (name, freq) in STIMULI {
        let key = stimulus_key(name, freq);
        let ratios: Vec<(String, Vec<f64>)> = modes
            .iter()
            .map(|m| {
                let v = report
                    .runs
                    .iter()
                    .filter(|r| r.experiment == name && r.freq_hz == freq)
                    .filter_map(|r| r.residual_ratio.get(m.name()).copied())
                    .collect();
                (m.to_string(), v)
            })
            .collect();
        let series: Vec<cdf::Sample> = ratios
            .iter()
            .map(|(m, v)| (m.as_str(), v.as_slice()))
            .collect();
        cdf::cdf(
            &out.join(format!("cdf-{name}-{freq}.png")),
            &format!(
                "{key}: residual ratio over {} plants × {} seeds",
                o.plants, o.seeds
            ),
            "residual ratio (reflexes on / eyes fixed)",
            &series,
        )?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    fn plant() -> PlantConfig {
        gaze_common::config::load(&config_dir().join("plant.toml")).unwrap()
    }

    fn inside(v: f64, [lo, hi]: [f64; 2]) -> bool {
        v >= lo && v <= hi
    }

    #[test]
    fn drawn_plants_are_inside_the_ranges_and_a_function_of_the_study_seed_and_index() {
        let p = plant();
        let r = Ranges::issue16(&p);
        assert!(
            (r.imu_latency_s[0] - 0.0024).abs() < 1e-12
                && (r.imu_latency_s[1] - 0.0072).abs() < 1e-12
        );
        let plants: Vec<DrawnPlant> = (0..200)
            .map(|i| draw_plant(&r, &p.tolerances, 7, i))
            .collect();
        assert_eq!(plants[3], draw_plant(&r, &p.tolerances, 7, 3));
        assert_ne!(plants[3], draw_plant(&r, &p.tolerances, 8, 3));
        for d in &plants {
            assert!(inside(d.servo_bandwidth_hz, r.servo_bandwidth_hz), "{d:?}");
            assert!(inside(d.imu_latency_s, r.imu_latency_s), "{d:?}");
            assert!(inside(
                d.camera_processing_delay_s,
                r.camera_processing_delay_s
            ));
            assert!(inside(d.target_distance_m, r.target_distance_m));
            let u = &d.unit;
            assert!(u.cameras.iter().all(|c| inside(c.focal, r.focal)));
            assert!(u.gyro.scale.iter().all(|s| inside(*s, r.gyro_scale)));
            let lean = r.misalignment_deg.map(f64::to_radians);
            for m in [u.gyro.misalignment_rad, u.acc.misalignment_rad]
                .iter()
                .flatten()
                .flatten()
            {
                assert!(inside(*m, lean));
            }
            let play = r.backlash_deg.map(f64::to_radians);
            assert!(
                u.joints
                    .iter()
                    .flatten()
                    .all(|g| inside(g.backlash_rad, play))
            );
            // The eyes move together by the range, apart by the plant's eye-to-eye tolerance only.
            let slack = 6.0 * p.tolerances.eye_to_eye_sigma_m;
            for i in 0..3 {
                let mid = (u.eye_offset_error_m[0][i] + u.eye_offset_error_m[1][i]) / 2.0;
                assert!(inside(
                    mid,
                    [r.eye_offset_m[0] - slack, r.eye_offset_m[1] + slack]
                ));
                assert!(
                    (u.eye_offset_error_m[0][i] - u.eye_offset_error_m[1][i]).abs() < 2.0 * slack
                );
            }
        }
        // The draws span their ranges.
        let bw: Vec<f64> = plants.iter().map(|d| d.servo_bandwidth_hz).collect();
        assert!(bw.iter().any(|b| *b < 8.0) && bw.iter().any(|b| *b > 28.0));
        let applied = plants[0].plant(&p);
        assert_eq!(applied.servo.bandwidth_hz, plants[0].servo_bandwidth_hz);
        assert_eq!(
            applied.camera.processing_delay_s,
            plants[0].camera_processing_delay_s
        );
    }

    #[test]
    fn summaries_are_nearest_rank_percentiles_per_stimulus_and_mode() {
        let row = |plant, ratio: f64| RunRow {
            plant,
            seed: 1,
            experiment: "avor-roll".into(),
            freq_hz: 0.45,
            target_distance_m: 1.0,
            law_range_m: 1.0,
            residual_ratio: BTreeMap::from([("off".into(), 1.0), ("best".into(), ratio)]),
        };
        let rows: Vec<RunRow> = (0..10).map(|i| row(i, (i + 1) as f64 / 100.0)).collect();
        let s = summarize(&rows);
        let best = s["avor-roll 0.45 Hz"]["best"];
        assert_eq!(
            (best.p50, best.p90, best.max, best.n),
            (0.05, 0.09, 0.1, 10)
        );
        assert_eq!(s["avor-roll 0.45 Hz"]["off"].max, 1.0);
    }
}
