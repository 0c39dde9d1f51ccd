//! bench-remote: the remote tracker across two network namespaces (as tests/tests/remote.rs runs it), then
//! the same set with its local tracker. Writes `DIR/remote.json`:
//!
//! - per route of the two bridges (frames and motor state robot → host, observations host → robot): samples
//!   sent and dropped by the exporter, delivered by the importer, bytes, and the latency from the
//!   exporter's hand-off to zenoh to the importer's publish on the bus, p50/p99 (the namespaces share one
//!   clock; `--stats` of gaze-bridge);
//! - from 2 s into the stimulus to its end (the cut included), the robot-side bridge's CPU (frame export, the
//!   motor state and the observations' import), % of a core, and each route's bytes per second;
//! - the observations' age on the robot's bus (arrival − the frame's exposure time), remote and local, and
//!   the difference: the remote tracker's added delay;
//! - the time from the link's return after a 5 s cut to the first observation on the robot;
//! - the robot's wire to wire (IMU bytes in to the command's bytes out) before the cut and in it, p50/p99: the
//!   critical path does not wait on the link;
//! - the gaze error (RMS) of both runs before the cut and after its recovery, and their ratio.
//!
//! Needs root and `ip` (iproute2).

use anyhow::{Context, Result, anyhow};
use clap::Parser;
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::msg::Health;
use gaze_common::topics::{HEALTH, MOTOR_STATE, TARGET};
use gaze_eval::metrics::residual_rms_between;
use gaze_eval::percentiles::Percentiles;
use gaze_lab::live::{self, LiveOptions};
use gaze_lab::runner::metrics_spec;
use gaze_plant::PlantConfig;
use gaze_plant::experiment::Experiment;
use gaze_supervisor::proc_stats::{percent, read_ticks, ticks_per_second};
use gaze_test_support::live_set::config_file;
use gaze_test_support::netns::{HOST_IP, Namespaces};
use gaze_test_support::{ScratchInstance, bin_dir};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(about = "The remote tracker across network namespaces; writes DIR/remote.json")]
struct Args {
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// Seconds of stimulus per run (the link is cut for 5 s from the middle of the remote run).
    #[arg(long, default_value_t = 40.0)]
    seconds: f64,
}

const PORT: u16 = 7448;
const CUT_S: f64 = 5.0;
/// The combined stimulus's frequency in both runs.
const FREQ_HZ: f64 = 0.25;
/// The robot's bridge, as config/remote-tracker.toml runs it, and the tracker host's.
const ROBOT_BRIDGE: &str = "bridge-tracker-link";
const HOST_BRIDGE: &str = "bridge-tracker-host";

/// Every observation's age on arrival (ms) and when it arrived, from a listener of its own thread.
struct Ages {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<Vec<(Instant, f64)>>>,
}

impl Ages {
    fn start(instance: &Instance) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (inst, flag) = (instance.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let bus = Bus::open(&inst, "bench-remote-ages")?;
            let sub = bus.subscriber(&TARGET)?;
            let mut out = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                if let Some(o) = sub.receive_timeout(Duration::from_millis(100))? {
                    let age_ms = now_ns().saturating_sub(o.t_ns) as f64 * 1e-6;
                    if o.found {
                        out.push((Instant::now(), age_ms));
                    }
                }
            }
            Ok(out)
        });
        Self { stop, thread }
    }

    fn finish(self) -> Result<Vec<(Instant, f64)>> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .join()
            .map_err(|_| anyhow!("the ages thread panicked"))?
    }
}

/// The two bridges as their heartbeats and /proc show them at one moment.
#[derive(Clone, Copy)]
struct Snapshot {
    at: Instant,
    robot: Health,
    host: Health,
    robot_ticks: u64,
}

impl Snapshot {
    fn take(robot: Option<Health>, host: Option<Health>) -> Option<Self> {
        let (robot, host) = (robot?, host?);
        Some(Self {
            at: Instant::now(),
            robot,
            host,
            robot_ticks: read_ticks(robot.pid)?,
        })
    }
}

/// Between two snapshots of the same processes: the robot bridge's CPU, % of a core, and each bridge's
/// payload bytes per second per route (its heartbeat's `… bytes` counters).
fn window_figures(a: &Snapshot, b: &Snapshot) -> Value {
    let elapsed = b.at - a.at;
    let cpu = (a.robot.pid == b.robot.pid).then(|| {
        percent(
            a.robot_ticks,
            b.robot_ticks,
            elapsed.as_nanos() as u64,
            ticks_per_second(),
        )
    });
    let rates = |x: &Health, y: &Health| -> Value {
        if x.pid != y.pid {
            return Value::Null;
        }
        let names = y.counters[..(y.n_counters as usize).min(y.counters.len())]
            .iter()
            .map(|c| c.name.as_str())
            .filter(|n| n.ends_with(" bytes"));
        let map: serde_json::Map<String, Value> = names
            .filter_map(|n| {
                let d = y.counter(n)?.saturating_sub(x.counter(n)?);
                Some((n.to_string(), json!(d as f64 / elapsed.as_secs_f64())))
            })
            .collect();
        Value::Object(map)
    };
    json!({
        "seconds": elapsed.as_secs_f64(),
        "robot_bridge_cpu_percent": cpu,
        "bytes_per_s": {
            ROBOT_BRIDGE: rates(&a.robot, &b.robot),
            HOST_BRIDGE: rates(&a.host, &b.host),
        },
    })
}

