//! What a recording lacks, per channel: messages skipped in their publisher's `seq` (overwritten in the
//! recorder's subscriber buffer before it read them, or never published), and records the writer could
//! not take (`DropQueue`).
//!
//! The receiving thread counts both into `LossCounters`; the writer thread writes a snapshot into the file
//! as an MCAP metadata record (`METADATA_NAME`) at every flush where it changed and at the end, so a file
//! cut short by kill -9 still holds the counts of its last flush. The report sums the last snapshot of each
//! file of a run.

use crate::channel::Channel;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};

/// The MCAP metadata record that holds a `LossSnapshot`.
pub const METADATA_NAME: &str = "gaze.loss";
const SEQ_GAPS: &str = "seq_gaps";
const QUEUE_DROPPED: &str = "queue_dropped";

/// How many publishers of one channel are followed at once: more than any topic allows (`health`: 24).
const MAX_STREAMS: usize = 32;

/// What one channel lacks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ChannelLoss {
    pub seq_gaps: u64,
    pub queue_dropped: u64,
}

impl ChannelLoss {
    pub fn add(&mut self, other: ChannelLoss) {
        self.seq_gaps += other.seq_gaps;
        self.queue_dropped += other.queue_dropped;
    }
}

/// Follows the `seq` of every publisher of every channel and says how many messages each new one skips.
///
/// A publisher is told apart by `stream` (`Record::stream`: the pid for heartbeats, the tracker id for
/// observations, one stream elsewhere). A `seq` that goes back or repeats is a restarted publisher: it
/// starts the stream afresh and counts nothing. The first message of a stream counts nothing either (what
/// came before the recorder subscribed is not the recording's loss).
#[derive(Debug)]
pub struct SeqGaps {
    /// Per channel: (stream, last seq, when last seen), up to `MAX_STREAMS`.
    last: [Vec<(u64, u64, u64)>; Channel::ALL.len()],
    /// A logical clock for evicting the stream not seen for longest.
    tick: u64,
}

impl Default for SeqGaps {
    fn default() -> Self {
        Self::new()
    }
}

impl SeqGaps {
    pub fn new() -> Self {
        Self {
            last: std::array::from_fn(|_| Vec::with_capacity(MAX_STREAMS)),
            tick: 0,
        }
    }

    /// Takes message `seq` of `stream` on `channel`; returns how many messages before it were skipped.
    pub fn observe(&mut self, channel: Channel, stream: u64, seq: u64) -> u64 {
        self.tick += 1;
        let streams = &mut self.last[channel.index()];
        if let Some(entry) = streams.iter_mut().find(|e| e.0 == stream) {
            let skipped = seq.saturating_sub(entry.1).saturating_sub(1);
            *entry = (stream, seq, self.tick);
            return skipped;
        }
        if streams.len() == MAX_STREAMS {
            let oldest = (0..streams.len())
                .min_by_key(|&i| streams[i].2)
                .expect("a full list is not empty");
            streams.swap_remove(oldest);
        }
        streams.push((stream, seq, self.tick));
        0
    }
}

/// The loss counts, shared between the receiving thread (which adds) and the writer thread (which records).
#[derive(Debug)]
pub struct LossCounters {
    seq_gaps: [AtomicU64; Channel::ALL.len()],
    queue_dropped: [AtomicU64; Channel::ALL.len()],
}

impl Default for LossCounters {
    fn default() -> Self {
        Self::new()
    }
}

impl LossCounters {
    pub fn new() -> Self {
        Self {
            seq_gaps: std::array::from_fn(|_| AtomicU64::new(0)),
            queue_dropped: std::array::from_fn(|_| AtomicU64::new(0)),
        }
    }

    pub fn add_gaps(&self, channel: Channel, n: u64) {
        if n > 0 {
            self.seq_gaps[channel.index()].fetch_add(n, Ordering::SeqCst);
        }
    }

    pub fn add_dropped(&self, channel: Channel) {
        self.queue_dropped[channel.index()].fetch_add(1, Ordering::SeqCst);
    }

    pub fn snapshot(&self) -> LossSnapshot {
        LossSnapshot(std::array::from_fn(|i| ChannelLoss {
            seq_gaps: self.seq_gaps[i].load(Ordering::SeqCst),
            queue_dropped: self.queue_dropped[i].load(Ordering::SeqCst),
        }))
    }
}

/// The counts at one moment, per channel in `Channel::ALL` order.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LossSnapshot(pub [ChannelLoss; Channel::ALL.len()]);

impl LossSnapshot {
    pub fn total(&self) -> ChannelLoss {
        let mut t = ChannelLoss::default();
        for c in &self.0 {
            t.add(*c);
        }
        t
    }

