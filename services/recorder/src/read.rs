//! Reading recordings back: each file from its start, record after record, without its summary or index,
//! so that a file cut short by a kill -9 reads up to its last complete chunk (and the whole records of the
//! chunk it was cut in); and the set of files of one run (a restarted recorder writes a new file:
//! `writer::create_recording`).
//!
//! A recorder that starts while publishers run is handed each topic's history (its last sample, for the
//! topics with history 1), which its predecessor may have recorded already: in a run's later file, a
//! topic's first message that repeats the earlier files' last one on that topic is left out.

use crate::channel::Channel;
use crate::loss::{self, ChannelLoss};
use crate::writer::{GAZE_METADATA, RUN, START_NS};
use gaze_present::Topic;
use mcap::records::Record;
use serde_json::Value;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP file: {source}")]
    Mcap {
        path: String,
        source: mcap::McapError,
    },
    #[error("{path}: {message}")]
    Loss { path: String, message: String },
    #[error("{path}: no recordings (*.mcap) in this directory")]
    NoRecordings { path: String },
    #[error(
        "{a} and {b} are recordings of different runs ({run_a} and {run_b}): report on one run"
    )]
    Runs {
        a: String,
        b: String,
        run_a: String,
        run_b: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReadError + '_ {
    move |source| ReadError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn bad_mcap(path: &Path) -> impl FnOnce(mcap::McapError) -> ReadError + '_ {
    move |source| ReadError::Mcap {
        path: path.display().to_string(),
        source,
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChannelStats {
    pub count: u64,
    pub first_ns: u64,
    pub last_ns: u64,
}

impl ChannelStats {
    fn add(&mut self, log_ns: u64) {
        if self.count == 0 {
            self.first_ns = log_ns;
        }
        self.count += 1;
        self.first_ns = self.first_ns.min(log_ns);
        self.last_ns = self.last_ns.max(log_ns);
    }

    pub fn merge(&mut self, other: &ChannelStats) {
        if self.count == 0 {
            *self = other.clone();
        } else if other.count > 0 {
            self.count += other.count;
            self.first_ns = self.first_ns.min(other.first_ns);
            self.last_ns = self.last_ns.max(other.last_ns);
        }
    }
}

/// A message of one of the recorder's channels (cameras apart), parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub log_ns: u64,
    pub channel: Channel,
    pub json: Value,
}

/// What one recording holds.
#[derive(Debug, Clone, Default)]
pub struct FileContents {
    pub path: PathBuf,
    /// `crate::run_id`, from the recording's first metadata record.
    pub run: Option<String>,
    /// When the recorder started it (CLOCK_MONOTONIC ns).
    pub start_ns: Option<u64>,
    /// Every topic's messages (another tool's channels and the cameras too), but those derived for
    /// Foxglove (`is_derived`).
    pub channels: BTreeMap<String, ChannelStats>,
    /// In file order.
    pub messages: Vec<Message>,
    /// The last loss counts recorded (`crate::loss`), by topic.
    pub loss: Option<BTreeMap<String, ChannelLoss>>,
    /// The recorder finished the file (it reads to its data end).
    pub finished: bool,
    /// Why reading stopped before the end, for a file cut short.
    pub cut: Option<String>,
    /// Per topic, the last message in file order (`MessageKey`).
    last: BTreeMap<String, MessageKey>,
}

/// A message told apart from another of its topic: its log time and MCAP sequence.
type MessageKey = (u64, u32);

impl FileContents {
    /// The first and last log time of any message.
    pub fn span_ns(&self) -> Option<(u64, u64)> {
        let first = self.channels.values().map(|s| s.first_ns).min()?;
        let last = self.channels.values().map(|s| s.last_ns).max()?;
        Some((first, last))
    }
}

/// Why reading a file stopped early.
enum Stop {
    Mcap(mcap::McapError),
    Loss(String),
}

impl From<mcap::McapError> for Stop {
    fn from(e: mcap::McapError) -> Self {
        Stop::Mcap(e)
    }
}

/// Reads `path` from its start up to its data end, or up to where it was cut.
pub fn read_file(path: &Path) -> Result<FileContents, ReadError> {
    read_after(path, &BTreeMap::new())
}

/// `read_file` of a run's file after others whose last message per topic was `before`.
fn read_after(
    path: &Path,
    before: &BTreeMap<String, MessageKey>,
) -> Result<FileContents, ReadError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    read_bytes(path, &bytes, before)
}

