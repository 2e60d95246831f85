//! The run summary: the paper's Table 1 columns at the end of a run, and the run-wide maxima and
//! convergence figures, accumulated step by step without allocating.
//!
//! It takes plain numbers, not the controllers' or the plant's types: telemetry observes a run and
//! knows nothing of how it was computed.

use serde::{Deserialize, Serialize};

/// A planar pose as telemetry sees it: [x_m, y_m, heading_rad].
pub type PoseXyh = [f64; 3];

/// The distance of O from the target below which a run can count as converged (m).
pub const CONVERGED_RADIUS_M: f64 = 0.05;
/// The heading error of O within which a run can count as converged (rad).
pub const CONVERGED_HEADING_RAD: f64 = 0.1;
/// The largest distance of any axle from its slot within which a run can count as converged (m).
pub const CONVERGED_AXLE_OFFSET_M: f64 = 0.10;
/// Relative rounding allowed when an axle's |omega_r| is checked against kappa_max v_r (it is
/// made as kappa v, so kappa_max v can come out one ulp over).
const CURVATURE_ROUNDING: f64 = 1e-9;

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
    /// The largest reference speed of any axle (m/s).
    pub axle_v_max_mps: f64,
    /// The smallest reference speed of any axle (m/s).
    pub axle_v_min_mps: f64,
    /// The largest reference curvature |omega_r,i / v_r,i| of any axle (1/m).
    pub axle_kappa_max_per_m: f64,
    /// O's heading by ground truth minus the target's, wrapped (rad).
    pub heading_error_rad: f64,
    /// The largest distance of any axle (ground truth) from its slot in the straight train
    /// centred on the target (m).
    pub max_axle_offset_m: f64,
}

/// The Table 1 columns at the end of a run. Position errors are expressed in the target's frame
/// (x along the target heading): `odometry_*` and `actual_*` are O minus the target, `xo_d_*` is O
/// by odometry minus O of the references (the dynamic controllers' error relative to the
/// kinematic layer's reference).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
// A recording made before a field existed reads with its default.
#[serde(default)]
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
    /// O's heading by ground truth against the target's (rad).
    pub heading_error_rad: f64,
    /// The largest distance of any axle from its slot in the straight train centred on the
    /// target (m).
    pub max_axle_offset_m: f64,
}

/// The summary of a run: the object `simulate --json` prints (the runtime adds its counters).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct RunSummary {
    /// Table 1 at the end.
    #[serde(rename = "final")]
    pub final_errors: FinalErrors,
    /// At the end, by ground truth: O within 5 cm of the target, its heading within 0.1 rad,
    /// and every axle within 0.10 m of its slot.
    pub converged: bool,
    /// The time after which the actual error of O stayed below 5 cm to the end (s); none if it
    /// did not.
    pub time_to_5cm_s: Option<f64>,
    /// The time after which the whole criterion of `converged` held to the end (s).
    pub time_to_converge_s: Option<f64>,
    /// Largest commanded speed of O (m/s).
    pub max_speed_mps: f64,
    /// Largest commanded |curvature| of O (1/m).
    pub max_abs_curvature_per_m: f64,
    /// Largest reference speed of any axle (m/s).
    pub max_axle_speed_mps: f64,
    /// Smallest reference speed of any axle (m/s): below 0, an axle was asked to reverse.
    pub min_axle_speed_mps: f64,
    /// Largest reference |curvature| of any axle (1/m).
    pub max_axle_abs_curvature_per_m: f64,
    /// Steps whose command of O, or reference of any axle, left v in [0, v_max] or
    /// |kappa| <= kappa_max.
    pub bound_violations: u64,
    /// Of those, steps where an axle's reference left them (O's command may be within).
    pub axle_bound_violations: u64,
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
    converged_since_s: Option<f64>,
    summary: RunSummary,
}

/// Whether O (ground truth) is within [`CONVERGED_RADIUS_M`] of the target: a square root, not
/// `hypot` (no overflow at a robot's scale, and it runs every step).
fn inside(o: &StepObservation) -> bool {
    let (dx, dy) = (
        o.truth_centre[0] - o.target[0],
        o.truth_centre[1] - o.target[1],
    );
    (dx * dx + dy * dy).sqrt() < CONVERGED_RADIUS_M
}