fn options(bin_dir: PathBuf, set: &str, seconds: f64, log: &Path) -> LiveOptions {
    LiveOptions {
        bin_dir,
        set: config_file(set),
        experiment: config_file("experiments/combined.toml"),
        freq_hz: FREQ_HZ,
        duration_s: seconds,
        seed: 1,
        scheme: "best".into(),
        log: log.to_path_buf(),
        start_timeout: Duration::from_secs(90),
    }
}

fn percentiles(v: &[f64]) -> Value {
    match Percentiles::of(v) {
        Some(p) => json!({ "p50": p.p50, "p99": p.p99, "max": p.max, "count": p.count }),
        None => Value::Null,
    }
}

fn read_stats(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    Ok(serde_json::from_str(&text)?)
}

/// Each exported route with what its importer on the other side delivered.
fn routes(exporters: &[&Value], importers: &[&Value]) -> Vec<Value> {
    let all = |sides: &[&Value], dir: &str| -> Vec<Value> {
        sides
            .iter()
            .flat_map(|s| s["routes"].as_array().cloned().unwrap_or_default())
            .filter(|r| r["direction"] == dir)
            .collect()
    };
    let imports = all(importers, "import");
    all(exporters, "export")
        .into_iter()
        .map(|e| {
            let i = imports.iter().find(|i| i["key"] == e["key"]);
            json!({
                "key": e["key"],
                "sent": e["sent"],
                "dropped": e["dropped"],
                "delivered": i.map_or(Value::Null, |i| i["sent"].clone()),
                // Over the bridge's life; the rates are the window's.
                "bytes": e["bytes"],
                "latency_us": i.map_or(Value::Null, |i| i["latency_us"].clone()),
            })
        })
        .collect()
}

