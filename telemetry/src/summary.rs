//! The run summary: the paper's Table 1 columns at the end of a run, and the run-wide maxima and
//! convergence figures, accumulated step by step without allocating.
//!
//! It takes plain numbers, not the controllers' or the plant's types: telemetry observes a run and
//! knows nothing of how it was computed.

use serde::{Deserialize, Serialize};

/// A planar pose as telemetry sees it: [x_m, y_m, heading_rad].
pub type PoseXyh = [f64; 3];

/// The distance below which a run counts as converged (m).
pub const CONVERGED_RADIUS_M: f64 = 0.05;

/// One step's observations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepObservation {
    /// Simulated time at the start of the step (s).
    pub time_s: f64,
    /// Commanded speed of O (m/s).
    pub v_mps: f64,
    /// Commanded curvature of O (1/m).
    pub kappa_per_m: f64,
    /// The kinematic controller's own errors (e, theta, alpha).
    pub kinematic_error: [f64; 3],
    /// O by ground truth.
    pub truth_centre: PoseXyh,
    /// O by odometry.
    pub odometry_centre: PoseXyh,
    /// O of the axles' references (18).
    pub reference_centre: PoseXyh,
    /// The target (frame R).
    pub target: PoseXyh,
}

/// The Table 1 columns at the end of a run. Position errors are expressed in the target's frame
/// (x along the target heading): `odometry_*` and `actual_*` are O minus the target, `xo_d_*` is O
/// by odometry minus O of the references (the dynamic controllers' error relative to the
/// kinematic layer's reference).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct FinalErrors {
    /// e of (6) (m).
    pub e_m: f64,
    /// theta of (6) (rad).
    pub theta_rad: f64,
    /// alpha of (6) (rad).
    pub alpha_rad: f64,
    /// X_o-d (m).
    pub xo_d_m: f64,
    /// Y_o-d (m).
    pub yo_d_m: f64,
    /// X_O by odometry (m).
    pub odometry_x_m: f64,
    /// Y_O by odometry (m).
    pub odometry_y_m: f64,
    /// X_A by ground truth (m).
    pub actual_x_m: f64,
    /// Y_A by ground truth (m).
    pub actual_y_m: f64,
    /// DEV: distance between O by odometry and by ground truth (m).
    pub dev_m: f64,
}

/// The summary of a run: the object `simulate --json` prints (the runtime adds its counters).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RunSummary {
    /// Table 1 at the end.
    #[serde(rename = "final")]
    pub final_errors: FinalErrors,
    /// The actual (ground-truth) error of O is below 5 cm at the end.
    pub converged: bool,
    /// The time after which the actual error stayed below 5 cm to the end (s); none if it did not.
    pub time_to_5cm_s: Option<f64>,
    /// Largest commanded speed of O (m/s).
    pub max_speed_mps: f64,
    /// Largest commanded |curvature| of O (1/m).
    pub max_abs_curvature_per_m: f64,
    /// Steps whose command left v in [0, v_max] or |kappa| <= kappa_max.
    pub bound_violations: u64,
    /// Plant steps run.
    pub steps: u64,
}

/// Accumulates a [`RunSummary`] step by step.
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    v_max_mps: f64,
    kappa_max_per_m: f64,
    last: Option<StepObservation>,
    inside_since_s: Option<f64>,
    summary: RunSummary,
}

fn in_frame(p: PoseXyh, frame: PoseXyh) -> (f64, f64) {
    let (s, c) = frame[2].sin_cos();
    let (dx, dy) = (p[0] - frame[0], p[1] - frame[1]);
    (c * dx + s * dy, -s * dx + c * dy)
}

impl SummaryBuilder {
    /// A builder that checks commands against the given bounds.
    pub fn new(v_max_mps: f64, kappa_max_per_m: f64) -> Self {
        Self {
            v_max_mps,
            kappa_max_per_m,
            last: None,
            inside_since_s: None,
            summary: RunSummary::default(),
        }
    }

