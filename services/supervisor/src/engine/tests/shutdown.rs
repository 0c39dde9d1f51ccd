//! Stopping the set: by request or signal, in reverse start order, swaps and old trackers included.

use super::rig::*;
use crate::engine::{Event, Sig};
use gaze_common::msg::{ControlKind, ProcState};

#[test]
fn shutdown_stops_in_reverse_start_order_one_at_a_time_then_answers_and_exits() {
    let mut r = Rig::new(THREE);
    all_up(&mut r, &["sim", "imu", "fusion"]);
    let (first, actions) = r.request(ControlKind::Shutdown, "");
    assert!(replies(&actions).is_empty());
    let actions = r.tick();
    assert_eq!(signals(&actions), [(r.pid("fusion"), Sig::Term)]);
    // Meanwhile: status is answered, anything else refused, another shutdown waits with the first.
    assert!(r.ask(ControlKind::Status, "").ok);
    let no = r.ask(ControlKind::Start, "fusion");
    assert!(!no.ok && no.message == "shutting down");
    let (second, _) = r.request(ControlKind::Shutdown, "");
    let b = beats(&r.run(100, &["sim", "imu"]));
    assert_eq!(b.last().unwrap().state, ProcState::Stopped);
    for (name, next) in [("fusion", Some("imu")), ("imu", Some("sim")), ("sim", None)] {
        r.killed(name, libc::SIGTERM);
        let actions = r.tick();
        match next {
            Some(n) => {
                assert_eq!(signals(&actions), [(r.pid(n), Sig::Term)], "after {name}");
                assert!(!exits(&actions));
            }
            None => {
                assert_eq!(replies(&actions), [first, second]);
                let done = reply(&actions, first).unwrap();
                assert!(done.ok && done.message == "all processes stopped");
                assert!(
                    done.status
                        .iter()
                        .all(|s| s.state == ProcState::Stopped as u32)
                );
                assert!(exits(&actions));
            }
        }
    }
}

#[test]
fn a_signal_stops_the_set_and_what_waits_never_starts() {
    let mut r = Rig::new(THREE);
    r.tick();
    r.feed(Event::Signal);
    let actions = r.tick();
    assert_eq!(signals(&actions), [(r.pid("sim"), Sig::Term)]);
    assert_eq!((r.state("imu"), r.state("fusion")), ("stopped", "stopped"));
    // It ignores SIGTERM: SIGKILL after the stop timeout, and the set waits for it.
    let actions = r.run(1000, &[]);
    assert_eq!(signals(&actions), [(r.pid("sim"), Sig::Kill)]);
    assert!(!exits(&actions));
    r.killed("sim", libc::SIGKILL);
    assert!(exits(&r.tick()));
    assert_eq!(r.launched(), ["sim"]);
}

#[test]
fn shutdown_during_a_swap_gives_up_the_candidate_and_waits_for_every_child() {
    let mut r = Rig::new(
        r#"
[swap]
process = "tracker"
[swap.algos]
x = ["tracker", "--id", "${TRACKER_ID}"]
[[process]]
name = "tracker"
cmd = ["tracker", "--id", "${TRACKER_ID}"]
"#,
    );
    all_up(&mut r, &["tracker"]);
    let (swap, _) = r.request(ControlKind::SwapTracker, "x");
    let candidate = r.pid("tracker.next");
    let tracker = r.pid("tracker");
    let (down, _) = r.request(ControlKind::Shutdown, "");
    let actions = r.tick();
    let no = reply(&actions, swap).expect("the swap is answered");
    assert!(!no.ok && no.message == "shutting down");
    assert_eq!(signals(&actions), [(tracker, Sig::Term)]);
    // The given-up candidate gets its SIGTERM in the next tick.
    assert_eq!(signals(&r.tick()), [(candidate, Sig::Term)]);
    r.killed("tracker", libc::SIGTERM);
    let actions = r.tick();
    assert!(!exits(&actions), "the candidate still runs");
    r.feed(Event::Exited {
        pid: candidate,
        status: std::os::unix::process::ExitStatusExt::from_raw(libc::SIGTERM),
    });
    let actions = r.tick();
    assert!(reply(&actions, down).unwrap().ok && exits(&actions));
}

#[test]
fn an_answer_still_waiting_at_the_end_is_given_before_exit() {
    let mut r = Rig::new(THREE);
    all_up(&mut r, &["sim", "imu", "fusion"]);
    let (stop, _) = r.request(ControlKind::Stop, "sim");
    r.feed(Event::Signal);
    r.tick();
    r.killed("fusion", libc::SIGTERM);
    r.tick();
    // sim, stopped by hand, goes down with the last one.
    r.killed("imu", libc::SIGTERM);
    r.killed("sim", libc::SIGTERM);
    let actions = r.tick();
    let done = reply(&actions, stop).expect("the stop is answered");
    assert!(done.ok && done.message == "sim: stopped", "{done:?}");
    assert!(exits(&actions));
}
