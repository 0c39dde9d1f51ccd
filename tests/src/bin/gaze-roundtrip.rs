//! One side of the cross-process round trip (tests/tests/roundtrip.rs starts both sides).
//!
//! `check` subscribes to every topic, serves the control service and, woken by events in a WaitSet, verifies
//! every message of a round field by field and in order, then acknowledges the round on `health`.
//! `send` waits for the checker, then sends one message of every type per round and waits for the ack,
//! so no subscriber buffer can overflow and any loss is a failure.

use anyhow::{Context, Result, bail, ensure};
use gaze_common::bus::*;
use gaze_common::msg::*;
use gaze_common::topics::*;
use gaze_tests::*;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_secs(20);
const CHECKER: &str = "roundtrip-check";

fn main() -> Result<()> {
    let role = std::env::args().nth(1).unwrap_or_default();
    let instance = Instance::from_env()?;
    match role.as_str() {
        "send" => send(&instance),
        "check" => check(&instance),
        _ => bail!("usage: gaze-roundtrip send|check"),
    }
}

fn ack(round: u64) -> Health {
    Health {
        seq: round,
        name: Name32::new(CHECKER),
        ..Health::default()
    }
}

/// Waits for the checker's health message with `seq == round` (round 0 = ready).
fn wait_ack(acks: &Sub<Health>, round: u64) -> Result<()> {
    let deadline = Instant::now() + TIMEOUT;
    while Instant::now() < deadline {
        if let Some(h) = acks.receive_timeout(Duration::from_millis(200))?
            && h.name.as_str() == CHECKER
            && h.seq == round
        {
            return Ok(());
        }
    }
    bail!("no ack for round {round}")
}

fn send(instance: &Instance) -> Result<()> {
    let bus = Bus::open(instance, "roundtrip-send")?;
    let acks = bus.subscriber(&HEALTH)?;
    let imu_p = bus.publisher(&IMU)?;
    let target_p = bus.publisher(&TARGET)?;
    let eye_p = bus.publisher(&EYE_COMMAND)?;
    let neck_p = bus.publisher(&NECK_COMMAND)?;
    let motor_p = bus.publisher(&MOTOR_STATE)?;
    let health_p = bus.publisher(&HEALTH)?;
    let truth_p = bus.publisher(&TRUTH)?;
    let frames = [
        bus.frame_publisher(Eye::Left, 1024)?,
        bus.frame_publisher(Eye::Right, 1024)?,
    ];
    let client = bus.control_client()?;
    wait_ack(&acks, 0).context("checker never became ready")?;

    for i in 1..=ROUND_TRIP_COUNT {
        imu_p.send(imu(i))?;
        for eye in Eye::BOTH {
            frames[eye.index()].send_with(frame_header(eye, i), |buf| {
                for (k, b) in buf.iter_mut().enumerate() {
                    *b = frame_byte(eye, i, k);
                }
            })?;
        }
        target_p.send(target(i))?;
        eye_p.send(eye_command(i))?;
        neck_p.send(neck_command(i))?;
        motor_p.send(motor_state(i))?;
        health_p.send(health(i))?;
        truth_p.send(truth(i))?;
        let req = control_request(i);
        let pending = client
            .send_copy(req)
            .map_err(|e| anyhow::anyhow!("control request: {e:?}"))?;
        let deadline = Instant::now() + TIMEOUT;
        let response = loop {
            if let Some(r) = pending
                .receive()
                .map_err(|e| anyhow::anyhow!("control response: {e:?}"))?
            {
                break *r.payload();
            }
            ensure!(
                Instant::now() < deadline,
                "no control response in round {i}"
            );
            std::thread::sleep(Duration::from_millis(1));
        };
        ensure!(
            response == control_response(&req),
            "control response of round {i} differs"
        );
        wait_ack(&acks, i)?;
    }
    println!("roundtrip send ok: {ROUND_TRIP_COUNT} rounds");
    Ok(())
}

/// The next expected index per stream; a message must equal the generator's output for it.
struct Expect {
    next: u64,
    name: &'static str,
}

impl Expect {
    fn new(name: &'static str) -> Self {
        Self { next: 1, name }
    }
    fn check<T: PartialEq + std::fmt::Debug>(
        &mut self,
        got: &T,
        want: impl Fn(u64) -> T,
    ) -> Result<()> {
        let expected = want(self.next);
        ensure!(
            *got == expected,
            "{} #{}: got {got:?}, want {expected:?}",
            self.name,
            self.next
        );
        self.next += 1;
        Ok(())
    }
}