    /// Records one plant step.
    pub fn observe(&mut self, o: &StepObservation) {
        let s = &mut self.summary;
        s.steps += 1;
        s.max_speed_mps = s.max_speed_mps.max(o.v_mps);
        s.max_abs_curvature_per_m = s.max_abs_curvature_per_m.max(o.kappa_per_m.abs());
        // Written so that NaN counts as a violation.
        let within = o.v_mps >= 0.0
            && o.v_mps <= self.v_max_mps
            && o.kappa_per_m.abs() <= self.kappa_max_per_m;
        s.bound_violations += u64::from(!within);
        let actual = (o.truth_centre[0] - o.target[0]).hypot(o.truth_centre[1] - o.target[1]);
        if actual < CONVERGED_RADIUS_M {
            self.inside_since_s.get_or_insert(o.time_s);
        } else {
            self.inside_since_s = None;
        }
        self.last = Some(*o);
    }

    /// The summary so far, with Table 1 taken at the last observed step.
    pub fn summary(&self) -> RunSummary {
        let mut s = self.summary.clone();
        if let Some(o) = &self.last {
            let (odometry_x_m, odometry_y_m) = in_frame(o.odometry_centre, o.target);
            let (actual_x_m, actual_y_m) = in_frame(o.truth_centre, o.target);
            let (rx, ry) = in_frame(o.reference_centre, o.target);
            s.final_errors = FinalErrors {
                e_m: o.kinematic_error[0],
                theta_rad: o.kinematic_error[1],
                alpha_rad: o.kinematic_error[2],
                xo_d_m: odometry_x_m - rx,
                yo_d_m: odometry_y_m - ry,
                odometry_x_m,
                odometry_y_m,
                actual_x_m,
                actual_y_m,
                dev_m: (o.odometry_centre[0] - o.truth_centre[0])
                    .hypot(o.odometry_centre[1] - o.truth_centre[1]),
            };
            s.converged = actual_x_m.hypot(actual_y_m) < CONVERGED_RADIUS_M;
            s.time_to_5cm_s = self.inside_since_s;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t: f64, truth_x: f64) -> StepObservation {
        StepObservation {
            time_s: t,
            v_mps: 0.1,
            kappa_per_m: -2.0,
            truth_centre: [truth_x, 0.0, 0.0],
            odometry_centre: [truth_x + 0.01, 0.0, 0.0],
            reference_centre: [truth_x, 0.02, 0.0],
            target: [1.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn time_to_5cm_is_when_the_error_stayed_below() {
        let mut b = SummaryBuilder::new(0.5, 3.0);
        b.observe(&obs(0.0, 0.0));
        b.observe(&obs(1.0, 0.97));
        b.observe(&obs(2.0, 0.9));
        b.observe(&obs(3.0, 0.98));
        b.observe(&obs(4.0, 0.99));
        let s = b.summary();
        assert_eq!(s.time_to_5cm_s, Some(3.0));
        assert!(s.converged);
        assert_eq!(s.steps, 5);
        assert!((s.final_errors.actual_x_m + 0.01).abs() < 1e-12);
        assert!((s.final_errors.dev_m - 0.01).abs() < 1e-12);
        assert!(
            (s.final_errors.xo_d_m - 0.01).abs() < 1e-12
                && (s.final_errors.yo_d_m + 0.02).abs() < 1e-12
        );
        assert_eq!((s.max_abs_curvature_per_m, s.bound_violations), (2.0, 0));
    }

    #[test]
    fn a_command_out_of_bounds_is_counted() {
        let mut b = SummaryBuilder::new(0.5, 3.0);
        b.observe(&StepObservation {
            v_mps: 0.6,
            ..obs(0.0, 0.0)
        });
        b.observe(&StepObservation {
            kappa_per_m: f64::NAN,
            ..obs(0.0, 0.0)
        });
        b.observe(&StepObservation {
            v_mps: -1e-9,
            ..obs(0.0, 0.0)
        });
        assert_eq!(b.summary().bound_violations, 3);
        assert!(!b.summary().converged);
        assert_eq!(b.summary().time_to_5cm_s, None);
    }
}
