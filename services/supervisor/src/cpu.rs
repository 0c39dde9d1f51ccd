//! Per-process CPU use from `/proc/<pid>/stat` deltas.

/// utime + stime in clock ticks from the text of `/proc/<pid>/stat`.
///
/// The command name (field 2) is in parentheses and may itself contain spaces and parentheses, so fields
/// are counted from the last `)`.
pub fn parse_stat_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    // After the name: state(3) ppid(4) ... utime(14) stime(15); index 0 here is field 3.
    let mut fields = rest.split_whitespace();
    let utime: u64 = fields.nth(11)?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some(utime + stime)
}

/// CPU time of a live process in clock ticks.
pub fn read_ticks(pid: u32) -> Option<u64> {
    parse_stat_ticks(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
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
        let stat =
            "1234 (my (odd) name) S 1 1234 1234 0 -1 4194304 100 0 0 0 250 50 0 0 20 0 1 0 100 0 0";
        assert_eq!(parse_stat_ticks(stat), Some(300));
        assert_eq!(parse_stat_ticks("garbage"), None);
        assert_eq!(parse_stat_ticks("1 (x) S 1 2"), None);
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
