//! `scripts/bench pipeline [--seconds N] [--out DIR]` → `DIR/bench.json`: how fast the pipeline is against
//! what this machine allows, measured with the simulated set running (both cameras streaming, recorder on).
//!
//! 1. The set (`--set`, default config/sim.toml) runs `--experiment` under gaze-supervisor in each
//!    placement (`pipeline::SetPlacement`: as configured, one CPU, split, unpinned, no FIFO, idle CPUs
//!    sleeping instead of polling), one live run
//!    each. A window of `--pipeline-seconds` measures every executed command's wire-to-wire latency (IMU
//!    frame's last byte in gaze-imu → command's last byte written in gaze-motor) and its two stages, each
//!    process's CPU, memory and placement, the motor bus and deadline misses.
//! 2. In the configured run, after its window and under the running pipeline, the transport floors
//!    (`floors`: iceoryx2 and UDS two-hop relays, in every placement; the headline is the one equal to the
//!    pipeline's imu → fusion → motor CPUs) and frame transport (`frames`: 320×240 and 1280×720 YUYV to 1
//!    and 3 consumers, placed as the cameras and their consumers are, and unpinned).
//!
//! The top-level pipeline fields are the configured placement's; `pipeline_by_placement` compares them all,
//! and `targets` checks the performance targets (docs/performance.md) against what was measured.

mod floors;
mod frames;
mod pipeline;
mod probe;
mod roles;
mod stats;

use crate::probe::Probe;
use anyhow::{Context, ensure};
use clap::{Parser, Subcommand};
use floors::FloorResult;
use frames::{FrameCase, FramePlacement};
use gaze_bench::{MotorBus, round};
use gaze_common::rt::allowed_cpus;
use pipeline::{
    DeadlineMisses, LiveSpec, ProcPlacement, Rss, SetFile, SetPlacement, Stages, Window,
};
use serde::Serialize;
use stats::Percentiles;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    about = "Latency and cost of the gaze pipeline against the transport floors of this machine",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    role: Option<RoleCmd>,
    /// Seconds per floor measurement (each placement, each transport).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Probe rate of the floor relays, Hz (the pipeline runs at 60; faster gives more samples per second
    /// while still letting the CPUs go idle between probes, as they do in the pipeline).
    #[arg(long, default_value_t = 200.0)]
    rate: f64,
    /// Frames per frame-transport case.
    #[arg(long, default_value_t = 150)]
    frames: u64,
    /// Frame rate of the frame-transport cases, Hz.
    #[arg(long, default_value_t = 30.0)]
    frame_rate: f64,
    /// Output directory for bench.json (and the placements' set files and logs).
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// The experiment the live set runs (config/experiments/NAME.toml).
    #[arg(long, default_value = "avor-roll")]
    experiment: String,
    /// Fusion scheme of the live set.
    #[arg(long, default_value = "best")]
    scheme: String,
    /// The process set whose placements are measured.
    #[arg(long, default_value = "config/sim.toml")]
    set: PathBuf,
    /// Measured seconds of the running pipeline in each placement.
    #[arg(long, default_value_t = 30.0)]
    pipeline_seconds: f64,
    /// Placements to compare with the configured one.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "one-cpu,split,unpinned,no-fifo,idle-sleep"
    )]
    placements: Vec<SetPlacement>,
}

#[derive(Subcommand)]
enum RoleCmd {
    /// Internal: one process of a measurement.
    #[command(hide = true)]
    Role {
        #[command(subcommand)]
        role: roles::Role,
    },
}

/// The pipeline in one placement, for comparison.
#[derive(Debug, Serialize)]
struct PlacementSummary {
    wire_to_wire_us: Percentiles,
    stages_us: Stages,
    control_cpu_percent: f64,
    deadline_misses: u64,
    restarts: u32,
    /// What the kernel held the CPUs' wake-up latency to, µs (0 = idle CPUs poll).
    cpu_wake_latency_us: Option<i32>,
    /// CPUs each process was allowed, and its policy.
    processes: BTreeMap<String, String>,
}

impl PlacementSummary {
    fn of(w: &Window) -> Self {
        Self {
            wire_to_wire_us: w.wire_to_wire_us,
            stages_us: w.stages_us.clone(),
            control_cpu_percent: w.control_cpu_percent,
            deadline_misses: w.deadline_misses.total,
            restarts: w.restarts,
            cpu_wake_latency_us: w.cpu_wake_latency_us,
            processes: w
                .placement
                .iter()
                .map(|(n, p)| {
                    let prio = if p.rt_priority > 0 {
                        format!(" {}", p.rt_priority)
                    } else {
                        String::new()
                    };
                    (
                        n.clone(),
                        format!("cpus {} {}{prio}", p.cpus_allowed, p.policy),
                    )
                })
                .collect(),
        }
    }
}

