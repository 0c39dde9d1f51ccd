//! `gaze-recorder report RUN.mcap… | RUN_DIR`: reads the recordings of a run back into time series
//! (`crate::read`) and writes `metrics.json` and the plots (`gaze_eval::plots::recording`).
//!
//! What is computed here is what the recordings alone say: rates, wire-to-wire latency, mode changes,
//! restarts, the gaze error series, what each file covers and what the recording lacks (`crate::loss`).
//! The stabilization figures (residual RMS, gain and phase, residual ratio) are defined once, in
//! `gaze_eval::metrics`, and computed by it on the recorded `truth` (the same code the offline experiments
//! use). A residual ratio needs the eyes-fixed run of the same stimulus: pass its residual RMS
//! (`StabilizationSpec::baseline_rms_deg`), else the ratio is `null`.

use crate::channel::Channel;
use crate::loss::ChannelLoss;
use crate::read::{self, ChannelStats, ReadError};
use gaze_common::msg::{Truth, motor_outcome};
use gaze_eval::metrics::{MetricsSpec, compute};
use gaze_eval::percentiles::Percentiles;
use gaze_eval::plots::{
    self, PlotError, recording::Mark, recording::Timeline, recording::TruthRow,
};
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{paths}: the recording has no messages")]
    Empty { paths: String },
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModeChange {
    pub t_s: f64,
    pub from: Option<String>,
    pub to: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Restart {
    pub t_s: f64,
    pub name: String,
    pub old_pid: u64,
    pub new_pid: u64,
}

/// One file of the run: what it covers and what it says it lacks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileMetrics {
    pub path: String,
    pub run: Option<String>,
    /// Its first and last message's log time (CLOCK_MONOTONIC ns, as `t_ns` on the bus).
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    pub messages: u64,
    /// The recorder finished it; otherwise it was cut (a kill) and read up to its last complete chunk.
    pub finished: bool,
    pub cut: Option<String>,
    /// Its last loss record; null in a file that has none (cut before its first flush, or older).
    pub loss: Option<BTreeMap<String, ChannelLoss>>,
}

impl FileMetrics {
    fn of(f: &read::FileContents) -> Self {
        let span = f.span_ns();
        FileMetrics {
            path: f.path.display().to_string(),
            run: f.run.clone(),
            first_ns: span.map(|s| s.0),
            last_ns: span.map(|s| s.1),
            messages: f.channels.values().map(|c| c.count).sum(),
            finished: f.finished,
            cut: f.cut.clone(),
            loss: f.loss.clone(),
        }
    }
}

/// The recordings of a run, read back.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub t0_ns: u64,
    pub end_ns: u64,
    pub channels: BTreeMap<String, ChannelStats>,
    /// Each `truth` message as the plots read it, timed from the first message of the recording.
    pub truth: Vec<TruthRow>,
    /// The same samples as on the bus, for `gaze_eval::metrics`.
    pub truth_msgs: Vec<Truth>,
    /// Wire-to-wire latency of each executed command, µs, with its time.
    pub latency_us: Vec<(f64, f64)>,
    pub motor_outcomes: BTreeMap<&'static str, u64>,
    pub mode_changes: Vec<ModeChange>,
    pub restarts: Vec<Restart>,
    /// The files, in the order they were recorded.
    pub files: Vec<FileMetrics>,
    /// Recordings of other runs in a directory given.
    pub skipped: Vec<PathBuf>,
    /// What the recording lacks, by topic, summed over the files' last loss records; `None` when no
    /// file has one.
    pub loss: Option<BTreeMap<String, ChannelLoss>>,
}

