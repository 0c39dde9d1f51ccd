//! The pseudo-terminal an emulated device sits on, with a stable link for the driver to open.

use serialport::{SerialPort, TTYPort};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// Both ends of a pty. The emulator keeps the slave open too, so the line does not hang up while the
/// driver is away (a driver that reopens finds the same device).
pub struct Pty {
    pub master: TTYPort,
    pub slave: TTYPort,
    /// The slave's device path (`/dev/pts/N`).
    pub path: PathBuf,
}

/// Opens a pty pair and, if `link` is given, points it at the slave, replacing any old link atomically so a
/// driver never finds it missing.
pub fn open(link: Option<&Path>) -> std::io::Result<Pty> {
    let (master, slave) = TTYPort::pair().map_err(std::io::Error::other)?;
    // serialport opens the pair without close-on-exec: a child process (the driver itself, in tests) would
    // inherit the master, and closing the line would never hang it up.
    for fd in [master.as_raw_fd(), slave.as_raw_fd()] {
        // SAFETY: F_SETFD on a descriptor this function owns.
        unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
    }
    let path = PathBuf::from(
        slave
            .name()
            .ok_or_else(|| std::io::Error::other("pty slave has no name"))?,
    );
    if let Some(link) = link {
        let tmp = link.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&path, &tmp)?;
        std::fs::rename(&tmp, link)?;
    }
    Ok(Pty {
        master,
        slave,
        path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    #[test]
    fn link_points_at_a_working_line_and_is_replaced() {
        let dir = std::env::temp_dir().join(format!("gaze-pty-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let link = dir.join("dev.tty");
        let mut a = open(Some(&link)).unwrap();
        assert_eq!(std::fs::read_link(&link).unwrap(), a.path);
        let mut host = serialport::new(link.to_string_lossy(), 115_200)
            .timeout(std::time::Duration::from_secs(2))
            .open_native()
            .unwrap();
        host.write_all(b"\xfa\xff\x30\x00\xd1").unwrap();
        let mut buf = [0u8; 5];
        a.master.read_exact(&mut buf).unwrap();
        assert_eq!(&buf, b"\xfa\xff\x30\x00\xd1");
        let b = open(Some(&link)).unwrap();
        assert_eq!(std::fs::read_link(&link).unwrap(), b.path);
        assert_ne!(a.path, b.path);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
