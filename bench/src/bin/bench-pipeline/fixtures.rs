//! Measured figures made up for the unit tests of the report and the targets.

use crate::floors::FloorResult;
use crate::frames::{FrameCase, Publish};
use crate::pipeline::{DeadlineMisses, ProcPlacement, Rss, SetPlacement, Stages, Window};
use crate::report::{BenchJson, Conditions};
use crate::run::Runs;
use crate::stats::{HopCase, Percentiles};
use gaze_bench::MotorBus;

pub fn pct(p50: f64, p99: f64) -> Percentiles {
    Percentiles {
        p50,
        p90: p50,
        p99,
        p999: p99,
        max: p99,
        mean: p50,
        count: 100,
    }
}

/// A floor measured in the pipeline's placement only, p50 `p50`, its hops half each.
pub fn floor(p50: f64) -> FloorResult {
    let hop = pct(p50 / 2.0, p50);
    FloorResult {
        p50,
        p99: 2.0 * p50,
        placement: "pipeline",
        by_placement: [(
            "pipeline",
            HopCase {
                total: pct(p50, 2.0 * p50),
                hops_us: [hop, hop],
            },
        )]
        .into(),
    }
}

/// A frame case with the delivery p50 and the producer's publish p50 over iceoryx2, and the UDS ratio.
pub fn frame_case(
    placement: &'static str,
    width: u32,
    consumers: u32,
    iceoryx2_p50: f64,
    publish_p50: f64,
    uds_over_iceoryx2_p50: f64,
) -> FrameCase {
    FrameCase {
        width,
        height: width * 3 / 4,
        bytes: (width * width * 3 / 4 * 2) as usize,
        consumers,
        placement,
        iceoryx2_us: pct(iceoryx2_p50, 2.0 * iceoryx2_p50),
        uds_us: pct(
            uds_over_iceoryx2_p50 * iceoryx2_p50,
            2.0 * uds_over_iceoryx2_p50 * iceoryx2_p50,
        ),
        uds_over_iceoryx2_p50,
        publish_us: Publish {
            iceoryx2: pct(publish_p50, 2.0 * publish_p50),
            uds: pct(3.0 * publish_p50, 6.0 * publish_p50),
        },
    }
}

/// A window with these wire-to-wire percentiles, the hot path on CPU 1 at FIFO priority.
pub fn window(p50: f64, p99: f64) -> Window {
    let proc = |pid, policy, rt_priority| ProcPlacement {
        pid,
        cpus_allowed: "1".into(),
        ran_on: [1].into(),
        policy,
        rt_priority,
    };
    Window {
        seconds: 30.0,
        wire_to_wire_us: pct(p50, p99),
        stages_us: Stages {
            imu_to_command: pct(p50 / 2.0, p99 / 2.0),
            command_to_wire: pct(p50 / 2.0, p99 / 2.0),
        },
        cpu_percent: [("imu".to_string(), 1.5), ("motor".to_string(), 2.0)].into(),
        control_cpu_percent: 3.5,
        rss_kib: [(
            "imu".to_string(),
            Rss {
                start_kib: 1000,
                end_kib: 1100,
            },
        )]
        .into(),
        motor_bus: MotorBus {
            bytes_per_cycle: 120.0,
            wire_ms_per_cycle: 10.0,
            utilization: 0.6,
            cycles: 1800,
        },
        deadline_misses: DeadlineMisses {
            total: 1,
            motor: 1,
            fusion_imu: 0,
            fusion_vision: 0,
        },
        placement: [
            ("imu".to_string(), proc(11, "fifo", 30)),
            ("motor".to_string(), proc(12, "other", 0)),
        ]
        .into(),
        restarts: 0,
        cpu_wake_latency_us: Some(0),
    }
}

/// bench.json of a configured run and two other placements, one of which misses the p99 target.
pub fn bench_json() -> BenchJson {
    let runs = Runs {
        configured: window(60.0, 150.0),
        others: [
            (SetPlacement::OneCpu, window(40.0, 180.0)),
            (SetPlacement::NoFifo, window(50.0, 400.0)),
        ]
        .into(),
        ipc: floor(30.0),
        uds: floor(45.0),
        frames: vec![
            frame_case("pipeline", 320, 1, 100.0, 50.0, 4.0),
            frame_case("pipeline", 320, 3, 110.0, 55.0, 4.0),
        ],
    };
    let conditions = Conditions {
        allowed_cpus: vec![0, 1],
        set: "config/sim.toml".into(),
        experiment: "avor-roll".into(),
        scheme: "best".into(),
        pipeline_seconds: 30.0,
        seconds_per_floor: 10.0,
        probe_rate_hz: 200.0,
        probe_bytes: 64,
        frames_per_case: 150,
        frame_rate_hz: 30.0,
    };
    BenchJson::new(runs, conditions)
}
