//! `cfmmr campaign`: a Monte Carlo campaign of closed-loop runs, each drawn from `[campaign]`
//! (the robot's mass, inertia, wheel radius and half track as the plant has them, the
//! disturbance bounds, the start pose and the Case), run on every core, and split into shards
//! that run on a cluster and merge back into the same report.
//!
//! - `draw`: what run i is, a deterministic function of the config, the campaign seed and i,
//!   written as `--set` overrides that `cfmmr simulate` re-runs alone, bit for bit.
//! - `shard`: which runs a shard holds, and the shard a scheduler (SLURM, Kubernetes) gave.
//! - `report`: the statistics, computed from the per-run records only.
//! - `result`: the result file of a shard and the merge of several.
//!
//! Every run's config is built the one way `cfmmr simulate CONFIG --set ...` builds it: the
//! resolved base config as TOML, its overrides applied, deserialized and validated. Every run of
//! the shard is built (and so checked) before any runs, so a range that makes some run's robot
//! invalid is refused up front, naming the first such run. Runs are handed out to worker threads
//! one at a time and each record is stored at its run's place, so nothing depends on the thread
//! count or on scheduling.

pub mod draw;
pub mod report;
pub mod result;
pub mod shard;

#[cfg(test)]
mod tests;

pub use draw::{RunDraw, model_overrides, run_seed};
pub use report::{CampaignReport, RunRecord, RunStats, WorstRun, nearest_rank, shell_quote};
pub use result::{CampaignIdentity, CampaignMergeError, CampaignResult, RESULT_FORMAT, merge};
pub use shard::{Shard, ShardError};

use super::{SimulationReport, simulate};
use crate::config::{Config, ConfigLoadError};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use thiserror::Error;

/// Why a campaign did not run.
#[derive(Debug, Error)]
pub enum CampaignRunError {
    /// The shard holds no run.
    #[error(
        "--shard {shard}: a campaign of {runs} runs has no run for shard {index} (N must be at most campaign.runs)",
        index = shard.index
    )]
    EmptyShard {
        /// The shard.
        shard: Shard,
        /// `campaign.runs`.
        runs: u32,
    },
    /// A run's drawn config was refused.
    #[error("campaign run {run} is refused: {source} (its draws: {})", overrides.join(" "))]
    Run {
        /// The run's index.
        run: u32,
        /// Its overrides.
        overrides: Vec<String>,
        /// Why its config was refused.
        source: ConfigLoadError,
    },
    /// The config could not be written as TOML (the base of every run).
    #[error("writing the config as TOML: {0}")]
    Toml(#[from] toml::ser::Error),
}

/// One run's config: `base_toml` (the resolved base) with `overrides` applied, validated; what
/// `cfmmr simulate CONFIG --set <the campaign's sets> --set <overrides>` loads.
fn run_config(base_toml: &str, run: u32, overrides: &[String]) -> Result<Config, ConfigLoadError> {
    Config::from_toml_str(base_toml, &format!("campaign run {run}"), overrides)
}

/// The record of run `run` from its report.
fn record(run: u32, overrides: Vec<String>, config: &Config, r: &SimulationReport) -> RunRecord {
    let f = &r.summary.final_errors;
    let axle_every = u64::from(config.rates.plant_hz / config.rates.axle_hz).max(1);
    let steps = r.summary.steps;
    RunRecord {
        run,
        case: r.case,
        converged: r.summary.converged,
        final_error_m: f.actual_x_m.hypot(f.actual_y_m),
        n_axles: r.n_axles,
        bound_violations: r.summary.bound_violations,
        axle_bound_violations: r.summary.axle_bound_violations,
        min_axle_speed_mps: r.summary.min_axle_speed_mps,
        frame_out_of_range_steps: r.counters.plant_frame_out_of_range_steps,
        saturated_axle_steps: r.counters.axle_torque_saturations,
        axle_steps: steps.div_ceil(axle_every) * r.n_axles as u64,
        plant_steps: steps,
        overrides,
    }
}

/// Calls `work(i)` for every i in 0..n on `threads` threads, handing indices out one at a
/// time, and returns the results in index order; or the error of the lowest failing index.
/// Once an index fails no higher one is started, and every lower one was started before it,
/// so which error comes back does not depend on scheduling.
fn in_parallel<T: Send, E: Send>(
    n: usize,
    threads: usize,
    work: impl Fn(usize) -> Result<T, E> + Sync,
) -> Result<Vec<T>, E> {
    let slots: Mutex<Vec<Option<T>>> = Mutex::new((0..n).map(|_| None).collect());
    let failed: Mutex<Option<(usize, E)>> = Mutex::new(None);
    let lowest_failed = AtomicUsize::new(usize::MAX);
    let next = AtomicUsize::new(0);
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= n || i > lowest_failed.load(Ordering::Relaxed) {
                        break;
                    }
                    match work(i) {
                        Ok(t) => {
                            if let Ok(mut all) = slots.lock()
                                && let Some(slot) = all.get_mut(i)
                            {
                                *slot = Some(t);
                            }
                        }
                        Err(e) => {
                            lowest_failed.fetch_min(i, Ordering::Relaxed);
                            if let Ok(mut f) = failed.lock()
                                && f.as_ref().is_none_or(|(j, _)| i < *j)
                            {
                                *f = Some((i, e));
                            }
                        }
                    }
                }
            });
        }
    });
    if let Some((_, e)) = failed.into_inner().ok().flatten() {
        return Err(e);
    }
    // Without an error every slot was filled (a worker that panicked took the scope down).
    Ok(slots
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .flatten()
        .collect())
}

/// Runs `shard` of the campaign of `config` (loaded from `path` with `sets`, as the reproduce
/// lines will say), calling `progress(done, total)` after each run.
pub fn run_campaign(
    config: &Config,
    path: &str,
    sets: &[String],
    shard: Shard,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CampaignResult, CampaignRunError> {
    let began = Instant::now();
    let c = &config.campaign;
    if shard.count > c.runs {
        return Err(CampaignRunError::EmptyShard {
            shard,
            runs: c.runs,
        });
    }
    let identity = CampaignIdentity::of(config, path, sets)?;
    let base_toml = config.to_toml()?;
    let runs: Vec<u32> = shard.runs(c.runs).collect();
    let threads = match c.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n as usize,
    }
    .min(runs.len().max(1));
    let overrides_of = |i: usize| {
        let run = runs.get(i).copied().unwrap_or(0);
        (run, RunDraw::new(config, run).overrides(config))
    };
    let refused = |run, overrides, source| CampaignRunError::Run {
        run,
        overrides,
        source,
    };
    // Every run's config first: a draw the robot cannot take is refused before any run.
    in_parallel(runs.len(), threads, |i| {
        let (run, sets) = overrides_of(i);
        run_config(&base_toml, run, &sets)
            .map(|_| ())
            .map_err(|e| refused(run, sets, e))
    })?;
    let done = AtomicUsize::new(0);
    let records = in_parallel(runs.len(), threads, |i| {
        let (run, sets) = overrides_of(i);
        let cfg = run_config(&base_toml, run, &sets).map_err(|e| refused(run, sets.clone(), e))?;
        let report = simulate(&cfg).map_err(|e| refused(run, sets.clone(), e))?;
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, runs.len());
        Ok::<_, CampaignRunError>(record(run, sets, &cfg, &report))
    })?;
    Ok(CampaignResult {
        format: RESULT_FORMAT.to_owned(),
        campaign: identity,
        shard,
        merged_files: 0,
        threads,
        wall_time_s: began.elapsed().as_secs_f64(),
        records,
    })
}
