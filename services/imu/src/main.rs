//! gaze-imu: the Xsens MTx driver. Opens the serial port, configures the device, and publishes an
//! `ImuSample` on `imu` for every MTData frame, time-stamped when the frame's last byte arrived. Bad bytes
//! are counted, never published; a device that vanishes or falls silent is reopened with backoff.

use anyhow::{Context, Result, bail};
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Pub};
use gaze_common::clock::now_ns;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{Health, ImuSample, ProcState, imu_flags};
use gaze_common::topics::{HEALTH, IMU};
use gaze_imu::config::XsensConfig;
use gaze_imu::decoder::Decoder;
use gaze_imu::frame::MAX_STD_LEN;
use gaze_imu::message::{Command, Reply};
use gaze_imu::mtdata::{MtData, OutputFormat};
use gaze_imu::sample::{CounterTracker, to_imu_sample};
use gaze_imu::setup::{Progress, Setup};
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "Xsens MTx driver: serial MT binary protocol → ImuSample on the bus")]
struct Cli {
    /// Device file (port, baud, output, limits, timing).
    #[arg(long, default_value = "config/devices/xsens.toml")]
    config: PathBuf,
    /// Serial device, instead of the file's `port` (the simulator passes its symlink).
    #[arg(long)]
    port: Option<String>,
}

/// Everything the driver counts; published in `health`.
#[derive(Debug, Default)]
struct Counters {
    published: u64,
    counter_gaps: u64,
    missed_samples: u64,
    bad_mtdata: u64,
    rejected: u64,
    ignored: u64,
    opens: u64,
    setups: u64,
}

enum Phase {
    Setup { setup: Setup, deadline_ns: u64 },
    Measuring { last_data_ns: u64 },
}

/// Why a session with the device ended.
enum End {
    Terminated,
    Lost(anyhow::Error),
}

struct Driver {
    cfg: XsensConfig,
    format: OutputFormat,
    imu: Pub<ImuSample>,
    health: Pub<Health>,
    heartbeat: Heartbeat,
    next_beat_ns: u64,
    decoder: Decoder,
    /// (stream offset one past a read chunk, when it arrived), oldest first.
    arrivals: VecDeque<(u64, u64)>,
    tracker: CounterTracker,
    seq: u64,
    n: Counters,
}

impl Driver {
    fn beat(&mut self, state: ProcState) {
        let now = now_ns();
        if now < self.next_beat_ns {
            return;
        }
        self.next_beat_ns = now + HEARTBEAT_PERIOD_NS;
        let d = self.decoder.stats();
        let n = &self.n;
        let h = self.heartbeat.beat(
            state,
            0,
            &[
                ("published", n.published),
                ("counter_gaps", n.counter_gaps),
                ("missed_samples", n.missed_samples),
                ("bad_checksum", d.bad_checksum),
                ("truncated", d.truncated),
                ("bad_length", d.bad_length),
                ("garbage_bytes", d.garbage_bytes),
                ("bad_mtdata", n.bad_mtdata),
                ("rejected", n.rejected),
                ("ignored", n.ignored),
                ("opens", n.opens),
                ("setups", n.setups),
            ],
        );
        // Late subscribers (recorder, tests) are connected on the next send.
        let _ = self.imu.update_connections();
        let _ = self.health.update_connections();
        if let Err(e) = self.health.send(h) {
            tracing::warn!("heartbeat not sent: {e}");
        }
    }

    fn open(&self) -> Result<TTYPort> {
        let port = serialport::new(&self.cfg.port, self.cfg.baud)
            .timeout(Duration::from_millis(self.cfg.timing.poll_ms))
            .open_native()
            .with_context(|| format!("open {}", self.cfg.port))?;
        // Whatever the device sent while nobody listened is stale.
        if let Err(e) = port.clear(ClearBuffer::Input) {
            tracing::debug!("could not flush the input buffer: {e}");
        }
        Ok(port)
    }

    fn send(port: &mut TTYPort, cmd: Command) -> Result<()> {
        port.write_all(&cmd.to_bytes())
            .with_context(|| format!("write {cmd:?}"))
    }

    /// When the byte just before stream offset `end` arrived.
    fn arrival_of(&mut self, end: u64) -> u64 {
        while self.arrivals.len() > 1 && self.arrivals[0].0 < end {
            self.arrivals.pop_front();
        }
        self.arrivals.front().map_or_else(now_ns, |a| a.1)
    }