impl Recording {
    /// Reads the recordings of one run (`read::read_run`).
    pub fn read(paths: &[PathBuf]) -> Result<Self, ReportError> {
        let run = read::read_run(paths)?;
        let mut rec = Recording {
            files: run.files.iter().map(FileMetrics::of).collect(),
            skipped: run.skipped,
            ..Default::default()
        };
        let mut messages = Vec::new();
        for f in run.files {
            for (topic, s) in &f.channels {
                rec.channels.entry(topic.clone()).or_default().merge(s);
            }
            if let Some(l) = &f.loss {
                let sum = rec.loss.get_or_insert_with(BTreeMap::new);
                for (topic, c) in l {
                    sum.entry(topic.clone()).or_default().add(*c);
                }
            }
            messages.extend(f.messages);
        }
        let t0 = rec.channels.values().map(|s| s.first_ns).min();
        let Some(t0) = t0 else {
            let paths = paths.iter().map(|p| p.display().to_string());
            return Err(ReportError::Empty {
                paths: paths.collect::<Vec<_>>().join(", "),
            });
        };
        rec.t0_ns = t0;
        rec.end_ns = rec.channels.values().map(|s| s.last_ns).max().unwrap_or(t0);
        messages.sort_by_key(|m| m.log_ns);
        let mut last_pid: BTreeMap<String, u64> = BTreeMap::new();
        let mut mode: Option<String> = None;
        for read::Message {
            log_ns,
            channel,
            json: v,
        } in &messages
        {
            let t_s = (*log_ns as f64 - t0 as f64) / 1e9;
            match channel {
                Channel::Truth => {
                    let m = truth_from_json(v);
                    rec.truth.push(TruthRow::of(t_s, &m));
                    rec.truth_msgs.push(m);
                }
                Channel::MotorState => {
                    let outcome = v["outcome"].as_u64().unwrap_or(u64::MAX);
                    *rec.motor_outcomes.entry(outcome_name(outcome)).or_default() += 1;
                    if outcome == motor_outcome::EXECUTED as u64
                        && let Some(us) = v["wire_to_wire_us"].as_f64()
                    {
                        rec.latency_us.push((t_s, us));
                    }
                }
                Channel::EyeCommand => {
                    let name = v["mode_name"].as_str().unwrap_or("unknown").to_string();
                    if mode.as_deref() != Some(name.as_str()) {
                        rec.mode_changes.push(ModeChange {
                            t_s,
                            from: mode.replace(name.clone()),
                            to: name,
                        });
                    }
                }
                Channel::Health => {
                    let name = v["name"].as_str().unwrap_or("").to_string();
                    let pid = v["pid"].as_u64().unwrap_or(0);
                    match last_pid.insert(name.clone(), pid) {
                        Some(old) if old != pid => rec.restarts.push(Restart {
                            t_s,
                            name,
                            old_pid: old,
                            new_pid: pid,
                        }),
                        _ => {}
                    }
                }
                _ => {}
            }
        }
        Ok(rec)
    }

    pub fn duration_s(&self) -> f64 {
        (self.end_ns - self.t0_ns) as f64 / 1e9
    }

    /// What the plots draw of this recording.
    pub fn timeline(&self) -> Timeline<'_> {
        Timeline {
            duration_s: self.duration_s(),
            truth: &self.truth,
            mode_changes: self
                .mode_changes
                .iter()
                .map(|c| Mark {
                    t_s: c.t_s,
                    label: c.to.clone(),
                })
                .collect(),
            restarts: self
                .restarts
                .iter()
                .map(|r| Mark {
                    t_s: r.t_s,
                    label: r.name.clone(),
                })
                .collect(),
            latency_us: self.latencies_us(),
        }
    }

    /// The wire-to-wire latencies alone, µs.
    pub fn latencies_us(&self) -> Vec<f64> {
        self.latency_us.iter().map(|&(_, us)| us).collect()
    }
}

fn outcome_name(outcome: u64) -> &'static str {
    match outcome as u32 {
        motor_outcome::EXECUTED => "executed",
        motor_outcome::STALE_HELD => "stale_held",
        motor_outcome::INVALID_HELD => "invalid_held",
        motor_outcome::NECK => "neck",
        _ => "unknown",
    }
}

/// A JSON array of numbers; `null` (a non-finite value on the bus) reads as NaN.
fn floats<const N: usize>(v: &Value) -> [f64; N] {
    std::array::from_fn(|i| v[i].as_f64().unwrap_or(f64::NAN))
}

/// A per-eye pair of number arrays.
fn pair<const N: usize>(v: &Value) -> [[f64; N]; 2] {
    [floats(&v[0]), floats(&v[1])]
}

/// The inverse of `Record::Truth(..).to_json()`.
fn truth_from_json(v: &Value) -> Truth {
    Truth {
        seq: v["seq"].as_u64().unwrap_or(0),
        t_ns: v["t_ns"].as_u64().unwrap_or(0),
        sim_time_s: v["sim_time_s"].as_f64().unwrap_or(f64::NAN),
        head_quat: floats(&v["head_quat"]),
        head_pos: floats(&v["head_pos"]),
        head_rpy: floats(&v["head_rpy"]),
        eye_quat: pair(&v["eye_quat"]),
        eye_in_head: pair(&v["eye_in_head"]),
        target_pos: floats(&v["target_pos"]),
        gaze_error: floats(&v["gaze_error"]),
        gaze_error_ypr: pair(&v["gaze_error_ypr"]),
        retinal_slip_px_s: floats(&v["retinal_slip_px_s"]),
    }
}

