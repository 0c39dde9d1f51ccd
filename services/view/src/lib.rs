//! gaze-view: the running set live in Foxglove or Lichtblick, on a Foxglove WebSocket server
//! (docs/design.md, "Live view"; what it exposes: docs/security.md).
//!
//! Pure: `config` (config/view.toml). `live` is the process: the bus and the server. What it serves beyond
//! the recorder's channels is `gaze_present`'s, as the recordings have it.

pub mod config;
pub mod live;
