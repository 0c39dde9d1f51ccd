//! gaze-tracker: finds the paper's target (a dark triangle with a red dot at its centroid) in YUYV frames.
//!
//! Two algorithms, chosen per process: `centroid` (the dot's sub-pixel centroid → yaw, pitch) and `triangle`
//! (also the triangle's corners → roll). Both are pure functions of one frame: no state carries over, so a
//! freshly started tracker can take over at any frame, and the offline runner calls the same code.
//! Depth from the two eyes is in `stereo`; `service` turns frames into observations and counts; the binary
//! wires it to the bus.

pub mod dot;
pub mod frame;
pub mod service;
pub mod stereo;
pub mod tangent;
pub mod triangle;

pub use frame::FrameError;

use gaze_common::config::{Invalid, Validate, in_range};
use gaze_common::geometry::{Intrinsics, JointOrder, yaw_pitch};
use gaze_common::msg::{FrameHeader, TargetObs};
use serde::Deserialize;

/// The tracking algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Algo {
    /// The red dot's centroid: yaw and pitch.
    Centroid,
    /// The dot and the triangle's corners: yaw, pitch and roll.
    Triangle,
}

impl Algo {
    pub const ALL: [Algo; 2] = [Algo::Centroid, Algo::Triangle];

    /// The tracker id an instance of this algorithm publishes unless told otherwise.
    pub fn default_id(self) -> u32 {
        match self {
            Algo::Centroid => 1,
            Algo::Triangle => 2,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Algo::Centroid => "centroid",
            Algo::Triangle => "triangle",
        }
    }
}

/// What one frame showed, in full (the bus message is built from it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub dot: Option<dot::Dot>,
    /// Only measured by `Algo::Triangle`.
    pub triangle: Option<triangle::Triangle>,
}

/// One tracker: an algorithm, the camera model it converts pixels with, its id on the bus.
#[derive(Debug, Clone, Copy)]
pub struct Tracker {
    pub algo: Algo,
    pub intrinsics: Intrinsics,
    pub id: u32,
}

impl Tracker {
    pub fn new(algo: Algo, intrinsics: Intrinsics, id: u32) -> Self {
        Self {
            algo,
            intrinsics,
            id,
        }
    }

    /// Finds the target in one frame read in place. Frames of another size or format are an error.
    pub fn detect(&self, hdr: &FrameHeader, pixels: &[u8]) -> Result<Detection, FrameError> {
        let k = &self.intrinsics;
        let f = frame::Yuyv::new(hdr, pixels, k.width, k.height)?;
        let dot = dot::find(&f);
        let triangle = match (self.algo, &dot) {
            (Algo::Triangle, Some(d)) => triangle::measure(&f, k, d),
            _ => None,
        };
        Ok(Detection { dot, triangle })
    }

    /// The observation for one frame. `seq`, `processing_ns` and `depth_m` are the caller's to fill in
    /// (they need a publisher, a clock and the other eye).
    pub fn process(&self, hdr: &FrameHeader, pixels: &[u8]) -> Result<TargetObs, FrameError> {
        let det = self.detect(hdr, pixels)?;
        let mut obs = TargetObs {
            t_ns: hdr.t_ns,
            frame_seq: hdr.seq,
            camera: hdr.camera,
            tracker_id: self.id,
            ..TargetObs::default()
        };
        if let Some(d) = det.dot {
            let (yaw, pitch) = yaw_pitch(&self.intrinsics.pixel_to_direction(d.centre));
            obs.found = true;
            obs.pixel = d.centre;
            obs.direction = [yaw, pitch, 0.0];
            obs.confidence = d.compactness;
            if let Some(t) = det.triangle {
                obs.has_roll = true;
                obs.direction[2] = t.roll;
                obs.confidence *= t.triangularity;
            } else if self.algo == Algo::Triangle {
                // The dot without its triangle: direction only, and less sure it is the target.
                obs.confidence *= 0.5;
            }
        }
        Ok(obs)
    }
}

/// `config/tracker.toml`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerConfig {
    /// The camera model, at the resolution frames arrive in.
    pub intrinsics: Intrinsics,
    pub stereo: StereoConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoConfig {
    /// Distance between the eyes' rotation centres, m.
    pub baseline_m: f64,
    /// Observations of the two eyes at most this far apart in exposure time are paired for depth, s.
    pub max_skew_s: f64,
    /// Gimbal joint order of the eyes (the order of `MotorState` joints).
    #[serde(default)]
    pub joint_order: JointOrder,
}

impl Validate for TrackerConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let k = &self.intrinsics;
        k.validate().map_err(|e| e.within("intrinsics"))?;
        if !k.width.is_multiple_of(2) {
            return Err(Invalid::new("intrinsics.width", "YUYV needs an even width"));
        }
        in_range("stereo.baseline_m", self.stereo.baseline_m, 0.001, 2.0)?;
        in_range("stereo.max_skew_s", self.stereo.max_skew_s, 0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::config::parse;
    use std::path::Path;

    #[test]
    fn bad_config_values_name_the_file_and_the_key() {
        let file = Path::new("config/tracker.toml");
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../..")
                .join(file),
        )
        .unwrap();
        parse::<TrackerConfig>(&text, file).expect("the shipped file loads");
        let cases = [
            // Inconsistent with the frames: YUYV pairs pixels.
            (
                "width = 320",
                "width = 321",
                "intrinsics.width",
                "even width",
            ),
            (
                "baseline_m = 0.07",
                "baseline_m = -0.07",
                "stereo.baseline_m",
                "allowed 0.001 to 2",
            ),
            (
                "cx = 159.5",
                "cx = inf",
                "intrinsics.cx",
                "allowed -0.5 to 320",
            ),
            (
                "max_skew_s = 0.016",
                "max_skew = 0.016",
                "stereo.max_skew",
                "max_skew_s",
            ),
            (
                "joint_order = \"zyx\"",
                "joint_order = \"abc\"",
                "stereo.joint_order",
                "zyx",
            ),
            (
                "fx = 386.2741699796952",
                "fx = [386]",
                "intrinsics.fx",
                "expected f64",
            ),
        ];
        for (from, to, key, allowed) in cases {
            assert!(text.contains(from), "{from:?}");
            let e = parse::<TrackerConfig>(&text.replacen(from, to, 1), file).unwrap_err();
            let s = e.to_string();
            assert!(s.starts_with("config/tracker.toml"), "{to:?}: {s}");
            assert_eq!(e.key(), Some(key), "{to:?}: {s}");
            assert!(s.contains(allowed), "{to:?} says {allowed}: {s}");
        }
    }
}
