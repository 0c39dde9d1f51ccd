//! The emulated devices behind the plant: the Faulhaber bus whose eye drives start where the plant's eyes
//! look, and the Xsens MTx fed from the plant's head motion through the sensor model, silent during the
//! experiment's IMU outages.

use crate::cycle::StimulusClock;
use gaze_common::geometry::{Vec3, to_wxyz};
use gaze_common::msg::EYE_JOINT_BASE;
use gaze_emu::faulhaber::EmuConfig;
use gaze_emu::xsens::{ImuSource, Measurement};
use gaze_motor::config::MotorConfig;
use gaze_plant::experiment::{ImuOutage, imu_silent};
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

/// The IMU emulator's source: its own copy of the plant (`plant`, for the head motion), the sensor model and
/// the experiment's IMU outages. The emulator hands over each sample's nominal slot time (`emu_start_ns` + k
/// periods), so successive samples tile time exactly, as a device's own clock does, whatever the scheduling
/// jitter.
pub struct PlantImu {
    plant: Plant,
    model: ImuModel,
    clock: StimulusClock,
    emu_start_ns: u64,
    outages: Vec<ImuOutage>,
}

/// The plant's IMU as the emulator's source, silent during `outages` (on the stimulus's clock).
pub fn imu_source(
    plant: Plant,
    model: ImuModel,
    clock: StimulusClock,
    emu_start_ns: u64,
    outages: &[ImuOutage],
) -> PlantImu {
    PlantImu {
        plant,
        model,
        clock,
        emu_start_ns,
        outages: outages.to_vec(),
    }
}

impl PlantImu {
    /// Stimulus time of the sample at `t_s` of the emulator's clock, s.
    fn stimulus_time(&self, t_s: f64) -> f64 {
        self.clock.sim_time(self.emu_start_ns + (t_s * 1e9) as u64)
    }
}

impl ImuSource for PlantImu {
    fn measure(&mut self, t_s: f64) -> Measurement {
        let t = self.stimulus_time(t_s);
        let period = self.model.period_s();
        let r = self
            .model
            .read(&self.plant.imu_truth(t.max(period), period));
        let mag = r.orientation.inverse() * Vec3::from(EARTH_FIELD);
        Measurement {
            acc: r.acc.into(),
            gyr: r.gyr.into(),
            mag: mag.into(),
            quat: to_wxyz(&r.orientation),
            temp_c: 25.0,
        }
    }

    /// Until the stimulus starts its clock reads 0, before any outage.
    fn silent(&self, t_s: f64) -> bool {
        imu_silent(&self.outages, self.stimulus_time(t_s))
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
        let mut source = imu_source(plant, model, StimulusClock::default(), 5, &[]);
        let m = source.measure(2.0);
        assert!(m.gyr.iter().all(|w| w.abs() < 1e-12), "{m:?}");
        assert!((m.acc[2] - gaze_plant::G).abs() < 1e-9, "{m:?}");
        assert_eq!(m.temp_c, 25.0);
        assert!(!source.silent(2.0));
    }

    /// The outage is on the stimulus's clock, which starts with the first eye command: the emulator's time
    /// is mapped onto it, and nothing is silent before the stimulus starts.
    #[test]
    fn the_imu_is_silent_exactly_during_the_outage_on_the_stimulus_clock() {
        let cfg = plant_cfg();
        let model = ImuModel::new(cfg.imu.clone(), rand_chacha::ChaCha8Rng::seed_from_u64(1));
        let plant = Plant::new(cfg, Stimulus::new(&[], 0.5, 1.0, 0.0, 0.0, 60.0), 1.0);
        let clock = StimulusClock::default();
        let emu_start_ns = 1_000_000_000;
        let outage = ImuOutage {
            at_s: 20.0,
            duration_s: 1.0,
        };
        let source = imu_source(plant, model, clock.clone(), emu_start_ns, &[outage]);
        assert!(!source.silent(20.5), "the stimulus has not started");
        // The stimulus starts 3 s into the emulator's time: its 20 s are the emulator's 23 s.
        clock.start(emu_start_ns + 3_000_000_000);
        assert!(!source.silent(22.99));
        assert!(source.silent(23.01) && source.silent(23.99));
        assert!(!source.silent(24.01));
    }
}
