//! The real gaze-imu process against the Xsens emulator on a real pseudo-terminal, observed on the bus.
//! The emulator runs in this test process (gaze-emu's library), so its own counts are exact and at hand.

use gaze_common::bus::{Bus, Instance, Sub};
use gaze_common::msg::{Health, ImuSample, imu_flags};
use gaze_common::topics::heartbeat::imu;
use gaze_common::topics::{HEALTH, IMU};
use gaze_emu::xsens::{
    EmuHandle, EmuOptions, Fault, FaultPlan, ImuSource, Measurement, SineMotion, spawn,
};
use gaze_test_support::{ChildGuard, ScratchInstance, binary};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

fn unique() -> ScratchInstance {
    ScratchInstance::new("ti").unwrap()
}

/// A run directory for the pty symlink, removed at the end.
struct RunDir(PathBuf);

impl RunDir {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("gaze-imu-{name}"));
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
    fn link(&self) -> PathBuf {
        self.0.join("imu.tty")
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// How long the driver has to stop on SIGTERM, at the end of a test or when its guard drops.
const STOP: Duration = Duration::from_secs(5);

/// The driver process on `link` with the shipped configuration; SIGTERM and reap on drop (killed if it
/// does not stop).
fn start_driver(instance: &Instance, link: &Path) -> ChildGuard {
    start_driver_with(instance, link, &shipped_config())
}

fn start_driver_with(instance: &Instance, link: &Path, config: &Path) -> ChildGuard {
    let child = Command::new(binary("gaze-imu"))
        .arg("--config")
        .arg(config)
        .arg("--port")
        .arg(link)
        .env(Instance::ENV, instance.name())
        .env("RUST_LOG", "warn")
        .spawn()
        .expect("start gaze-imu");
    ChildGuard::with_grace(child, STOP)
}

fn shipped_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/devices/xsens.toml")
}

fn fast_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/devices/xsens-fast.toml")
}

/// Everything the driver publishes, as this test saw it.
struct Observer {
    _bus: Bus,
    imu: Sub<ImuSample>,
    health: Sub<Health>,
    samples: Vec<ImuSample>,
    last_health: Option<Health>,
}

impl Observer {
    fn new(instance: &Instance) -> Self {
        let bus = Bus::open(instance, "test").unwrap();
        Self {
            imu: bus.subscriber(&IMU).unwrap(),
            health: bus.subscriber(&HEALTH).unwrap(),
            _bus: bus,
            samples: Vec::new(),
            last_health: None,
        }
    }

    fn pump(&mut self) {
        if let Some(s) = self.imu.receive_timeout(Duration::from_millis(20)).unwrap() {
            self.samples.push(s);
        }
        self.imu.drain(|s| self.samples.push(s)).unwrap();
        let mut last = None;
        self.health
            .drain(|h| {
                if h.name.as_str() == gaze_imu::service::PROCESS {
                    last = Some(h);
                }
            })
            .unwrap();
        if last.is_some() {
            self.last_health = last;
        }
    }

    /// Pumps until `done` holds or `timeout` passes; true if it held. Pumps at least once, however late
    /// this thread runs: what was delivered before the call is always taken.
    fn until(&mut self, timeout: Duration, mut done: impl FnMut(&Self) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            self.pump();
            if done(self) {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
        }
    }

    fn counter(&self, name: &str) -> u64 {
        self.last_health
            .as_ref()
            .and_then(|h| h.counter(name))
            .unwrap_or_else(|| panic!("no `{name}` in the imu heartbeat"))
    }

    /// Waits for the stream to have delivered `n` samples and the heartbeat to say so.
    fn settle(&mut self, n: usize, timeout: Duration) {
        let ok = self.until(timeout, |o| {
            o.samples.len() >= n
                && o.last_health
                    .as_ref()
                    .and_then(|h| h.counter(imu::PUBLISHED))
                    .is_some_and(|p| p as usize >= n)
        });
        assert!(
            ok,
            "got {} samples of {n}; last heartbeat {:?}",
            self.samples.len(),
            self.last_health
        );
        // Nothing more may come: the emulator has stopped streaming.
        self.until(Duration::from_millis(500), |_| false);
    }
}

fn emulator(link: PathBuf, faults: FaultPlan, slots: u64, reopen: Option<u64>) -> EmuHandle {
    emulator_with(link, faults, slots, reopen, Box::new(SineMotion::default()))
}

