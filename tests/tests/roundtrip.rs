//! Two real processes exchange messages of every type over the real topics, event-driven, and every field
//! arrives intact and in order (issue 2).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(role: &str, instance: &str) -> Reaped {
    Reaped(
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
fn finish(mut p: Reaped, limit: Duration) -> (bool, String) {
    use std::io::Read;
    let start = Instant::now();
    while p.0.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            return (false, "timed out".into());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let success = p.0.wait().unwrap().success();
    let mut out = String::new();
    for stream in [
        p.0.stdout.take().map(|s| Box::new(s) as Box<dyn Read>),
        p.0.stderr.take().map(|s| Box::new(s) as Box<dyn Read>),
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
    let inst = gaze_common::topics::ScratchInstance::new("rt").unwrap();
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
    let left = gaze_common::topics::leftover_resources(&inst);
    assert!(left.is_empty(), "iceoryx2 resources left behind: {left:?}");
}
