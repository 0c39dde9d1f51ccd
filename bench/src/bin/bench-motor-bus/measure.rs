//! One configuration measured: gaze-motor started against the emulated bus, every target changing every
//! cycle, and its own health counters read before and after.

use anyhow::Context;
use gaze_bench::{MotorBus, next_health};
use gaze_common::bus::{Bus, Instance, Sub};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::msg::{
    EyeAngles, EyeCommand, Health, MotorState, NeckCommand, joint_status, motor_outcome,
};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, NECK_COMMAND};
use gaze_emu::faulhaber::{EmuConfig, FaulhaberBus};
use gaze_motor::config::MotorConfig;
use gaze_test_support::{ChildGuard, ScratchInstance};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// What one configuration measured.
pub struct Measured {
    pub motors: usize,
    pub baud: u32,
    pub period_ms: f64,
    pub bus: MotorBus,
    pub tx_per_cycle: f64,
    pub emu_bytes_per_cycle: f64,
    pub reads_per_cycle: f64,
    /// Status registers (`OST`, `CST`) the emulator was asked for, per cycle.
    pub status_per_cycle: f64,
    pub executed: usize,
    pub sent: usize,
    pub latency_us: Vec<f64>,
}

fn latest_motor_health(sub: &Sub<Health>, wait: Duration) -> anyhow::Result<Health> {
    next_health(sub, gaze_motor::service::PROCESS, wait)
}

pub fn run(cfg_path: &Path, motor_bin: &Path, seconds: f64) -> anyhow::Result<Measured> {
    let cfg: MotorConfig = gaze_common::config::load(cfg_path)?;
    let motors = cfg.nodes.len();
    let emu = FaulhaberBus::start(EmuConfig::from_motor_config(&cfg), None)?;
    // Before the ports and gaze-motor: dropped after them, it removes the instance's domain segment.
    let inst = ScratchInstance::new("bmb")?;
    let bus = Bus::open(&inst, "bench-motor-bus")?;
    let eye = bus.publisher(&EYE_COMMAND)?;
    let neck = bus.publisher(&NECK_COMMAND)?;
    let states = bus.subscriber(&MOTOR_STATE)?;
    let health = bus.subscriber(&HEALTH)?;
    let mut motor = ChildGuard::new(
        Command::new(motor_bin)
            .arg("--config")
            .arg(cfg_path)
            .arg("--port")
            .arg(emu.path())
            .env(Instance::ENV, inst.name())
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", motor_bin.display()))?,
    );
    latest_motor_health(&health, Duration::from_secs(20))?;

    let period_ns = cfg.period_ns();
    let has_neck = cfg.nodes.iter().any(|n| n.joint < 3);
    let warmup = (1e9 / period_ns as f64) as u64;
    let total = warmup + (seconds * 1e9 / period_ns as f64) as u64;
    let mut start: Option<(Health, gaze_emu::faulhaber::EmuStats)> = None;
    let (mut executed, mut sent, mut reads, mut tx) = (0usize, 0usize, 0usize, 0u64);
    let mut latency_us = Vec::new();
    let mut collect = |s: MotorState, measuring: bool| {
        if measuring && s.outcome == motor_outcome::EXECUTED {
            executed += 1;
            // Every byte on the line, queries included.
            tx += u64::from(s.bytes_written);
            reads += s
                .joints
                .iter()
                .filter(|j| j.status & joint_status::FRESH != 0)
                .count();
            if let Some(ns) = s.wire_to_wire_ns() {
                latency_us.push(ns as f64 / 1e3);
            }
        }
    };
    let mut next = now_ns();
    for k in 0..total {
        if k == warmup {
            std::thread::sleep(Duration::from_millis(250));
            states.drain(|s| collect(s, false))?;
            start = Some((
                latest_motor_health(&health, Duration::from_secs(2))?,
                emu.stats(),
            ));
            // Back on the 60 Hz grid from now: no burst to catch up the pause.
            next = now_ns();
        }
        // A 0.5 Hz sine on every joint, each with its own phase: every target changes every cycle.
        let t = k as f64 * period_ns as f64 / 1e9;
        let a = |j: usize| 0.2 * (std::f64::consts::TAU * 0.5 * t + j as f64).sin();
        if has_neck {
            neck.send(NeckCommand {
                seq: k + 1,
                t_ns: now_ns(),
                angles: [a(0), a(1), a(2)],
            })?;
        }
        let eyes = [3, 6].map(|b| EyeAngles {
            angles: [a(b), a(b + 1), a(b + 2)],
            rates: [0.0; 3],
        });
        eye.send(EyeCommand {
            seq: k + 1,
            t_ns: now_ns(),
            origin_imu_seq: k + 1,
            published_ns: now_ns(),
            mode: 0,
            _pad: 0,
            eyes,
        })?;
        if k >= warmup {
            sent += 1;
        }
        let measuring = k >= warmup;
        states.drain(|s| collect(s, measuring))?;
        next += period_ns;
        sleep_until_ns(next);
    }
    std::thread::sleep(Duration::from_millis(250));
    states.drain(|s| collect(s, true))?;
    let (h0, e0) = start.context("no warm-up")?;
    let h1 = latest_motor_health(&health, Duration::from_secs(2))?;
    let e1 = emu.stats();
    let pid = motor.id().to_string();
    let _ = Command::new("kill").args(["-TERM", &pid]).status();
    let _ = motor.wait();

    let period_ms = period_ns as f64 / 1e6;
    let bus = MotorBus::between(&h0, &h1, period_ms)?;
    let per = |v: u64| v as f64 / bus.cycles as f64;
    Ok(Measured {
        motors,
        baud: cfg.baud,
        period_ms,
        bus,
        tx_per_cycle: tx as f64 / executed.max(1) as f64,
        emu_bytes_per_cycle: per((e1.rx_bytes + e1.tx_bytes) - (e0.rx_bytes + e0.tx_bytes)),
        reads_per_cycle: reads as f64 / executed.max(1) as f64,
        status_per_cycle: per(e1.status_queries - e0.status_queries),
        executed,
        sent,
        latency_us,
    })
}
