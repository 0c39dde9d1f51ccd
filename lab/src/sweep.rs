//! `scripts/gaze experiment NAME --sweep`: every scheme at each of the experiment's sweep frequencies,
//! offline, at the configured IMU rate and at a faster one; writes `sweep.json` and `bode.png`.

use crate::error::{LabError, write_json};
use crate::schemes::Setup;
use gaze_eval::plots::runs::{self, Curve};
use gaze_fusion::Scheme;
use serde_json::{Value, json};
use std::path::Path;

#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// The first IMU rate, Hz (default: the plant's).
    pub rate_hz: Option<f64>,
    /// The second IMU rate, Hz.
    pub fast_rate_hz: f64,
    pub modes: Vec<Scheme>,
}

pub fn sweep(setup: &Setup, o: &SweepOptions, out: &Path) -> Result<(), LabError> {
    let sw = &setup.exp.sweep;
    let base_rate = o.rate_hz.unwrap_or(setup.plant.imu.rate_hz);
    let rates = [base_rate, o.fast_rate_hz];
    let mut rows = Vec::new();
    for rate in rates {
        for &f in &sw.freqs_hz {
            let scale = (sw.constant_velocity_above_hz / f).min(1.0);
            let duration = (setup.exp.steady_after_s + sw.periods / f)
                .clamp(sw.min_duration_s, sw.max_duration_s);
            let opts = setup.options(f, scale, duration, Some(rate));
            let runs = setup.run_all(&o.modes, &opts);
            for (s, mm) in setup.metrics(&runs, Some(f)) {
                println!(
                    "{rate:5} Hz imu  f {f:5.2} Hz {:6} ratio {:7.4} gain {:>6} phase {:>7} slip {:>6} °/s",
                    s.name(),
                    mm.residual_ratio,
                    mm.gain.map(|g| format!("{g:.3}")).unwrap_or("-".into()),
                    mm.phase_deg
                        .map(|p| format!("{p:.1}"))
                        .unwrap_or("-".into()),
                    mm.retinal_slip_rms_deg_s
                        .map(|v| format!("{v:.2}"))
                        .unwrap_or("-".into())
                );
                rows.push(json!({
                    "freq_hz": f, "mode": s.name(), "imu_rate_hz": rate, "amplitude_scale": scale,
                    "duration_s": duration, "metrics": mm,
                }));
            }
        }
    }
    let doc =
        json!({ "experiment": setup.name, "runner": "offline", "seed": setup.seed, "rows": rows });
    let file = out.join("sweep.json");
    write_json(&file, &doc)?;
    runs::bode(
        &out.join("bode.png"),
        &format!("{} sweep", setup.name),
        &[
            (
                "residual ratio",
                true,
                curves(&rows, &rates, "residual_ratio"),
            ),
            ("gain", false, curves(&rows, &rates, "gain")),
            ("phase (deg)", false, curves(&rows, &rates, "phase_deg")),
        ],
    )?;
    println!("wrote {}", file.display());
    Ok(())
}

/// One curve of metric `key` against frequency per scheme (but `off`) and rate, from the sweep's rows.
fn curves(rows: &[Value], rates: &[f64], key: &str) -> Vec<Curve> {
    let mut c = Vec::new();
    for &rate in rates {
        for s in Scheme::ALL.iter().filter(|s| **s != Scheme::Off) {
            let points: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r["mode"] == s.name() && r["imu_rate_hz"] == rate)
                .filter_map(|r| Some((r["freq_hz"].as_f64()?, r["metrics"][key].as_f64()?)))
                .collect();
            if !points.is_empty() {
                c.push(Curve {
                    name: format!("{} @{rate} Hz", s.name()),
                    points,
                });
            }
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_take_one_scheme_and_rate_each_and_skip_missing_values() {
        let row = |f: f64, mode: &str, rate: f64, gain: Value| json!({"freq_hz": f, "mode": mode, "imu_rate_hz": rate, "metrics": {"gain": gain}});
        let rows = [
            row(0.5, "best", 60.0, json!(0.9)),
            row(1.0, "best", 60.0, json!(0.8)),
            row(1.0, "best", 120.0, Value::Null),
            row(0.5, "off", 60.0, json!(0.0)),
        ];
        let c = curves(&rows, &[60.0, 120.0], "gain");
        assert_eq!(c.len(), 1, "off is the baseline; no point at 120 Hz");
        assert_eq!(c[0].name, "best @60 Hz");
        assert_eq!(c[0].points, [(0.5, 0.9), (1.0, 0.8)]);
    }
}
