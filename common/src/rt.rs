//! CPU pinning and real-time priority, both best effort: a failure is logged with its errno and the
//! process carries on (CI has 2 CPUs and no RLIMIT_RTPRIO; the robot may have more and a real-time kernel).
//!
//! `mlockall` is deliberately absent: with the usual 8 MiB RLIMIT_MEMLOCK, MCL_FUTURE makes later
//! allocations (and iceoryx2's shared-memory maps) fail. On the robot, systemd's `LimitMEMLOCK=` is the place.

use std::io;

/// CPUs this process may run on (its affinity mask), ascending.
pub fn allowed_cpus() -> io::Result<Vec<usize>> {
    // SAFETY: cpu_set_t is plain data; sched_getaffinity fills it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

/// Pins the calling thread (and, before exec, the process) to `cpus`.
pub fn pin_to_cpus(cpus: &[usize]) -> io::Result<()> {
    if cpus.is_empty() {
        return Err(io::Error::new(io::ErrorKind::InvalidInput, "empty CPU set"));
    }
    // SAFETY: as above; CPU_SET on indices below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            if c >= libc::CPU_SETSIZE as usize {
                return Err(io::Error::from_raw_os_error(libc::EINVAL));
            }
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Asks for SCHED_FIFO at `priority` (1..99) for the calling thread.
pub fn set_fifo(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: a valid sched_param for the calling process.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// The CPU the calling thread last ran on.
pub fn current_cpu() -> Option<usize> {
    // SAFETY: no arguments; returns -1 on error.
    let c = unsafe { libc::sched_getcpu() };
    (c >= 0).then_some(c as usize)
}

/// The requested CPUs this machine lets the process use, warning about the others (a set written for a
/// bigger robot still starts here); if none is usable, every allowed CPU (i.e. unpinned).
pub fn usable_cpus(process: &str, want: &[usize]) -> Vec<usize> {
    let allowed = allowed_cpus().unwrap_or_default();
    let usable: Vec<usize> = want
        .iter()
        .copied()
        .filter(|c| allowed.contains(c))
        .collect();
    if usable.len() < want.len() {
        tracing::warn!(
            process,
            ?want,
            ?allowed,
            "some requested CPUs are not available; using the rest"
        );
    }
    if usable.is_empty() { allowed } else { usable }
}

/// What a process asked for and what it got, for logs and benchmarks.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Placement {
    pub cpus: Option<Vec<usize>>,
    pub fifo: Option<i32>,
    pub pinned: bool,
    pub realtime: bool,
}

/// Best effort: pins to the requested CPUs that exist (skipping the others with a warning) and asks for
/// SCHED_FIFO; logs each failure with its errno and never fails.
pub fn apply_best_effort(process: &str, cpus: Option<&[usize]>, fifo: Option<i32>) -> Placement {
    let mut placement = Placement {
        cpus: cpus.map(|c| c.to_vec()),
        fifo,
        ..Placement::default()
    };
    if let Some(want) = cpus {
        let usable = usable_cpus(process, want);
        match pin_to_cpus(&usable) {
            Ok(()) => placement.pinned = true,
            Err(e) => tracing::warn!(
                process,
                ?usable,
                errno = e.raw_os_error(),
                "pinning failed: {e}; running unpinned"
            ),
        }
    }
    if let Some(p) = fifo {
        match set_fifo(p) {
            Ok(()) => placement.realtime = true,
            Err(e) => tracing::warn!(
                process,
                priority = p,
                errno = e.raw_os_error(),
                "SCHED_FIFO refused: {e}; running SCHED_OTHER"
            ),
        }
    }
    placement
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pin_to_an_allowed_cpu_and_back() {
        let allowed = allowed_cpus().unwrap();
        assert!(!allowed.is_empty());
        // In a thread, so the test process's own mask is left alone.
        std::thread::spawn(move || {
            pin_to_cpus(&allowed[..1]).unwrap();
            assert_eq!(allowed_cpus().unwrap(), vec![allowed[0]]);
            assert_eq!(current_cpu(), Some(allowed[0]));
        })
        .join()
        .unwrap();
    }

    #[test]
    fn impossible_cpu_is_an_error_not_a_panic() {
        assert!(pin_to_cpus(&[100_000]).is_err());
        assert!(pin_to_cpus(&[]).is_err());
    }

    #[test]
    fn best_effort_never_fails() {
        std::thread::spawn(|| {
            let p = apply_best_effort("test", Some(&[0, 4095]), None);
            assert!(p.pinned, "CPU 0 exists and is used");
        })
        .join()
        .unwrap();
    }
}
