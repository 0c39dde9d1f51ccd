//! gaze-motor: `eye_command` and `neck_command` in, the Faulhaber bus out, `motor_state` and `health` back.
//!
//! Sleeps in a WaitSet on the command listeners (with a deadline on the eye commands) and a heartbeat
//! interval. Each eye command is one bus cycle; a neck command rides along with the next eye command while
//! those flow, and gets a cycle of its own when they do not. On SIGTERM it leaves the drives enabled, holding
//! their last target.

use anyhow::Context;
use clap::Parser;
use gaze_common::bus::{Bus, Instance, Ipc, Pub, Sub, run_waitset};
use gaze_common::clock::now_ns;
use gaze_common::health::{HEARTBEAT_PERIOD_NS, Heartbeat};
use gaze_common::msg::{
    EyeCommand, Health, JOINTS, MotorState, NeckCommand, ProcState, joint_status, motor_outcome,
};
use gaze_common::topics::{EYE_COMMAND, HEALTH, MOTOR_STATE, NECK_COMMAND};
use gaze_motor::command::{Verdict, eye_targets, eye_verdict, neck_targets, neck_verdict};
use gaze_motor::config::MotorConfig;
use gaze_motor::driver::{Driver, DriverError, Refused};
use gaze_motor::log_limit::LogLimit;
use iceoryx2::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "The Faulhaber MCDC 3003 motor bus service")]
struct Args {
    /// Motor bus configuration.
    #[arg(long, default_value = "config/devices/motors.toml")]
    config: PathBuf,
    /// Serial device, overriding the configuration's `port` (e.g. the emulator's RUN_DIR/motors.tty).
    #[arg(long)]
    port: Option<PathBuf>,
}

/// Counters published in `health`.
#[derive(Debug, Default)]
struct Counters {
    commands: u64,
    stale: u64,
    /// Commands whose write started fresh but whose last byte went out past the deadline.
    late_writes: u64,
    invalid: u64,
    clamped: u64,
    deadline_miss: u64,
    cycles: u64,
    bus_bytes: u64,
    bus_ns: u64,
}

/// Why the motors are holding rather than following commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hold {
    Stale,
    Invalid,
    NoCommands,
}

struct Service {
    driver: Driver,
    cfg: MotorConfig,
    state_pub: Pub<MotorState>,
    health_pub: Pub<Health>,
    heartbeat: Heartbeat,
    counters: Counters,
    seq: u64,
    /// The latest fresh neck command, waiting for the next eye cycle.
    pending_neck: Option<NeckCommand>,
    last_eye_ns: Option<u64>,
    hold: Option<Hold>,
    last_beat_ns: u64,
    stale_before_write_log: LogLimit,
    late_write_log: LogLimit,
}

/// At most one log line per second for events that can repeat every cycle.
const LOG_PERIOD_NS: u64 = 1_000_000_000;

/// What a cycle is published as.
struct Origin {
    t_ns: u64,
    imu_seq: u64,
    command_seq: u64,
    outcome: u32,
}

impl Service {
    /// Runs the cycle for `c`, then for any newer command that arrived during its reads.
    fn eye_commands(&mut self, c: EyeCommand, eye: &Sub<EyeCommand>) -> anyhow::Result<()> {
        let mut next = Some(c);
        while let Some(c) = next.take() {
            next = self.eye_command(c, eye)?;
            // Commands faster than a bus cycle keep this loop busy: the heartbeat must not wait for it.
            if now_ns().saturating_sub(self.last_beat_ns) >= HEARTBEAT_PERIOD_NS {
                self.beat();
            }
            if next.is_some() {
                eye.drain(|newer| next = Some(newer))?;
            }
        }
        Ok(())
    }

    fn eye_command(
        &mut self,
        c: EyeCommand,
        eye: &Sub<EyeCommand>,
    ) -> Result<Option<EyeCommand>, DriverError> {
        self.counters.commands += 1;
        let now = now_ns();
        self.last_eye_ns = Some(now);
        let mut targets = [None; JOINTS];
        let mut fresh_until = self.take_neck(now, &mut targets);
        let outcome = match eye_verdict(&c, now, self.cfg.deadline_ns()) {
            Verdict::Execute => {
                eye_targets(&c, &mut targets);
                fresh_until = fresh_until.min(c.t_ns.saturating_add(self.cfg.deadline_ns()));
                self.set_hold(None);
                motor_outcome::EXECUTED
            }
            Verdict::Stale(age) => {
                self.counters.stale += 1;
                if self.hold != Some(Hold::Stale) {
                    tracing::warn!(
                        seq = c.seq,
                        age_ms = age as f64 / 1e6,
                        "stale eye command: holding"
                    );
                }
                self.set_hold(Some(Hold::Stale));
                motor_outcome::STALE_HELD
            }
            Verdict::Invalid => {
                self.counters.invalid += 1;
                if self.hold != Some(Hold::Invalid) {
                    tracing::warn!(seq = c.seq, "non-finite eye command: holding");
                }
                self.set_hold(Some(Hold::Invalid));
                motor_outcome::INVALID_HELD
            }
        };
        let origin = Origin {
            t_ns: c.t_ns,
            imu_seq: c.origin_imu_seq,
            command_seq: c.seq,
            outcome,
        };
        self.run_cycle(&targets, origin, fresh_until, Some(eye))
    }

