//! Percentiles of a list of samples: the one definition behind every latency and timing figure the project
//! reports (benches, soak, demo, experiments, recorder reports, tests).
//!
//! **Nearest rank**: of `n` samples sorted ascending, the q-quantile is the `⌈q·n⌉`-th smallest (1-based; the
//! smallest for q = 0). It is always a sample that was seen, never an interpolation between two, and the same
//! list always gives the same figures. Non-finite samples (NaN, ±∞: a latency that could not be measured) are
//! left out before ranking; a list with no finite sample has no percentiles (`None`), it never panics.
//!
//! ```
//! use gaze_eval::percentiles::Percentiles;
//! let p = Percentiles::of(&[4.0, 1.0, 3.0, 2.0]).unwrap();
//! assert_eq!((p.p50, p.p90, p.max, p.count), (2.0, 4.0, 4.0, 4));
//! assert!(Percentiles::of(&[]).is_none());
//! ```

use serde::Serialize;

/// Summary of a sample list, in the samples' own unit. Serializes as an object with these field names.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
    /// Finite samples counted (non-finite ones are left out).
    pub count: usize,
}

impl Percentiles {
    /// The percentiles of the finite values of `samples`, in any order; `None` if there is none.
    pub fn of(samples: &[f64]) -> Option<Self> {
        let mut sorted: Vec<f64> = samples.iter().copied().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        let at = |q| nearest_rank(&sorted, q);
        Some(Self {
            p50: at(0.5)?,
            p90: at(0.9)?,
            p99: at(0.99)?,
            p999: at(0.999)?,
            max: *sorted.last()?,
            mean: sorted.iter().sum::<f64>() / sorted.len() as f64,
            count: sorted.len(),
        })
    }
}

/// The q-quantile (q in [0, 1], clamped) of `sorted` (ascending) by nearest rank; `None` if it is empty.
pub fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    // Less a hair, so that a product that should be a whole rank (0.07 · 100 = 7.000000000000001) is one.
    let rank = (q.clamp(0.0, 1.0) * sorted.len() as f64 - 1e-9).ceil() as usize;
    sorted.get(rank.max(1) - 1).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_takes_the_ceiling_rank_and_never_interpolates() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(nearest_rank(&v, 0.0), Some(1.0));
        assert_eq!(nearest_rank(&v, 0.5), Some(5.0));
        assert_eq!(nearest_rank(&v, 0.51), Some(6.0));
        assert_eq!(nearest_rank(&v, 0.9), Some(9.0));
        assert_eq!(nearest_rank(&v, 0.99), Some(10.0));
        assert_eq!(nearest_rank(&v, 1.0), Some(10.0));
        assert_eq!(nearest_rank(&v, 7.0), Some(10.0), "q is clamped");
        assert_eq!(nearest_rank(&[], 0.5), None);
        let hundred: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(
            nearest_rank(&hundred, 0.07),
            Some(7.0),
            "0.07 · 100 is rank 7"
        );
    }

    #[test]
    fn a_thousand_samples_give_their_own_ranks() {
        let v: Vec<f64> = (1..=1000).rev().map(f64::from).collect();
        let p = Percentiles::of(&v).unwrap();
        assert_eq!(
            (p.p50, p.p90, p.p99, p.p999, p.max),
            (500.0, 900.0, 990.0, 999.0, 1000.0)
        );
        assert_eq!(p.count, 1000);
        assert!((p.mean - 500.5).abs() < 1e-9);
    }

    #[test]
    fn one_sample_is_every_percentile() {
        let p = Percentiles::of(&[7.5]).unwrap();
        assert_eq!([p.p50, p.p90, p.p99, p.p999, p.max, p.mean], [7.5; 6]);
        assert_eq!(p.count, 1);
    }

    #[test]
    fn non_finite_samples_are_left_out_and_none_left_is_none() {
        let p = Percentiles::of(&[f64::NAN, 2.0, f64::INFINITY, 1.0]).unwrap();
        assert_eq!((p.count, p.max, p.p50), (2, 2.0, 1.0));
        assert!(Percentiles::of(&[]).is_none());
        assert!(Percentiles::of(&[f64::NAN, f64::NEG_INFINITY]).is_none());
    }
}
