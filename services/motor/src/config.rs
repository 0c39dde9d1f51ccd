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
    /// What every drive must answer to `GTYP`; a node that answers anything else stops gaze-motor at start.
    #[serde(default = "default_drive_type")]
    pub drive_type: String,
    /// One drive's status register (`OST` or `CST`, drive after drive) is read this often, ms.
    #[serde(default = "default_watch_period_ms")]
    pub watch_period_ms: f64,
    #[serde(rename = "node")]
    pub nodes: Vec<NodeConfig>,
}

fn default_drive_type() -> String {
    "MCDC3003S".into()
}

fn default_watch_period_ms() -> f64 {
    50.0
}

/// How a joint's counter is tied to the joint's angle (an incremental encoder counts from 0 at power-up).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Home {
    /// The counter is taken as the joint's angle: the joint was at its zero when the drive was powered up.
    /// After a reset the joint is taken to be where it was last read before it (a reset drive's shaft stops
    /// where the power went: `history`).
    #[default]
    Current,
    /// The homing sequence runs down to the limit switch on input 1, which is at `home_deg`.
    Limit,
    /// The homing sequence runs down to the encoder's next index pulse, which is at `home_deg`: the joint
    /// must start less than one motor revolution above it.
    Index,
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
    /// How the joint is referenced at start and after a reset.
    #[serde(default)]
    pub home: Home,
    /// Joint angle of the switch or index the homing sequence stops at (`limit`, `index`), degrees.
    #[serde(default)]
    pub home_deg: f64,
}

impl NodeConfig {
    /// Lowest and highest target in counts that lie inside the limits.
    pub fn limit_counts(&self) -> (i32, i32) {
        let lo = (self.min_deg.to_radians() * self.counts_per_rad).ceil();
        let hi = (self.max_deg.to_radians() * self.counts_per_rad).floor();
        (lo as i32, hi as i32)
    }

    /// `home_deg` in counts.
    pub fn home_counts(&self) -> i32 {
        (self.home_deg.to_radians() * self.counts_per_rad).round() as i32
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

    pub fn watch_period_ns(&self) -> u64 {
        (self.watch_period_ms * 1e6).round() as u64
    }
}

impl Validate for NodeConfig {
    fn validate(&self) -> Result<(), Invalid> {
        in_range_u("address", self.address.into(), 1, 255)?;
        in_range_u("joint", self.joint as u64, 0, JOINTS as u64 - 1)?;
        in_range("counts_per_rad", self.counts_per_rad, 1.0, 1e7)?;
        in_range("min_deg", self.min_deg, -180.0, 180.0)?;
        in_range("max_deg", self.max_deg, self.min_deg + 0.1, 180.0)?;
        // `LL` takes its sign to choose the limit: a lower limit at or above 0 would be taken for the upper
        // one (and an upper at or below 0 for the lower), and the limits would cross.
        let (lo, hi) = self.limit_counts();
        if lo >= 0 {
            return Err(Invalid::new(
                "min_deg",
                format!(
                    "{} is {lo} counts, not below 0: the drive's LL takes the sign to choose the limit, so a \
                     lower limit must be below 0 (allowed -180 up to less than 0)",
                    self.min_deg
                ),
            ));
        }
        if hi <= 0 {
            return Err(Invalid::new(
                "max_deg",
                format!(
                    "{} is {hi} counts, not above 0: the drive's LL takes the sign to choose the limit, so an \
                     upper limit must be above 0 (allowed more than 0 up to 180)",
                    self.max_deg
                ),
            ));
        }
        in_range_u("speed_rpm", self.speed_rpm.into(), 1, 30_000)?;
        in_range_u("accel_rev_s2", self.accel_rev_s2.into(), 1, 30_000)?;
        in_range("home_deg", self.home_deg, -180.0, 180.0)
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
        in_range("watch_period_ms", self.watch_period_ms, 1.0, 10_000.0)?;
        if self.drive_type.trim().is_empty() {
            return Err(Invalid::new(
                "drive_type",
                "empty: the GTYP answer every drive must give",
            ));
        }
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
        let t = toml(1, 115200) + "home = \"switch\"\n";
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert!(
            e.to_string().contains("current"),
            "names what is allowed: {e}"
        );
        // A NaN never gets in.
        for (from, to, key) in [
            (
                "accel_rev_s2 = 500",
                "accel_rev_s2 = 500\nhome_deg = nan",
                "node[0].home_deg",
            ),
            (
                "accel_rev_s2 = 500",
                "accel_rev_s2 = 500\nhome_deg = -200",
                "node[0].home_deg",
            ),
            (
                "counts_per_rad = 85398.6",
                "counts_per_rad = nan",
                "node[0].counts_per_rad",
            ),
            ("min_deg = -30", "min_deg = nan", "node[0].min_deg"),
        ] {
            let t = toml(1, 115200).replace(from, to);
            let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
            assert_eq!(e.key(), Some(key), "{e}");
        }
        let t = toml(1, 115200).replace("[[node]]", "watch_period_ms = 0\n[[node]]");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("watch_period_ms"), "{e}");
    }

