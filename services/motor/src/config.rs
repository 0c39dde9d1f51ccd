//! The motor bus configuration (`config/devices/motors.toml`): the port, its baud rate, the control period
//! the bus must fit, and one `[[node]]` per drive. Angles are degrees here (the edge); radians inside.

use crate::budget::BusBudget;
use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use gaze_common::msg::JOINTS;
use serde::Deserialize;
use std::path::PathBuf;

/// The rates an MCDC 300x can be set to (`BAUD`), bit/s.
pub const BAUD_RATES: [u32; 9] = [600, 1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200];

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorConfig {
    /// Serial device (or the emulator's symlink).
    pub port: PathBuf,
    pub baud: u32,
    /// The command rate the bus must keep up with, Hz.
    pub control_hz: f64,
    /// Fraction of each control period the bus may be busy (the rest is slack for jitter).
    pub bus_budget: f64,
    /// A command whose origin (IMU) time is older than this is not executed, ms.
    pub deadline_ms: f64,
    /// How long to wait for a drive's reply, ms.
    pub reply_timeout_ms: f64,
    #[serde(rename = "node")]
    pub nodes: Vec<NodeConfig>,
}

/// One drive on the bus.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeConfig {
    /// Node number (`NODEADR`), 1-255.
    pub address: u8,
    /// Index into `MotorState::joints` (neck 0..3, left eye 3..6, right eye 6..9).
    pub joint: usize,
    /// Encoder quadcounts per radian at the output shaft.
    pub counts_per_rad: f64,
    pub min_deg: f64,
    pub max_deg: f64,
    /// `SP`: maximum motor speed, rpm.
    pub speed_rpm: u32,
    /// `AC` and `DEC`: motor acceleration and deceleration, rev/s².
    pub accel_rev_s2: u32,
}

impl NodeConfig {
    /// Lowest and highest target in counts that lie inside the limits.
    pub fn limit_counts(&self) -> (i32, i32) {
        let lo = (self.min_deg.to_radians() * self.counts_per_rad).ceil();
        let hi = (self.max_deg.to_radians() * self.counts_per_rad).floor();
        (lo as i32, hi as i32)
    }
}

impl MotorConfig {
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.control_hz).round() as u64
    }

    pub fn deadline_ns(&self) -> u64 {
        (self.deadline_ms * 1e6).round() as u64
    }

    pub fn reply_timeout_ns(&self) -> u64 {
        (self.reply_timeout_ms * 1e6).round() as u64
    }
}

impl Validate for NodeConfig {
    fn validate(&self) -> Result<(), Invalid> {
        in_range_u("address", self.address.into(), 1, 255)?;
        in_range_u("joint", self.joint as u64, 0, JOINTS as u64 - 1)?;
        in_range("counts_per_rad", self.counts_per_rad, 1.0, 1e7)?;
        in_range("min_deg", self.min_deg, -180.0, 180.0)?;
        in_range("max_deg", self.max_deg, self.min_deg + 0.1, 180.0)?;
        in_range_u("speed_rpm", self.speed_rpm.into(), 1, 30_000)?;
        in_range_u("accel_rev_s2", self.accel_rev_s2.into(), 1, 30_000)
    }
}

impl Validate for MotorConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if !BAUD_RATES.contains(&self.baud) {
            return Err(Invalid::new(
                "baud",
                format!("{} is not a drive rate: allowed {BAUD_RATES:?}", self.baud),
            ));
        }
        in_range("control_hz", self.control_hz, 1.0, 1000.0)?;
        in_range("bus_budget", self.bus_budget, 0.1, 1.0)?;
        in_range("deadline_ms", self.deadline_ms, 1.0, 10_000.0)?;
        in_range("reply_timeout_ms", self.reply_timeout_ms, 0.5, 1000.0)?;
        if self.nodes.is_empty() {
            return Err(Invalid::new("node", "at least one [[node]] is needed"));
        }
        for (i, n) in self.nodes.iter().enumerate() {
            n.validate().map_err(|e| e.within(&format!("node[{i}]")))?;
            if let Some(j) = self.nodes[..i].iter().position(|m| m.address == n.address) {
                return Err(Invalid::new(
                    format!("node[{i}].address"),
                    format!("{} is already used by node[{j}]", n.address),
                ));
            }
            if let Some(j) = self.nodes[..i].iter().position(|m| m.joint == n.joint) {
                return Err(Invalid::new(
                    format!("node[{i}].joint"),
                    format!("{} is already driven by node[{j}]", n.joint),
                ));
            }
        }
        BusBudget::new(self).map(|_| ())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use gaze_common::config::{ConfigError, parse};
    use std::path::Path;

    /// A bus of `n` drives (joints 0..n) at `baud`, 60 Hz.
    pub(crate) fn toml(n: usize, baud: u32) -> String {
        let mut s = format!(
            "port = \"/dev/null\"\nbaud = {baud}\ncontrol_hz = 60\nbus_budget = 0.8\n\
             deadline_ms = 50\nreply_timeout_ms = 10\n"
        );
        for j in 0..n {
            s += &format!(
                "[[node]]\naddress = {}\njoint = {j}\ncounts_per_rad = 85398.6\nmin_deg = -30\n\
                 max_deg = 30\nspeed_rpm = 8000\naccel_rev_s2 = 500\n",
                j + 1
            );
        }
        s
    }

    pub(crate) fn config(n: usize, baud: u32) -> Result<MotorConfig, ConfigError> {
        parse(&toml(n, baud), Path::new("motors.toml"))
    }

    #[test]
    fn nine_motors_fit_at_115200() {
        let c = config(9, 115200).unwrap();
        assert_eq!(c.nodes.len(), 9);
        assert_eq!(c.nodes[4].limit_counts(), (-44714, 44714));
    }

    #[test]
    fn nine_motors_at_9600_are_refused_with_the_figures() {
        let e = config(9, 9600).unwrap_err();
        assert_eq!(e.key(), Some("baud"), "{e}");
        let s = e.to_string();
        assert!(s.contains("motors.toml"), "{s}");
        assert!(s.contains("9 motors"), "{s}");
        assert!(s.contains("9600 baud"), "{s}");
        assert!(s.contains("cannot fit"), "{s}");
    }

    #[test]
    fn duplicates_and_bad_values_are_named() {
        let t = toml(2, 115200).replace("address = 2", "address = 1");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[1].address"), "{e}");
        let t = toml(2, 115200).replace("joint = 1", "joint = 0");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[1].joint"), "{e}");
        let t = toml(1, 115200).replace("joint = 0", "joint = 9");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[0].joint"), "{e}");
        let e = config(1, 115201).unwrap_err();
        assert_eq!(e.key(), Some("baud"), "{e}");
        let t = toml(1, 115200).replace("max_deg = 30", "max_deg = -40");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[0].max_deg"), "{e}");
        let t = toml(0, 115200) + "node = []\n";
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node"), "{e}");
    }
}