/// `read_after` on the bytes of `path`.
fn read_bytes(
    path: &Path,
    bytes: &[u8],
    before: &BTreeMap<String, MessageKey>,
) -> Result<FileContents, ReadError> {
    let mut file = FileContents {
        path: path.to_path_buf(),
        ..Default::default()
    };
    let mut channels = mcap::read::ChannelAccumulator::default();
    let mut records = 0usize;
    for r in mcap::read::ChunkFlattener::new(bytes).map_err(bad_mcap(path))? {
        match r
            .map_err(Stop::from)
            .and_then(|r| file.take(r, &mut channels, before))
        {
            Ok(true) => records += 1,
            Ok(false) => break,
            Err(Stop::Loss(message)) => {
                return Err(ReadError::Loss {
                    path: path.display().to_string(),
                    message,
                });
            }
            // A file that starts right is a recording cut short: what came before the cut counts.
            Err(Stop::Mcap(e)) if records > 0 => {
                file.cut = Some(e.to_string());
                break;
            }
            Err(Stop::Mcap(e)) => return Err(bad_mcap(path)(e)),
        }
    }
    Ok(file)
}

impl FileContents {
    /// Takes one record (`before`: see `read_after`); false at the data end.
    fn take(
        &mut self,
        record: Record<'_>,
        channels: &mut mcap::read::ChannelAccumulator<'static>,
        before: &BTreeMap<String, MessageKey>,
    ) -> Result<bool, Stop> {
        match record {
            Record::Schema { header, data } => {
                channels.add_schema(header, Cow::Owned(data.into_owned()))?
            }
            Record::Channel(c) => channels.add_channel(c)?,
            Record::Message { header, data } => {
                let channel =
                    channels
                        .get(header.channel_id)
                        .ok_or(mcap::McapError::UnknownChannel(
                            header.sequence,
                            header.channel_id,
                        ))?;
                if is_derived(&channel.topic) {
                    return Ok(true);
                }
                let key = (header.log_time, header.sequence);
                let first_of_topic = !self.last.contains_key(&channel.topic);
                self.last.insert(channel.topic.clone(), key);
                if first_of_topic && before.get(&channel.topic) == Some(&key) {
                    return Ok(true); // the history sample its predecessor recorded
                }
                self.channels
                    .entry(channel.topic.clone())
                    .or_default()
                    .add(header.log_time);
                // A message that is not JSON (another tool's channel) is counted above and skipped here.
                if let Some(c) = Channel::from_topic(&channel.topic).filter(|c| !c.is_camera())
                    && let Ok(json) = serde_json::from_slice::<Value>(&data)
                {
                    self.messages.push(Message {
                        log_ns: header.log_time,
                        channel: c,
                        json,
                    });
                }
            }
            Record::Metadata(m) if m.name == GAZE_METADATA => {
                (self.run, self.start_ns) = run_and_start(&m);
            }
            Record::Metadata(m) if m.name == loss::METADATA_NAME => {
                self.loss = Some(loss::from_metadata(&m.metadata).map_err(Stop::Loss)?);
            }
            Record::DataEnd(_) => {
                self.finished = true;
                return Ok(false);
            }
            _ => {}
        }
        Ok(true)
    }
}

/// A topic the recorder derives from the others for Foxglove (`gaze_present`: annotations, transforms,
/// metrics), which is not what the set published: the report neither counts nor reads it.
fn is_derived(topic: &str) -> bool {
    Channel::from_topic(topic).is_none() && Topic::ALL.iter().any(|t| t.name() == topic)
}

