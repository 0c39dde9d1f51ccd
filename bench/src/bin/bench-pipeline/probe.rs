//! The benchmark's own topics: hops of a raw relay, and acknowledgements from frame consumers. Never used by
//! the pipeline itself; a bench runs them in an instance of its own.

use gaze_common::topics::{Qos, SUBSCRIBERS, Topic};
use iceoryx2::prelude::*;

/// A 64-byte benchmark message, relayed hop by hop by `bench-pipeline`: the IPC floor under the pipeline.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("gaze.Probe.v1")]
#[repr(C)]
pub struct Probe {
    pub seq: u64,
    /// When the first hop sent it.
    pub t_ns: u64,
    /// Free for the benchmark: per-hop stamps, or a consumer's completion time.
    pub stamps_ns: [u64; 5],
    /// Which process sent it (a consumer index in acknowledgements).
    pub sender: u32,
    pub _pad: u32,
}
const _: () = assert!(std::mem::size_of::<Probe>() == 64);

const PROBE_QOS: Qos = Qos {
    history: 0,
    subscriber_buffer: 16,
    max_publishers: 4,
    max_subscribers: SUBSCRIBERS,
};

pub const PROBE: [Topic<Probe>; 3] = [
    Topic::new("probe/0", PROBE_QOS),
    Topic::new("probe/1", PROBE_QOS),
    Topic::new("probe/2", PROBE_QOS),
];
