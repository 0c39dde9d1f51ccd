//! What the supervisor reports besides answers: its heartbeat and the children's CPU use and placement.

use super::rig::*;
use crate::engine::{Action, Event};
use crate::proc_stats::Usage;
use gaze_common::msg::ProcState;

const ONE: &str = r#"
[[process]]
name = "imu"
cmd = ["imu"]
"#;

fn sampled(actions: &[Action]) -> usize {
    actions
        .iter()
        .filter(|a| matches!(a, Action::SampleUsage))
        .count()
}

#[test]
fn heartbeat_every_period_with_the_set_counters() {
    let mut r = Rig::new(ONE);
    let first = beats(&r.tick());
    assert_eq!(first.len(), 1, "at once");
    assert_eq!(
        (first[0].state, first[0].running, first[0].active_tracker),
        (ProcState::Running, 0, 1)
    );
    assert!(beats(&r.at(99)).is_empty());
    r.beat("imu");
    let b = beats(&r.at(100));
    assert_eq!((b.len(), b[0].running), (1, 1));
}

#[test]
fn cpu_memory_and_placement_are_sampled_every_second_and_shown_in_status() {
    let mut r = Rig::new(ONE);
    assert_eq!(sampled(&r.tick()), 1);
    let pid = r.pid("imu");
    r.feed(Event::Usage {
        pid,
        usage: Usage {
            ticks: 0,
            rss_kib: 2048,
            cpus_allowed: "0-1".into(),
            fifo_priority: None,
        },
    });
    r.beat("imu");
    assert_eq!(sampled(&r.run(980, &["imu"])), 0);
    assert_eq!(sampled(&r.at(1000)), 1);
    // 50 ticks at 100 ticks/s in one second: half a CPU.
    r.feed(Event::Usage {
        pid,
        usage: Usage {
            ticks: 50,
            rss_kib: 6144,
            cpus_allowed: "1".into(),
            fifo_priority: Some(30),
        },
    });
    let row = r.row("imu");
    assert_eq!(row.cpu_percent, 50.0);
    assert_eq!(row.rss_kib, 6144, "the latest sample's memory");
    assert_eq!(
        (row.cpus_allowed.as_str(), row.fifo_priority),
        ("1", 30),
        "the latest sample's placement"
    );
}

#[test]
fn a_reply_becomes_the_control_response_the_client_reads() {
    let mut r = Rig::new(ONE);
    r.tick();
    let reply = r.ask(gaze_common::msg::ControlKind::Status, "");
    let resp = reply.to_response();
    assert!(resp.ok);
    assert_eq!(resp.n_processes, 1);
    assert_eq!(crate::control::rows(resp.processes())[0].name, "imu");
    assert_eq!(crate::control::message(&resp), "");
}
