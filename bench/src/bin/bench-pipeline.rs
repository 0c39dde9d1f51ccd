//! `scripts/bench pipeline [--seconds N] [--out DIR]` → `DIR/bench.json`: the transport floors under the
//! pipeline, each measured between real processes (this binary re-executed with a `role`).
//!
//! - `ipc_floor_us`: a raw two-hop iceoryx2 relay, source → relay → sink, 64-byte probes, event-driven
//!   through `gaze_common::topics` (publish + notify, WaitSet on the listener) exactly as the pipeline's
//!   imu → fusion → motor hops are; no work in the relay but a receive stamp. Latency = sink's receive
//!   time − source's send time; `hops_us` splits it at the relay's stamp.
//! - `uds_floor_us`: the same two hops over Unix stream sockets with blocking reads, as a user might build it.
//! - `frame_transport`: a YUYV frame already in the producer's memory delivered to 1 and to 3 consumers.
//!   iceoryx2: loan, one copy in, send, notify; each consumer reads in place (checksums a sample of the bytes)
//!   and acknowledges with its completion time. UDS: one write per consumer, one read in each. Latency =
//!   last consumer done − producer start.
//!
//! Each floor is measured with all processes on one CPU, split across CPUs (every hop crosses), and unpinned;
//! the headline `p50`/`p99` is the best placement's (lowest p50), which is the one the pipeline should use.
//! With `--live EXPERIMENT` the simulated set (config/sim.toml under gaze-supervisor, through
//! `gaze_sim::live`) runs the experiment meanwhile, and `wire_to_wire_us` is every executed command's
//! latency in that run: the floors are then measured in the same run, under the pipeline's load. Without it
//! `wire_to_wire_us` is `null`. `cpu_percent`, `rss_kib`, `motor_bus`, `deadline_misses` and `placement`
//! are `null` still (to be taken from the same running instance).

use anyhow::{Context, bail, ensure};
use clap::{Parser, Subcommand, ValueEnum};
use gaze_common::clock::{now_ns, sleep_until_ns};
use gaze_common::msg::{Eye, FOURCC_YUYV, FrameHeader, Probe};
use gaze_common::rt::{allowed_cpus, pin_to_cpus};
use gaze_common::topics::{Bus, Instance, Ipc, PROBE, remove_domain_segment};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Serialize;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

#[derive(Parser)]
#[command(
    about = "Transport floors of the gaze pipeline",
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
    /// Output directory for bench.json.
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    /// Run this experiment (config/experiments/NAME.toml) through the live set while measuring.
    #[arg(long)]
    live: Option<String>,
    /// Fusion scheme of the live run.
    #[arg(long, default_value = "best")]
    scheme: String,
}

#[derive(Subcommand)]
enum RoleCmd {
    /// Internal: one process of a measurement.
    #[command(hide = true)]
    Role {
        #[command(subcommand)]
        role: Role,
    },
}

#[derive(Subcommand, Clone)]
enum Role {
    IpcSource {
        #[arg(long)]
        instance: String,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        count: u64,
        #[arg(long)]
        cpu: Option<usize>,
    },
    IpcRelay {
        #[arg(long)]
        instance: String,
        #[arg(long)]
        cpu: Option<usize>,
    },
    UdsSource {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        count: u64,
        #[arg(long)]
        cpu: Option<usize>,
    },
    UdsRelay {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long)]
        cpu: Option<usize>,
    },
    FrameConsumer {
        #[arg(long)]
        transport: Transport,
        #[arg(long)]
        index: u32,
        /// iceoryx2 instance, or the directory of the producer's socket.
        #[arg(long)]
        at: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Transport {
    Iceoryx2,
    Uds,
}

/// Where the processes of a floor measurement run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Placement {
    /// Every process on the same CPU: a hop is a context switch, no cross-CPU wake-up.
    OneCpu,
    /// Source and sink on one CPU, relay on another: both hops cross CPUs.
    Split,
    /// The scheduler decides.
    Unpinned,
}

impl Placement {
    const ALL: [Placement; 3] = [Placement::OneCpu, Placement::Split, Placement::Unpinned];

