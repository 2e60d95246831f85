//! The statistics of a campaign, computed from its per-run records alone: a run and a merge of
//! its shards go through the same function on the same records, so they agree exactly.
//!
//! **Percentiles** are nearest-rank: of n errors sorted ascending, percentile p is the one at
//! rank ceil(p n / 100) (1-based), always a value some run had; `max` is the last.
//! **Worst runs** are the five largest final errors, ties broken by the lower run index.

use super::Shard;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// How many of the worst runs a report lists.
pub const WORST_RUNS: usize = 5;

/// What one run of a campaign gave: a result file holds one per run, and every statistic is
/// computed from these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    /// The run's index in the campaign, 0 to runs - 1.
    pub run: u32,
    /// Its interaction case, 1 to 3.
    pub case: u8,
    /// The run summary's `converged` (O, its heading and every axle).
    pub converged: bool,
    /// |actual_x_m, actual_y_m| of the run's `final` (m).
    pub final_error_m: f64,
    /// The run's number of axles.
    pub n_axles: usize,
    /// The run summary's `bound_violations`.
    pub bound_violations: u64,
    /// Of those, the steps where an axle's reference left its bounds.
    pub axle_bound_violations: u64,
    /// The smallest reference speed of any axle (m/s): below 0, an axle was asked to reverse.
    pub min_axle_speed_mps: f64,
    /// Plant steps with a frame outside its model's range (`plant_frame_out_of_range_steps`).
    pub frame_out_of_range_steps: u64,
    /// Axle controller steps whose torque saturated (`counters.axle_torque_saturations`).
    pub saturated_axle_steps: u64,
    /// Axle controller steps, all axles: one per axle every plant_hz / axle_hz plant steps
    /// (plant steps times axles at the scout's rates).
    pub axle_steps: u64,
    /// Plant steps run.
    pub plant_steps: u64,
    /// The run as `--set KEY=VALUE` overrides of the campaign's config.
    pub overrides: Vec<String>,
}

/// Nearest-rank percentiles of the final errors (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorPercentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// The nearest-rank percentile `p` (percent, 1-100) of `sorted` (ascending): the value at rank
/// ceil(p n / 100), 1-based. `NaN` for no value.
pub fn nearest_rank(sorted: &[f64], p: usize) -> f64 {
    let rank = (p * sorted.len()).div_ceil(100).max(1);
    sorted.get(rank - 1).copied().unwrap_or(f64::NAN)
}

impl ErrorPercentiles {
    /// The percentiles of `errors` (any order).
    pub fn of(errors: &mut [f64]) -> Self {
        errors.sort_by(f64::total_cmp);
        Self {
            p50: nearest_rank(errors, 50),
            p90: nearest_rank(errors, 90),
            p99: nearest_rank(errors, 99),
            max: nearest_rank(errors, 100),
        }
    }
}

/// The statistics of a set of runs (the whole campaign, or one Case of it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunStats {
    /// Runs.
    pub runs: usize,
    /// Share that converged.
    pub converged_share: f64,
    /// Percentiles of the final error |actual_x_m, actual_y_m| (m).
    pub final_error_m: ErrorPercentiles,
    /// Steps that broke a bound, summed over the runs.
    pub bound_violations: u64,
    /// Of those, steps where an axle's reference left its bounds, summed over the runs.
    pub axle_bound_violations: u64,
    /// Runs with any step out of bounds.
    pub runs_with_bound_violations: usize,
    /// The largest share of one run's plant steps out of bounds.
    pub worst_bound_violation_share: f64,
    /// The smallest reference speed of any axle in any run (m/s; below 0: asked to reverse).
    pub min_axle_speed_mps: f64,
    /// Runs where an axle was asked to reverse.
    pub runs_with_reversing_axle: usize,
    /// Axle steps with a saturated torque over all axle steps.
    pub saturated_share: f64,
    /// The largest share of one run's axle steps with a saturated torque.
    pub worst_saturated_share: f64,
    /// Runs whose frame left its model's range at any step.
    pub runs_with_frame_out_of_range: usize,
    /// Plant steps, summed over the runs.
    pub plant_steps: u64,
}

