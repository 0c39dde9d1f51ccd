//! Frame transport: a YUYV frame already in the producer's memory (as from a V4L2 buffer) delivered to 1
//! and to 3 consumers.
//!
//! iceoryx2: loan, one copy in, send, notify; each consumer reads in place (checksums one byte per cache
//! line) and acknowledges with its completion time. UDS: one write per consumer, one read in each.
//! `*_us` = last consumer done − producer start; `publish_us` = the producer's own time (loan, copy, send
//! and notify; or every write), which is what the producer pays per frame however many read it.

use crate::floors::WARMUP;
use crate::probe::PROBE;
use crate::probe::Probe;
use crate::roles::{
    RoleProcess, Transport, connect, cpu_arg, fresh_dir, fresh_instance, pin_self, read_full,
    ready, u64_at,
};
use crate::stats::{Latencies, Percentiles};
use anyhow::{Context, ensure};
use gaze_common::bus::{Bus, Instance, Ipc, run_waitset};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::msg::{Eye, FOURCC_YUYV, FrameHeader};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::io::Write;
use std::os::unix::net::UnixListener;
use std::path::Path;
use std::time::Duration;

/// Where the producer and the consumers run; `None` = unpinned.
#[derive(Debug, Clone, Copy)]
pub struct FramePlacement {
    pub name: &'static str,
    pub producer: Option<usize>,
    pub consumers: Option<usize>,
}

#[derive(Debug, Serialize)]
pub struct FrameCase {
    pub width: u32,
    pub height: u32,
    pub bytes: usize,
    pub consumers: u32,
    pub placement: &'static str,
    pub iceoryx2_us: Percentiles,
    pub uds_us: Percentiles,
    /// UDS p50 / iceoryx2 p50.
    pub uds_over_iceoryx2_p50: f64,
    pub publish_us: Publish,
}

#[derive(Debug, Serialize)]
pub struct Publish {
    pub iceoryx2: Percentiles,
    pub uds: Percentiles,
}

/// Delivery and publish times of one transport.
struct Timing {
    delivered: Percentiles,
    publish: Percentiles,
}

pub fn measure(
    placements: &[FramePlacement],
    allowed: &[usize],
    frames: u64,
    rate: f64,
) -> anyhow::Result<Vec<FrameCase>> {
    let mut cases = Vec::new();
    for p in placements {
        pin_self(p.producer, allowed)?;
        for (width, height) in [(320u32, 240u32), (1280, 720)] {
            // Not all zeros, so the checksum proves the bytes arrived.
            let bytes = (width * height * 2) as usize;
            let frame: Vec<u8> = (0..bytes).map(|i| (i * 7 % 251) as u8).collect();
            for consumers in [1u32, 3] {
                let run = Run {
                    frame: &frame,
                    consumers,
                    frames,
                    rate,
                    cpu: p.consumers,
                };
                let iox = run.iceoryx2(width, height)?;
                let uds = run.uds()?;
                cases.push(FrameCase {
                    width,
                    height,
                    bytes,
                    consumers,
                    placement: p.name,
                    uds_over_iceoryx2_p50: (uds.delivered.p50 / iox.delivered.p50 * 10.0).round()
                        / 10.0,
                    iceoryx2_us: iox.delivered,
                    uds_us: uds.delivered,
                    publish_us: Publish {
                        iceoryx2: iox.publish,
                        uds: uds.publish,
                    },
                });
            }
        }
        pin_self(None, allowed)?;
    }
    Ok(cases)
}

struct Run<'a> {
    frame: &'a [u8],
    consumers: u32,
    frames: u64,
    rate: f64,
    cpu: Option<usize>,
}

