//! `scripts/gaze experiment NAME`: every scheme on one stimulus, offline or live; writes `metrics.json`,
//! `angles.png` and `gaze_error.png`. An experiment whose target is hidden or steps (`[[target_change]]`)
//! has each change judged per scheme (`gaze_eval::metrics::target_events`), beside the drift of `vor` (VOR
//! alone) over the same hidden interval: what the target's being hidden should cost at most.

use crate::depth::depth_estimate;
use crate::error::{LabError, write_json};
use crate::schemes::Setup;
use gaze_common::msg::Truth;
use gaze_eval::metrics::{self, TargetEvent, TargetEventMetrics};
use gaze_eval::percentiles::Percentiles;
use gaze_eval::plots::runs;
use gaze_fusion::Scheme;
use gaze_plant::experiment::Experiment;
use serde_json::{Value, json};
use std::path::Path;
use std::time::Instant;

/// One stimulus's settings beyond the experiment file.
#[derive(Debug, Clone)]
pub struct SingleOptions {
    /// Default: the experiment's.
    pub freq_hz: Option<f64>,
    /// Default: the experiment's.
    pub duration_s: Option<f64>,
    /// IMU and command rate (offline), default: the plant's.
    pub rate_hz: Option<f64>,
    /// Through the live process set instead of the offline runner.
    pub live: bool,
    pub modes: Vec<Scheme>,
}

