//! Only the supervisor names the active tracker (issue 15, item 2): the real gaze-supervisor with a stub
//! process, and ports of this test on the same instance. The topic allows one publisher and the supervisor
//! takes it before it starts anything, so a process that publishes it first keeps the set from starting.

use gaze_common::bus::{Bus, Instance};
use gaze_common::msg::Health;
use gaze_common::topics::{ACTIVE_TRACKER, HEALTH, heartbeat};
use gaze_test_support::{ChildGuard, ScratchInstance, binary};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(30);

/// A set of one stub, in a fresh directory; the supervisor's stderr goes beside it.
fn set_file(instance: &Instance) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gaze-active-tracker-{}", instance.name()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = format!(
        "[supervisor]\nstop_timeout_ms = 1000\noutput = \"files\"\n\n[[process]]\nname = \"imu\"\n\
         cmd = [\"{}\", \"--name\", \"imu\", \"--publish\", \"imu@10\"]\n",
        binary("gaze-stub").display()
    );
    let file = dir.join("set.toml");
    std::fs::write(&file, text).unwrap();
    file
}

fn supervisor(instance: &Instance, set: &PathBuf) -> ChildGuard {
    let child = Command::new(binary("gaze-supervisor"))
        .args(["run", "--config"])
        .arg(set)
        .env(Instance::ENV, instance.name())
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(set.with_extension("err")).unwrap())
        .spawn()
        .unwrap();
    ChildGuard::with_grace(child, Duration::from_secs(15))
}

#[test]
fn the_supervisor_names_the_active_tracker_on_a_topic_no_other_process_can_publish() {
    // A scratch instance, dropped last: whatever the processes of the instance left of the node counter
    // segment (two nodes made at once) goes with it.
    let instance = ScratchInstance::new("at").unwrap();
    let set = set_file(&instance);
    let bus = Bus::open(&instance, "test").unwrap();
    let active = bus.subscriber(&ACTIVE_TRACKER).unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let mut sup = supervisor(&instance, &set);
    let named = active.receive_timeout(WAIT).unwrap().unwrap_or_else(|| {
        panic!(
            "no active tracker within {WAIT:?}\n{}",
            std::fs::read_to_string(set.with_extension("err")).unwrap_or_default()
        )
    });
    // The first tracker of a set is id 1; the heartbeat says the same, for observers.
    assert_eq!(named.tracker_id, 1);
    let end = Instant::now() + WAIT;
    let beat: Health = loop {
        assert!(Instant::now() < end, "no heartbeat of the supervisor");
        if let Some(h) = health
            .receive_timeout(Duration::from_millis(200))
            .unwrap()
            .filter(|h| h.name.as_str() == heartbeat::SUPERVISOR)
        {
            break h;
        }
    };
    assert_eq!(beat.counter(heartbeat::ACTIVE_TRACKER), Some(1));
    // Any other process's publisher is refused, however it asks.
    assert!(bus.publisher(&ACTIVE_TRACKER).is_err());
    let e = bus
        .sole_publisher(&ACTIVE_TRACKER)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("active_tracker") && e.contains("publishes it already"),
        "{e}"
    );
    drop((active, health, bus));
    let status = sup.terminate(WAIT).expect("the supervisor stopped");
    assert!(status.success(), "{status}");
}

#[test]
fn a_supervisor_does_not_start_a_set_whose_active_tracker_another_process_publishes() {
    // A scratch instance: the supervisor stops before it could remove the domain segment.
    let instance = ScratchInstance::new("at").unwrap();
    let set = set_file(&instance);
    let bus = Bus::open(&instance, "squatter").unwrap();
    let squatter = bus.publisher(&ACTIVE_TRACKER).unwrap();
    let health = bus.subscriber(&HEALTH).unwrap();
    let mut sup = supervisor(&instance, &set);
    let status = sup.wait_timeout(WAIT).expect("the supervisor exited");
    let err = std::fs::read_to_string(set.with_extension("err")).unwrap();
    assert!(!status.success(), "{status}: {err}");
    assert!(
        err.contains("active_tracker") && err.contains("only the supervisor"),
        "the error names the topic and why: {err}"
    );
    let mut started = Vec::new();
    health.drain(|h| started.push(h.name)).unwrap();
    assert!(started.is_empty(), "processes ran: {started:?}");
    drop((squatter, health, bus));
}