    /// Moves the pending neck command's targets into `targets` if it is still fresh at `now`, and returns
    /// when it goes stale (`u64::MAX` if there is none): the cycle that carries it must write before then.
    fn take_neck(&mut self, now: u64, targets: &mut [Option<f64>; JOINTS]) -> u64 {
        let Some(n) = self.pending_neck.take() else {
            return u64::MAX;
        };
        match neck_verdict(&n, now, self.cfg.deadline_ns()) {
            Verdict::Execute => {
                neck_targets(&n, targets);
                n.t_ns.saturating_add(self.cfg.deadline_ns())
            }
            // It was checked on arrival, so only its age can have changed: it waited too long.
            Verdict::Stale(_) | Verdict::Invalid => {
                self.counters.stale += 1;
                u64::MAX
            }
        }
    }

    fn neck_command(&mut self, c: NeckCommand) -> Result<(), DriverError> {
        self.counters.commands += 1;
        let now = now_ns();
        let verdict = neck_verdict(&c, now, self.cfg.deadline_ns());
        let outcome = match verdict {
            Verdict::Execute => {
                // A neck command sets every neck joint: the latest replaces the one waiting.
                self.pending_neck = Some(c);
                motor_outcome::NECK
            }
            Verdict::Stale(_) => {
                self.counters.stale += 1;
                motor_outcome::STALE_HELD
            }
            Verdict::Invalid => {
                self.counters.invalid += 1;
                motor_outcome::INVALID_HELD
            }
        };
        let eyes_flowing = self
            .last_eye_ns
            .is_some_and(|t| now.saturating_sub(t) < self.cfg.deadline_ns());
        if eyes_flowing {
            return Ok(());
        }
        let mut targets = [None; JOINTS];
        let fresh_until = self.take_neck(now, &mut targets);
        let origin = Origin {
            t_ns: c.t_ns,
            imu_seq: 0,
            command_seq: c.seq,
            outcome,
        };
        self.run_cycle(&targets, origin, fresh_until, None)
            .map(|_| ())
    }

    fn missed_deadline(&mut self) -> Result<(), DriverError> {
        self.counters.deadline_miss += 1;
        if self.hold.is_none() {
            tracing::warn!(
                deadline_ms = self.cfg.deadline_ms,
                "no eye command within the deadline: holding"
            );
            self.set_hold(Some(Hold::NoCommands));
        }
        if let Some(n) = self.pending_neck {
            let mut targets = [None; JOINTS];
            let fresh_until = self.take_neck(now_ns(), &mut targets);
            let origin = Origin {
                t_ns: n.t_ns,
                imu_seq: 0,
                command_seq: n.seq,
                outcome: motor_outcome::NECK,
            };
            self.run_cycle(&targets, origin, fresh_until, None)?;
        }
        Ok(())
    }

    fn set_hold(&mut self, hold: Option<Hold>) {
        if self.hold.is_some() && hold.is_none() {
            tracing::info!("following commands again");
        }
        self.hold = hold;
    }

    /// One bus cycle, published as `o`. Its bytes are not written after `fresh_until` (the moment the
    /// oldest command it carries goes stale). With `eye`, the position reads stop as soon as a newer eye
    /// command is waiting; that command is returned for the next cycle.
    fn run_cycle(
        &mut self,
        targets: &[Option<f64>; JOINTS],
        o: Origin,
        fresh_until: u64,
        eye: Option<&Sub<EyeCommand>>,
    ) -> Result<Option<EyeCommand>, DriverError> {
        let mut newer = None;
        let newer_command = || {
            if newer.is_none() {
                newer = eye.and_then(|e| e.receive().ok().flatten());
            }
            newer.is_some()
        };
        let report = match self.driver.cycle(targets, fresh_until, newer_command)? {
            Ok(r) => r,
            Err(Refused::Stale) => {
                if let Some(n) = self.stale_before_write_log.hit(now_ns()) {
                    tracing::warn!(
                        seq = o.command_seq,
                        since_last_log = n,
                        "command went stale before the write: held"
                    );
                }
                self.counters.stale += 1;
                return Ok(newer);
            }
            Err(e @ Refused::NonFinite(_)) => {
                // The verdict checks every value first, so this is a second line of defence.
                tracing::error!("{e}: command refused");
                self.counters.invalid += 1;
                return Ok(newer);
            }
        };
        if report.command_bytes > 0 && report.written_ns > fresh_until {
            // It was fresh when the write started: the kernel (or the machine) held the write.
            self.counters.late_writes += 1;
            if let Some(n) = self.late_write_log.hit(report.written_ns) {
                tracing::error!(
                    seq = o.command_seq,
                    late_ms = (report.written_ns - fresh_until) as f64 / 1e6,
                    write_ms = (report.written_ns - report.write_start_ns) as f64 / 1e6,
                    since_last_log = n,
                    "command written past its deadline: the write started fresh and was held"
                );
            }
        }
        self.counters.cycles += 1;
        self.counters.clamped += report.clamped as u64;
        self.counters.bus_bytes += (report.tx_bytes + report.rx_bytes) as u64;
        self.counters.bus_ns += report.end_ns - report.start_ns;
        self.seq += 1;
        let state = MotorState {
            seq: self.seq,
            t_ns: o.t_ns,
            origin_imu_seq: o.imu_seq,
            command_seq: o.command_seq,
            written_ns: report.written_ns,
            write_start_ns: report.write_start_ns,
            bytes_written: report.tx_bytes as u32,
            command_bytes: report.command_bytes as u32,
            outcome: o.outcome,
            _pad: 0,
            joints: self.driver.joint_states(),
        };
        if let Err(e) = self.state_pub.send(state) {
            tracing::warn!("motor_state: {e}");
        }
        Ok(newer)
    }

