//! The make-before-break tracker swap.

use super::rig::*;
use crate::engine::{Reply, Sig};
use gaze_common::msg::ControlKind;
use std::os::unix::process::ExitStatusExt;
use std::process::ExitStatus;

const SWAP: &str = r#"
[swap]
process = "tracker"
timeout_ms = 3000
[swap.algos]
triangle = ["${BIN_DIR}/tracker", "--algo", "triangle", "--id", "${TRACKER_ID}"]
centroid = ["${BIN_DIR}/tracker", "--algo", "centroid", "--id", "${TRACKER_ID}"]
other = ["/opt/other-tracker", "--id", "${TRACKER_ID}"]
missing = ["/missing"]
[[process]]
name = "tracker"
cmd = ["tracker", "--id", "${TRACKER_ID}"]
[[process]]
name = "fusion"
cmd = ["fusion"]
"#;

/// The set up, tracker 1 publishing.
fn up() -> Rig {
    let mut r = Rig::new(SWAP);
    all_up(&mut r, &["tracker", "fusion"]);
    r.target(1);
    r
}

fn active(r: &mut Rig) -> u32 {
    let b = beats(&r.run(100, &["tracker", "fusion"]));
    b.last().expect("a heartbeat in 100 ms").active_tracker
}

/// Feeds observations of tracker 1 and heartbeats of every row for `ms`; returns the answer if one came.
fn publish_for(r: &mut Rig, ms: u64, id: u64) -> Option<Reply> {
    let mut got = None;
    for _ in 0..ms / 20 {
        r.target(1);
        let actions = r.run(20, &["tracker", "tracker.next", "fusion"]);
        got = got.or(reply(&actions, id));
    }
    got
}

#[test]
fn the_tracker_gets_its_id_in_its_command_and_environment() {
    let mut r = Rig::new(SWAP);
    r.tick();
    let (tracker, fusion) = (&r.launches[0].0, &r.launches[1].0);
    assert_eq!(tracker.argv, ["tracker", "--id", "1"]);
    assert!(
        tracker
            .env
            .contains(&(crate::TRACKER_ID_ENV.into(), "1".into()))
    );
    assert!(!fusion.env.iter().any(|(k, _)| k == crate::TRACKER_ID_ENV));
    assert_eq!(active(&mut r), 1);
}

#[test]
fn swap_is_make_before_break() {
    let mut r = up();
    let old = r.pid("tracker");
    let (id, actions) = r.request(ControlKind::SwapTracker, "triangle");
    assert!(reply(&actions, id).is_none(), "waits for the new tracker");
    let new = r.pid("tracker.next");
    assert_eq!(
        r.last_launch().argv,
        ["/bin/tracker", "--algo", "triangle", "--id", "2"]
    );
    assert!(
        r.last_launch()
            .env
            .contains(&(crate::TRACKER_ID_ENV.into(), "2".into()))
    );
    assert_eq!(r.state("tracker.next"), "starting");
    // While it runs, the tracker cannot be stopped, started, restarted or swapped again.
    for kind in [ControlKind::Stop, ControlKind::Start, ControlKind::Restart] {
        let no = r.ask(kind, "tracker");
        assert!(!no.ok && no.message.contains("swap of this process is in progress"));
    }
    let no = r.ask(ControlKind::SwapTracker, "centroid");
    assert!(!no.ok && no.message == "a swap is already in progress");
    // Its heartbeat alone is not enough while tracker 1 publishes: fusion would have nothing from 2.
    assert!(publish_for(&mut r, 500, id).is_none());
    assert_eq!(r.state("tracker.next"), "running");
    assert_eq!((r.pid("tracker"), active(&mut r)), (old, 1));
    // Its first observation: the id switches at once, with a heartbeat in the same tick.
    r.target(2);
    let actions = r.tick();
    let yes = reply(&actions, id).expect("answered");
    assert!(yes.ok, "{yes:?}");
    assert_eq!(
        yes.message,
        format!("swapped tracker: tracker id 1 (pid {old}) -> 2 (pid {new})")
    );
    let beat = *beats(&actions).last().expect("a heartbeat at the switch");
    assert_eq!((beat.active_tracker, beat.swaps), (2, 1));
    assert_eq!(r.pid("tracker"), new);
    assert!(r.status().iter().all(|s| s.name.as_str() != "tracker.next"));
    // Break after the overlap: the old one publishes two more heartbeat periods.
    let t = r.now_ms();
    r.beat_pid(old, "tracker");
    assert!(signals(&r.at(t + 199)).is_empty());
    assert_eq!(signals(&r.at(t + 200)), [(old, Sig::Term)]);
    r.exit_pid(old, ExitStatus::from_raw(libc::SIGTERM << 8));
    assert_eq!((r.state("tracker"), r.restarts("tracker")), ("running", 0));
    // The new command and id are the tracker's from now on.
    r.exit("tracker", 1);
    r.at(t + 400);
    assert_eq!(
        r.last_launch().argv,
        ["/bin/tracker", "--algo", "triangle", "--id", "2"]
    );
}

#[test]
fn without_any_observation_for_a_second_the_heartbeat_is_enough() {
    let mut r = Rig::new(SWAP);
    all_up(&mut r, &["tracker", "fusion"]);
    r.run(1100, &["tracker", "fusion"]);
    let (id, _) = r.request(ControlKind::SwapTracker, "other");
    assert_eq!(r.last_launch().argv, ["/opt/other-tracker", "--id", "2"]);
    r.beat("tracker.next");
    let yes = reply(&r.tick(), id).expect("answered");
    assert!(yes.ok, "{yes:?}");
    assert_eq!(active(&mut r), 2);
}

