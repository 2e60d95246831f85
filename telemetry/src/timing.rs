//! Latency histograms (HdrHistogram, 3 significant digits, 1 ns to 60 s) and their percentiles,
//! the way every timing figure of a run is kept and reported.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Percentiles of a latency histogram, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Values recorded.
    pub count: u64,
    /// Median (us).
    pub p50_us: f64,
    /// 90th percentile (us).
    pub p90_us: f64,
    /// 99th percentile (us).
    pub p99_us: f64,
    /// 99.9th percentile (us).
    pub p99_9_us: f64,
    /// Largest value (us).
    pub max_us: f64,
}

/// A histogram of durations in nanoseconds.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    h: Option<Histogram<u64>>,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram (1 ns to 60 s, 3 significant digits; allocated once, here).
    pub fn new() -> Self {
        Self {
            h: Histogram::new_with_bounds(1, 60_000_000_000, 3).ok(),
        }
    }

    /// Records one duration; values beyond 60 s saturate, 0 counts as 1 ns.
    pub fn record_ns(&mut self, ns: u64) {
        if let Some(h) = self.h.as_mut() {
            h.saturating_record(ns.max(1));
        }
    }

    /// Records `count` durations of `ns` each.
    pub fn record_n_ns(&mut self, ns: u64, count: u64) {
        if let Some(h) = self.h.as_mut() {
            h.saturating_record_n(ns.max(1), count);
        }
    }

    /// Values recorded.
    pub fn len(&self) -> u64 {
        self.h.as_ref().map_or(0, Histogram::len)
    }

    /// Nothing recorded yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The value at percentile `p` (0-100], in microseconds (0 when empty).
    pub fn at_percentile_us(&self, p: f64) -> f64 {
        self.h
            .as_ref()
            .filter(|h| !h.is_empty())
            .map_or(0.0, |h| h.value_at_percentile(p) as f64 / 1e3)
    }

    /// The histogram as (value ns, count) pairs, one per recorded bucket (the bucket's highest
    /// equivalent value): [`Self::from_buckets`] rebuilds an identical histogram from them.
    pub fn buckets(&self) -> Vec<[u64; 2]> {
        self.h.as_ref().map_or_else(Vec::new, |h| {
            h.iter_recorded()
                .map(|v| [v.value_iterated_to(), v.count_at_value()])
                .collect()
        })
    }

    /// A histogram holding `buckets` (from [`Self::buckets`]).
    pub fn from_buckets(buckets: &[[u64; 2]]) -> Self {
        let mut h = Self::new();
        for [v, c] in buckets {
            h.record_n_ns(*v, *c);
        }
        h
    }

    /// The percentiles so far.
    pub fn percentiles(&self) -> Percentiles {
        let Some(h) = self.h.as_ref().filter(|h| !h.is_empty()) else {
            return Percentiles::default();
        };
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        Percentiles {
            count: h.len(),
            p50_us: us(0.5),
            p90_us: us(0.9),
            p99_us: us(0.99),
            p99_9_us: us(0.999),
            max_us: h.max() as f64 / 1e3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::new();
        for v in 1..=1000u64 {
            h.record_ns(v * 1000);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 1000);
        assert!((p.p50_us - 500.0).abs() <= 1.0, "{p:?}");
        assert!((p.p99_us - 990.0).abs() <= 1.0, "{p:?}");
        assert!((p.max_us - 1000.0).abs() <= 1.0, "{p:?}");
        assert_eq!(
            LatencyHistogram::new().percentiles(),
            Percentiles::default()
        );
        assert!((h.at_percentile_us(99.0) - 990.0).abs() <= 1.0);
    }

    #[test]
    fn buckets_rebuild_the_same_histogram() {
        let mut h = LatencyHistogram::new();
        for v in [1u64, 7, 7, 1_000, 1_234_567, 99_999_999, 5_000_000_000] {
            h.record_ns(v);
        }
        let b = LatencyHistogram::from_buckets(&h.buckets());
        assert_eq!(b.percentiles(), h.percentiles());
        assert_eq!(b.buckets(), h.buckets());
        assert_eq!(b.len(), 7);
    }
}
