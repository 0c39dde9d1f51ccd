//! The driver service: open the port, configure the device (`setup`), then publish an `ImuSample` for every
//! MTData frame, time-stamped when the frame's last byte arrived, decoded as the device's Configuration says.
//! Bad bytes are counted, never published. A session ends when the device vanishes, falls silent or refuses
//! the configuration; the port is then reopened after a backoff that doubles up to `reopen_max_ms` and starts
//! over from `reopen_min_ms` after a session that configured the device. A device that does not answer at
//! one rate is looked for at the next of `XsensConfig::bauds`; found at another rate than `baud`, it is
//! switched and the port reopened at once at `baud`.
//!
//! Generic over the device (`Device`: the serial port, a script in the tests), the ports, the pause between
//! reads and the clock, so that the session and the reopen loop are tested without a tty or a bus.

use crate::config::XsensConfig;
use crate::decoder::Decoder;
use crate::frame::MAX_STD_LEN;
use crate::message::{Command, Reply, baud_code};
use crate::mtdata::{MtData, OutputFormat};
use crate::sample::{CounterTracker, to_imu_sample};
use crate::setup::{Progress, Setup, SetupError, Start};
use anyhow::{Context, Result};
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

/// Where the bytes come from: opened again after every lost session, and at a new rate after the device
/// was switched to it.
pub trait Device {
    type Port: Read + Write;
    fn open(&mut self, baud: u32) -> Result<Self::Port>;
}

/// The configured serial port. Reads time out after `poll_ms`, so the driver keeps its heartbeat.
pub struct SerialDevice {
    pub port: String,
    pub poll_ms: u64,
}

impl Device for SerialDevice {
    type Port = TTYPort;

