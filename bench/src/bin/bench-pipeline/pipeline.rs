//! The running pipeline: the simulated set (a process-set file under gaze-supervisor, through
//! `gaze_lab::live`) on an experiment, in one placement, and what a window of it measured.
//!
//! Placements are rewrites of the configured set's `cpus`, `fifo_priority` and `cpu_wake_latency_us`,
//! written beside bench.json so a run can be repeated by hand
//! (`gaze-supervisor run --config DIR/sets/NAME.toml`).

use crate::stats::{Latencies, Percentiles};
use anyhow::{Context, bail, ensure};
use clap::ValueEnum;
use gaze_bench::{MotorBus, counter_growth};
use gaze_common::bus::{Bus, Instance};
use gaze_common::clock::now_ns;
use gaze_common::msg::{ControlKind, Health, MotorState};
use gaze_common::topics::heartbeat::{fusion, motor};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE};
use gaze_supervisor::control;
use gaze_supervisor::proc_stats;
use gaze_supervisor::wake;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The processes on the path from an IMU frame to a motor command.
const HOT_PATH: [&str; 3] = ["imu", "fusion", "motor"];
/// The processes of the CPU budget (≤ 10 % of one core together; docs/performance.md).
const CONTROL: [&str; 4] = ["imu", "tracker", "fusion", "motor"];

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, ValueEnum)]
pub enum SetPlacement {
    /// The set file as written (config/sim.toml: the hot path on one CPU at FIFO priority, the load on
    /// the other).
    Configured,
    /// Every process on one CPU (FIFO as configured).
    OneCpu,
    /// imu and motor on one CPU, fusion with the load on the other: both hops cross CPUs.
    Split,
    /// No CPU pinning (FIFO as configured): the scheduler places everything.
    Unpinned,
    /// The configured CPUs without FIFO priorities: what real-time scheduling buys under the load.
    NoFifo,
    /// As configured but without the supervisor's CPU wake-latency request: idle CPUs halt, and every
    /// wake-up on the path pays for it.
    IdleSleep,
}

impl SetPlacement {
    pub fn name(self) -> &'static str {
        match self {
            SetPlacement::Configured => "configured",
            SetPlacement::OneCpu => "one_cpu",
            SetPlacement::Split => "split",
            SetPlacement::Unpinned => "unpinned",
            SetPlacement::NoFifo => "no_fifo",
            SetPlacement::IdleSleep => "idle_sleep",
        }
    }
}

/// A process-set file, parsed as TOML so its placement can be rewritten.
pub struct SetFile {
    path: PathBuf,
    table: toml::Table,
}

