//! config/view.toml: where the WebSocket server listens, how much it may queue per client, how many frames
//! it serves, and the head's frames for the transforms. Pure: parsing and validation.

use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use gaze_present::frames::FramesConfig;
use serde::Deserialize;
use std::net::IpAddr;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewConfig {
    pub server: ServerConfig,
    pub images: ImagesConfig,
    /// The head's frames for the transforms on `/tf` (the recorder reads them from this file too).
    pub frames: FramesConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// The address to listen on, an IP literal: 127.0.0.1 or ::1 is this machine only.
    pub host: String,
    /// 0: a free port, chosen at start (logged, and in the heartbeat's `port`).
    pub port: u16,
    /// Messages queued per client before its oldest are dropped.
    pub backlog: usize,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImagesConfig {
    /// Frames served per second and camera; 0 serves none.
    pub rate_hz: f64,
}

impl ServerConfig {
    /// The parsed host (validated on load).
    pub fn ip(&self) -> IpAddr {
        self.host.parse().expect("validated on load")
    }
}

impl Validate for ViewConfig {
    fn validate(&self) -> Result<(), Invalid> {
        let s = &self.server;
        if s.host.parse::<IpAddr>().is_err() {
            return Err(Invalid::new(
                "server.host",
                format!(
                    "{:?} is not an IP address: allowed an IPv4 or IPv6 literal, 127.0.0.1 or ::1 for this \
                     machine only, 0.0.0.0 or :: for every interface",
                    s.host
                ),
            ));
        }
        in_range_u("server.backlog", s.backlog as u64, 16, 65_536)?;
        in_range("images.rate_hz", self.images.rate_hz, 0.0, 120.0)?;
        self.frames.validate().map_err(|e| e.within("frames"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::config::{ConfigError, parse};
    use gaze_common::geometry::JointOrder;
    use std::path::Path;

    const GOOD: &str = r#"
        [server]
        host = "127.0.0.1"
        port = 8765
        backlog = 256
        [images]
        rate_hz = 15
        [frames]
        eye_joint_order = "zyx"
        eye_offset_m = [[0.05, 0.035, -0.04], [0.05, -0.035, -0.04]]
        neck_to_head_m = [-0.02, 0.0, 0.10]
    "#;

    fn load(text: &str) -> Result<ViewConfig, ConfigError> {
        parse(text, Path::new("config/view.toml"))
    }

    fn key_of(text: &str) -> String {
        let e = load(text).unwrap_err();
        assert!(e.to_string().contains("config/view.toml"), "{e}");
        e.key()
            .unwrap_or_else(|| panic!("no key in {e}"))
            .to_string()
    }

    #[test]
    fn the_shipped_file_loads_and_listens_on_loopback_only() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/view.toml");
        let c: ViewConfig = gaze_common::config::load(&file).unwrap();
        assert!(c.server.ip().is_loopback(), "{}", c.server.host);
        assert_ne!(c.server.port, 0);
        let g = load(GOOD).unwrap();
        assert_eq!((g.server.port, g.images.rate_hz), (8765, 15.0));
        assert_eq!(g.frames.eye_joint_order, JointOrder::Zyx);
    }

    #[test]
    fn a_host_that_is_not_an_ip_literal_is_refused_with_what_is_allowed() {
        let e = load(&GOOD.replace("127.0.0.1", "localhost")).unwrap_err();
        assert_eq!(e.key(), Some("server.host"));
        assert!(e.to_string().contains("127.0.0.1 or ::1"), "{e}");
        assert!(load(&GOOD.replace("127.0.0.1", "::1")).is_ok());
        assert!(load(&GOOD.replace("127.0.0.1", "0.0.0.0")).is_ok());
    }

    #[test]
    fn out_of_range_wrong_type_and_unknown_keys_name_the_key() {
        assert_eq!(
            key_of(&GOOD.replace("port = 8765", "port = 70000")),
            "server.port"
        );
        assert_eq!(
            key_of(&GOOD.replace("backlog = 256", "backlog = 2")),
            "server.backlog"
        );
        let e = load(&GOOD.replace("rate_hz = 15", "rate_hz = 500")).unwrap_err();
        assert_eq!(e.key(), Some("images.rate_hz"));
        assert!(e.to_string().contains("allowed 0 to 120"), "{e}");
        assert_eq!(
            key_of(&GOOD.replace("\"zyx\"", "\"zyz\"")),
            "frames.eye_joint_order"
        );
        assert_eq!(
            key_of(&GOOD.replace("-0.04]]", "-4.0]]")),
            "frames.eye_offset_m (right)"
        );
        assert_eq!(
            key_of(&GOOD.replace("rate_hz = 15", "rate_hz = 15\nfps = 3")),
            "images.fps"
        );
    }
}
