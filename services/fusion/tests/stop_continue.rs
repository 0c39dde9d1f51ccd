//! A stopped and continued service keeps running. iceoryx2 reports the EINTR that SIGSTOP/SIGCONT (or a
//! debugger attaching) leaves in its wait as an interrupt; `topics::run_waitset` must wait again instead of
//! returning as if asked to stop (fusion, tracker and motor all run that loop). SIGTERM still stops it.

use gaze_common::msg::Health;
use gaze_common::topics::{Bus, HEALTH, ScratchInstance, Sub};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// Kills and reaps the child however the test ends.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own, not yet reaped, child.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

/// Waits for a heartbeat of gaze-fusion that is newer than `after` (its seq).
fn next_beat(health: &Sub<Health>, after: u64) -> Option<u64> {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        while let Some(h) = health.receive_timeout(Duration::from_millis(200)).unwrap() {
            if h.name.as_str() == "fusion" && h.seq > after {
                return Some(h.seq);
            }
        }
    }
    None
}

#[test]
fn stop_and_continue_does_not_end_the_service_but_sigterm_does() {
    let inst = ScratchInstance::new("fsc").unwrap();
    let bus = Bus::open(&inst, "test").unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/fusion.toml");
    let mut fusion = ChildGuard(
        Command::new(env!("CARGO_BIN_EXE_gaze-fusion"))
            .args(["--config", config])
            .env("GAZE_INSTANCE", inst.name())
            .spawn()
            .expect("start gaze-fusion"),
    );
    let first = next_beat(&health, 0).expect("gaze-fusion never sent a heartbeat");

    for _ in 0..3 {
        signal(&fusion.0, libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(200));
        signal(&fusion.0, libc::SIGCONT);
        std::thread::sleep(Duration::from_millis(300));
        assert!(
            fusion.0.try_wait().unwrap().is_none(),
            "gaze-fusion exited after SIGSTOP/SIGCONT"
        );
    }
    next_beat(&health, first).expect("no heartbeat after SIGCONT: the loop is not running");

    signal(&fusion.0, libc::SIGTERM);
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(s) = fusion.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "gaze-fusion ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "SIGTERM is a clean stop: {status}");
}