pub fn single(setup: &Setup, o: &SingleOptions, out: &Path) -> Result<(), LabError> {
    let freq = o.freq_hz.unwrap_or(setup.exp.freq_hz);
    let duration = o.duration_s.unwrap_or(setup.exp.duration_s);
    let opts = setup.options(freq, 1.0, duration, o.rate_hz);
    let started = Instant::now();
    let (runs, latencies) = if o.live {
        setup.run_all_live(&o.modes, freq, duration, out)?
    } else {
        (setup.run_all(&o.modes, &opts), Vec::new())
    };
    let wall = started.elapsed().as_secs_f64();
    let fit = setup.exp.single_frequency().then_some(freq);
    let m = setup.metrics(&runs, fit);
    let events = target_events(&setup.exp);
    let changes: Vec<Vec<TargetEventMetrics>> = runs
        .iter()
        .map(|(_, r)| metrics::target_events(&r.truth, &setup.spec(fit), &events))
        .collect();
    let modes: serde_json::Map<String, Value> = m
        .iter()
        .zip(&changes)
        .map(|((s, mm), ch)| {
            let mut v = serde_json::to_value(mm).unwrap_or(Value::Null);
            if !events.is_empty() {
                v["target_changes"] = serde_json::to_value(ch).unwrap_or(Value::Null);
            }
            (s.to_string(), v)
        })
        .collect();
    // VOR alone, over each hidden interval of the same run: the drift a hidden target should not exceed.
    let vor_drift = |i: usize| {
        let vor = runs.iter().position(|(s, _)| *s == Scheme::Vor)?;
        changes[vor].get(i)?.error_growth_deg_s
    };
    let runner = if o.live {
        "live"
    } else if setup.render.is_some() {
        "offline-rendered"
    } else {
        "offline"
    };
    let mut doc = json!({
        "experiment": setup.name,
        "runner": runner,
        "freq_hz": freq,
        "seed": setup.seed,
        "duration_s": duration,
        "imu_rate_hz": opts.imu_rate_hz.unwrap_or(setup.plant.imu.rate_hz),
        "steady_after_s": setup.exp.steady_after_s,
        "wall_time_s": wall,
        "modes": modes,
    });
    if !events.is_empty() {
        doc["target_changes"] = setup
            .exp
            .target_change
            .iter()
            .enumerate()
            .map(|(i, c)| {
                json!({
                    "at_s": c.at_s, "hidden_s": c.hidden_s, "distance_m": c.distance_m,
                    "yaw_deg": c.yaw_deg, "pitch_deg": c.pitch_deg,
                    "vor_only_drift_deg_s": vor_drift(i),
                })
            })
            .collect();
        doc["recovery"] = json!({
            "window_s": metrics::RECOVERY_WINDOW_S, "within_steady_rms": metrics::RECOVERED_WITHIN,
        });
    }
    for (s, r) in &runs {
        let depth = depth_estimate(r, &setup.plant, setup.exp.steady_after_s);
        if let (Scheme::Best, Some(d)) = (s, depth) {
            doc["modes"][s.name()]["depth_estimate_m"] = serde_json::to_value(d)?;
            doc["modes"][s.name()]["actuation_delay_s"] = json!(r.law_actuation_delay_s);
            println!(
                "best   actuation delay {:.1} ms",
                1e3 * r.law_actuation_delay_s
            );
            println!(
                "best   depth estimate {:.3} m (true {:.3} m, RMS error {:.1} %), within 10 % from {:.1} s",
                d.mean_m,
                d.true_mean_m,
                100.0 * d.rms_error_frac,
                d.within_10pct_from_s
            );
        }
    }
    if o.live {
        doc["wire_to_wire_us"] = serde_json::to_value(Percentiles::of(&latencies))?;
    }
    let file = out.join("metrics.json");
    write_json(&file, &doc)?;
    for (s, mm) in &m {
        println!(
            "{:6} residual {:8.4}° ratio {:7.4} gain {:>7} phase {:>7} max {:7.3}° slip {:7.2} px/s {:>6} °/s p99 {:>6} °/s",
            s.name(),
            mm.residual_rms_deg,
            mm.residual_ratio,
            mm.gain.map(|g| format!("{g:.3}")).unwrap_or("-".into()),
            mm.phase_deg
                .map(|p| format!("{p:.1}°"))
                .unwrap_or("-".into()),
            mm.max_error_deg,
            mm.retinal_slip_rms_px_s,
            optional(mm.retinal_slip_rms_deg_s, 2),
            optional(mm.retinal_slip_p99_deg_s, 2),
        );
    }
    for (i, ev) in events.iter().enumerate() {
        let drift = if ev.hidden_s > 0.0 {
            format!("; VOR-only drift {} °/s", optional(vor_drift(i), 3))
        } else {
            String::new()
        };
        println!(
            "target change at {} s (hidden {} s){drift}; recovered: RMS over {} s within {}× steady",
            ev.at_s,
            ev.hidden_s,
            metrics::RECOVERY_WINDOW_S,
            metrics::RECOVERED_WITHIN
        );
        for ((s, _), ch) in runs.iter().zip(&changes) {
            if let Some(c) = ch.get(i) {
                println!(
                    "  {:6} error growth {:>7} °/s  recovered in {:>6} s (steady {:.3}°)  max {:.3}°",
                    s.name(),
                    optional(c.error_growth_deg_s, 3),
                    optional(c.recovery_s, 3),
                    c.steady_rms_deg,
                    c.max_error_deg
                );
            }
        }
    }
    let series: Vec<(&str, &[Truth])> = runs
        .iter()
        .map(|(s, r)| (s.name(), r.truth.as_slice()))
        .collect();
    let title = format!("{} at {freq} Hz ({})", setup.name, setup.exp.description);
    runs::time_series(
        &out.join("angles.png"),
        &title,
        &series,
        setup.plant.joint_order,
    )?;
    runs::gaze_error(&out.join("gaze_error.png"), &title, &series)?;
    println!(
        "wrote {} ({wall:.1} s wall for {} runs of {duration} s)",
        file.display(),
        runs.len()
    );
    Ok(())
}

/// The experiment's target changes as the metrics take them.
fn target_events(exp: &Experiment) -> Vec<TargetEvent> {
    exp.target_change
        .iter()
        .map(|c| TargetEvent {
            at_s: c.at_s,
            hidden_s: c.hidden_s.unwrap_or(0.0),
        })
        .collect()
}

/// `v` with `digits` decimals, or "-".
fn optional(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}
