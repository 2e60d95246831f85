//! `cfmmr jitter`: the wake-up latency of a fixed-rate loop, measured the way cyclictest does
//! (mlockall, an absolute CLOCK_MONOTONIC timer, one sample per period into a histogram), so a
//! user can qualify a machine before trusting it with a real-time run.
//!
//! Latency is (actual wake time - intended wake time). The intended times advance by one period
//! per cycle; after a wake-up so late that later deadlines have passed too, the next intended
//! time is the first one still ahead, as in cyclictest (its `while (tsgreater(&now, &next))`):
//! one stall is one late sample, and the periods it swallowed are counted in `skipped`, not
//! measured again as a train of late wake-ups (9, 8, 7, ... ms after one 9 ms stall, which made
//! this probe's tail several times cyclictest's on the same host). A cycle that wakes more than
//! a period late is counted in `over_period`.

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
    /// Periods whose deadline had passed by the time a late cycle woke: skipped, not measured.
    pub skipped: u64,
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

/// The probe loop: sleeps to absolute deadlines on the grid `first_ns + k * period_ns` and calls
/// `on_cycle(cycle, intended_ns, woke_ns)` (cycles from 1) after each wake-up, for `cycles`
/// cycles or until `stop`. The next deadline is the first of the grid after the wake-up (as in
/// cyclictest): the deadlines a late wake-up passed are skipped; returns how many.
pub fn probe(
    period_ns: u64,
    first_ns: u64,
    cycles: Option<u64>,
    stop: &AtomicBool,
    mut on_cycle: impl FnMut(u64, u64, u64),
) -> u64 {
    let mut next = first_ns;
    let (mut cycle, mut skipped) = (0, 0);
    while cycles.is_none_or(|n| cycle < n) && !stop.load(Ordering::Relaxed) {
        rt::sleep_until_ns(next);
        let woke = rt::now_ns();
        cycle += 1;
        on_cycle(cycle, next, woke);
        next += period_ns;
        if woke > next {
            let passed = (woke - next).div_ceil(period_ns.max(1));
            skipped += passed;
            next += passed * period_ns;
        }
    }
    skipped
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
    let skipped = probe(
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
        skipped,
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
    fn a_late_wake_up_skips_the_deadlines_it_passed() {
        // The second cycle stalls 3.5 periods past its deadline, so the third wakes at least 2.5
        // periods late: the deadlines it passed (2, or more on a loaded machine) are skipped, and
        // every cycle intends a deadline of the grid, each the first after the last wake-up.
        let period = 10_000_000;
        let first = rt::now_ns() + period;
        let mut intended = Vec::new();
        let skipped = probe(
            period,
            first,
            Some(4),
            &AtomicBool::new(false),
            |c, i, _| {
                intended.push((i - first) / period);
                assert_eq!((i - first) % period, 0, "off the grid");
                if c == 2 {
                    rt::sleep_until_ns(i + 3 * period + period / 2);
                }
            },
        );
        assert!(skipped >= 2, "{skipped}: {intended:?}");
        assert!(intended.windows(2).all(|w| w[0] < w[1]), "{intended:?}");
        // Four cycles measured, and the skipped periods fill the grid between them.
        assert_eq!(intended.last().copied(), Some(3 + skipped), "{intended:?}");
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
