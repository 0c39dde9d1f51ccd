//! bench.json: the configured run's figures at the top, every placement side by side, the best placement,
//! the targets, and the conditions of the run.

use crate::floors::FloorResult;
use crate::frames::FrameCase;
use crate::pipeline::{DeadlineMisses, ProcPlacement, Rss, SetPlacement, Stages, Window};
use crate::run::Runs;
use crate::stats::Percentiles;
use crate::targets::{self, Target, WIRE_TO_WIRE_P99_TARGET_US};
use gaze_bench::MotorBus;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// The pipeline in one placement, for comparison.
#[derive(Debug, Serialize)]
pub struct PlacementSummary {
    pub wire_to_wire_us: Percentiles,
    pub stages_us: Stages,
    pub control_cpu_percent: f64,
    pub deadline_misses: u64,
    pub restarts: u32,
    /// What the kernel held the CPUs' wake-up latency to, µs (0 = idle CPUs poll).
    pub cpu_wake_latency_us: Option<i32>,
    /// CPUs each process was allowed, and its policy.
    pub processes: BTreeMap<String, String>,
}

impl PlacementSummary {
    fn of(w: &Window) -> Self {
        Self {
            wire_to_wire_us: w.wire_to_wire_us,
            stages_us: w.stages_us.clone(),
            control_cpu_percent: w.control_cpu_percent,
            deadline_misses: w.deadline_misses.total,
            restarts: w.restarts,
            cpu_wake_latency_us: w.cpu_wake_latency_us,
            processes: w
                .placement
                .iter()
                .map(|(n, p)| (n.clone(), describe(p)))
                .collect(),
        }
    }
}

/// `cpus LIST POLICY[ PRIORITY]`: the priority only for a real-time policy.
fn describe(p: &ProcPlacement) -> String {
    let prio = if p.rt_priority > 0 {
        format!(" {}", p.rt_priority)
    } else {
        String::new()
    };
    format!("cpus {} {}{prio}", p.cpus_allowed, p.policy)
}

#[derive(Debug, Serialize)]
pub struct BenchJson {
    pub wire_to_wire_us: Percentiles,
    pub stages_us: Stages,
    pub ipc_floor_us: FloorResult,
    pub uds_floor_us: FloorResult,
    pub frame_transport: Vec<FrameCase>,
    pub cpu_percent: BTreeMap<String, f64>,
    /// imu + tracker + fusion + motor.
    pub control_cpu_percent: f64,
    pub rss_kib: BTreeMap<String, Rss>,
    pub motor_bus: MotorBus,
    pub deadline_misses: DeadlineMisses,
    pub placement: BTreeMap<String, ProcPlacement>,
    pub pipeline_by_placement: BTreeMap<&'static str, PlacementSummary>,
    /// The placement with the lowest wire-to-wire p50 among those that meet the p99 target (the p99 of a
    /// 30 s window moves by tens of µs from run to run on this machine; the p50 does not), or with the
    /// lowest p99 if none does.
    pub best_placement: &'static str,
    pub targets: BTreeMap<&'static str, Target>,
    pub conditions: Conditions,
}

/// What the run was asked to do, and on which CPUs.
#[derive(Debug, Serialize)]
pub struct Conditions {
    pub allowed_cpus: Vec<usize>,
    pub set: PathBuf,
    pub experiment: String,
    pub scheme: String,
    pub pipeline_seconds: f64,
    pub seconds_per_floor: f64,
    pub probe_rate_hz: f64,
    pub probe_bytes: usize,
    pub frames_per_case: u64,
    pub frame_rate_hz: f64,
}

