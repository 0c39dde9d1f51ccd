//! Starting a child pinned and prioritised before it runs, and signalling it.
//!
//! Between fork and exec only async-signal-safe calls are allowed, so the child does not log: it writes
//! the errno of each placement step into a close-on-exec pipe, and the parent logs them once exec succeeded.

use gaze_common::{private_files, rt};
use std::io::Read;
use std::os::fd::AsRawFd;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

/// What to start and how.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Launch {
    pub name: String,
    pub argv: Vec<String>,
    pub env: Vec<(String, String)>,
    pub cpus: Option<Vec<usize>>,
    pub fifo_priority: Option<i32>,
    /// Append stdout and stderr to this file (never through a symbolic link, never another user's file);
    /// inherit when None.
    pub log: Option<PathBuf>,
}

/// Starts the child in its own process group (a terminal's Ctrl-C reaches only the supervisor, which then
/// stops the set in order), with SIGTERM as its parent-death signal, pinned and at SCHED_FIFO if asked.
pub fn spawn(l: &Launch) -> std::io::Result<Child> {
    let mut cmd = Command::new(&l.argv[0]);
    cmd.args(&l.argv[1..]).stdin(Stdio::null()).process_group(0);
    for (k, v) in &l.env {
        cmd.env(k, v);
    }
    if let Some(path) = &l.log {
        let f = private_files::append_nofollow(path)?;
        cmd.stdout(f.try_clone()?).stderr(f);
    }
    let cpus: Option<Vec<usize>> = l.cpus.as_deref().map(|want| rt::usable_cpus(&l.name, want));
    let fifo = l.fifo_priority;
    let (mut reader, writer) = std::io::pipe()?;
    let wfd = writer.as_raw_fd();
    // SAFETY: the closure only makes async-signal-safe syscalls (prctl, sched_*, write) and touches memory
    // allocated before the fork.
    unsafe {
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            let mut errnos = [0i32; 2];
            if let Some(c) = &cpus
                && let Err(e) = rt::pin_to_cpus(c)
            {
                errnos[0] = e.raw_os_error().unwrap_or(-1);
            }
            if let Some(p) = fifo
                && let Err(e) = rt::set_fifo(p)
            {
                errnos[1] = e.raw_os_error().unwrap_or(-1);
            }
            libc::write(wfd, errnos.as_ptr().cast(), std::mem::size_of_val(&errnos));
            Ok(())
        });
    }
    let child = cmd.spawn();
    drop(writer);
    let child = child?;
    let mut buf = [0u8; 8];
    if reader.read_exact(&mut buf).is_ok() {
        let pin = i32::from_ne_bytes(buf[..4].try_into().unwrap_or_default());
        let fifo_err = i32::from_ne_bytes(buf[4..].try_into().unwrap_or_default());
        if pin != 0 {
            let e = std::io::Error::from_raw_os_error(pin);
            tracing::warn!(process = %l.name, cpus = ?l.cpus, errno = pin, "pinning failed: {e}; running unpinned");
        }
        if fifo_err != 0 {
            let e = std::io::Error::from_raw_os_error(fifo_err);
            tracing::warn!(process = %l.name, priority = ?l.fifo_priority, errno = fifo_err,
                "SCHED_FIFO refused: {e}; running SCHED_OTHER");
        }
    }
    Ok(child)
}

/// Sends `sig` to the child's whole process group (a wrapper script's children go too).
pub fn signal_group(pid: u32, sig: i32) {
    // SAFETY: kill has no memory-safety preconditions; the group id is the child's pid (process_group(0)).
    unsafe {
        libc::kill(-(pid as i32), sig);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proc_stats::cpus_allowed_list;

    #[test]
    fn child_is_pinned_and_prioritised_before_it_runs_or_runs_anyway() {
        // Whether this machine grants SCHED_FIFO at all (asked from a throwaway thread).
        let granted = std::thread::spawn(|| rt::set_fifo(10).is_ok())
            .join()
            .unwrap();
        let cpu = rt::allowed_cpus().unwrap()[0];
        let mut child = spawn(&Launch {
            name: "t".into(),
            argv: vec!["sleep".into(), "5".into()],
            env: Vec::new(),
            cpus: Some(vec![cpu]),
            fifo_priority: Some(10),
            log: None,
        })
        .unwrap();
        let pid = child.id();
        assert_eq!(cpus_allowed_list(pid), Some(cpu.to_string()));
        // SAFETY: a query on our own child.
        let policy = unsafe { libc::sched_getscheduler(pid as i32) };
        let want = if granted {
            libc::SCHED_FIFO
        } else {
            libc::SCHED_OTHER
        };
        assert_eq!(policy, want, "granted={granted}");
        assert!(child.try_wait().unwrap().is_none(), "runs either way");
        signal_group(pid, libc::SIGKILL);
        let status = child.wait().unwrap();
        assert!(!status.success());
    }

    #[test]
    fn cpus_this_machine_lacks_are_skipped_and_none_left_means_unpinned() {
        let allowed = rt::allowed_cpus().unwrap();
        assert_eq!(rt::usable_cpus("t", &[allowed[0], 4000]), vec![allowed[0]]);
        assert_eq!(rt::usable_cpus("t", &[4000]), allowed);
    }

    #[test]
    fn a_log_planted_as_a_symlink_is_refused_and_its_target_untouched() {
        let dir = std::env::temp_dir().join(format!("gaze-spawn-log-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        gaze_common::private_files::private_dir(&dir).unwrap();
        let victim = dir.join("victim");
        std::fs::write(&victim, "keep").unwrap();
        let log = dir.join("t.log");
        std::os::unix::fs::symlink(&victim, &log).unwrap();
        let launch = Launch {
            name: "t".into(),
            argv: vec!["echo".into(), "written".into()],
            env: Vec::new(),
            cpus: None,
            fifo_priority: None,
            log: Some(log.clone()),
        };
        let e = spawn(&launch).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::PermissionDenied);
        assert!(e.to_string().contains("symbolic link"), "{e}");
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
        // The same child with a log of its own writes there.
        std::fs::remove_file(&log).unwrap();
        let status = spawn(&launch).unwrap().wait().unwrap();
        assert!(status.success());
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "written\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_program_is_an_error() {
        let r = spawn(&Launch {
            name: "t".into(),
            argv: vec!["/nonexistent/gaze-nothing".into()],
            env: Vec::new(),
            cpus: None,
            fifo_priority: None,
            log: None,
        });
        assert!(r.is_err());
    }
}