/// The target bound on the wire-to-wire p99, µs (docs/performance.md).
const WIRE_TO_WIRE_P99_TARGET_US: f64 = 200.0;

/// A measured figure against its target.
#[derive(Debug, Serialize)]
struct Target {
    value: f64,
    target: f64,
    /// `le`: value ≤ target; `ge`: value ≥ target.
    sense: &'static str,
    met: bool,
}

impl Target {
    fn le(value: f64, target: f64) -> Self {
        Self {
            value: round(value, 3),
            target,
            sense: "le",
            met: value <= target,
        }
    }

    fn ge(value: f64, target: f64) -> Self {
        Self {
            value: round(value, 3),
            target,
            sense: "ge",
            met: value >= target,
        }
    }
}

#[derive(Debug, Serialize)]
struct BenchJson {
    wire_to_wire_us: Percentiles,
    stages_us: Stages,
    ipc_floor_us: FloorResult,
    uds_floor_us: FloorResult,
    frame_transport: Vec<FrameCase>,
    cpu_percent: BTreeMap<String, f64>,
    /// imu + tracker + fusion + motor.
    control_cpu_percent: f64,
    rss_kib: BTreeMap<String, Rss>,
    motor_bus: MotorBus,
    deadline_misses: DeadlineMisses,
    placement: BTreeMap<String, ProcPlacement>,
    pipeline_by_placement: BTreeMap<&'static str, PlacementSummary>,
    /// The placement with the lowest wire-to-wire p50 among those that meet the p99 target (the p99 of a
    /// 30 s window moves by tens of µs from run to run on this machine; the p50 does not), or with the
    /// lowest p99 if none does.
    best_placement: &'static str,
    targets: BTreeMap<&'static str, Target>,
    conditions: Conditions,
}

#[derive(Debug, Serialize)]
struct Conditions {
    allowed_cpus: Vec<usize>,
    set: PathBuf,
    experiment: String,
    scheme: String,
    pipeline_seconds: f64,
    seconds_per_floor: f64,
    probe_rate_hz: f64,
    probe_bytes: usize,
    frames_per_case: u64,
    frame_rate_hz: f64,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    if let Some(RoleCmd::Role { role }) = cli.role {
        return roles::run(role);
    }
    ensure!(
        cli.seconds > 0.0 && cli.rate > 0.0 && cli.frame_rate > 0.0 && cli.pipeline_seconds > 0.0,
        "durations and rates must be > 0"
    );
    ensure!(cli.frames > 0, "--frames must be > 0");
    let allowed = allowed_cpus().context("reading the CPU affinity mask")?;
    let set = SetFile::load(&cli.set)?;
    let motor_period_ms = {
        let cfg: gaze_motor::config::MotorConfig =
            gaze_common::config::load(std::path::Path::new("config/devices/motors.toml"))?;
        cfg.period_ns() as f64 / 1e6
    };
    let count = (cli.seconds * cli.rate).ceil() as u64;
    let frame_placements = [
        FramePlacement {
            name: "pipeline",
            producer: set.cpu_of("sim"),
            consumers: set.cpu_of("tracker"),
        },
        FramePlacement {
            name: "unpinned",
            producer: None,
            consumers: None,
        },
    ];
    // Warm-up before a window (the fusion settles, the recorder opens its file), and the transport phase.
    let warmup = std::time::Duration::from_secs(3);
    let n_floor_placements =
        floors::FloorPlacement::all(&allowed, set.hot_path_cpus()).len() as f64;
    let transport_s = n_floor_placements * 2.0 * ((count + floors::WARMUP) as f64 / cli.rate + 2.0)
        + 8.0 * ((cli.frames + floors::WARMUP) as f64 / cli.frame_rate + 1.5);

