//! The device file (`config/devices/xsens.toml`): port, output configuration, plausibility limits, timing.

use crate::message::{BAUD_CODES, PERIOD_TICK_HZ, baud_code};
use crate::mtdata::{OrientationKind, OutputFormat, OutputMode, OutputSettings};
use gaze_common::config::{ConfigError, Invalid, Validate, in_range, in_range_u};
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct XsensConfig {
    /// Serial device (a run-directory symlink in the simulator).
    pub port: String,
    /// The line rate gaze-imu runs the device at.
    pub baud: u32,
    /// Where else to look for the device when it does not answer at `baud` (it keeps a rate set by
    /// SetBaudrate through power cycles), before its factory rate; found there, it is switched to `baud`.
    pub probe_bauds: Vec<u32>,
    pub output: Output,
    pub limits: Limits,
    pub timing: Timing,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq, clap::ValueEnum)]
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
/// The rate of an MTx as it leaves the factory (MT0100P.N; baud code 0x02).
pub const FACTORY_BAUD: u32 = 115_200;
/// Largest rate of orientation computed on the device (MT0100P.N; docs/protocols.md).
pub const MAX_ORIENTATION_RATE_HZ: f64 = 120.0;
/// The share of the line the MTData stream may take (the rest is margin for the device's own timing).
const MAX_LINE_LOAD: f64 = 0.9;
/// Bits a byte takes on the line: start, 8 data bits, stop.
const BITS_PER_BYTE: f64 = 10.0;

fn check_baud(key: &str, baud: u32) -> Result<(), Invalid> {
    if baud_code(baud).is_some() {
        return Ok(());
    }
    let mut rates: Vec<u32> = BAUD_CODES.iter().map(|(b, _)| *b).collect();
    rates.sort_unstable();
    let rates: Vec<String> = rates.iter().map(u32::to_string).collect();
    Err(Invalid::new(
        key,
        format!(
            "{baud} is not a rate of the MTx: allowed {}",
            rates.join(", ")
        ),
    ))
}

/// Values given on the command line or in the environment instead of the file's.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    pub port: Option<String>,
    pub baud: Option<u32>,
    pub rate_hz: Option<f64>,
    pub orientation: Option<OrientationForm>,
}

impl XsensConfig {
    /// The file with `o` applied, validated again: an error names the file, the overrides and the key.
    pub fn load_with(file: &Path, o: &Overrides) -> Result<Self, ConfigError> {
        let mut c: Self = gaze_common::config::load(file)?;
        let mut given = Vec::new();
        if let Some(port) = &o.port {
            c.port = port.clone();
            given.push(format!("--port {port}"));
        }
        if let Some(baud) = o.baud {
            c.baud = baud;
            given.push(format!("--baud {baud}"));
        }
        if let Some(rate) = o.rate_hz {
            c.output.rate_hz = rate;
            given.push(format!("--rate-hz {rate}"));
        }
        if let Some(form) = o.orientation {
            c.output.orientation = form;
            given.push(format!("--orientation {form:?}").to_lowercase());
        }
        c.validate().map_err(|inv| ConfigError::Invalid {
            file: PathBuf::from(format!("{} with {}", file.display(), given.join(" "))),
            key: inv.key,
            message: inv.message,
        })?;
        Ok(c)
    }

    /// SetPeriod ticks for the configured rate.
    pub fn period_ticks(&self) -> u16 {
        (PERIOD_TICK_HZ as f64 / self.output.rate_hz).round() as u16
    }

    /// The rates to open the port at, in turn, until the device answers: `baud`, `probe_bauds`, then the
    /// factory rate.
    pub fn bauds(&self) -> Vec<u32> {
        let mut all = vec![self.baud];
        for b in self.probe_bauds.iter().chain(&[FACTORY_BAUD]) {
            if !all.contains(b) {
                all.push(*b);
            }
        }
        all
    }

