//! Running an experiment through the live process set: the supervisor starts the set (config/sim.toml) with
//! the experiment, frequency, duration and scheme in the environment (gaze-sim and gaze-fusion read them),
//! this side collects `truth` and the motor bus latency over iceoryx2 until the stimulus has played, then
//! stops the set with SIGTERM (the supervisor stops every process in order and reaps it).
//!
//! The metrics come from the same `metrics::compute` as the offline runner's, so the two runners can be
//! compared number for number.

use gaze_common::bus::{Bus, Instance};
use gaze_common::msg::{Mode, Truth};
use gaze_common::topics::{EYE_COMMAND, MOTOR_STATE, TRUTH};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("cannot start the supervisor {path}: {source}")]
    Spawn {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("bus: {0}")]
    Bus(#[from] gaze_common::bus::BusError),
    #[error("the live set did not {what} within {secs} s (supervisor log: {log})")]
    Timeout {
        what: &'static str,
        secs: u64,
        log: PathBuf,
    },
    #[error("the supervisor exited early with {status} (log: {log})")]
    Exited { status: String, log: PathBuf },
    #[error("log file {path}: {source}")]
    Log {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// One live run's settings.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Where gaze-supervisor and the services are.
    pub bin_dir: PathBuf,
    /// The process set.
    pub set: PathBuf,
    pub experiment: PathBuf,
    pub freq_hz: f64,
    pub duration_s: f64,
    pub seed: u64,
    pub scheme: String,
    /// Supervisor log and the set's run files go here.
    pub log: PathBuf,
    /// Give up if the set is not streaming truth by then.
    pub start_timeout: Duration,
}

/// What a live run saw.
#[derive(Debug, Clone, Default)]
pub struct LiveRun {
    /// Truth from the stimulus's start (sim time > 0) to its end.
    pub truth: Vec<Truth>,
    /// Wire-to-wire latency of every executed command, µs (IMU frame's last byte in → command's last byte out).
    pub wire_to_wire_us: Vec<f64>,
    /// Commands seen in each mode (index = `Mode as usize`).
    pub commands_per_mode: [u64; 4],
}

/// Stops and reaps the supervisor however the run ends.
struct Supervisor(Child);

impl Supervisor {
    fn stop(&mut self) {
        gaze_common::child::stop(&mut self.0, Duration::from_secs(20));
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A running set that stops streaming truth for this long has failed.
const STALL: Duration = Duration::from_secs(10);

/// Runs the set on `instance` once and collects what it did.
pub fn run(instance: &Instance, opts: &LiveOptions) -> Result<LiveRun, LiveError> {
    run_with(instance, opts, |_, _| {})
}

/// As `run`, calling `progress(stimulus time, what was collected so far)` about every 50 ms.
pub fn run_with(
    instance: &Instance,
    opts: &LiveOptions,
    mut progress: impl FnMut(f64, &LiveRun),
) -> Result<LiveRun, LiveError> {
    let log_file = std::fs::File::create(&opts.log).map_err(|source| LiveError::Log {
        path: opts.log.clone(),
        source,
    })?;
    let err_file = log_file.try_clone().map_err(|source| LiveError::Log {
        path: opts.log.clone(),
        source,
    })?;
    let supervisor_bin = opts.bin_dir.join("gaze-supervisor");
    // Subscribe before the set starts so no truth is missed.
    let bus = Bus::open(instance, "live-experiment")?;
    let truth_sub = bus.subscriber(&TRUTH)?;
    // Polled (drained at every truth sample): an observer must not add listeners to the control path.
    let motor_sub = bus.polled_subscriber(&MOTOR_STATE)?;
    let command_sub = bus.polled_subscriber(&EYE_COMMAND)?;
    let mut sup = Supervisor(
        Command::new(&supervisor_bin)
            .args(["run", "--config"])
            .arg(&opts.set)
            .env("GAZE_INSTANCE", instance.name())
            .env("GAZE_EXPERIMENT", &opts.experiment)
            .env("GAZE_FREQ", opts.freq_hz.to_string())
            .env("GAZE_DURATION", opts.duration_s.to_string())
            .env("GAZE_SEED", opts.seed.to_string())
            .env("GAZE_SCHEME", &opts.scheme)
            .stdin(Stdio::null())
            .stdout(log_file)
            .stderr(err_file)
            .spawn()
            .map_err(|source| LiveError::Spawn {
                path: supervisor_bin.clone(),
                source,
            })?,
    );
    let mut run = LiveRun::default();
    let started = Instant::now();
    let mut last_progress = Instant::now();
    let mut seen = 0;
    loop {
        if let Ok(Some(status)) = sup.0.try_wait() {
            return Err(LiveError::Exited {
                status: status.to_string(),
                log: opts.log.clone(),
            });
        }
        let mut done = false;
        truth_sub.drain(|t| {
            if t.sim_time_s > 0.0 {
                done |= t.sim_time_s >= opts.duration_s;
                if !done {
                    run.truth.push(t);
                }
            }
        })?;
        motor_sub.drain(|m| {
            if let Some(ns) = m.wire_to_wire_ns() {
                run.wire_to_wire_us.push(ns as f64 * 1e-3);
            }
        })?;
        command_sub.drain(|c| {
            if let Some(m) = Mode::from_u32(c.mode) {
                run.commands_per_mode[m as usize] += 1;
            }
        })?;
        if done {
            break;
        }
        if run.truth.is_empty() {
            if started.elapsed() > opts.start_timeout {
                return Err(LiveError::Timeout {
                    what: "start the stimulus",
                    secs: opts.start_timeout.as_secs(),
                    log: opts.log.clone(),
                });
            }
        } else if run.truth.len() > seen {
            seen = run.truth.len();
            last_progress = Instant::now();
        } else if last_progress.elapsed() > STALL {
            return Err(LiveError::Timeout {
                what: "keep streaming truth",
                secs: STALL.as_secs(),
                log: opts.log.clone(),
            });
        }
        if let Some(t) = run.truth.last() {
            progress(t.sim_time_s, &run);
        }
        truth_sub.wait(Duration::from_millis(50));
    }
    sup.stop();
    Ok(run)
}