    let mut placements = vec![SetPlacement::Configured];
    placements.extend(
        cli.placements
            .iter()
            .filter(|p| **p != SetPlacement::Configured),
    );
    placements.dedup();
    let mut windows = BTreeMap::new();
    let mut transport = None;
    for p in placements {
        if p == SetPlacement::Split && allowed.len() < 2 {
            println!(
                "pipeline {}: not measured (needs 2 CPUs; allowed {allowed:?})",
                p.name()
            );
            continue;
        }
        let with_transport = p == SetPlacement::Configured;
        let spec = LiveSpec {
            set: &set.write_variant(p, &allowed, &cli.out.join("sets"))?,
            experiment: &cli.experiment,
            scheme: &cli.scheme,
            duration_s: warmup.as_secs_f64()
                + cli.pipeline_seconds
                + if with_transport { transport_s } else { 0.0 }
                + 10.0,
            log: cli.out.join(format!("live-{}.log", p.name())),
        };
        println!(
            "pipeline {}: starting the simulated set ({}, {})",
            p.name(),
            cli.experiment,
            cli.scheme
        );
        let (window, figures) = pipeline::during_live_run(&spec, |instance| {
            std::thread::sleep(warmup);
            let window = pipeline::measure_window(instance, cli.pipeline_seconds, motor_period_ms)?;
            print_window(p, &window);
            let figures = if with_transport {
                println!("transport floors and frames under the running pipeline");
                Some((
                    floors::measure(&allowed, set.hot_path_cpus(), cli.rate, count)?,
                    frames::measure(&frame_placements, &allowed, cli.frames, cli.frame_rate)?,
                ))
            } else {
                None
            };
            Ok((window, figures))
        })
        .with_context(|| format!("placement {}", p.name()))?;
        if figures.is_some() {
            transport = figures;
        }
        windows.insert(p, window);
    }
    let ((ipc, uds), frame_transport) =
        transport.context("the configured run measured no floors")?;
    let configured = windows
        .remove(&SetPlacement::Configured)
        .context("no configured run")?;
    let mut by_placement: BTreeMap<&'static str, PlacementSummary> = windows
        .iter()
        .map(|(p, w)| (p.name(), PlacementSummary::of(w)))
        .collect();
    by_placement.insert(
        SetPlacement::Configured.name(),
        PlacementSummary::of(&configured),
    );
    let meets = |s: &PlacementSummary| s.wire_to_wire_us.p99 <= WIRE_TO_WIRE_P99_TARGET_US;
    let best_placement = by_placement
        .iter()
        .filter(|(_, s)| meets(s))
        .min_by(|a, b| a.1.wire_to_wire_us.p50.total_cmp(&b.1.wire_to_wire_us.p50))
        .or_else(|| {
            by_placement
                .iter()
                .min_by(|a, b| a.1.wire_to_wire_us.p99.total_cmp(&b.1.wire_to_wire_us.p99))
        })
        .map(|(n, _)| *n)
        .expect("the configured run is there");

