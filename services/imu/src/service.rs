//! The driver service: open the port, configure the device (`setup`), then publish an `ImuSample` for every
//! MTData frame, time-stamped when the frame's last byte arrived. Bad bytes are counted, never published. A
//! session ends when the device vanishes, falls silent or refuses the configuration; the port is then
//! reopened after a backoff that doubles up to `reopen_max_ms` and starts over from `reopen_min_ms` after a
//! session that configured the device.
//!
//! Generic over the device (`Device`: the serial port, a script in the tests), the ports, the pause between
//! reads and the clock, so that the session and the reopen loop are tested without a tty or a bus.

use crate::config::XsensConfig;
use crate::decoder::Decoder;
use crate::frame::MAX_STD_LEN;
use crate::message::{Command, Reply};
use crate::mtdata::{MtData, OutputFormat};
use crate::sample::{CounterTracker, to_imu_sample};
use crate::setup::{Progress, Setup};
use anyhow::{Context, Result, bail};
use gaze_common::backoff::Backoff;
use gaze_common::health::Heartbeat;
use gaze_common::msg::{Health, ImuSample, ProcState, imu_flags};
use gaze_common::service_loop::{Connect, HeartbeatPacer, Pause, Publish};
use gaze_common::topics::heartbeat::imu as counter;
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::time::Duration;

/// The process name on the bus and in heartbeats.
pub const PROCESS: &str = "imu";

/// Where the bytes come from: opened again after every lost session.
pub trait Device {
    type Port: Read + Write;
    fn open(&mut self) -> Result<Self::Port>;
}

/// The configured serial port. Reads time out after `poll_ms`, so the driver keeps its heartbeat.
pub struct SerialDevice {
    pub port: String,
    pub baud: u32,
    pub poll_ms: u64,
}

impl Device for SerialDevice {
    type Port = TTYPort;

