//! The zenoh configuration of a bridge: a peer that listens and connects only where the file says, finds no
//! one by multicast or gossip, calls a peer gone after `lease_ms` of silence, and tries a lost `connect`
//! endpoint again every `reconnect_ms` for as long as it runs (zenoh does the reconnecting, in the
//! background: the session opens whether or not the peer is there yet, after at most zenoh's scouting delay,
//! 0.5 s).

use crate::config::BridgeConfig;

#[derive(Debug, thiserror::Error)]
#[error("zenoh configuration `{key}` = {value}: {detail}")]
pub struct SessionConfigError {
    key: &'static str,
    value: String,
    detail: String,
}

/// A send blocked for this many leases closes the session.
const BLOCKED_SEND_LEASES: u64 = 4;

/// The keys and JSON5 values given to zenoh, in order. Pure: the unit tests read them.
pub fn settings(b: &BridgeConfig) -> Vec<(&'static str, String)> {
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    let retry = format!(
        "{{ period_init_ms: {0}, period_max_ms: {0}, period_increase_factor: 1.0 }}",
        b.reconnect_ms
    );
    vec![
        ("mode", "\"peer\"".into()),
        ("listen/endpoints", list(&b.listen)),
        // A listen endpoint that cannot be bound stops the bridge at start, naming it.
        ("listen/exit_on_failure", "true".into()),
        ("connect/endpoints", list(&b.connect)),
        // Connect in the background, again and again: the peer may come later, or go and come back. (A
        // timeout of 0 would try once and never again; -1 with no exit on failure spawns zenoh's retrying
        // connector, which also reconnects a closed session.)
        ("connect/timeout_ms", "-1".into()),
        ("connect/exit_on_failure", "false".into()),
        ("connect/retry", retry),
        (
            "scouting/multicast/enabled",
            b.multicast_scouting.to_string(),
        ),
        // Gossip would hand this peer the addresses of its peers' peers, and connect to them.
        ("scouting/gossip/enabled", "false".into()),
        ("transport/link/tx/lease", b.lease_ms.to_string()),
        ("transport/link/tx/keep_alive", "4".into()),
        // zenoh's own messages (declarations) are never dropped: one blocked this long on a stalled link
        // closes the session under it (zenoh's default, 5 s, is shorter than a cut link can be). Far past
        // the lease, so that the lease ends a session, as when the peer dies. (The data is droppable.)
        (
            "transport/link/tx/queue/congestion_control/block/wait_before_close",
            (b.lease_ms * 1000 * BLOCKED_SEND_LEASES).to_string(),
        ),
    ]
}

pub fn zenoh_config(b: &BridgeConfig) -> Result<zenoh::Config, SessionConfigError> {
    let mut c = zenoh::Config::default();
    for (key, value) in settings(b) {
        c.insert_json5(key, &value)
            .map_err(|e| SessionConfigError {
                key,
                value: value.clone(),
                detail: e.to_string(),
            })?;
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BridgeFile;
    use std::path::Path;

    fn shipped(name: &str) -> BridgeConfig {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/bridge.toml");
        let f: BridgeFile = gaze_common::config::load(&file).unwrap();
        f.get(name).unwrap().clone()
    }

    #[test]
    fn every_shipped_bridge_makes_a_zenoh_config_that_scouts_nothing() {
        for name in ["telemetry", "viewer", "tracker-link", "tracker-host"] {
            let b = shipped(name);
            zenoh_config(&b).unwrap_or_else(|e| panic!("{name}: {e}"));
            let s = settings(&b);
            let get = |k: &str| s.iter().find(|(key, _)| *key == k).unwrap().1.clone();
            assert_eq!(get("scouting/multicast/enabled"), "false", "{name}");
            assert_eq!(get("scouting/gossip/enabled"), "false", "{name}");
            assert_eq!(get("connect/timeout_ms"), "-1", "{name}");
            assert_eq!(get("connect/exit_on_failure"), "false", "{name}");
            assert!(get("connect/retry").contains(&format!("period_max_ms: {}", b.reconnect_ms)));
            let close_us: u64 =
                get("transport/link/tx/queue/congestion_control/block/wait_before_close")
                    .parse()
                    .unwrap();
            assert!(close_us >= 2 * 1000 * b.lease_ms, "{name}: {close_us} µs");
        }
    }

    #[test]
    fn endpoints_reach_zenoh_as_given() {
        let mut b = shipped("tracker-link");
        b.connect = vec!["tcp/10.1.2.3:7448".into()];
        let s = settings(&b);
        assert!(
            s.contains(&("connect/endpoints", "[\"tcp/10.1.2.3:7448\"]".into())),
            "{s:?}"
        );
        assert!(zenoh_config(&b).is_ok());
    }
}
