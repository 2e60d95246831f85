//! `cfmmr replay --resimulate`: the recorded config re-run from its start with ideal timing (the
//! deterministic in-process loop), and how far the recorded run ended from it.

use super::RecordedRun;
use cfmmr_runtime::config::ConfigLoadError;
use cfmmr_runtime::step::{ClosedLoop, wrap_angle};
use serde::Serialize;
use std::collections::HashMap;

/// What `replay --resimulate` found: the recorded run against the same config run with ideal
/// timing (the deterministic in-process loop).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ResimulateReport {
    /// The file.
    pub file: String,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// Plant steps compared (the recorded run's, up to its end).
    pub steps: u64,
    /// Plant steps the recorded config plans.
    pub planned_steps: u64,
    /// When fewer steps than planned were compared, or the file is damaged: `N of M steps
    /// compared`. `None` for a whole run.
    pub partial: Option<String>,
    /// What was wrong with the file, as the other readers say it.
    pub damage: Option<String>,
    /// Each stretch of the file that could not be read.
    pub gaps: Vec<cfmmr_telemetry::read::LogGap>,
    /// The centre point O at the end, recorded [x_m, y_m, heading_rad].
    pub recorded_final: [f64; 3],
    /// The same with ideal timing.
    pub ideal_final: [f64; 3],
    /// Distance between the two final positions of O (m).
    pub final_position_difference_m: f64,
    /// Their final heading difference (rad, wrapped).
    pub final_heading_difference_rad: f64,
    /// Largest distance between the two paths of O at the same step (m).
    pub max_path_difference_m: f64,
    /// Largest difference of the tracking error e of (6) at the same step (m).
    pub max_tracking_error_difference_m: f64,
    /// Actual final error to the target, recorded and ideal (m).
    pub recorded_final_error_m: f64,
    /// See `recorded_final_error_m`.
    pub ideal_final_error_m: f64,
    /// Whether each converged (actual error under 5 cm at the end).
    pub recorded_converged: bool,
    /// See `recorded_converged`.
    pub ideal_converged: bool,
    /// Did the timing change the outcome (convergence differs)?
    pub outcome_changed: bool,
}

/// Re-runs the recorded config from its start with ideal timing and compares trajectories.
pub fn resimulate(run: &RecordedRun) -> Result<ResimulateReport, ConfigLoadError> {
    let c = &run.config;
    let mut ideal = ClosedLoop::new(c)?;
    let target = c.target_pose();
    let truth: HashMap<u64, [f64; 3]> = run.truth.iter().map(|t| (t.step, t.centre)).collect();
    let errors: HashMap<u64, f64> = run.kinematic.iter().map(|s| (s.step, s.err[0])).collect();
    let last = run.truth.iter().map(|t| t.step).max().unwrap_or(0);
    let planned = c.steps_for(c.scenario.duration_s);
    let compared = truth.len() as u64;
    let (mut max_path, mut max_err) = (0.0f64, 0.0f64);
    let mut ideal_final = [0.0; 3];
    for k in 0..=last {
        let centre = ideal.plant().truth_centre();
        ideal_final = [centre.x_m, centre.y_m, centre.heading_rad];
        if let Some(r) = truth.get(&k) {
            max_path = max_path.max((r[0] - centre.x_m).hypot(r[1] - centre.y_m));
        }
        if k == last {
            break;
        }
        ideal.step();
        if let (Some(e), Some(s)) = (errors.get(&k), ideal.status())
            && s.step == k
        {
            max_err = max_err.max((e - s.err[0]).abs());
        }
    }
    let recorded_final = truth.get(&last).copied().unwrap_or_default();
    let error_to_target = |p: [f64; 3]| (p[0] - target.x_m).hypot(p[1] - target.y_m);
    let (re, ie) = (
        error_to_target(recorded_final),
        error_to_target(ideal_final),
    );
    let wrap = wrap_angle;
    Ok(ResimulateReport {
        file: run.path.clone(),
        mode: run.mode.clone(),
        steps: last + 1,
        planned_steps: planned,
        partial: (run.damage.is_some() || compared < planned)
            .then(|| format!("{compared} of {planned} steps compared")),
        damage: run.damage.clone(),
        gaps: run.gaps.clone(),
        recorded_final,
        ideal_final,
        final_position_difference_m: (recorded_final[0] - ideal_final[0])
            .hypot(recorded_final[1] - ideal_final[1]),
        final_heading_difference_rad: wrap(recorded_final[2] - ideal_final[2]),
        max_path_difference_m: max_path,
        max_tracking_error_difference_m: max_err,
        recorded_final_error_m: re,
        ideal_final_error_m: ie,
        recorded_converged: re < 0.05,
        ideal_converged: ie < 0.05,
        outcome_changed: (re < 0.05) != (ie < 0.05),
    })
}
