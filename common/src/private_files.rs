//! Directories and files no other user can plant, read or redirect: run directories and logs.
//!
//! A directory is created mode 0700 and refused if it is a symbolic link, another user's, or writable by
//! group or others (what is in it cannot be trusted); every directory above it must be root's or this
//! user's, and writable by others only if sticky (as `/tmp`), so nobody else can replace it. A log is
//! opened without following a symbolic link (`O_NOFOLLOW`), created mode 0600, and refused unless it is a
//! regular file of this user. (The recorder creates its files itself, `O_EXCL | O_NOFOLLOW`, mode 0600.)

use crate::runtime_dir::euid;
use std::fs::{File, Metadata, OpenOptions};
use std::io::ErrorKind;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PrivateFileError {
    #[error("{0}: not an absolute path")]
    NotAbsolute(PathBuf),
    #[error("{0} is a symbolic link: refused (remove it; gaze creates its own)")]
    Symlink(PathBuf),
    #[error("{path} is owned by uid {owner}, not by this user (uid {uid}): refused")]
    NotOurs { path: PathBuf, owner: u32, uid: u32 },
    #[error(
        "{path} has mode {mode:o}: group or others may write in it, so what it holds cannot be trusted (remove it)"
    )]
    WritableByOthers { path: PathBuf, mode: u32 },
    #[error(
        "{path}: {ancestor} (uid {owner}, mode {mode:o}) is neither root's nor this user's, or is writable by others without the sticky bit: another user could replace what is below it"
    )]
    UnsafeAncestor {
        path: PathBuf,
        ancestor: PathBuf,
        owner: u32,
        mode: u32,
    },
    #[error("{0} is not a directory")]
    NotADirectory(PathBuf),
    #[error("{0} is not a regular file: refused")]
    NotARegularFile(PathBuf),
    #[error("{path}: {what}: {source}")]
    Io {
        path: PathBuf,
        what: &'static str,
        source: std::io::Error,
    },
}

impl From<PrivateFileError> for std::io::Error {
    fn from(e: PrivateFileError) -> Self {
        let kind = match &e {
            PrivateFileError::Io { source, .. } => source.kind(),
            _ => ErrorKind::PermissionDenied,
        };
        std::io::Error::new(kind, e)
    }
}

fn io<'a>(
    path: &'a Path,
    what: &'static str,
) -> impl FnOnce(std::io::Error) -> PrivateFileError + 'a {
    move |source| PrivateFileError::Io {
        path: path.to_path_buf(),
        what,
        source,
    }
}

/// Creates `path` (and missing directories above it) mode 0700, or checks the one that is there: not a
/// symbolic link, this user's, not writable by group or others (one only readable by them is made 0700).
pub fn private_dir(path: &Path) -> Result<(), PrivateFileError> {
    if !path.is_absolute() {
        return Err(PrivateFileError::NotAbsolute(path.to_path_buf()));
    }
    let uid = euid();
    let mut above: Vec<&Path> = path.ancestors().skip(1).collect();
    above.reverse();
    for dir in above {
        let meta = match std::fs::metadata(dir) {
            Err(e) if e.kind() == ErrorKind::NotFound => {
                create_dir(dir)?;
                std::fs::metadata(dir).map_err(io(dir, "stat"))?
            }
            other => other.map_err(io(dir, "stat"))?,
        };
        // A link above is as safe as its owner (root's /var/run → /run); its target is checked too.
        let link_owner = std::fs::symlink_metadata(dir)
            .map_err(io(dir, "lstat"))?
            .uid();
        let mode = meta.permissions().mode();
        let shared = mode & 0o022 != 0 && mode & 0o1000 == 0;
        let stranger = [link_owner, meta.uid()]
            .into_iter()
            .find(|&o| o != 0 && o != uid);
        if stranger.is_some() || shared {
            return Err(PrivateFileError::UnsafeAncestor {
                path: path.to_path_buf(),
                ancestor: dir.to_path_buf(),
                owner: stranger.unwrap_or(meta.uid()),
                mode: mode & 0o7777,
            });
        }
    }
    create_dir(path)?;
    let dir = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_DIRECTORY | libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| refused_open(path, e))?;
    let meta = dir.metadata().map_err(io(path, "fstat"))?;
    check_owner(path, &meta, uid)?;
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Err(PrivateFileError::WritableByOthers {
            path: path.to_path_buf(),
            mode,
        });
    }
    if mode & 0o077 != 0 {
        dir.set_permissions(std::fs::Permissions::from_mode(0o700))
            .map_err(io(path, "chmod 700"))?;
    }
    Ok(())
}