impl BenchJson {
    pub fn new(runs: Runs, conditions: Conditions) -> Self {
        let configured = runs.configured;
        let mut by_placement: BTreeMap<&'static str, PlacementSummary> = runs
            .others
            .iter()
            .map(|(p, w)| (p.name(), PlacementSummary::of(w)))
            .collect();
        by_placement.insert(
            SetPlacement::Configured.name(),
            PlacementSummary::of(&configured),
        );
        let best_placement = best_placement(&by_placement);
        let targets = targets::check(
            &configured.wire_to_wire_us,
            configured.control_cpu_percent,
            &runs.ipc,
            &runs.frames,
        );
        Self {
            wire_to_wire_us: configured.wire_to_wire_us,
            stages_us: configured.stages_us,
            ipc_floor_us: runs.ipc,
            uds_floor_us: runs.uds,
            frame_transport: runs.frames,
            cpu_percent: configured.cpu_percent,
            control_cpu_percent: configured.control_cpu_percent,
            rss_kib: configured.rss_kib,
            motor_bus: configured.motor_bus,
            deadline_misses: configured.deadline_misses,
            placement: configured.placement,
            pipeline_by_placement: by_placement,
            best_placement,
            targets,
            conditions,
        }
    }
}

/// See `BenchJson::best_placement`. `by_placement` holds at least the configured run.
fn best_placement(by_placement: &BTreeMap<&'static str, PlacementSummary>) -> &'static str {
    let meets = |s: &PlacementSummary| s.wire_to_wire_us.p99 <= WIRE_TO_WIRE_P99_TARGET_US;
    by_placement
        .iter()
        .filter(|(_, s)| meets(s))
        .min_by(|a, b| a.1.wire_to_wire_us.p50.total_cmp(&b.1.wire_to_wire_us.p50))
        .or_else(|| {
            by_placement
                .iter()
                .min_by(|a, b| a.1.wire_to_wire_us.p99.total_cmp(&b.1.wire_to_wire_us.p99))
        })
        .map(|(n, _)| *n)
        .expect("the configured run is there")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{bench_json, window};

    fn summaries(w2w: &[(&'static str, f64, f64)]) -> BTreeMap<&'static str, PlacementSummary> {
        w2w.iter()
            .map(|&(n, p50, p99)| (n, PlacementSummary::of(&window(p50, p99))))
            .collect()
    }

    #[test]
    fn the_best_placement_is_the_fastest_p50_that_meets_the_p99_target() {
        let by = summaries(&[
            ("configured", 60.0, 150.0),
            ("one_cpu", 40.0, 200.0),
            ("split", 30.0, 201.0),
        ]);
        assert_eq!(
            best_placement(&by),
            "one_cpu",
            "split misses the p99 target"
        );
        let none_meets = summaries(&[
            ("configured", 60.0, 260.0),
            ("one_cpu", 40.0, 300.0),
            ("split", 30.0, 250.0),
        ]);
        assert_eq!(best_placement(&none_meets), "split", "then the lowest p99");
    }

    #[test]
    fn a_summary_names_each_process_cpus_and_policy() {
        let s = PlacementSummary::of(&window(60.0, 150.0));
        assert_eq!(s.processes["imu"], "cpus 1 fifo 30");
        assert_eq!(
            s.processes["motor"], "cpus 1 other",
            "no priority outside real time"
        );
        assert_eq!((s.deadline_misses, s.control_cpu_percent), (1, 3.5));
    }

    #[test]
    fn the_top_level_is_the_configured_run_and_every_placement_is_compared() {
        let j = bench_json();
        assert_eq!(j.wire_to_wire_us.p50, 60.0);
        assert_eq!(j.uds_floor_us.p50, 45.0);
        assert_eq!(
            j.pipeline_by_placement.keys().copied().collect::<Vec<_>>(),
            ["configured", "no_fifo", "one_cpu"]
        );
        assert_eq!(j.best_placement, "one_cpu");
        assert_eq!(j.targets["wire_to_wire_p50_over_ipc_floor_p50"].value, 2.0);
        assert_eq!(j.targets.len(), 6);
        let v = serde_json::to_value(&j).unwrap();
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "best_placement",
                "conditions",
                "control_cpu_percent",
                "cpu_percent",
                "deadline_misses",
                "frame_transport",
                "ipc_floor_us",
                "motor_bus",
                "pipeline_by_placement",
                "placement",
                "rss_kib",
                "stages_us",
                "targets",
                "uds_floor_us",
                "wire_to_wire_us"
            ],
            "bench.json's keys"
        );
        assert_eq!(v["conditions"]["probe_bytes"], 64);
    }
}