    let targets = targets(&configured, &ipc, &frame_transport);
    let json = BenchJson {
        wire_to_wire_us: configured.wire_to_wire_us,
        stages_us: configured.stages_us,
        ipc_floor_us: ipc,
        uds_floor_us: uds,
        frame_transport,
        cpu_percent: configured.cpu_percent,
        control_cpu_percent: configured.control_cpu_percent,
        rss_kib: configured.rss_kib,
        motor_bus: configured.motor_bus,
        deadline_misses: configured.deadline_misses,
        placement: configured.placement,
        pipeline_by_placement: by_placement,
        best_placement,
        targets,
        conditions: Conditions {
            allowed_cpus: allowed,
            set: cli.set.clone(),
            experiment: cli.experiment.clone(),
            scheme: cli.scheme.clone(),
            pipeline_seconds: cli.pipeline_seconds,
            seconds_per_floor: cli.seconds,
            probe_rate_hz: cli.rate,
            probe_bytes: std::mem::size_of::<Probe>(),
            frames_per_case: cli.frames,
            frame_rate_hz: cli.frame_rate,
        },
    };
    print_summary(&json);
    std::fs::create_dir_all(&cli.out).with_context(|| format!("creating {}", cli.out.display()))?;
    let path = cli.out.join("bench.json");
    std::fs::write(&path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

/// The performance targets (docs/performance.md). Frame transport is judged in the pipeline's placement.
fn targets(w: &Window, ipc: &FloorResult, frames: &[FrameCase]) -> BTreeMap<&'static str, Target> {
    let mut t = BTreeMap::new();
    t.insert(
        "wire_to_wire_p50_over_ipc_floor_p50",
        Target::le(w.wire_to_wire_us.p50 / ipc.p50, 3.0),
    );
    t.insert(
        "wire_to_wire_p99_us",
        Target::le(w.wire_to_wire_us.p99, WIRE_TO_WIRE_P99_TARGET_US),
    );
    t.insert(
        "control_cpu_percent",
        Target::le(w.control_cpu_percent, 10.0),
    );
    let case = |width: u32, consumers: u32| {
        frames
            .iter()
            .find(|c| c.placement == "pipeline" && c.width == width && c.consumers == consumers)
    };
    for (width, ratio_key, publish_key, delivery_key) in [
        (
            320,
            "frames_320x240_3_consumers_uds_over_iceoryx2",
            "frames_320x240_iceoryx2_publish_3_over_1_consumer",
            "frames_320x240_iceoryx2_delivery_3_over_1_consumer",
        ),
        (
            1280,
            "frames_1280x720_3_consumers_uds_over_iceoryx2",
            "frames_1280x720_iceoryx2_publish_3_over_1_consumer",
            "frames_1280x720_iceoryx2_delivery_3_over_1_consumer",
        ),
    ] {
        if let (Some(one), Some(three)) = (case(width, 1), case(width, 3)) {
            t.insert(ratio_key, Target::ge(three.uds_over_iceoryx2_p50, 3.0));
            // "Flat in the number of consumers": three cost at most a quarter more than one (UDS, a write
            // and a read per consumer, grows about threefold). Judged on what the producer pays per frame,
            // and, stricter, on delivery to the last consumer (each consumer is still a wake-up).
            t.insert(
                publish_key,
                Target::le(
                    three.publish_us.iceoryx2.p50 / one.publish_us.iceoryx2.p50,
                    1.25,
                ),
            );
            t.insert(
                delivery_key,
                Target::le(three.iceoryx2_us.p50 / one.iceoryx2_us.p50, 1.25),
            );
        }
    }
    t
}

fn print_window(p: SetPlacement, w: &Window) {
    let s = &w.stages_us;
    println!(
        "pipeline {:10} wire-to-wire p50 {:6.1} p99 {:6.1} max {:7.1} µs (n {}); imu→command p50 {:.1} \
         p99 {:.1}, command→wire p50 {:.1} p99 {:.1}; control CPU {:.2} %; deadline misses {}; restarts {}",
        p.name(),
        w.wire_to_wire_us.p50,
        w.wire_to_wire_us.p99,
        w.wire_to_wire_us.max,
        w.wire_to_wire_us.count,
        s.imu_to_command.p50,
        s.imu_to_command.p99,
        s.command_to_wire.p50,
        s.command_to_wire.p99,
        w.control_cpu_percent,
        w.deadline_misses.total,
        w.restarts,
    );
}

fn print_summary(j: &BenchJson) {
    for (name, f) in [
        ("ipc_floor_us", &j.ipc_floor_us),
        ("uds_floor_us", &j.uds_floor_us),
    ] {
        for (p, c) in &f.by_placement {
            let (v, h) = (c.total, c.hops_us);
            println!(
                "{name:13} {p:9} p50 {:8.1}  p99 {:8.1}  max {:8.1}  n {}  hop p50 {:.1} + {:.1}",
                v.p50, v.p99, v.max, v.count, h[0].p50, h[1].p50
            );
        }
    }
    for c in &j.frame_transport {
        println!(
            "frame {:4}x{:<4} {:8} consumers {}  iceoryx2 p50 {:7.1} p99 {:7.1} (publish {:6.1})  uds p50 \
             {:7.1} p99 {:7.1} (publish {:6.1})  uds/iox {:4.1}x",
            c.width,
            c.height,
            c.placement,
            c.consumers,
            c.iceoryx2_us.p50,
            c.iceoryx2_us.p99,
            c.publish_us.iceoryx2.p50,
            c.uds_us.p50,
            c.uds_us.p99,
            c.publish_us.uds.p50,
            c.uds_over_iceoryx2_p50
        );
    }
    println!(
        "cpu % {:?}; rss KiB {:?}",
        j.cpu_percent,
        j.rss_kib
            .iter()
            .map(|(n, r)| (n, r.end_kib))
            .collect::<Vec<_>>()
    );
    println!(
        "motor bus {:.1} B/cycle, {:.3} ms wire/cycle, utilization {:.3}; best placement {}",
        j.motor_bus.bytes_per_cycle,
        j.motor_bus.wire_ms_per_cycle,
        j.motor_bus.utilization,
        j.best_placement
    );
    for (name, t) in &j.targets {
        println!(
            "target {name:48} {:9.3} {} {:6} {}",
            t.value,
            if t.sense == "le" { "≤" } else { "≥" },
            t.target,
            if t.met { "met" } else { "MISSED" }
        );
    }
}