impl SetFile {
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let path = std::fs::canonicalize(path).with_context(|| format!("{}", path.display()))?;
        let text = std::fs::read_to_string(&path)?;
        let table = text
            .parse::<toml::Table>()
            .with_context(|| format!("{}", path.display()))?;
        Ok(Self { path, table })
    }

    fn processes(table: &mut toml::Table) -> anyhow::Result<&mut Vec<toml::Value>> {
        table
            .get_mut("process")
            .and_then(toml::Value::as_array_mut)
            .context("the set has no [[process]]")
    }

    /// The first CPU a process is pinned to in the file (`None` if unpinned or absent).
    pub fn cpu_of(&self, name: &str) -> Option<usize> {
        let procs = self.table.get("process")?.as_array()?;
        let p = procs
            .iter()
            .find(|p| p.get("name").and_then(|n| n.as_str()) == Some(name))?;
        Some(p.get("cpus")?.as_array()?.first()?.as_integer()? as usize)
    }

    /// CPUs of imu, fusion, motor: the placement a floor must have to be the pipeline's.
    pub fn hot_path_cpus(&self) -> [Option<usize>; 3] {
        HOT_PATH.map(|n| self.cpu_of(n))
    }

    /// Writes the set rewritten for `placement` into `dir` and returns its path. `${CONFIG_DIR}` is made
    /// absolute, since the copy lives elsewhere.
    pub fn write_variant(
        &self,
        placement: SetPlacement,
        allowed: &[usize],
        dir: &Path,
    ) -> anyhow::Result<PathBuf> {
        let (first, last) = match allowed {
            [] => bail!("no CPU allowed"),
            [a, .., b] => (*a, *b),
            [a] => (*a, *a),
        };
        let mut table = self.table.clone();
        if placement == SetPlacement::IdleSleep
            && let Some(sup) = table.get_mut("supervisor").and_then(|s| s.as_table_mut())
        {
            sup.remove("cpu_wake_latency_us");
        }
        for p in Self::processes(&mut table)? {
            let p = p.as_table_mut().context("[[process]] is not a table")?;
            let name = p
                .get("name")
                .and_then(|n| n.as_str())
                .unwrap_or_default()
                .to_string();
            let pin = |cpu: usize| toml::Value::Array(vec![toml::Value::Integer(cpu as i64)]);
            match placement {
                SetPlacement::Configured | SetPlacement::IdleSleep => {}
                SetPlacement::OneCpu => {
                    p.insert("cpus".into(), pin(last));
                }
                SetPlacement::Split => {
                    let cpu = if name == "imu" || name == "motor" {
                        last
                    } else {
                        first
                    };
                    p.insert("cpus".into(), pin(cpu));
                }
                SetPlacement::Unpinned => {
                    p.remove("cpus");
                }
                SetPlacement::NoFifo => {
                    p.remove("fifo_priority");
                }
            }
        }
        let config_dir = self.path.parent().context("set file has no directory")?;
        let text = format!(
            "# {} rewritten by bench-pipeline for placement `{}`\n{}",
            self.path.display(),
            placement.name(),
            toml::to_string(&table)?
        )
        .replace("${CONFIG_DIR}", &config_dir.display().to_string());
        std::fs::create_dir_all(dir)?;
        let path = dir.join(format!("{}.toml", placement.name()));
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        Ok(path)
    }
}

/// What to run.
pub struct LiveSpec<'a> {
    pub set: &'a Path,
    pub experiment: &'a str,
    pub scheme: &'a str,
    pub duration_s: f64,
    pub log: PathBuf,
}