    fn publish(&mut self, data: &[u8], t_ns: u64) {
        let m = match MtData::parse(&self.format, data) {
            Ok(m) => m,
            Err(e) => {
                self.n.bad_mtdata += 1;
                tracing::debug!("MTData not decoded: {e}");
                return;
            }
        };
        let missed = m.counter.map_or(0, |c| self.tracker.missed(c));
        let mut s = match to_imu_sample(&m, &self.cfg.limits) {
            Ok(s) => s,
            Err(e) => {
                self.n.rejected += 1;
                tracing::debug!(counter = ?m.counter, "measurement rejected: {e}");
                return;
            }
        };
        if missed > 0 {
            self.n.counter_gaps += 1;
            self.n.missed_samples += missed as u64;
            s.flags |= imu_flags::COUNTER_GAP;
        }
        self.seq += 1;
        s.seq = self.seq;
        s.t_ns = t_ns;
        match self.imu.send(s) {
            Ok(_) => self.n.published += 1,
            Err(e) => tracing::warn!("sample not sent: {e}"),
        }
    }

    /// Handles every complete frame; returns an error if the device refused the configuration.
    fn handle_frames(&mut self, port: &mut TTYPort, phase: &mut Phase) -> Result<()> {
        while let Some(f) = self.decoder.next_frame() {
            let (mid, end) = (f.mid, f.end);
            // Copy out: the frame borrows the decoder, which `publish` needs for its counters.
            let mut data = [0u8; MAX_STD_LEN];
            let data = {
                let n = f.data.len();
                data[..n].copy_from_slice(f.data);
                &data[..n]
            };
            let t_ns = self.arrival_of(end);
            let reply = Reply::new(mid, data);
            match phase {
                Phase::Measuring { last_data_ns } => match reply {
                    Reply::MtData(d) => {
                        *last_data_ns = t_ns;
                        self.publish(d, t_ns);
                    }
                    other => {
                        self.n.ignored += 1;
                        tracing::debug!(?other, "unexpected message while measuring");
                    }
                },
                Phase::Setup { setup, deadline_ns } => match setup.on_reply(&reply) {
                    Progress::Waiting => self.n.ignored += 1,
                    Progress::Send(cmd) => {
                        Self::send(port, cmd)?;
                        *deadline_ns = now_ns() + self.cfg.timing.reply_timeout_ms * 1_000_000;
                    }
                    Progress::Done { device_id } => {
                        self.n.setups += 1;
                        self.tracker.reset();
                        tracing::info!(
                            device_id = device_id.map(|d| format!("{d:08X}")),
                            rate_hz = self.cfg.output.rate_hz,
                            bytes = self.format.data_len(),
                            "device configured, measuring"
                        );
                        *phase = Phase::Measuring {
                            last_data_ns: now_ns(),
                        };
                    }
                    Progress::Failed(e) => bail!("configuration failed: {e}"),
                },
            }
        }
        let consumed = self.decoder.consumed();
        while self.arrivals.len() > 1 && self.arrivals[0].0 <= consumed {
            self.arrivals.pop_front();
        }
        Ok(())
    }

