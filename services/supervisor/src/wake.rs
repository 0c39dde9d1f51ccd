//! The CPU wake-up latency request (PM QoS, `/dev/cpu_dma_latency`), held while the supervisor runs.
//!
//! An idle CPU that has halted (a vCPU exits to the hypervisor; on metal, a deep C-state) takes 50–100 µs
//! to run the task an event wakes, and every hop of the 60 Hz path is such a wake-up. A request of 0 µs
//! makes idle CPUs poll instead (the `haltpoll` and `menu` governors choose the polling state), as
//! `cyclictest` does. The kernel keeps the lowest request of all open files and drops ours when the file
//! closes, so a supervisor killed with SIGKILL leaves nothing behind and concurrent sets do not undo each
//! other. The price is power (and, in a VM, host CPU): the idle time of the CPUs is spent spinning.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};

pub const PM_QOS_CPU_LATENCY: &str = "/dev/cpu_dma_latency";

/// The request; dropped (file closed) when the supervisor ends.
#[derive(Debug)]
pub struct WakeLatency {
    _file: File,
}

impl WakeLatency {
    /// Asks that no CPU take longer than `us` µs to wake. Needs write access to the device (root).
    /// The file is opened close-on-exec, so children do not hold the request.
    pub fn request(us: u32) -> std::io::Result<Self> {
        let mut file = OpenOptions::new().write(true).open(PM_QOS_CPU_LATENCY)?;
        // The interface takes a native s32 (or ASCII hex); the kernel caps it at its default.
        let value = i32::try_from(us).unwrap_or(i32::MAX);
        file.write_all(&value.to_ne_bytes())?;
        Ok(Self { _file: file })
    }
}

/// The latency every CPU is held to now, µs (the lowest open request, or the kernel's default of
/// 2 000 s when there is none); `None` if it cannot be read.
pub fn current_us() -> Option<i32> {
    let mut buf = [0u8; 4];
    File::open(PM_QOS_CPU_LATENCY)
        .and_then(|mut f| f.read_exact(&mut buf))
        .ok()?;
    Some(i32::from_ne_bytes(buf))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_holds_until_dropped() {
        let Some(before) = current_us() else {
            eprintln!("skipped: {PM_QOS_CPU_LATENCY} not readable here");
            return;
        };
        let req = match WakeLatency::request(0) {
            Ok(r) => r,
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
                eprintln!("skipped: {PM_QOS_CPU_LATENCY} not writable here (not root)");
                return;
            }
            Err(e) => panic!("{PM_QOS_CPU_LATENCY}: {e}"),
        };
        assert_eq!(current_us(), Some(0));
        drop(req);
        // Test binaries run one at a time and nothing else in this one asks, so with no other request
        // before ours (a running set would hold one), the value must come back.
        if before != 0 {
            assert_eq!(current_us(), Some(before), "the request outlived its file");
        }
    }
}
