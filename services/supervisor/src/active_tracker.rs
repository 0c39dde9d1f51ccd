//! The active tracker on `active_tracker`, the topic that only the supervisor publishes: its QoS allows one
//! publisher, and the supervisor takes it before it starts any process. Fusion takes observations only
//! from the tracker named there; a heartbeat, which any process can send under any name, names nothing.

use gaze_common::bus::{Bus, BusError, Pub};
use gaze_common::clock::now_ns;
use gaze_common::msg::ActiveTracker;
use gaze_common::topics::ACTIVE_TRACKER;

/// The supervisor's port for the active tracker.
pub struct ActiveTrackerOut {
    publisher: Pub<ActiveTracker>,
    seq: u64,
}

impl ActiveTrackerOut {
    /// Takes the topic's only publisher; fails if another process publishes it, or created it to allow more.
    pub fn open(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            publisher: bus.sole_publisher(&ACTIVE_TRACKER)?,
            seq: 0,
        })
    }

    /// Publishes `tracker_id`. Sent with every heartbeat of the supervisor, and at once when a swap
    /// commits: the topic's history gives a fusion that starts later the latest at once.
    pub fn publish(&mut self, tracker_id: u32) {
        self.seq += 1;
        let message = ActiveTracker {
            seq: self.seq,
            t_ns: now_ns(),
            tracker_id,
            _pad: 0,
        };
        if let Err(e) = self.publisher.send(message) {
            tracing::warn!("active tracker: {e}");
        }
    }
}
