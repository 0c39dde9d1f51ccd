//! Waiting for keys on the terminal with poll(2) rather than crossterm's wait: once the terminal is gone
//! (an ssh session or a tmux window closed), crossterm 0.29's read loop takes end-of-file and EIO as "read
//! again" and spins for ever inside `event::poll`, deaf to SIGTERM (a gaze-top left so used 86 % of a core
//! for ten minutes). Here a hung-up terminal ends the dashboard.

use std::fs::File;
use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::time::Duration;

/// What the terminal had within a wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tty {
    /// Nothing to read.
    Quiet,
    /// Bytes to read (keys, a terminal's reply).
    Input,
    /// Hung up or closed: nothing will come again.
    Gone,
}

/// The terminal crossterm reads: standard input where it is one, else `/dev/tty`.
pub struct Input(Option<File>);

impl Input {
    pub fn open() -> io::Result<Self> {
        // SAFETY: isatty reads no memory of ours.
        if unsafe { libc::isatty(libc::STDIN_FILENO) } == 1 {
            Ok(Self(None))
        } else {
            File::open("/dev/tty").map(|f| Self(Some(f)))
        }
    }

    pub fn wait(&self, timeout: Duration) -> io::Result<Tty> {
        let fd = self.0.as_ref().map_or(libc::STDIN_FILENO, File::as_raw_fd);
        wait(fd, timeout)
    }
}

/// Waits up to `timeout` for `fd` to be readable or hung up.
pub fn wait(fd: RawFd, timeout: Duration) -> io::Result<Tty> {
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: one pollfd, valid for the duration of the call.
    if unsafe { libc::poll(&mut p, 1, ms) } < 0 {
        let e = io::Error::last_os_error();
        return match e.kind() {
            // A signal: the caller looks at its flag.
            io::ErrorKind::Interrupted => Ok(Tty::Quiet),
            _ => Err(e),
        };
    }
    Ok(
        if p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
            Tty::Gone
        } else if p.revents & libc::POLLIN != 0 {
            Tty::Input
        } else {
            Tty::Quiet
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::os::fd::FromRawFd;

    fn pipe() -> (File, File) {
        let mut fds = [0; 2];
        // SAFETY: pipe(2) fills the two descriptors, which the Files then own.
        assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
        unsafe { (File::from_raw_fd(fds[0]), File::from_raw_fd(fds[1])) }
    }

    #[test]
    fn quiet_until_a_key_and_gone_once_the_other_end_hangs_up() {
        let (read, mut write) = pipe();
        let fd = read.as_raw_fd();
        assert_eq!(wait(fd, Duration::from_millis(20)).unwrap(), Tty::Quiet);
        write.write_all(b"q").unwrap();
        assert_eq!(wait(fd, Duration::from_secs(5)).unwrap(), Tty::Input);
        drop(write);
        assert_eq!(wait(fd, Duration::from_secs(5)).unwrap(), Tty::Gone);
    }
}
