//! gaze-view: the running set live in Foxglove or Lichtblick, on a Foxglove WebSocket server
//! (docs/design.md, "Live view"; what it exposes: docs/security.md).
//!
//! Pure: `config` (config/view.toml), `convert` (messages in Foxglove's schemas), `metrics` (the derived
//! JSON channels). `live` is the process: the bus and the server.

pub mod config;
pub mod convert;
pub mod live;
pub mod metrics;