#[test]
fn right_after_the_start_a_tracker_that_has_not_published_yet_is_not_silent() {
    let mut r = Rig::new(SWAP);
    all_up(&mut r, &["tracker", "fusion"]);
    // Swapped before the supervisor saw the old tracker's first observation (a loaded machine).
    let (id, _) = r.request(ControlKind::SwapTracker, "other");
    r.beat("tracker.next");
    let actions = r.run(500, &["tracker", "tracker.next", "fusion"]);
    assert!(reply(&actions, id).is_none(), "taken on a heartbeat alone");
    assert_eq!(active(&mut r), 1);
    // The old one publishes: the candidate must too.
    r.target(1);
    let actions = r.run(900, &["tracker", "tracker.next", "fusion"]);
    assert!(reply(&actions, id).is_none(), "taken without publishing");
    r.target(2);
    let yes = reply(&r.run(20, &["tracker", "tracker.next"]), id).expect("answered");
    assert!(yes.ok, "{yes:?}");
    assert_eq!(active(&mut r), 2);
}

#[test]
fn a_candidate_that_never_publishes_is_stopped_at_the_timeout_and_the_old_one_stays() {
    let mut r = up();
    let old = r.pid("tracker");
    let (id, _) = r.request(ControlKind::SwapTracker, "triangle");
    let new = r.pid("tracker.next");
    assert!(publish_for(&mut r, 2980, id).is_none());
    let actions = r.run(20, &["tracker", "tracker.next"]);
    let no = reply(&actions, id).expect("answered at the timeout");
    assert!(!no.ok);
    assert!(
        no.message.contains("published no target observation")
            && no.message.contains("old one stays"),
        "{}",
        no.message
    );
    assert_eq!(signals(&r.tick()), [(new, Sig::Term)]);
    assert_eq!((r.pid("tracker"), active(&mut r)), (old, 1));
    r.exit_pid(new, ExitStatus::from_raw(libc::SIGTERM << 8));
    assert_eq!(r.status().len(), 2);
    assert_eq!(r.launches.len(), 3, "nothing restarted");
}

#[test]
fn a_candidate_without_a_heartbeat_is_given_up_too() {
    let mut r = up();
    let (id, _) = r.request(ControlKind::SwapTracker, "triangle");
    let actions = r.run(3000, &["tracker", "fusion"]);
    let no = reply(&actions, id).expect("answered");
    assert!(
        !no.ok
            && no
                .message
                .starts_with("new tracker sent no heartbeat in time")
    );
}

#[test]
fn a_candidate_that_exits_is_given_up_and_the_old_one_stays() {
    let mut r = up();
    let old = r.pid("tracker");
    let (id, _) = r.request(ControlKind::SwapTracker, "triangle");
    let actions = r.exit("tracker.next", 1);
    let no = reply(&actions, id).expect("answered at once");
    assert!(!no.ok);
    assert_eq!(
        no.message,
        "new tracker exited (exit status: 1); the old one stays active"
    );
    assert_eq!((r.pid("tracker"), r.restarts("tracker")), (old, 0));
    assert_eq!(active(&mut r), 1);
    // The next swap takes the next id.
    r.request(ControlKind::SwapTracker, "triangle");
    assert_eq!(r.last_launch().argv.last().unwrap(), "3");
}

#[test]
fn a_candidate_that_cannot_start_is_refused_at_once() {
    let mut r = up();
    let (id, actions) = r.request(ControlKind::SwapTracker, "missing");
    let no = reply(&actions, id).expect("answered at once");
    assert!(!no.ok && no.message.contains("cannot start"), "{no:?}");
    assert!(r.status().iter().all(|s| s.name.as_str() != "tracker.next"));
    assert_eq!(active(&mut r), 1);
}

#[test]
fn swapping_a_tracker_that_is_not_running_starts_it_with_the_new_command() {
    let mut r = up();
    r.request(ControlKind::Stop, "tracker");
    r.killed("tracker", libc::SIGTERM);
    let yes = r.ask(ControlKind::SwapTracker, "triangle");
    assert!(yes.ok, "{yes:?}");
    assert_eq!(
        yes.message,
        "tracker was not running; starting it as triangle (tracker 2)"
    );
    assert_eq!(
        r.last_launch().argv,
        ["/bin/tracker", "--algo", "triangle", "--id", "2"]
    );
    let b = *beats(&r.run(100, &[])).last().unwrap();
    assert_eq!((b.active_tracker, b.swaps), (2, 1));
}

#[test]
fn a_swap_needs_a_swap_section_and_an_algorithm_it_lists() {
    let mut r = up();
    let no = r.ask(ControlKind::SwapTracker, "");
    assert!(!no.ok && no.message == "swap needs a name", "{no:?}");
    let no = r.ask(ControlKind::SwapTracker, "touch");
    assert_eq!(
        no.message,
        "unknown algorithm \"touch\"; the set's [swap.algos] lists: centroid, missing, other, triangle"
    );
    assert!(!no.ok);
    let mut r = Rig::new("[[process]]\nname = \"imu\"\ncmd = [\"imu\"]\n");
    r.tick();
    let no = r.ask(ControlKind::SwapTracker, "triangle");
    assert!(!no.ok && no.message == "this process set has no [swap] section");
}