fn emulator_with(
    link: PathBuf,
    faults: FaultPlan,
    slots: u64,
    reopen_after: Option<u64>,
    source: Box<dyn ImuSource>,
) -> EmuHandle {
    spawn(
        EmuOptions {
            link,
            faults,
            max_slots: Some(slots),
            reopen_after,
        },
        source,
    )
    .unwrap()
}

fn counters(samples: &[ImuSample]) -> Vec<u32> {
    samples.iter().map(|s| s.sensor_counter).collect()
}

#[test]
fn ten_seconds_of_streaming_lose_nothing() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let mut obs = Observer::new(&instance);
    let emu = emulator(dir.link(), FaultPlan::default(), 600, None);
    let mut driver = start_driver(&instance, &dir.link());
    obs.settle(600, Duration::from_secs(45));
    let stats = emu.stop().unwrap();
    assert!(
        driver.terminate(STOP).is_some_and(|s| s.success()),
        "gaze-imu exits cleanly on SIGTERM"
    );

    assert_eq!(stats.good, 600);
    assert_eq!(obs.samples.len(), 600, "one sample per emulated frame");
    assert_eq!(counters(&obs.samples), (0..600).collect::<Vec<u32>>());
    for (i, s) in obs.samples.iter().enumerate() {
        assert_eq!(s.seq, i as u64 + 1);
        assert_eq!(s.flags & imu_flags::COUNTER_GAP, 0);
        assert_ne!(s.flags & imu_flags::HAS_ORIENTATION, 0);
        let g = s.acc.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!(
            (g - 9.81).abs() < 1e-3,
            "specific force at rest is gravity: {g}"
        );
        let q = s.quat.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!((q - 1.0).abs() < 1e-5);
    }
    // Stamped on arrival: never decreasing (frames read in one chunk share its time), and spread over the
    // emulated 10 s (wide margin: shared machine).
    assert!(obs.samples.windows(2).all(|w| w[1].t_ns >= w[0].t_ns));
    let span_s = (obs.samples[599].t_ns - obs.samples[0].t_ns) as f64 * 1e-9;
    assert!(
        (8.0..20.0).contains(&span_s),
        "600 samples at 60 Hz took {span_s} s"
    );
    for c in [
        imu::BAD_CHECKSUM,
        imu::TRUNCATED,
        imu::BAD_LENGTH,
        imu::GARBAGE_BYTES,
        imu::BAD_MTDATA,
        imu::REJECTED,
        imu::COUNTER_GAPS,
        imu::MISSED_SAMPLES,
    ] {
        assert_eq!(obs.counter(c), 0, "{c}");
    }
    assert_eq!(obs.counter(imu::PUBLISHED), 600);
    assert_eq!(obs.counter(imu::SETUPS), 1);
    drop(obs);
    let left = gaze_common::bus::leftover_resources(&instance);
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
}

#[test]
fn faulty_frames_are_counted_and_never_published() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let plan = FaultPlan {
        every: 10,
        kinds: vec![
            Fault::Garbage,
            Fault::BadChecksum,
            Fault::Truncate,
            Fault::Silence,
        ],
        silence_slots: 6,
    };
    let slots = 300u64;
    let delivered: Vec<u32> = (0..slots)
        .filter(|k| plan.slot(*k).delivers())
        .map(|k| k as u32)
        .collect();
    let lost = slots as usize - delivered.len();
    // Runs of lost slots: each is one counter gap at the next delivered sample.
    let gaps = delivered.windows(2).filter(|w| w[1] != w[0] + 1).count() as u64;

    let mut obs = Observer::new(&instance);
    let emu = emulator(dir.link(), plan, slots, None);
    let _driver = start_driver(&instance, &dir.link());
    obs.settle(delivered.len(), Duration::from_secs(40));
    let stats = emu.stop().unwrap();

    assert!(stats.bad_checksum > 0 && stats.truncated > 0 && stats.silenced > 0);
    assert!(stats.garbage_bytes > 0);
    assert_eq!(stats.good as usize, delivered.len());
    // Every good frame arrived, and nothing else.
    assert_eq!(counters(&obs.samples), delivered);
    assert_eq!(obs.counter(imu::PUBLISHED), stats.good);
    // Every bad one is counted as what it was.
    assert_eq!(obs.counter(imu::BAD_CHECKSUM), stats.bad_checksum);
    assert_eq!(obs.counter(imu::TRUNCATED), stats.truncated);
    assert!(obs.counter(imu::GARBAGE_BYTES) >= stats.garbage_bytes);
    assert_eq!(obs.counter(imu::COUNTER_GAPS), gaps);
    assert_eq!(obs.counter(imu::MISSED_SAMPLES), lost as u64);
    let flagged = obs
        .samples
        .iter()
        .filter(|s| s.flags & imu_flags::COUNTER_GAP != 0)
        .count() as u64;
    assert_eq!(flagged, gaps);
    assert_eq!(
        obs.counter(imu::BAD_LENGTH) + obs.counter(imu::BAD_MTDATA),
        0
    );
}

