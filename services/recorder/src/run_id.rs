//! Which run a recording belongs to, so that the report can take the files of one run from a directory
//! that also holds earlier runs' (the next `scripts/gaze up` of an instance reuses its run dir).
//!
//! A run is the life of the recorder's parent, the supervisor that restarts it: the boot, the parent's pid
//! and the parent's start time name it together (a pid alone is reused). Every recorder one supervisor
//! starts writes the same run id; the next supervisor's write another.

/// The run id of this process's recordings; `None` where /proc cannot say.
pub fn of_this_process() -> Option<String> {
    let boot = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").ok()?;
    let ppid = std::os::unix::process::parent_id();
    let stat = std::fs::read_to_string(format!("/proc/{ppid}/stat")).ok()?;
    Some(format!("{}/{ppid}/{}", boot.trim(), start_time(&stat)?))
}

/// Field 22 (`starttime`, clock ticks since boot) of a /proc/PID/stat line. The command name (field 2, in
/// parentheses) may hold spaces and parentheses, so fields are counted from the last ')'.
fn start_time(stat: &str) -> Option<u64> {
    stat.rsplit_once(')')?
        .1
        .split_whitespace()
        .nth(19)?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_start_time_is_read_past_an_awkward_command_name() {
        let stat = "4242 (gaze) (x y)) S 1 4242 4242 0 -1 4194560 100 0 0 0 1 2 0 0 20 0 3 0 987654 1000 50";
        assert_eq!(start_time(stat), Some(987_654));
        assert_eq!(start_time("4242 (gaze) S 1"), None);
    }

    #[test]
    fn recordings_of_one_parent_share_a_run() {
        let a = of_this_process().expect("/proc is there");
        assert_eq!(of_this_process(), Some(a.clone()));
        let ppid = std::os::unix::process::parent_id();
        assert!(a.contains(&format!("/{ppid}/")), "{a}");
    }
}