fn check(instance: &Instance) -> Result<()> {
    let bus = Bus::open(instance, "roundtrip-check")?;
    let imu_s = bus.subscriber(&IMU)?;
    let target_s = bus.subscriber(&TARGET)?;
    let eye_s = bus.subscriber(&EYE_COMMAND)?;
    let neck_s = bus.subscriber(&NECK_COMMAND)?;
    let motor_s = bus.subscriber(&MOTOR_STATE)?;
    let health_s = bus.subscriber(&HEALTH)?;
    let truth_s = bus.subscriber(&TRUTH)?;
    let frames = [
        bus.frame_subscriber(Eye::Left)?,
        bus.frame_subscriber(Eye::Right)?,
    ];
    let server = bus.control_server()?;
    let acks = bus.publisher(&HEALTH)?;

    let ws = WaitSetBuilder::new().create::<Ipc>()?;
    let _guards = [
        ws.attach_notification(imu_s.listener())?,
        ws.attach_notification(target_s.listener())?,
        ws.attach_notification(eye_s.listener())?,
        ws.attach_notification(neck_s.listener())?,
        ws.attach_notification(motor_s.listener())?,
        ws.attach_notification(health_s.listener())?,
        ws.attach_notification(truth_s.listener())?,
        ws.attach_notification(frames[0].listener())?,
        ws.attach_notification(frames[1].listener())?,
    ];
    // Request-response has no event of its own in iceoryx2 0.10; a 5 ms tick serves requests.
    let _tick = ws.attach_interval(Duration::from_millis(5))?;

    let mut e_imu = Expect::new("imu");
    let mut e_target = Expect::new("target");
    let mut e_eye = Expect::new("eye_command");
    let mut e_neck = Expect::new("neck_command");
    let mut e_motor = Expect::new("motor_state");
    let mut e_health = Expect::new("health");
    let mut e_truth = Expect::new("truth");
    let mut e_frames = [Expect::new("camera/left"), Expect::new("camera/right")];
    let mut e_control = Expect::new("control");
    let mut wakeups = 0u64;

    // Announce readiness until the sender's first message shows it heard (it may start after us).
    // The limit is on a round, not on the whole exchange: a loaded machine slows every round.
    let mut deadline = Instant::now() + TIMEOUT;
    let mut round = 0;
    while round < ROUND_TRIP_COUNT {
        ensure!(Instant::now() < deadline, "timed out in round {round}");
        if round == 0 && e_imu.next == 1 {
            acks.send(ack(0))?;
        }
        let mut failure: Option<anyhow::Error> = None;
        ws.wait_and_process_once_with_timeout(
            |_| {
                wakeups += 1;
                CallbackProgression::Continue
            },
            Duration::from_millis(100),
        )?;
        let mut step = || -> Result<()> {
            imu_s.drain(|m| failure = failure.take().or(e_imu.check(&m, imu).err()))?;
            target_s.drain(|m| failure = failure.take().or(e_target.check(&m, target).err()))?;
            eye_s.drain(|m| failure = failure.take().or(e_eye.check(&m, eye_command).err()))?;
            neck_s.drain(|m| failure = failure.take().or(e_neck.check(&m, neck_command).err()))?;
            motor_s.drain(|m| failure = failure.take().or(e_motor.check(&m, motor_state).err()))?;
            truth_s.drain(|m| failure = failure.take().or(e_truth.check(&m, truth).err()))?;
            health_s.drain(|m| {
                if m.name.as_str() != CHECKER {
                    failure = failure.take().or(e_health.check(&m, health).err());
                }
            })?;
            for eye in Eye::BOTH {
                let e = &mut e_frames[eye.index()];
                frames[eye.index()].drain(|h, px| {
                    let i = e.next;
                    let ok_px = px.len() == frame_len(i)
                        && px
                            .iter()
                            .enumerate()
                            .all(|(k, &b)| b == frame_byte(eye, i, k));
                    let r = e.check(h, |i| frame_header(eye, i)).and_then(|_| {
                        ensure!(ok_px, "{} #{i}: pixels differ", e.name);
                        Ok(())
                    });
                    failure = failure.take().or(r.err());
                })?;
            }
            while let Some(req) = server
                .receive()
                .map_err(|e| anyhow::anyhow!("control receive: {e:?}"))?
            {
                let r = e_control.check(req.payload(), control_request);
                req.send_copy(control_response(req.payload()))
                    .map_err(|e| anyhow::anyhow!("control respond: {e:?}"))?;
                failure = failure.take().or(r.err());
            }
            Ok(())
        };
        step()?;
        if let Some(e) = failure {
            return Err(e);
        }
        let done = [
            &e_imu,
            &e_target,
            &e_eye,
            &e_neck,
            &e_motor,
            &e_health,
            &e_truth,
            &e_frames[0],
            &e_frames[1],
            &e_control,
        ]
        .iter()
        .map(|e| e.next - 1)
        .min()
        .unwrap_or(0);
        if done > round {
            round = done;
            deadline = Instant::now() + TIMEOUT;
            acks.send(ack(round))?;
        }
    }
    println!(
        "roundtrip check ok: {ROUND_TRIP_COUNT} rounds of 10 message types, {wakeups} wake-ups"
    );
    Ok(())
}
