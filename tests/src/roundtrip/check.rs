//! The checking side: every message of a round verified as it arrives, woken by a WaitSet, the round
//! acknowledged once all of it is in.

use super::expect::Streams;
use super::{CHECKER, TIMEOUT, ack};
use crate::*;
use anyhow::{Result, ensure};
use gaze_common::bus::*;
use gaze_common::msg::*;
use gaze_common::topics::*;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

pub fn check(instance: &Instance) -> Result<()> {
    let bus = Bus::open(instance, CHECKER)?;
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

    let mut expected = Streams::new();
    let mut wakeups = 0u64;

    // Announce readiness until the sender's first message shows it heard (it may start after us).
    // The limit is on a round, not on the whole exchange: a loaded machine slows every round.
    let mut deadline = Instant::now() + TIMEOUT;
    let mut round = 0;
    while round < ROUND_TRIP_COUNT {
        ensure!(Instant::now() < deadline, "timed out in round {round}");
        if round == 0 && expected.nothing_heard() {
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
            let f = &mut failure;
            imu_s.drain(|m| keep_first(f, expected.imu.check(&m, imu)))?;
            target_s.drain(|m| keep_first(f, expected.target.check(&m, target)))?;
            eye_s.drain(|m| keep_first(f, expected.eye.check(&m, eye_command)))?;
            neck_s.drain(|m| keep_first(f, expected.neck.check(&m, neck_command)))?;
            motor_s.drain(|m| keep_first(f, expected.motor.check(&m, motor_state)))?;
            truth_s.drain(|m| keep_first(f, expected.truth.check(&m, truth)))?;
            health_s.drain(|m| {
                if m.name.as_str() != CHECKER {
                    keep_first(f, expected.health.check(&m, health));
                }
            })?;
            for eye in Eye::BOTH {
                let e = &mut expected.frames[eye.index()];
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
                    keep_first(f, r);
                })?;
            }
            while let Some(req) = server
                .receive()
                .map_err(|e| anyhow::anyhow!("control receive: {e:?}"))?
            {
                let r = expected.control.check(req.payload(), control_request);
                req.send_copy(control_response(req.payload()))
                    .map_err(|e| anyhow::anyhow!("control respond: {e:?}"))?;
                keep_first(f, r);
            }
            Ok(())
        };
        step()?;
        if let Some(e) = failure {
            return Err(e);
        }
        let done = expected.rounds_done();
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

/// Keeps the first failure of a step: later ones in the same round are often its consequences.
fn keep_first(failure: &mut Option<anyhow::Error>, r: Result<()>) {
    if let Err(e) = r {
        failure.get_or_insert(e);
    }
}
