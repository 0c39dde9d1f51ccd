//! What the flush and sync policy costs the writer thread: one second of a running set's records (60 Hz
//! IMU, commands, motor states and truth, 15 Hz observations, 7 heartbeating processes, 2 frames/s per
//! camera) written, then flushed (chunk closed, loss counts, handed to the kernel), and every fifth second
//! synced, as `writer::run` does with the defaults, with the transforms of config/view.toml's frames as the
//! set's recorder writes them. Prints per-second figures; not a test.
//!
//! `cargo run --release -p gaze-recorder --example durability_cost [DIR] [SECONDS]` (default: the temp
//! dir, 30 s of records).

use gaze_common::health::Heartbeat;
use gaze_common::msg::*;
use gaze_present::frames::FramesOfView;
use gaze_recorder::channel::{Channel, Record};
use gaze_recorder::loss::LossCounters;
use gaze_recorder::writer::McapSink;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

fn second_of_records(s: u64) -> Vec<Record> {
    let t0 = s * 1_000_000_000;
    let mut out = Vec::new();
    for i in 0..60u64 {
        let seq = s * 60 + i;
        let t_ns = t0 + i * 16_666_667;
        out.push(Record::Imu(ImuSample {
            seq,
            t_ns,
            ..Default::default()
        }));
        out.push(Record::EyeCommand(EyeCommand {
            seq,
            t_ns,
            ..Default::default()
        }));
        out.push(Record::MotorState(MotorState {
            seq,
            t_ns,
            ..Default::default()
        }));
        out.push(Record::Truth(Truth {
            seq,
            t_ns,
            ..Default::default()
        }));
        if i % 4 == 0 {
            out.push(Record::Target(TargetObs {
                seq,
                t_ns,
                ..Default::default()
            }));
        }
        if i % 6 == 0 {
            for p in [
                "sim",
                "imu",
                "motor",
                "tracker",
                "fusion",
                "supervisor",
                "recorder",
            ] {
                let mut h = Heartbeat::new(p).beat(ProcState::Running, 0, &[("n", seq)]);
                h.t_ns = t_ns;
                out.push(Record::Health(h));
            }
        }
        if i % 30 == 0 {
            for eye in Eye::BOTH {
                out.push(Record::Frame {
                    eye,
                    header: FrameHeader {
                        seq,
                        t_ns,
                        ..FrameHeader::yuyv(320, 240)
                    },
                    pixels: vec![(seq % 251) as u8; 320 * 240 * 2],
                });
            }
        }
    }
    out
}

fn summary(what: &str, mut v: Vec<Duration>) {
    v.sort();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!(
        "{what:28} p50 {:9.1} µs  max {:9.1} µs  ({} calls)",
        us(v[v.len() / 2]),
        us(*v.last().unwrap()),
        v.len()
    );
}

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = args.next().map_or_else(std::env::temp_dir, Into::into);
    let seconds: u64 = args.next().map_or(30, |s| s.parse().expect("SECONDS"));
    let path = dir.join(format!("durability-cost-{}.mcap", std::process::id()));
    let view = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/view.toml");
    let frames = gaze_common::config::load::<FramesOfView>(view.as_ref())
        .unwrap()
        .frames;
    let (mut sink, path) = McapSink::create(&path, &BTreeMap::new(), Some(frames)).unwrap();
    let loss = LossCounters::new();
    let (mut writes, mut flushes, mut syncs) = (Vec::new(), Vec::new(), Vec::new());
    let mut records = 0;
    for s in 0..seconds {
        let batch = second_of_records(s);
        records += batch.len();
        let t = Instant::now();
        for r in &batch {
            sink.write(r).unwrap();
        }
        writes.push(t.elapsed());
        // A counted loss now and then, as a running set has: the flush then writes a loss record too.
        if s % 10 == 3 {
            loss.add_gaps(Channel::Imu, 1);
        }
        let t = Instant::now();
        sink.flush(&loss.snapshot()).unwrap();
        flushes.push(t.elapsed());
        if s % 5 == 4 {
            let t = Instant::now();
            sink.sync().unwrap();
            syncs.push(t.elapsed());
        }
    }
    sink.finish(&loss.snapshot()).unwrap();
    let size = std::fs::metadata(&path).unwrap().len();
    println!(
        "{seconds} s of records ({records}, {:.1} MB, {:.0} kB/s) in {}",
        size as f64 / 1e6,
        size as f64 / 1e3 / seconds as f64,
        path.display()
    );
    let bytes = std::fs::read(&path).unwrap();
    let mut per_topic: BTreeMap<String, usize> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *per_topic.entry(m.channel.topic.clone()).or_default() += m.data.len();
    }
    for (topic, n) in per_topic {
        println!("{topic:28} {:8.1} kB/s", n as f64 / 1e3 / seconds as f64);
    }
    summary("write 1 s of records", writes);
    summary("flush (every 1 s)", flushes.clone());
    summary("sync_data (every 5 s)", syncs.clone());
    let mean = |v: &[Duration]| v.iter().sum::<Duration>().as_secs_f64() / v.len() as f64;
    println!(
        "policy cost: {:.2} ms of writer-thread time per second of recording",
        1e3 * (mean(&flushes) + mean(&syncs) / 5.0)
    );
    std::fs::remove_file(&path).unwrap();
}