    fn name(self) -> &'static str {
        match self {
            Placement::OneCpu => "one_cpu",
            Placement::Split => "split",
            Placement::Unpinned => "unpinned",
        }
    }

    /// CPUs of (source, relay, sink), or None for the placement's unpinned processes.
    fn cpus(self, allowed: &[usize]) -> Option<[Option<usize>; 3]> {
        let last = *allowed.last()?;
        match self {
            Placement::OneCpu => Some([Some(last); 3]),
            Placement::Split if allowed.len() >= 2 => {
                let other = allowed[allowed.len() - 2];
                Some([Some(last), Some(other), Some(last)])
            }
            Placement::Split => None,
            Placement::Unpinned => Some([None; 3]),
        }
    }
}

/// Latency percentiles in microseconds.
#[derive(Debug, Clone, Copy, Serialize)]
struct Percentiles {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
    count: u64,
}

/// Latencies in ns; bounded and allocated up front so recording allocates nothing.
struct Latencies(Histogram<u64>);

const MAX_LATENCY_NS: u64 = 10_000_000_000;

impl Latencies {
    fn new() -> Self {
        Self(Histogram::new_with_bounds(1, MAX_LATENCY_NS, 3).expect("static bounds"))
    }

    fn record(&mut self, sent_ns: u64, done_ns: u64) {
        self.0
            .saturating_record(done_ns.saturating_sub(sent_ns).clamp(1, MAX_LATENCY_NS));
    }

    fn percentiles(&self) -> anyhow::Result<Percentiles> {
        ensure!(!self.0.is_empty(), "no samples");
        let us = |q: f64| (self.0.value_at_quantile(q) as f64 / 100.0).round() / 10.0;
        Ok(Percentiles {
            p50: us(0.5),
            p99: us(0.99),
            p999: us(0.999),
            max: (self.0.max() as f64 / 100.0).round() / 10.0,
            count: self.0.len(),
        })
    }
}

/// One floor measurement: source → sink, and each hop (the relay stamps the probe when it receives it).
#[derive(Debug, Clone, Copy, Serialize)]
struct FloorCase {
    #[serde(flatten)]
    total: Percentiles,
    /// source → relay, relay → sink.
    hops_us: [Percentiles; 2],
}

/// Records a relayed probe: sent by the source, received by the relay, received by the sink.
struct HopLatencies {
    total: Latencies,
    hops: [Latencies; 2],
}

impl HopLatencies {
    fn new() -> Self {
        Self {
            total: Latencies::new(),
            hops: [Latencies::new(), Latencies::new()],
        }
    }

    fn record(&mut self, sent_ns: u64, relayed_ns: u64, received_ns: u64) {
        self.total.record(sent_ns, received_ns);
        self.hops[0].record(sent_ns, relayed_ns);
        self.hops[1].record(relayed_ns, received_ns);
    }

    fn case(&self) -> anyhow::Result<FloorCase> {
        Ok(FloorCase {
            total: self.total.percentiles()?,
            hops_us: [self.hops[0].percentiles()?, self.hops[1].percentiles()?],
        })
    }
}

#[derive(Debug, Serialize)]
struct FloorResult {
    /// The best placement's figures, and which placement that is.
    p50: f64,
    p99: f64,
    placement: &'static str,
    /// Every placement measured (a placement that cannot run here, e.g. split on one CPU, is absent).
    by_placement: std::collections::BTreeMap<&'static str, FloorCase>,
}

#[derive(Debug, Serialize)]
struct FrameCase {
    width: u32,
    height: u32,
    bytes: usize,
    consumers: u32,
    iceoryx2_us: Percentiles,
    uds_us: Percentiles,
    /// UDS p50 / iceoryx2 p50.
    uds_over_iceoryx2_p50: f64,
}

#[derive(Debug, Serialize)]
struct BenchJson {
    ipc_floor_us: FloorResult,
    uds_floor_us: FloorResult,
    frame_transport: Vec<FrameCase>,
    /// Figures of the running pipeline: filled once the live set exists.
    wire_to_wire_us: Option<Percentiles>,
    cpu_percent: Option<serde_json::Value>,
    rss_kib: Option<serde_json::Value>,
    motor_bus: Option<serde_json::Value>,
    deadline_misses: Option<u64>,
    placement: Option<serde_json::Value>,
    conditions: Conditions,
}

