//! The transport floors under the pipeline: a raw two-hop relay, source → relay → sink, 64-byte probes.
//!
//! iceoryx2: event-driven through `gaze_common::topics` (publish + notify, WaitSet on the listener) exactly
//! as the pipeline's imu → fusion → motor hops are; no work in the relay but a receive stamp. UDS: the same
//! two hops over Unix stream sockets with blocking reads, as a user might build it. Latency = sink's
//! receive time − source's send time; `hops_us` splits it at the relay's stamp.

use crate::probe::PROBE;
use crate::probe::Probe;
use crate::roles::{
    RoleProcess, connect, cpu_arg, fresh_dir, fresh_instance, paced, pin_self, read_full, ready,
    u64_at,
};
use crate::stats::{HopCase, HopLatencies};
use anyhow::{Context, bail};
use gaze_common::bus::{Bus, Instance, Ipc, run_waitset};
use gaze_common::clock::now_ns;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::net::UnixListener;
use std::path::Path;
use std::time::Duration;

/// The first probes of a run connect and warm caches; they are not part of the floor.
pub const WARMUP: u64 = 20;

/// Where the three processes of a floor run: CPUs of (source, relay, sink), `None` = unpinned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FloorPlacement {
    pub name: &'static str,
    pub cpus: [Option<usize>; 3],
}

impl FloorPlacement {
    /// One CPU (a hop is a context switch), split (both hops cross CPUs), unpinned, and the pipeline's own
    /// placement (`pipeline`: the CPUs of imu, fusion, motor) when it is none of those.
    pub fn all(allowed: &[usize], pipeline: [Option<usize>; 3]) -> Vec<Self> {
        let last = *allowed.last().expect("at least one allowed CPU");
        let mut v = vec![FloorPlacement {
            name: "one_cpu",
            cpus: [Some(last); 3],
        }];
        if allowed.len() >= 2 {
            let other = allowed[allowed.len() - 2];
            v.push(FloorPlacement {
                name: "split",
                cpus: [Some(last), Some(other), Some(last)],
            });
        }
        v.push(FloorPlacement {
            name: "unpinned",
            cpus: [None; 3],
        });
        if !v.iter().any(|p| p.cpus == pipeline) {
            v.push(FloorPlacement {
                name: "pipeline",
                cpus: pipeline,
            });
        }
        v
    }
}

#[derive(Debug, Serialize)]
pub struct FloorResult {
    /// Measured with the pipeline's placement (the CPUs of imu → fusion → motor).
    pub p50: f64,
    pub p99: f64,
    pub placement: &'static str,
    /// Every placement measured, in the same run.
    pub by_placement: BTreeMap<&'static str, HopCase>,
}

/// Both floors in every placement; the headline is the placement equal to the pipeline's.
pub fn measure(
    allowed: &[usize],
    pipeline: [Option<usize>; 3],
    rate: f64,
    count: u64,
) -> anyhow::Result<(FloorResult, FloorResult)> {
    let mut ipc = BTreeMap::new();
    let mut uds = BTreeMap::new();
    let placements = FloorPlacement::all(allowed, pipeline);
    for p in &placements {
        pin_self(p.cpus[2], allowed)?;
        ipc.insert(p.name, ipc_floor(p.cpus, rate, count)?);
        uds.insert(p.name, uds_floor(p.cpus, rate, count)?);
        pin_self(None, allowed)?;
    }
    let headline = placements
        .iter()
        .find(|p| p.cpus == pipeline)
        .expect("all() includes the pipeline's placement")
        .name;
    let result = |by: BTreeMap<&'static str, HopCase>| FloorResult {
        p50: by[headline].total.p50,
        p99: by[headline].total.p99,
        placement: headline,
        by_placement: by,
    };
    Ok((result(ipc), result(uds)))
}

/// How long past the nominal duration a floor run may take before it is called stuck.
fn run_timeout(rate: f64, count: u64) -> Duration {
    Duration::from_secs_f64(count as f64 / rate + 10.0)
}

/// Starts a floor's source role: `count` probes (after the warm-up ones) at `rate` Hz.
fn start_source(
    role: &str,
    at: &[String],
    cpu: Option<usize>,
    rate: f64,
    count: u64,
) -> anyhow::Result<RoleProcess> {
    RoleProcess::start(
        &[
            &[role.to_string()],
            at,
            &["--rate".into(), rate.to_string()],
            &["--count".into(), (count + WARMUP).to_string()],
            &cpu_arg(cpu),
        ]
        .concat(),
    )
}

