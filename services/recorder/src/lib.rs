//! gaze-recorder: records every service of an instance into an MCAP file, publishes live metrics in its
//! heartbeat, and turns the recordings of a run into `metrics.json` and PNG plots (`report`).

pub mod channel;
pub mod live;
pub mod loss;
pub mod queue;
pub mod read;
pub mod recorder;
pub mod report;
pub mod run_id;
pub mod summary;
pub mod writer;