#[derive(Debug, Serialize)]
struct Conditions {
    allowed_cpus: Vec<usize>,
    seconds_per_floor: f64,
    probe_rate_hz: f64,
    probe_bytes: usize,
    frames_per_case: u64,
    frame_rate_hz: f64,
    frame_placement: &'static str,
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    if let Some(RoleCmd::Role { role }) = cli.role {
        return run_role(role);
    }
    ensure!(
        cli.seconds > 0.0 && cli.rate > 0.0 && cli.frame_rate > 0.0,
        "durations and rates must be > 0"
    );
    ensure!(cli.frames > 0, "--frames must be > 0");
    let allowed = allowed_cpus().context("reading the CPU affinity mask")?;
    let count = (cli.seconds * cli.rate).ceil() as u64;

    let measure = || -> anyhow::Result<_> {
        let floors = measure_floors(&allowed, cli.rate, count)?;
        Ok((floors, measure_frames(cli.frames, cli.frame_rate)?))
    };
    let (((ipc, uds), frame_transport), wire_to_wire_us) = match &cli.live {
        None => (measure()?, None),
        Some(name) => {
            // The stimulus must outlast the measurements: each floor run plus start-up, each frame case.
            let floors_s = 6.0 * ((count + WARMUP) as f64 / cli.rate + 2.0);
            let frames_s = 8.0 * ((cli.frames + WARMUP) as f64 / cli.frame_rate + 1.0);
            let (figures, w2w) = during_live_run(
                name,
                &cli.scheme,
                floors_s + frames_s + 10.0,
                &cli.out,
                measure,
            )?;
            (figures, Some(w2w))
        }
    };

    let json = BenchJson {
        ipc_floor_us: ipc,
        uds_floor_us: uds,
        frame_transport,
        wire_to_wire_us,
        cpu_percent: None,
        rss_kib: None,
        motor_bus: None,
        deadline_misses: None,
        placement: None,
        conditions: Conditions {
            allowed_cpus: allowed,
            seconds_per_floor: cli.seconds,
            probe_rate_hz: cli.rate,
            probe_bytes: std::mem::size_of::<Probe>(),
            frames_per_case: cli.frames,
            frame_rate_hz: cli.frame_rate,
            frame_placement: Placement::Unpinned.name(),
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
            "frame {:4}x{:<4} {:7} B  consumers {}  iceoryx2 p50 {:8.1} p99 {:8.1}  uds p50 {:8.1} p99 {:8.1}  uds/iox {:5.1}x",
            c.width,
            c.height,
            c.bytes,
            c.consumers,
            c.iceoryx2_us.p50,
            c.iceoryx2_us.p99,
            c.uds_us.p50,
            c.uds_us.p99,
            c.uds_over_iceoryx2_p50
        );
    }
}

