//! gaze-bridge: chosen topics of an instance to zenoh under `gaze/<instance>/<topic>` and back, so that a
//! viewer, `gaze top --remote` or a tracker can run on another host (docs/design.md, "Bridge"; what it
//! exposes: docs/security.md).
//!
//! Pure: `config` (config/bridge.toml), `route` (topics and keys), `wire` (what goes in a zenoh sample),
//! `jpeg` (the viewers' frames), `session` (the zenoh configuration). `bridge` is the process.

pub mod bridge;
pub mod config;
pub mod jpeg;
pub mod route;
pub mod session;
pub mod wire;