fn run_and_start(m: &mcap::records::Metadata) -> (Option<String>, Option<u64>) {
    (
        m.metadata.get(RUN).cloned(),
        m.metadata.get(START_NS).and_then(|v| v.parse().ok()),
    )
}

/// How much of a file's start is read to find its run: the header, the schemas and channels (a few kB),
/// then the `gaze` metadata record.
const HEAD_BYTES: u64 = 1 << 20;

/// The run id and start in the first metadata record of `path`, without reading the rest of the file.
fn head_of(path: &Path) -> Result<(Option<String>, Option<u64>), ReadError> {
    let mut head = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(HEAD_BYTES).read_to_end(&mut head))
        .map_err(io(path))?;
    let records = mcap::read::LinearReader::new_with_options(
        &head,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(bad_mcap(path))?;
    for r in records {
        match r {
            Ok(Record::Metadata(m)) if m.name == GAZE_METADATA => return Ok(run_and_start(&m)),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok((None, None))
}

/// The recordings of a directory's latest run: its `*.mcap` files whose run is that of the one modified
/// last (a file with no run id is a run of its own). Returns them and the other runs' files.
fn latest_run_in(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), ReadError> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        let path = entry.path();
        let meta = entry.metadata().map_err(io(&path))?;
        if meta.is_file() && path.extension().is_some_and(|e| e == "mcap") {
            let modified = meta.modified().map_err(io(&path))?;
            files.push((modified, head_of(&path)?.0, path));
        }
    }
    let Some((_, latest, newest)) = files.iter().max_by_key(|f| f.0).cloned() else {
        return Err(ReadError::NoRecordings {
            path: dir.display().to_string(),
        });
    };
    let (mine, others): (Vec<_>, Vec<_>) = files.into_iter().partition(|(_, run, path)| {
        latest
            .as_ref()
            .map_or(*path == newest, |l| run.as_ref() == Some(l))
    });
    let paths = |v: Vec<(_, _, PathBuf)>| v.into_iter().map(|f| f.2).collect();
    Ok((paths(mine), paths(others)))
}

/// The files of one run, in the order they were recorded.
#[derive(Debug, Clone, Default)]
pub struct Run {
    pub files: Vec<FileContents>,
    /// Recordings of other runs found in a directory given, and left out.
    pub skipped: Vec<PathBuf>,
}

