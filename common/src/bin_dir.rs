//! Where the workspace's binaries are: every gaze binary is built into one folder (`target/<profile>` or an
//! install prefix), so a process that starts others (the supervisor, the lab, the soak, tests) finds them
//! beside itself.

use std::path::PathBuf;

/// The folder of the running executable, or the one above it for a cargo test (`deps/`) or example
/// (`examples/`). `.` if the executable's path cannot be read.
pub fn bin_dir() -> PathBuf {
    let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(PathBuf::from))
    else {
        return PathBuf::from(".");
    };
    match dir.file_name().and_then(|n| n.to_str()) {
        Some("deps" | "examples") => dir.parent().map_or(dir.clone(), PathBuf::from),
        _ => dir,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_unit_test_finds_the_profile_folder_not_deps() {
        let dir = super::bin_dir();
        assert_ne!(dir.file_name().and_then(|n| n.to_str()), Some("deps"));
        assert!(dir.join("deps").is_dir(), "{}", dir.display());
    }
}