/// Starts the live set on `experiment` for `duration_s` of stimulus, runs `measure` once the set streams,
/// and returns its result with the wire-to-wire latency of every executed command of the run.
fn during_live_run<T: Send>(
    experiment: &str,
    scheme: &str,
    duration_s: f64,
    out: &Path,
    measure: impl FnOnce() -> anyhow::Result<T>,
) -> anyhow::Result<(T, Percentiles)> {
    use gaze_sim::live::{LiveOptions, own_bin_dir, run_with};
    let exp = std::fs::canonicalize(format!("config/experiments/{experiment}.toml"))
        .with_context(|| format!("experiment {experiment:?} (run from the repository root)"))?;
    let set = std::fs::canonicalize("config/sim.toml").context("config/sim.toml")?;
    let freq_hz = gaze_common::config::load::<gaze_sim::runner::Experiment>(&exp)?.freq_hz;
    std::fs::create_dir_all(out)?;
    let opts = LiveOptions {
        bin_dir: own_bin_dir(),
        set,
        experiment: exp,
        freq_hz,
        duration_s,
        seed: 1,
        scheme: scheme.to_string(),
        log: out.join("live.log"),
        start_timeout: Duration::from_secs(120),
    };
    let instance = fresh_instance()?;
    let (started_tx, started_rx) = std::sync::mpsc::channel();
    std::thread::scope(|scope| {
        let live = scope.spawn(move || {
            // Ports of the ipc service stay on this thread; the first progress report means truth flows.
            let mut started = Some(started_tx);
            run_with(&instance, &opts, |_, _| {
                if let Some(tx) = started.take() {
                    let _ = tx.send(());
                }
            })
        });
        println!(
            "live: starting the simulated set ({experiment}, {scheme}, {duration_s:.0} s of stimulus)"
        );
        if started_rx.recv().is_err() {
            let err = live
                .join()
                .map_err(|_| anyhow::anyhow!("live run panicked"))?;
            return Err(match err {
                Err(e) => anyhow::Error::new(e).context("the live set did not start"),
                Ok(_) => anyhow::anyhow!("the live set ended before it streamed"),
            });
        }
        println!("live: streaming; measuring the floors under it");
        let figures = measure()?;
        let run = live
            .join()
            .map_err(|_| anyhow::anyhow!("live run panicked"))?
            .context("live run")?;
        let mut lat = Latencies::new();
        for us in run.wire_to_wire_us {
            lat.record(0, (us * 1e3) as u64);
        }
        Ok((
            figures,
            lat.percentiles()
                .context("no executed commands in the live run")?,
        ))
    })
}

/// A unique iceoryx2 instance per measurement, so no state carries over between cases. Declare it before
/// the measurement's ports and processes: it is dropped after them, and then removes the instance's last
/// file (iceoryx2 keeps a domain segment on purpose), so a bench run leaves nothing in /dev/shm.
struct FreshInstance(Instance);

impl std::ops::Deref for FreshInstance {
    type Target = Instance;
    fn deref(&self) -> &Instance {
        &self.0
    }
}

impl Drop for FreshInstance {
    fn drop(&mut self) {
        // SAFETY: every port and child process of the instance was dropped (and reaped) before this.
        if let Err(e) = unsafe { remove_domain_segment(&self.0) } {
            eprintln!("bench-pipeline: instance {}: {e}", self.0.name());
        }
    }
}

fn fresh_instance() -> anyhow::Result<FreshInstance> {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let n = N.fetch_add(1, Ordering::Relaxed);
    Ok(FreshInstance(Instance::new(&format!(
        "bp{}x{}",
        std::process::id(),
        n
    ))?))
}

fn fresh_dir() -> anyhow::Result<PathBuf> {
    let d = std::env::temp_dir().join(format!("gaze-bench-{}-{}", std::process::id(), now_ns()));
    std::fs::create_dir_all(&d)?;
    Ok(d)
}

// ---------------------------------------------------------------------------------------------------------
// Child processes

/// A role process; SIGTERM then SIGKILL and reap on drop.
struct RoleProcess {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl RoleProcess {
    fn spawn(args: &[String]) -> anyhow::Result<Self> {
        let exe = std::env::current_exe()?;
        let mut child = Command::new(exe)
            .arg("role")
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting a role process")?;
        let stdout = BufReader::new(child.stdout.take().expect("piped"));
        Ok(Self { child, stdout })
    }

    /// Waits for the role's `ready` line (printed once its ports exist).
    fn ready(&mut self) -> anyhow::Result<()> {
        let mut line = String::new();
        self.stdout.read_line(&mut line)?;
        ensure!(
            line.trim() == "ready",
            "role process did not get ready: {line:?}"
        );
        Ok(())
    }

    fn wait(&mut self, timeout: Duration) -> anyhow::Result<()> {
        let deadline = now_ns() + timeout.as_nanos() as u64;
        while now_ns() < deadline {
            if let Some(status) = self.child.try_wait()? {
                ensure!(status.success(), "role process failed: {status}");
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        bail!("role process did not finish in {timeout:?}")
    }
}

impl Drop for RoleProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // SIGTERM first: an iceoryx2 role then removes its resources itself.
            // SAFETY: kill(2) on our own, not yet reaped, child.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
            if self.wait(Duration::from_secs(3)).is_err() {
                let _ = self.child.kill();
            }
        }
        let _ = self.child.wait();
    }
}

