//! The MCAP side: channels and schemas up front, then one JSON message per record and what the live view
//! shows of it in Foxglove's schemas (`gaze_present`: the cameras' images, annotations, transforms and the
//! derived metrics, under the view's topics). Runs on its own thread so that disk IO, and turning records
//! into Foxglove's messages, never delay the receiving thread.
//!
//! What a kill -9 may cost is bounded by `Durability`: the open chunk is closed and handed to the kernel
//! at most `flush_every` after its first record (so a killed process loses at most that much), and
//! `sync_data` puts it on the disk at most `sync_every` after that (so does a power cut). Each flush also
//! records the loss counts (`crate::loss`) when they changed. A reader of a file cut short reads every
//! chunk before the cut (`crate::read`).

use crate::channel::{Channel, Record};
use crate::loss::{self, LossCounters, LossSnapshot};
use gaze_present::frames::FramesConfig;
use gaze_present::{Presenter, Sink, Topic};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Seek, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("write: {0}")]
    Io(#[from] std::io::Error),
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

/// MCAP profile: none of the registered ones (ros1/ros2) apply to JSON messages.
const PROFILE: &str = "";

/// A chunk is also closed when it reaches this size (the crate's default is 1 MiB): a camera frame
/// (≈150 kB of protobuf) nearly fills one alone, so frames do not hold other records back.
const CHUNK_BYTES: u64 = 128 << 10;

/// The name of the metadata record written first, with the recording's instance, clock and start.
pub const GAZE_METADATA: &str = "gaze";
/// Its keys that the report reads: when the recording started (CLOCK_MONOTONIC ns), and its run
/// (`crate::run_id`).
pub const START_NS: &str = "start_ns";
pub const RUN: &str = "run";

/// How long written records may wait before a kill -9 (`flush_every`) or a power cut (`sync_every`) can
/// no longer take them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Durability {
    pub flush_every: Duration,
    pub sync_every: Duration,
}

impl Default for Durability {
    fn default() -> Self {
        Self {
            flush_every: Duration::from_secs(1),
            sync_every: Duration::from_secs(5),
        }
    }
}

/// What is due at a moment (`FlushSchedule::due`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Due {
    pub flush: bool,
    pub sync: bool,
}

/// When the writer must flush and sync, from the times it is told of: a record waits at most
/// `flush_every` to be flushed, flushed data at most `sync_every` to be synced; nothing is due while
/// nothing waits.
#[derive(Debug, Clone)]
pub struct FlushSchedule {
    policy: Durability,
    flush_by: Option<Instant>,
    sync_by: Option<Instant>,
}

impl FlushSchedule {
    pub fn new(policy: Durability) -> Self {
        Self {
            policy,
            flush_by: None,
            sync_by: None,
        }
    }

    /// A record was written at `now`.
    pub fn wrote(&mut self, now: Instant) {
        self.flush_by.get_or_insert(now + self.policy.flush_every);
    }

    /// The next moment something is due, if anything waits.
    pub fn next_due(&self) -> Option<Instant> {
        match (self.flush_by, self.sync_by) {
            (Some(f), Some(s)) => Some(f.min(s)),
            (f, s) => f.or(s),
        }
    }

    /// What is due at `now`; the caller does it (flush first). A flush makes a sync due `sync_every` later.
    pub fn due(&mut self, now: Instant) -> Due {
        let flush = self.flush_by.is_some_and(|t| t <= now);
        if flush {
            self.flush_by = None;
            self.sync_by.get_or_insert(now + self.policy.sync_every);
        }
        let sync = self.sync_by.is_some_and(|t| t <= now);
        if sync {
            self.sync_by = None;
        }
        Due { flush, sync }
    }
}

/// What the receiving and the writer thread share: the loss counts (the receiver adds, the writer records
/// them) and how far the file is flushed (the writer sets it, the heartbeat reports it).
#[derive(Debug, Default)]
pub struct Shared {
    pub loss: LossCounters,
    flushed_log_ns: AtomicU64,
}

impl Shared {
    /// The newest log time (message `t_ns`) of the records flushed so far; 0 before the first flush.
    pub fn flushed_log_ns(&self) -> u64 {
        self.flushed_log_ns.load(Ordering::SeqCst)
    }
}