fn main() -> Result<()> {
    let args = Args::parse();
    std::fs::create_dir_all(&args.out)?;
    let ns = Namespaces::create().map_err(|e| anyhow!("{e}"))?;
    let robot = ScratchInstance::new("bnr")?;
    let host = ScratchInstance::new("bnh")?;
    let local = ScratchInstance::new("bnl")?;
    let dir = std::env::temp_dir().join(robot.name());
    std::fs::create_dir_all(&dir)?;
    let (robot_stats, host_stats) = (dir.join("robot-bridge.json"), dir.join("host-bridge.json"));
    let endpoint = format!("tcp/{HOST_IP}:{PORT}");
    let tracker_cfg = config_file("tracker.toml");
    let s = |p: &Path| p.to_str().expect("UTF-8 paths").to_string();
    let host_bridge = ns.tracker_host_bridge(
        &host,
        &endpoint,
        &robot,
        &["--stats", &s(&host_stats)],
        &dir,
    );
    let host_tracker = ns.tracker_on_host(&host, &tracker_cfg, &dir);
    let supervisor = ns.supervisor_dir(
        &dir,
        &[
            ("GAZE_BRIDGE_CONNECT", &endpoint),
            ("GAZE_BRIDGE_PEER_INSTANCE", host.name()),
            ("GAZE_BRIDGE_STATS", &s(&robot_stats)),
        ],
    );

    let bus = Bus::open(&robot, "bench-remote")?;
    let health = bus.polled_subscriber(&HEALTH)?;
    let motor_states = bus.polled_subscriber(&MOTOR_STATE)?;
    // The robot's wire to wire (ms) from 2 s into the stimulus to the cut, and from 0.5 s into the cut to
    // the link's return.
    let (mut w2w_before, mut w2w_cut) = (Vec::new(), Vec::new());
    let host_bus = Bus::open(&host, "bench-remote")?;
    let host_health = host_bus.polled_subscriber(&HEALTH)?;
    let ages = Ages::start(&robot);
    let (cut_at, seconds) = (args.seconds / 2.0, args.seconds);
    let (mut robot_beat, mut host_beat) = (None, None);
    let (mut first, mut last): (Option<Snapshot>, Option<Snapshot>) = (None, None);
    let (mut cut, mut back) = (None, None);
    let log = dir.join("supervisor.log");
    let remote_run = live::run_with(
        &robot,
        &options(supervisor, "remote-tracker.toml", seconds, &log),
        |t, _| {
            let _ = health.drain(|h| {
                if h.name.as_str() == ROBOT_BRIDGE {
                    robot_beat = Some(h);
                }
            });
            let _ = host_health.drain(|h| {
                if h.name.as_str() == HOST_BRIDGE {
                    host_beat = Some(h);
                }
            });
            let in_cut = cut.is_some_and(|c: Instant| c.elapsed() > Duration::from_millis(500))
                && back.is_none();
            let _ = motor_states.drain(|m| {
                let Some(ns) = m.wire_to_wire_ns() else {
                    return;
                };
                if in_cut {
                    w2w_cut.push(ns as f64 * 1e-6);
                } else if t >= 2.0 && cut.is_none() {
                    w2w_before.push(ns as f64 * 1e-6);
                }
            });
            // From 2 s into the stimulus to its end, the cut included (the frames queue and drop then).
            if t >= 2.0 && first.is_none() {
                first = Snapshot::take(robot_beat, host_beat);
            }
            if t >= seconds - 0.5 && last.is_none() {
                last = Snapshot::take(robot_beat, host_beat);
            }
            if t >= cut_at && cut.is_none() {
                ns.set_link(false);
                cut = Some(Instant::now());
            }
            if t >= cut_at + CUT_S && back.is_none() {
                ns.set_link(true);
                back = Some(Instant::now());
            }
        },
    )
    .map_err(|e| anyhow!("remote run: {e} ({})", log.display()))?;
    let remote_ages = ages.finish()?;
    drop((host_tracker, host_bridge, bus, host_bus));

    let local_ages = Ages::start(&local);
    let log = dir.join("local.log");
    let local_run = live::run(&local, &options(bin_dir(), "sim.toml", seconds, &log))
        .map_err(|e| anyhow!("local run: {e} ({})", log.display()))?;
    let local_ages = local_ages.finish()?;

    // Ages outside the cut and its recovery (the frames queued across the cut arrive late by design).
    let (cut, back) = (cut.context("no cut")?, back.context("no return")?);
    let steady: Vec<f64> = remote_ages
        .iter()
        .filter(|(t, _)| *t < cut || *t > back + Duration::from_secs(2))
        .map(|&(_, a)| a)
        .collect();
    let local: Vec<f64> = local_ages.iter().map(|&(_, a)| a).collect();
    let recovery_ms = remote_ages
        .iter()
        .find(|(t, _)| *t > back)
        .map(|(t, _)| (*t - back).as_secs_f64() * 1e3);
    let window = match (first, last) {
        (Some(a), Some(b)) => window_figures(&a, &b),
        _ => Value::Null,
    };
    let (rp, lp) = (Percentiles::of(&steady), Percentiles::of(&local));
    let added = rp
        .zip(lp)
        .map(|(r, l)| json!({ "p50": r.p50 - l.p50, "p99": r.p99 - l.p99 }));
    let (robot_json, host_json) = (read_stats(&robot_stats)?, read_stats(&host_stats)?);
    // Each run's gaze error before the cut and after its recovery (the local run in the same windows): does
    // the remote tracker stabilize as the local one does.
    let plant: PlantConfig = gaze_common::config::load(&config_file("plant.toml"))?;
    let exp: Experiment = gaze_common::config::load(&config_file("experiments/combined.toml"))?;
    let spec = metrics_spec(&exp, &plant, Some(FREQ_HZ));
    let windows = [
        ("before_cut", spec.steady_from_s, cut_at),
        ("after_cut", cut_at + CUT_S + 3.0, seconds),
    ];
    let residual: serde_json::Map<String, Value> = windows
        .iter()
        .map(|&(name, from, to)| {
            let r = residual_rms_between(&remote_run.truth, &spec, from, to);
            let l = residual_rms_between(&local_run.truth, &spec, from, to);
            let v = json!({ "from_s": from, "to_s": to, "remote_deg": r, "local_deg": l, "remote_over_local": r / l });
            (name.to_string(), v)
        })
        .collect();
    let report = json!({
        "seconds": seconds,
        "link": { "robot": format!("netns {}", ns.robot), "host": format!("netns {}", ns.host), "endpoint": endpoint },
        "routes": routes(&[&robot_json, &host_json], &[&robot_json, &host_json]),
        "window": window,
        "observation_age_ms": { "remote": percentiles(&steady), "local": percentiles(&local), "added": added },
        "link_cut_s": CUT_S,
        "recovery_ms": recovery_ms,
        "robot_wire_to_wire_ms": { "before_cut": percentiles(&w2w_before), "in_cut": percentiles(&w2w_cut) },
        "residual": residual,
    });
    let path = args.out.join("remote.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    println!("wrote {}", path.display());
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
