//! One tracker's accuracy over a sequence: detections against the rendered truth, false positives on the
//! frames without the target, and its cost.

use crate::cost::{Cost, p50_p99};
use gaze_common::msg::TargetObs;
use gaze_tracker::Algo;
use serde_json::json;

/// Where the target really was in a frame.
pub struct Truth {
    pub pixel: [f64; 2],
    pub roll: f64,
}

pub struct Score {
    algo: Algo,
    frames: usize,
    detected: usize,
    false_pos: usize,
    empty: usize,
    px_sq: Vec<f64>,
    roll_sq: Vec<f64>,
    pub cost: Cost,
}

impl Score {
    pub fn new(algo: Algo) -> Self {
        Self {
            algo,
            frames: 0,
            detected: 0,
            false_pos: 0,
            empty: 0,
            px_sq: vec![],
            roll_sq: vec![],
            cost: Cost::default(),
        }
    }

    /// Scores one frame: a detection (with its roll, for a tracker that measures roll) against the truth
    /// while the target is in view, anything found as a false positive while it is not.
    pub fn record(&mut self, obs: &TargetObs, truth: &Truth, visible: bool) {
        self.frames += 1;
        if !visible {
            self.empty += 1;
            self.false_pos += obs.found as usize;
            return;
        }
        if obs.found && (self.algo == Algo::Centroid || obs.has_roll) {
            self.detected += 1;
            let (du, dv) = (obs.pixel[0] - truth.pixel[0], obs.pixel[1] - truth.pixel[1]);
            self.px_sq.push(du * du + dv * dv);
            if obs.has_roll {
                self.roll_sq.push((obs.direction[2] - truth.roll).powi(2));
            }
        }
    }

    /// This tracker's entry of tracker.json's `results`.
    pub fn to_json(&self, width: u32, height: u32) -> serde_json::Value {
        let with_target = self.frames - self.empty;
        json!({
            "algo": self.algo.name(),
            "width": width,
            "height": height,
            "frames": self.frames,
            "detect_rate": self.detected as f64 / with_target as f64,
            "false_positive_rate": self.false_pos as f64 / self.empty.max(1) as f64,
            "px_error_rms": rms(&self.px_sq),
            "roll_error_rms_deg": rms(&self.roll_sq).map(f64::to_degrees),
            "ms_per_frame": p50_p99(&self.cost.ms),
            "cpu_ms_per_frame": p50_p99(&self.cost.cpu_ms),
        })
    }
}

/// The root of the mean of squared errors (`None` without a sample).
fn rms(squares: &[f64]) -> Option<f64> {
    (!squares.is_empty()).then(|| (squares.iter().sum::<f64>() / squares.len() as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRUTH: Truth = Truth {
        pixel: [100.0, 50.0],
        roll: 0.5,
    };

    fn seen(du: f64, dv: f64, roll: Option<f64>) -> TargetObs {
        TargetObs {
            found: true,
            has_roll: roll.is_some(),
            pixel: [100.0 + du, 50.0 + dv],
            direction: [0.0, 0.0, roll.unwrap_or(0.0)],
            ..TargetObs::default()
        }
    }

    #[test]
    fn a_triangle_detection_needs_its_roll() {
        let mut s = Score::new(Algo::Triangle);
        s.record(&seen(3.0, 4.0, Some(0.6)), &TRUTH, true);
        s.record(&seen(0.0, 0.0, None), &TRUTH, true);
        s.record(&TargetObs::default(), &TRUTH, true);
        s.record(&seen(0.0, 0.0, Some(0.4)), &TRUTH, true);
        let j = s.to_json(320, 240);
        assert_eq!(j["algo"], "triangle");
        assert_eq!(j["frames"], 4);
        assert_eq!(j["detect_rate"], 0.5);
        // Errors of 5 px and 0 px; of 0.1 rad both times.
        assert_eq!(j["px_error_rms"], 12.5f64.sqrt());
        let roll_deg = j["roll_error_rms_deg"].as_f64().unwrap();
        assert!((roll_deg - 0.1f64.to_degrees()).abs() < 1e-9, "{roll_deg}");
        assert_eq!(j["false_positive_rate"], 0.0);
    }

    #[test]
    fn a_centroid_detection_has_no_roll() {
        let mut s = Score::new(Algo::Centroid);
        s.record(&seen(0.0, 2.0, None), &TRUTH, true);
        s.record(&TargetObs::default(), &TRUTH, true);
        let j = s.to_json(640, 480);
        assert_eq!(j["detect_rate"], 0.5);
        assert_eq!(j["px_error_rms"], 2.0);
        assert_eq!(j["roll_error_rms_deg"], serde_json::Value::Null);
        assert_eq!(
            (j["width"].clone(), j["height"].clone()),
            (640.into(), 480.into())
        );
    }

    #[test]
    fn anything_found_without_the_target_is_a_false_positive() {
        let mut s = Score::new(Algo::Centroid);
        s.record(&seen(0.0, 0.0, None), &TRUTH, true);
        for found in [true, false, false, true, false] {
            let obs = TargetObs {
                found,
                ..TargetObs::default()
            };
            s.record(&obs, &TRUTH, false);
        }
        let j = s.to_json(320, 240);
        assert_eq!(j["frames"], 6);
        assert_eq!(j["false_positive_rate"], 0.4);
        assert_eq!(
            j["detect_rate"], 1.0,
            "empty frames are not missed detections"
        );
        assert_eq!(j["px_error_rms"], 0.0);
    }

    #[test]
    fn rms_is_the_root_of_the_mean_square() {
        assert_eq!(rms(&[9.0, 16.0, 25.0, 14.0]), Some(4.0));
        assert_eq!(rms(&[]), None);
    }
}
