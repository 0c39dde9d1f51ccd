//! gaze-emu-faulhaber: an emulated Faulhaber MCDC 3003 bus on a pseudo-terminal, with the drives a motor
//! configuration expects (just powered up: every counter at 0). Faults on demand, one per line on stdin:
//! `garbage [TEXT]`, `silence N`, `answer N`, `overtemp N`, `cool N`, `power-cycle N`, `current-limit N`,
//! `current-ok N` (N = node number). Runs until SIGTERM or SIGINT, then removes its link.

use anyhow::Context;
use clap::Parser;
use gaze_emu::faulhaber::{EmuConfig, FaulhaberBus, Fault};
use gaze_motor::config::MotorConfig;
use std::io::BufRead;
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

fn parse_fault(line: &str) -> Option<Fault> {
    let mut words = line.split_whitespace();
    let verb = words.next()?;
    if verb == "garbage" {
        let text: Vec<&str> = words.collect();
        let bytes = if text.is_empty() {
            b"\x00\xff#garbage\r\n".to_vec()
        } else {
            text.join(" ").into_bytes()
        };
        return Some(Fault::Garbage(bytes));
    }
    let node: u8 = words.next()?.parse().ok()?;
    match verb {
        "silence" => Some(Fault::Silence(node)),
        "answer" => Some(Fault::Answer(node)),
        "overtemp" => Some(Fault::Overtemperature(node)),
        "cool" => Some(Fault::Cool(node)),
        "power-cycle" => Some(Fault::PowerCycle(node)),
        "current-limit" => Some(Fault::CurrentLimit(node)),
        "current-ok" => Some(Fault::CurrentNormal(node)),
        _ => None,
    }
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
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            match parse_fault(&line) {
                Some(f) => {
                    tracing::info!(?f, "fault injected");
                    if let Some(bus) = faults.upgrade() {
                        bus.inject(f);
                    }
                }
                None if line.trim().is_empty() => {}
                None => tracing::warn!(
                    line,
                    "unknown fault; use garbage, silence, answer, overtemp, cool, power-cycle, \
                     current-limit or current-ok"
                ),
            }
        }
    });
    let sig = wait_for_stop(&signals);
    let stats = bus.stats();
    tracing::info!(signal = sig, ?stats, "stopping");
    // Dropping the bus stops its thread and removes the link; the stdin thread ends with the process.
    drop(bus);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fault_has_its_line() {
        for (line, fault) in [
            ("silence 2", Fault::Silence(2)),
            ("answer 2", Fault::Answer(2)),
            ("overtemp 3", Fault::Overtemperature(3)),
            ("cool 3", Fault::Cool(3)),
            ("power-cycle 4", Fault::PowerCycle(4)),
            ("current-limit 5", Fault::CurrentLimit(5)),
            ("current-ok 5", Fault::CurrentNormal(5)),
            ("garbage 12 x", Fault::Garbage(b"12 x".to_vec())),
        ] {
            assert_eq!(parse_fault(line), Some(fault), "{line}");
        }
        assert_eq!(parse_fault("power-cycle"), None, "a node is needed");
        assert_eq!(parse_fault("explode 1"), None);
    }
}
