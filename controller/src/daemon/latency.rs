//! Fixed-memory latency statistics: a histogram of 1 µs bins, so recording a
//! sample costs an increment and never allocates.

/// Bins of 1 µs up to this; slower samples land in the overflow bin (their
/// maximum is still exact).
const BINS: usize = 5000;

#[derive(Clone, Debug)]
pub struct LatencyStats {
    bins: Box<[u32; BINS + 1]>,
    count: u64,
    max_ns: u64,
}

impl Default for LatencyStats {
    fn default() -> Self {
        Self {
            bins: Box::new([0; BINS + 1]),
            count: 0,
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
        let bin = ((ns / 1000) as usize).min(BINS);
        self.bins[bin] = self.bins[bin].saturating_add(1);
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn record(&mut self, d: std::time::Duration) {
        self.record_ns(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    }

    /// The upper edge of the bin holding quantile `q` (µs).
    fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let target = ((self.count as f64) * q).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= target {
                return if i == BINS {
                    self.max_ns as f64 / 1000.0
                } else {
                    (i + 1) as f64
                };
            }
        }
        self.max_ns as f64 / 1000.0
    }

    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            max_us: self.max_ns as f64 / 1000.0,
            count: self.count,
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
            // 0.5 µs .. 999.5 µs, one sample per bin.
            s.record_ns(i * 1000 + 500);
        }
        s.record_ns(9_000_000);
        let p = s.percentiles();
        assert_eq!(p.count, 1001);
        assert_eq!(p.p50_us, 501.0);
        assert_eq!(p.p99_us, 991.0);
        assert_eq!(p.max_us, 9000.0);
        assert_eq!(LatencyStats::default().percentiles().p99_us, 0.0);
    }
}
