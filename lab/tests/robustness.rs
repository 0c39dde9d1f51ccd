//! A small robustness study end to end: the file it writes is complete, its drawn plants lie inside the
//! ranges it states, and the same study seed gives the same file whatever the number of threads.

use gaze_lab::robustness::{RobustnessOptions, STIMULI, robustness, stimulus_key};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn options(study_seed: u64, threads: usize) -> RobustnessOptions {
    RobustnessOptions {
        config: Path::new(env!("CARGO_MANIFEST_DIR")).join("../config"),
        plants: 2,
        seeds: 1,
        study_seed,
        // Past the experiments' 8 s of start-up: 2 s of steady state.
        duration_s: Some(10.0),
        modes: gaze_fusion::Scheme::ALL.to_vec(),
        threads,
    }
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("gaze-robustness-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn study(study_seed: u64, threads: usize, name: &str) -> (Value, PathBuf) {
    let out = scratch(name);
    robustness(&options(study_seed, threads), &out).unwrap();
    let text = std::fs::read_to_string(out.join("robustness.json")).unwrap();
    let mut doc: Value = serde_json::from_str(&text).unwrap();
    doc.as_object_mut().unwrap().remove("wall_time_s");
    (doc, out)
}

fn inside(v: &Value, range: &Value) -> bool {
    let v = v.as_f64().unwrap();
    v >= range[0].as_f64().unwrap() && v <= range[1].as_f64().unwrap()
}

#[test]
fn a_small_study_writes_every_summary_its_plants_inside_the_ranges_and_repeats_from_its_seed() {
    let (doc, out) = study(5, 2, "a");
    let experiments = doc["experiments"].as_object().unwrap();
    assert_eq!(experiments.len(), STIMULI.len());
    for (name, freq) in STIMULI {
        let modes = &experiments[&stimulus_key(name, freq)];
        for mode in ["off", "okr", "vor", "paper", "best"] {
            let s = &modes[mode];
            assert_eq!(s["n"], 2, "{name} {mode}: {s}");
            let (p50, p90, max) = (s["p50"].as_f64(), s["p90"].as_f64(), s["max"].as_f64());
            assert!(p50 <= p90 && p90 <= max, "{name} {mode}: {s}");
        }
        assert_eq!(modes["off"]["max"], 1.0, "off is the baseline");
        assert!(out.join(format!("cdf-{name}-{freq}.png")).exists());
    }
    let ranges = &doc["ranges"];
    let plants = doc["plants"].as_array().unwrap();
    assert_eq!(plants.len(), 2);
    for p in plants {
        for key in [
            "servo_bandwidth_hz",
            "imu_latency_s",
            "camera_processing_delay_s",
            "target_distance_m",
        ] {
            assert!(inside(&p[key], &ranges[key]), "{key}: {p}");
        }
        let unit = &p["unit"];
        let gyro = unit["gyro"]["scale"].as_array().unwrap();
        assert!(
            gyro.iter().all(|s| inside(s, &ranges["gyro_scale"])),
            "{unit}"
        );
        for c in unit["cameras"].as_array().unwrap() {
            assert!(inside(&c["focal"], &ranges["focal"]), "{unit}");
        }
        let play = [0, 1].map(|i| ranges["backlash_deg"][i].as_f64().unwrap().to_radians());
        for g in unit["joints"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|e| e.as_array().unwrap())
        {
            let b = g["backlash_rad"].as_f64().unwrap();
            assert!(b >= play[0] && b <= play[1], "{g}");
        }
    }
    // 2 plants × 1 seed × 3 stimuli; the law is not told the drawn distance: it measures it.
    let runs = doc["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 6);
    for r in runs {
        let (est, truth) = (
            r["law_range_m"].as_f64().unwrap(),
            r["target_distance_m"].as_f64().unwrap(),
        );
        assert!((est / truth - 1.0).abs() < 0.1, "{r}");
    }

    let (again, out_again) = study(5, 1, "b");
    assert_eq!(doc, again, "same study seed, one thread instead of two");
    let (other, out_other) = study(6, 2, "c");
    assert_ne!(doc["plants"], other["plants"]);
    for d in [out, out_again, out_other] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
