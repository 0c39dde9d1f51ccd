//! The performance targets (docs/performance.md), checked against what the configured run measured.

use crate::floors::FloorResult;
use crate::frames::FrameCase;
use crate::stats::Percentiles;
use gaze_bench::round;
use serde::Serialize;
use std::collections::BTreeMap;

/// The target bound on the wire-to-wire p99, µs (docs/performance.md).
pub const WIRE_TO_WIRE_P99_TARGET_US: f64 = 200.0;

/// A measured figure against its target.
#[derive(Debug, Serialize)]
pub struct Target {
    pub value: f64,
    pub target: f64,
    /// `le`: value ≤ target; `ge`: value ≥ target.
    pub sense: &'static str,
    pub met: bool,
}

impl Target {
    fn le(value: f64, target: f64) -> Self {
        Self {
            value: round(value, 3),
            target,
            sense: "le",
            met: value <= target,
        }
    }

    fn ge(value: f64, target: f64) -> Self {
        Self {
            value: round(value, 3),
            target,
            sense: "ge",
            met: value >= target,
        }
    }
}

/// Every target, by its key in bench.json. Frame transport is judged in the pipeline's placement, and only
/// for the sizes measured there with both one and three consumers.
pub fn check(
    wire_to_wire_us: &Percentiles,
    control_cpu_percent: f64,
    ipc: &FloorResult,
    frames: &[FrameCase],
) -> BTreeMap<&'static str, Target> {
    let mut t = BTreeMap::new();
    t.insert(
        "wire_to_wire_p50_over_ipc_floor_p50",
        Target::le(wire_to_wire_us.p50 / ipc.p50, 3.0),
    );
    t.insert(
        "wire_to_wire_p99_us",
        Target::le(wire_to_wire_us.p99, WIRE_TO_WIRE_P99_TARGET_US),
    );
    t.insert("control_cpu_percent", Target::le(control_cpu_percent, 10.0));
    let case = |width: u32, consumers: u32| {
        frames
            .iter()
            .find(|c| c.placement == "pipeline" && c.width == width && c.consumers == consumers)
    };
    for (width, ratio_key, publish_key, delivery_key) in [
        (
            320,
            "frames_320x240_3_consumers_uds_over_iceoryx2",
            "frames_320x240_iceoryx2_publish_3_over_1_consumer",
            "frames_320x240_iceoryx2_delivery_3_over_1_consumer",
        ),
        (
            1280,
            "frames_1280x720_3_consumers_uds_over_iceoryx2",
            "frames_1280x720_iceoryx2_publish_3_over_1_consumer",
            "frames_1280x720_iceoryx2_delivery_3_over_1_consumer",
        ),
    ] {
        if let (Some(one), Some(three)) = (case(width, 1), case(width, 3)) {
            t.insert(ratio_key, Target::ge(three.uds_over_iceoryx2_p50, 3.0));
            // "Flat in the number of consumers": three cost at most a quarter more than one (UDS, a write
            // and a read per consumer, grows about threefold). Judged on what the producer pays per frame,
            // and, stricter, on delivery to the last consumer (each consumer is still a wake-up).
            t.insert(
                publish_key,
                Target::le(
                    three.publish_us.iceoryx2.p50 / one.publish_us.iceoryx2.p50,
                    1.25,
                ),
            );
            t.insert(
                delivery_key,
                Target::le(three.iceoryx2_us.p50 / one.iceoryx2_us.p50, 1.25),
            );
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{floor, frame_case, pct};

    #[test]
    fn a_bound_is_met_at_equality_and_the_value_is_rounded() {
        let le = Target::le(3.0, 3.0);
        assert!(le.met && le.sense == "le");
        assert!(!Target::le(3.0004, 3.0).met);
        assert_eq!(Target::le(3.0004, 3.0).value, 3.0);
        let ge = Target::ge(2.9996, 3.0);
        assert!(!ge.met && ge.sense == "ge");
        assert_eq!(ge.value, 3.0, "rounded to 3 digits after the check");
        assert!(Target::ge(3.0, 3.0).met);
    }

    #[test]
    fn pipeline_targets_are_ratios_to_the_floor_and_bounds() {
        let t = check(&pct(60.0, 250.0), 9.5, &floor(30.0), &[]);
        assert_eq!(
            t.keys().copied().collect::<Vec<_>>(),
            [
                "control_cpu_percent",
                "wire_to_wire_p50_over_ipc_floor_p50",
                "wire_to_wire_p99_us"
            ]
        );
        let ratio = &t["wire_to_wire_p50_over_ipc_floor_p50"];
        assert_eq!((ratio.value, ratio.met), (2.0, true));
        let p99 = &t["wire_to_wire_p99_us"];
        assert_eq!((p99.value, p99.target, p99.met), (250.0, 200.0, false));
        assert!(t["control_cpu_percent"].met);
        assert!(!check(&pct(100.0, 150.0), 10.5, &floor(30.0), &[])["control_cpu_percent"].met);
        assert!(
            !check(&pct(100.0, 150.0), 9.0, &floor(30.0), &[])
                ["wire_to_wire_p50_over_ipc_floor_p50"]
                .met
        );
    }

    #[test]
    fn frame_targets_compare_three_consumers_to_one_in_the_pipeline_placement() {
        let frames = [
            frame_case("pipeline", 320, 1, 100.0, 50.0, 1.0),
            frame_case("pipeline", 320, 3, 150.0, 60.0, 2.5),
            // Only the unpinned placement has 1280×720 with both counts: not judged.
            frame_case("pipeline", 1280, 1, 900.0, 400.0, 4.0),
            frame_case("unpinned", 1280, 1, 900.0, 400.0, 4.0),
            frame_case("unpinned", 1280, 3, 900.0, 400.0, 4.0),
        ];
        let t = check(&pct(60.0, 150.0), 5.0, &floor(30.0), &frames);
        assert_eq!(t.len(), 6);
        assert!(!t.keys().any(|k| k.starts_with("frames_1280")));
        let ratio = &t["frames_320x240_3_consumers_uds_over_iceoryx2"];
        assert_eq!((ratio.value, ratio.sense, ratio.met), (2.5, "ge", false));
        let publish = &t["frames_320x240_iceoryx2_publish_3_over_1_consumer"];
        assert_eq!((publish.value, publish.met), (1.2, true));
        let delivery = &t["frames_320x240_iceoryx2_delivery_3_over_1_consumer"];
        assert_eq!((delivery.value, delivery.met), (1.5, false));
    }
}
