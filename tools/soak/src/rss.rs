//! Resident memory per process over the run, and its growth within a life.

use serde::Serialize;

/// RSS of one process (by name) over the run; it restarts, so growth is measured within the last pid's
/// life, from its first sample taken after `settle_ns`.
#[derive(Debug, Clone, Default)]
pub struct RssTrack {
    pid: u32,
    started_ns: u64,
    first_kib: Option<u64>,
    last_kib: u64,
    max_kib: u64,
    life_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RssGrowth {
    pub first_kib: u64,
    pub last_kib: u64,
    pub max_kib: u64,
    pub growth_kib: i64,
    /// How long the measured pid lived over the samples, s.
    pub over_s: f64,
}

impl RssTrack {
    pub fn sample(&mut self, pid: u32, kib: u64, now_ns: u64, settle_ns: u64) {
        if pid != self.pid {
            *self = RssTrack {
                pid,
                started_ns: now_ns,
                ..RssTrack::default()
            };
        }
        self.max_kib = self.max_kib.max(kib);
        if now_ns.saturating_sub(self.started_ns) < settle_ns {
            return;
        }
        self.first_kib.get_or_insert(kib);
        self.last_kib = kib;
        self.life_ns = now_ns - self.started_ns;
    }

    pub fn growth(&self) -> Option<RssGrowth> {
        let first = self.first_kib?;
        Some(RssGrowth {
            first_kib: first,
            last_kib: self.last_kib,
            max_kib: self.max_kib,
            growth_kib: self.last_kib as i64 - first as i64,
            over_s: self.life_ns as f64 / 1e9,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rss_growth_is_within_the_last_life_after_settling() {
        let s = 1_000_000_000;
        let mut r = RssTrack::default();
        r.sample(1, 100, 0, 2 * s);
        assert!(r.growth().is_none());
        r.sample(1, 500, 3 * s, 2 * s);
        r.sample(2, 900, 4 * s, 2 * s);
        r.sample(2, 1000, 7 * s, 2 * s);
        r.sample(2, 1100, 9 * s, 2 * s);
        let g = r.growth().unwrap();
        assert_eq!((g.first_kib, g.last_kib, g.growth_kib), (1000, 1100, 100));
        assert_eq!(g.max_kib, 1100);
        assert!((g.over_s - 5.0).abs() < 1e-9);
    }
}