/// The whole convergence criterion for one observation, given [`inside`] of it.
fn converged(o: &StepObservation, inside: bool) -> bool {
    inside
        && o.heading_error_rad.abs() <= CONVERGED_HEADING_RAD
        && o.max_axle_offset_m <= CONVERGED_AXLE_OFFSET_M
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
            converged_since_s: None,
            summary: RunSummary::default(),
        }
    }

    /// Records one plant step.
    pub fn observe(&mut self, o: &StepObservation) {
        let s = &mut self.summary;
        s.steps += 1;
        s.max_speed_mps = s.max_speed_mps.max(o.v_mps);
        s.max_abs_curvature_per_m = s.max_abs_curvature_per_m.max(o.kappa_per_m.abs());
        s.max_axle_speed_mps = s.max_axle_speed_mps.max(o.axle_v_max_mps);
        s.min_axle_speed_mps = if s.steps == 1 {
            o.axle_v_min_mps
        } else {
            s.min_axle_speed_mps.min(o.axle_v_min_mps)
        };
        s.max_axle_abs_curvature_per_m = s.max_axle_abs_curvature_per_m.max(o.axle_kappa_max_per_m);
        // Written so that NaN counts as a violation.
        let centre_within = o.v_mps >= 0.0
            && o.v_mps <= self.v_max_mps
            && o.kappa_per_m.abs() <= self.kappa_max_per_m;
        let axles_within = o.axle_v_min_mps >= 0.0
            && o.axle_v_max_mps <= self.v_max_mps
            && o.axle_kappa_max_per_m <= self.kappa_max_per_m * (1.0 + CURVATURE_ROUNDING);
        s.bound_violations += u64::from(!(centre_within && axles_within));
        s.axle_bound_violations += u64::from(!axles_within);
        let is_inside = inside(o);
        if converged(o, is_inside) {
            self.converged_since_s.get_or_insert(o.time_s);
        } else {
            self.converged_since_s = None;
        }
        if is_inside {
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
                heading_error_rad: o.heading_error_rad,
                max_axle_offset_m: o.max_axle_offset_m,
            };
            // The last observation's verdict, which `observe` kept.
            s.converged = self.converged_since_s.is_some();
            s.time_to_5cm_s = self.inside_since_s;
            s.time_to_converge_s = self.converged_since_s;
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
    fn converged_judges_heading_and_every_axle_too() {
        let at_target = obs(0.0, 0.99);
        for (o, expected) in [
            (at_target, true),
            (
                StepObservation {
                    heading_error_rad: 0.11,
                    ..at_target
                },
                false,
            ),
            (
                StepObservation {
                    heading_error_rad: -0.11,
                    ..at_target
                },
                false,
            ),
            (
                StepObservation {
                    max_axle_offset_m: 0.11,
                    ..at_target
                },
                false,
            ),
            (
                StepObservation {
                    max_axle_offset_m: f64::NAN,
                    ..at_target
                },
                false,
            ),
        ] {
            let mut b = SummaryBuilder::new(0.5, 3.0);
            b.observe(&o);
            let s = b.summary();
            assert_eq!(s.converged, expected, "{o:?}");
            assert_eq!(s.time_to_5cm_s, Some(0.0), "O alone is within 5 cm");
            assert_eq!(s.time_to_converge_s.is_some(), expected);
            assert_eq!(s.final_errors.heading_error_rad, o.heading_error_rad);
        }
    }

    #[test]
    fn an_axle_out_of_bounds_is_counted() {
        let o = obs(0.0, 0.0);
        let mut b = SummaryBuilder::new(0.5, 3.0);
        // An axle asked 1.04 m/s while O's command is within its bounds.
        b.observe(&StepObservation {
            axle_v_max_mps: 1.04,
            ..o
        });
        // An axle asked to back up.
        b.observe(&StepObservation {
            axle_v_min_mps: -0.01,
            ..o
        });
        // An axle's curvature over kappa_max, and one at it up to rounding.
        b.observe(&StepObservation {
            axle_kappa_max_per_m: 3.1,
            ..o
        });
        b.observe(&StepObservation {
            axle_kappa_max_per_m: 3.0000000000000004,
            ..o
        });
        let s = b.summary();
        assert_eq!((s.bound_violations, s.axle_bound_violations), (3, 3));
        assert_eq!(s.max_axle_speed_mps, 1.04);
        assert_eq!(s.max_axle_abs_curvature_per_m, 3.1);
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