/// Reads the recordings of one run: each path is a recording, or a run directory whose latest run's
/// recordings are taken. The files are ordered by when they were started; files of different runs are
/// refused.
pub fn read_run(paths: &[PathBuf]) -> Result<Run, ReadError> {
    let mut files = Vec::new();
    let mut skipped = Vec::new();
    for p in paths {
        if p.is_dir() {
            let (mine, others) = latest_run_in(p)?;
            files.extend(mine);
            skipped.extend(others);
        } else {
            files.push(p.clone());
        }
    }
    let mut heads: Vec<(PathBuf, Option<String>, Option<u64>)> = Vec::new();
    for f in files {
        let (run, start) = head_of(&f)?;
        if let Some(run) = &run
            && let Some((other, other_run)) = heads.iter().find_map(|(p, r, _)| match r {
                Some(r) if r != run => Some((p, r)),
                _ => None,
            })
        {
            return Err(ReadError::Runs {
                a: other.display().to_string(),
                b: f.display().to_string(),
                run_a: other_run.clone(),
                run_b: run.clone(),
            });
        }
        heads.push((f, run, start));
    }
    // Stable: files that do not say when they started keep the order given.
    heads.sort_by_key(|h| h.2);
    let mut run = Run {
        files: Vec::new(),
        skipped,
    };
    let mut last = BTreeMap::new();
    for (path, _, _) in heads {
        let f = read_after(&path, &last)?;
        last.extend(f.last.clone());
        run.files.push(f);
    }
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel::Record;
    use crate::loss::LossCounters;
    use crate::writer::McapSink;
    use gaze_common::msg::ImuSample;

    /// A fresh directory for one test, removed on drop.
    struct Scratch(PathBuf);

    impl Scratch {
        fn new(tag: &str) -> Self {
            let d = std::env::temp_dir().join(format!("gaze-read-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&d);
            std::fs::create_dir_all(&d).unwrap();
            Self(d)
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn imu(seq: u64) -> Record {
        Record::Imu(ImuSample {
            seq,
            t_ns: 1_000_000 * seq,
            ..Default::default()
        })
    }

    /// A recording in `path` with `run` and `start_ns`, of `flushes` flushes of 10 IMU samples each, left
    /// as a kill -9 leaves it (no summary). Returns the file's size after each flush.
    fn killed_recording(path: &Path, run: &str, start_ns: u64, flushes: u64) -> Vec<u64> {
        let meta = BTreeMap::from([
            (RUN.to_string(), run.to_string()),
            (START_NS.to_string(), start_ns.to_string()),
        ]);
        let (mut sink, at) = McapSink::create(path, &meta, None).unwrap();
        assert_eq!(at, path);
        let loss = LossCounters::new();
        loss.add_gaps(Channel::Imu, 7);
        let mut sizes = vec![std::fs::metadata(path).unwrap().len()];
        for f in 0..flushes {
            for seq in f * 10 + 1..=f * 10 + 10 {
                sink.write(&imu(seq)).unwrap();
            }
            sink.flush(&loss.snapshot()).unwrap();
            sizes.push(std::fs::metadata(path).unwrap().len());
        }
        // Dropped, the writer would write its summary; a killed one never does.
        std::mem::forget(sink);
        sizes
    }

    #[test]
    fn a_file_cut_anywhere_reads_up_to_its_last_complete_chunk() {
        let s = Scratch::new("cut");
        let path = s.0.join("run.mcap");
        let sizes = killed_recording(&path, "r", 1, 4);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len() as u64, sizes[4], "every flush is in the file");
        let mut last = 0;
        for cut in (sizes[0] as usize..=bytes.len())
            .step_by(3)
            .chain([bytes.len()])
        {
            let f = read_bytes(&path, &bytes[..cut], &BTreeMap::new()).unwrap();
            let n = f.messages.len();
            // Flush k closed chunk k: all its 10 samples are read once it is all there; the reader also
            // takes the whole records of a chunk cut short, never a part of one.
            let complete = sizes.iter().rposition(|&b| b <= cut as u64).unwrap();
            let at_most = if complete < 4 { complete + 1 } else { complete };
            assert!(
                (10 * complete..=10 * at_most).contains(&n),
                "cut at {cut} of {}: {n} messages, {:?}",
                bytes.len(),
                f.cut
            );
            assert!(n >= last, "more bytes never read fewer messages");
            last = n;
            let seqs: Vec<u64> = f
                .messages
                .iter()
                .map(|m| m.json["seq"].as_u64().unwrap())
                .collect();
            assert_eq!(
                seqs,
                (1..=n as u64).collect::<Vec<_>>(),
                "in order, none lost"
            );
            assert!(!f.finished);
            assert_eq!(f.run.as_deref(), Some("r"));
            if complete >= 1 {
                assert_eq!(f.loss.as_ref().unwrap()["/imu"].seq_gaps, 7);
            }
        }
        assert_eq!(last, 40);
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused_naming_it() {
        let s = Scratch::new("bad");
        let path = s.0.join("bad.mcap");
        std::fs::write(&path, b"not an mcap file").unwrap();
        let e = read_file(&path).unwrap_err();
        assert!(matches!(e, ReadError::Mcap { .. }), "{e}");
        assert!(e.to_string().contains("bad.mcap"), "{e}");
    }

    fn set_mtime(path: &Path, secs_ago: u64) {
        let t = std::time::SystemTime::now() - std::time::Duration::from_secs(secs_ago);
        std::fs::File::options()
            .write(true)
            .open(path)
            .unwrap()
            .set_modified(t)
            .unwrap();
    }

    #[test]
    fn a_run_dir_gives_its_latest_run_in_the_order_recorded() {
        let s = Scratch::new("dir");
        let old = s.0.join("run.mcap");
        killed_recording(&old, "yesterday", 50, 1);
        set_mtime(&old, 86_400);
        // The restarted recorder's file sorts first by name but was started later.
        let first = s.0.join("run-1.mcap");
        let second = s.0.join("run-0.mcap");
        killed_recording(&first, "today", 100, 2);
        killed_recording(&second, "today", 200, 1);
        set_mtime(&first, 10);
        std::fs::write(s.0.join("notes.txt"), b"not a recording").unwrap();
        let run = read_run(std::slice::from_ref(&s.0)).unwrap();
        let paths: Vec<&Path> = run.files.iter().map(|f| f.path.as_path()).collect();
        assert_eq!(paths, [first.as_path(), second.as_path()]);
        assert_eq!(run.skipped, std::slice::from_ref(&old));
        // Named one by one, in any order, they come back in the order recorded.
        let run = read_run(&[second.clone(), first.clone()]).unwrap();
        assert_eq!(run.files[0].path, first);
        // Files of two runs are refused, naming both.
        let e = read_run(&[first.clone(), old.clone()]).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("run-1.mcap") && msg.contains("run.mcap"),
            "{msg}"
        );
        assert!(msg.contains("different runs"), "{msg}");
    }

    #[test]
    fn the_history_sample_a_restarted_recorder_gets_first_is_not_counted_twice() {
        let s = Scratch::new("history");
        let write = |name: &str, start: u64, seqs: std::ops::RangeInclusive<u64>| {
            let meta = BTreeMap::from([(START_NS.to_string(), start.to_string())]);
            let (mut sink, path) = McapSink::create(&s.0.join(name), &meta, None).unwrap();
            for seq in seqs {
                sink.write(&imu(seq)).unwrap();
            }
            sink.finish(&LossCounters::new().snapshot()).unwrap();
            path
        };
        let a = write("run.mcap", 1, 1..=10);
        // Sample 10 again first (the publisher's history), then new ones; a later file that starts with
        // another sample keeps it.
        let b = write("run-1.mcap", 2, 10..=15);
        let c = write("run-2.mcap", 3, 17..=18);
        let run = read_run(&[a, b, c]).unwrap();
        let counts: Vec<u64> = run.files.iter().map(|f| f.channels["/imu"].count).collect();
        assert_eq!(counts, [10, 5, 2]);
        let seqs: Vec<u64> = run.files[1]
            .messages
            .iter()
            .map(|m| m.json["seq"].as_u64().unwrap())
            .collect();
        assert_eq!(seqs, [11, 12, 13, 14, 15]);
        assert_eq!(run.files[1].span_ns(), Some((11_000_000, 15_000_000)));
    }

    #[test]
    fn a_dir_without_recordings_is_refused_naming_it() {
        let s = Scratch::new("empty");
        let e = read_run(std::slice::from_ref(&s.0)).unwrap_err();
        assert!(matches!(e, ReadError::NoRecordings { .. }), "{e}");
        assert!(e.to_string().contains("gaze-read-empty"), "{e}");
    }

    #[test]
    fn a_chunk_still_open_at_the_kill_gives_its_whole_records() {
        let s = Scratch::new("open");
        let (mut sink, path) =
            McapSink::create(&s.0.join("run.mcap"), &BTreeMap::new(), None).unwrap();
        // 2000 samples, never flushed: full chunks closed on their own, the last one open (its header a
        // placeholder), the buffered writer's last bytes not yet in the file.
        for seq in 1..=2000 {
            sink.write(&imu(seq)).unwrap();
        }
        std::mem::forget(sink);
        let f = read_file(&path).unwrap();
        let seqs: Vec<u64> = f
            .messages
            .iter()
            .map(|m| m.json["seq"].as_u64().unwrap())
            .collect();
        assert!(!seqs.is_empty() && seqs.len() < 2000, "{}", seqs.len());
        assert_eq!(seqs, (1..=seqs.len() as u64).collect::<Vec<_>>());
        assert!(f.cut.is_some() && !f.finished);
    }
}
