//! `cfmmr scan`: the closed loop from a grid of start poses around the target (distances x bearings
//! x headings), on every core, reporting the share that converge, the share that stall, and every
//! step that broke a bound.
//!
//! Poses are handed out to worker threads one at a time; each result is stored at its pose's index,
//! so the report does not depend on the thread count or on scheduling.

use super::ClosedLoop;
use crate::config::{Config, ConfigLoadError};
use cfmmr_controllers::Pose;
use serde::Serialize;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Below this commanded speed at the end, a run that did not converge counts as stalled (m/s).
pub const STALL_SPEED_MPS: f64 = 0.01;

/// One pose that did not converge.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScanFailure {
    /// Start pose of O [x_m, y_m, heading_rad].
    pub start: [f64; 3],
    /// Actual distance of O from the target at the end (m).
    pub final_error_m: f64,
    /// Commanded speed at the end (m/s).
    pub final_speed_mps: f64,
    /// Manoeuvres the supervisor ran.
    pub manoeuvres: u64,
}

/// The result of a scan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScanReport {
    /// Start poses run.
    pub poses: usize,
    /// Share that converged (the run summary's `converged`: O, its heading and every axle).
    pub converged_share: f64,
    /// Share that did not converge and ended with v below 0.01 m/s.
    pub stalled_share: f64,
    /// Steps, over all poses, whose command of O or reference of any axle broke v in
    /// [0, v_max] or |kappa| <= kappa_max.
    pub bound_violations: u64,
    /// Of those, steps where an axle's reference broke them.
    pub axle_bound_violations: u64,
    /// Manoeuvres over all poses.
    pub manoeuvres: u64,
    /// Poses that needed at least one manoeuvre.
    pub poses_with_manoeuvres: usize,
    /// Largest commanded speed over all poses (m/s).
    pub max_speed_mps: f64,
    /// Largest commanded |curvature| over all poses (1/m).
    pub max_abs_curvature_per_m: f64,
    /// Simulated seconds per pose.
    pub duration_s: f64,
    /// The supervisor was on.
    pub supervisor: bool,
    /// Worker threads used.
    pub threads: usize,
    /// Wall-clock time of the scan (s).
    pub wall_time_s: f64,
    /// Every pose that did not converge.
    pub failures: Vec<ScanFailure>,
}

#[derive(Debug, Clone, Copy, Default)]
struct PoseResult {
    converged: bool,
    final_error_m: f64,
    final_speed_mps: f64,
    violations: u64,
    axle_violations: u64,
    manoeuvres: u64,
    max_speed_mps: f64,
    max_abs_curvature_per_m: f64,
}

/// The start poses of the grid of `config.scan`, around `config.scenario.target`; bearings are
/// measured from the target's heading.
pub fn start_poses(config: &Config) -> Vec<Pose> {
    let s = &config.scan;
    let target = config.target_pose();
    let [lo, hi] = s.distance_range_m;
    let mut poses = Vec::with_capacity((s.distances * s.bearings * s.headings) as usize);
    for i in 0..s.distances {
        let d = if s.distances > 1 {
            lo + (hi - lo) * f64::from(i) / f64::from(s.distances - 1)
        } else {
            lo
        };
        for j in 0..s.bearings {
            let b =
                target.heading_rad + std::f64::consts::TAU * f64::from(j) / f64::from(s.bearings);
            for h in 0..s.headings {
                let heading = std::f64::consts::TAU * f64::from(h) / f64::from(s.headings)
                    - std::f64::consts::PI;
                poses.push(Pose::new(
                    target.x_m + d * b.cos(),
                    target.y_m + d * b.sin(),
                    heading,
                ));
            }
        }
    }
    poses
}

fn run_one(config: &Config, start: Pose, steps: u64) -> Result<PoseResult, ConfigLoadError> {
    let mut run = ClosedLoop::with_start(config, start)?;
    run.run(steps);
    let r = run.report();
    let f = r.summary.final_errors;
    Ok(PoseResult {
        converged: r.summary.converged,
        final_error_m: f.actual_x_m.hypot(f.actual_y_m),
        final_speed_mps: run.last_speed_mps(),
        violations: r.summary.bound_violations,
        axle_violations: r.summary.axle_bound_violations,
        manoeuvres: r.manoeuvres,
        max_speed_mps: r.summary.max_speed_mps,
        max_abs_curvature_per_m: r.summary.max_abs_curvature_per_m,
    })
}

/// Runs the scan of `config.scan`.
pub fn scan(config: &Config) -> Result<ScanReport, ConfigLoadError> {
    let began = Instant::now();
    let poses = start_poses(config);
    let steps = config.steps_for(config.scan.duration_s);
    let threads = match config.scan.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n as usize,
    }
    .min(poses.len().max(1));
    let results = Mutex::new(vec![PoseResult::default(); poses.len()]);
    let next = AtomicUsize::new(0);
    let first_error: Mutex<Option<ConfigLoadError>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&start) = poses.get(i) else { break };
                    match run_one(config, start, steps) {
                        Ok(r) => {
                            if let Ok(mut all) = results.lock() {
                                all[i] = r;
                            }
                        }
                        Err(e) => {
                            if let Ok(mut slot) = first_error.lock() {
                                slot.get_or_insert(e);
                            }
                            break;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().ok().flatten() {
        return Err(e);
    }
    let results = results.into_inner().unwrap_or_default();
    let n = results.len().max(1) as f64;
    let converged = results.iter().filter(|r| r.converged).count();
    let stalled = results
        .iter()
        .filter(|r| !r.converged && r.final_speed_mps < STALL_SPEED_MPS)
        .count();
    let failures = results
        .iter()
        .zip(&poses)
        .filter(|(r, _)| !r.converged)
        .map(|(r, p)| ScanFailure {
            start: [p.x_m, p.y_m, p.heading_rad],
            final_error_m: r.final_error_m,
            final_speed_mps: r.final_speed_mps,
            manoeuvres: r.manoeuvres,
        })
        .collect();
    Ok(ScanReport {
        poses: results.len(),
        converged_share: converged as f64 / n,
        stalled_share: stalled as f64 / n,
        bound_violations: results.iter().map(|r| r.violations).sum(),
        axle_bound_violations: results.iter().map(|r| r.axle_violations).sum(),
        manoeuvres: results.iter().map(|r| r.manoeuvres).sum(),
        poses_with_manoeuvres: results.iter().filter(|r| r.manoeuvres > 0).count(),
        max_speed_mps: results.iter().map(|r| r.max_speed_mps).fold(0.0, f64::max),
        max_abs_curvature_per_m: results
            .iter()
            .map(|r| r.max_abs_curvature_per_m)
            .fold(0.0, f64::max),
        duration_s: config.scan.duration_s,
        supervisor: config.kinematic.supervisor,
        threads,
        wall_time_s: began.elapsed().as_secs_f64(),
        failures,
    })
}