/// Creates the file of a recording at `path`, or if that name is taken (an earlier run's recording, the
/// file of a recorder this one restarts, anything planted there) at the first free `<stem>-N.<ext>`: it
/// never opens a file that exists (`O_EXCL`), so it neither overwrites nor appends to one, never follows a
/// symlink (`O_NOFOLLOW`), and the file it creates is this user's alone (0600).
pub fn create_recording(path: &Path) -> Result<(PathBuf, File), WriteError> {
    let err = |p: &Path, source| WriteError::Create {
        path: p.display().to_string(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
    }
    let stem = path.file_stem().unwrap_or_default().to_string_lossy();
    let ext = path
        .extension()
        .map_or(String::new(), |e| format!(".{}", e.to_string_lossy()));
    let candidates = std::iter::once(path.to_path_buf())
        .chain((1..).map(|n| path.with_file_name(format!("{stem}-{n}{ext}"))));
    for candidate in candidates {
        match OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&candidate)
        {
            Ok(file) => return Ok((candidate, file)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(err(&candidate, e)),
        }
    }
    unreachable!("the candidate names never run out")
}

/// An open recording with every channel registered.
pub struct McapSink<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// The JSON channels (`None` for the cameras, which are `Topic::Image`).
    json_ids: [Option<u16>; Channel::ALL.len()],
    foxglove: FoxgloveChannels,
    presenter: Presenter,
    buf: Vec<u8>,
    /// The recording's file, for `sync_data` (none when writing to memory).
    file: Option<File>,
    newest_log_ns: u64,
    /// The loss counts last written, to write them only when they change.
    recorded_loss: Option<LossSnapshot>,
}

impl McapSink<BufWriter<File>> {
    /// A recording in a new file (`create_recording`); returns where it went.
    pub fn create(
        path: &Path,
        metadata: &BTreeMap<String, String>,
        frames: Option<FramesConfig>,
    ) -> Result<(Self, PathBuf), WriteError> {
        let (path, file) = create_recording(path)?;
        let for_sync = file.try_clone()?;
        let mut sink = Self::new(BufWriter::with_capacity(64 << 10, file), metadata, frames)?;
        sink.file = Some(for_sync);
        // The channels and the run id are in the file before any message: even a recorder killed at once
        // leaves a file that reads (empty) and says which run it belongs to.
        sink.writer.flush()?;
        Ok((sink, path))
    }
}

impl<W: Write + Seek> McapSink<W> {
    /// Registers a schema and a channel per service and per Foxglove topic (the transforms from `frames`:
    /// without them there are none); `metadata` (instance, start time) goes in a record.
    pub fn new(
        out: W,
        metadata: &BTreeMap<String, String>,
        frames: Option<FramesConfig>,
    ) -> Result<Self, WriteError> {
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("gaze-recorder ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(CHUNK_BYTES))
            .create(out)?;
        let mut json_ids = [None; Channel::ALL.len()];
        for c in Channel::ALL {
            let Some(schema) = c.schema() else {
                continue;
            };
            let schema_id =
                writer.add_schema(c.schema_name(), "jsonschema", &serde_json::to_vec(&schema)?)?;
            let meta = BTreeMap::from([("service".to_string(), c.service().to_string())]);
            json_ids[c.index()] = Some(writer.add_channel(schema_id, &c.topic(), "json", &meta)?);
        }
        let mut ids = [0u16; Topic::ALL.len()];
        for t in Topic::ALL {
            let (encoding, schema) = t.encoding();
            // Schema id 0: a channel without a schema (the derived JSON, as the live view advertises it).
            let schema_id = match schema {
                Some(s) => writer.add_schema(&s.name, &s.encoding, &s.data)?,
                None => 0,
            };
            ids[t.index()] =
                writer.add_channel(schema_id, &t.name(), &encoding, &BTreeMap::new())?;
        }
        writer.write_metadata(&mcap::records::Metadata {
            name: GAZE_METADATA.to_string(),
            metadata: metadata.clone(),
        })?;
        Ok(Self {
            writer,
            json_ids,
            foxglove: FoxgloveChannels {
                ids,
                sequence: [0; Topic::ALL.len()],
            },
            presenter: Presenter::new(frames),
            buf: Vec::with_capacity(4096),
            file: None,
            newest_log_ns: 0,
            recorded_loss: None,
        })
    }

    /// Writes the record's JSON, then what the live view shows of it (`Record::present`), then the
    /// summaries when due in the recording's time (its newest log time).
    pub fn write(&mut self, record: &Record) -> Result<(), WriteError> {
        let t = record.t_ns();
        if let (Some(json), Some(channel_id)) =
            (record.to_json(), self.json_ids[record.channel().index()])
        {
            self.buf.clear();
            serde_json::to_writer(&mut self.buf, &json)?;
            let header = mcap::records::MessageHeader {
                channel_id,
                // MCAP sequence numbers are 32 bit; the full seq is in the message.
                sequence: record.seq() as u32,
                log_time: t,
                publish_time: t,
            };
            self.writer.write_to_known_channel(&header, &self.buf)?;
        }
        self.newest_log_ns = self.newest_log_ns.max(t);
        let mut out = FoxgloveOut {
            writer: &mut self.writer,
            channels: &mut self.foxglove,
        };
        record.present(&mut self.presenter, &mut out)?;
        self.presenter.summaries(self.newest_log_ns, &mut out)
    }

    /// Closes the open chunk (after the loss counts, if they changed) and hands everything written to the
    /// kernel: from here on a kill -9 of this process loses none of it. Returns the newest log time flushed.
    pub fn flush(&mut self, loss: &LossSnapshot) -> Result<u64, WriteError> {
        if self.recorded_loss.as_ref() != Some(loss) {
            // Metadata records go between chunks: this closes the open one.
            self.writer.write_metadata(&mcap::records::Metadata {
                name: loss::METADATA_NAME.to_string(),
                metadata: loss.to_metadata(),
            })?;
            self.recorded_loss = Some(*loss);
        }
        self.writer.flush()?;
        Ok(self.newest_log_ns)
    }

    /// Puts what was flushed on the disk (`sync_data`); a no-op for a sink in memory.
    pub fn sync(&self) -> Result<(), WriteError> {
        if let Some(f) = &self.file {
            f.sync_data()?;
        }
        Ok(())
    }

    /// Writes the last loss counts, the summary and the index: the file is complete, seekable and synced.
    pub fn finish(mut self, loss: &LossSnapshot) -> Result<(), WriteError> {
        self.flush(loss)?;
        self.writer.finish()?;
        let Self { writer, file, .. } = self;
        writer.into_inner().flush()?;
        file.as_ref().map(File::sync_data).transpose()?;
        Ok(())
    }
}

/// The Foxglove topics' channels in the file, and the sequence number each is at.
struct FoxgloveChannels {
    ids: [u16; Topic::ALL.len()],
    sequence: [u32; Topic::ALL.len()],
}

/// The file as the presenter's sink: it takes every topic.
struct FoxgloveOut<'a, W: Write + Seek> {
    writer: &'a mut mcap::Writer<W>,
    channels: &'a mut FoxgloveChannels,
}

