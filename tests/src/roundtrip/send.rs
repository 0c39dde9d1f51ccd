//! The sending side: one message of every type per round, then the control request, then the checker's ack.

use super::{TIMEOUT, acknowledges};
use crate::*;
use anyhow::{Context, Result, bail, ensure};
use gaze_common::bus::*;
use gaze_common::msg::*;
use gaze_common::topics::*;
use std::time::{Duration, Instant};

pub fn send(instance: &Instance) -> Result<()> {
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

/// Waits for the checker's acknowledgement of `round` (round 0 = ready).
fn wait_ack(acks: &Sub<Health>, round: u64) -> Result<()> {
    let deadline = Instant::now() + TIMEOUT;
    while Instant::now() < deadline {
        if let Some(h) = acks.receive_timeout(Duration::from_millis(200))?
            && acknowledges(&h, round)
        {
            return Ok(());
        }
    }
    bail!("no ack for round {round}")
}
