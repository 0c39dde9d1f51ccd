//! Any text through `gaze_common::config::parse` as every config type of the project (the whole
//! files and the sections that have a `Validate` of their own): errors are fine, a panic is a finding.
//! An error must name the file it was given; a motor configuration that loads must plan any target
//! inside its limits.
#![no_main]

use gaze_common::config::{ConfigError, Validate, parse};
use libfuzzer_sys::fuzz_target;
use serde::de::DeserializeOwned;
use std::path::Path;

const FILE: &str = "fuzz/config.toml";

fn check<T: DeserializeOwned + Validate>(text: &str) {
    if let Err(e) = parse::<T>(text, Path::new(FILE)) {
        let message = e.to_string();
        assert!(
            message.starts_with(FILE),
            "error without the file: {message}"
        );
        if let ConfigError::Invalid { key, .. } = &e {
            assert!(!key.is_empty(), "error without a key: {message}");
        }
    }
}

/// A motor configuration that loads must be safe to run: the plan takes any target into its limits.
fn run_motor_plan(text: &str) {
    use gaze_motor::{budget::BusBudget, config::MotorConfig, plan::BusPlan};
    let Ok(cfg) = parse::<MotorConfig>(text, Path::new(FILE)) else {
        return;
    };
    let budget = BusBudget::new(&cfg).expect("a loaded configuration fits its bus");
    let mut plan = BusPlan::new(&cfg, budget);
    for (i, n) in cfg.nodes.iter().enumerate() {
        let (lo, hi) = n.limit_counts();
        assert!(lo < 0 && hi > 0, "node[{i}] limits {lo}..{hi}");
        let _ = n.home_counts();
        plan.set_movable(i, true);
    }
    for rad in [0.0, 1e-300, 1e3, -1e3, f64::MAX, f64::MIN] {
        let targets = [Some(rad); gaze_common::msg::JOINTS];
        let cycle = plan.cycle(&targets).expect("finite targets plan");
        for &(i, counts) in &cycle.sent {
            let (lo, hi) = cfg.nodes[i].limit_counts();
            assert!((lo..=hi).contains(&counts), "node[{i}]: {rad} rad -> {counts}");
        }
    }
}

fuzz_target!(|data: &[u8]| {
    // Config files are text: take the valid UTF-8 prefix.
    let text = match std::str::from_utf8(data) {
        Ok(t) => t,
        Err(e) => std::str::from_utf8(&data[..e.valid_up_to()]).expect("valid up to here"),
    };
    // Whole files: config/*.toml, config/devices/*.toml, config/experiments/*.toml.
    check::<gaze_supervisor::config::ProcessSet>(text);
    check::<gaze_fusion::FusionConfig>(text);
    check::<gaze_tracker::TrackerConfig>(text);
    check::<gaze_camera::config::CamerasConfig>(text);
    check::<gaze_plant::PlantConfig>(text);
    check::<gaze_plant::experiment::Experiment>(text);
    check::<gaze_imu::config::XsensConfig>(text);
    check::<gaze_motor::config::MotorConfig>(text);
    run_motor_plan(text);
    // Sections with their own checks, on their own.
    check::<gaze_supervisor::config::SupervisorConfig>(text);
    check::<gaze_motor::config::NodeConfig>(text);
    check::<gaze_plant::render::RenderConfig>(text);
    check::<gaze_plant::stimulus::Component>(text);
    check::<gaze_plant::imu::ImuParams>(text);
    check::<gaze_plant::camera::CameraParams>(text);
    check::<gaze_plant::servo::ServoParams>(text);
});