    /// One open port: configure, then stream until the device is lost or we are told to stop.
    fn session(&mut self, bus: &Bus, port: &mut TTYPort) -> End {
        let mut setup = Setup::new(
            self.format,
            self.cfg.period_ticks(),
            self.cfg.timing.setup_attempts,
        );
        let first = match setup.start() {
            Progress::Send(c) => c,
            other => unreachable!("a setup starts by sending, not {other:?}"),
        };
        if let Err(e) = Self::send(port, first) {
            return End::Lost(e);
        }
        let reply_timeout_ns = self.cfg.timing.reply_timeout_ms * 1_000_000;
        let silence_ns = self.cfg.timing.silence_timeout_ms * 1_000_000;
        let mut phase = Phase::Setup {
            setup,
            deadline_ns: now_ns() + reply_timeout_ns,
        };
        let mut buf = [0u8; 4096];
        loop {
            if bus.node().wait(Duration::ZERO).is_err() {
                return End::Terminated;
            }
            let state = match phase {
                Phase::Measuring { .. } => ProcState::Running,
                Phase::Setup { .. } => ProcState::Starting,
            };
            self.beat(state);
            match port.read(&mut buf) {
                Ok(0) => return End::Lost(anyhow::anyhow!("end of file on the port")),
                Ok(n) => {
                    let t = now_ns();
                    self.decoder.push(&buf[..n]);
                    self.arrivals.push_back((self.decoder.offset(), t));
                }
                Err(e) if e.kind() == ErrorKind::TimedOut => self.decoder.idle(),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return End::Lost(anyhow::Error::new(e).context("read")),
            }
            if let Err(e) = self.handle_frames(port, &mut phase) {
                return End::Lost(e);
            }
            let now = now_ns();
            match &mut phase {
                Phase::Setup { setup, deadline_ns } if now > *deadline_ns => {
                    match setup.on_timeout() {
                        Progress::Send(cmd) => {
                            tracing::debug!(?cmd, "no acknowledgement yet, sending again");
                            if let Err(e) = Self::send(port, cmd) {
                                return End::Lost(e);
                            }
                            *deadline_ns = now + reply_timeout_ns;
                        }
                        Progress::Failed(e) => {
                            return End::Lost(anyhow::anyhow!("configuration failed: {e}"));
                        }
                        other => unreachable!("a timeout never yields {other:?}"),
                    }
                }
                Phase::Measuring { last_data_ns } if now > *last_data_ns + silence_ns => {
                    return End::Lost(anyhow::anyhow!(
                        "no MTData for {} ms",
                        self.cfg.timing.silence_timeout_ms
                    ));
                }
                _ => {}
            }
        }
    }

    /// Sleeps `ms` in poll-sized steps, still beating; false if told to stop.
    fn wait(&mut self, bus: &Bus, ms: u64) -> bool {
        let until = now_ns() + ms * 1_000_000;
        while now_ns() < until {
            if bus
                .node()
                .wait(Duration::from_millis(self.cfg.timing.poll_ms))
                .is_err()
            {
                return false;
            }
            self.beat(ProcState::Degraded);
        }
        true
    }

    fn run(&mut self, bus: &Bus) {
        let mut backoff = self.cfg.timing.reopen_min_ms;
        loop {
            self.beat(ProcState::Degraded);
            match self.open() {
                Ok(mut port) => {
                    self.n.opens += 1;
                    tracing::info!(port = %self.cfg.port, baud = self.cfg.baud, "port open");
                    let setups = self.n.setups;
                    match self.session(bus, &mut port) {
                        End::Terminated => return,
                        End::Lost(e) => {
                            tracing::warn!("device lost: {e:#}; reopening");
                            // Bytes of a frame cut off by the loss will never be completed.
                            self.decoder.idle();
                            if self.n.setups > setups {
                                backoff = self.cfg.timing.reopen_min_ms;
                            }
                        }
                    }
                }
                Err(e) => tracing::warn!("{e:#}; retrying in {backoff} ms"),
            }
            if !self.wait(bus, backoff) {
                return;
            }
            backoff = (backoff * 2).min(self.cfg.timing.reopen_max_ms);
        }
    }
}

fn main() -> Result<()> {
    gaze_common::logging::init();
    let cli = Cli::parse();
    let mut cfg: XsensConfig = gaze_common::config::load(&cli.config)?;
    if let Some(port) = cli.port {
        cfg.port = port;
    }
    let instance = Instance::from_env()?;
    let bus = Bus::open(&instance, "imu")?;
    let mut driver = Driver {
        format: cfg.format(),
        imu: bus.publisher(&IMU)?,
        health: bus.publisher(&HEALTH)?,
        heartbeat: Heartbeat::new("imu"),
        next_beat_ns: 0,
        decoder: Decoder::new(MAX_STD_LEN),
        arrivals: VecDeque::new(),
        tracker: CounterTracker::default(),
        seq: 0,
        n: Counters::default(),
        cfg,
    };
    tracing::info!(instance = instance.name(), "gaze-imu starting");
    driver.run(&bus);
    // A last heartbeat so observers see the final counters.
    driver.next_beat_ns = 0;
    driver.beat(ProcState::Stopped);
    tracing::info!(published = driver.n.published, "gaze-imu stopped");
    Ok(())
}