/// Starts the live set, runs `measure` once it streams, stops the set and returns `measure`'s result.
pub fn during_live_run<T: Send>(
    spec: &LiveSpec,
    measure: impl FnOnce(&Instance) -> anyhow::Result<T> + Send,
) -> anyhow::Result<T> {
    use gaze_lab::live::{LiveOptions, run_with};
    let exp = std::fs::canonicalize(format!("config/experiments/{}.toml", spec.experiment))
        .with_context(|| {
            format!(
                "experiment {:?} (run from the repository root)",
                spec.experiment
            )
        })?;
    let freq_hz = gaze_common::config::load::<gaze_plant::experiment::Experiment>(&exp)?.freq_hz;
    let opts = LiveOptions {
        bin_dir: gaze_common::bin_dir::bin_dir(),
        set: spec.set.to_path_buf(),
        experiment: exp,
        freq_hz,
        duration_s: spec.duration_s,
        seed: 1,
        scheme: spec.scheme.to_string(),
        log: spec.log.clone(),
        start_timeout: Duration::from_secs(120),
    };
    let instance = crate::roles::fresh_instance()?;
    let instance: &Instance = &instance;
    let (started_tx, started_rx) = std::sync::mpsc::channel();
    std::thread::scope(|scope| {
        let live = scope.spawn(move || {
            // The first progress report means truth flows.
            let mut started = Some(started_tx);
            run_with(instance, &opts, |_, _| {
                if let Some(tx) = started.take() {
                    let _ = tx.send(());
                }
            })
        });
        if started_rx.recv().is_err() {
            let err = live
                .join()
                .map_err(|_| anyhow::anyhow!("live run panicked"))?;
            return Err(match err {
                Err(e) => anyhow::Error::new(e).context("the live set did not start"),
                Ok(_) => anyhow::anyhow!("the live set ended before it streamed"),
            });
        }
        let figures = measure(instance);
        live.join()
            .map_err(|_| anyhow::anyhow!("live run panicked"))?
            .context("live run")?;
        figures
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct Stages {
    /// IMU frame's last byte in → command published (decode, first hop, fusion's law).
    pub imu_to_command: Percentiles,
    /// Command published → its last byte written (second hop, motor's encoding and write).
    pub command_to_wire: Percentiles,
}

#[derive(Debug, Clone, Serialize)]
pub struct Rss {
    pub start_kib: u64,
    pub end_kib: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProcPlacement {
    pub pid: u32,
    /// The kernel's affinity list.
    pub cpus_allowed: String,
    /// Every CPU any of its threads was seen on (sampled every 100 ms).
    pub ran_on: BTreeSet<usize>,
    pub policy: &'static str,
    pub rt_priority: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct DeadlineMisses {
    pub total: u64,
    /// gaze-motor: no valid command within its deadline (the drives held).
    pub motor: u64,
    /// gaze-fusion: the IMU stream missed its WaitSet deadline (okr-only until it is back).
    pub fusion_imu: u64,
    /// gaze-fusion: the active tracker missed its deadline (vor-only until it is back).
    pub fusion_vision: u64,
}

/// One window of the running pipeline.
#[derive(Debug, Clone, Serialize)]
pub struct Window {
    pub seconds: f64,
    pub wire_to_wire_us: Percentiles,
    pub stages_us: Stages,
    /// Percent of one CPU per process over the window.
    pub cpu_percent: BTreeMap<String, f64>,
    /// imu + tracker + fusion + motor.
    pub control_cpu_percent: f64,
    pub rss_kib: BTreeMap<String, Rss>,
    pub motor_bus: MotorBus,
    pub deadline_misses: DeadlineMisses,
    pub placement: BTreeMap<String, ProcPlacement>,
    /// Restarts the supervisor made during the window (a restart makes that process's figures partial).
    pub restarts: u32,
    /// The CPU wake-up latency the kernel held every CPU to during the window, µs (PM QoS: the lowest
    /// request; 0 = idle CPUs poll); `None` if unreadable.
    pub cpu_wake_latency_us: Option<i32>,
}

fn status(instance: &Instance) -> anyhow::Result<Vec<control::StatusRow>> {
    let resp = control::call(
        instance,
        control::request(ControlKind::Status, ""),
        Duration::from_secs(10),
    )?;
    Ok(control::rows(resp.processes()))
}

/// Measures the running set for `seconds`: every executed command's latency and stages, each process's
/// CPU, memory and placement, the bus, and deadline misses (from the processes' own heartbeat counters).
pub fn measure_window(
    instance: &Instance,
    seconds: f64,
    motor_period_ms: f64,
) -> anyhow::Result<Window> {
    let bus = Bus::open(instance, "bench-window")?;
    // Polled: a listener would add a notification to each hop it measures.
    let states = bus.polled_subscriber(&MOTOR_STATE)?;
    let commands = bus.polled_subscriber(&EYE_COMMAND)?;
    let health = bus.subscriber(&HEALTH)?;
    let rows = status(instance)?;
    let procs: Vec<(String, u32)> = rows
        .iter()
        .filter(|r| r.pid != 0)
        .map(|r| (r.name.clone(), r.pid))
        .collect();
    let ticks0: Vec<Option<u64>> = procs.iter().map(|p| proc_stats::read_ticks(p.1)).collect();
    let rss0: Vec<Option<u64>> = procs.iter().map(|p| proc_stats::rss_kib(p.1)).collect();
    let t0 = now_ns();
    let end = t0 + (seconds * 1e9) as u64;

    // One command per IMU sample, at up to 120 Hz.
    let n = (seconds * 120.0) as usize;
    let (mut w2w, mut first, mut second) = (
        Latencies::with_capacity(n),
        Latencies::with_capacity(n),
        Latencies::with_capacity(n),
    );
    let mut published: HashMap<u64, u64> = HashMap::new();
    let mut beats: HashMap<String, (Health, Health)> = HashMap::new();
    let mut ran_on: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); procs.len()];
    let mut pending: Vec<MotorState> = Vec::new();
    let mut next_sample = t0;
    while now_ns() < end {
        std::thread::sleep(Duration::from_millis(10));
        // States first, then commands: a state's command was published before it, so it is in the map.
        states.drain(|s| pending.push(s))?;
        commands.drain(|c| {
            published.insert(c.seq, c.published_ns);
        })?;
        for s in pending.drain(..) {
            if s.wire_to_wire_ns().is_none() {
                continue;
            }
            w2w.record(s.t_ns, s.written_ns);
            if let Some(p) = published.remove(&s.command_seq) {
                first.record(s.t_ns, p);
                second.record(p, s.written_ns);
            }
        }
        // Commands whose state never came (held or dropped) must not pile up.
        if published.len() > 1000 {
            published.clear();
        }
        health.drain(|h| {
            beats
                .entry(h.name.as_str().to_string())
                .and_modify(|b| b.1 = h)
                .or_insert((h, h));
        })?;
        if now_ns() >= next_sample {
            for (i, (_, pid)) in procs.iter().enumerate() {
                ran_on[i].extend(proc_stats::thread_processors(*pid));
            }
            next_sample += 100_000_000;
        }
    }
    let elapsed = now_ns() - t0;
    let tps = proc_stats::ticks_per_second();
    let mut cpu_percent = BTreeMap::new();
    let mut rss_kib = BTreeMap::new();
    let mut placement = BTreeMap::new();
    for (i, (name, pid)) in procs.iter().enumerate() {
        if let (Some(a), Some(b)) = (ticks0[i], proc_stats::read_ticks(*pid)) {
            let pct = proc_stats::percent(a, b, elapsed, tps);
            cpu_percent.insert(name.clone(), gaze_bench::round(pct, 2));
        }
        if let (Some(a), Some(b)) = (rss0[i], proc_stats::rss_kib(*pid)) {
            rss_kib.insert(
                name.clone(),
                Rss {
                    start_kib: a,
                    end_kib: b,
                },
            );
        }
        if let Some(stat) = proc_stats::read_stat(*pid) {
            placement.insert(
                name.clone(),
                ProcPlacement {
                    pid: *pid,
                    cpus_allowed: proc_stats::cpus_allowed_list(*pid).unwrap_or_default(),
                    ran_on: std::mem::take(&mut ran_on[i]),
                    policy: proc_stats::policy_name(stat.policy),
                    rt_priority: stat.rt_priority,
                },
            );
        }
    }
    let restarts_before: u32 = rows.iter().map(|r| r.restarts).sum();
    let restarts_after: u32 = status(instance)?.iter().map(|r| r.restarts).sum();
    let growth = |process: &str, counter: &str| {
        beats
            .get(process)
            .map_or(0, |(a, b)| counter_growth(a, b, counter))
    };
    let (motor, fusion_imu, fusion_vision) = (
        growth("motor", motor::DEADLINE_MISS),
        growth("fusion", fusion::IMU_LOSSES),
        growth("fusion", fusion::VISION_LOSSES),
    );
    let (motor_a, motor_b) = beats.get("motor").context("no heartbeat from motor")?;
    let control_cpu_percent = CONTROL
        .iter()
        .filter_map(|n| cpu_percent.get(*n))
        .sum::<f64>();
    ensure!(
        CONTROL.iter().all(|n| cpu_percent.contains_key(*n)),
        "not every control process was measured: {cpu_percent:?}"
    );
    Ok(Window {
        seconds: elapsed as f64 * 1e-9,
        wire_to_wire_us: w2w.percentiles().context("no executed command")?,
        stages_us: Stages {
            imu_to_command: first.percentiles().context("no command matched")?,
            command_to_wire: second.percentiles().context("no command matched")?,
        },
        cpu_percent,
        control_cpu_percent: gaze_bench::round(control_cpu_percent, 2),
        rss_kib,
        motor_bus: MotorBus::between(motor_a, motor_b, motor_period_ms)?,
        deadline_misses: DeadlineMisses {
            total: motor + fusion_imu + fusion_vision,
            motor,
            fusion_imu,
            fusion_vision,
        },
        placement,
        restarts: restarts_after.saturating_sub(restarts_before),
        cpu_wake_latency_us: wake::current_us(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(text: &str) -> SetFile {
        SetFile {
            path: PathBuf::from("/repo/config/sim.toml"),
            table: text.parse().unwrap(),
        }
    }

    const SET: &str = r#"
        [supervisor]
        run_dir = "/tmp/x"
        cpu_wake_latency_us = 0
        [[process]]
        name = "sim"
        cmd = ["${BIN_DIR}/gaze-sim", "--plant", "${CONFIG_DIR}/plant.toml"]
        cpus = [0]
        [[process]]
        name = "imu"
        cmd = ["x"]
        cpus = [1]
        fifo_priority = 30
        [[process]]
        name = "fusion"
        cmd = ["x"]
        cpus = [1]
        fifo_priority = 31
        [[process]]
        name = "motor"
        cmd = ["x"]
        cpus = [1]
    "#;

    fn variant(p: SetPlacement) -> toml::Table {
        // Unique per call: the tests run in parallel and each removes its directory.
        static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("bp-test-{}-{}-{n}", std::process::id(), p.name()));
        let path = set(SET).write_variant(p, &[0, 1], &dir).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(text.contains("/repo/config/plant.toml"), "{text}");
        assert!(!text.contains("${CONFIG_DIR}"));
        assert!(
            text.contains("${BIN_DIR}"),
            "other variables stay for the supervisor"
        );
        text.lines()
            .filter(|l| !l.starts_with('#'))
            .collect::<Vec<_>>()
            .join("\n")
            .parse()
            .unwrap()
    }

    fn placement_of(t: toml::Table) -> Vec<(String, Option<i64>, Option<i64>)> {
        let s = SetFile {
            path: PathBuf::new(),
            table: t,
        };
        s.table["process"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let name = p["name"].as_str().unwrap().to_string();
                (
                    name.clone(),
                    s.cpu_of(&name).map(|c| c as i64),
                    p.get("fifo_priority").and_then(|f| f.as_integer()),
                )
            })
            .collect()
    }

    #[test]
    fn placements_rewrite_only_cpus_and_priorities() {
        let s = set(SET);
        assert_eq!(s.hot_path_cpus(), [Some(1); 3]);
        assert_eq!(s.cpu_of("sim"), Some(0));
        let row = |n: &str, c: Option<i64>, f: Option<i64>| (n.to_string(), c, f);
        assert_eq!(
            placement_of(variant(SetPlacement::Configured)),
            vec![
                row("sim", Some(0), None),
                row("imu", Some(1), Some(30)),
                row("fusion", Some(1), Some(31)),
                row("motor", Some(1), None)
            ]
        );
        assert_eq!(
            placement_of(variant(SetPlacement::OneCpu)),
            vec![
                row("sim", Some(1), None),
                row("imu", Some(1), Some(30)),
                row("fusion", Some(1), Some(31)),
                row("motor", Some(1), None)
            ]
        );
        assert_eq!(
            placement_of(variant(SetPlacement::Split)),
            vec![
                row("sim", Some(0), None),
                row("imu", Some(1), Some(30)),
                row("fusion", Some(0), Some(31)),
                row("motor", Some(1), None)
            ]
        );
        assert_eq!(
            placement_of(variant(SetPlacement::Unpinned)),
            vec![
                row("sim", None, None),
                row("imu", None, Some(30)),
                row("fusion", None, Some(31)),
                row("motor", None, None)
            ]
        );
        assert_eq!(
            placement_of(variant(SetPlacement::NoFifo)),
            vec![
                row("sim", Some(0), None),
                row("imu", Some(1), None),
                row("fusion", Some(1), None),
                row("motor", Some(1), None)
            ]
        );
    }

    #[test]
    fn only_idle_sleep_drops_the_wake_latency_request() {
        let wake = |t: &toml::Table| t["supervisor"].get("cpu_wake_latency_us").cloned();
        let configured = variant(SetPlacement::Configured);
        assert_eq!(wake(&configured), Some(toml::Value::Integer(0)));
        let sleeping = variant(SetPlacement::IdleSleep);
        assert_eq!(wake(&sleeping), None);
        assert_eq!(placement_of(sleeping), placement_of(configured));
        for p in [
            SetPlacement::OneCpu,
            SetPlacement::Split,
            SetPlacement::Unpinned,
            SetPlacement::NoFifo,
        ] {
            assert_eq!(
                wake(&variant(p)),
                Some(toml::Value::Integer(0)),
                "{}",
                p.name()
            );
        }
    }
}
