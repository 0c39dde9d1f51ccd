//! Signals and stops of the processes the soak starts or faults.

use gaze_test_support::ChildGuard;
use std::os::unix::process::CommandExt as _;
use std::process::Command;
use std::time::Duration;

/// A child that gets SIGTERM if gaze-soak dies, so a killed soak leaves nothing running.
pub fn dies_with_us(cmd: &mut Command) -> &mut Command {
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        })
    }
}

/// SIGTERM to a running child, up to `grace` to exit, then SIGKILL; reaped either way.
pub fn stop(child: &mut ChildGuard, grace: Duration) {
    if matches!(child.try_wait(), Ok(None)) && child.terminate(grace).is_none() {
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// Whether `pid` is a live process.
pub fn alive(pid: u32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    pid != 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

/// Sends `sig` to `pid`; whether it was delivered.
pub fn signal(pid: u32, sig: libc::c_int) -> bool {
    // SAFETY: a pid the supervisor reports as its running child (or the soak's own bus emulator).
    unsafe { libc::kill(pid as i32, sig) == 0 }
}
