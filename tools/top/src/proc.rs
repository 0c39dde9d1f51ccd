//! Where `/proc` says a pid runs (its memory is in the supervisor's status).

use crate::set::Actual;
use gaze_supervisor::proc_stats;

pub fn observe(pid: u32) -> Option<Actual> {
    let stat = proc_stats::read_stat(pid)?;
    Some(Actual {
        cpus_allowed: proc_stats::cpus_allowed_list(pid)?,
        fifo_priority: (proc_stats::policy_name(stat.policy) == "fifo").then_some(stat.rt_priority),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_runs_unprioritised() {
        let a = observe(std::process::id()).expect("our own /proc");
        assert_eq!(a.fifo_priority, None);
        assert!(!a.cpus_allowed.is_empty());
        assert_eq!(observe(0), None, "no pid 0 in /proc");
    }
}
