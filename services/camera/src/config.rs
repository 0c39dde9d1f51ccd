//! `config/cameras.toml`: one V4L2 device per eye, and how to reopen one that went away.

use crate::negotiate::FormatChoice;
use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use gaze_common::msg::Eye;
use serde::Deserialize;
use std::path::{Path, PathBuf};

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
    /// `/dev/videoN`, or better a link that follows the camera: `/dev/v4l/by-path/…-video-index0`,
    /// `/dev/v4l/by-id/…-video-index0`.
    pub device: PathBuf,
    /// The camera's `bus_info` (where it is plugged in); if absent, the camera found at the first open.
    #[serde(default)]
    pub bus_info: Option<String>,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    pub format: FormatChoice,
    /// Memory-mapped buffers in the driver's queue.
    pub buffers: u32,
    /// Exposure time set on the camera, s; the frame's time stamp is moved to the middle of the exposure
    /// the camera granted.
    pub exposure_s: f64,
    /// No frame for this long counts a timeout, and health says degraded until frames come again, ms.
    pub timeout_ms: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReopenConfig {
    pub min_backoff_ms: u64,
    pub max_backoff_ms: u64,
    /// A stream that gives no frame for this long is closed and the device reopened: a camera whose
    /// firmware hangs streams nothing until it is (a stall of the host, or a slow first frame, is shorter).
    pub after_silence_ms: u64,
}

/// What `device` may be.
const DEVICES: &str = "/dev/videoN, /dev/v4l/by-path/…-video-index0, /dev/v4l/by-id/…-video-index0 \
                       (see `ls -l /dev/v4l/by-path/`) or a udev link of your own under /dev/";

fn check_device(path: &Path) -> Result<(), Invalid> {
    let bad = |why: String| Err(Invalid::new("device", why));
    let s = path.to_string_lossy();
    let digits = |n: &str| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit());
    if let Some(n) = s.strip_prefix("/dev/video") {
        return if digits(n) {
            Ok(())
        } else {
            bad(format!("{s}: allowed {DEVICES}"))
        };
    }
    let link = s
        .strip_prefix("/dev/v4l/by-path/")
        .or_else(|| s.strip_prefix("/dev/v4l/by-id/"));
    let Some(link) = link else {
        // A robot's own udev rule (`/dev/cam-left`): whether it names a capture node is checked when it is
        // opened (QUERYCAP), as for every other name.
        let own_link = s.starts_with("/dev/") && !s.ends_with('/') && !s.contains("/../");
        return if own_link {
            Ok(())
        } else {
            bad(format!("{s}: allowed {DEVICES}"))
        };
    };
    match link.rsplit_once("-video-index") {
        Some((name, "0")) if !name.is_empty() && !name.contains('/') => Ok(()),
        Some((_, n)) if digits(n) => bad(format!(
            "{s}: index {n} is not the camera's video node (a UVC camera's index 1 is its metadata \
             node): allowed {DEVICES}"
        )),
        _ => bad(format!("{s}: allowed {DEVICES}")),
    }
}

impl CameraConfig {
    fn check(&self) -> Result<(), Invalid> {
        check_device(&self.device)?;
        if let Some(b) = &self.bus_info
            && (b.is_empty() || b.len() > 31)
        {
            return Err(Invalid::new(
                "bus_info",
                format!("\"{b}\": allowed 1 to 31 characters, as `v4l2-ctl -D` shows it"),
            ));
        }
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
        )?;
        // Longer than a timeout: a first frame may take that long, and is no hang.
        let longest_timeout = self.left.timeout_ms.max(self.right.timeout_ms);
        in_range_u(
            "reopen.after_silence_ms",
            self.reopen.after_silence_ms,
            2 * longest_timeout,
            600_000,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/cameras.toml");

    fn shipped() -> String {
        std::fs::read_to_string(SHIPPED).unwrap()
    }

    fn parse(text: &str) -> Result<CamerasConfig, gaze_common::config::ConfigError> {
        gaze_common::config::parse::<CamerasConfig>(text, Path::new(SHIPPED))
    }

    #[test]
    fn the_shipped_config_loads() {
        let c: CamerasConfig = gaze_common::config::load(Path::new(SHIPPED)).unwrap();
        assert_eq!((c.left.width, c.left.height), (320, 240));
        assert!(c.camera(Eye::Right).device.starts_with("/dev/v4l/by-path/"));
        assert_eq!(c.left.bus_info, None);
    }

    #[test]
    fn bad_values_name_their_key() {
        let e = parse(&shipped().replace("fps = 15.0", "fps = 0.0")).unwrap_err();
        assert_eq!(e.key(), Some("left.fps"), "{e}");
        let e = parse(&shipped().replacen("format = \"auto\"", "format = \"rgb\"", 1)).unwrap_err();
        assert_eq!(e.key(), Some("left.format"), "{e}");
        assert!(e.to_string().contains("yu12"), "names what is allowed: {e}");
    }

    /// The shipped config with the left camera's `device` line replaced.
    fn with_left_device(device: &str) -> String {
        let text = shipped();
        let line = text.lines().find(|l| l.starts_with("device = ")).unwrap();
        text.replacen(line, &format!("device = \"{device}\""), 1)
    }

    #[test]
    fn devices_are_video_nodes_or_their_udev_links() {
        for ok in [
            "/dev/video0",
            "/dev/video12",
            "/dev/v4l/by-path/pci-0000:00:14.0-usb-0:1:1.0-video-index0",
            "/dev/v4l/by-id/usb-046d_0825_ABCD-video-index0",
            "/dev/cam-left",
        ] {
            let c = parse(&with_left_device(ok)).unwrap();
            assert_eq!(c.left.device, Path::new(ok));
        }
        let e = parse(&with_left_device(
            "/dev/v4l/by-path/pci-0000:00:14.0-usb-0:1:1.0-video-index1",
        ))
        .unwrap_err();
        assert_eq!(e.key(), Some("left.device"), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("metadata node") && msg.contains("video-index0"),
            "{msg}"
        );
        assert!(msg.contains("cameras.toml"), "names the file: {msg}");
        for bad in [
            "/dev/videoX",
            "video0",
            "/tmp/cam",
            "/dev/",
            "/dev/v4l/by-path/x",
        ] {
            let e = parse(&with_left_device(bad)).unwrap_err();
            assert_eq!(e.key(), Some("left.device"), "{bad}: {e}");
            assert!(e.to_string().contains("allowed /dev/videoN"), "{e}");
        }
    }

    #[test]
    fn bus_info_is_optional_and_checked() {
        let text = shipped().replacen(
            "width = 320",
            "bus_info = \"usb-0000:00:14.0-1\"\nwidth = 320",
            1,
        );
        let c = parse(&text).unwrap();
        assert_eq!(c.left.bus_info.as_deref(), Some("usb-0000:00:14.0-1"));
        assert_eq!(c.right.bus_info, None);
        let long = shipped().replacen(
            "width = 320",
            &format!("bus_info = \"{}\"\nwidth = 320", "x".repeat(32)),
            1,
        );
        assert_eq!(parse(&long).unwrap_err().key(), Some("left.bus_info"));
    }
}