    /// The metadata record's map: `<topic>/seq_gaps` and `<topic>/queue_dropped` for every channel.
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        Channel::ALL
            .iter()
            .flat_map(|&c| {
                let l = self.0[c.index()];
                [
                    (format!("{}/{SEQ_GAPS}", c.topic()), l.seq_gaps.to_string()),
                    (
                        format!("{}/{QUEUE_DROPPED}", c.topic()),
                        l.queue_dropped.to_string(),
                    ),
                ]
            })
            .collect()
    }
}

/// A loss metadata map read back, by topic (any topic: the file may come from another version).
pub fn from_metadata(
    map: &BTreeMap<String, String>,
) -> Result<BTreeMap<String, ChannelLoss>, String> {
    let mut out: BTreeMap<String, ChannelLoss> = BTreeMap::new();
    for (key, value) in map {
        let (topic, what) = key
            .rsplit_once('/')
            .ok_or_else(|| format!("{METADATA_NAME}: key {key:?} is not <topic>/<count>"))?;
        let n: u64 = value.parse().map_err(|_| {
            format!("{METADATA_NAME}: {key} = {value:?} is not a non-negative integer")
        })?;
        let entry = out.entry(topic.to_string()).or_default();
        match what {
            SEQ_GAPS => entry.seq_gaps = n,
            QUEUE_DROPPED => entry.queue_dropped = n,
            _ => {
                return Err(format!(
                    "{METADATA_NAME}: key {key:?}: the count must be {SEQ_GAPS} or {QUEUE_DROPPED}"
                ));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skipped_seqs_are_counted_per_publisher() {
        let mut g = SeqGaps::new();
        assert_eq!(
            g.observe(Channel::Imu, 0, 5),
            0,
            "the first message of a stream"
        );
        assert_eq!(g.observe(Channel::Imu, 0, 6), 0);
        assert_eq!(g.observe(Channel::Imu, 0, 10), 3);
        // Two heartbeating processes interleave without gaps of their own.
        assert_eq!(g.observe(Channel::Health, 100, 1), 0);
        assert_eq!(g.observe(Channel::Health, 200, 7), 0);
        assert_eq!(g.observe(Channel::Health, 100, 2), 0);
        assert_eq!(g.observe(Channel::Health, 200, 9), 1);
        // A restarted publisher starts over: neither the step back nor a repeat is a loss.
        assert_eq!(g.observe(Channel::Imu, 0, 1), 0);
        assert_eq!(g.observe(Channel::Imu, 0, 1), 0);
        assert_eq!(g.observe(Channel::Imu, 0, 2), 0);
        // Channels are apart.
        assert_eq!(g.observe(Channel::Truth, 0, 100), 0);
    }

    #[test]
    fn the_stream_not_seen_for_longest_is_forgotten_first() {
        let mut g = SeqGaps::new();
        for pid in 0..MAX_STREAMS as u64 {
            g.observe(Channel::Health, pid, 1);
        }
        g.observe(Channel::Health, 0, 2); // pid 0 is recent again; pid 1 is now the oldest
        g.observe(Channel::Health, 999, 1); // evicts pid 1
        assert_eq!(g.observe(Channel::Health, 0, 4), 1, "pid 0 still followed");
        assert_eq!(g.observe(Channel::Health, 1, 9), 0, "pid 1 starts afresh");
    }

    #[test]
    fn a_snapshot_survives_its_metadata_form() {
        let c = LossCounters::new();
        c.add_gaps(Channel::Imu, 28);
        c.add_gaps(Channel::CameraLeft, 1);
        c.add_dropped(Channel::CameraLeft);
        c.add_dropped(Channel::CameraLeft);
        let s = c.snapshot();
        assert_eq!(
            s.total(),
            ChannelLoss {
                seq_gaps: 29,
                queue_dropped: 2
            }
        );
        let back = from_metadata(&s.to_metadata()).unwrap();
        assert_eq!(back.len(), Channel::ALL.len(), "every channel, zeros too");
        assert_eq!(back["/imu"].seq_gaps, 28);
        assert_eq!(
            back["/camera/left"],
            ChannelLoss {
                seq_gaps: 1,
                queue_dropped: 2
            }
        );
        assert_eq!(back["/truth"], ChannelLoss::default());
    }

    #[test]
    fn bad_metadata_is_refused_naming_the_key() {
        let m = |k: &str, v: &str| BTreeMap::from([(k.to_string(), v.to_string())]);
        let e = from_metadata(&m("/imu/seq_gaps", "-1")).unwrap_err();
        assert!(
            e.contains("/imu/seq_gaps") && e.contains("non-negative"),
            "{e}"
        );
        let e = from_metadata(&m("/imu/lost", "1")).unwrap_err();
        assert!(e.contains("/imu/lost") && e.contains("seq_gaps"), "{e}");
        assert!(from_metadata(&m("imu", "1")).is_err());
    }
}
