//! Bounded latency / jitter histograms, reported with their counts.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// A histogram of durations in ns, 1 ns .. 60 s, 3 significant digits; values outside are
/// clamped (`saturating_record`), never dropped or panicking.
#[derive(Debug, Clone)]
pub struct DurationHistogram {
    h: Histogram<u64>,
}

impl Default for DurationHistogram {
    fn default() -> Self {
        DurationHistogram {
            h: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds are valid"),
        }
    }
}

/// Percentiles in µs with the count they come from (the `*_us` keys of every report).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Values recorded.
    pub count: u64,
    /// Median, µs.
    pub p50: f64,
    /// 90th percentile, µs.
    pub p90: f64,
    /// 99th percentile, µs.
    pub p99: f64,
    /// 99.9th percentile, µs (null below 10⁵ values: not enough to quote it).
    pub p999: Option<f64>,
    /// Largest, µs.
    pub max: f64,
}

impl DurationHistogram {
    /// Record one duration in ns (0 is recorded as 1 ns).
    pub fn record_ns(&mut self, ns: u64) {
        self.h.saturating_record(ns.max(1));
    }
    /// Record `n` durations of `ns` each (a bucket of [`DurationHistogram::buckets`] read back).
    pub fn record_n_ns(&mut self, ns: u64, n: u64) {
        self.h.saturating_record_n(ns.max(1), n);
    }
    /// The histogram whose [`DurationHistogram::buckets`] these are.
    pub fn from_buckets(buckets: &[(u64, u64)]) -> DurationHistogram {
        let mut h = DurationHistogram::default();
        for &(v, k) in buckets {
            h.record_n_ns(v, k);
        }
        h
    }
    /// Record a signed difference, clamping negatives to 0.
    pub fn record_diff_ns(&mut self, later: u64, earlier: u64) {
        self.record_ns(later.saturating_sub(earlier));
    }
    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.h.len()
    }
    /// The summary.
    pub fn percentiles(&self) -> Percentiles {
        let us = |q: f64| self.h.value_at_quantile(q) as f64 / 1000.0;
        if self.h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: self.h.len(),
            p50: us(0.5),
            p90: us(0.9),
            p99: us(0.99),
            p999: (self.h.len() >= 100_000).then(|| us(0.999)),
            max: self.h.max() as f64 / 1000.0,
        }
    }
    /// The summary, or None when nothing was recorded (a report's null: an empty histogram
    /// has no percentiles, and zeros would read as measured ones).
    pub fn summary(&self) -> Option<Percentiles> {
        (!self.h.is_empty()).then(|| self.percentiles())
    }
    /// Merge another histogram.
    pub fn add(&mut self, other: &DurationHistogram) {
        let _ = self.h.add(&other.h);
    }
    /// Raw bucket counts (value ns, count) for plotting.
    pub fn buckets(&self) -> Vec<(u64, u64)> {
        self.h
            .iter_recorded()
            .map(|v| (v.value_iterated_to(), v.count_at_value()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_histogram_has_no_summary_and_one_value_has_its_own() {
        let mut h = DurationHistogram::default();
        assert_eq!(h.summary(), None);
        assert_eq!(serde_json::to_value(h.summary()).unwrap(), serde_json::Value::Null);
        h.record_ns(250_000);
        let p = h.summary().expect("one value recorded");
        assert_eq!(p.count, 1);
        assert!((p.p50 - 250.0).abs() < 0.25 && (p.max - 250.0).abs() < 0.25, "{p:?}");
        assert_eq!(p, h.percentiles());
    }
}