/// Every 7th measurement has a NaN rate, every 11th an impossible acceleration.
struct Poisoned {
    inner: SineMotion,
    n: u64,
}

impl ImuSource for Poisoned {
    fn measure(&mut self, t_s: f64) -> Measurement {
        let mut m = self.inner.measure(t_s);
        self.n += 1;
        if self.n.is_multiple_of(7) {
            m.gyr[1] = f64::NAN;
        } else if self.n.is_multiple_of(11) {
            m.acc[0] = 1e6;
        }
        m
    }
}

#[test]
fn non_finite_and_impossible_values_never_reach_the_bus() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let mut obs = Observer::new(&instance);
    let source = Poisoned {
        inner: SineMotion::default(),
        n: 0,
    };
    let emu = emulator_with(
        dir.link(),
        FaultPlan::default(),
        120,
        None,
        Box::new(source),
    );
    let _driver = start_driver(&instance, &dir.link());
    let ok = obs.until(Duration::from_secs(30), |o| {
        o.last_health.as_ref().is_some_and(|h| {
            h.counter(imu::PUBLISHED).unwrap_or(0) + h.counter(imu::REJECTED).unwrap_or(0) >= 120
        })
    });
    assert!(ok, "heartbeat {:?}", obs.last_health);
    obs.until(Duration::from_millis(300), |_| false);
    let stats = emu.stop().unwrap();
    assert_eq!(stats.good, 120);
    let rejected = obs.counter(imu::REJECTED);
    assert!(
        rejected >= 120 / 7,
        "at least every 7th measurement (power-on frames come first): {rejected}"
    );
    assert_eq!(obs.samples.len() as u64 + rejected, 120);
    for s in &obs.samples {
        assert!(
            s.gyr
                .iter()
                .chain(&s.acc)
                .all(|v| v.is_finite() && v.abs() < 1e3)
        );
    }
}

#[test]
fn the_stream_resumes_after_the_pty_closes_and_reopens() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let mut obs = Observer::new(&instance);
    let emu = emulator(dir.link(), FaultPlan::default(), 240, Some(120));
    let _driver = start_driver(&instance, &dir.link());
    obs.settle(240, Duration::from_secs(40));
    let stats = emu.stop().unwrap();

    assert_eq!(stats.reopens, 1);
    assert_eq!(stats.good, 240);
    assert_eq!(obs.samples.len(), 240);
    // Two sessions, each counted from 0 by the device after GoToMeasurement.
    let want: Vec<u32> = (0..120).chain(0..120).collect();
    assert_eq!(counters(&obs.samples), want);
    assert_eq!(obs.counter(imu::OPENS), 2);
    assert_eq!(obs.counter(imu::SETUPS), 2);
    assert_eq!(
        obs.counter(imu::COUNTER_GAPS),
        0,
        "a new session is not a gap"
    );
    // seq runs on across the reopen: consumers see one stream.
    assert!(obs.samples.windows(2).all(|w| w[1].seq == w[0].seq + 1));
}

#[test]
fn a_device_that_falls_silent_is_reopened_and_configured_again() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let mut obs = Observer::new(&instance);
    // 60 samples, then the emulator stays on the line but sends nothing (and answers configuration).
    let emu = emulator(dir.link(), FaultPlan::default(), 60, None);
    let _driver = start_driver(&instance, &dir.link());
    obs.settle(60, Duration::from_secs(30));
    // No MTData for `silence_timeout_ms` (1 s): the port is closed, opened again and the device configured
    // again (wide margin: the machine may be loaded).
    let again = obs.until(Duration::from_secs(20), |o| {
        o.last_health.as_ref().is_some_and(|h| {
            h.counter(imu::OPENS).unwrap_or(0) >= 2 && h.counter(imu::SETUPS).unwrap_or(0) >= 2
        })
    });
    assert!(again, "never reconfigured: {:?}", obs.last_health);
    emu.stop().unwrap();
    assert_eq!(obs.samples.len(), 60, "nothing published from silence");
    assert_eq!(obs.counter(imu::COUNTER_GAPS), 0);
}

