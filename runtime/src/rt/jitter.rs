//! `cfmmr jitter`: the wake-up latency of a fixed-rate loop, measured the way cyclictest does
//! (mlockall, an absolute CLOCK_MONOTONIC timer, one sample per period into a histogram), so a
//! user can qualify a machine before trusting it with a real-time run.
//!
//! Latency is (actual wake time - intended wake time). The intended times advance by exactly
//! one period per cycle, whatever happened, as cyclictest's do; a cycle that wakes more than a
//! period late is counted in `over_period`.

use crate::rt::{self, RtGranted, RtRequest};
use hdrhistogram::Histogram;
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct JitterOptions {
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// Measurement time (s).
    pub duration_s: f64,
    /// SCHED_FIFO priority (0: SCHED_OTHER).
    pub priority: u8,
    /// CPU to pin the loop to.
    pub cpu: Option<usize>,
    /// Load every core with a busy thread while measuring.
    pub load: bool,
    /// Lock all pages in memory first (as cyclictest does).
    pub mlockall: bool,
}

/// Bad options.
#[derive(Debug, Error)]
pub enum JitterError {
    /// An option is out of range.
    #[error("{key} = {value} {allowed}")]
    Invalid {
        /// The option.
        key: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        allowed: &'static str,
    },
    /// The histogram could not be created.
    #[error("cannot create the latency histogram: {0}")]
    Histogram(String),
}

/// The measured wake-up latency, in microseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JitterReport {
    /// Loop rate (Hz).
    pub rate_hz: f64,
    /// Measurement time (s).
    pub duration_s: f64,
    /// Busy threads ran on every core.
    pub load: bool,
    /// What the OS granted (priority, CPU, mlockall) and what it refused.
    pub rt: RtGranted,
    /// Cycles measured.
    pub samples: u64,
    /// Smallest latency (us).
    pub min_us: f64,
    /// Mean latency (us).
    pub mean_us: f64,
    /// Median (us).
    pub p50_us: f64,
    /// 90th percentile (us).
    pub p90_us: f64,
    /// 99th percentile (us).
    pub p99_us: f64,
    /// 99.9th percentile (us).
    pub p99_9_us: f64,
    /// Largest latency (us).
    pub max_us: f64,
    /// Cycles that woke more than one period late.
    pub over_period: u64,
}

impl JitterOptions {
    fn validate(&self) -> Result<(), JitterError> {
        let bad = |key, value: String, allowed| {
            Err(JitterError::Invalid {
                key,
                value,
                allowed,
            })
        };
        if !(self.rate_hz.is_finite() && (1.0..=100_000.0).contains(&self.rate_hz)) {
            return bad(
                "--rate-hz",
                self.rate_hz.to_string(),
                "must be in [1, 100000]",
            );
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 86_400.0) {
            return bad(
                "--duration-s",
                self.duration_s.to_string(),
                "must be in (0, 86400]",
            );
        }
        if self.priority > 99 {
            return bad(
                "--priority",
                self.priority.to_string(),
                "must be in [0, 99] (0: SCHED_OTHER)",
            );
        }
        Ok(())
    }
}

/// The probe loop: sleeps to absolute deadlines `first_ns + k * period_ns` and calls
/// `on_cycle(cycle, intended_ns, woke_ns)` (cycles from 1) after each wake-up, for `cycles`
/// cycles or until `stop`. Intended times advance by one period whatever happened, as
/// cyclictest's do.
pub fn probe(
    period_ns: u64,
    first_ns: u64,
    cycles: Option<u64>,
    stop: &AtomicBool,
    mut on_cycle: impl FnMut(u64, u64, u64),
) {
    let mut next = first_ns;
    let mut cycle = 0;
    while cycles.is_none_or(|n| cycle < n) && !stop.load(Ordering::Relaxed) {
        rt::sleep_until_ns(next);
        let woke = rt::now_ns();
        cycle += 1;
        on_cycle(cycle, next, woke);
        next += period_ns;
    }
}

/// Measures; blocks for `duration_s`.
pub fn measure(opts: &JitterOptions) -> Result<JitterReport, JitterError> {
    opts.validate()?;
    let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)
        .map_err(|e| JitterError::Histogram(e.to_string()))?;
    let stop_load = Arc::new(AtomicBool::new(false));
    let load: Vec<_> = if opts.load {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        (0..cores)
            .map(|_| {
                let stop = Arc::clone(&stop_load);
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect()
    } else {
        Vec::new()
    };
    let granted = rt::apply(&RtRequest {
        priority: opts.priority,
        cpu: opts.cpu,
        mlockall: opts.mlockall,
    });
    let period_ns = (1e9 / opts.rate_hz).round() as u64;
    let cycles = (opts.duration_s * opts.rate_hz).round() as u64;
    let mut over_period = 0;
    let first = rt::now_ns() + period_ns;
    probe(
        period_ns,
        first,
        Some(cycles),
        &AtomicBool::new(false),
        |_, intended, woke| {
            let latency = woke.saturating_sub(intended);
            over_period += u64::from(latency > period_ns);
            // Recording saturates at the histogram's bound instead of failing.
            h.saturating_record(latency.max(1));
        },
    );
    stop_load.store(true, Ordering::Relaxed);
    for t in load {
        let _ = t.join();
    }
    let us = |ns: u64| ns as f64 / 1e3;
    Ok(JitterReport {
        rate_hz: opts.rate_hz,
        duration_s: opts.duration_s,
        load: opts.load,
        rt: granted,
        samples: h.len(),
        min_us: us(h.min()),
        mean_us: h.mean() / 1e3,
        p50_us: us(h.value_at_quantile(0.5)),
        p90_us: us(h.value_at_quantile(0.9)),
        p99_us: us(h.value_at_quantile(0.99)),
        p99_9_us: us(h.value_at_quantile(0.999)),
        max_us: us(h.max()),
        over_period,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measures_one_sample_per_period() {
        let r = measure(&JitterOptions {
            rate_hz: 1000.0,
            duration_s: 0.2,
            priority: 0,
            cpu: None,
            load: false,
            mlockall: false,
        });
        let r = match r {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        };
        assert_eq!(r.samples, 200);
        assert!(
            r.min_us <= r.p50_us && r.p50_us <= r.p99_us && r.p99_us <= r.max_us,
            "{r:?}"
        );
    }

    #[test]
    fn bad_options_name_the_flag() {
        let e = measure(&JitterOptions {
            rate_hz: 0.0,
            duration_s: 1.0,
            priority: 0,
            cpu: None,
            load: false,
            mlockall: false,
        });
        assert!(
            matches!(
                e,
                Err(JitterError::Invalid {
                    key: "--rate-hz",
                    ..
                })
            ),
            "{e:?}"
        );
    }
}
