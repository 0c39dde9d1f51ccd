//! `config/cameras.toml`: one V4L2 device per eye, and how to reopen one that went away.

use crate::negotiate::FormatChoice;
use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use gaze_common::msg::Eye;
use serde::Deserialize;
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CamerasConfig {
    pub left: CameraConfig,
    pub right: CameraConfig,
    pub reopen: ReopenConfig,
}

impl CamerasConfig {
    pub fn camera(&self, eye: Eye) -> &CameraConfig {
        match eye {
            Eye::Left => &self.left,
            Eye::Right => &self.right,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub device: PathBuf,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub format: FormatChoice,
    /// Memory-mapped buffers in the driver's queue.
    pub buffers: u32,
    /// Exposure time, s: the frame's time stamp is moved to the middle of it.
    pub exposure_s: f64,
    /// A dequeue that waits longer than this gives up (the device is checked, heartbeats go on), ms.
    pub timeout_ms: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReopenConfig {
    pub min_backoff_ms: u64,
    pub max_backoff_ms: u64,
}

impl CameraConfig {
    fn check(&self) -> Result<(), Invalid> {
        in_range_u("width", self.width as u64, 2, 4096)?;
        if !self.width.is_multiple_of(2) {
            return Err(Invalid::new("width", "YUYV needs an even width"));
        }
        in_range_u("height", self.height as u64, 1, 4096)?;
        in_range("fps", self.fps, 0.5, 240.0)?;
        in_range_u("buffers", self.buffers as u64, 2, 32)?;
        in_range("exposure_s", self.exposure_s, 0.0, 1.0)?;
        in_range_u("timeout_ms", self.timeout_ms, 10, 10_000)
    }
}

impl Validate for CamerasConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.left.check().map_err(|e| e.within("left"))?;
        self.right.check().map_err(|e| e.within("right"))?;
        in_range_u(
            "reopen.min_backoff_ms",
            self.reopen.min_backoff_ms,
            1,
            60_000,
        )?;
        in_range_u(
            "reopen.max_backoff_ms",
            self.reopen.max_backoff_ms,
            self.reopen.min_backoff_ms,
            600_000,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_shipped_config_loads() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/cameras.toml"
        ));
        let c: CamerasConfig = gaze_common::config::load(path).unwrap();
        assert_eq!((c.left.width, c.left.height), (320, 240));
        assert_eq!(c.camera(Eye::Right).device, Path::new("/dev/video1"));
    }

    #[test]
    fn bad_values_name_their_key() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/cameras.toml"
        ));
        let text = std::fs::read_to_string(path)
            .unwrap()
            .replace("fps = 15.0", "fps = 0.0");
        let e = gaze_common::config::parse::<CamerasConfig>(&text, path).unwrap_err();
        assert_eq!(e.key(), Some("left.fps"), "{e}");
        let text = std::fs::read_to_string(path).unwrap().replacen(
            "format = \"auto\"",
            "format = \"rgb\"",
            1,
        );
        let e = gaze_common::config::parse::<CamerasConfig>(&text, path).unwrap_err();
        assert_eq!(e.key(), Some("left.format"), "{e}");
    }
}