    fn open(&mut self, baud: u32) -> Result<TTYPort> {
        let port = serialport::new(&self.port, baud)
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
    /// Nothing answered at this rate.
    Unheard(SetupError),
    /// The device now runs at `baud`: reopen there at once.
    Switched {
        baud: u32,
    },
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
    /// The rates to look for the device at, and the one to open at next.
    bauds: Vec<u32>,
    baud_index: usize,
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
            bauds: cfg.bauds(),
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
            baud_index: 0,
        }
    }

    /// The setup for a port opened at `baud` (`after_reset`: just switched to it).
    fn new_setup(&self, baud: u32, after_reset: bool) -> Setup {
        let start = if after_reset {
            Start::AfterReset
        } else if baud == self.cfg.baud {
            Start::AtRate
        } else {
            Start::Switch {
                code: baud_code(self.cfg.baud).expect("validated with the file"),
                baud: self.cfg.baud,
            }
        };
        Setup::new(
            start,
            self.cfg.format(),
            self.cfg.period_ticks(),
            self.cfg.timing.setup_attempts,
        )
    }

    /// Opens, configures and streams, reopening with backoff, until `pause` says to stop.
    pub fn run(&mut self, device: &mut impl Device, pause: &mut impl Pause) {
        let t = self.cfg.timing;
        let mut backoff = Backoff::new(t.reopen_min_ms, t.reopen_max_ms);
        let mut switched_to = None;
        loop {
            self.beat(ProcState::Degraded);
            let baud = switched_to.unwrap_or(self.bauds[self.baud_index]);
            let delay = match device.open(baud) {
                Ok(mut port) => {
                    self.n.opens += 1;
                    tracing::info!(port = %self.cfg.port, baud, "port open");
                    let setups = self.n.setups;
                    let setup = self.new_setup(baud, switched_to.take().is_some());
                    let end = self.session(&mut port, setup, pause);
                    // Bytes of a frame cut off by the loss or the new rate will never be completed.
                    self.decoder.idle();
                    if self.n.setups > setups {
                        backoff.reset();
                        self.baud_index = 0;
                    }
                    match end {
                        End::Terminated => return,
                        End::Switched { baud } => {
                            tracing::info!(
                                baud,
                                "the device takes the new rate at its reset; reopening"
                            );
                            switched_to = Some(baud);
                            continue;
                        }
                        End::Unheard(e) => {
                            self.baud_index = (self.baud_index + 1) % self.bauds.len();
                            let next = self.bauds[self.baud_index];
                            tracing::warn!("{e} ({baud}); trying {next}");
                        }
                        End::Lost(e) => tracing::warn!("device lost: {e:#}; reopening"),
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

    /// Acts on what the setup says; the end of the session, if it ends here.
    fn follow(&mut self, port: &mut impl Write, phase: &mut Phase, p: Progress) -> Option<End> {
        let reply_timeout_ns = self.cfg.timing.reply_timeout_ms * 1_000_000;
        let Phase::Setup { deadline_ns, .. } = phase else {
            unreachable!("the setup is followed only while configuring");
        };
        match p {
            Progress::Waiting => {}
            Progress::Listen => *deadline_ns = (self.clock)() + reply_timeout_ns,
            Progress::Send(cmds) => {
                for cmd in cmds {
                    if let Err(e) = Self::send(port, cmd) {
                        return Some(End::Lost(e));
                    }
                }
                *deadline_ns = (self.clock)() + reply_timeout_ns;
            }
            Progress::Reopen { baud } => return Some(End::Switched { baud }),
            Progress::Done {
                device_id,
                configuration,
                format,
            } => {
                self.n.setups += 1;
                self.tracker.reset();
                self.format = format;
                tracing::info!(
                    device_id = device_id.map(|d| format!("{d:08X}")),
                    rate_hz =
                        crate::message::PERIOD_TICK_HZ as f64 / configuration.period_ticks as f64,
                    bytes = configuration.data_len,
                    wire_ms = self.cfg.frame_wire_s() * 1e3,
                    "device configured as it reports, measuring"
                );
                *phase = Phase::Measuring {
                    last_data_ns: (self.clock)(),
                };
            }
            Progress::Failed(e @ SetupError::Unheard { .. }) => return Some(End::Unheard(e)),
            Progress::Failed(e) => {
                return Some(End::Lost(anyhow::anyhow!("configuration failed: {e}")));
            }
        }
        None
    }

    /// Handles every complete frame; the end of the session, if one ends it.
    fn handle_frames(&mut self, port: &mut impl Write, phase: &mut Phase) -> Option<End> {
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
            let progress = match phase {
                Phase::Measuring { last_data_ns } => {
                    match reply {
                        Reply::MtData(d) => {
                            *last_data_ns = t_ns;
                            self.publish(d, t_ns);
                        }
                        other => {
                            self.n.ignored += 1;
                            tracing::debug!(?other, "unexpected message while measuring");
                        }
                    }
                    continue;
                }
                Phase::Setup { setup, .. } => setup.on_reply(&reply),
            };
            if progress == Progress::Waiting {
                self.n.ignored += 1;
            }
            if let Some(end) = self.follow(port, phase, progress) {
                return Some(end);
            }
        }
        let consumed = self.decoder.consumed();
        while self.arrivals.len() > 1 && self.arrivals[0].0 <= consumed {
            self.arrivals.pop_front();
        }
        None
    }

    /// One open port: configure, then stream until the device is lost or we are told to stop.
    fn session(
        &mut self,
        port: &mut (impl Read + Write),
        mut setup: Setup,
        pause: &mut impl Pause,
    ) -> End {
        let first = setup.start();
        let silence_ns = self.cfg.timing.silence_timeout_ms * 1_000_000;
        let mut phase = Phase::Setup {
            setup,
            deadline_ns: 0,
        };
        if let Some(end) = self.follow(port, &mut phase, first) {
            return end;
        }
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
            if let Some(end) = self.handle_frames(port, &mut phase) {
                return end;
            }
            let now = (self.clock)();
            let progress = match &mut phase {
                Phase::Setup { setup, deadline_ns } if now > *deadline_ns => {
                    tracing::debug!(cmd = ?setup.current(), "no reply in time");
                    setup.on_timeout()
                }
                Phase::Measuring { last_data_ns } if now > *last_data_ns + silence_ns => {
                    return End::Lost(anyhow::anyhow!(
                        "no MTData for {} ms",
                        self.cfg.timing.silence_timeout_ms
                    ));
                }
                _ => continue,
            };
            if let Some(end) = self.follow(port, &mut phase, progress) {
                return end;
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
    use crate::message::{BAUD_CODES, ack, mid};
    use crate::mtdata::{OutputMode, OutputSettings};
    use anyhow::bail;
    use std::cell::{Cell, RefCell};
    use std::rc::Rc;

    const MS: u64 = 1_000_000;

    /// How one open of the device goes.
    #[derive(Debug, Clone, Copy)]
    enum Open {
        Refused,
        /// Opens, then the port ends before the device answers.
        Silent,
        /// Opens; the device answers at its rate only (deaf at another), and the port ends once it measures.
        Answers,
    }

    /// What the scripted MTx keeps between opens: its line rate, the rate SetBaudrate stored, whether it
    /// was reset (its WakeUp comes on the next open), and what it was set to output.
    struct Mtx {
        rate: u32,
        stored_rate: u32,
        woke_up: bool,
        mode: u16,
        settings: u32,
        period: u16,
    }

    /// The device as a script, noting when and at which rate it was opened.
    struct ScriptedDevice {
        now: Rc<Cell<u64>>,
        opens: VecDeque<Open>,
        opened: Vec<(u64, u32)>,
        mtx: Rc<RefCell<Mtx>>,
    }

    impl ScriptedDevice {
        fn new(now: Rc<Cell<u64>>, opens: &[Open], rate: u32) -> Self {
            Self {
                now,
                opens: opens.iter().copied().collect(),
                opened: Vec::new(),
                mtx: Rc::new(RefCell::new(Mtx {
                    rate,
                    stored_rate: rate,
                    woke_up: false,
                    mode: 0,
                    settings: 0,
                    period: 0,
                })),
            }
        }
    }

    impl Device for ScriptedDevice {
        type Port = ScriptedPort;
        fn open(&mut self, baud: u32) -> Result<ScriptedPort> {
            self.opened.push((self.now.get(), baud));
            let answers = match self.opens.pop_front() {
                Some(Open::Silent) => false,
                Some(Open::Answers) => true,
                Some(Open::Refused) | None => bail!("no such device"),
            };
            let mut replies = VecDeque::new();
            let mut mtx = self.mtx.borrow_mut();
            if answers && std::mem::take(&mut mtx.woke_up) && mtx.rate == baud {
                replies.extend(crate::frame::encode(mid::WAKE_UP, &[]).unwrap());
            }
            Ok(ScriptedPort {
                answers: answers && mtx.rate == baud,
                deaf: answers && mtx.rate != baud,
                measuring: false,
                now: self.now.clone(),
                mtx: self.mtx.clone(),
                written: Decoder::new(MAX_STD_LEN),
                replies,
            })
        }
    }

    /// A port to the scripted MTx. It ends once the device measures and has no more to say; a deaf one
    /// (wrong rate) times out reads, as a real line does.
    struct ScriptedPort {
        answers: bool,
        deaf: bool,
        measuring: bool,
        now: Rc<Cell<u64>>,
        mtx: Rc<RefCell<Mtx>>,
        written: Decoder,
        replies: VecDeque<u8>,
    }

    fn configuration(m: &Mtx) -> Vec<u8> {
        let len = OutputFormat::new(OutputMode(m.mode), OutputSettings(m.settings))
            .unwrap()
            .data_len() as u16;
        let mut d = vec![0u8; crate::configuration::LEN];
        d[4..6].copy_from_slice(&m.period.to_be_bytes());
        d[96..98].copy_from_slice(&1u16.to_be_bytes());
        d[98..102].copy_from_slice(&[0, 0x50, 1, 2]);
        d[102..104].copy_from_slice(&len.to_be_bytes());
        d[104..106].copy_from_slice(&m.mode.to_be_bytes());
        d[106..110].copy_from_slice(&m.settings.to_be_bytes());
        d
    }

    impl Write for ScriptedPort {
        fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
            self.written.push(bytes);
            while let Some(f) = self.written.next_frame() {
                let cmd = Command::from_frame(&f).expect("the driver sends commands");
                let mut m = self.mtx.borrow_mut();
                let data = match cmd {
                    Command::ReqDid => vec![0, 0x50, 1, 2],
                    Command::ReqConfiguration => configuration(&m),
                    Command::SetOutputMode(mode) => {
                        m.mode = mode.0;
                        vec![]
                    }
                    Command::SetOutputSettings(settings) => {
                        m.settings = settings.0;
                        vec![]
                    }
                    Command::SetPeriod(p) => {
                        m.period = p;
                        vec![]
                    }
                    Command::SetBaudrate(code) => {
                        m.stored_rate = BAUD_CODES.iter().find(|(_, c)| *c == code).unwrap().0;
                        vec![]
                    }
                    Command::Reset => {
                        m.rate = m.stored_rate;
                        m.woke_up = true;
                        vec![]
                    }
                    Command::GoToMeasurement => {
                        self.measuring = true;
                        vec![]
                    }
                    _ => vec![],
                };
                if self.answers && cmd != Command::WakeUpAck {
                    self.replies.extend(ack(&cmd, &data));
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
            if self.replies.is_empty() && (self.deaf || (self.answers && !self.measuring)) {
                self.now.set(self.now.get() + 10 * MS);
                return Err(ErrorKind::TimedOut.into());
            }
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

    /// What a run saw: when each open was tried (ms from the start) and at which rate, and the last
    /// heartbeat.
    struct Run {
        opened: Vec<(u64, u32)>,
        last: Health,
        device_rate: u32,
    }

    impl Run {
        fn times(&self) -> Vec<u64> {
            self.opened.iter().map(|o| o.0).collect()
        }
    }

    /// Runs the driver with `baud` on `opens` of a device at `device_rate` for `run_ms`.
    fn run_at(baud: u32, device_rate: u32, opens: &[Open], run_ms: u64) -> Run {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/devices/xsens.toml"
        );
        let mut cfg: XsensConfig = gaze_common::config::load(std::path::Path::new(path)).unwrap();
        cfg.baud = baud;
        cfg.timing.poll_ms = 10;
        cfg.timing.reopen_min_ms = 100;
        cfg.timing.reopen_max_ms = 1_000;
        let start = 5_000 * MS;
        let now = Rc::new(Cell::new(start));
        let clock = now.clone();
        let clock: Box<dyn Fn() -> u64> = Box::new(move || clock.get());
        let mut svc: Service = ImuService::new(cfg, Vec::new(), Vec::new(), clock);
        let mut device = ScriptedDevice::new(now.clone(), opens, device_rate);
        let mut pause = Until {
            now,
            stop_ns: start + run_ms * MS,
        };
        svc.run(&mut device, &mut pause);
        svc.stop();
        let opened = device
            .opened
            .iter()
            .map(|(t, b)| ((t - start) / MS, *b))
            .collect();
        let device_rate = device.mtx.borrow().rate;
        Run {
            opened,
            last: *svc.health.last().unwrap(),
            device_rate,
        }
    }

    fn run(opens: &[Open], run_ms: u64) -> Run {
        run_at(115_200, 115_200, opens, run_ms)
    }

    fn gaps(t: &[u64]) -> Vec<u64> {
        t.windows(2).map(|w| w[1] - w[0]).collect()
    }

    #[test]
    fn the_reopen_backoff_doubles_up_to_its_limit() {
        let r = run(&[Open::Refused; 8], 3_600);
        assert_eq!(gaps(&r.times()), [100, 200, 400, 800, 1_000, 1_000]);
        assert_eq!(r.last.counter(counter::OPENS), Some(0));
        assert_eq!(r.last.state, ProcState::Stopped as u32);
    }

    #[test]
    fn the_backoff_starts_over_after_a_session_that_configured_the_device_only() {
        use Open::*;
        let script = [Refused, Refused, Answers, Refused, Silent, Refused, Refused];
        let r = run(&script, 1_900);
        // After the configured session: the shortest delay again. After the silent one: no reset.
        assert_eq!(gaps(&r.times()), [100, 200, 100, 200, 400, 800]);
        assert_eq!(r.last.counter(counter::OPENS), Some(2));
        assert_eq!(r.last.counter(counter::SETUPS), Some(1));
    }

    #[test]
    fn a_device_at_another_rate_is_found_switched_and_reopened_at_the_configured_one() {
        let r = run_at(921_600, 115_200, &[Open::Answers; 4], 6_000);
        // Nothing at 921 600 (10 GoToConfig, each given 200 ms, 210 ms in reads of 10), then the probes:
        // 460 800 (after the backoff's 100 ms), then 115 200 (200 ms), where it answers and takes SetBaudrate
        // and Reset; the port is then reopened at once at 921 600, where the device's WakeUp is acknowledged
        // and it is configured.
        let rates: Vec<u32> = r.opened.iter().map(|o| o.1).collect();
        assert_eq!(rates[..4], [921_600, 460_800, 115_200, 921_600]);
        let t = r.times();
        assert_eq!(gaps(&t)[..2], [2_100 + 100, 2_100 + 200]);
        assert_eq!(t[3], t[2], "reopened at the new rate without a backoff");
        assert_eq!(r.device_rate, 921_600);
        assert_eq!(r.last.counter(counter::SETUPS), Some(1));
        assert_eq!(r.last.counter(counter::OPENS), Some(4));
    }
}
