//! Per-process figures from `/proc`: CPU time (and CPU % from deltas), resident memory, which CPUs a process
//! may run on and ran on, and its scheduling policy. Used by the supervisor's status, the soak and the
//! pipeline benchmark.

/// The fields of `/proc/<pid>/stat` (or `/proc/<pid>/task/<tid>/stat`) that gaze reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stat {
    /// utime + stime, clock ticks.
    pub ticks: u64,
    /// The CPU it last ran on.
    pub processor: usize,
    /// Real-time priority (0 for normal policies).
    pub rt_priority: u32,
    /// `SCHED_*` policy number.
    pub policy: u32,
}

/// Parses the text of a `stat` file.
///
/// The command name (field 2) is in parentheses and may itself contain spaces and parentheses, so fields
/// are counted from the last `)`.
pub fn parse_stat(stat: &str) -> Option<Stat> {
    let rest = &stat[stat.rfind(')')? + 1..];
    // Index 0 here is field 3 (state): utime is field 14, processor 39, rt_priority 40, policy 41.
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let field = |n: usize| fields.get(n - 3)?.parse::<u64>().ok();
    Some(Stat {
        ticks: field(14)? + field(15)?,
        processor: field(39)? as usize,
        rt_priority: field(40)? as u32,
        policy: field(41)? as u32,
    })
}

/// The `stat` fields of a live process.
pub fn read_stat(pid: u32) -> Option<Stat> {
    parse_stat(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

/// What the supervisor's status says of a live child: CPU time, memory and where it runs.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Usage {
    /// utime + stime, clock ticks.
    pub ticks: u64,
    /// Resident memory, KiB; 0 if it could not be read.
    pub rss_kib: u64,
    /// `Cpus_allowed_list` (`1`, `0-1`); empty if it could not be read.
    pub cpus_allowed: String,
    /// Its real-time priority under SCHED_FIFO; `None` under any other policy.
    pub fifo_priority: Option<u32>,
}

/// The `Usage` of a live process; `None` once it is gone.
pub fn read_usage(pid: u32) -> Option<Usage> {
    let stat = read_stat(pid)?;
    Some(Usage {
        ticks: stat.ticks,
        rss_kib: rss_kib(pid).unwrap_or(0),
        cpus_allowed: cpus_allowed_list(pid).unwrap_or_default(),
        fifo_priority: (stat.policy == libc::SCHED_FIFO as u32).then_some(stat.rt_priority),
    })
}

/// CPU time of a live process in clock ticks.
pub fn read_ticks(pid: u32) -> Option<u64> {
    read_stat(pid).map(|s| s.ticks)
}

/// The CPU each thread of a live process last ran on.
pub fn thread_processors(pid: u32) -> Vec<usize> {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("stat")).ok())
        .filter_map(|text| parse_stat(&text).map(|s| s.processor))
        .collect()
}

/// A `key:   value` line of `/proc/<pid>/status`.
fn status_field(pid: u32, key: &str) -> Option<String> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = text.lines().find(|l| l.split(':').next() == Some(key))?;
    Some(line[key.len() + 1..].trim().to_string())
}

/// Resident set size of a live process, KiB.
pub fn rss_kib(pid: u32) -> Option<u64> {
    status_field(pid, "VmRSS")?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The CPUs a live process may run on, as the kernel lists them (`0-1`, `1`).
pub fn cpus_allowed_list(pid: u32) -> Option<String> {
    status_field(pid, "Cpus_allowed_list")
}

/// The name of a `SCHED_*` policy number.
pub fn policy_name(policy: u32) -> &'static str {
    match policy as i32 {
        libc::SCHED_OTHER => "other",
        libc::SCHED_FIFO => "fifo",
        libc::SCHED_RR => "rr",
        libc::SCHED_BATCH => "batch",
        libc::SCHED_IDLE => "idle",
        _ => "unknown",
    }
}

pub fn ticks_per_second() -> u64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as u64 } else { 100 }
}

