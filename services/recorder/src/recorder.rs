//! The live recorder: one more subscriber of every service, draining them all every `POLL_PERIOD`.
//!
//! Its subscribers have no listeners: a publisher pays a syscall per listener it notifies, and the recorder
//! must cost the control path nothing. `POLL_PERIOD` is well inside the shortest span the subscriber
//! buffers hold (2 frames at 30 fps, 8 commands at 120 Hz: 66 ms).
//!
//! The receiving thread copies each sample out of shared memory, counts it, follows its publisher's `seq`
//! (a skipped one is a loss: `crate::loss`), and hands it to the writer thread through a `DropQueue`.
//! Camera frames are recorded at a reduced rate (they are 150 kB–1.8 MB each); the others are recorded in
//! full. The writer thread also writes what the live view shows of each record (`gaze_present`), so the
//! receiving thread does no more work for it. The writer flushes and syncs as `Durability` says, so a kill -9 loses at most the last
//! `flush_every`. SIGTERM/SIGINT end the WaitSet; the queue is then closed and the writer finishes the MCAP
//! file (summary and index) before the process exits. Each start writes a new file (`create_recording`).

use crate::channel::{Channel, Record};
use crate::live::{LIVE_COUNTERS, LiveStats};
use crate::loss::{ChannelLoss, SeqGaps};
use crate::queue::{DropQueue, drop_queue};
use crate::run_id;
use crate::writer::{self, Durability, McapSink, Shared, WriteError};
use gaze_common::bus::{Bus, BusError, Instance, Ipc, PolledSub, Pub};
use gaze_common::clock::now_ns;
use gaze_common::health::Heartbeat;
use gaze_common::msg::*;
use gaze_common::service_loop;
use gaze_common::topics::{HEALTH, Message};
use gaze_present::frames::FramesConfig;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "recorder";

/// How often every subscriber is drained.
const POLL_PERIOD: Duration = Duration::from_millis(10);

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("waitset: {0}")]
    WaitSet(String),
    #[error("writer thread panicked")]
    WriterPanicked,
}

#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub out: PathBuf,
    /// Frames per second recorded per camera; 0 records none.
    pub frame_hz: f64,
    /// Records the writer may fall behind by before the recorder drops.
    pub queue_capacity: usize,
    /// The head's frames for the transforms on `/tf` (config/view.toml's `[frames]`); `None`: no `/tf`.
    pub frames: Option<FramesConfig>,
    pub durability: Durability,
}

/// What a recording session did, for the log line at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordSummary {
    /// Where the recording went (see `writer::create_recording`).
    pub path: PathBuf,
    pub received: u64,
    pub written: u64,
    pub loss: ChannelLoss,
}

/// Lets camera frames through at a rate by their own time: the first frame due in each period, on a
/// schedule that a frame arriving after its due time does not push back (so 2 Hz of 15 fps frames is 2 Hz,
/// not one frame in 8).
#[derive(Debug, Clone, Copy)]
pub struct FrameThrottle {
    period_ns: Option<u64>,
    last_ns: Option<u64>,
    due_ns: u64,
}

impl FrameThrottle {
    pub fn new(hz: f64) -> Self {
        let period_ns = (hz > 0.0 && hz.is_finite()).then(|| (1e9 / hz) as u64);
        Self {
            period_ns,
            last_ns: None,
            due_ns: 0,
        }
    }

    pub fn take(&mut self, t_ns: u64) -> bool {
        let Some(period) = self.period_ns else {
            return false;
        };
        // A frame time going backwards (a restarted camera) starts the throttle afresh.
        let restart = self.last_ns.is_none_or(|last| t_ns < last);
        let due = restart || t_ns >= self.due_ns;
        if due {
            // On schedule, the next is due a period after this one was; after a restart or a gap of more
            // than a period, a period after this frame.
            self.due_ns = if !restart && t_ns - self.due_ns < period {
                self.due_ns + period
            } else {
                t_ns + period
            };
            self.last_ns = Some(t_ns);
        }
        due
    }
}

struct Receiver {
    queue: DropQueue<Record>,
    stats: LiveStats,
    gaps: SeqGaps,
    shared: Arc<Shared>,
    throttles: [FrameThrottle; 2],
    heartbeat: Heartbeat,
    health: Pub<Health>,
}

impl Receiver {
    fn take(&mut self, record: Record) {
        let channel = record.channel();
        self.stats.count(channel);
        self.count_gaps(channel, record.stream(), record.seq());
        if let Record::MotorState(m) = &record {
            self.stats.motor_state(m);
        }
        self.push(record);
    }

    fn count_gaps(&mut self, channel: Channel, stream: u64, seq: u64) {
        let skipped = self.gaps.observe(channel, stream, seq);
        self.shared.loss.add_gaps(channel, skipped);
    }

    fn push(&mut self, record: Record) {
        let channel = record.channel();
        if !self.queue.push(record) {
            self.shared.loss.add_dropped(channel);
        }
    }

