//! A stopped and continued service keeps running. iceoryx2 reports the EINTR that SIGSTOP/SIGCONT (or a
//! debugger attaching) leaves in its wait as an interrupt; `gaze_common::bus::run_waitset` must wait again instead of
//! returning as if asked to stop (fusion, tracker and motor all run that loop). SIGTERM still stops it.

use gaze_common::bus::{Bus, Sub};
use gaze_common::msg::Health;
use gaze_common::topics::HEALTH;
use gaze_fusion::service::PROCESS;
use gaze_test_support::{ChildGuard, ScratchInstance};
use std::process::Command;
use std::time::{Duration, Instant};

/// Waits for a heartbeat of gaze-fusion that is newer than `after` (its seq).
fn next_beat(health: &Sub<Health>, after: u64) -> Option<u64> {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        while let Some(h) = health.receive_timeout(Duration::from_millis(200)).unwrap() {
            if h.name.as_str() == PROCESS && h.seq > after {
                return Some(h.seq);
            }
        }
    }
    None
}

/// The newest heartbeat seq of gaze-fusion already delivered (`after` if none is).
fn last_beat(health: &Sub<Health>, after: u64) -> u64 {
    let mut last = after;
    health
        .drain(|h| {
            if h.name.as_str() == PROCESS {
                last = last.max(h.seq);
            }
        })
        .unwrap();
    last
}

#[test]
fn stop_and_continue_does_not_end_the_service_but_sigterm_does() {
    let inst = ScratchInstance::new("fsc").unwrap();
    let bus = Bus::open(&inst, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/fusion.toml");
    let mut fusion = ChildGuard::new(
        Command::new(env!("CARGO_BIN_EXE_gaze-fusion"))
            .args(["--config", config])
            .env("GAZE_INSTANCE", inst.name())
            .spawn()
            .expect("start gaze-fusion"),
    );
    let mut last = next_beat(&health, 0).expect("gaze-fusion never sent a heartbeat");

    for round in 0..3 {
        fusion.suspend(Duration::from_secs(20));
        // Stopped in its wait (a heartbeat period is 100 ms; most of it is spent waiting). Every heartbeat
        // sent before the stop is delivered by now; none can come until it continues.
        std::thread::sleep(Duration::from_millis(200));
        last = last_beat(&health, last);
        fusion.signal(libc::SIGCONT);
        // Two heartbeats newer than any sent before the stop: its loop waited again and runs on (one might
        // be a send the stop interrupted).
        for _ in 0..2 {
            last = next_beat(&health, last).unwrap_or_else(|| {
                panic!(
                    "no heartbeat after SIGCONT #{round}: the loop is not running (exit: {:?})",
                    fusion.try_wait()
                )
            });
        }
        assert!(
            fusion.try_wait().unwrap().is_none(),
            "gaze-fusion exited after SIGSTOP/SIGCONT"
        );
    }

    let status = fusion
        .terminate(Duration::from_secs(10))
        .expect("gaze-fusion ignored SIGTERM");
    assert!(status.success(), "SIGTERM is a clean stop: {status}");
}