/// With Euler angles or a matrix on the wire, the published quaternion still carries the measured gravity
/// back up: R · acc = (0, 0, g) for the emulator's sensor at rest in position.
#[test]
fn euler_and_matrix_outputs_give_the_same_orientation() {
    for form in ["euler", "matrix"] {
        let instance = unique();
        let name = instance.name().to_string();
        let dir = RunDir::new(&name);
        let text = std::fs::read_to_string(shipped_config()).unwrap();
        let text = text.replace(
            "orientation = \"quaternion\"",
            &format!("orientation = \"{form}\""),
        );
        assert!(text.contains(form));
        let config = dir.0.join("xsens.toml");
        std::fs::write(&config, text).unwrap();
        let mut obs = Observer::new(&instance);
        let emu = emulator(dir.link(), FaultPlan::default(), 90, None);
        let _driver = start_driver_with(&instance, &dir.link(), &config);
        obs.settle(90, Duration::from_secs(30));
        emu.stop().unwrap();
        assert_eq!(obs.samples.len(), 90, "{form}");
        for s in &obs.samples {
            let [w, x, y, z] = s.quat;
            let q =
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
            let up = q * nalgebra::Vector3::from(s.acc);
            assert!(
                (up - nalgebra::Vector3::new(0.0, 0.0, 9.81)).norm() < 0.01,
                "{form}: counter {} gives {up:?}",
                s.sensor_counter
            );
        }
        // The motion really rotates the sensor (10° about a tilted axis), so this is not trivially true.
        let tilt = obs
            .samples
            .iter()
            .map(|s| s.acc[2])
            .fold(f64::INFINITY, f64::min);
        assert!(tilt < 9.81 * 0.995, "{form}: the sensor never tilted");
    }
}

/// A device this test plays on a real pty: the emulator's protocol state machine (`Device`) answers the
/// driver, except that the first SetPeriod is refused with an Error message; once measuring, `samples`
/// MTData frames go out with a frame of an unknown message id and an Error message after every third.
struct ScriptedDevice {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<u64>>,
}

