//! Two real processes exchange messages of every type over the real topics, event-driven, and every field
//! arrives intact and in order (issue 2).

use gaze_test_support::{ChildGuard, ScratchInstance};
use std::process::{Command, Stdio};
use std::time::Duration;

fn start(role: &str, instance: &str) -> ChildGuard {
    ChildGuard::new(
        Command::new(env!("CARGO_BIN_EXE_gaze-roundtrip"))
            .arg(role)
            .env("GAZE_INSTANCE", instance)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start gaze-roundtrip"),
    )
}

/// Waits up to `limit` for the process to exit; returns success and everything it printed.
fn finish(mut p: ChildGuard, limit: Duration) -> (bool, String) {
    use std::io::Read;
    let Some(status) = p.wait_timeout(limit) else {
        return (false, "timed out".into());
    };
    let success = status.success();
    let mut out = String::new();
    for stream in [
        p.stdout.take().map(|s| Box::new(s) as Box<dyn Read>),
        p.stderr.take().map(|s| Box::new(s) as Box<dyn Read>),
    ]
    .into_iter()
    .flatten()
    {
        let mut stream = stream;
        let _ = stream.read_to_string(&mut out);
    }
    (success, out)
}

#[test]
fn every_message_type_crosses_processes_intact_and_in_order() {
    let inst = ScratchInstance::new("rt").unwrap();
    let checker = start("check", inst.name());
    let sender = start("send", inst.name());
    let (sent, send_out) = finish(sender, Duration::from_secs(60));
    let (checked, check_out) = finish(checker, Duration::from_secs(10));
    assert!(sent, "sender failed:\n{send_out}\nchecker:\n{check_out}");
    assert!(checked, "checker failed:\n{check_out}");
    assert!(
        check_out.contains("roundtrip check ok: 50 rounds"),
        "{check_out}"
    );
    let left = gaze_common::bus::leftover_resources(&inst);
    assert!(left.is_empty(), "iceoryx2 resources left behind: {left:?}");
}
