//! The per-user runtime directory: iceoryx2's root and the run directories (logs, pseudo-terminal links,
//! recordings) live in it, so no other user can read, plant or replace anything there.
//!
//! It is `$XDG_RUNTIME_DIR/gaze` when `XDG_RUNTIME_DIR` names a private directory of this user (what a
//! login session provides), else `/tmp/gaze-<uid>`. Either is created mode 0700 and checked
//! (`private_files::private_dir`) before a node is created in it. Every process of a set must see the same
//! `XDG_RUNTIME_DIR` (or none): the supervisor's children inherit it.
//!
//! ```text
//! <base>/iceoryx2/          iceoryx2's root (node and service files, event sockets)
//! <base>/run/<instance>/    the default run directory of an instance (`DEFAULT_RUN_DIR`)
//! ```

use crate::bus::Instance;
use crate::private_files::{PrivateFileError, private_dir};
use std::ffi::OsStr;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The environment variable a login session sets to the user's private runtime directory.
pub const XDG_RUNTIME_DIR: &str = "XDG_RUNTIME_DIR";

/// The set-file variable for the per-user runtime directory, and the other one a run directory may use.
pub const RUN_DIR_VARIABLES: [&str; 2] = ["RUNTIME_DIR", "INSTANCE"];

/// The run directory of a set file that names none (`supervisor.run_dir`): see [`run_dir`].
pub const DEFAULT_RUN_DIR: &str = "${RUNTIME_DIR}/run/${INSTANCE}";

/// The effective user id (files are owned by it).
pub fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// This process's runtime directory (resolved once; a `XDG_RUNTIME_DIR` that is not private to this user
/// is logged and ignored). Nothing is created: see [`ensure`].
pub fn base() -> &'static Path {
    static BASE: OnceLock<PathBuf> = OnceLock::new();
    BASE.get_or_init(|| {
        let xdg = std::env::var_os(XDG_RUNTIME_DIR);
        let (base, ignored) = resolve(xdg.as_deref(), euid());
        if let Some(why) = ignored {
            tracing::warn!("{XDG_RUNTIME_DIR} ignored: {why}; using {}", base.display());
        }
        base
    })
}

/// The runtime directory for `xdg` (the variable's value) and user `uid`, and why `xdg` was not used when
/// it was set.
pub fn resolve(xdg: Option<&OsStr>, uid: u32) -> (PathBuf, Option<String>) {
    let fallback = PathBuf::from(format!("/tmp/gaze-{uid}"));
    let Some(xdg) = xdg.filter(|v| !v.is_empty()) else {
        return (fallback, None);
    };
    let dir = Path::new(xdg);
    let why = if !dir.is_absolute() {
        Some(format!("{} is not an absolute path", dir.display()))
    } else {
        match std::fs::symlink_metadata(dir) {
            Err(e) => Some(format!("{}: {e}", dir.display())),
            Ok(m) if !m.is_dir() => Some(format!("{} is not a directory", dir.display())),
            Ok(m) if m.uid() != uid => Some(format!(
                "{} is owned by uid {}, not {uid}",
                dir.display(),
                m.uid()
            )),
            Ok(m) if m.permissions().mode() & 0o077 != 0 => Some(format!(
                "{} has mode {:o}, not 700",
                dir.display(),
                m.permissions().mode() & 0o7777
            )),
            Ok(_) => None,
        }
    };
    match why {
        None => (dir.join("gaze"), None),
        Some(why) => (fallback, Some(why)),
    }
}

/// iceoryx2's root in the runtime directory (not created: see [`ensure`]).
pub fn iceoryx2_root() -> PathBuf {
    base().join("iceoryx2")
}

/// The default run directory of `instance` (`DEFAULT_RUN_DIR`).
pub fn run_dir(instance: &Instance) -> PathBuf {
    base().join("run").join(instance.name())
}

/// The value of a run-directory variable (`RUN_DIR_VARIABLES`) for `instance`; None for any other name.
pub fn run_dir_var(instance: &Instance, var: &str) -> Option<String> {
    match var {
        "RUNTIME_DIR" => Some(base().display().to_string()),
        "INSTANCE" => Some(instance.name().to_string()),
        _ => None,
    }
}

/// Creates the runtime directory and iceoryx2's root in it, private to this user, or refuses them (a
/// symbolic link, another user's, writable by others); returns the root.
pub fn ensure() -> Result<PathBuf, PrivateFileError> {
    private_dir(base())?;
    let root = iceoryx2_root();
    private_dir(&root)?;
    Ok(root)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::DirBuilderExt;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gaze-rt-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::DirBuilder::new().mode(0o700).create(&d).unwrap();
        d
    }

    #[test]
    fn without_xdg_the_runtime_dir_is_per_user_under_tmp() {
        assert_eq!(resolve(None, 1234), (PathBuf::from("/tmp/gaze-1234"), None));
        assert_eq!(
            resolve(Some(OsStr::new("")), 7).0,
            PathBuf::from("/tmp/gaze-7")
        );
    }

    #[test]
    fn a_private_xdg_dir_of_this_user_is_used() {
        let d = scratch("xdg");
        let (base, why) = resolve(Some(d.as_os_str()), euid());
        assert_eq!((base, why), (d.join("gaze"), None));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_xdg_dir_that_is_not_private_to_this_user_is_ignored_with_the_reason() {
        let uid = euid();
        let fallback = PathBuf::from(format!("/tmp/gaze-{uid}"));
        let (base, why) = resolve(Some(OsStr::new("run/user")), uid);
        assert_eq!(base, fallback);
        assert!(why.unwrap().contains("not an absolute path"));

        let d = scratch("open");
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).unwrap();
        let (base, why) = resolve(Some(d.as_os_str()), uid);
        assert_eq!(base, fallback);
        assert!(why.unwrap().contains("mode 755"));

        // Another user's directory: the same directory seen as a user who does not own it.
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
        let (base, why) = resolve(Some(d.as_os_str()), uid + 1);
        assert_eq!(base, PathBuf::from(format!("/tmp/gaze-{}", uid + 1)));
        assert!(why.unwrap().contains(&format!("owned by uid {uid}")));

        let (_, why) = resolve(Some(d.join("missing").as_os_str()), uid);
        assert!(why.unwrap().contains("No such file"));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn the_default_run_dir_template_names_the_run_dir_function() {
        let i = Instance::new("abc").unwrap();
        let mut expanded = DEFAULT_RUN_DIR.to_string();
        for v in RUN_DIR_VARIABLES {
            expanded = expanded.replace(&format!("${{{v}}}"), &run_dir_var(&i, v).unwrap());
        }
        assert_eq!(PathBuf::from(expanded), run_dir(&i));
        assert_eq!(run_dir_var(&i, "RUN_DIR"), None);
    }
}