impl Run<'_> {
    fn consumer(&self, transport: Transport, index: u32, at: &str) -> anyhow::Result<RoleProcess> {
        RoleProcess::start(
            &[
                vec![
                    "frame-consumer".into(),
                    "--transport".into(),
                    transport.name().into(),
                    "--index".into(),
                    index.to_string(),
                    "--at".into(),
                    at.into(),
                ],
                cpu_arg(self.cpu),
            ]
            .concat(),
        )
    }

    /// Calls `deliver(seq, start_ns)` on the frame grid; it returns (published_ns, last consumer done_ns).
    fn paced(
        &self,
        mut deliver: impl FnMut(u64, u64) -> anyhow::Result<(u64, u64)>,
    ) -> anyhow::Result<Timing> {
        let n = self.frames as usize;
        let (mut delivered, mut publish) =
            (Latencies::with_capacity(n), Latencies::with_capacity(n));
        let period = (1e9 / self.rate) as u64;
        let mut next = now_ns() + period;
        for seq in 1..=self.frames + WARMUP {
            sleep_until_ns(next);
            next += period;
            let start = now_ns();
            let (published, done) = deliver(seq, start)?;
            if seq > WARMUP {
                delivered.record(start, done);
                publish.record(start, published);
            }
        }
        Ok(Timing {
            delivered: delivered.percentiles()?,
            publish: publish.percentiles()?,
        })
    }

    fn iceoryx2(&self, width: u32, height: u32) -> anyhow::Result<Timing> {
        let instance = fresh_instance()?;
        let bus = Bus::open(&instance, "producer")?;
        let publisher = bus.frame_publisher(Eye::Left, self.frame.len())?;
        let acks = bus.subscriber(&PROBE[2])?;
        let _consumers = (0..self.consumers)
            .map(|i| self.consumer(Transport::Iceoryx2, i, instance.name()))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let expected_sum = touch(self.frame);
        self.paced(|seq, start| {
            let header = FrameHeader {
                seq,
                t_ns: start,
                camera: 0,
                width,
                height,
                stride: width * 2,
                fourcc: FOURCC_YUYV,
                bytes_used: self.frame.len() as u32,
                ..Default::default()
            };
            publisher.send_slice(header, self.frame)?;
            let published = now_ns();
            let (mut done, mut last_ns) = (0, 0);
            while done < self.consumers {
                let ack = acks
                    .receive_timeout(Duration::from_secs(5))?
                    .with_context(|| {
                        format!(
                            "frame {seq}: {done} of {} consumers acknowledged",
                            self.consumers
                        )
                    })?;
                if ack.seq == seq {
                    ensure!(
                        ack.stamps_ns[1] == expected_sum,
                        "consumer {} read wrong bytes",
                        ack.sender
                    );
                    done += 1;
                    last_ns = last_ns.max(ack.stamps_ns[0]);
                }
            }
            Ok((published, last_ns))
        })
        .context("iceoryx2 frames")
    }

    fn uds(&self) -> anyhow::Result<Timing> {
        let dir = fresh_dir()?;
        let listener = UnixListener::bind(dir.join("frames.sock"))?;
        let at = dir.to_string_lossy().to_string();
        let mut procs = Vec::new();
        let mut socks = Vec::new();
        for i in 0..self.consumers {
            procs.push(self.consumer(Transport::Uds, i, &at)?);
            let (s, _) = listener.accept()?;
            s.set_read_timeout(Some(Duration::from_secs(5)))?;
            socks.push(s);
        }
        let expected_sum = touch(self.frame);
        let mut header = [0u8; 16];
        header[8..].copy_from_slice(&(self.frame.len() as u64).to_le_bytes());
        let timing = self
            .paced(|seq, _| {
                header[..8].copy_from_slice(&seq.to_le_bytes());
                for s in &mut socks {
                    s.write_all(&header)?;
                    s.write_all(self.frame)?;
                }
                let published = now_ns();
                let mut last_ns = 0;
                for s in &mut socks {
                    let mut ack = [0u8; 24];
                    ensure!(read_full(s, &mut ack)?, "a UDS consumer hung up");
                    ensure!(u64_at(&ack, 0) == seq, "ack out of order");
                    ensure!(
                        u64_at(&ack, 16) == expected_sum,
                        "consumer read wrong bytes"
                    );
                    last_ns = last_ns.max(u64_at(&ack, 8));
                }
                Ok((published, last_ns))
            })
            .context("UDS frames")?;
        drop(socks);
        for p in &mut procs {
            p.wait(Duration::from_secs(5))?;
        }
        let _ = std::fs::remove_dir_all(&dir);
        Ok(timing)
    }
}

/// A consumer's proof that it read the frame: a checksum of every 64th byte (one per cache line).
fn touch(pixels: &[u8]) -> u64 {
    pixels.iter().step_by(64).map(|&b| b as u64).sum()
}

pub fn consume_iceoryx2(instance: &Instance, index: u32) -> anyhow::Result<()> {
    let bus = Bus::open(instance, &format!("consumer{index}"))?;
    let frames = bus.frame_subscriber(Eye::Left)?;
    let acks = bus.publisher(&PROBE[2])?;
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _guard = ws
        .attach_notification(frames.listener())
        .map_err(|e| anyhow::anyhow!("attach: {e:?}"))?;
    ready();
    run_waitset(&ws, |_| -> anyhow::Result<()> {
        let mut failure = None;
        frames.drain(|h, pixels| {
            let sum = touch(pixels);
            let ack = Probe {
                seq: h.seq,
                t_ns: h.t_ns,
                stamps_ns: [now_ns(), sum, 0, 0, 0],
                sender: index,
                _pad: 0,
            };
            if let Err(e) = acks.send(ack) {
                failure.get_or_insert(e);
            }
        })?;
        failure.map_or(Ok(()), |e| Err(e.into()))
    })?;
    Ok(())
}

pub fn consume_uds(dir: &Path) -> anyhow::Result<()> {
    let mut sock = connect(&dir.join("frames.sock"))?;
    ready();
    let mut header = [0u8; 16];
    let mut pixels = Vec::new();
    while read_full(&mut sock, &mut header)? {
        pixels.resize(u64_at(&header, 8) as usize, 0);
        ensure!(read_full(&mut sock, &mut pixels)?, "frame cut short");
        let sum = touch(&pixels);
        let mut ack = [0u8; 24];
        ack[..8].copy_from_slice(&header[..8]);
        ack[8..16].copy_from_slice(&now_ns().to_le_bytes());
        ack[16..].copy_from_slice(&sum.to_le_bytes());
        sock.write_all(&ack)?;
    }
    Ok(())
}
