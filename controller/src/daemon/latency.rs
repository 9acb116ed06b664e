//! Latency statistics on an HDR histogram: three significant digits (sub-µs below
//! 1 ms) from 1 ns to 10 s, its memory taken once at start, so recording a sample on
//! the loop is an increment and never allocates.

use hdrhistogram::Histogram;

/// Slowest latency told apart (ns); slower ones are recorded as this.
const HIGHEST_NS: u64 = 10_000_000_000;
/// Significant decimal digits kept.
const DIGITS: u8 = 3;

#[derive(Clone, Debug)]
pub struct LatencyStats {
    hist: Histogram<u64>,
    /// Exact, unlike the histogram's own (rounded to its resolution).
    max_ns: u64,
}

impl Default for LatencyStats {
    fn default() -> Self {
        Self {
            // Bounds and digits are constants within the crate's limits.
            hist: Histogram::new_with_bounds(1, HIGHEST_NS, DIGITS)
                .expect("valid histogram bounds"),
            max_ns: 0,
        }
    }
}

/// p50/p99/max in microseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    pub count: u64,
}

impl LatencyStats {
    pub fn record_ns(&mut self, ns: u64) {
        self.hist.saturating_record(ns.clamp(1, HIGHEST_NS));
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn record(&mut self, d: std::time::Duration) {
        self.record_ns(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    }

    pub fn percentiles(&self) -> Percentiles {
        let us = |ns: u64| ns as f64 / 1000.0;
        Percentiles {
            p50_us: us(self.hist.value_at_quantile(0.5)),
            p99_us: us(self.hist.value_at_quantile(0.99)),
            max_us: us(self.max_ns),
            count: self.hist.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut s = LatencyStats::default();
        for i in 0..1000u64 {
            // 0.5 µs .. 999.5 µs.
            s.record_ns(i * 1000 + 500);
        }
        s.record_ns(9_000_000);
        let p = s.percentiles();
        assert_eq!(p.count, 1001);
        // Within the histogram's 0.1 %: sub-µs here.
        assert!((p.p50_us - 500.5).abs() < 0.5, "{p:?}");
        assert!((p.p99_us - 990.5).abs() < 1.0, "{p:?}");
        assert_eq!(p.max_us, 9000.0);
        assert_eq!(LatencyStats::default().percentiles().p99_us, 0.0);
    }

    #[test]
    fn sub_microsecond_differences_are_kept() {
        let mut a = LatencyStats::default();
        let mut b = LatencyStats::default();
        for _ in 0..100 {
            a.record_ns(12_300);
            b.record_ns(12_800);
        }
        let (pa, pb) = (a.percentiles().p50_us, b.percentiles().p50_us);
        assert!((pb - pa - 0.5).abs() < 0.05, "{pa} vs {pb}");
    }
}
