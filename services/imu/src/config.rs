//! The device file (`config/devices/xsens.toml`): port, output configuration, plausibility limits, timing.

use crate::message::PERIOD_TICK_HZ;
use crate::mtdata::{OrientationKind, OutputFormat, OutputMode, OutputSettings};
use gaze_common::config::{Invalid, Validate, in_range, in_range_u};
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct XsensConfig {
    /// Serial device (a run-directory symlink in the simulator).
    pub port: String,
    pub baud: u32,
    pub output: Output,
    pub limits: Limits,
    pub timing: Timing,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum OrientationForm {
    None,
    Quaternion,
    Euler,
    Matrix,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Output {
    /// Output rate; SetPeriod takes whole ticks of 1/115200 s, so the rate must divide 115200 closely.
    pub rate_hz: f64,
    pub orientation: OrientationForm,
    /// Calibrated magnetometer (acc and gyro are always on: the reflexes need them).
    pub magnetometer: bool,
    pub temperature: bool,
    pub status: bool,
}

/// Values beyond these are not physical for this sensor and are never published.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    pub max_acc_m_s2: f64,
    pub max_gyr_rad_s: f64,
    pub max_mag: f64,
    /// Allowed |‖q‖ − 1| of a device quaternion.
    pub quat_norm_tolerance: f64,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// How long to wait for each configuration acknowledgement.
    pub reply_timeout_ms: u64,
    pub setup_attempts: u32,
    /// Read timeout: the longest the driver sleeps on the port before doing its housekeeping.
    pub poll_ms: u64,
    /// No MTData for this long while measuring: reopen and configure again.
    pub silence_timeout_ms: u64,
    /// Reopen backoff: first delay, doubling up to the maximum.
    pub reopen_min_ms: u64,
    pub reopen_max_ms: u64,
}

/// Largest rate the MTx outputs inertial data at (MT0100P.N; docs/protocols.md).
pub const MAX_RATE_HZ: f64 = 512.0;

impl XsensConfig {
    /// SetPeriod ticks for the configured rate.
    pub fn period_ticks(&self) -> u16 {
        (PERIOD_TICK_HZ as f64 / self.output.rate_hz).round() as u16
    }

    pub fn format(&self) -> OutputFormat {
        let o = &self.output;
        let mut mode = OutputMode::CALIB;
        let mut settings = OutputSettings::SAMPLE_COUNTER;
        let kind = match o.orientation {
            OrientationForm::None => None,
            OrientationForm::Quaternion => Some(OrientationKind::Quaternion),
            OrientationForm::Euler => Some(OrientationKind::Euler),
            OrientationForm::Matrix => Some(OrientationKind::Matrix),
        };
        if let Some(kind) = kind {
            mode |= OutputMode::ORIENT;
            settings |= match kind {
                OrientationKind::Quaternion => OutputSettings::QUATERNION,
                OrientationKind::Euler => OutputSettings::EULER,
                OrientationKind::Matrix => OutputSettings::MATRIX,
            };
        }
        if !o.magnetometer {
            settings |= OutputSettings::NO_MAG;
        }
        if o.temperature {
            mode |= OutputMode::TEMP;
        }
        if o.status {
            mode |= OutputMode::STATUS;
        }
        OutputFormat::new(OutputMode(mode), OutputSettings(settings))
            .expect("only supported bits are set")
    }
}

impl Validate for XsensConfig {
    fn validate(&self) -> Result<(), Invalid> {
        if self.port.is_empty() {
            return Err(Invalid::new("port", "must name a serial device"));
        }
        in_range_u("baud", self.baud as u64, 4800, 921_600)?;
        in_range(
            "output.rate_hz",
            self.output.rate_hz,
            PERIOD_TICK_HZ as f64 / u16::MAX as f64,
            MAX_RATE_HZ,
        )?;
        let actual = PERIOD_TICK_HZ as f64 / self.period_ticks() as f64;
        if (actual - self.output.rate_hz).abs() > 0.001 * self.output.rate_hz {
            return Err(Invalid::new(
                "output.rate_hz",
                format!(
                    "{} Hz is not a whole number of 1/115200 s ticks (nearest: {actual:.3} Hz)",
                    self.output.rate_hz
                ),
            ));
        }
        let l = &self.limits;
        in_range("limits.max_acc_m_s2", l.max_acc_m_s2, 1.0, 10_000.0)?;
        in_range("limits.max_gyr_rad_s", l.max_gyr_rad_s, 0.1, 1_000.0)?;
        in_range("limits.max_mag", l.max_mag, 0.1, 1_000.0)?;
        in_range(
            "limits.quat_norm_tolerance",
            l.quat_norm_tolerance,
            1e-6,
            0.5,
        )?;
        let t = &self.timing;
        in_range_u("timing.reply_timeout_ms", t.reply_timeout_ms, 10, 10_000)?;
        in_range_u("timing.setup_attempts", t.setup_attempts as u64, 1, 100)?;
        in_range_u("timing.poll_ms", t.poll_ms, 1, 1_000)?;
        in_range_u(
            "timing.silence_timeout_ms",
            t.silence_timeout_ms,
            50,
            60_000,
        )?;
        in_range_u("timing.reopen_min_ms", t.reopen_min_ms, 1, 60_000)?;
        in_range_u(
            "timing.reopen_max_ms",
            t.reopen_max_ms,
            t.reopen_min_ms,
            60_000,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn shipped() -> XsensConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/devices/xsens.toml");
        gaze_common::config::load(&path).unwrap()
    }

    #[test]
    fn shipped_file_is_60_hz_and_valid() {
        let c = shipped();
        assert_eq!(c.period_ticks(), 1920);
        assert_eq!(c.baud, 115_200);
        assert!(c.format().data_len() > 0);
    }

    #[test]
    fn bad_rate_names_the_key() {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/devices/xsens.toml"),
        )
        .unwrap();
        let bad = text.replace("rate_hz = 60.0", "rate_hz = 1000.0");
        let e = gaze_common::config::parse::<XsensConfig>(&bad, Path::new("x.toml")).unwrap_err();
        assert_eq!(e.key(), Some("output.rate_hz"), "{e}");
        let odd = text.replace("rate_hz = 60.0", "rate_hz = 511.0");
        let e = gaze_common::config::parse::<XsensConfig>(&odd, Path::new("x.toml")).unwrap_err();
        assert!(e.to_string().contains("ticks"), "{e}");
    }
}