fn cpu_arg(cpu: Option<usize>) -> Vec<String> {
    cpu.map(|c| vec!["--cpu".to_string(), c.to_string()])
        .unwrap_or_default()
}

fn pin_self(cpu: Option<usize>, allowed: &[usize]) -> anyhow::Result<()> {
    match cpu {
        Some(c) => pin_to_cpus(&[c]),
        None => pin_to_cpus(allowed),
    }
    .context("pinning")
}

fn ready() {
    println!("ready");
    let _ = std::io::stdout().flush();
}

fn run_role(role: Role) -> anyhow::Result<()> {
    match role {
        Role::IpcSource {
            instance,
            rate,
            count,
            cpu,
        } => {
            pin_role(cpu)?;
            let bus = Bus::open(&Instance::new(&instance)?, "source")?;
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
        Role::IpcRelay { instance, cpu } => {
            pin_role(cpu)?;
            let bus = Bus::open(&Instance::new(&instance)?, "relay")?;
            let sub = bus.subscriber(&PROBE[0])?;
            let publisher = bus.publisher(&PROBE[1])?;
            let ws = WaitSetBuilder::new()
                .create::<Ipc>()
                .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
            let _guard = ws
                .attach_notification(sub.listener())
                .map_err(|e| anyhow::anyhow!("attach: {e:?}"))?;
            ready();
            let mut failure = None;
            ws.wait_and_process(|_| {
                match sub.drain(|p| {
                    // The one thing the relay does besides forwarding: stamp the hop.
                    let p = Probe {
                        stamps_ns: [now_ns(), 0, 0, 0, 0],
                        ..p
                    };
                    if let Err(e) = publisher.send(p) {
                        failure.get_or_insert(e);
                    }
                }) {
                    Ok(_) if failure.is_none() => CallbackProgression::Continue,
                    Ok(_) => CallbackProgression::Stop,
                    Err(e) => {
                        failure = Some(e);
                        CallbackProgression::Stop
                    }
                }
            })
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
            failure.map_or(Ok(()), |e| Err(e.into()))
        }
        Role::UdsSource {
            dir,
            rate,
            count,
            cpu,
        } => {
            pin_role(cpu)?;
            let mut out = connect(&dir.join("relay.sock"))?;
            ready();
            paced(rate, count, |seq| {
                out.write_all(&probe_bytes(seq, now_ns()))?;
                Ok(())
            })
        }
        Role::UdsRelay { dir, cpu } => {
            pin_role(cpu)?;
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
        Role::FrameConsumer {
            transport: Transport::Iceoryx2,
            index,
            at,
        } => {
            let bus = Bus::open(&Instance::new(&at)?, &format!("consumer{index}"))?;
            let frames = bus.frame_subscriber(Eye::Left)?;
            let acks = bus.publisher(&PROBE[2])?;
            let ws = WaitSetBuilder::new()
                .create::<Ipc>()
                .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
            let _guard = ws
                .attach_notification(frames.listener())
                .map_err(|e| anyhow::anyhow!("attach: {e:?}"))?;
            ready();
            let mut failure = None;
            ws.wait_and_process(|_| {
                let drained = frames.drain(|h, pixels| {
                    let sum = touch(pixels);
                    let ack = Probe {
                        seq: h.seq,
                        t_ns: h.t_ns,
                        stamps_ns: [now_ns(), sum, 0, 0, 0],
                        sender: index,
                        _pad: 0,
                    };
                    if let Err(e) = acks.send(ack) {
                        failure.get_or_insert(e);
                    }
                });
                if let Err(e) = drained {
                    failure.get_or_insert(e);
                }
                if failure.is_some() {
                    CallbackProgression::Stop
                } else {
                    CallbackProgression::Continue
                }
            })
            .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
            failure.map_or(Ok(()), |e| Err(e.into()))
        }
        Role::FrameConsumer {
            transport: Transport::Uds,
            at,
            ..
        } => {
            let mut sock = connect(&Path::new(&at).join("frames.sock"))?;
            ready();
            let mut header = [0u8; 16];
            let mut pixels = Vec::new();
            while read_full(&mut sock, &mut header)? {
                let seq = u64::from_le_bytes(header[..8].try_into().expect("8 bytes"));
                let len = u64::from_le_bytes(header[8..].try_into().expect("8 bytes")) as usize;
                pixels.resize(len, 0);
                ensure!(read_full(&mut sock, &mut pixels)?, "frame cut short");
                let sum = touch(&pixels);
                let mut ack = [0u8; 24];
                ack[..8].copy_from_slice(&seq.to_le_bytes());
                ack[8..16].copy_from_slice(&now_ns().to_le_bytes());
                ack[16..].copy_from_slice(&sum.to_le_bytes());
                sock.write_all(&ack)?;
            }
            Ok(())
        }
    }
}

fn pin_role(cpu: Option<usize>) -> anyhow::Result<()> {
    if let Some(c) = cpu {
        pin_to_cpus(&[c]).with_context(|| format!("pinning to CPU {c}"))?;
    }
    Ok(())
}

/// Calls `f(seq)` for seq = 1..=count at `rate` Hz on an absolute grid (no drift).
fn paced(
    rate: f64,
    count: u64,
    mut f: impl FnMut(u64) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let period = (1e9 / rate) as u64;
    let mut next = now_ns() + period;
    for seq in 1..=count {
        sleep_until_ns(next);
        f(seq)?;
        next += period;
    }
    Ok(())
}

/// A consumer's proof that it read the frame: a checksum of every 64th byte (one per cache line).
fn touch(pixels: &[u8]) -> u64 {
    pixels.iter().step_by(64).map(|&b| b as u64).sum()
}

const PROBE_BYTES: usize = std::mem::size_of::<Probe>();

fn probe_bytes(seq: u64, t_ns: u64) -> [u8; PROBE_BYTES] {
    let mut b = [0u8; PROBE_BYTES];
    b[..8].copy_from_slice(&seq.to_le_bytes());
    b[8..16].copy_from_slice(&t_ns.to_le_bytes());
    b
}

/// Fills `buf`; false on a clean end of stream before the first byte.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<bool> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) if got == 0 => return Ok(false),
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(true)
}

fn connect(path: &Path) -> anyhow::Result<UnixStream> {
    let deadline = now_ns() + 5_000_000_000;
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(_) if now_ns() < deadline => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => return Err(e).with_context(|| format!("connecting to {}", path.display())),
        }
    }
}

