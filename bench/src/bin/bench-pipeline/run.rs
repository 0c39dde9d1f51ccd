//! The sequence of live runs: the configured placement first (its run also measures the transport floors
//! and frame transport under the running pipeline), then each other placement asked for, one live run each.

use crate::floors::{self, FloorPlacement, FloorResult};
use crate::frames::{self, FrameCase, FramePlacement};
use crate::pipeline::{self, LiveSpec, SetFile, SetPlacement, Window};
use crate::print;
use crate::report::Conditions;
use anyhow::Context;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Warm-up before a window: the fusion settles, the recorder opens its file.
const WARMUP: Duration = Duration::from_secs(3);
/// Margin on a live run's length past what it measures.
const MARGIN_S: f64 = 10.0;

/// What the live runs measured.
pub struct Runs {
    pub configured: Window,
    pub others: BTreeMap<SetPlacement, Window>,
    pub ipc: FloorResult,
    pub uds: FloorResult,
    pub frames: Vec<FrameCase>,
}

/// Runs the set in the configured placement and in each of `requested`, writing the placements' set files
/// and logs into `out`.
pub fn all(c: &Conditions, requested: &[SetPlacement], out: &Path) -> anyhow::Result<Runs> {
    let allowed = &c.allowed_cpus;
    let set = SetFile::load(&c.set)?;
    let motor_period_ms = {
        let cfg: gaze_motor::config::MotorConfig =
            gaze_common::config::load(Path::new("config/devices/motors.toml"))?;
        cfg.period_ns() as f64 / 1e6
    };
    let count = probes_per_floor(c.seconds_per_floor, c.probe_rate_hz);
    let frame_placements = [
        FramePlacement {
            name: "pipeline",
            producer: set.cpu_of("sim"),
            consumers: set.cpu_of("tracker"),
        },
        FramePlacement {
            name: "unpinned",
            producer: None,
            consumers: None,
        },
    ];
    let transport_s = transport_seconds(
        FloorPlacement::all(allowed, set.hot_path_cpus()).len(),
        count,
        c.probe_rate_hz,
        c.frames_per_case,
        c.frame_rate_hz,
    );
    let mut windows = BTreeMap::new();
    let mut transport = None;
    for p in order(requested) {
        if p == SetPlacement::Split && allowed.len() < 2 {
            println!(
                "pipeline {}: not measured (needs 2 CPUs; allowed {allowed:?})",
                p.name()
            );
            continue;
        }
        let with_transport = p == SetPlacement::Configured;
        let spec = LiveSpec {
            set: &set.write_variant(p, allowed, &out.join("sets"))?,
            experiment: &c.experiment,
            scheme: &c.scheme,
            duration_s: WARMUP.as_secs_f64()
                + c.pipeline_seconds
                + if with_transport { transport_s } else { 0.0 }
                + MARGIN_S,
            log: out.join(format!("live-{}.log", p.name())),
        };
        println!(
            "pipeline {}: starting the simulated set ({}, {})",
            p.name(),
            c.experiment,
            c.scheme
        );
        let (window, figures) = pipeline::during_live_run(&spec, |instance| {
            std::thread::sleep(WARMUP);
            let window = pipeline::measure_window(instance, c.pipeline_seconds, motor_period_ms)?;
            println!("{}", print::window_line(p, &window));
            let figures = if with_transport {
                println!("transport floors and frames under the running pipeline");
                Some((
                    floors::measure(allowed, set.hot_path_cpus(), c.probe_rate_hz, count)?,
                    frames::measure(
                        &frame_placements,
                        allowed,
                        c.frames_per_case,
                        c.frame_rate_hz,
                    )?,
                ))
            } else {
                None
            };
            Ok((window, figures))
        })
        .with_context(|| format!("placement {}", p.name()))?;
        if figures.is_some() {
            transport = figures;
        }
        windows.insert(p, window);
    }
    let ((ipc, uds), frames) = transport.context("the configured run measured no floors")?;
    let configured = windows
        .remove(&SetPlacement::Configured)
        .context("no configured run")?;
    Ok(Runs {
        configured,
        others: windows,
        ipc,
        uds,
        frames,
    })
}

/// The placements in the order they run: the configured one first, then the others as asked (a
/// placement repeated back to back runs once).
fn order(requested: &[SetPlacement]) -> Vec<SetPlacement> {
    let mut placements = vec![SetPlacement::Configured];
    placements.extend(requested.iter().filter(|p| **p != SetPlacement::Configured));
    placements.dedup();
    placements
}

/// Probes per floor measurement: `seconds` of them at `rate` Hz.
fn probes_per_floor(seconds: f64, rate: f64) -> u64 {
    (seconds * rate).ceil() as u64
}

/// How long the transport phase under the configured run is expected to take, s: both floors (each its
/// probes and the warm-up ones, plus 2 s to start and stop) in every floor placement, and 8 frame cases
/// (each its frames and the warm-up ones, plus 1.5 s).
fn transport_seconds(
    floor_placements: usize,
    count: u64,
    rate: f64,
    frames: u64,
    frame_rate: f64,
) -> f64 {
    floor_placements as f64 * 2.0 * ((count + floors::WARMUP) as f64 / rate + 2.0)
        + 8.0 * ((frames + floors::WARMUP) as f64 / frame_rate + 1.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use SetPlacement::*;

    #[test]
    fn the_configured_placement_runs_first_and_once() {
        assert_eq!(order(&[]), [Configured]);
        assert_eq!(
            order(&[Split, Configured, OneCpu]),
            [Configured, Split, OneCpu]
        );
        assert_eq!(order(&[Configured, Configured]), [Configured]);
        assert_eq!(
            order(&[NoFifo, NoFifo, IdleSleep]),
            [Configured, NoFifo, IdleSleep]
        );
    }

    #[test]
    fn a_floor_takes_its_seconds_at_the_probe_rate() {
        assert_eq!(probes_per_floor(10.0, 200.0), 2000);
        assert_eq!(
            probes_per_floor(0.01, 150.0),
            2,
            "rounded up: at least one probe"
        );
    }

    #[test]
    fn the_transport_phase_covers_every_floor_placement_and_frame_case() {
        // 4 floor placements × 2 transports × (2020 probes at 200 Hz + 2 s), 8 × (170 frames at 34 Hz + 1.5 s).
        let s = transport_seconds(4, 2000, 200.0, 150, 34.0);
        assert!((s - (8.0 * 12.1 + 8.0 * 6.5)).abs() < 1e-9, "{s}");
        assert!(transport_seconds(3, 2000, 200.0, 150, 34.0) < s);
    }
}