fn ipc_floor(cpus: [Option<usize>; 3], rate: f64, count: u64) -> anyhow::Result<HopCase> {
    let instance = fresh_instance()?;
    let bus = Bus::open(&instance, "sink")?;
    let sink = bus.subscriber(&PROBE[1])?;
    let at = ["--instance".to_string(), instance.name().to_string()];
    let _relay = RoleProcess::start(&[&["ipc-relay".into()], &at[..], &cpu_arg(cpus[1])].concat())?;
    let mut source = start_source("ipc-source", &at, cpus[0], rate, count)?;
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _guard = ws
        .attach_notification(sink.listener())
        .map_err(|e| anyhow::anyhow!("attach: {e:?}"))?;
    let mut lat = HopLatencies::with_capacity(count as usize);
    let mut last_seq = 0;
    let deadline = now_ns() + run_timeout(rate, count).as_nanos() as u64;
    while last_seq < count + WARMUP && now_ns() < deadline {
        let mut failure = None;
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| {
                    let drained = sink.drain(|p| {
                        let now = now_ns();
                        if p.seq > WARMUP {
                            lat.record(p.t_ns, p.stamps_ns[0], now);
                        }
                        last_seq = last_seq.max(p.seq);
                    });
                    if let Err(e) = drained {
                        failure = Some(e);
                    }
                    CallbackProgression::Continue
                },
                Duration::from_millis(500),
            )
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
        if let Some(e) = failure {
            return Err(e.into());
        }
        if matches!(
            r,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            bail!("interrupted");
        }
    }
    source.wait(Duration::from_secs(5))?;
    lat.case().context("iceoryx2 floor")
}

fn uds_floor(cpus: [Option<usize>; 3], rate: f64, count: u64) -> anyhow::Result<HopCase> {
    let dir = fresh_dir()?;
    let listener = UnixListener::bind(dir.join("sink.sock"))?;
    let at = ["--dir".to_string(), dir.to_string_lossy().to_string()];
    let mut relay =
        RoleProcess::start(&[&["uds-relay".into()], &at[..], &cpu_arg(cpus[1])].concat())?;
    let (mut input, _) = listener.accept()?;
    let mut source = start_source("uds-source", &at, cpus[0], rate, count)?;
    input.set_read_timeout(Some(run_timeout(rate, count)))?;
    let mut lat = HopLatencies::with_capacity(count as usize);
    let mut buf = [0u8; PROBE_BYTES];
    // The relay closes its end when the source has finished.
    while read_full(&mut input, &mut buf)? {
        let now = now_ns();
        if u64_at(&buf, 0) > WARMUP {
            lat.record(u64_at(&buf, 8), u64_at(&buf, 16), now);
        }
    }
    source.wait(Duration::from_secs(5))?;
    relay.wait(Duration::from_secs(5))?;
    let _ = std::fs::remove_dir_all(&dir);
    lat.case().context("UDS floor")
}

pub fn ipc_source(instance: &Instance, rate: f64, count: u64) -> anyhow::Result<()> {
    let bus = Bus::open(instance, "source")?;
    let publisher = bus.publisher(&PROBE[0])?;
    ready();
    paced(rate, count, |seq| {
        publisher.send(Probe {
            seq,
            t_ns: now_ns(),
            ..Default::default()
        })?;
        Ok(())
    })
}

pub fn ipc_relay(instance: &Instance) -> anyhow::Result<()> {
    let bus = Bus::open(instance, "relay")?;
    let sub = bus.subscriber(&PROBE[0])?;
    let publisher = bus.publisher(&PROBE[1])?;
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _guard = ws
        .attach_notification(sub.listener())
        .map_err(|e| anyhow::anyhow!("attach: {e:?}"))?;
    ready();
    run_waitset(&ws, |_| -> anyhow::Result<()> {
        let mut failure = None;
        sub.drain(|p| {
            // The one thing the relay does besides forwarding: stamp the hop.
            let p = Probe {
                stamps_ns: [now_ns(), 0, 0, 0, 0],
                ..p
            };
            if let Err(e) = publisher.send(p) {
                failure.get_or_insert(e);
            }
        })?;
        failure.map_or(Ok(()), |e| Err(e.into()))
    })?;
    Ok(())
}

const PROBE_BYTES: usize = std::mem::size_of::<Probe>();

pub fn uds_source(dir: &Path, rate: f64, count: u64) -> anyhow::Result<()> {
    let mut out = connect(&dir.join("relay.sock"))?;
    ready();
    paced(rate, count, |seq| {
        let mut b = [0u8; PROBE_BYTES];
        b[..8].copy_from_slice(&seq.to_le_bytes());
        b[8..16].copy_from_slice(&now_ns().to_le_bytes());
        out.write_all(&b)?;
        Ok(())
    })
}

pub fn uds_relay(dir: &Path) -> anyhow::Result<()> {
    let mut out = connect(&dir.join("sink.sock"))?;
    let listener = UnixListener::bind(dir.join("relay.sock"))?;
    ready();
    let (mut input, _) = listener.accept()?;
    let mut buf = [0u8; PROBE_BYTES];
    // Until the source closes its end.
    while read_full(&mut input, &mut buf)? {
        buf[16..24].copy_from_slice(&now_ns().to_le_bytes());
        out.write_all(&buf)?;
    }
    Ok(())
}
