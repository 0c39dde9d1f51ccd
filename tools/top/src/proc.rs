//! What `/proc` says of a pid: its resident memory and where it runs.

use crate::set::Actual;
use crate::table::Observed;
use gaze_supervisor::proc_stats;

pub fn observe(pid: u32) -> Observed {
    let actual = match (
        proc_stats::cpus_allowed_list(pid),
        proc_stats::read_stat(pid),
    ) {
        (Some(cpus_allowed), Some(stat)) => Some(Actual {
            cpus_allowed,
            fifo_priority: (proc_stats::policy_name(stat.policy) == "fifo")
                .then_some(stat.rt_priority),
        }),
        _ => None,
    };
    Observed {
        rss_kib: proc_stats::rss_kib(pid),
        actual,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_memory_and_runs_unprioritised() {
        let o = observe(std::process::id());
        assert!(o.rss_kib.is_some_and(|k| k > 0));
        let a = o.actual.expect("our own /proc");
        assert_eq!(a.fifo_priority, None);
        assert!(!a.cpus_allowed.is_empty());
        assert_eq!(observe(0), Observed::default(), "no pid 0 in /proc");
    }
}
