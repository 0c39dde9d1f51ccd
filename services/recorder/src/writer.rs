//! The MCAP side: channels and schemas up front, then one JSON message per record. Runs on its own thread so
//! that disk IO never delays the receiving thread.

use crate::channel::{Channel, Record};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::sync::mpsc::Receiver;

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

/// Messages are written in chunks; a recorder killed with SIGKILL loses its unwritten chunk. 128 KiB is
/// well under a second of a running set (the crate's default is 1 MiB); the report reads every complete one.
const CHUNK_BYTES: u64 = 128 << 10;

/// An open recording with every channel registered.
pub struct McapSink<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channel_ids: [u16; Channel::ALL.len()],
    buf: Vec<u8>,
}

impl McapSink<BufWriter<File>> {
    pub fn create(path: &Path, metadata: &BTreeMap<String, String>) -> Result<Self, WriteError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| WriteError::Create {
                path: dir.display().to_string(),
                source,
            })?;
        }
        let file = File::create(path).map_err(|source| WriteError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Self::new(BufWriter::with_capacity(64 << 10, file), metadata)
    }
}

impl<W: Write + Seek> McapSink<W> {
    /// Registers a schema and a channel per service; `metadata` (instance, start time) goes in a record.
    pub fn new(out: W, metadata: &BTreeMap<String, String>) -> Result<Self, WriteError> {
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("gaze-recorder ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(CHUNK_BYTES))
            .create(out)?;
        let mut channel_ids = [0u16; Channel::ALL.len()];
        for c in Channel::ALL {
            let schema = serde_json::to_vec(&c.schema())?;
            let schema_id = writer.add_schema(c.schema_name(), "jsonschema", &schema)?;
            let meta = BTreeMap::from([("service".to_string(), c.service().to_string())]);
            channel_ids[c.index()] = writer.add_channel(schema_id, &c.topic(), "json", &meta)?;
        }
        writer.write_metadata(&mcap::records::Metadata {
            name: "gaze".to_string(),
            metadata: metadata.clone(),
        })?;
        Ok(Self {
            writer,
            channel_ids,
            buf: Vec::with_capacity(4096),
        })
    }

    pub fn write(&mut self, record: &Record) -> Result<(), WriteError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, &record.to_json())?;
        let t = record.t_ns();
        let header = mcap::records::MessageHeader {
            channel_id: self.channel_ids[record.channel().index()],
            // MCAP sequence numbers are 32 bit; the full seq is in the message.
            sequence: record.seq() as u32,
            log_time: t,
            publish_time: t,
        };
        self.writer.write_to_known_channel(&header, &self.buf)?;
        Ok(())
    }

    /// Writes the summary and index: the file is complete and seekable.
    pub fn finish(mut self) -> Result<(), WriteError> {
        self.writer.finish()?;
        self.writer.into_inner().flush()?;
        Ok(())
    }
}

/// The writer thread's body: writes every record until the sender is dropped, then finishes the file.
/// Returns how many records were written.
pub fn run<W: Write + Seek>(
    mut sink: McapSink<W>,
    rx: Receiver<Record>,
) -> Result<u64, WriteError> {
    let mut written = 0;
    for record in rx {
        sink.write(&record)?;
        written += 1;
    }
    sink.finish()?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_common::msg::ImuSample;
    use std::io::Cursor;

    #[test]
    fn writes_a_readable_file_with_every_channel() {
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        let mut out = Vec::new();
        {
            let sink = McapSink::new(Cursor::new(&mut out), &BTreeMap::new()).unwrap();
            for seq in 1..=3 {
                tx.send(Record::Imu(ImuSample {
                    seq,
                    t_ns: 1_000 * seq,
                    gyr: [0.5, 0.0, f64::NAN],
                    ..Default::default()
                }))
                .unwrap();
            }
            drop(tx);
            assert_eq!(run(sink, rx).unwrap(), 3);
        }
        let summary = mcap::Summary::read(&out).unwrap().unwrap();
        assert_eq!(summary.channels.len(), Channel::ALL.len());
        let msgs: Vec<_> = mcap::MessageStream::new(&out)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(msgs.len(), 3);
        assert_eq!(msgs[2].log_time, 3_000);
        assert_eq!(msgs[2].channel.topic, "/imu");
        let v: serde_json::Value = serde_json::from_slice(&msgs[0].data).unwrap();
        assert_eq!(v["gyr"][0], 0.5);
        assert!(v["gyr"][2].is_null(), "NaN is written as null");
    }
}
