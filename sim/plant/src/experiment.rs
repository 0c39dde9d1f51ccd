//! An experiment file (`config/experiments/NAME.toml`): the stimulus, its timing, the axis the metrics fit,
//! the target distance, what happens to the target (`[[target_change]]`), when the IMU falls silent
//! (`[[imu_outage]]`) and the frequencies of a sweep. The live simulator plays its stimulus, target changes
//! and outages; the lab's offline runner plays them too, and its live runs and sweeps read the rest.

use crate::stimulus::{Component, Kind};
use gaze_common::config::{Invalid, Validate, in_range};
use serde::Deserialize;

/// `config/experiments/NAME.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    pub description: String,
    pub duration_s: f64,
    /// Head still at the start (sensor start-up), s.
    pub settle_s: f64,
    /// Fade-in of the motion, s.
    pub ramp_s: f64,
    /// Metrics count from here, s.
    pub steady_after_s: f64,
    /// Stimulated eye axis for gain and phase: "yaw", "pitch" or "roll".
    pub axis: String,
    pub target_distance_m: f64,
    /// Default stimulus frequency (`--freq` overrides it).
    pub freq_hz: f64,
    pub stimulus: Vec<Component>,
    /// What happens to the target, in time order (none: it stays where it started, always seen).
    #[serde(default)]
    pub target_change: Vec<TargetChange>,
    /// When the IMU sends nothing, in time order (none: it never stops).
    #[serde(default)]
    pub imu_outage: Vec<ImuOutage>,
    pub sweep: Sweep,
}

/// `[[imu_outage]]`: from `at_s` for `duration_s` the IMU sends no frame (a cable or sensor outage: the
/// samples of those periods are lost, the sensor's sample counter runs on). Times on the stimulus's clock, of
/// each sample's averaging window's end.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuOutage {
    /// When it starts, s from the start of the run (as `duration_s`).
    pub at_s: f64,
    /// How long the IMU is silent, s.
    pub duration_s: f64,
}

impl ImuOutage {
    /// When the IMU sends again.
    pub fn until_s(&self) -> f64 {
        self.at_s + self.duration_s
    }

    /// Whether a sample whose window ends at `t` (s) is lost.
    pub fn covers(&self, t: f64) -> bool {
        (self.at_s..self.until_s()).contains(&t)
    }

    fn validate(&self, duration_s: f64) -> Result<(), Invalid> {
        // Not from the start: the law's start-up needs the IMU, and the head rests before the stimulus starts.
        in_range("at_s", self.at_s, 0.1, duration_s)?;
        in_range("duration_s", self.duration_s, 0.001, duration_s)
    }
}

/// Whether the IMU of a run with `outages` sends nothing for the sample whose window ends at `t` (s).
pub fn imu_silent(outages: &[ImuOutage], t: f64) -> bool {
    outages.iter().any(|o| o.covers(t))
}

/// `[[target_change]]`: at `at_s` the target steps (to another distance, sideways, up) and/or is hidden for
/// a while (the cameras do not find it, as when it leaves the image). Directions and distances are seen
/// from the eyes' midpoint at rest (as `target_distance_m`); the steps are relative to where the target
/// was, the distance is absolute.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetChange {
    /// When, s from the start of the run (as `duration_s`).
    pub at_s: f64,
    /// The target moves along its line of sight to this distance, m.
    pub distance_m: Option<f64>,
    /// The target steps sideways by this angle, degrees, positive to the left (about the world's z).
    pub yaw_deg: Option<f64>,
    /// The target steps up by this angle, degrees, positive up.
    pub pitch_deg: Option<f64>,
    /// The target is hidden for this long from `at_s`, s.
    pub hidden_s: Option<f64>,
}

impl TargetChange {
    /// When the target is seen again (`at_s` for a change that hides nothing).
    pub fn visible_again_s(&self) -> f64 {
        self.at_s + self.hidden_s.unwrap_or(0.0)
    }

    /// Whether it moves the target.
    pub fn moves(&self) -> bool {
        self.distance_m.is_some() || self.yaw_deg.is_some() || self.pitch_deg.is_some()
    }

