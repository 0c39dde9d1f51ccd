//! What the soak reads before it starts anything: the set's run directory, the binaries, the motor facts.

use anyhow::{Context as _, bail};
use gaze_common::bus::Instance;
use gaze_supervisor::config::{self, substitute};
use std::path::{Path, PathBuf};

/// The binaries the soak runs, beside gaze-soak.
const BINARIES: [&str; 6] = [
    "gaze-supervisor",
    "gaze-emu-faulhaber",
    "gaze-stub",
    "gaze-motor",
    "gaze-tracker",
    "gaze-fusion",
];

/// Where the soak set runs and what it needs to know of it.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The set's `supervisor.run_dir` for this instance.
    pub run_dir: PathBuf,
    /// Where the binaries are: gaze-soak's own folder.
    pub bin_dir: PathBuf,
    /// The motor configuration beside the set (`devices/motors.toml`).
    pub motors: PathBuf,
    /// Its command deadline.
    pub deadline_ns: u64,
    /// Its drives' node numbers.
    pub nodes: Vec<u8>,
}

impl Setup {
    /// Reads the set `set` as it runs on `instance`; fails if a binary it needs was not built.
    pub fn read(set: &Path, instance: &Instance) -> anyhow::Result<Self> {
        let config = config::load(set)?;
        let config_dir = set
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let run_dir = PathBuf::from(
            substitute(&config.supervisor.run_dir, &|v| {
                gaze_common::runtime_dir::run_dir_var(instance, v)
            })
            .map_err(anyhow::Error::msg)?,
        );
        let bin_dir = gaze_common::bin_dir::bin_dir();
        for b in BINARIES {
            if !bin_dir.join(b).exists() {
                bail!(
                    "{} is missing: build the binaries first (cargo build --workspace --bins)",
                    bin_dir.join(b).display()
                );
            }
        }
        let motors = config_dir.join("devices/motors.toml");
        let text = std::fs::read_to_string(&motors)
            .with_context(|| format!("read {}", motors.display()))?;
        let (deadline_ns, nodes) =
            motor_facts(&text).with_context(|| motors.display().to_string())?;
        Ok(Self {
            run_dir,
            bin_dir,
            motors,
            deadline_ns,
            nodes,
        })
    }
}

/// The motor configuration's deadline and drive addresses.
fn motor_facts(text: &str) -> anyhow::Result<(u64, Vec<u8>)> {
    let v: toml::Value = toml::from_str(text)?;
    let deadline_ms = v
        .get("deadline_ms")
        .and_then(toml::Value::as_float)
        .context("deadline_ms")?;
    let nodes = v
        .get("node")
        .and_then(toml::Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|n| n.get("address")?.as_integer())
                .filter_map(|a| u8::try_from(a).ok())
                .collect()
        })
        .unwrap_or_default();
    Ok(((deadline_ms * 1e6) as u64, nodes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_deadline_and_the_drive_addresses_are_read() {
        let text = "deadline_ms = 50.0\n[[node]]\naddress = 4\n[[node]]\naddress = 7\n[[node]]\naddress = 300\n";
        assert_eq!(motor_facts(text).unwrap(), (50_000_000, vec![4, 7]));
        assert!(motor_facts("[[node]]\naddress = 4\n").is_err());
    }

    #[test]
    fn the_repos_motor_configuration_has_a_deadline_and_drives() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/devices/motors.toml");
        let (deadline_ns, nodes) = motor_facts(&std::fs::read_to_string(file).unwrap()).unwrap();
        assert!(deadline_ns > 0);
        assert!(!nodes.is_empty());
    }
}