/// What the stabilization figures are computed over (the experiment's stimulus, which the recording does
/// not know).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilizationSpec {
    /// Samples before this simulated time are the transient and not counted.
    pub steady_from_s: f64,
    /// Stimulus frequency for gain and phase; `None` skips them.
    pub freq_hz: Option<f64>,
    /// Stimulated eye joint, in the default (Zyx) gimbal order: 0 yaw, 1 pitch, 2 roll.
    pub axis: usize,
    /// Residual RMS of the eyes-fixed run of the same stimulus, for the residual ratio.
    pub baseline_rms_deg: Option<f64>,
    /// The cameras' focal length, px per radian at the image centre (config/tracker.toml `fx`), for the
    /// retinal slip in °/s; without it only px/s.
    pub focal_px: Option<f64>,
}

impl Default for StabilizationSpec {
    fn default() -> Self {
        Self {
            steady_from_s: 0.0,
            freq_hz: None,
            axis: 2,
            baseline_rms_deg: None,
            focal_px: None,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ErrorMetrics {
    pub rms: f64,
    pub mean: f64,
    pub max: f64,
    pub samples: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelMetrics {
    pub count: u64,
    pub rate_hz: f64,
}

/// `metrics.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    /// The run's files, in the order they were recorded: what each covers, whether it was cut.
    pub files: Vec<FileMetrics>,
    /// Recordings of other runs in a directory given, left out.
    pub skipped: Vec<String>,
    pub duration_s: f64,
    pub channels: BTreeMap<String, ChannelMetrics>,
    pub wire_to_wire_us: Option<Percentiles>,
    pub motor_outcomes: BTreeMap<&'static str, u64>,
    pub mode_changes: Vec<ModeChange>,
    pub time_in_mode_s: BTreeMap<String, f64>,
    pub restarts: Vec<Restart>,
    pub gaze_error_deg: Option<BTreeMap<&'static str, ErrorMetrics>>,
    /// What the recording lacks per topic (`crate::loss`), over every file; null when no file says.
    pub loss: Option<BTreeMap<String, ChannelLoss>>,
    /// The same, every topic together.
    pub loss_total: Option<ChannelLoss>,
    /// `gaze_eval::metrics` on the recorded truth; null without truth (a run on the robot).
    pub stabilization: Option<Value>,
    pub plots: Vec<String>,
}

impl Metrics {
    pub fn of(rec: &Recording, spec: &StabilizationSpec) -> Metrics {
        let channels = rec
            .channels
            .iter()
            .map(|(topic, s)| {
                let span = (s.last_ns - s.first_ns) as f64 / 1e9;
                // n messages span n−1 periods.
                let rate_hz = if s.count > 1 && span > 0.0 {
                    (s.count - 1) as f64 / span
                } else {
                    0.0
                };
                (
                    topic.clone(),
                    ChannelMetrics {
                        count: s.count,
                        rate_hz,
                    },
                )
            })
            .collect();
        Metrics {
            files: rec.files.clone(),
            skipped: rec
                .skipped
                .iter()
                .map(|p| p.display().to_string())
                .collect(),
            duration_s: rec.duration_s(),
            channels,
            wire_to_wire_us: Percentiles::of(&rec.latencies_us()),
            motor_outcomes: rec.motor_outcomes.clone(),
            mode_changes: rec.mode_changes.clone(),
            time_in_mode_s: time_in_mode(rec),
            restarts: rec.restarts.clone(),
            gaze_error_deg: gaze_error_metrics(&rec.truth),
            loss: rec.loss.clone(),
            loss_total: rec.loss.as_ref().map(|l| {
                let mut t = ChannelLoss::default();
                l.values().for_each(|c| t.add(*c));
                t
            }),
            stabilization: stabilization(rec, spec),
            plots: Vec::new(),
        }
    }
}

fn stabilization(rec: &Recording, spec: &StabilizationSpec) -> Option<Value> {
    if rec.truth_msgs.is_empty() {
        return None;
    }
    let mut metrics_spec = MetricsSpec::new(spec.steady_from_s, spec.freq_hz, spec.axis);
    metrics_spec.focal_px = spec.focal_px;
    let m = compute(&rec.truth_msgs, &metrics_spec);
    let mut v = match spec.baseline_rms_deg {
        Some(off) => serde_json::to_value(m.with_baseline(off)),
        None => serde_json::to_value(m),
    }
    .ok()?;
    if spec.baseline_rms_deg.is_none() {
        // Without the eyes-fixed run there is no ratio (compute's placeholder is 1).
        v["residual_ratio"] = Value::Null;
    }
    Some(v)
}

fn gaze_error_metrics(truth: &[TruthRow]) -> Option<BTreeMap<&'static str, ErrorMetrics>> {
    if truth.is_empty() {
        return None;
    }
    let per_eye = |i: usize| {
        let v: Vec<f64> = truth
            .iter()
            .map(|r| r.gaze_error_deg[i])
            .filter(|x| x.is_finite())
            .collect();
        let n = v.len().max(1) as f64;
        ErrorMetrics {
            rms: (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
            mean: v.iter().sum::<f64>() / n,
            max: v.iter().copied().fold(0.0, f64::max),
            samples: v.len(),
        }
    };
    Some(BTreeMap::from([
        ("left", per_eye(0)),
        ("right", per_eye(1)),
    ]))
}

/// Seconds spent in each mode, from each change to the next (the last one to the end of the recording).
fn time_in_mode(rec: &Recording) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let end = rec.duration_s();
    for (i, c) in rec.mode_changes.iter().enumerate() {
        let until = rec.mode_changes.get(i + 1).map_or(end, |n| n.t_s);
        *out.entry(c.to.clone()).or_insert(0.0) += until - c.t_s;
    }
    out
}

/// Reads the recordings of a run (`Recording::read`), writes `out/metrics.json` and the plots; returns the
/// metrics.
pub fn write_report(
    recordings: &[PathBuf],
    out: &Path,
    spec: &StabilizationSpec,
) -> Result<Metrics, ReportError> {
    let rec = Recording::read(recordings)?;
    std::fs::create_dir_all(out).map_err(|source| ReportError::Io {
        path: out.display().to_string(),
        source,
    })?;
    let mut metrics = Metrics::of(&rec, spec);
    metrics.plots = plots::recording::all(&rec.timeline(), out)?;
    let path = out.join("metrics.json");
    std::fs::write(&path, serde_json::to_string_pretty(&metrics)? + "\n").map_err(|source| {
        ReportError::Io {
            path: path.display().to_string(),
            source,
        }
    })?;
    Ok(metrics)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn eye_in_head_is_relative_to_the_head() {
        // Head rolled 10° about x; eye counter-rolled to level in space: eye-in-head −10°, in space 0°.
        let q = |a: f64| json!([(a / 2.0).cos(), (a / 2.0).sin(), 0.0, 0.0]);
        let r = 10f64.to_radians();
        let v = json!({"head_quat": q(r), "eye_quat": [q(0.0), q(r)], "gaze_error": [0.01, null]});
        let m = truth_from_json(&v);
        let row = TruthRow::of(1.0, &m);
        assert!((row.head[0] - 10.0).abs() < 1e-9);
        assert!((row.eye_in_head[0][0] + 10.0).abs() < 1e-9);
        assert!(row.eye_in_space[0][0].abs() < 1e-9);
        assert!(row.eye_in_head[1][0].abs() < 1e-9);
        assert!((row.gaze_error_deg[0] - 0.01f64.to_degrees()).abs() < 1e-12);
        assert!(row.gaze_error_deg[1].is_nan(), "null reads as NaN");
    }

    #[test]
    fn truth_survives_the_json_round_trip() {
        let t = Truth {
            seq: 9,
            t_ns: 77,
            sim_time_s: 1.5,
            eye_in_head: [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]],
            gaze_error_ypr: [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
            retinal_slip_px_s: [7.0, 8.0],
            head_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        let back = truth_from_json(&crate::channel::Record::Truth(t).to_json().unwrap());
        assert_eq!(back, t);
    }

    #[test]
    fn gaze_error_statistics_skip_non_finite_samples() {
        let row = |e: f64| TruthRow {
            t_s: 0.0,
            head: [0.0; 3],
            eye_in_head: [[0.0; 3]; 2],
            eye_in_space: [[0.0; 3]; 2],
            gaze_error_deg: [e, 1.0],
        };
        let m = gaze_error_metrics(&[row(3.0), row(f64::NAN), row(4.0)]).unwrap();
        assert_eq!(m["left"].samples, 2);
        assert!((m["left"].rms - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(m["left"].max, 4.0);
        assert_eq!(m["right"].samples, 3);
    }

    #[test]
    fn time_in_mode_runs_to_the_end() {
        let rec = Recording {
            t0_ns: 0,
            end_ns: 10_000_000_000,
            mode_changes: vec![
                ModeChange {
                    t_s: 0.0,
                    from: None,
                    to: "full".into(),
                },
                ModeChange {
                    t_s: 4.0,
                    from: Some("full".into()),
                    to: "vor-only".into(),
                },
                ModeChange {
                    t_s: 6.0,
                    from: Some("vor-only".into()),
                    to: "full".into(),
                },
            ],
            ..Default::default()
        };
        let t = time_in_mode(&rec);
        assert_eq!(t["full"], 8.0);
        assert_eq!(t["vor-only"], 2.0);
    }
}
