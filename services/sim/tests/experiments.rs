//! Offline end-to-end runs: the plant, the law and the runner together, with generous bounds (the figures
//! themselves are measured by `scripts/gaze experiment` and reported in the issue note).

use gaze_common::config::load;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_sim::metrics::{self, MetricsSpec, ModeMetrics};
use gaze_sim::plant::PlantConfig;
use gaze_sim::plant::camera::ObservationModel;
use gaze_sim::runner::{Experiment, RunOptions, run};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

pub fn configs(name: &str) -> (PlantConfig, FusionConfig, Experiment) {
    let d = config_dir();
    (
        load(&d.join("plant.toml")).unwrap(),
        load(&d.join("fusion.toml")).unwrap(),
        load(&d.join("experiments").join(format!("{name}.toml"))).unwrap(),
    )
}

/// A plant without noise, bias, delay or servo lag.
pub fn ideal(plant: &mut PlantConfig, fusion: &mut FusionConfig) {
    let i = &mut plant.imu;
    i.latency_s = 0.0;
    i.gyro_noise_density_deg_s_rthz = 0.0;
    i.gyro_bias_sigma_deg_s = 0.0;
    i.gyro_bias_walk_deg_s_rts = 0.0;
    i.acc_noise_density_m_s2_rthz = 0.0;
    i.acc_bias_sigma_m_s2 = 0.0;
    i.acc_bias_walk_m_s2_rts = 0.0;
    i.orientation_error_deg = 0.0;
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
}

/// The ideal plant's IMU and command rate: fast, so that sample-and-hold costs nothing.
pub const IDEAL_RATE_HZ: f64 = 480.0;

pub fn measure(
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
        freq_hz: Some(freq),
        axis: exp.axis_index().unwrap(),
        order: plant.joint_order,
    };
    let mut out = Vec::new();
    let mut off = None;
    for &s in [Scheme::Off].iter().chain(schemes) {
        let mut vision = ObservationModel::new(plant.camera.clone(), ChaCha8Rng::seed_from_u64(9));
        let truth = run(plant, fusion, exp, &opts, s, &mut vision);
        let m = metrics::compute(&truth, &spec);
        let base = *off.get_or_insert(m.residual_rms_deg);
        let m = m.with_baseline(base);
        if std::env::var("VERBOSE").is_ok() { eprintln!("{s}: {m:?}"); }
        out.push(m);
    }
    out
}

#[test]
pub fn ideal_plant_pure_rotation_gives_near_zero_error() {
    let (mut p, mut f, e) = configs("avor-roll");
    ideal(&mut p, &mut f);
    let m = measure(&p, &f, &e, 0.45, 14.0, Some(IDEAL_RATE_HZ), &[Scheme::Vor, Scheme::Best]);
    assert!(m[1].residual_ratio < 0.03, "vor {:?}", m[1]);
    assert!(m[2].residual_ratio < 0.01, "best {:?}", m[2]);
}
