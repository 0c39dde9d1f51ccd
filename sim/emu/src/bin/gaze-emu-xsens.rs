//! gaze-emu-xsens: an emulated Xsens MTx on a pseudo-terminal (see `gaze_emu::xsens`), with a
//! deterministic motion and faults on demand. Publishes its counters on `health` as `emu-xsens`.

use anyhow::{Context, Result};
use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::ProcState;
use gaze_common::topics::HEALTH;
use gaze_emu::xsens::{EmuOptions, EmuStats, Fault, FaultPlan, SineMotion, spawn};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "Emulated Xsens MTx (MT binary protocol) on a pseudo-terminal")]
struct Cli {
    /// Symlink to create to the slave pty (e.g. RUN_DIR/imu.tty); replaced on every reopen.
    #[arg(long)]
    link: PathBuf,
    /// Inject a fault every N measurement slots (0: never).
    #[arg(long, default_value_t = 0)]
    fault_every: u64,
    /// Faults to inject in turn.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "garbage")]
    faults: Vec<Fault>,
    /// Length of a silence fault, in periods.
    #[arg(long, default_value_t = 6)]
    silence_slots: u64,
    /// Stop streaming after this many measurement slots (the line stays open, silent).
    #[arg(long)]
    frames: Option<u64>,
    /// Close the pty and open a new one once, after this many measurement slots.
    #[arg(long)]
    reopen_after: Option<u64>,
    /// Rotation of the standalone motion: amplitude in degrees and frequency in Hz.
    #[arg(long, default_value_t = 10.0)]
    amplitude_deg: f64,
    #[arg(long, default_value_t = 0.45)]
    freq_hz: f64,
}

fn counters(s: &EmuStats) -> [(&'static str, u64); 15] {
    [
        ("slots", s.slots),
        ("good", s.good),
        ("bad_checksum", s.bad_checksum),
        ("truncated", s.truncated),
        ("silenced", s.silenced),
        ("garbage_bytes", s.garbage_bytes),
        ("unsolicited", s.unsolicited),
        ("commands", s.commands),
        ("errors_sent", s.errors_sent),
        ("polled", s.polled),
        ("misframed_bytes", s.misframed_bytes),
        ("baud", s.baud as u64),
        ("write_timeouts", s.write_timeouts),
        ("overruns", s.overruns),
        ("reopens", s.reopens),
    ]
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, "emu-xsens")?;
    let health = bus.publisher(&HEALTH)?;
    let motion = SineMotion {
        amplitude_rad: cli.amplitude_deg.to_radians(),
        freq_hz: cli.freq_hz,
        ..SineMotion::default()
    };
    let opts = EmuOptions {
        link: cli.link.clone(),
        faults: FaultPlan {
            every: cli.fault_every,
            kinds: cli.faults,
            silence_slots: cli.silence_slots,
        },
        max_slots: cli.frames,
        reopen_after: cli.reopen_after,
    };
    let emu = spawn(opts, Box::new(motion))
        .with_context(|| format!("start the emulator at {}", cli.link.display()))?;
    let mut hb = Heartbeat::new("emu-xsens");
    // Heartbeats from this thread (iceoryx2 ports stay on the thread that made them); SIGINT/SIGTERM end it.
    while bus
        .node()
        .wait(Duration::from_nanos(HEARTBEAT_PERIOD_NS))
        .is_ok()
        && emu.is_running()
    {
        let _ = health.update_connections();
        health.send(hb.beat(ProcState::Running, 0, &counters(&emu.stats())))?;
    }
    let stats = emu.stop().context("emulator failed")?;
    health.send(hb.beat(ProcState::Stopped, 0, &counters(&stats)))?;
    let _ = std::fs::remove_file(&cli.link);
    tracing::info!(?stats, "xsens emulator stopped");
    Ok(())
}
