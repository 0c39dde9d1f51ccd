//! `depth_estimate_m` of metrics.json: how well `best` measured the target's distance with its eyes (the law
//! is not told it; config/fusion.toml's `target_depth_m` is only its prior).

use crate::runner::OfflineRun;
use gaze_common::geometry::{Vec3, from_wxyz};
use gaze_plant::PlantConfig;
use serde::Serialize;

/// A convergence bound: the estimate is "within" once its error is at most this share of the distance.
pub const WITHIN: f64 = 0.1;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DepthEstimate {
    /// Over the steady part: the estimate's mean, the true distance's mean, and their difference, m.
    pub mean_m: f64,
    pub true_mean_m: f64,
    pub error_m: f64,
    /// Over the steady part: the RMS and the largest error as a share of the true distance.
    pub rms_error_frac: f64,
    pub max_error_frac: f64,
    /// From when on the error stays within `WITHIN` (10 %) of the distance to the end, s of run time.
    pub within_10pct_from_s: f64,
}

/// The true distance from the eyes' midpoint to the target at each truth sample (the drawing's eye offsets: a
/// unit's differ by millimetres).
fn true_ranges(run: &OfflineRun, plant: &PlantConfig) -> Vec<f64> {
    let [l, r] = plant.geometry.imu_to_eye_m.map(Vec3::from);
    let mid = (l + r) / 2.0;
    run.truth
        .iter()
        .map(|t| {
            let eyes = Vec3::from(t.head_pos) + from_wxyz(t.head_quat) * mid;
            (Vec3::from(t.target_pos) - eyes).norm()
        })
        .collect()
}

/// The estimate against the truth; `None` for a run without estimates (live).
pub fn depth_estimate(
    run: &OfflineRun,
    plant: &PlantConfig,
    steady_after_s: f64,
) -> Option<DepthEstimate> {
    if run.law_range_m.len() != run.truth.len() || run.truth.is_empty() {
        return None;
    }
    let truth = true_ranges(run, plant);
    let rows: Vec<(f64, f64, f64)> = run
        .truth
        .iter()
        .zip(&run.law_range_m)
        .zip(&truth)
        .map(|((t, est), tr)| (t.sim_time_s, *est, *tr))
        .collect();
    let steady: Vec<_> = rows.iter().filter(|r| r.0 >= steady_after_s).collect();
    if steady.is_empty() {
        return None;
    }
    let n = steady.len() as f64;
    let mean_m = steady.iter().map(|r| r.1).sum::<f64>() / n;
    let true_mean_m = steady.iter().map(|r| r.2).sum::<f64>() / n;
    let frac = |r: &(f64, f64, f64)| ((r.1 - r.2) / r.2).abs();
    let within_10pct_from_s = rows
        .iter()
        .rposition(|r| frac(r) > WITHIN)
        .map_or(0.0, |i| rows.get(i + 1).map_or(f64::INFINITY, |r| r.0));
    Some(DepthEstimate {
        mean_m,
        true_mean_m,
        error_m: mean_m - true_mean_m,
        rms_error_frac: (steady.iter().map(|r| frac(r).powi(2)).sum::<f64>() / n).sqrt(),
        max_error_frac: steady.iter().map(|r| frac(r)).fold(0.0, f64::max),
        within_10pct_from_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::Truth;

    fn plant() -> PlantConfig {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/plant.toml"))
                .unwrap();
        gaze_common::config::parse(&text, std::path::Path::new("config/plant.toml")).unwrap()
    }

    /// A head at rest whose eyes' midpoint is 0.6 m from the target; the estimate starts 50 % off and is
    /// right from 2 s on.
    #[test]
    fn the_estimate_is_compared_with_the_distance_from_the_eyes() {
        let p = plant();
        let [l, r] = p.geometry.imu_to_eye_m.map(Vec3::from);
        let mid = (l + r) / 2.0;
        let head_pos = Vec3::new(0.0, 0.1, 0.2);
        let target = head_pos + mid + Vec3::new(0.6, 0.0, 0.0);
        let run = OfflineRun {
            truth: (0..400)
                .map(|k| Truth {
                    sim_time_s: k as f64 * 0.01,
                    head_quat: [1.0, 0.0, 0.0, 0.0],
                    head_pos: head_pos.into(),
                    target_pos: target.into(),
                    ..Truth::default()
                })
                .collect(),
            law_range_m: (0..400).map(|k| if k < 200 { 0.9 } else { 0.63 }).collect(),
            law_actuation_delay_s: 0.04,
            law_gyro_bias: Vec::new(),
        };
        let d = depth_estimate(&run, &p, 3.0).unwrap();
        assert!((d.true_mean_m - 0.6).abs() < 1e-9, "{d:?}");
        assert!((d.mean_m - 0.63).abs() < 1e-9 && (d.error_m - 0.03).abs() < 1e-9);
        assert!((d.max_error_frac - 0.05).abs() < 1e-9);
        assert_eq!(d.within_10pct_from_s, 2.0);
        let live = OfflineRun {
            law_range_m: Vec::new(),
            ..run
        };
        assert_eq!(depth_estimate(&live, &p, 3.0), None);
    }
}
