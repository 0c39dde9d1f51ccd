//! What can stop a lab run, and the one way the lab writes its JSON files.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum LabError {
    #[error(transparent)]
    Config(#[from] gaze_common::config::ConfigError),
    #[error("no experiment {name}: {} does not exist", path.display())]
    NoExperiment { name: String, path: PathBuf },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Plot(#[from] gaze_eval::plots::PlotError),
    #[error("bus: {0}")]
    Bus(#[from] gaze_common::bus::BusError),
    #[error("live run: {0}")]
    Live(#[from] crate::live::LiveError),
    /// A step of the demo that did not succeed (the tracker swap, the report).
    #[error("{0}")]
    Failed(String),
}

/// `LabError::Io` for `path`.
pub fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LabError + '_ {
    move |source| LabError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `value` to `file` as pretty JSON with a final newline.
pub fn write_json(file: &Path, value: &impl serde::Serialize) -> Result<(), LabError> {
    std::fs::write(file, serde_json::to_string_pretty(value)? + "\n").map_err(io(file))
}