    fn validate(&self, duration_s: f64) -> Result<(), Invalid> {
        in_range("at_s", self.at_s, 0.0, duration_s)?;
        if let Some(d) = self.distance_m {
            in_range("distance_m", d, 0.1, 100.0)?;
        }
        if let Some(a) = self.yaw_deg {
            in_range("yaw_deg", a, -60.0, 60.0)?;
        }
        if let Some(a) = self.pitch_deg {
            in_range("pitch_deg", a, -60.0, 60.0)?;
        }
        if let Some(h) = self.hidden_s {
            in_range("hidden_s", h, 0.001, duration_s)?;
        }
        if !self.moves() && self.hidden_s.is_none() {
            return Err(Invalid::new(
                "",
                "a change needs at least one of distance_m, yaw_deg, pitch_deg, hidden_s",
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    pub freqs_hz: Vec<f64>,
    /// Periods simulated per frequency after the settle time (bounded below and above).
    pub periods: f64,
    pub min_duration_s: f64,
    pub max_duration_s: f64,
    /// Above this frequency the amplitude scales as 1/f, keeping peak velocity constant, Hz.
    pub constant_velocity_above_hz: f64,
}

impl Validate for Experiment {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("duration_s", self.duration_s, 1.0, 36_000.0)?;
        in_range("settle_s", self.settle_s, 0.0, 60.0)?;
        in_range("ramp_s", self.ramp_s, 0.0, 60.0)?;
        in_range("steady_after_s", self.steady_after_s, 0.0, self.duration_s)?;
        in_range("target_distance_m", self.target_distance_m, 0.1, 100.0)?;
        in_range("freq_hz", self.freq_hz, 0.001, 50.0)?;
        if self.axis_index().is_none() {
            return Err(Invalid::new("axis", "expected yaw, pitch or roll"));
        }
        for (i, c) in self.stimulus.iter().enumerate() {
            c.validate()
                .map_err(|e| e.within(&format!("stimulus[{i}]")))?;
        }
        let mut previous: Option<&TargetChange> = None;
        for (i, c) in self.target_change.iter().enumerate() {
            let within = |e: Invalid| e.within(&format!("target_change[{i}]"));
            c.validate(self.duration_s).map_err(within)?;
            if let Some(p) = previous
                && c.at_s < p.visible_again_s()
            {
                return Err(within(Invalid::new(
                    "at_s",
                    format!(
                        "{} is before the change before it is over ({} s): changes come in time order, one at a time",
                        c.at_s,
                        p.visible_again_s()
                    ),
                )));
            }
            previous = Some(c);
        }
        let mut previous: Option<&ImuOutage> = None;
        for (i, o) in self.imu_outage.iter().enumerate() {
            let within = |e: Invalid| e.within(&format!("imu_outage[{i}]"));
            o.validate(self.duration_s).map_err(within)?;
            if let Some(p) = previous
                && o.at_s < p.until_s()
            {
                return Err(within(Invalid::new(
                    "at_s",
                    format!(
                        "{} is before the outage before it is over ({} s): outages come in time order, one at a time",
                        o.at_s,
                        p.until_s()
                    ),
                )));
            }
            previous = Some(o);
        }
        for (i, f) in self.sweep.freqs_hz.iter().enumerate() {
            in_range(&format!("sweep.freqs_hz[{i}]"), *f, 0.001, 50.0)?;
        }
        in_range("sweep.periods", self.sweep.periods, 1.0, 1000.0)?;
        in_range(
            "sweep.min_duration_s",
            self.sweep.min_duration_s,
            1.0,
            3600.0,
        )?;
        in_range(
            "sweep.max_duration_s",
            self.sweep.max_duration_s,
            self.sweep.min_duration_s,
            36_000.0,
        )?;
        in_range(
            "sweep.constant_velocity_above_hz",
            self.sweep.constant_velocity_above_hz,
            0.01,
            50.0,
        )
    }
}

impl Experiment {
    /// Index of the stimulated axis in the (default Zyx) joint order.
    pub fn axis_index(&self) -> Option<usize> {
        ["yaw", "pitch", "roll"]
            .iter()
            .position(|a| *a == self.axis)
    }

    /// Whether there is a sine or sweep and every one follows the experiment's frequency (`freq_hz`, or
    /// `--freq`), so that gain and phase can be fitted at that one frequency.
    pub fn single_frequency(&self) -> bool {
        self.stimulus.iter().all(|c| c.freq_hz.is_none())
            && self
                .stimulus
                .iter()
                .any(|c| matches!(c.kind, Kind::Sine | Kind::Sweep))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::config::{ConfigError, parse};
    use std::path::Path;

    const FILE: &str = "config/experiments/combined.toml";

    /// The combined experiment with `extra` appended.
    fn with(extra: &str) -> Result<Experiment, ConfigError> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let text = std::fs::read_to_string(dir.join(FILE)).unwrap();
        parse(&format!("{text}\n{extra}"), Path::new(FILE))
    }

    #[test]
    fn every_shipped_experiment_loads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/experiments");
        let mut n = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let e: Experiment = gaze_common::config::load(&path).unwrap();
            assert!(e.duration_s > 0.0);
            n += 1;
        }
        assert!(n >= 5, "{n} experiments");
        let combined = with("").unwrap();
        assert!(combined.target_change.is_empty() && combined.imu_outage.is_empty());
    }

    #[test]
    fn imu_outages_silence_exactly_their_intervals() {
        let e = with(
            "[[imu_outage]]\nat_s = 20.0\nduration_s = 1.0\n\
             [[imu_outage]]\nat_s = 30.0\nduration_s = 5.0\n",
        )
        .unwrap();
        let silent = |t| imu_silent(&e.imu_outage, t);
        assert!(!silent(19.999) && silent(20.0) && silent(20.999) && !silent(21.0));
        assert!(!silent(29.99) && silent(34.99) && !silent(35.0));
        assert_eq!(e.imu_outage[1].until_s(), 35.0);
        assert!(!imu_silent(&[], 20.0));
    }

    #[test]
    fn bad_imu_outages_name_the_outage_the_key_and_what_is_allowed() {
        let cases = [
            (
                "at_s = 0.0\nduration_s = 1.0",
                "imu_outage[0].at_s",
                "allowed 0.1 to 40",
            ),
            (
                "at_s = 5.0\nduration_s = 0.0",
                "imu_outage[0].duration_s",
                "allowed 0.001 to 40",
            ),
            ("at_s = 5.0", "imu_outage[0]", "duration_s"),
            (
                "at_s = 5.0\nduration_s = 2.0\n[[imu_outage]]\nat_s = 6.0\nduration_s = 1.0",
                "imu_outage[1].at_s",
                "before the outage before it is over (7 s)",
            ),
        ];
        for (outage, key, allowed) in cases {
            let e = with(&format!("[[imu_outage]]\n{outage}\n")).unwrap_err();
            let s = e.to_string();
            assert!(s.starts_with(FILE), "{outage:?}: {s}");
            assert!(s.contains(allowed), "{outage:?} says {allowed}: {s}");
            if key != "imu_outage[0]" {
                assert_eq!(e.key(), Some(key), "{outage:?}: {s}");
            }
        }
    }

    #[test]
    fn target_changes_are_read_in_order() {
        let e = with(
            "[[target_change]]\nat_s = 20.0\nhidden_s = 2.0\n\
             [[target_change]]\nat_s = 22.0\ndistance_m = 0.5\nyaw_deg = -5.0\npitch_deg = 1.0\n",
        )
        .unwrap();
        let [hide, step] = &e.target_change[..] else {
            panic!("{e:?}")
        };
        assert_eq!(
            (hide.at_s, hide.hidden_s, hide.moves()),
            (20.0, Some(2.0), false)
        );
        assert_eq!(hide.visible_again_s(), 22.0);
        assert_eq!(
            (step.distance_m, step.yaw_deg, step.pitch_deg, step.hidden_s),
            (Some(0.5), Some(-5.0), Some(1.0), None)
        );
    }

    #[test]
    fn bad_target_changes_name_the_change_the_key_and_what_is_allowed() {
        let cases = [
            (
                "at_s = 50.0\nhidden_s = 1.0",
                "target_change[0].at_s",
                "allowed 0 to 40",
            ),
            (
                "at_s = 5.0\ndistance_m = 0.05",
                "target_change[0].distance_m",
                "allowed 0.1 to 100",
            ),
            (
                "at_s = 5.0\nyaw_deg = 90.0",
                "target_change[0].yaw_deg",
                "allowed -60 to 60",
            ),
            (
                "at_s = 5.0\npitch_deg = nan",
                "target_change[0].pitch_deg",
                "allowed -60 to 60",
            ),
            (
                "at_s = 5.0\nhidden_s = 0.0",
                "target_change[0].hidden_s",
                "allowed 0.001 to 40",
            ),
            (
                "at_s = 5.0",
                "target_change[0]",
                "at least one of distance_m, yaw_deg",
            ),
            (
                "at_s = 5.0\nhide_s = 1.0",
                "target_change[0].hide_s",
                "hidden_s",
            ),
            (
                "at_s = 5.0\nhidden_s = 2.0\n[[target_change]]\nat_s = 6.0\nyaw_deg = 5.0",
                "target_change[1].at_s",
                "before the change before it is over (7 s)",
            ),
        ];
        for (change, key, allowed) in cases {
            let e = with(&format!("[[target_change]]\n{change}\n")).unwrap_err();
            let s = e.to_string();
            assert!(s.starts_with(FILE), "{change:?}: {s}");
            assert_eq!(e.key(), Some(key), "{change:?}: {s}");
            assert!(s.contains(allowed), "{change:?} says {allowed}: {s}");
        }
    }
}
