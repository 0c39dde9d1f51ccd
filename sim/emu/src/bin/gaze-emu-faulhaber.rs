//! gaze-emu-faulhaber: an emulated Faulhaber MCDC 3003 bus on a pseudo-terminal, with the drives a motor
//! configuration expects (just powered up: every counter at 0). Faults on demand, one per line on stdin
//! (`gaze_emu::faulhaber::fault_lines`: `power-cycle 2`, `overtemp 3`, ...). Runs until SIGTERM or SIGINT,
//! then removes its link.

use anyhow::Context;
use clap::Parser;
use gaze_emu::faulhaber::{EmuConfig, FaulhaberBus, fault_lines};
use gaze_motor::config::MotorConfig;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Emulated Faulhaber MCDC 3003 bus on a pseudo-terminal")]
struct Args {
    /// The motor configuration whose drives to emulate (addresses, joints, counts per radian, baud).
    #[arg(long, default_value = "config/devices/motors.toml")]
    config: PathBuf,
    /// Emulate only the first N drives of the configuration.
    #[arg(long)]
    motors: Option<usize>,
    /// Line rate, bit/s (default: the configuration's).
    #[arg(long)]
    baud: Option<u32>,
    /// Stable path to the pty, e.g. RUN_DIR/motors.tty.
    #[arg(long)]
    link: Option<PathBuf>,
}

/// Blocks SIGTERM and SIGINT in every thread (call before spawning any) so `wait_for_stop` can take them.
fn block_stop_signals() -> libc::sigset_t {
    // SAFETY: plain signal-set manipulation on a zeroed sigset_t.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
        set
    }
}

fn wait_for_stop(set: &libc::sigset_t) -> i32 {
    let mut sig = 0;
    // SAFETY: `set` is a valid, blocked signal set.
    unsafe { libc::sigwait(set, &mut sig) };
    sig
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let signals = block_stop_signals();
    let motor: MotorConfig = gaze_common::config::load(&args.config)?;
    let mut cfg = EmuConfig::from_motor_config(&motor);
    if let Some(n) = args.motors {
        cfg.nodes.truncate(n);
    }
    if let Some(b) = args.baud {
        cfg.baud = b;
    }
    let (baud, drives) = (cfg.baud, cfg.nodes.len());
    let bus = FaulhaberBus::start(cfg, args.link.as_deref()).context("starting the bus")?;
    tracing::info!(pty = %bus.path().display(), link = ?args.link, baud, drives, "faulhaber bus up");
    println!("{}", bus.path().display());

    let bus = std::sync::Arc::new(bus);
    // Weak: the bus drops (and removes its link) when main lets go, while this thread still waits on stdin.
    let faults = std::sync::Arc::downgrade(&bus);
    std::thread::spawn(move || fault_lines::serve(std::io::stdin().lock(), faults));
    let sig = wait_for_stop(&signals);
    let stats = bus.stats();
    tracing::info!(signal = sig, ?stats, "stopping");
    // Dropping the bus stops its thread and removes the link; the stdin thread ends with the process.
    drop(bus);
    Ok(())
}