    fn beat(&mut self) {
        self.last_beat_ns = now_ns();
        let faulty = self
            .driver
            .joint_states()
            .iter()
            .any(|j| j.status & (joint_status::FAULT | joint_status::NO_REPLY) != 0);
        let state = if self.hold.is_some() || faulty {
            ProcState::Degraded
        } else {
            ProcState::Running
        };
        let d = self.driver.stats();
        let c = &self.counters;
        let h = self.heartbeat.beat(
            state,
            0,
            &[
                ("commands", c.commands),
                ("stale", c.stale),
                ("late_writes", c.late_writes),
                ("invalid", c.invalid),
                ("clamped", c.clamped),
                ("deadline_miss", c.deadline_miss),
                ("no_reply", d.no_reply),
                ("faults", d.faults),
                ("garbage", self.driver.garbage_lines() + d.unexpected),
                ("late_bytes", d.late_bytes),
                ("untimed_reads", d.untimed_reads),
                ("cycles", c.cycles),
                ("bus_bytes", c.bus_bytes),
                ("bus_us", c.bus_ns / 1000),
            ],
        );
        if let Err(e) = self.health_pub.send(h) {
            tracing::warn!("health: {e}");
        }
    }
}

fn main() -> anyhow::Result<()> {
    gaze_common::logging::init();
    let args = Args::parse();
    let mut cfg: MotorConfig = gaze_common::config::load(&args.config)?;
    if let Some(p) = args.port {
        cfg.port = p;
    }
    let instance = Instance::from_env()?;
    let mut driver = Driver::open(&cfg)?;
    driver.init().context("initialising the drives")?;
    tracing::info!(port = %cfg.port.display(), baud = cfg.baud, drives = cfg.nodes.len(), "drives enabled");

    let bus = Bus::open(&instance, "motor")?;
    let eye = bus.subscriber(&EYE_COMMAND)?;
    let neck = bus.subscriber(&NECK_COMMAND)?;
    let mut svc = Service {
        driver,
        state_pub: bus.publisher(&MOTOR_STATE)?,
        health_pub: bus.publisher(&HEALTH)?,
        heartbeat: Heartbeat::new("motor"),
        counters: Counters::default(),
        seq: 0,
        pending_neck: None,
        last_eye_ns: None,
        last_beat_ns: 0,
        hold: None,
        stale_before_write_log: LogLimit::new(LOG_PERIOD_NS),
        late_write_log: LogLimit::new(LOG_PERIOD_NS),
        cfg,
    };
    let ws = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let deadline = Duration::from_nanos(svc.cfg.deadline_ns());
    let g_eye = ws
        .attach_deadline(eye.listener(), deadline)
        .map_err(|e| anyhow::anyhow!("attach eye_command: {e:?}"))?;
    let g_neck = ws
        .attach_notification(neck.listener())
        .map_err(|e| anyhow::anyhow!("attach neck_command: {e:?}"))?;
    let g_tick = ws
        .attach_interval(Duration::from_nanos(HEARTBEAT_PERIOD_NS))
        .map_err(|e| anyhow::anyhow!("attach heartbeat: {e:?}"))?;

    let run = run_waitset(&ws, |id| -> anyhow::Result<()> {
        if id.has_event_from(&g_eye) {
            let mut latest = None;
            eye.drain(|c| latest = Some(c))?;
            if let Some(c) = latest {
                svc.eye_commands(c, &eye)?;
            }
        } else if id.has_missed_deadline(&g_eye) {
            svc.missed_deadline()?;
        }
        if id.has_event_from(&g_neck) {
            let mut latest = None;
            neck.drain(|c| latest = Some(c))?;
            if let Some(c) = latest {
                svc.neck_command(c)?;
            }
        }
        if id.has_event_from(&g_tick) {
            svc.beat();
            svc.state_pub.update_connections()?;
        }
        Ok(())
    });
    let run = run.context("motor bus")?;
    tracing::info!(
        ?run,
        "stopping: the drives stay enabled, holding their last target"
    );
    svc.beat();
    Ok(())
}
