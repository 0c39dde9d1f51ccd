//! gaze-recorder: records every service of an instance into an MCAP file, publishes live metrics in its
//! heartbeat, and turns a recording into `metrics.json` and PNG plots (`report`).

pub mod channel;
pub mod live;
pub mod queue;
pub mod recorder;
pub mod report;
pub mod summary;
pub mod writer;