impl<W: Write + Seek> Sink for FoxgloveOut<'_, W> {
    type Error = WriteError;

    fn wants(&self, _: Topic) -> bool {
        true
    }

    fn log(&mut self, topic: Topic, message: &[u8], t_ns: u64) -> Result<(), WriteError> {
        let i = topic.index();
        self.channels.sequence[i] = self.channels.sequence[i].wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels.ids[i],
            sequence: self.channels.sequence[i],
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.writer.write_to_known_channel(&header, message)?;
        Ok(())
    }
}

/// The writer thread's body: writes every record until the sender is dropped, flushing and syncing as
/// `policy` says, then finishes the file. Returns how many records were written.
pub fn run<W: Write + Seek>(
    mut sink: McapSink<W>,
    rx: Receiver<Record>,
    policy: Durability,
    shared: &Shared,
) -> Result<u64, WriteError> {
    let mut schedule = FlushSchedule::new(policy);
    let mut written = 0;
    loop {
        let next = match schedule.next_due() {
            Some(t) => rx.recv_timeout(t.saturating_duration_since(Instant::now())),
            None => rx.recv().map_err(|_| RecvTimeoutError::Disconnected),
        };
        match next {
            Ok(record) => {
                sink.write(&record)?;
                written += 1;
                schedule.wrote(Instant::now());
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        let due = schedule.due(Instant::now());
        if due.flush {
            let flushed = sink.flush(&shared.loss.snapshot())?;
            shared.flushed_log_ns.store(flushed, Ordering::SeqCst);
        }
        if due.sync {
            sink.sync()?;
        }
    }
    sink.finish(&shared.loss.snapshot())?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::ImuSample;
    use std::io::Cursor;

    fn imu(seq: u64) -> Record {
        Record::Imu(ImuSample {
            seq,
            t_ns: 1_000 * seq,
            gyr: [0.5, 0.0, f64::NAN],
            ..Default::default()
        })
    }

    #[test]
    fn writes_a_readable_file_with_every_channel() {
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        let mut out = Vec::new();
        let shared = Shared::default();
        shared.loss.add_gaps(Channel::Imu, 4);
        {
            let sink = McapSink::new(Cursor::new(&mut out), &BTreeMap::new(), None).unwrap();
            for seq in 1..=3 {
                tx.send(imu(seq)).unwrap();
            }
            drop(tx);
            assert_eq!(run(sink, rx, Durability::default(), &shared).unwrap(), 3);
        }
        let summary = mcap::Summary::read(&out).unwrap().unwrap();
        // The JSON channels (all but the cameras) and the Foxglove topics (the cameras' among them).
        assert_eq!(
            summary.channels.len(),
            Channel::ALL.len() - 2 + Topic::ALL.len()
        );
        // The records, and beside them the first summaries of the presentation (`gaze_present`).
        let (msgs, presented): (Vec<_>, Vec<_>) = mcap::MessageStream::new(&out)
            .unwrap()
            .map(|m| m.unwrap())
            .partition(|m| m.channel.topic == "/imu");
        assert_eq!(msgs.len(), 3);
        let topics: Vec<&str> = presented.iter().map(|m| m.channel.topic.as_str()).collect();
        assert_eq!(topics, ["/gaze/mode", "/gaze/latency", "/gaze/health"]);
        assert_eq!(msgs[2].log_time, 3_000);
        assert_eq!(msgs[2].channel.topic, "/imu");
        let v: serde_json::Value = serde_json::from_slice(&msgs[0].data).unwrap();
        assert_eq!(v["gyr"][0], 0.5);
        assert!(v["gyr"][2].is_null(), "NaN is written as null");
        // The last loss counts are in the finished file.
        let index = summary
            .metadata_indexes
            .iter()
            .find(|i| i.name == loss::METADATA_NAME)
            .expect("a loss record");
        let m = mcap::read::metadata(&out, index).unwrap();
        assert_eq!(m.metadata["/imu/seq_gaps"], "4");
    }

    #[test]
    fn a_flush_closes_the_chunk_and_records_changed_losses_once() {
        let mut out = Vec::new();
        let counters = LossCounters::new();
        let mut sink = McapSink::new(Cursor::new(&mut out), &BTreeMap::new(), None).unwrap();
        sink.write(&imu(1)).unwrap();
        assert_eq!(sink.flush(&counters.snapshot()).unwrap(), 1_000);
        sink.write(&imu(2)).unwrap();
        assert_eq!(
            sink.flush(&counters.snapshot()).unwrap(),
            2_000,
            "unchanged"
        );
        counters.add_dropped(Channel::Truth);
        sink.write(&imu(3)).unwrap();
        sink.flush(&counters.snapshot()).unwrap();
        std::mem::forget(sink); // no summary (a dropped writer would write one): as a kill -9 leaves it
        let records: Vec<_> = mcap::read::LinearReader::new_with_options(
            &out,
            mcap::read::Options::IgnoreEndMagic.into(),
        )
        .unwrap()
        .collect();
        let kinds: Vec<&str> = records
            .iter()
            .filter_map(|r| match r.as_ref().ok()? {
                mcap::records::Record::Chunk { .. } => Some("chunk"),
                mcap::records::Record::Metadata(m) if m.name == loss::METADATA_NAME => Some("loss"),
                _ => None,
            })
            .collect();
        // Schemas and channels, then one chunk per flush; the loss counts at the first flush and when
        // a drop changed them.
        assert_eq!(kinds, ["chunk", "chunk", "loss", "chunk", "chunk", "loss"]);
    }

    #[test]
    fn records_wait_at_most_the_flush_period_and_flushed_data_the_sync_period() {
        let policy = Durability {
            flush_every: Duration::from_secs(1),
            sync_every: Duration::from_secs(5),
        };
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut s = FlushSchedule::new(policy);
        assert_eq!(s.next_due(), None, "nothing written, nothing due");
        s.wrote(at(0));
        s.wrote(at(600)); // does not push the flush back
        assert_eq!(s.next_due(), Some(at(1000)));
        assert_eq!(s.due(at(999)), Due::default());
        assert_eq!(
            s.due(at(1000)),
            Due {
                flush: true,
                sync: false
            }
        );
        assert_eq!(
            s.next_due(),
            Some(at(6000)),
            "the sync, 5 s after the flush"
        );
        // Records keep coming: a flush a second; the sync stays due 5 s after the first unsynced flush.
        for k in 1..5 {
            s.wrote(at(1000 * k + 1));
            assert!(s.due(at(1000 * k + 1001)).flush);
        }
        assert_eq!(s.next_due(), Some(at(6000)));
        assert_eq!(
            s.due(at(6000)),
            Due {
                flush: false,
                sync: true
            }
        );
        assert_eq!(s.next_due(), None, "everything is synced");
        // A writer that was held up does both at once, the flush first.
        s.wrote(at(7000));
        assert_eq!(
            s.due(at(20_000)),
            Due {
                flush: true,
                sync: false
            }
        );
        assert!(s.due(at(25_000)).sync);
    }

    #[test]
    fn a_new_recording_never_opens_an_existing_file_or_follows_a_symlink() {
        let dir = std::env::temp_dir().join(format!("gaze-create-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("run.mcap");
        let (first, _) = create_recording(&p).unwrap();
        assert_eq!(first, p);
        std::fs::write(&p, b"the run so far").unwrap();
        // A symlink planted at the next name is not followed: its target stays as it was.
        let victim = dir.join("victim");
        std::fs::write(&victim, b"keep").unwrap();
        std::os::unix::fs::symlink(&victim, dir.join("run-1.mcap")).unwrap();
        let (second, mut f) = create_recording(&p).unwrap();
        assert_eq!(second, dir.join("run-2.mcap"));
        f.write_all(b"new").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"the run so far");
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
