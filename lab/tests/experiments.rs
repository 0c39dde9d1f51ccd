//! Offline end-to-end runs: the plant, the law and the runner together, with generous bounds (the figures
//! themselves are measured by `scripts/gaze experiment` and reported in the issue note).

use gaze_common::config::load;
use gaze_eval::metrics::{self, MetricsSpec, ModeMetrics};
use gaze_fusion::{FusionConfig, Scheme};
use gaze_lab::depth::depth_estimate;
use gaze_lab::runner::{RunOptions, run};
use gaze_plant::PlantConfig;
use gaze_plant::camera::ObservationModel;
use gaze_plant::experiment::Experiment;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn configs(name: &str) -> (PlantConfig, FusionConfig, Experiment) {
    let d = config_dir();
    (
        load(&d.join("plant.toml")).unwrap(),
        load(&d.join("fusion.toml")).unwrap(),
        load(&d.join("experiments").join(format!("{name}.toml"))).unwrap(),
    )
}

/// A plant without noise, bias, delay or servo lag, exactly as drawn.
fn ideal(plant: &mut PlantConfig, fusion: &mut FusionConfig) {
    *plant = plant.as_drawn();
    plant.imu = plant.imu.without_noise();
    plant.imu.latency_s = 0.0;
    plant.imu.orientation_error_deg = 0.0;
    plant.servo.bandwidth_hz = 200.0;
    plant.servo.max_speed_rad_s = 100.0;
    plant.servo.max_accel_rad_s2 = 1e5;
    plant.bus.base_delay_s = 0.0;
    plant.bus.baud = 1e7;
    let c = &mut plant.camera;
    c.pixel_noise_px = 0.0;
    c.pixel_quantum_px = 0.0;
    c.roll_noise_deg = 0.0;
    fusion.imu_latency_s = 0.0;
    // Commands are held between samples: aim half a period ahead.
    fusion.actuation_delay_s = 0.5 / IDEAL_RATE_HZ;
    fusion.servo_bandwidth_hz = plant.servo.bandwidth_hz;
}

/// The ideal plant's IMU and command rate: fast, so that sample-and-hold costs nothing.
const IDEAL_RATE_HZ: f64 = 480.0;

fn measure(
    plant: &PlantConfig,
    fusion: &FusionConfig,
    exp: &Experiment,
    freq: f64,
    duration: f64,
    rate: Option<f64>,
    schemes: &[Scheme],
) -> Vec<ModeMetrics> {
    let opts = RunOptions {
        freq_hz: freq,
        amplitude_scale: 1.0,
        duration_s: duration,
        seed: 3,
        imu_rate_hz: rate,
        truth_period_s: 0.005,
    };
    let spec = MetricsSpec {
        steady_from_s: exp.steady_after_s.min(duration / 2.0),
        ..gaze_lab::runner::metrics_spec(exp, plant, Some(freq))
    };
    let mut out = Vec::new();
    let mut off = None;
    for &s in [Scheme::Off].iter().chain(schemes) {
        let mut vision = ObservationModel::new(plant.camera.clone(), ChaCha8Rng::seed_from_u64(9));
        let truth = run(plant, fusion, exp, &opts, s, &mut vision);
        let m = metrics::compute(&truth.truth, &spec);
        let base = *off.get_or_insert(m.residual_rms_deg);
        let m = m.with_baseline(base);
        eprintln!(
            "{s}: ratio {:.4} rms {:.3}°",
            m.residual_ratio, m.residual_rms_deg
        );
        out.push(m);
    }
    out
}

#[test]
fn ideal_plant_pure_rotation_gives_near_zero_error() {
    let (mut p, mut f, e) = configs("avor-roll");
    ideal(&mut p, &mut f);
    let m = measure(
        &p,
        &f,
        &e,
        0.45,
        14.0,
        Some(IDEAL_RATE_HZ),
        &[Scheme::Vor, Scheme::Best],
    );
    assert!(m[1].residual_ratio < 0.03, "vor {:?}", m[1]);
    assert!(m[2].residual_ratio < 0.01, "best {:?}", m[2]);
}

/// The realistic plant, short runs: every experiment's reflexes beat the fixed eyes, ours by a wide margin.
#[test]
fn avor_roll_best_beats_off_tenfold_and_the_paper_beats_off() {
    let (p, f, e) = configs("avor-roll");
    let m = measure(&p, &f, &e, 0.45, 16.0, None, &[Scheme::Paper, Scheme::Best]);
    assert!(m[1].residual_ratio < 0.6, "paper {:?}", m[1]);
    assert!(m[2].residual_ratio < 0.1, "best {:?}", m[2]);
    let gain = m[2].gain.unwrap();
    assert!((gain - 1.0).abs() < 0.1, "best gain {gain}");
}

