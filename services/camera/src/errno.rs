//! What a V4L2 call's errno means for the capture: make the call again, wait for a frame, reopen the
//! device, or stop asking this device.

use std::io;

fn errno(e: &io::Error) -> i32 {
    e.raw_os_error().unwrap_or(0)
}

/// A signal interrupted the call (EINTR).
pub fn interrupted(e: &io::Error) -> bool {
    errno(e) == libc::EINTR
}

/// No filled buffer yet (EAGAIN from a non-blocking DQBUF).
pub fn not_ready(e: &io::Error) -> bool {
    errno(e) == libc::EAGAIN
}

/// The device is gone or not there (yet): unplugged, its driver unbound, its USB link down. Only
/// reopening it can help.
pub fn unplugged(e: &io::Error) -> bool {
    matches!(
        errno(e),
        libc::ENODEV | libc::ENXIO | libc::ENOENT | libc::ESHUTDOWN
    )
}

/// The device does not do what was asked: an unsupported call or value, or no permission. Asking the same
/// device again will not help (unlike EBUSY, ENOSPC or a failed USB transfer, which may pass).
pub fn refused(e: &io::Error) -> bool {
    matches!(
        errno(e),
        libc::ENOTTY | libc::EINVAL | libc::EACCES | libc::EPERM
    )
}

/// Makes `call` again for as long as signals interrupt it.
pub fn again<T>(mut call: impl FnMut() -> io::Result<T>) -> io::Result<T> {
    loop {
        match call() {
            Err(e) if interrupted(&e) => continue,
            r => return r,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn os(n: i32) -> io::Error {
        io::Error::from_raw_os_error(n)
    }

    #[test]
    fn errnos_fall_into_their_kind() {
        assert!(interrupted(&os(libc::EINTR)) && !interrupted(&os(libc::EAGAIN)));
        assert!(not_ready(&os(libc::EAGAIN)));
        for n in [libc::ENODEV, libc::ENXIO, libc::ENOENT, libc::ESHUTDOWN] {
            assert!(unplugged(&os(n)) && !refused(&os(n)), "{n}");
        }
        for n in [libc::ENOTTY, libc::EINVAL, libc::EACCES] {
            assert!(refused(&os(n)) && !unplugged(&os(n)), "{n}");
        }
        // Worth trying again later: neither gone nor refused.
        for n in [
            libc::ENOSPC,
            libc::EBUSY,
            libc::EIO,
            libc::EPIPE,
            libc::ETIMEDOUT,
        ] {
            assert!(!unplugged(&os(n)) && !refused(&os(n)), "{n}");
        }
        assert!(!unplugged(&io::Error::other("no errno")));
    }

    #[test]
    fn interrupted_calls_are_made_again_and_other_errors_returned() {
        let mut calls = 0;
        let r = again(|| {
            calls += 1;
            if calls < 3 {
                Err(os(libc::EINTR))
            } else {
                Ok(calls)
            }
        });
        assert_eq!(r.unwrap(), 3);
        let mut calls = 0;
        let r: io::Result<()> = again(|| {
            calls += 1;
            Err(os(libc::EIO))
        });
        assert_eq!((r.unwrap_err().raw_os_error(), calls), (Some(libc::EIO), 1));
    }
}