/// Percent of one CPU between two readings.
pub fn percent(ticks_before: u64, ticks_now: u64, elapsed_ns: u64, ticks_per_s: u64) -> f64 {
    if elapsed_ns == 0 || ticks_per_s == 0 {
        return 0.0;
    }
    let cpu_s = ticks_now.saturating_sub(ticks_before) as f64 / ticks_per_s as f64;
    100.0 * cpu_s / (elapsed_ns as f64 * 1e-9)
}

/// How many readings the meter averages over: at one a second and 100 ticks/s, 0.2 % resolution.
const WINDOW: usize = 6;

/// Recent readings of one process, and its CPU % over them.
#[derive(Debug, Clone, Default)]
pub struct CpuMeter {
    readings: std::collections::VecDeque<(u64, u64)>,
    percent: f64,
}

impl CpuMeter {
    /// Feeds a reading (ticks at `now_ns`); the first reading only sets the baseline.
    pub fn update(&mut self, ticks: u64, now_ns: u64, ticks_per_s: u64) {
        if self.readings.len() == WINDOW {
            self.readings.pop_front();
        }
        self.readings.push_back((ticks, now_ns));
        if let (Some(&(t0, n0)), Some(&(t1, n1))) = (self.readings.front(), self.readings.back())
            && n1 > n0
        {
            self.percent = percent(t0, t1, n1 - n0, ticks_per_s);
        }
    }

    pub fn percent(&self) -> f64 {
        self.percent
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names_with_spaces_and_parens() {
        // Fields 3..=41 after the name: utime 250, stime 50, processor 1, rt_priority 30, policy 1 (FIFO).
        let mut f: Vec<String> = (3..=41).map(|_| "0".to_string()).collect();
        let mut set = |n: usize, v: &str| f[n - 3] = v.to_string();
        set(3, "S");
        set(14, "250");
        set(15, "50");
        set(39, "1");
        set(40, "30");
        set(41, "1");
        let stat = format!("1234 (my (odd) name) {}", f.join(" "));
        let s = parse_stat(&stat).expect("parses");
        assert_eq!(
            (s.ticks, s.processor, s.rt_priority, s.policy),
            (300, 1, 30, 1)
        );
        assert_eq!(policy_name(s.policy), "fifo");
        assert_eq!(parse_stat("garbage"), None);
        assert_eq!(parse_stat("1 (x) S 1 2"), None);
    }

    #[test]
    fn own_process_memory_and_placement() {
        let pid = std::process::id();
        assert!(rss_kib(pid).is_some_and(|k| k > 0));
        let allowed = cpus_allowed_list(pid).expect("Cpus_allowed_list");
        assert!(
            allowed
                .chars()
                .all(|c| c.is_ascii_digit() || c == '-' || c == ',')
        );
        let cpus = thread_processors(pid);
        assert!(!cpus.is_empty());
        assert_eq!(policy_name(read_stat(pid).expect("stat").policy), "other");
        let usage = read_usage(pid).expect("our own /proc");
        assert_eq!((usage.cpus_allowed, usage.fifo_priority), (allowed, None));
        assert!(usage.ticks > 0 || usage.rss_kib > 0);
        assert_eq!(read_usage(0), None, "no pid 0 in /proc");
    }

    #[test]
    fn own_process_reads_and_percent_math() {
        assert!(read_ticks(std::process::id()).is_some());
        assert_eq!(percent(100, 150, 1_000_000_000, 100), 50.0);
        assert_eq!(percent(100, 50, 1_000_000_000, 100), 0.0);
        let mut m = CpuMeter::default();
        m.update(0, 0, 100);
        assert_eq!(m.percent(), 0.0);
        m.update(200, 2_000_000_000, 100);
        assert_eq!(m.percent(), 100.0);
        // One tick a second for a while: the window resolves 1 %, not 0 % or 100 % alternately.
        let mut m = CpuMeter::default();
        for s in 0..20u64 {
            m.update(s, s * 1_000_000_000, 100);
        }
        assert!((m.percent() - 1.0).abs() < 1e-9, "{}", m.percent());
    }
}
