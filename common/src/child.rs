//! Stopping a child process: asked first, killed after a grace.

use std::process::Child;
use std::time::{Duration, Instant};

/// SIGTERM to `child`, up to `grace` for it to exit, then SIGKILL; reaped in every case. A child that has
/// already exited is not signalled: once reaped, its pid may be another process's.
pub fn stop(child: &mut Child, grace: Duration) {
    if matches!(child.try_wait(), Ok(None)) {
        // SAFETY: kill(2) on our own child's pid, which try_wait has just found running, so not reaped.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        let end = Instant::now() + grace;
        while matches!(child.try_wait(), Ok(None)) && Instant::now() < end {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    // Both are no-ops on a child that has exited and been reaped.
    let _ = child.kill();
    let _ = child.wait();
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;
    use std::process::Command;

    #[test]
    fn a_child_that_heeds_sigterm_ends_by_it_and_one_that_ignores_it_is_killed_after_the_grace() {
        let mut heeds = Command::new("sleep").arg("60").spawn().unwrap();
        stop(&mut heeds, Duration::from_secs(30));
        assert_eq!(heeds.wait().unwrap().signal(), Some(libc::SIGTERM));

        // SIGTERM ignored across exec: once the process is `sleep`, the shell has set it.
        let mut ignores = Command::new("sh")
            .args(["-c", "trap '' TERM; exec sleep 60"])
            .spawn()
            .unwrap();
        let comm = format!("/proc/{}/comm", ignores.id());
        let end = Instant::now() + Duration::from_secs(30);
        while std::fs::read_to_string(&comm).unwrap_or_default().trim() != "sleep" {
            assert!(Instant::now() < end, "the shell never became sleep");
            std::thread::sleep(Duration::from_millis(10));
        }
        let start = Instant::now();
        stop(&mut ignores, Duration::from_millis(300));
        assert!(start.elapsed() >= Duration::from_millis(300));
        assert_eq!(ignores.wait().unwrap().signal(), Some(libc::SIGKILL));
    }
}
