//! `scripts/gaze experiment NAME`: every scheme on one stimulus, offline or live; writes `metrics.json`,
//! `angles.png` and `gaze_error.png`. Every scheme gets the figures beyond the eyes' range
//! (`gaze_eval::range`: slow-phase residual, quick phases, time at a stop, time with the target out of the
//! image). An experiment whose target is hidden or steps (`[[target_change]]`) has each change judged per
//! scheme (`gaze_eval::metrics::target_events`), beside the drift of `vor` (VOR alone) over the same hidden
//! interval: what the target's being hidden should cost at most. One whose IMU falls silent
//! (`[[imu_outage]]`) has each outage judged per scheme (`gaze_eval::metrics::imu_outages`), with, offline,
//! how far `best`'s gyro bias estimate moved over it.

use crate::depth::depth_estimate;
use crate::error::{LabError, write_json};
use crate::runner::{OfflineRun, range_spec};
use crate::schemes::Setup;
use gaze_common::msg::Truth;
use gaze_eval::metrics::{self, ImuOutageEvent, ImuOutageMetrics, TargetEvent, TargetEventMetrics};
use gaze_eval::percentiles::Percentiles;
use gaze_eval::plots::runs;
use gaze_eval::range::{self, RangeMetrics};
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
    let off_rms = m.first().map_or(f64::NAN, |(_, mm)| mm.residual_rms_deg);
    let beyond: Vec<RangeMetrics> = runs
        .iter()
        .map(|(_, r)| range::compute(&r.truth, &range_spec(&setup.exp, &setup.plant)))
        .collect();
    // The first run is `off`, the eyes fixed in the head.
    let off_speed = beyond
        .first()
        .map_or(f64::NAN, |b| b.slow_phase_eye_speed_deg_s);
    let beyond: Vec<RangeMetrics> = beyond
        .into_iter()
        .map(|b| b.with_baseline(off_rms, off_speed))
        .collect();
    let outages = imu_outage_events(&setup.exp);
    let outage_metrics: Vec<Vec<ImuOutageMetrics>> = runs
        .iter()
        .map(|(_, r)| metrics::imu_outages(&r.truth, &setup.spec(fit), &outages))
        .collect();
    let modes: serde_json::Map<String, Value> = m
        .iter()
        .zip(&changes)
        .zip(beyond.iter().zip(&outage_metrics).zip(&runs))
        .map(|(((s, mm), ch), ((b, om), (_, r)))| {
            let mut v = serde_json::to_value(mm).unwrap_or(Value::Null);
            if let (Value::Object(v), Ok(Value::Object(b))) = (&mut v, serde_json::to_value(b)) {
                v.extend(b);
            }
            if !events.is_empty() {
                v["target_changes"] = serde_json::to_value(ch).unwrap_or(Value::Null);
            }
            if !outages.is_empty() {
                v["imu_outages"] = serde_json::to_value(om).unwrap_or(Value::Null);
                if *s == Scheme::Best {
                    for (i, o) in outages.iter().enumerate() {
                        v["imu_outages"][i]["law_gyro_bias_change_deg_s"] =
                            json!(gyro_bias_change_deg_s(r, o));
                    }
                }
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
    let r = range_spec(&setup.exp, &setup.plant);
    doc["range"] = json!({
        "quick_phase_deg_s": r.quick_phase_rad_s.to_degrees(),
        "quick_phase_margin_s": r.margin_s,
        "at_stop_within_deg": r.at_stop_within_rad.to_degrees(),
        "eye_stops_deg": setup.plant.geometry.eye_stops_deg,
    });
    if !outages.is_empty() {
        doc["imu_outages"] = outages
            .iter()
            .map(|o| json!({"at_s": o.at_s, "duration_s": o.duration_s}))
            .collect();
        doc["after_outage_s"] = json!(metrics::AFTER_OUTAGE_S);
    }
    if !events.is_empty() || !outages.is_empty() {
        doc["recovery"] = json!({
            "window_s": metrics::RECOVERY_WINDOW_S, "within_steady_rms": metrics::RECOVERED_WITHIN,
        });
    }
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
    for ((s, _), b) in runs.iter().zip(&beyond) {
        let q = &b.quick_phases;
        println!(
            "{:6} slow phase {:8.4}° ratio {:7.4}  quick phases {:3} (mean {:>6} s, max {:>6} s)  at a stop {:6.2} s  target out of the image {:6.2} s",
            s.name(),
            b.slow_phase_rms_deg,
            b.slow_phase_ratio,
            q.count,
            optional(q.mean_duration_s, 3),
            optional(q.max_duration_s, 3),
            b.time_at_stop_s,
            b.time_lost_s
        );
    }
    for (i, o) in outages.iter().enumerate() {
        println!(
            "IMU silent at {} s for {} s; back: RMS over {} s within {}× steady",
            o.at_s,
            o.duration_s,
            metrics::RECOVERY_WINDOW_S,
            metrics::RECOVERED_WITHIN
        );
        for (((s, r), om), _) in runs.iter().zip(&outage_metrics).zip(&beyond) {
            if let Some(x) = om.get(i) {
                let bias = if *s == Scheme::Best {
                    format!(
                        "  bias moved {} °/s",
                        optional(gyro_bias_change_deg_s(r, o), 4)
                    )
                } else {
                    String::new()
                };
                println!(
                    "  {:6} during {:.3}° RMS (max {:.3}°)  1 s after {:.3}° = {:.2}× steady ({:.3}°)  back in {:>6} s{bias}",
                    s.name(),
                    x.during_rms_deg,
                    x.during_max_error_deg,
                    x.after_rms_deg,
                    x.after_ratio,
                    x.steady_rms_deg,
                    optional(x.recovery_s, 3)
                );
            }
        }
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

/// The experiment's IMU outages as the metrics take them.
fn imu_outage_events(exp: &Experiment) -> Vec<ImuOutageEvent> {
    exp.imu_outage
        .iter()
        .map(|o| ImuOutageEvent {
            at_s: o.at_s,
            duration_s: o.duration_s,
        })
        .collect()
}

/// How far `best`'s gyro bias estimate moved from the outage's start to `AFTER_OUTAGE_S` after the IMU's
/// return, °/s (the norm of the change); `None` where the run did not record it (live) or did not reach it.
fn gyro_bias_change_deg_s(run: &OfflineRun, o: &ImuOutageEvent) -> Option<f64> {
    let at = |t_s: f64| {
        let k = run.truth.iter().position(|t| t.sim_time_s >= t_s)?;
        run.law_gyro_bias.get(k).copied()
    };
    let (before, after) = (at(o.at_s)?, at(o.until_s() + metrics::AFTER_OUTAGE_S)?);
    let change = (0..3).map(|j| (after[j] - before[j]).powi(2)).sum::<f64>();
    Some(change.sqrt().to_degrees())
}

/// `v` with `digits` decimals, or "-".
fn optional(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}
