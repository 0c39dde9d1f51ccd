//! The simulated bus's fault pipe: a named pipe in the run dir (mode 0600) where a user or a test types the
//! drives' faults while the live set runs, as gaze-emu-faulhaber takes them on its stdin:
//! `echo "power-cycle 2" > RUN_DIR/motor-faults` (`gaze_emu::faulhaber::fault_lines`).

use anyhow::{Context, Result, bail};
use gaze_emu::faulhaber::{FaulhaberBus, fault_lines};
use std::ffi::CString;
use std::os::unix::ffi::OsStrExt as _;
use std::os::unix::fs::{FileTypeExt as _, MetadataExt as _, OpenOptionsExt as _};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Weak};

/// The pipe, removed when dropped.
pub struct FaultPipe {
    path: PathBuf,
}

impl FaultPipe {
    /// Makes the pipe at `path` (one a previous life of ours left there is made again; anything else is
    /// refused) and injects every line written to it into `bus` while the bus lives.
    pub fn open(path: &Path, bus: &Arc<FaulhaberBus>) -> Result<Self> {
        remove_our_pipe(path)?;
        let c = CString::new(path.as_os_str().as_bytes())?;
        // SAFETY: a NUL-terminated path.
        if unsafe { libc::mkfifo(c.as_ptr(), 0o600) } != 0 {
            return Err(std::io::Error::last_os_error())
                .with_context(|| format!("fault pipe {}: mkfifo", path.display()));
        }
        // Read and write: the pipe never reads as ended when a writer closes it, and opening does not
        // wait for the first writer.
        let pipe = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOFOLLOW)
            .open(path)
            .with_context(|| format!("fault pipe {}", path.display()))?;
        let bus: Weak<FaulhaberBus> = Arc::downgrade(bus);
        std::thread::Builder::new()
            .name("fault-pipe".into())
            .spawn(move || fault_lines::serve(std::io::BufReader::new(pipe), bus))?;
        Ok(Self {
            path: path.to_path_buf(),
        })
    }
}

impl Drop for FaultPipe {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Removes a named pipe of this user at `path`; nothing there is fine, anything else is refused.
fn remove_our_pipe(path: &Path) -> Result<()> {
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    // SAFETY: getuid cannot fail.
    let uid = unsafe { libc::getuid() };
    if !meta.file_type().is_fifo() || meta.uid() != uid {
        bail!(
            "fault pipe {}: something else is there (not a named pipe of this user); not touching it",
            path.display()
        );
    }
    std::fs::remove_file(path).with_context(|| format!("fault pipe {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use gaze_emu::faulhaber::{EmuConfig, EmuNode};
    use std::io::Write as _;
    use std::time::{Duration, Instant};

    fn bus() -> Arc<FaulhaberBus> {
        let cfg = EmuConfig {
            baud: 115200,
            nodes: vec![EmuNode::new(1, 3, 85398.72), EmuNode::new(2, 4, 85398.72)],
            bandwidth_hz: 8.0,
            answer_mode: 2,
        };
        Arc::new(FaulhaberBus::start(cfg, None).unwrap())
    }

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gaze-fault-pipe-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_line_written_to_the_pipe_is_a_fault_of_the_bus_and_the_pipe_goes_with_it() {
        let bus = bus();
        let d = dir("line");
        let path = d.join("motor-faults");
        let pipe = FaultPipe::open(&path, &bus).unwrap();
        let meta = std::fs::metadata(&path).unwrap();
        assert!(meta.file_type().is_fifo());
        assert_eq!(meta.mode() & 0o777, 0o600);
        // Two writers, one after the other: the pipe does not end with the first.
        for line in ["nonsense 1\n", "power-cycle 2\n"] {
            let mut w = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
            w.write_all(line.as_bytes()).unwrap();
        }
        let end = Instant::now() + Duration::from_secs(20);
        while bus.drive(2).unwrap().power_cycles == 0 {
            assert!(
                Instant::now() < end,
                "the power cycle never reached drive 2"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(bus.drive(1).unwrap().power_cycles, 0);
        drop(pipe);
        assert!(!path.exists());
        std::fs::remove_dir_all(d).unwrap();
    }

    #[test]
    fn a_pipe_left_by_a_killed_run_is_made_again_and_anything_else_is_refused() {
        let bus = bus();
        let d = dir("left");
        let path = d.join("motor-faults");
        std::mem::forget(FaultPipe::open(&path, &bus).unwrap());
        let again = FaultPipe::open(&path, &bus).unwrap();
        drop(again);
        std::fs::write(&path, "a file").unwrap();
        let e = FaultPipe::open(&path, &bus).err().unwrap().to_string();
        assert!(e.contains("not a named pipe"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a file");
        std::fs::remove_dir_all(d).unwrap();
    }
}
