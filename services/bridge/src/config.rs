//! config/bridge.toml: the bridges one file describes, each a `[bridge.NAME]` that one gaze-bridge process
//! runs (`--bridge NAME`): its zenoh endpoints and the topics it exports and imports. Pure: parsing and
//! validation; the command line's overrides are checked by the same rules (`BridgeConfig::validate`).

use crate::route::Route;
use gaze_common::bus::Instance;
use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::net::SocketAddr;

/// A heartbeat holds 32 counters: 3 per route and one for the peers.
pub const MAX_ROUTES: usize = 10;
const _: () = assert!(3 * MAX_ROUTES < gaze_common::msg::HEALTH_COUNTERS);

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeFile {
    pub bridge: BTreeMap<String, BridgeConfig>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// zenoh endpoints this bridge listens on, `tcp/<ip>:<port>`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// zenoh endpoints this bridge connects to (and reconnects to whenever the link is lost).
    #[serde(default)]
    pub connect: Vec<String>,
    /// zenoh's multicast scouting (finding peers by UDP multicast on every interface).
    pub multicast_scouting: bool,
    /// A peer silent this long is gone (zenoh's link lease), ms.
    pub lease_ms: u64,
    /// How often a lost `connect` endpoint is tried again, ms.
    pub reconnect_ms: u64,
    /// Samples queued per route between the bus and zenoh before the newest are dropped (and counted).
    pub queue: usize,
    /// How often the bus is drained and imports are published, ms: each way, a sample waits half of it on
    /// average.
    pub poll_ms: u64,
    /// The instance whose keys the imports read (`gaze/<peer_instance>/<topic>`); default: this one's.
    pub peer_instance: Option<String>,
    #[serde(default)]
    pub export: Vec<ExportConfig>,
    #[serde(default)]
    pub import: Vec<ImportConfig>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExportConfig {
    /// A topic of the catalogue (`gaze_common::topics`): `health`, `camera/left`, …
    pub topic: String,
    /// At most this many samples per second (by their `t_ns`); absent: every sample.
    pub rate_hz: Option<f64>,
    /// Camera topics only: send each frame as a grey JPEG (for viewers) instead of raw (for a tracker).
    pub jpeg: Option<JpegConfig>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JpegConfig {
    /// Every `scale`-th pixel of every `scale`-th row (1: full size).
    pub scale: u32,
    /// JPEG quality, 1–100.
    pub quality: u8,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportConfig {
    pub topic: String,
}

impl BridgeFile {
    /// The bridge named `name`, or an error listing those the file has.
    pub fn get(&self, name: &str) -> Result<&BridgeConfig, String> {
        self.bridge.get(name).ok_or_else(|| {
            let names: Vec<&str> = self.bridge.keys().map(String::as_str).collect();
            format!(
                "no bridge {name:?} in the file; it has: {}",
                names.join(", ")
            )
        })
    }
}

/// The address of a `tcp/<ip>:<port>` endpoint: the only transport this build of zenoh has; a name would
/// need a resolver on the robot.
pub fn socket_addr(endpoint: &str) -> Option<SocketAddr> {
    endpoint.strip_prefix("tcp/")?.parse().ok()
}

fn endpoint(key: &str, e: &str) -> Result<(), Invalid> {
    if socket_addr(e).is_some() {
        Ok(())
    } else {
        Err(Invalid::new(
            key,
            format!(
                "{e:?} is not an endpoint: allowed tcp/<ip>:<port> with an IP literal, e.g. tcp/127.0.0.1:7447 \
                 or tcp/[::1]:7447"
            ),
        ))
    }
}

impl BridgeConfig {
    /// The routes, exports first, in file order (validated on load: every topic is known).
    pub fn routes(&self) -> Vec<Route> {
        let exports = self
            .export
            .iter()
            .map(|e| Route::export(&e.topic, e.rate_hz, e.jpeg).expect("validated on load"));
        let imports = self
            .import
            .iter()
            .map(|i| Route::import(&i.topic).expect("validated on load"));
        exports.chain(imports).collect()
    }
}

impl Validate for BridgeConfig {
    fn validate(&self) -> Result<(), Invalid> {
        for (i, e) in self.listen.iter().enumerate() {
            endpoint(&format!("listen[{i}]"), e)?;
        }
        for (i, e) in self.connect.iter().enumerate() {
            endpoint(&format!("connect[{i}]"), e)?;
        }
        in_range_u("lease_ms", self.lease_ms, 500, 60_000)?;
        in_range_u("reconnect_ms", self.reconnect_ms, 50, 60_000)?;
        in_range_u("queue", self.queue as u64, 1, 1024)?;
        // At most 100 ms: within the span the shortest subscriber buffer holds (2 frames at 15 fps).
        in_range_u("poll_ms", self.poll_ms, 1, 100)?;
        if let Some(p) = &self.peer_instance {
            Instance::new(p).map_err(|e| Invalid::new("peer_instance", e.to_string()))?;
        }
        if self.export.len() + self.import.len() > MAX_ROUTES {
            return Err(Invalid::new(
                "export",
                format!(
                    "{} exports and {} imports: allowed at most {MAX_ROUTES} together (the heartbeat's \
                     counters); run a second bridge for more",
                    self.export.len(),
                    self.import.len()
                ),
            ));
        }
        let mut seen = Vec::new();
        for (i, e) in self.export.iter().enumerate() {
            let key = |k: &str| format!("export[{i}].{k}");
            if let Some(hz) = e.rate_hz {
                in_range(&key("rate_hz"), hz, 0.1, 1000.0)?;
            }
            if let Some(j) = e.jpeg {
                in_range_u(&key("jpeg.scale"), j.scale.into(), 1, 8)?;
                in_range_u(&key("jpeg.quality"), j.quality.into(), 1, 100)?;
            }
            let r = Route::export(&e.topic, e.rate_hz, e.jpeg)
                .map_err(|m| Invalid::new(key("topic"), m))?;
            if seen.contains(&r.key_suffix()) {
                return Err(Invalid::new(
                    key("topic"),
                    format!("{} is exported twice", e.topic),
                ));
            }
            seen.push(r.key_suffix());
        }
        for (i, imp) in self.import.iter().enumerate() {
            let key = format!("import[{i}].topic");
            let r = Route::import(&imp.topic).map_err(|m| Invalid::new(&key, m))?;
            // With the peer's instance left as this one's, an import of an exported topic would read back
            // what this bridge sends and publish it again.
            if self.peer_instance.is_none() && seen.contains(&r.key_suffix()) {
                return Err(Invalid::new(
                    key,
                    format!(
                        "{} is exported and imported on the same keys: set peer_instance to the instance \
                         it comes from",
                        imp.topic
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl Validate for BridgeFile {
    fn validate(&self) -> Result<(), Invalid> {
        for (name, b) in &self.bridge {
            b.validate()
                .map_err(|e| e.within(&format!("bridge.{name}")))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::config::{ConfigError, parse};
    use std::path::Path;

    const GOOD: &str = r#"
        [bridge.robot]
        listen = ["tcp/127.0.0.1:7447"]
        multicast_scouting = false
        lease_ms = 2000
        reconnect_ms = 500
        queue = 4
        poll_ms = 5
        [[bridge.robot.export]]
        topic = "health"
        [[bridge.robot.export]]
        topic = "camera/left"
        rate_hz = 5
        jpeg = { scale = 2, quality = 75 }
        [[bridge.robot.import]]
        topic = "target"
    "#;

    fn load(text: &str) -> Result<BridgeFile, ConfigError> {
        parse(text, Path::new("config/bridge.toml"))
    }

    fn key_of(text: &str) -> String {
        let e = load(text).unwrap_err();
        assert!(e.to_string().contains("config/bridge.toml"), "{e}");
        e.key()
            .unwrap_or_else(|| panic!("no key in {e}"))
            .to_string()
    }

    #[test]
    fn the_shipped_file_loads_binds_loopback_only_and_scouts_nothing() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/bridge.toml");
        let f: BridgeFile = gaze_common::config::load(&file).unwrap();
        assert!(f.bridge.len() >= 3, "{:?}", f.bridge.keys());
        for (name, b) in &f.bridge {
            assert!(!b.multicast_scouting, "{name}");
            for e in b.listen.iter().chain(&b.connect) {
                let addr: SocketAddr = e.strip_prefix("tcp/").unwrap().parse().unwrap();
                assert!(addr.ip().is_loopback(), "{name}: {e}");
            }
            assert!(!b.routes().is_empty(), "{name}");
        }
        let g = load(GOOD).unwrap();
        let robot = g.get("robot").unwrap();
        assert_eq!(robot.routes().len(), 3);
        let e = g.get("robo").unwrap_err();
        assert!(e.contains("robot"), "{e}");
    }

    #[test]
    fn an_endpoint_that_is_not_tcp_to_an_ip_literal_is_refused_with_what_is_allowed() {
        for bad in [
            "udp/127.0.0.1:7447",
            "tcp/localhost:7447",
            "tcp/127.0.0.1",
            "127.0.0.1:7447",
        ] {
            let e = load(&GOOD.replace("tcp/127.0.0.1:7447", bad)).unwrap_err();
            assert_eq!(e.key(), Some("bridge.robot.listen[0]"), "{bad}: {e}");
            assert!(e.to_string().contains("tcp/<ip>:<port>"), "{e}");
        }
        assert!(load(&GOOD.replace("tcp/127.0.0.1:7447", "tcp/[::1]:7447")).is_ok());
    }

    #[test]
    fn out_of_range_unknown_and_misplaced_keys_name_the_key() {
        assert_eq!(
            key_of(&GOOD.replace("queue = 4", "queue = 0")),
            "bridge.robot.queue"
        );
        assert_eq!(
            key_of(&GOOD.replace("lease_ms = 2000", "lease_ms = 10")),
            "bridge.robot.lease_ms"
        );
        assert_eq!(
            key_of(&GOOD.replace("rate_hz = 5", "rate_hz = 0")),
            "bridge.robot.export[1].rate_hz"
        );
        assert_eq!(
            key_of(&GOOD.replace("quality = 75", "quality = 0")),
            "bridge.robot.export[1].jpeg.quality"
        );
        assert_eq!(
            key_of(&GOOD.replace("queue = 4", "queue = 4\nqueues = 3")),
            "bridge.robot.queues"
        );
        assert_eq!(
            key_of(&GOOD.replace("queue = 4", "queue = 4\npeer_instance = \"a/b\"")),
            "bridge.robot.peer_instance"
        );
    }

    #[test]
    fn topics_are_checked_against_the_catalogue() {
        let e = load(&GOOD.replace("\"health\"", "\"heath\"")).unwrap_err();
        assert_eq!(e.key(), Some("bridge.robot.export[0].topic"));
        assert!(
            e.to_string().contains("camera/left"),
            "lists what is allowed: {e}"
        );
        // JPEG is for frames only.
        let e = load(&GOOD.replace("topic = \"camera/left\"", "topic = \"imu\"")).unwrap_err();
        assert_eq!(e.key(), Some("bridge.robot.export[1].topic"), "{e}");
        // Exported twice, and imported on the keys it is exported on.
        let twice = GOOD
            .replace("\"camera/left\"", "\"health\"")
            .replace("jpeg = { scale = 2, quality = 75 }", "");
        assert_eq!(key_of(&twice), "bridge.robot.export[1].topic");
        let looped = GOOD.replace("topic = \"target\"", "topic = \"health\"");
        assert_eq!(key_of(&looped), "bridge.robot.import[0].topic");
        let from_peer = looped.replace("queue = 4", "queue = 4\npeer_instance = \"remote\"");
        assert!(load(&from_peer).is_ok());
    }

    #[test]
    fn more_routes_than_a_heartbeat_counts_are_refused() {
        let mut text = GOOD.to_string();
        for t in [
            "imu",
            "eye_command",
            "motor_state",
            "truth",
            "neck_command",
            "active_tracker",
            "set_status",
            "camera/right",
        ] {
            text += &format!("[[bridge.robot.export]]\ntopic = \"{t}\"\n");
        }
        let e = load(&text).unwrap_err();
        assert_eq!(e.key(), Some("bridge.robot.export"), "{e}");
        assert!(e.to_string().contains("at most 10"), "{e}");
    }
}
