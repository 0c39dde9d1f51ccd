//! Timing jitter of the robot's data paths: when an IMU frame arrives, when a command's bus write starts,
//! and how far a camera frame's stamp is from its exposure's middle. Each path draws from its own stream of
//! the run's seed, so every scheme of a comparison sees the same jitter and one path's draws never move
//! another's.

use crate::PlantConfig;
use crate::unit::uniform;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Streams 2–4 of the run's seed (stream 0: IMU noise, 1: the unit).
const IMU_STREAM: u64 = 2;
const BUS_STREAM: u64 = 3;
const CAMERA_STREAM: u64 = 4;

pub struct Jitter {
    imu_frame_s: f64,
    bus_write_s: f64,
    camera_stamp_s: f64,
    imu: ChaCha8Rng,
    bus: ChaCha8Rng,
    camera: ChaCha8Rng,
}

fn stream(seed: u64, n: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(n);
    rng
}

impl Jitter {
    pub fn new(cfg: &PlantConfig, seed: u64) -> Self {
        Self {
            imu_frame_s: cfg.imu.frame_jitter_s,
            bus_write_s: cfg.bus.write_jitter_s,
            camera_stamp_s: cfg.camera.stamp_jitter_s,
            imu: stream(seed, IMU_STREAM),
            bus: stream(seed, BUS_STREAM),
            camera: stream(seed, CAMERA_STREAM),
        }
    }

    /// The next IMU frame's arrival beyond its nominal latency, s (uniform, never early).
    pub fn imu_frame_s(&mut self) -> f64 {
        uniform(&mut self.imu, 0.0, self.imu_frame_s)
    }

    /// The next command's bus write start beyond its nominal delay, s (uniform, never early).
    pub fn bus_write_s(&mut self) -> f64 {
        uniform(&mut self.bus, 0.0, self.bus_write_s)
    }

    /// The next frame's stamp − its exposure's true middle, s (normal, either sign).
    pub fn camera_stamp_s(&mut self) -> f64 {
        let z: f64 = StandardNormal.sample(&mut self.camera);
        z * self.camera_stamp_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> PlantConfig {
        gaze_common::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/plant.toml"
        )))
        .unwrap()
    }

    #[test]
    fn each_path_jitters_within_its_figure_and_repeats_with_its_seed() {
        let cfg = config();
        let draw = |seed| {
            let mut j = Jitter::new(&cfg, seed);
            (0..2000)
                .map(|_| [j.imu_frame_s(), j.bus_write_s(), j.camera_stamp_s()])
                .collect::<Vec<_>>()
        };
        let a = draw(3);
        assert_eq!(a, draw(3));
        assert_ne!(a, draw(4));
        for [imu, bus, _] in &a {
            assert!((0.0..=cfg.imu.frame_jitter_s).contains(imu), "{imu}");
            assert!((0.0..=cfg.bus.write_jitter_s).contains(bus), "{bus}");
        }
        let sd = (a.iter().map(|d| d[2] * d[2]).sum::<f64>() / a.len() as f64).sqrt();
        let want = cfg.camera.stamp_jitter_s;
        assert!(
            (sd - want).abs() < 0.1 * want,
            "stamp σ {sd}, configured {want}"
        );
        // One path's draws do not depend on whether the others are drawn.
        let mut only_stamps = Jitter::new(&cfg, 3);
        let stamps: Vec<f64> = (0..2000).map(|_| only_stamps.camera_stamp_s()).collect();
        assert!(stamps.iter().zip(&a).all(|(s, d)| *s == d[2]));
    }
}
