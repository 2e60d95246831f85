//! `cfmmr replay --resimulate`: the recorded config re-run from its start with ideal timing (the
//! deterministic in-process loop), and how far the recorded run ended from it.
//!
//! The ideal loop runs while the file is read ([`Resimulator`]): it steps to a plant step once
//! the recorded truth and kinematic streams have gone past it, so what it holds of the recording
//! is the few steps by which one stream leads the other.

use super::FileFacts;
use super::window::{Lookup, Stepped, WINDOW, Window};
use cfmmr_runtime::config::{Config, ConfigLoadError};
use cfmmr_runtime::step::{ClosedLoop, wrap_angle};
use cfmmr_runtime::wire::{KinematicStatus, TruthSample};
use serde::Serialize;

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

/// A value recorded at a plant step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct At<T: Copy>(u64, T);

impl<T: Copy> Stepped for At<T> {
    fn at(&self) -> u64 {
        self.0
    }
}

/// The recorded config re-run with ideal timing while the file is read, step by step beside
/// the recorded run.
pub struct Resimulator {
    ideal: ClosedLoop,
    target: [f64; 2],
    planned: u64,
    /// The recorded centre point O, by step.
    truth: Window<At<[f64; 3]>>,
    /// The recorded tracking error e of (6), by step.
    errors: Window<At<f64>>,
    /// The newest recorded step of O, and O there.
    last: Option<At<[f64; 3]>>,
    /// The next step to judge.
    next: u64,
    compared: u64,
    max_path: f64,
    max_err: f64,
    ideal_final: [f64; 3],
}

impl Resimulator {
    /// The ideal loop of `config`, at its start.
    pub fn new(config: &Config) -> Result<Self, ConfigLoadError> {
        let target = config.target_pose();
        Ok(Self {
            ideal: ClosedLoop::new(config)?,
            target: [target.x_m, target.y_m],
            planned: config.steps_for(config.scenario.duration_s),
            truth: Window::default(),
            errors: Window::default(),
            last: None,
            next: 0,
            compared: 0,
            max_path: 0.0,
            max_err: 0.0,
            ideal_final: [0.0; 3],
        })
    }

    /// A recorded `truth` sample.
    pub fn truth(&mut self, t: &TruthSample) {
        let v = At(t.step, t.centre);
        self.truth.push(v);
        if self.last.is_none_or(|l| t.step >= l.0) {
            self.last = Some(v);
        }
        self.advance(false);
    }

    /// A recorded `kinematic` status.
    pub fn status(&mut self, s: &KinematicStatus) {
        self.errors.push(At(s.step, s.err[0]));
        self.advance(false);
    }

    /// Judges the steps both streams have gone past (at the end, every step to the last
    /// recorded one). At step k the ideal loop first takes step k - 1, whose tracking error is
    /// compared, then its centre point is compared with the recorded one of step k.
    fn advance(&mut self, end: bool) {
        let last = match self.last {
            Some(At(k, _)) => k,
            // Without a recorded step, the ideal run is judged at its start.
            None if end => 0,
            None => return,
        };
        while self.next <= last {
            let k = self.next;
            let now = end || self.truth.len().max(self.errors.len()) >= WINDOW / 2;
            let truth = self.truth.lookup(k, now);
            let error = match k {
                0 => Lookup::Missing,
                _ => self.errors.lookup(k - 1, now),
            };
            if matches!(truth, Lookup::Pending) || matches!(error, Lookup::Pending) {
                return;
            }
            if k > 0 {
                self.ideal.step();
                if let (Lookup::Found(At(_, e)), Some(s)) = (error, self.ideal.status())
                    && s.step == k - 1
                {
                    self.max_err = self.max_err.max((e - s.err[0]).abs());
                }
            }
            let centre = self.ideal.plant().truth_centre();
            self.ideal_final = [centre.x_m, centre.y_m, centre.heading_rad];
            if let Lookup::Found(At(_, r)) = truth {
                self.compared += 1;
                self.max_path = self
                    .max_path
                    .max((r[0] - centre.x_m).hypot(r[1] - centre.y_m));
            }
            self.next = k + 1;
            self.truth.forget_before(self.next);
            self.errors.forget_before(k);
        }
    }

    /// The comparison, once the file has been read.
    pub fn finish(mut self, facts: &FileFacts) -> ResimulateReport {
        self.truth.end();
        self.errors.end();
        self.advance(true);
        let (last, recorded_final) = self.last.map_or((0, [0.0; 3]), |At(k, c)| (k, c));
        let ideal_final = self.ideal_final;
        let error_to_target = |p: [f64; 3]| (p[0] - self.target[0]).hypot(p[1] - self.target[1]);
        let (re, ie) = (
            error_to_target(recorded_final),
            error_to_target(ideal_final),
        );
        let (compared, planned) = (self.compared, self.planned);
        ResimulateReport {
            file: facts.path.clone(),
            mode: facts.mode.clone(),
            steps: last + 1,
            planned_steps: planned,
            partial: (facts.damage.is_some() || compared < planned)
                .then(|| format!("{compared} of {planned} steps compared")),
            damage: facts.damage.clone(),
            gaps: facts.gaps.clone(),
            recorded_final,
            ideal_final,
            final_position_difference_m: (recorded_final[0] - ideal_final[0])
                .hypot(recorded_final[1] - ideal_final[1]),
            final_heading_difference_rad: wrap_angle(recorded_final[2] - ideal_final[2]),
            max_path_difference_m: self.max_path,
            max_tracking_error_difference_m: self.max_err,
            recorded_final_error_m: re,
            ideal_final_error_m: ie,
            recorded_converged: re < 0.05,
            ideal_converged: ie < 0.05,
            outcome_changed: (re < 0.05) != (ie < 0.05),
        }
    }
}
