//! gaze-eval: how a run is judged, whoever produced it. Stabilization metrics from sampled truth (`metrics`;
//! beyond the eyes' range, `range`), percentiles of latencies and timings (`percentiles`), and PNG plots (`plots`). Used by the lab's offline
//! and live runs, the recorder's reports, the benches and the soak; it starts no process and opens no port.

pub mod metrics;
pub mod percentiles;
pub mod plots;
pub mod range;