fn create_dir(path: &Path) -> Result<(), PrivateFileError> {
    match std::fs::DirBuilder::new().mode(0o700).create(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(io(path, "mkdir")(e)),
    }
}

/// The error for an `O_NOFOLLOW` open that failed: a symbolic link is named as such.
fn refused_open(path: &Path, e: std::io::Error) -> PrivateFileError {
    let link = std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink());
    match e.raw_os_error() {
        Some(libc::ELOOP) | Some(libc::ENOTDIR) if link => PrivateFileError::Symlink(path.into()),
        Some(libc::ENOTDIR) => PrivateFileError::NotADirectory(path.into()),
        _ => io(path, "open")(e),
    }
}

fn check_owner(path: &Path, meta: &Metadata, uid: u32) -> Result<(), PrivateFileError> {
    if meta.uid() == uid {
        Ok(())
    } else {
        Err(PrivateFileError::NotOurs {
            path: path.to_path_buf(),
            owner: meta.uid(),
            uid,
        })
    }
}

/// A log: appended to, created mode 0600; never through a symbolic link, never another user's file, never
/// anything but a regular file. `O_NONBLOCK` keeps a planted FIFO from blocking the open; it is cleared once
/// the file is known to be regular.
pub fn append_nofollow(path: &Path) -> Result<File, PrivateFileError> {
    let file = OpenOptions::new()
        .append(true)
        .create(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| refused_open(path, e))?;
    let meta = file.metadata().map_err(io(path, "fstat"))?;
    if !meta.file_type().is_file() {
        return Err(PrivateFileError::NotARegularFile(path.to_path_buf()));
    }
    check_owner(path, &meta, euid())?;
    let fd = file.as_raw_fd();
    // SAFETY: fcntl on a descriptor this function owns; F_GETFL/F_SETFL touch no memory.
    let cleared = unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        flags >= 0 && libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK) == 0
    };
    if !cleared {
        return Err(io(path, "fcntl")(std::io::Error::last_os_error()));
    }
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::os::unix::fs::symlink;

    /// A fresh 0700 directory for one test, removed on drop.
    struct Scratch(PathBuf);

    impl Scratch {
        fn new(tag: &str) -> Self {
            let d = std::env::temp_dir().join(format!("gaze-pf-{tag}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&d);
            std::fs::DirBuilder::new().mode(0o700).create(&d).unwrap();
            Self(d)
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn mode(p: &Path) -> u32 {
        std::fs::symlink_metadata(p).unwrap().permissions().mode() & 0o7777
    }

    fn chmod(p: &Path, m: u32) {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(m)).unwrap();
    }

    /// Gives `p` to `nobody`; false (the test is skipped) when this process may not (not root).
    fn give_away(p: &Path) -> bool {
        let ok = std::os::unix::fs::lchown(p, Some(65534), Some(65534)).is_ok();
        if !ok {
            eprintln!("skipped: chown to another user needs root");
        }
        ok
    }

    #[test]
    fn a_missing_dir_is_created_0700_with_the_missing_ones_above_it() {
        let s = Scratch::new("new");
        let run = s.0.join("run/gaze");
        private_dir(&run).unwrap();
        assert_eq!(mode(&run), 0o700);
        assert_eq!(mode(&s.0.join("run")), 0o700);
        private_dir(&run).unwrap();
    }

    #[test]
    fn a_symlink_is_refused_and_its_target_untouched() {
        let s = Scratch::new("link");
        let target = s.0.join("elsewhere");
        std::fs::create_dir(&target).unwrap();
        chmod(&target, 0o755);
        let run = s.0.join("run");
        symlink(&target, &run).unwrap();
        let e = private_dir(&run).unwrap_err();
        assert!(matches!(e, PrivateFileError::Symlink(_)), "{e}");
        assert!(e.to_string().contains("symbolic link"), "{e}");
        assert_eq!(mode(&target), 0o755);
        // A link to a missing target is refused too, and nothing is created through it.
        let dangling = s.0.join("dangling");
        symlink(s.0.join("nothing"), &dangling).unwrap();
        assert!(matches!(
            private_dir(&dangling),
            Err(PrivateFileError::Symlink(_))
        ));
        assert!(!s.0.join("nothing").exists());
    }

    #[test]
    fn another_users_dir_is_refused() {
        let s = Scratch::new("owner");
        let run = s.0.join("run");
        std::fs::DirBuilder::new().mode(0o700).create(&run).unwrap();
        if !give_away(&run) {
            return;
        }
        let e = private_dir(&run).unwrap_err();
        assert!(
            matches!(e, PrivateFileError::NotOurs { owner: 65534, .. }),
            "{e}"
        );
    }

    #[test]
    fn a_dir_others_may_write_is_refused_and_one_they_may_read_is_made_private() {
        let s = Scratch::new("mode");
        let open = s.0.join("open");
        std::fs::create_dir(&open).unwrap();
        chmod(&open, 0o777);
        let e = private_dir(&open).unwrap_err();
        assert!(
            matches!(e, PrivateFileError::WritableByOthers { mode: 0o777, .. }),
            "{e}"
        );
        let readable = s.0.join("readable");
        std::fs::create_dir(&readable).unwrap();
        chmod(&readable, 0o755);
        private_dir(&readable).unwrap();
        assert_eq!(mode(&readable), 0o700);
    }

    #[test]
    fn a_dir_under_one_others_may_write_is_refused_unless_it_is_sticky() {
        let s = Scratch::new("above");
        let shared = s.0.join("shared");
        std::fs::create_dir(&shared).unwrap();
        chmod(&shared, 0o777);
        let e = private_dir(&shared.join("run")).unwrap_err();
        assert!(matches!(e, PrivateFileError::UnsafeAncestor { .. }), "{e}");
        assert!(!shared.join("run").exists());
        chmod(&shared, 0o1777);
        private_dir(&shared.join("run")).unwrap();
        assert!(private_dir(Path::new("relative/run")).is_err());
    }

    #[test]
    fn a_dir_under_another_users_is_refused() {
        let s = Scratch::new("theirs");
        let theirs = s.0.join("theirs");
        std::fs::create_dir(&theirs).unwrap();
        chmod(&theirs, 0o755);
        if !give_away(&theirs) {
            return;
        }
        let e = private_dir(&theirs.join("run")).unwrap_err();
        assert!(
            matches!(e, PrivateFileError::UnsafeAncestor { owner: 65534, .. }),
            "{e}"
        );
    }

    #[test]
    fn a_log_is_appended_created_0600_and_never_written_through_a_symlink() {
        let s = Scratch::new("log");
        let log = s.0.join("imu.log");
        append_nofollow(&log).unwrap().write_all(b"one\n").unwrap();
        append_nofollow(&log).unwrap().write_all(b"two\n").unwrap();
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "one\ntwo\n");
        assert_eq!(mode(&log), 0o600);

        let victim = s.0.join("victim");
        std::fs::write(&victim, "keep").unwrap();
        let planted = s.0.join("fusion.log");
        symlink(&victim, &planted).unwrap();
        let e = append_nofollow(&planted).unwrap_err();
        assert!(matches!(e, PrivateFileError::Symlink(_)), "{e}");
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
        // As an io::Error (what spawning a child returns), it still says why.
        let e: std::io::Error = append_nofollow(&planted).unwrap_err().into();
        assert_eq!(e.kind(), ErrorKind::PermissionDenied);
        assert!(e.to_string().contains("symbolic link"), "{e}");
    }

    #[test]
    fn a_fifo_or_a_dir_in_place_of_a_file_is_refused_without_blocking() {
        let s = Scratch::new("fifo");
        let fifo = s.0.join("imu.log");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: mkfifo with a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        // No reader: without O_NONBLOCK this open would block for ever.
        let e = append_nofollow(&fifo).unwrap_err();
        assert!(e.to_string().contains("os error 6"), "{e}");
        let dir = s.0.join("logs");
        std::fs::create_dir(&dir).unwrap();
        assert!(append_nofollow(&dir).is_err());
    }

    #[test]
    fn another_users_file_is_refused() {
        let s = Scratch::new("file");
        let theirs = s.0.join("imu.log");
        std::fs::write(&theirs, "their data").unwrap();
        chmod(&theirs, 0o666);
        if !give_away(&theirs) {
            return;
        }
        let e = append_nofollow(&theirs).unwrap_err();
        assert!(matches!(e, PrivateFileError::NotOurs { .. }), "{e}");
        assert_eq!(std::fs::read_to_string(&theirs).unwrap(), "their data");
    }
}
