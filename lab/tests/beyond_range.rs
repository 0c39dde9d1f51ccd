//! The experiments past the eyes' range and of the IMU's outages offline (config/experiments/yaw-turn.toml,
//! spin.toml, imu-outage.toml, imu-outage-5s.toml): each runs end to end through `scripts/gaze experiment`'s
//! code and writes its keys into metrics.json, and an outage reaches the law as the live service would see it.
//! The figures themselves are measured by `scripts/gaze experiment NAME`; these tests bound what must hold
//! whatever the law's tuning, and what `best` must do there with a wide margin: quick phases instead of a
//! stop, and an outage that leaves its bias where it was.

use gaze_common::config::load;
use gaze_common::msg::Truth;
use gaze_fusion::{FusionConfig, Scheme};
use gaze_lab::runner::{RunOptions, observation_model, run};
use gaze_lab::schemes::Setup;
use gaze_lab::single::{SingleOptions, single};
use gaze_plant::PlantConfig;
use gaze_plant::experiment::Experiment;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

/// `single` on experiment `name` for `duration_s`, `off` and `best`; its metrics.json.
fn metrics_json(name: &str, duration_s: f64) -> Value {
    let out = std::env::temp_dir().join(format!("gaze-beyond-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&out).unwrap();
    let setup = Setup::load(&config_dir(), name, 1, None).unwrap();
    let opts = SingleOptions {
        freq_hz: None,
        duration_s: Some(duration_s),
        rate_hz: None,
        live: false,
        modes: vec![Scheme::Best],
    };
    single(&setup, &opts, &out).unwrap();
    let doc: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    doc
}

/// A number of metrics.json, or a panic naming where it should be.
fn number(v: &Value, path: &str) -> f64 {
    v.pointer(path)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{path}: {:?}", v.pointer(path)))
}

/// Every mode has the figures beyond the range, each a time within the steady span or an error.
fn assert_range_keys(doc: &Value, steady_s: f64) {
    for mode in ["off", "best"] {
        let m = |k: &str| number(doc, &format!("/modes/{mode}/{k}"));
        assert!(m("slow_phase_rms_deg") >= 0.0);
        assert!(m("slow_phase_ratio").is_finite());
        assert!(m("quick_phases/count") >= 0.0);
        for k in ["time_at_stop_s", "time_lost_s"] {
            assert!((0.0..=steady_s).contains(&m(k)), "{mode} {k}: {}", m(k));
        }
    }
    assert_eq!(number(doc, "/range/quick_phase_deg_s"), 100.0);
    assert_eq!(number(doc, "/range/eye_stops_deg/0"), 30.0);
}

#[test]
fn the_yaw_turn_and_the_spin_write_their_keys_and_eyes_held_still_lose_the_target() {
    let turn = metrics_json("yaw-turn", 20.0);
    assert_range_keys(&turn, 12.0);
    // Eyes fixed in the head on a ±60° turn: the target is out of the image (±22.5° of field) whenever the
    // head is more than about 22.5° off it, about three quarters of the time; they never move, so no quick
    // phase and no stop, and the slow phase is all of the residual.
    let off = |k: &str| number(&turn, &format!("/modes/off/{k}"));
    assert!(off("time_lost_s") > 0.5 * 12.0, "{}", off("time_lost_s"));
    assert_eq!(
        (off("quick_phases/count"), off("time_at_stop_s")),
        (0.0, 0.0)
    );
    assert!((off("slow_phase_rms_deg") - off("residual_rms_deg")).abs() < 1e-9);
    assert!(turn.pointer("/modes/off/quick_phases/mean_duration_s") == Some(&Value::Null));

    // `best` makes quick phases where the stops would hold it, and is never at one.
    for doc in [&turn, &metrics_json("spin", 23.0)] {
        let best = |k: &str| number(doc, &format!("/modes/best/{k}"));
        assert!(
            best("quick_phases/count") >= 5.0,
            "{}",
            best("quick_phases/count")
        );
        assert_eq!(best("time_at_stop_s"), 0.0);
        assert!(best("quick_phases/max_duration_s") <= 0.1);
        // Between them it holds the world: the eye turns in it at a quarter of the head's speed or less
        // (0.12 on the yaw turn, 0.26 on the spin over the whole runs).
        let held = best("slow_phase_eye_speed_ratio");
        assert!(held < 0.5, "{held}");
    }

    let spin = metrics_json("spin", 23.0);
    assert_range_keys(&spin, 18.0);
    // 30°/s for 18 s of steady state: the head is out of the fixed eyes' view after the first second.
    assert!(number(&spin, "/modes/off/time_lost_s") > 15.0);
    assert_eq!(
        spin.pointer("/modes/best/gain"),
        Some(&Value::Null),
        "a rate has no gain"
    );
}

#[test]
fn an_imu_outage_of_either_length_is_judged_per_mode() {
    for (name, outage_s) in [("imu-outage", 1.0), ("imu-outage-5s", 5.0)] {
        // To the outage's end, its second after and a little more.
        let doc = metrics_json(name, 20.0 + outage_s + 2.0);
        assert_range_keys(&doc, 14.0 + outage_s);
        assert_eq!(number(&doc, "/imu_outages/0/duration_s"), outage_s);
        assert_eq!(number(&doc, "/after_outage_s"), 1.0);
        for mode in ["off", "best"] {
            let o = |k: &str| number(&doc, &format!("/modes/{mode}/imu_outages/0/{k}"));
            assert_eq!((o("at_s"), o("duration_s")), (20.0, outage_s));
            for k in [
                "steady_rms_deg",
                "during_rms_deg",
                "during_max_error_deg",
                "after_rms_deg",
            ] {
                // An angle.
                assert!(o(k) > 0.0 && o(k) <= 180.0, "{name} {mode} {k}: {}", o(k));
            }
            assert!((o("after_ratio") - o("after_rms_deg") / o("steady_rms_deg")).abs() < 1e-9);
        }
        // Offline the law's bias estimate is recorded: `best` does not learn a false one from frames it
        // cannot place on the IMU's time axis (0.004–0.007 °/s measured), and is back within 2× its steady
        // residual within a second (0–0.4 s).
        let bias = number(&doc, "/modes/best/imu_outages/0/law_gyro_bias_change_deg_s");
        assert!((0.0..0.05).contains(&bias), "{name}: {bias} °/s");
        let recovery = number(&doc, "/modes/best/imu_outages/0/recovery_s");
        assert!(recovery < 1.0, "{name}: {recovery} s");
        assert!(
            doc.pointer("/modes/off/imu_outages/0/law_gyro_bias_change_deg_s")
                .is_none()
        );
    }
}

fn configs(name: &str) -> (PlantConfig, FusionConfig, Experiment) {
    let d = config_dir();
    (
        load(&d.join("plant.toml")).unwrap(),
        load(&d.join("fusion.toml")).unwrap(),
        load(&d.join("experiments").join(format!("{name}.toml"))).unwrap(),
    )
}

/// The most any eye joint moves over `[from, to)`, deg.
fn eye_travel_deg(truth: &[Truth], from: f64, to: f64) -> f64 {
    let span: Vec<&Truth> = truth
        .iter()
        .filter(|t| (from..to).contains(&t.sim_time_s))
        .collect();
    (0..2)
        .flat_map(|e| (0..3).map(move |j| (e, j)))
        .map(|(e, j)| {
            let q = span.iter().map(|t| t.eye_in_head[e][j]);
            q.clone().fold(f64::MIN, f64::max) - q.fold(f64::MAX, f64::min)
        })
        .fold(0.0, f64::max)
        .to_degrees()
}

/// Offline, an outage is what the live service makes of one: no sample reaches the law, and once the IMU
/// deadline has passed it commands at the idle rate without it. `vor` (no vision) then has nothing to steer
/// by and holds the eyes; `okr` (vision only) keeps them on the target through the idle commands, as the
/// stimulus goes on. Back on the IMU, `vor` moves again.
#[test]
fn during_an_outage_the_law_gets_no_imu_and_commands_at_the_idle_rate() {
    let (plant, fusion, exp) = configs("imu-outage");
    let [outage] = exp.imu_outage[..] else {
        panic!("{:?}", exp.imu_outage)
    };
    let opts = RunOptions {
        freq_hz: exp.freq_hz,
        amplitude_scale: 1.0,
        duration_s: outage.until_s() + 1.0,
        seed: 1,
        imu_rate_hz: None,
        truth_period_s: 0.005,
    };
    let truth = |scheme| {
        let mut vision = observation_model(&plant, 1);
        run(&plant, &fusion, &exp, &opts, scheme, &mut vision).truth
    };
    // After the deadline (50 ms) and the drives' settling.
    let (from, to) = (outage.at_s + 0.3, outage.until_s());
    let vor = truth(Scheme::Vor);
    assert!(
        eye_travel_deg(&vor, from, to) < 0.01,
        "vor held: {}°",
        eye_travel_deg(&vor, from, to)
    );
    let back = eye_travel_deg(&vor, to + 0.1, to + 0.9);
    assert!(back > 0.5, "vor moves again with the IMU: {back}°");
    let okr = truth(Scheme::Okr);
    let moved = eye_travel_deg(&okr, from, to);
    assert!(moved > 0.5, "okr commanded without the IMU: {moved}°");
}