// ---------------------------------------------------------------------------------------------------------
// Floors

/// The first probes of a run connect and warm caches; they are not part of the floor.
const WARMUP: u64 = 20;

fn measure_floors(
    allowed: &[usize],
    rate: f64,
    count: u64,
) -> anyhow::Result<(FloorResult, FloorResult)> {
    let mut ipc = Vec::new();
    let mut uds = Vec::new();
    for placement in Placement::ALL {
        let Some(cpus) = placement.cpus(allowed) else {
            println!(
                "{}: not measured (needs 2 CPUs; allowed {allowed:?})",
                placement.name()
            );
            continue;
        };
        pin_self(cpus[2], allowed)?;
        ipc.push((placement.name(), ipc_floor(cpus, rate, count)?));
        uds.push((placement.name(), uds_floor(cpus, rate, count)?));
        pin_self(None, allowed)?;
    }
    Ok((floor_result(ipc)?, floor_result(uds)?))
}

fn floor_result(by: Vec<(&'static str, FloorCase)>) -> anyhow::Result<FloorResult> {
    let (placement, best) = *by
        .iter()
        .min_by(|a, b| a.1.total.p50.total_cmp(&b.1.total.p50))
        .context("no placement measured")?;
    Ok(FloorResult {
        p50: best.total.p50,
        p99: best.total.p99,
        placement,
        by_placement: by.into_iter().collect(),
    })
}

/// How long past the nominal duration a floor run may take before it is called stuck.
fn run_timeout(rate: f64, count: u64) -> Duration {
    Duration::from_secs_f64(count as f64 / rate + 10.0)
}

fn ipc_floor(cpus: [Option<usize>; 3], rate: f64, count: u64) -> anyhow::Result<FloorCase> {
    let instance = fresh_instance()?;
    let bus = Bus::open(&instance, "sink")?;
    let sink = bus.subscriber(&PROBE[1])?;
    let mut relay = RoleProcess::spawn(
        &[
            vec![
                "ipc-relay".into(),
                "--instance".into(),
                instance.name().into(),
            ],
            cpu_arg(cpus[1]),
        ]
        .concat(),
    )?;
    relay.ready()?;
    let mut source = RoleProcess::spawn(
        &[
            vec![
                "ipc-source".into(),
                "--instance".into(),
                instance.name().into(),
                "--rate".into(),
                rate.to_string(),
                "--count".into(),
                (count + WARMUP).to_string(),
            ],
            cpu_arg(cpus[0]),
        ]
        .concat(),
    )?;
    source.ready()?;
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _guard = ws
        .attach_notification(sink.listener())
        .map_err(|e| anyhow::anyhow!("attach: {e:?}"))?;
    let mut lat = HopLatencies::new();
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

fn uds_floor(cpus: [Option<usize>; 3], rate: f64, count: u64) -> anyhow::Result<FloorCase> {
    let dir = fresh_dir()?;
    let listener = UnixListener::bind(dir.join("sink.sock"))?;
    let dir_arg = dir.to_string_lossy().to_string();
    let mut relay = RoleProcess::spawn(
        &[
            vec!["uds-relay".into(), "--dir".into(), dir_arg.clone()],
            cpu_arg(cpus[1]),
        ]
        .concat(),
    )?;
    relay.ready()?;
    let (mut input, _) = listener.accept()?;
    let mut source = RoleProcess::spawn(
        &[
            vec![
                "uds-source".into(),
                "--dir".into(),
                dir_arg,
                "--rate".into(),
                rate.to_string(),
                "--count".into(),
                (count + WARMUP).to_string(),
            ],
            cpu_arg(cpus[0]),
        ]
        .concat(),
    )?;
    source.ready()?;
    input.set_read_timeout(Some(run_timeout(rate, count)))?;
    let mut lat = HopLatencies::new();
    let mut buf = [0u8; PROBE_BYTES];
    // The relay closes its end when the source has finished.
    while read_full(&mut input, &mut buf)? {
        let now = now_ns();
        let seq = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes"));
        let t = u64::from_le_bytes(buf[8..16].try_into().expect("8 bytes"));
        let relayed = u64::from_le_bytes(buf[16..24].try_into().expect("8 bytes"));
        if seq > WARMUP {
            lat.record(t, relayed, now);
        }
    }
    source.wait(Duration::from_secs(5))?;
    relay.wait(Duration::from_secs(5))?;
    let _ = std::fs::remove_dir_all(&dir);
    lat.case().context("UDS floor")
}

// ---------------------------------------------------------------------------------------------------------
// Frame transport

fn measure_frames(frames: u64, rate: f64) -> anyhow::Result<Vec<FrameCase>> {
    let mut cases = Vec::new();
    for (width, height) in [(320u32, 240u32), (1280, 720)] {
        // A frame already in the producer's memory (as from a V4L2 buffer); not all zeros.
        let bytes = (width * height * 2) as usize;
        let frame: Vec<u8> = (0..bytes).map(|i| (i * 7 % 251) as u8).collect();
        for consumers in [1u32, 3] {
            let iox = frames_iceoryx2(&frame, width, height, consumers, frames, rate)?;
            let uds = frames_uds(&frame, consumers, frames, rate)?;
            cases.push(FrameCase {
                width,
                height,
                bytes,
                consumers,
                uds_over_iceoryx2_p50: (uds.p50 / iox.p50 * 10.0).round() / 10.0,
                iceoryx2_us: iox,
                uds_us: uds,
            });
        }
    }
    Ok(cases)
}

fn consumer_args(transport: &str, index: u32, at: &str) -> Vec<String> {
    vec![
        "frame-consumer".into(),
        "--transport".into(),
        transport.into(),
        "--index".into(),
        index.to_string(),
        "--at".into(),
        at.into(),
    ]
}

fn frames_iceoryx2(
    frame: &[u8],
    width: u32,
    height: u32,
    consumers: u32,
    frames: u64,
    rate: f64,
) -> anyhow::Result<Percentiles> {
    let instance = fresh_instance()?;
    let bus = Bus::open(&instance, "producer")?;
    let publisher = bus.frame_publisher(Eye::Left, frame.len())?;
    let acks = bus.subscriber(&PROBE[2])?;
    let mut procs = Vec::new();
    for i in 0..consumers {
        let mut p = RoleProcess::spawn(&consumer_args("iceoryx2", i, instance.name()))?;
        p.ready()?;
        procs.push(p);
    }
    let mut lat = Latencies::new();
    let expected_sum = touch(frame);
    let period = (1e9 / rate) as u64;
    let mut next = now_ns() + period;
    for seq in 1..=frames + WARMUP {
        sleep_until_ns(next);
        next += period;
        let start = now_ns();
        let header = FrameHeader {
            seq,
            t_ns: start,
            camera: 0,
            width,
            height,
            stride: width * 2,
            fourcc: FOURCC_YUYV,
            bytes_used: frame.len() as u32,
            ..Default::default()
        };
        publisher.send_slice(header, frame)?;
        let mut done = 0;
        let mut last_ns = 0;
        while done < consumers {
            let ack = acks
                .receive_timeout(Duration::from_secs(5))?
                .with_context(|| {
                    format!("frame {seq}: only {done} of {consumers} consumers acknowledged")
                })?;
            if ack.seq == seq {
                ensure!(
                    ack.stamps_ns[1] == expected_sum,
                    "consumer {} read wrong bytes",
                    ack.sender
                );
                done += 1;
                last_ns = last_ns.max(ack.stamps_ns[0]);
            }
        }
        if seq > WARMUP {
            lat.record(start, last_ns);
        }
    }
    lat.percentiles().context("iceoryx2 frames")
}

fn frames_uds(frame: &[u8], consumers: u32, frames: u64, rate: f64) -> anyhow::Result<Percentiles> {
    let dir = fresh_dir()?;
    let listener = UnixListener::bind(dir.join("frames.sock"))?;
    let dir_arg = dir.to_string_lossy().to_string();
    let mut procs = Vec::new();
    let mut socks = Vec::new();
    for i in 0..consumers {
        let mut p = RoleProcess::spawn(&consumer_args("uds", i, &dir_arg))?;
        p.ready()?;
        let (s, _) = listener.accept()?;
        s.set_read_timeout(Some(Duration::from_secs(5)))?;
        socks.push(s);
        procs.push(p);
    }
    let mut lat = Latencies::new();
    let expected_sum = touch(frame);
    let period = (1e9 / rate) as u64;
    let mut next = now_ns() + period;
    let mut header = [0u8; 16];
    header[8..].copy_from_slice(&(frame.len() as u64).to_le_bytes());
    for seq in 1..=frames + WARMUP {
        sleep_until_ns(next);
        next += period;
        let start = now_ns();
        header[..8].copy_from_slice(&seq.to_le_bytes());
        for s in &mut socks {
            s.write_all(&header)?;
            s.write_all(frame)?;
        }
        let mut last_ns = 0;
        for s in &mut socks {
            let mut ack = [0u8; 24];
            ensure!(read_full(s, &mut ack)?, "a UDS consumer hung up");
            ensure!(
                u64::from_le_bytes(ack[..8].try_into()?) == seq,
                "ack out of order"
            );
            ensure!(
                u64::from_le_bytes(ack[16..].try_into()?) == expected_sum,
                "consumer read wrong bytes"
            );
            last_ns = last_ns.max(u64::from_le_bytes(ack[8..16].try_into()?));
        }
        if seq > WARMUP {
            lat.record(start, last_ns);
        }
    }
    drop(socks);
    for p in &mut procs {
        p.wait(Duration::from_secs(5))?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    lat.percentiles().context("UDS frames")
}