    fn open(&mut self) -> Result<TTYPort> {
        let port = serialport::new(&self.port, self.baud)
            .timeout(Duration::from_millis(self.poll_ms))
            .open_native()
            .with_context(|| format!("open {}", self.port))?;
        // Whatever the device sent while nobody listened is stale.
        if let Err(e) = port.clear(ClearBuffer::Input) {
            tracing::debug!("could not flush the input buffer: {e}");
        }
        Ok(port)
    }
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

/// The driver service: `I` where samples go, `H` where heartbeats go, `C` the clock (CLOCK_MONOTONIC ns).
pub struct ImuService<I, H, C> {
    cfg: XsensConfig,
    format: OutputFormat,
    imu: I,
    health: H,
    clock: C,
    heartbeat: Heartbeat,
    pacer: HeartbeatPacer,
    decoder: Decoder,
    /// (stream offset one past a read chunk, when it arrived), oldest first.
    arrivals: VecDeque<(u64, u64)>,
    tracker: CounterTracker,
    seq: u64,
    n: Counters,
}

impl<I, H, C> ImuService<I, H, C>
where
    I: Publish<ImuSample> + Connect,
    H: Publish<Health> + Connect,
    C: Fn() -> u64,
{
    pub fn new(cfg: XsensConfig, imu: I, health: H, clock: C) -> Self {
        Self {
            format: cfg.format(),
            cfg,
            imu,
            health,
            clock,
            heartbeat: Heartbeat::new(PROCESS),
            pacer: HeartbeatPacer::new(0),
            decoder: Decoder::new(MAX_STD_LEN),
            arrivals: VecDeque::new(),
            tracker: CounterTracker::default(),
            seq: 0,
            n: Counters::default(),
        }
    }

    /// Opens, configures and streams, reopening with backoff, until `pause` says to stop.
    pub fn run(&mut self, device: &mut impl Device, pause: &mut impl Pause) {
        let t = self.cfg.timing;
        let mut backoff = Backoff::new(t.reopen_min_ms, t.reopen_max_ms);
        loop {
            self.beat(ProcState::Degraded);
            let delay = match device.open() {
                Ok(mut port) => {
                    self.n.opens += 1;
                    tracing::info!(port = %self.cfg.port, baud = self.cfg.baud, "port open");
                    let setups = self.n.setups;
                    let End::Lost(e) = self.session(&mut port, pause) else {
                        return;
                    };
                    tracing::warn!("device lost: {e:#}; reopening");
                    // Bytes of a frame cut off by the loss will never be completed.
                    self.decoder.idle();
                    if self.n.setups > setups {
                        backoff.reset();
                    }
                    backoff.next_delay_ms()
                }
                Err(e) => {
                    let delay = backoff.next_delay_ms();
                    tracing::warn!("{e:#}; retrying in {delay} ms");
                    delay
                }
            };
            if !self.wait(pause, delay) {
                return;
            }
        }
    }

    /// A last heartbeat, at once, so that observers see the final counters. Returns the samples published.
    pub fn stop(&mut self) -> u64 {
        self.pacer.reset();
        self.beat(ProcState::Stopped);
        self.n.published
    }

    fn beat(&mut self, state: ProcState) {
        if !self.pacer.due((self.clock)()) {
            return;
        }
        let d = self.decoder.stats();
        let n = &self.n;
        let h = self.heartbeat.beat(
            state,
            0,
            &[
                (counter::PUBLISHED, n.published),
                (counter::COUNTER_GAPS, n.counter_gaps),
                (counter::MISSED_SAMPLES, n.missed_samples),
                (counter::BAD_CHECKSUM, d.bad_checksum),
                (counter::TRUNCATED, d.truncated),
                (counter::BAD_LENGTH, d.bad_length),
                (counter::GARBAGE_BYTES, d.garbage_bytes),
                (counter::BAD_MTDATA, n.bad_mtdata),
                (counter::REJECTED, n.rejected),
                (counter::IGNORED, n.ignored),
                (counter::OPENS, n.opens),
                (counter::SETUPS, n.setups),
            ],
        );
        // Late subscribers (recorder, tests) are connected on the next send.
        let _ = self.imu.update_connections();
        let _ = self.health.update_connections();
        if let Err(e) = self.health.publish(h) {
            tracing::warn!("heartbeat not sent: {e}");
        }
    }

    fn send(port: &mut impl Write, cmd: Command) -> Result<()> {
        port.write_all(&cmd.to_bytes())
            .with_context(|| format!("write {cmd:?}"))
    }

    /// When the byte just before stream offset `end` arrived.
    fn arrival_of(&mut self, end: u64) -> u64 {
        while self.arrivals.len() > 1 && self.arrivals[0].0 < end {
            self.arrivals.pop_front();
        }
        self.arrivals.front().map_or_else(&self.clock, |a| a.1)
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
        match self.imu.publish(s) {
            Ok(()) => self.n.published += 1,
            Err(e) => tracing::warn!("sample not sent: {e}"),
        }
    }

    /// Handles every complete frame; returns an error if the device refused the configuration.
    fn handle_frames(&mut self, port: &mut impl Write, phase: &mut Phase) -> Result<()> {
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
                        *deadline_ns =
                            (self.clock)() + self.cfg.timing.reply_timeout_ms * 1_000_000;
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
                            last_data_ns: (self.clock)(),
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
    fn session(&mut self, port: &mut (impl Read + Write), pause: &mut impl Pause) -> End {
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
            deadline_ns: (self.clock)() + reply_timeout_ns,
        };
        let mut buf = [0u8; 4096];
        loop {
            if !pause.pause(Duration::ZERO) {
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
                    let t = (self.clock)();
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
            let now = (self.clock)();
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
    fn wait(&mut self, pause: &mut impl Pause, ms: u64) -> bool {
        let until = (self.clock)() + ms * 1_000_000;
        while (self.clock)() < until {
            if !pause.pause(Duration::from_millis(self.cfg.timing.poll_ms)) {
                return false;
            }
            self.beat(ProcState::Degraded);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::ack;
    use std::cell::Cell;
    use std::rc::Rc;

    const MS: u64 = 1_000_000;

    /// How one open of the device goes.
    #[derive(Debug, Clone, Copy)]
    enum Open {
        Refused,
        /// Opens, then the port ends before the device answers.
        Silent,
        /// Opens, acknowledges the whole configuration, then the port ends.
        Configures,
    }

    /// The device as a script, noting when it was opened.
    struct ScriptedDevice {
        now: Rc<Cell<u64>>,
        opens: VecDeque<Open>,
        opened_at: Vec<u64>,
    }

    impl Device for ScriptedDevice {
        type Port = ScriptedPort;
        fn open(&mut self) -> Result<ScriptedPort> {
            self.opened_at.push(self.now.get());
            match self.opens.pop_front() {
                Some(Open::Silent) => Ok(ScriptedPort::new(false)),
                Some(Open::Configures) => Ok(ScriptedPort::new(true)),
                Some(Open::Refused) | None => bail!("no such device"),
            }
        }
    }

    /// A port that acknowledges every command it is sent (if `answers`), and ends once it has no more to say.
    struct ScriptedPort {
        answers: bool,
        written: Decoder,
        replies: VecDeque<u8>,
    }

    impl ScriptedPort {
        fn new(answers: bool) -> Self {
            Self {
                answers,
                written: Decoder::new(MAX_STD_LEN),
                replies: VecDeque::new(),
            }
        }
    }

    impl Write for ScriptedPort {
        fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
            self.written.push(bytes);
            while let Some(f) = self.written.next_frame() {
                let cmd = Command::from_frame(&f).expect("the driver sends commands");
                let data: &[u8] = if cmd == Command::ReqDid {
                    &[0, 0x50, 1, 2]
                } else {
                    &[]
                };
                if self.answers {
                    self.replies.extend(ack(&cmd, data));
                }
            }
            Ok(bytes.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Read for ScriptedPort {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.replies.len());
            for (b, r) in buf.iter_mut().zip(self.replies.drain(..n)) {
                *b = r;
            }
            Ok(n)
        }
    }

    /// Pauses move the clock; a termination request comes at `stop_ns`.
    struct Until {
        now: Rc<Cell<u64>>,
        stop_ns: u64,
    }

    impl Pause for Until {
        fn pause(&mut self, d: Duration) -> bool {
            if self.now.get() >= self.stop_ns {
                return false;
            }
            self.now.set(self.now.get() + d.as_nanos() as u64);
            true
        }
    }

    type Service = ImuService<Vec<ImuSample>, Vec<Health>, Box<dyn Fn() -> u64>>;

    /// Runs the driver on `opens` for `run_ms`; returns when each open was tried (ms from the start) and the
    /// last heartbeat.
    fn run(opens: &[Open], run_ms: u64) -> (Vec<u64>, Health) {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/devices/xsens.toml"
        );
        let mut cfg: XsensConfig = gaze_common::config::load(std::path::Path::new(path)).unwrap();
        cfg.timing.poll_ms = 10;
        cfg.timing.reopen_min_ms = 100;
        cfg.timing.reopen_max_ms = 1_000;
        let start = 5_000 * MS;
        let now = Rc::new(Cell::new(start));
        let clock = now.clone();
        let clock: Box<dyn Fn() -> u64> = Box::new(move || clock.get());
        let mut svc: Service = ImuService::new(cfg, Vec::new(), Vec::new(), clock);
        let mut device = ScriptedDevice {
            now: now.clone(),
            opens: opens.iter().copied().collect(),
            opened_at: Vec::new(),
        };
        let mut pause = Until {
            now,
            stop_ns: start + run_ms * MS,
        };
        svc.run(&mut device, &mut pause);
        svc.stop();
        let opened = device.opened_at.iter().map(|t| (t - start) / MS).collect();
        (opened, *svc.health.last().unwrap())
    }

    fn gaps(t: &[u64]) -> Vec<u64> {
        t.windows(2).map(|w| w[1] - w[0]).collect()
    }

    #[test]
    fn the_reopen_backoff_doubles_up_to_its_limit() {
        let (opened, last) = run(&[Open::Refused; 8], 3_600);
        assert_eq!(gaps(&opened), [100, 200, 400, 800, 1_000, 1_000]);
        assert_eq!(last.counter(counter::OPENS), Some(0));
        assert_eq!(last.state, ProcState::Stopped as u32);
    }

    #[test]
    fn the_backoff_starts_over_after_a_session_that_configured_the_device_only() {
        use Open::*;
        let script = [
            Refused, Refused, Configures, Refused, Silent, Refused, Refused,
        ];
        let (opened, last) = run(&script, 1_900);
        // After the configured session: the shortest delay again. After the silent one: no reset.
        assert_eq!(gaps(&opened), [100, 200, 100, 200, 400, 800]);
        assert_eq!(last.counter(counter::OPENS), Some(2));
        assert_eq!(last.counter(counter::SETUPS), Some(1));
    }
}
