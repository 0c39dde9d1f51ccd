//! The emulated devices behind the plant: the Faulhaber bus whose eye drives start where the plant's eyes
//! look, and the Xsens MTx fed from the plant's head motion through the sensor model.

use crate::cycle::StimulusClock;
use gaze_common::geometry::{Vec3, to_wxyz};
use gaze_common::msg::EYE_JOINT_BASE;
use gaze_emu::faulhaber::EmuConfig;
use gaze_emu::xsens::Measurement;
use gaze_motor::config::MotorConfig;
use gaze_plant::imu::ImuModel;
use gaze_plant::{Plant, PlantConfig};

/// The motor bus of `motors`, with the plant's servo bandwidth and each eye drive at the plant's eye angle.
/// The simulated robot was powered up with every joint at its zero and its eyes were turned onto the target
/// since: each counter (`counter_zero_rad` 0) reads the plant's angle, which is what gaze-motor's `home =
/// "current"` takes as the reference.
pub fn motor_bus(motors: &MotorConfig, plant_cfg: &PlantConfig, plant: &Plant) -> EmuConfig {
    let mut cfg = EmuConfig::from_motor_config(motors);
    cfg.bandwidth_hz = plant_cfg.servo.bandwidth_hz;
    for node in &mut cfg.nodes {
        for (e, base) in EYE_JOINT_BASE.iter().enumerate() {
            if (base..&(base + 3)).contains(&&node.joint) {
                node.initial_rad = plant.eye_in_head(e)[node.joint - base];
            }
        }
    }
    cfg
}

/// The earth's magnetic field in the world frame (dip ≈ 60°, normalised), for the magnetometer.
const EARTH_FIELD: [f64; 3] = [0.5, 0.0, -0.866];

/// The IMU emulator's source: its own copy of the plant (`plant`, for the head motion) and the sensor model.
/// The emulator hands over each sample's nominal slot time (`emu_start_ns` + k periods), so successive
/// samples tile time exactly, as a device's own clock does, whatever the scheduling jitter.
pub fn imu_source(
    plant: Plant,
    mut model: ImuModel,
    clock: StimulusClock,
    emu_start_ns: u64,
) -> impl FnMut(f64) -> Measurement + Send {
    move |t_s: f64| {
        let t = clock.sim_time(emu_start_ns + (t_s * 1e9) as u64);
        let period = model.period_s();
        let r = model.read(&plant.imu_truth(t.max(period), period));
        let mag = r.orientation.inverse() * Vec3::from(EARTH_FIELD);
        Measurement {
            acc: r.acc.into(),
            gyr: r.gyr.into(),
            mag: mag.into(),
            quat: to_wxyz(&r.orientation),
            temp_c: 25.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_plant::stimulus::Stimulus;
    use rand::SeedableRng;

    fn plant_cfg() -> PlantConfig {
        gaze_common::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/plant.toml"
        )))
        .unwrap()
    }

    #[test]
    fn eye_drives_start_at_the_plants_eye_angles() {
        let cfg = plant_cfg();
        let plant = Plant::new(
            cfg.clone(),
            Stimulus::new(&[], 0.5, 1.0, 0.0, 0.0, 10.0),
            1.0,
        );
        let motors: MotorConfig = gaze_common::config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/devices/motors.toml"
        )))
        .unwrap();
        let bus = motor_bus(&motors, &cfg, &plant);
        assert_eq!(bus.bandwidth_hz, cfg.servo.bandwidth_hz);
        let mut eye_drives = 0;
        for node in &bus.nodes {
            for (e, &base) in EYE_JOINT_BASE.iter().enumerate() {
                if (base..base + 3).contains(&node.joint) {
                    assert_eq!(node.initial_rad, plant.eye_in_head(e)[node.joint - base]);
                    eye_drives += 1;
                }
            }
        }
        assert_eq!(eye_drives, 6);
    }

    #[test]
    fn the_imu_at_rest_before_the_stimulus_feels_gravity_and_no_turn() {
        let cfg = plant_cfg();
        let model = ImuModel::new(
            cfg.imu.without_noise(),
            rand_chacha::ChaCha8Rng::seed_from_u64(1),
        );
        let plant = Plant::new(cfg, Stimulus::new(&[], 0.5, 1.0, 0.0, 0.0, 10.0), 1.0);
        let mut source = imu_source(plant, model, StimulusClock::default(), 5);
        let m = source(2.0);
        assert!(m.gyr.iter().all(|w| w.abs() < 1e-12), "{m:?}");
        assert!((m.acc[2] - gaze_plant::G).abs() < 1e-9, "{m:?}");
        assert_eq!(m.temp_c, 25.0);
    }
}