    fn counters(&mut self, now: u64) -> [(&'static str, u64); LIVE_COUNTERS] {
        let loss = self.shared.loss.snapshot().total();
        self.stats.counters(now, loss, self.shared.flushed_log_ns())
    }

    fn beat(&mut self) {
        let counters = self.counters(now_ns());
        // A recorder whose writer died still runs (and still costs the pipeline nothing) but records nothing.
        let state = if self.queue.writer_gone() {
            ProcState::Degraded
        } else {
            ProcState::Running
        };
        let beat = self.heartbeat.beat(state, 0, &counters);
        if let Err(e) = self.health.send(beat) {
            tracing::warn!("heartbeat: {e}");
        }
    }
}

/// A polled subscriber of one message topic.
trait Source {
    /// Hands every queued message to the receiver, oldest first.
    fn drain_into(&self, receiver: &mut Receiver) -> Result<usize, BusError>;
}

impl<T: Message> Source for PolledSub<T>
where
    Record: From<T>,
{
    fn drain_into(&self, receiver: &mut Receiver) -> Result<usize, BusError> {
        self.drain(|m| receiver.take(Record::from(m)))
    }
}

/// One subscriber per message topic of the catalogue (`gaze_common::for_each_message!`).
macro_rules! message_sources {
    ($($variant:ident: $ty:ident = $topic:ident, $schema:literal;)*) => {
        fn message_sources(bus: &Bus) -> Result<Vec<Box<dyn Source>>, BusError> {
            Ok(vec![$(Box::new(bus.polled_subscriber(&<$ty as Message>::TOPIC)?),)*])
        }
    };
}
gaze_common::for_each_message!(message_sources);

/// Records the instance until SIGTERM/SIGINT into a new file at `opts.out` (or beside it:
/// `writer::create_recording`), then finishes the file.
pub fn record(instance: &Instance, opts: &RecordOptions) -> Result<RecordSummary, RecordError> {
    let bus = Bus::open(instance, PROCESS)?;
    let mut metadata = BTreeMap::from([
        ("instance".to_string(), instance.name().to_string()),
        ("clock".to_string(), "CLOCK_MONOTONIC ns".to_string()),
        (writer::START_NS.to_string(), now_ns().to_string()),
        ("frame_hz".to_string(), opts.frame_hz.to_string()),
        (
            "flush_ms".to_string(),
            opts.durability.flush_every.as_millis().to_string(),
        ),
        (
            "sync_ms".to_string(),
            opts.durability.sync_every.as_millis().to_string(),
        ),
    ]);
    if let Some(run) = run_id::of_this_process() {
        metadata.insert(writer::RUN.to_string(), run);
    }
    let (sink, out) = McapSink::create(&opts.out, &metadata, opts.frames.clone())?;
    let shared = Arc::new(Shared::default());
    let (queue, rx) = drop_queue(opts.queue_capacity);
    let writer = {
        let shared = Arc::clone(&shared);
        let durability = opts.durability;
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer::run(sink, rx, durability, &shared))
            .map_err(|e| RecordError::WaitSet(format!("spawn writer: {e}")))?
    };

    let sources = message_sources(&bus)?;
    let cameras = [
        bus.polled_frame_subscriber(Eye::Left)?,
        bus.polled_frame_subscriber(Eye::Right)?,
    ];
    let mut rx_state = Receiver {
        queue,
        stats: LiveStats::new(),
        gaps: SeqGaps::new(),
        shared: Arc::clone(&shared),
        throttles: [FrameThrottle::new(opts.frame_hz); 2],
        heartbeat: Heartbeat::new(PROCESS),
        health: bus.publisher(&HEALTH)?,
    };

    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| RecordError::WaitSet(format!("{e:?}")))?;
    tracing::info!(out = %out.display(), instance = instance.name(), "recording");

    // Every wake-up is the tick: the subscribers have no listeners.
    let result = service_loop::run(&ws, POLL_PERIOD, &[], |wake| -> Result<(), BusError> {
        if wake.tick().is_some_and(|t| t.heartbeat) {
            rx_state.beat();
        }
        let r = &mut rx_state;
        for source in &sources {
            source.drain_into(r)?;
        }
        for (eye, cam) in Eye::BOTH.into_iter().zip(&cameras) {
            let channel = Channel::camera(eye);
            cam.drain(|header, pixels| {
                r.stats.count(channel);
                r.count_gaps(channel, 0, header.seq);
                if r.throttles[eye.index()].take(header.t_ns) {
                    r.push(Record::Frame {
                        eye,
                        header: *header,
                        pixels: pixels.to_vec(),
                    });
                }
            })?;
        }
        Ok(())
    });
    let received: u64 = Channel::ALL
        .iter()
        .map(|&c| rx_state.stats.received(c))
        .sum();
    let counters = rx_state.counters(now_ns());
    let final_beat = rx_state.heartbeat.beat(ProcState::Stopped, 0, &counters);
    let _ = rx_state.health.send(final_beat);
    // Closing the queue ends the writer's loop; it then writes the last loss counts and the summary.
    drop(rx_state);
    let written = writer.join().map_err(|_| RecordError::WriterPanicked)??;
    result?;
    Ok(RecordSummary {
        path: out,
        received,
        written,
        loss: shared.loss.snapshot().total(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn throttle_keeps_its_rate_of_frames_whose_period_it_does_not_divide() {
        // 15 fps for 10 s (a millisecond of jitter either way) at 2 Hz: 7.5 frames a period, so frames
        // alternate 7 and 8 apart; taking the first 500 ms after the last taken would keep one in 8.
        let mut t = FrameThrottle::new(2.0);
        let kept: Vec<u64> = (0..150u64)
            .map(|i| i * 66_666_667 + if i % 2 == 0 { 1_000_000 } else { 0 })
            .filter(|&ns| t.take(ns))
            .collect();
        assert_eq!(kept.len(), 20, "{kept:?}");
        assert!(kept.windows(2).all(|w| w[1] - w[0] > 400_000_000));
        // A camera restart (time goes back) is recorded at once.
        assert!(t.take(10));
        // A gap of seconds: the next frame is taken, and the schedule starts from it.
        assert!(t.take(5_000_000_000));
        assert!(!t.take(5_400_000_000));
        assert!(t.take(5_500_000_000));
    }

    #[test]
    fn throttle_at_zero_records_no_frames() {
        let mut t = FrameThrottle::new(0.0);
        assert!(!t.take(0));
        assert!(!t.take(1_000_000_000));
    }
}