impl ScriptedDevice {
    fn start(link: &Path, samples: u64) -> Self {
        use gaze_emu::xsens::wire::{Reader, message};
        use gaze_emu::xsens::{Device, Response, State};
        use serialport::SerialPort;
        use std::io::{Read, Write};
        const SET_PERIOD: u8 = 0x04;
        const ERROR: u8 = 0x42;
        let mut pty = gaze_emu::pty::open(Some(link)).unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut device = Device::default();
            let mut reader = Reader::default();
            let mut motion = SineMotion::default();
            let (mut refused, mut sent, mut injected) = (false, 0u64, 0u64);
            let mut buf = [0u8; 512];
            pty.master.set_timeout(Duration::from_millis(10)).unwrap();
            while !flag.load(Ordering::Relaxed) {
                match pty.master.read(&mut buf) {
                    Ok(n) => reader.push(&buf[..n]),
                    Err(_) => reader.idle(),
                }
                let mut out = Vec::new();
                while let Some(m) = reader.next_message() {
                    if !refused && m.mid == SET_PERIOD && m.data.len() == 2 {
                        refused = true;
                        out.extend(message(ERROR, &[0x03]));
                    } else if let Response::Reply(bytes) =
                        device.handle(&m, gaze_common::clock::now_ns())
                    {
                        out.extend(bytes);
                    }
                }
                if device.state == State::Measurement && sent < samples {
                    out.extend(device.mtdata(&motion.measure(sent as f64 / 60.0)));
                    sent += 1;
                    if sent.is_multiple_of(3) {
                        out.extend(message(0x7A, &[1, 2, 3]));
                        out.extend(message(ERROR, &[0x04]));
                        injected += 2;
                    }
                }
                pty.master.write_all(&out).unwrap();
            }
            injected
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops the device; the number of unknown and Error messages it sent while measuring.
    fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

#[test]
fn a_refused_configuration_is_retried_and_stray_messages_while_measuring_are_skipped() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let mut obs = Observer::new(&instance);
    let device = ScriptedDevice::start(&dir.link(), 90);
    let _driver = start_driver(&instance, &dir.link());
    obs.settle(90, Duration::from_secs(30));
    let injected = device.stop();
    assert_eq!(injected, 60);
    // The Error to SetPeriod ended the first session; the port was opened again and configured.
    assert_eq!(obs.counter(imu::OPENS), 2);
    assert_eq!(obs.counter(imu::SETUPS), 1);
    // Unknown and Error messages while measuring are counted and skipped: the stream goes on.
    assert!(
        obs.counter(imu::IGNORED) >= injected,
        "{}",
        obs.counter(imu::IGNORED)
    );
    assert_eq!(counters(&obs.samples), (0..90).collect::<Vec<u32>>());
    assert_eq!(obs.counter(imu::PUBLISHED), 90);
    for c in [
        imu::BAD_CHECKSUM,
        imu::TRUNCATED,
        imu::BAD_LENGTH,
        imu::BAD_MTDATA,
        imu::COUNTER_GAPS,
    ] {
        assert_eq!(obs.counter(c), 0, "{c}");
    }
}

/// The counter values of `samples` make one run from 0, without a gap.
fn one_run_from_zero(samples: &[ImuSample]) -> bool {
    counters(samples)
        .iter()
        .enumerate()
        .all(|(i, c)| *c == i as u32)
}

/// A factory-fresh device (115 200 baud, 100 Hz) and gaze-imu with `xsens-fast.toml` (921 600 baud,
/// 200 Hz): the driver finds it at the factory rate after trying 921 600 and 460 800, switches it
/// (SetBaudrate, Reset), reopens at 921 600 and streams 200 Hz. The device keeps that rate (through power
/// cycles too: `gaze_emu::xsens::device` tests), so the shipped configuration (115 200) must then look for
/// it at its probe rates and switch it back.
#[test]
fn the_driver_switches_the_line_to_921600_baud_for_200_hz_and_back() {
    let instance = unique();
    let name = instance.name().to_string();
    let dir = RunDir::new(&name);
    let mut obs = Observer::new(&instance);
    let emu = spawn(
        EmuOptions {
            link: dir.link(),
            faults: FaultPlan::default(),
            max_slots: None,
            reopen_after: None,
        },
        Box::new(SineMotion::default()),
    )
    .unwrap();
    assert_eq!(emu.stats().baud, 115_200);

    let mut fast = start_driver_with(&instance, &dir.link(), &fast_config());
    let n = 600;
    assert!(
        obs.until(Duration::from_secs(40), |o| o.samples.len() >= n),
        "got {} samples; last heartbeat {:?}",
        obs.samples.len(),
        obs.last_health
    );
    let stats = emu.stats();
    assert_eq!(stats.baud, 921_600, "the device runs at the new rate");
    assert!(
        stats.misframed_bytes > 0,
        "the tries at 921 600 and 460 800 were noise"
    );
    let samples: Vec<ImuSample> = obs.samples.drain(..).take(n).collect();
    assert!(
        one_run_from_zero(&samples),
        "{:?}",
        &counters(&samples)[..20]
    );
    assert!(
        samples
            .iter()
            .all(|s| s.flags & imu_flags::HAS_ORIENTATION == 0)
    );
    let span_s = (samples[n - 1].t_ns - samples[0].t_ns) as f64 * 1e-9;
    assert!(
        (2.0..6.0).contains(&span_s),
        "{n} samples at 200 Hz took {span_s} s"
    );
    obs.until(Duration::from_millis(300), |_| false);
    assert_eq!(obs.counter(imu::SETUPS), 1);
    // 921 600, 460 800, 115 200 (found, switched), 921 600.
    assert_eq!(obs.counter(imu::OPENS), 4);
    assert_eq!(obs.counter(imu::COUNTER_GAPS), 0);
    assert!(
        fast.terminate(STOP).is_some_and(|s| s.success()),
        "gaze-imu exits cleanly on SIGTERM"
    );

    // The device, still at 921 600 (and streaming to nobody), meets the shipped configuration.
    assert_eq!(emu.stats().baud, 921_600);
    obs.until(Duration::from_millis(300), |_| false);
    obs.samples.clear();
    let shipped = start_driver(&instance, &dir.link());
    let pid = shipped.id();
    let back = obs.until(Duration::from_secs(40), |o| {
        o.samples.len() >= 120
            && o.last_health
                .as_ref()
                .is_some_and(|h| h.pid == pid && h.counter(imu::PUBLISHED).unwrap_or(0) >= 120)
    });
    assert!(back, "last heartbeat {:?}", obs.last_health);
    assert_eq!(emu.stats().baud, 115_200, "switched back");
    assert!(one_run_from_zero(&obs.samples[..120]));
    // 115 200 (nothing), 460 800 (nothing), 921 600 (found, switched), 115 200.
    assert_eq!(obs.counter(imu::OPENS), 4);
    assert_eq!(obs.counter(imu::SETUPS), 1);
    assert!(
        obs.samples
            .iter()
            .all(|s| s.flags & imu_flags::HAS_ORIENTATION != 0)
    );
    drop(shipped);
    emu.stop().unwrap();
}