impl RunStats {
    /// The statistics of `records`.
    pub fn of<'a>(records: impl Iterator<Item = &'a RunRecord> + Clone) -> Self {
        let runs = records.clone().count();
        let converged = records.clone().filter(|r| r.converged).count();
        let mut errors: Vec<f64> = records.clone().map(|r| r.final_error_m).collect();
        let saturated: u64 = records.clone().map(|r| r.saturated_axle_steps).sum();
        let axle_steps: u64 = records.clone().map(|r| r.axle_steps).sum();
        let share = |part: u64, whole: u64| part as f64 / whole.max(1) as f64;
        let worst = |f: &dyn Fn(&RunRecord) -> f64| records.clone().map(f).fold(0.0, f64::max);
        let count = |f: &dyn Fn(&RunRecord) -> bool| records.clone().filter(|r| f(r)).count();
        Self {
            runs,
            converged_share: converged as f64 / runs.max(1) as f64,
            final_error_m: ErrorPercentiles::of(&mut errors),
            bound_violations: records.clone().map(|r| r.bound_violations).sum(),
            axle_bound_violations: records.clone().map(|r| r.axle_bound_violations).sum(),
            runs_with_bound_violations: count(&|r| r.bound_violations > 0),
            worst_bound_violation_share: worst(&|r| share(r.bound_violations, r.plant_steps)),
            min_axle_speed_mps: records
                .clone()
                .map(|r| r.min_axle_speed_mps)
                .fold(f64::INFINITY, f64::min)
                .min(0.0),
            runs_with_reversing_axle: count(&|r| r.min_axle_speed_mps < 0.0),
            saturated_share: share(saturated, axle_steps),
            worst_saturated_share: worst(&|r| share(r.saturated_axle_steps, r.axle_steps)),
            runs_with_frame_out_of_range: count(&|r| r.frame_out_of_range_steps > 0),
            plant_steps: records.map(|r| r.plant_steps).sum(),
        }
    }
}

/// One of the worst runs, with the command line that re-runs it alone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorstRun {
    /// The run's index.
    pub run: u32,
    /// Its final error (m).
    pub error_m: f64,
    /// Its case.
    pub case: u8,
    /// Whether it converged.
    pub converged: bool,
    /// `cfmmr simulate CONFIG --set ...`: the run alone, with the same result.
    pub reproduce: String,
}

/// The report of a campaign (or of one shard of it): what `cfmmr campaign --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CampaignReport {
    /// The statistics over every run.
    #[serde(flatten)]
    pub all: RunStats,
    /// The same per Case, keyed by case number (only Cases that ran).
    pub per_case: BTreeMap<u8, RunStats>,
    /// The same per train length, keyed by its number of axles (only lengths that ran).
    pub per_n_axles: BTreeMap<usize, RunStats>,
    /// The [`WORST_RUNS`] largest final errors, worst first.
    pub worst: Vec<WorstRun>,
    /// `campaign.seed`.
    pub seed: u64,
    /// The config path as given.
    pub config: String,
    /// The hash of the resolved config (`CampaignIdentity::config_hash`).
    pub config_hash: String,
    /// The shard run (0/1: the whole campaign, a merge included).
    pub shard: Shard,
    /// Result files merged into this report (0: it was run here).
    pub merged_files: usize,
    /// Wall-clock time (s); of a merge, the longest shard's.
    pub wall_time_s: f64,
    /// Runs per second of wall-clock time.
    pub runs_per_s: f64,
    /// Plant steps per second of wall-clock time, all threads.
    pub plant_steps_per_s: f64,
    /// Worker threads; of a merge, the shards' sum.
    pub threads: usize,
}

/// `s` as one shell word: as it is when it holds only characters no shell treats specially,
/// else in single quotes (a single quote inside written '\'').
pub fn shell_quote(s: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "_-./=:,+@%".contains(c);
    if !s.is_empty() && s.chars().all(plain) {
        s.to_owned()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// `cfmmr simulate CONFIG --set S...`, every word shell-quoted where needed.
pub fn reproduce_line(config: &str, sets: &[String]) -> String {
    let mut line = format!("cfmmr simulate {}", shell_quote(config));
    for s in sets {
        line.push_str(" --set ");
        line.push_str(&shell_quote(s));
    }
    line
}

/// The worst runs of `records`, worst first; `reproduce` gives each one's command line.
pub fn worst_runs(
    records: &[RunRecord],
    reproduce: impl Fn(&RunRecord) -> String,
) -> Vec<WorstRun> {
    let mut order: Vec<&RunRecord> = records.iter().collect();
    order.sort_by(|a, b| {
        b.final_error_m
            .total_cmp(&a.final_error_m)
            .then(a.run.cmp(&b.run))
    });
    order
        .into_iter()
        .take(WORST_RUNS)
        .map(|r| WorstRun {
            run: r.run,
            error_m: r.final_error_m,
            case: r.case,
            converged: r.converged,
            reproduce: reproduce(r),
        })
        .collect()
}

/// The statistics per train length of `records`.
pub fn per_n_axles(records: &[RunRecord]) -> BTreeMap<usize, RunStats> {
    let mut lengths: Vec<usize> = records.iter().map(|r| r.n_axles).collect();
    lengths.sort_unstable();
    lengths.dedup();
    lengths
        .into_iter()
        .map(|n| {
            (
                n,
                RunStats::of(records.iter().filter(move |r| r.n_axles == n)),
            )
        })
        .collect()
}

/// The statistics per Case of `records`.
pub fn per_case(records: &[RunRecord]) -> BTreeMap<u8, RunStats> {
    let mut cases: Vec<u8> = records.iter().map(|r| r.case).collect();
    cases.sort_unstable();
    cases.dedup();
    cases
        .into_iter()
        .map(|c| (c, RunStats::of(records.iter().filter(move |r| r.case == c))))
        .collect()
}
