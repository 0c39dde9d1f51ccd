//! bench-motor-bus: bytes and wire time per control cycle on the Faulhaber bus, measured through the real
//! gaze-motor process against the emulated bus (paced at the real baud rate) for the 6-motor (eyes) and
//! 9-motor (eyes + neck) configurations, with every target changing every cycle (the worst case).
//!
//! The figures are gaze-motor's own measurements, from its `health` counters: bytes both ways on the line
//! (the status reads of its watch included), and the time from a cycle's first command byte to its last
//! reply byte. Writes `OUT/motor_bus.json`.

mod measure;

use anyhow::bail;
use clap::Parser;
use gaze_bench::round;
use gaze_eval::percentiles::Percentiles;
use gaze_test_support::bin_dir;
use measure::run;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    about = "Bytes and wire time per control cycle on the Faulhaber bus (gaze-motor + emulated bus)"
)]
struct Args {
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// Measured seconds per configuration (after a 1 s warm-up).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// The 6-motor (eyes) configuration.
    #[arg(long, default_value = "config/devices/motors-6.toml")]
    config6: PathBuf,
    /// The 9-motor (eyes + neck) configuration.
    #[arg(long, default_value = "config/devices/motors.toml")]
    config9: PathBuf,
    /// gaze-motor binary (default: beside this one).
    #[arg(long)]
    motor_bin: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let motor_bin = args
        .motor_bin
        .unwrap_or_else(|| bin_dir().join("gaze-motor"));
    if !motor_bin.exists() {
        bail!(
            "{} not found: build gaze-motor (scripts/bench does)",
            motor_bin.display()
        );
    }
    let mut results = Vec::new();
    for cfg in [&args.config6, &args.config9] {
        let m = run(cfg, &motor_bin, args.seconds)?;
        let (p50, p99) =
            Percentiles::of(&m.latency_us).map_or((f64::NAN, f64::NAN), |p| (p.p50, p.p99));
        println!(
            "motor-bus: {} motors at {} baud, {:.2} ms period: {:.1} bytes/cycle ({:.1} commands+queries, \
             emulator saw {:.1}), {:.3} ms wire time/cycle = {:.1}% of the period, {:.2} position reads/cycle, \
             {:.2} status reads/cycle; {} cycles; {}/{} commands executed; publish→last byte p50 {:.0} µs, \
             p99 {:.0} µs",
            m.motors,
            m.baud,
            m.period_ms,
            m.bus.bytes_per_cycle,
            m.tx_per_cycle,
            m.emu_bytes_per_cycle,
            m.bus.wire_ms_per_cycle,
            100.0 * m.bus.utilization,
            m.reads_per_cycle,
            m.status_per_cycle,
            m.bus.cycles,
            m.executed,
            m.sent,
            p50,
            p99,
        );
        results.push(m);
    }
    let configs: Vec<serde_json::Value> = results
        .iter()
        .map(|m| {
            serde_json::json!({
                "motors": m.motors,
                "bytes_per_cycle": m.bus.bytes_per_cycle,
                "wire_ms_per_cycle": m.bus.wire_ms_per_cycle,
                "utilization": m.bus.utilization,
            })
        })
        .collect();
    let json = serde_json::json!({
        "baud": results[0].baud,
        "period_ms": round(results[0].period_ms, 2),
        "configs": configs,
    });
    std::fs::create_dir_all(&args.out)?;
    let path = args.out.join("motor_bus.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")?;
    println!("motor-bus: wrote {}", path.display());
    Ok(())
}