    /// How long one MTData frame of this configuration takes on the line, s.
    pub fn frame_wire_s(&self) -> f64 {
        // Preamble, bus id, MID, length, data, checksum.
        (self.format().data_len() + 5) as f64 * BITS_PER_BYTE / self.baud as f64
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
        check_baud("baud", self.baud)?;
        for (i, b) in self.probe_bauds.iter().enumerate() {
            check_baud(&format!("probe_bauds[{i}]"), *b)?;
        }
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
        if self.output.orientation != OrientationForm::None
            && self.output.rate_hz > MAX_ORIENTATION_RATE_HZ
        {
            return Err(Invalid::new(
                "output.rate_hz",
                format!(
                    "{} Hz with orientation: the MTx computes orientation up to {MAX_ORIENTATION_RATE_HZ} Hz \
                     (allowed: orientation = \"none\", or a rate up to {MAX_ORIENTATION_RATE_HZ} Hz)",
                    self.output.rate_hz
                ),
            ));
        }
        let load = self.frame_wire_s() * self.output.rate_hz;
        if load > MAX_LINE_LOAD {
            return Err(Invalid::new(
                "baud",
                format!(
                    "frames of {} bytes at {} Hz take {:.0} % of a {}-baud line: allowed at most {:.0} % \
                     (a faster line, a lower rate or fewer outputs)",
                    self.format().data_len() + 5,
                    self.output.rate_hz,
                    load * 100.0,
                    self.baud,
                    MAX_LINE_LOAD * 100.0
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
    fn the_fast_file_runs_200_hz_at_921600_and_a_frame_takes_half_a_millisecond() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/devices/xsens-fast.toml");
        let c: XsensConfig = gaze_common::config::load(&path).unwrap();
        assert_eq!((c.baud, c.period_ticks()), (921_600, 576));
        assert_eq!(c.bauds(), [921_600, 460_800, 115_200]);
        assert_eq!(shipped().bauds(), [115_200, 460_800, 921_600]);
        // Calibrated acc, gyro, mag and the counter: 38 data bytes, a 43-byte frame.
        assert!((c.frame_wire_s() - 430.0 / 921_600.0).abs() < 1e-9);
        // The shipped 59-byte frame at 115 200 baud.
        assert!((shipped().frame_wire_s() - 590.0 / 115_200.0).abs() < 1e-9);
    }

    /// The shipped file with each `(from, to)` replaced.
    fn parse_edited(
        edits: &[(&str, &str)],
    ) -> Result<XsensConfig, gaze_common::config::ConfigError> {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/devices/xsens.toml"),
        )
        .unwrap();
        let text = edits.iter().fold(text, |t, (from, to)| {
            assert!(t.contains(from), "{from}");
            t.replace(from, to)
        });
        gaze_common::config::parse::<XsensConfig>(&text, Path::new("x.toml"))
    }

    #[test]
    fn bad_line_settings_name_the_file_the_key_and_what_is_allowed() {
        let e = parse_edited(&[("baud = 115200", "baud = 100000")]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "x.toml: key `baud`: 100000 is not a rate of the MTx: allowed 4800, 9600, 14400, 19200, \
             28800, 38400, 57600, 76800, 115200, 230400, 460800, 921600"
        );
        let e = parse_edited(&[(
            "probe_bauds = [460800, 921600]",
            "probe_bauds = [460800, 3]",
        )])
        .unwrap_err();
        assert_eq!(e.key(), Some("probe_bauds[1]"), "{e}");
        // 200 Hz of 43-byte frames is 86 000 bit/s: too much for 57 600 baud.
        let e = parse_edited(&[
            ("baud = 115200", "baud = 57600"),
            ("rate_hz = 60.0", "rate_hz = 200.0"),
            ("orientation = \"quaternion\"", "orientation = \"none\""),
        ])
        .unwrap_err();
        assert_eq!(e.key(), Some("baud"), "{e}");
        assert!(e.to_string().contains("149 % of a 57600-baud line"), "{e}");
    }

    #[test]
    fn overrides_are_checked_as_the_file_is_and_named() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/devices/xsens.toml");
        let fast = Overrides {
            baud: Some(921_600),
            rate_hz: Some(200.0),
            orientation: Some(OrientationForm::None),
            ..Overrides::default()
        };
        let c = XsensConfig::load_with(&file, &fast).unwrap();
        assert_eq!((c.baud, c.period_ticks()), (921_600, 576));
        let too_fast = Overrides {
            orientation: None,
            ..fast
        };
        let e = XsensConfig::load_with(&file, &too_fast).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("xsens.toml with --baud 921600 --rate-hz 200: key `output.rate_hz`"),
            "{text}"
        );
        let unchanged = XsensConfig::load_with(&file, &Overrides::default()).unwrap();
        assert_eq!(unchanged, shipped());
    }

    #[test]
    fn orientation_above_120_hz_is_refused() {
        let e = parse_edited(&[("rate_hz = 60.0", "rate_hz = 200.0")]).unwrap_err();
        assert_eq!(e.key(), Some("output.rate_hz"), "{e}");
        assert!(e.to_string().contains("up to 120 Hz"), "{e}");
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