    #[test]
    fn limits_that_the_drive_would_take_for_each_other_are_refused_with_file_and_key() {
        // `LL` takes the sign to choose the limit: a positive lower limit would replace the upper one.
        let t = toml(1, 115200).replace("min_deg = -30", "min_deg = 5");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[0].min_deg"), "{e}");
        let s = e.to_string();
        assert!(s.contains("m.toml") && s.contains("below 0"), "{s}");
        let t = toml(1, 115200).replace("max_deg = 30", "max_deg = -1");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[0].max_deg"), "{e}");
        // Less than a count apart, rounded inwards, they would cross.
        let t = toml(1, 115200)
            .replace("counts_per_rad = 85398.6", "counts_per_rad = 1")
            .replace("min_deg = -30", "min_deg = -0.01")
            .replace("max_deg = 30", "max_deg = 0.5");
        let e = parse::<MotorConfig>(&t, Path::new("m.toml")).unwrap_err();
        assert_eq!(e.key(), Some("node[0].min_deg"), "{e}");
    }

    #[test]
    fn home_methods_and_the_watch_have_defaults_that_keep_todays_behaviour() {
        let c = config(2, 115200).unwrap();
        assert_eq!(c.nodes[0].home, Home::Current);
        assert_eq!(c.drive_type, "MCDC3003S");
        assert_eq!(c.watch_period_ns(), 50_000_000);
        let t = toml(1, 115200).replace(
            "accel_rev_s2 = 500",
            "accel_rev_s2 = 500\nhome = \"limit\"\nhome_deg = -35",
        );
        let c: MotorConfig = parse(&t, Path::new("m.toml")).unwrap();
        assert_eq!(c.nodes[0].home, Home::Limit);
        assert_eq!(
            c.nodes[0].home_counts(),
            (-35f64.to_radians() * 85398.6).round() as i32
        );
    }

    proptest::proptest! {
        /// Every configuration that loads is safe to run: its limits are apart and in counts of either
        /// sign, and the plan takes any target (far outside, at, between the limits) into them without a
        /// panic. Values are drawn well past what the checks allow, so refusals are exercised too.
        #[test]
        fn every_motor_config_that_loads_plans_any_target_inside_its_limits(
            log_cpr in -3.0f64..8.0,
            min_deg in -200.0f64..200.0,
            max_deg in -200.0f64..200.0,
            home_deg in -200.0f64..200.0,
            speed in 0u32..40_000,
            accel in 0u32..40_000,
            home in 0usize..3,
            target in -1e9f64..1e9,
        ) {
            let t = toml(1, 115200)
                .replace("counts_per_rad = 85398.6", &format!("counts_per_rad = {}", 10f64.powf(log_cpr)))
                .replace("min_deg = -30", &format!("min_deg = {min_deg}"))
                .replace("max_deg = 30", &format!("max_deg = {max_deg}"))
                .replace("speed_rpm = 8000", &format!("speed_rpm = {speed}"))
                .replace("accel_rev_s2 = 500", &format!("accel_rev_s2 = {accel}"))
                + &format!("home = \"{}\"\nhome_deg = {home_deg}\n", ["current", "limit", "index"][home]);
            let Ok(cfg) = parse::<MotorConfig>(&t, Path::new("m.toml")) else {
                return Ok(());
            };
            let (lo, hi) = cfg.nodes[0].limit_counts();
            proptest::prop_assert!(lo < 0 && hi > 0, "{lo} {hi}");
            let _ = cfg.nodes[0].home_counts();
            let mut plan = crate::plan::BusPlan::new(&cfg, BusBudget::new(&cfg).unwrap());
            plan.set_movable(0, true);
            for rad in [target, -target, 0.0, f64::MAX, f64::MIN, 1e-300] {
                let mut targets = [None; JOINTS];
                targets[0] = Some(rad);
                let c = plan.cycle(&targets).unwrap();
                for &(_, counts) in &c.sent {
                    proptest::prop_assert!((lo..=hi).contains(&counts), "{rad} -> {counts}");
                }
            }
        }
    }
}