#[test]
fn lvor_okr_best_holds_fixation_where_okr_lags() {
    let (p, f, e) = configs("lvor-okr");
    let m = measure(&p, &f, &e, 0.5, 16.0, None, &[Scheme::Okr, Scheme::Best]);
    let (okr, best) = (&m[1], &m[2]);
    assert!(okr.phase_deg.unwrap() < -5.0, "OKR alone lags: {okr:?}");
    assert!(best.residual_ratio < 0.2, "best {best:?}");
    assert!(
        best.residual_rms_deg < okr.residual_rms_deg / 2.5,
        "best {best:?} okr {okr:?}"
    );
}

#[test]
fn combined_best_beats_off_tenfold() {
    let (p, f, e) = configs("combined");
    let m = measure(&p, &f, &e, 0.25, 16.0, None, &[Scheme::Best]);
    assert!(m[1].residual_ratio < 0.1, "best {:?}", m[1]);
}

#[test]
fn a_run_is_deterministic_from_its_seed() {
    let (p, f, e) = configs("combined");
    let opts = RunOptions {
        freq_hz: 0.25,
        amplitude_scale: 1.0,
        duration_s: 4.0,
        seed: 11,
        imu_rate_hz: None,
        truth_period_s: 0.01,
    };
    let go = |seed: u64| {
        let mut vision = ObservationModel::new(p.camera.clone(), ChaCha8Rng::seed_from_u64(seed));
        run(
            &p,
            &f,
            &e,
            &RunOptions {
                seed,
                ..opts.clone()
            },
            Scheme::Best,
            &mut vision,
        )
    };
    let (a, b, c) = (go(11), go(11), go(12));
    assert_eq!(a.truth, b.truth);
    assert_eq!(a.law_range_m, b.law_range_m);
    assert_ne!(a.truth, c.truth);
}

/// The law is not told the target's distance: with its prior at 1 m it measures 0.4 and 0.6 m with its eyes,
/// within 10 % from 3 s on, and 2 m within 15 %; the stereo pairs do it (without them it is 3 times further off).
#[test]
fn best_measures_the_target_distance_with_its_eyes() {
    let (p, f, mut e) = configs("lvor-okr");
    assert_eq!(f.target_depth_m, 1.0);
    let opts = RunOptions {
        freq_hz: 0.25,
        amplitude_scale: 1.0,
        duration_s: 16.0,
        seed: 3,
        imu_rate_hz: None,
        truth_period_s: 0.005,
    };
    let go = |f: &FusionConfig, e: &Experiment| {
        let mut vision = ObservationModel::new(p.camera.clone(), ChaCha8Rng::seed_from_u64(9));
        let r = run(&p, f, e, &opts, Scheme::Best, &mut vision);
        depth_estimate(&r, &p, e.steady_after_s).unwrap()
    };
    for d in [0.4, 0.6, 2.0] {
        e.target_distance_m = d;
        let est = go(&f, &e);
        eprintln!("{d} m: {est:?}");
        if d < 1.0 {
            assert!(est.within_10pct_from_s <= 3.0, "{d} m: {est:?}");
            assert!(est.max_error_frac < 0.1, "{d} m: {est:?}");
        } else {
            // At 2 m a camera's principal point 0.5 px off is 5 % of range through a 7 cm baseline: vergence
            // is calibration-limited there (motion parallax is not; not used yet).
            assert!(est.rms_error_frac < 0.15, "{d} m: {est:?}");
        }
        let mut blind = f.clone();
        blind.best.range_gain = 0.0;
        let unpaired = go(&blind, &e);
        assert!(
            unpaired.rms_error_frac > 3.0 * est.rms_error_frac,
            "{d} m without pairs: {unpaired:?}"
        );
    }
}

/// Past the paper's band, at constant peak velocity (the sweep's 63°/s): at 3 Hz `best` still takes out most
/// of the motion, and at 8 Hz (the loop's bandwidth; at the drive's acceleration limit) and 10 Hz it never adds
/// to it.
#[test]
fn best_helps_at_3_hz_and_never_amplifies_at_8_and_10() {
    let (p, f, e) = configs("avor-roll");
    for (freq, bound) in [(3.0, 0.15), (8.0, 1.0), (10.0, 1.0)] {
        let opts = RunOptions {
            freq_hz: freq,
            amplitude_scale: 1.0 / freq,
            duration_s: 14.0,
            seed: 3,
            imu_rate_hz: None,
            truth_period_s: 0.005,
        };
        let spec = MetricsSpec {
            steady_from_s: 7.0,
            ..gaze_lab::runner::metrics_spec(&e, &p, Some(freq))
        };
        let rms = |s| {
            let mut vision = ObservationModel::new(p.camera.clone(), ChaCha8Rng::seed_from_u64(9));
            metrics::compute(&run(&p, &f, &e, &opts, s, &mut vision).truth, &spec).residual_rms_deg
        };
        let ratio = rms(Scheme::Best) / rms(Scheme::Off);
        eprintln!("{freq} Hz: best ratio {ratio:.3}");
        assert!(ratio <= bound, "{freq} Hz: best ratio {ratio}");
    }
}
