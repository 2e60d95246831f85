//! The per-axle robust nonlinear damping controller of Sect. IV: reference integration (18),
//! tracking error (19)-(20), the kinematic velocity law (21) and the nonlinear damping torque
//! (23)-(31). One independent instance per axle is the distributed controller (31).
//!
//! Choices where the paper is ambiguous:
//! - R_phi of (19) is the rotation by the axle's measured heading phi_i (Kanayama's error
//!   coordinates, the reference [15] uses): e = [[cos phi, sin phi, 0], [-sin phi, cos phi, 0],
//!   [0, 0, 1]] (q_r - q), with e_phi wrapped to (-pi, pi].
//! - ||F_K,i|| in xi (28) is the frame load the axle's strain-gauge sensor reports; with
//!   `use_frame_load = false` the slot is 0 and the frame force is left to the disturbance term,
//!   as the paper allows at the end of Sect. IV.C.
//! - v_r_dot in xi (28) is a filtered derivative (first order, `reference_filter_s`), started at
//!   the first reference so the first step has no 1/dt spike: a raw finite difference inflates
//!   ||xi||^2 by orders of magnitude and saturates the torques.
//! - The sampled loop of (29) is stable only while K_1 ||xi||^2 dt / m < 2 and
//!   K_2 ||xi||^2 dt / J < 2. [`AxleController::new`] refuses gains for which even ||xi|| = 1 breaks
//!   half that bound, and the step clamps ||xi||^2 to half the bound (counted): the frame load
//!   inside xi raises the effective gain as the frame loads up.
//! - Wheel torques beyond the motor limit are scaled down together (the ratio of force to yaw
//!   moment is kept), and counted.

use crate::cascade::{AxleReference, flush_subnormal};
use crate::geometry::{NearAngle, Pose, wrap_angle};
use thiserror::Error;

/// Gains of one axle controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxleGains {
    /// k_X of (21) (1/s).
    pub k_x: f64,
    /// k_Y of (21) (1/m^2).
    pub k_y: f64,
    /// k_phi of (21) (1/m).
    pub k_phi: f64,
    /// Heading gain of our own, independent of the reference speed (1/s): (21)'s heading terms
    /// scale with v_r and vanish as the robot comes to rest, leaving an axle's heading error
    /// uncorrected. `k_phi_rest sin e_phi` adds `-k_phi_rest sin^2 e_phi / k_Y` to the
    /// derivative of (22), so the proof of Sect. IV holds; 0 is the paper's law.
    pub k_phi_rest: f64,
    /// K_1 of (29): force gain (N s/m).
    pub k1: f64,
    /// K_2 of (29): moment gain (N m s/rad).
    pub k2: f64,
    /// Time constant of the v_r_dot filter (s).
    pub reference_filter_s: f64,
    /// Put the measured frame load into xi (28).
    pub use_frame_load: bool,
}

impl Default for AxleGains {
    fn default() -> Self {
        Self {
            k_x: 5.0,
            k_y: 150.0,
            k_phi: 15.0,
            k_phi_rest: 0.5,
            k1: 40.0,
            k2: 2.5,
            reference_filter_s: 0.05,
            use_frame_load: true,
        }
    }
}

/// What the axle controller knows of its axle: nominal values of (4) and the motor limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxleModel {
    /// Nominal axle mass m (kg).
    pub mass_kg: f64,
    /// Nominal yaw inertia J (kg m^2).
    pub inertia_kgm2: f64,
    /// Wheel radius r_w (m).
    pub wheel_radius_m: f64,
    /// Half the axle length d (m).
    pub half_track_m: f64,
    /// Motor torque limit per wheel (N m).
    pub torque_max_nm: f64,
}

/// Gains the sampled loop cannot carry.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AxleGainsError {
    /// A gain is not finite and positive.
    #[error("axle_controller.{key} = {value} must be finite and > 0")]
    NotPositive {
        /// The key.
        key: &'static str,
        /// Its value.
        value: f64,
    },
    /// A gain or time constant is not finite and >= 0.
    #[error("axle_controller.{key} = {value} must be finite and >= 0")]
    Negative {
        /// The key.
        key: &'static str,
        /// Its value.
        value: f64,
    },
    /// K dt / M too large for the sampled loop even with ||xi|| = 1.
    #[error(
        "axle_controller.{key} = {value} is too large for the axle rate: {key} * dt / {inertia_key} = {ratio:.4} must be < 1 (the sampled nonlinear damping loop needs K ||xi||^2 dt / M < 2, with margin 2 and ||xi|| >= 1); the largest allowed is {max:.4}"
    )]
    TooStiff {
        /// The gain key.
        key: &'static str,
        /// Its value.
        value: f64,
        /// m or J.
        inertia_key: &'static str,
        /// K dt / M.
        ratio: f64,
        /// The largest gain allowed.
        max: f64,
    },
}

/// What the encoders and the frame sensor tell one axle controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxleMeasurement {
    /// The axle pose by odometry.
    pub pose: Pose,
    /// Forward speed from the encoders (m/s).
    pub speed_mps: f64,
    /// Yaw rate from the encoders (rad/s).
    pub yaw_rate_radps: f64,
    /// Frame load ||F_K,i|| (N, N m).
    pub frame_load: f64,
}

/// Wheel torque commands [left, right] (N m).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelTorqueCommand {
    /// Left wheel (N m).
    pub left_nm: f64,
    /// Right wheel (N m).
    pub right_nm: f64,
}

/// One step's internals, for telemetry and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxleDiagnostics {
    /// The reference pose q_r,i the step compared against.
    pub reference: Pose,
    /// Tracking error (20) [e_X, e_Y, e_phi].
    pub error: [f64; 3],
    /// Velocity error (23) [e_v, e_omega].
    pub velocity_error: [f64; 2],
    /// ||xi||^2 after the stability clamp.
    pub xi_sq: f64,
}

/// Counters of one axle controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AxleCounters {
    /// Steps whose torques were scaled to the motor limit.
    pub torque_saturations: u64,
    /// Steps whose ||xi||^2 was clamped for sampled stability.
    pub xi_clamps: u64,
    /// Steps given a non-finite input: the torque was 0.
    pub rejected_inputs: u64,
}

/// One axle's robust controller. Pure: time comes in as `dt_s` at construction.
#[derive(Debug, Clone)]
pub struct AxleController {
    gains: AxleGains,
    model: AxleModel,
    dt_s: f64,
    xi_sq_max: f64,
    reference: Pose,
    v_r_prev: Option<[f64; 2]>,
    v_r_dot: [f64; 2],
    counters: AxleCounters,
    /// The measured heading's sine and cosine, near last period's.
    measured_heading: NearAngle,
    /// The reference heading's (and the arc's mean heading's), near last period's.
    reference_heading: NearAngle,
}

impl AxleController {
    /// A controller run every `dt_s`, whose reference (18) starts at `reference`.
    pub fn new(
        gains: AxleGains,
        model: AxleModel,
        dt_s: f64,
        reference: Pose,
    ) -> Result<Self, AxleGainsError> {
        for (key, value) in [
            ("k_x", gains.k_x),
            ("k_y", gains.k_y),
            ("k_phi", gains.k_phi),
            ("k1", gains.k1),
            ("k2", gains.k2),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(AxleGainsError::NotPositive { key, value });
            }
        }
        for (key, value) in [
            ("reference_filter_s", gains.reference_filter_s),
            ("k_phi_rest", gains.k_phi_rest),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(AxleGainsError::Negative { key, value });
            }
        }
        // Half the sampled-stability bound: K ||xi||^2 dt / M <= 1.
        for (key, value, inertia_key, inertia) in [
            ("k1", gains.k1, "mass_kg", model.mass_kg),
            ("k2", gains.k2, "inertia_kgm2", model.inertia_kgm2),
        ] {
            let ratio = value * dt_s / inertia;
            if ratio >= 1.0 {
                return Err(AxleGainsError::TooStiff {
                    key,
                    value,
                    inertia_key,
                    ratio,
                    max: inertia / dt_s,
                });
            }
        }
        let xi_sq_max = (model.mass_kg / gains.k1).min(model.inertia_kgm2 / gains.k2) / dt_s;
        Ok(Self {
            gains,
            model,
            dt_s,
            xi_sq_max,
            reference,
            v_r_prev: None,
            v_r_dot: [0.0; 2],
            counters: AxleCounters::default(),
            measured_heading: NearAngle::default(),
            reference_heading: NearAngle::default(),
        })
    }

    /// Counters so far.
    pub fn counters(&self) -> AxleCounters {
        self.counters
    }

    /// The current reference pose q_r,i.
    pub fn reference(&self) -> Pose {
        self.reference
    }

    /// Restarts the reference (18) at `pose` (the bent shape of psi(0) at the start of a run).
    pub fn set_reference(&mut self, pose: Pose) {
        self.reference = pose;
    }

    /// The largest ||xi||^2 the step lets through.
    pub fn xi_sq_max(&self) -> f64 {
        self.xi_sq_max
    }

    /// One step: torques for the axle from its reference velocities and its measurement; then the
    /// reference pose advances by (18) over one period.
    pub fn step(
        &mut self,
        r: &AxleReference,
        m: &AxleMeasurement,
    ) -> (WheelTorqueCommand, AxleDiagnostics) {
        let finite = r.v_mps.is_finite()
            && r.omega_radps.is_finite()
            && m.pose.is_finite()
            && m.speed_mps.is_finite()
            && m.yaw_rate_radps.is_finite()
            && m.frame_load.is_finite();
        if !finite {
            self.counters.rejected_inputs += 1;
            return (
                WheelTorqueCommand::default(),
                AxleDiagnostics {
                    reference: self.reference,
                    ..Default::default()
                },
            );
        }
        let g = &self.gains;
        let dt = self.dt_s;

        // v_r_dot for xi (28): filtered derivative of the reference velocities.
        let v_r = [r.v_mps, r.omega_radps];
        let prev = *self.v_r_prev.get_or_insert(v_r);
        let a = if g.reference_filter_s > 0.0 {
            dt / (g.reference_filter_s + dt)
        } else {
            1.0
        };
        for j in 0..2 {
            self.v_r_dot[j] =
                flush_subnormal(self.v_r_dot[j] + a * ((v_r[j] - prev[j]) / dt - self.v_r_dot[j]));
        }
        self.v_r_prev = Some(v_r);

        // (19)-(20).
        let q_r = self.reference;
        // Both headings move little from period to period: their sines and cosines by series
        // from a recent exact value, and those of e_phi from theirs (no sin or cos per step).
        let (s, c) = self.measured_heading.sin_cos(m.pose.heading_rad);
        let (s_r, c_r) = self.reference_heading.sin_cos(q_r.heading_rad);
        let (dx, dy) = (q_r.x_m - m.pose.x_m, q_r.y_m - m.pose.y_m);
        let e = [
            c * dx + s * dy,
            -s * dx + c * dy,
            wrap_angle(q_r.heading_rad - m.pose.heading_rad),
        ];
        // cos and sin of e_phi = phi_r - phi.
        let (cos_e_phi, sin_e_phi) = (c_r * c + s_r * s, s_r * c - c_r * s);

        // (21).
        let v_c = [
            r.v_mps * cos_e_phi + g.k_x * e[0],
            r.omega_radps + g.k_y * r.v_mps * e[1] + (g.k_phi * r.v_mps + g.k_phi_rest) * sin_e_phi,
        ];
        // (23).
        let e_c = [m.speed_mps - v_c[0], m.yaw_rate_radps - v_c[1]];
        // (28): ||xi||^2 = ||v_c||^2 + ||v||^2 + ||v_r||^2 + ||v_r_dot||^2 + 1 + ||F_K||^2.
        let sq = |v: [f64; 2]| v[0] * v[0] + v[1] * v[1];
        let frame = if g.use_frame_load { m.frame_load } else { 0.0 };
        let xi_sq_raw = sq(v_c)
            + sq([m.speed_mps, m.yaw_rate_radps])
            + sq(v_r)
            + sq(self.v_r_dot)
            + 1.0
            + frame * frame;
        let xi_sq = xi_sq_raw.min(self.xi_sq_max);
        self.counters.xi_clamps += u64::from(xi_sq < xi_sq_raw);

        // (29): tau_bar = -K e_c ||xi||^2; (30): tau = (S^T E)^-1 tau_bar with
        // S^T E = (1/r_w) [[1, 1], [-d, d]] for tau = [left, right].
        let force = -g.k1 * e_c[0] * xi_sq;
        let moment = -g.k2 * e_c[1] * xi_sq;
        let (rw, d) = (self.model.wheel_radius_m, self.model.half_track_m);
        let mut left = 0.5 * rw * (force - moment / d);
        let mut right = 0.5 * rw * (force + moment / d);
        let peak = left.abs().max(right.abs());
        if peak > self.model.torque_max_nm {
            let k = self.model.torque_max_nm / peak;
            left *= k;
            right *= k;
            self.counters.torque_saturations += 1;
        }

        // (18), integrated exactly along the arc over one period.
        self.reference =
            q_r.advance_arc_near(r.v_mps, r.omega_radps, dt, &mut self.reference_heading);
        let diag = AxleDiagnostics {
            reference: q_r,
            error: e,
            velocity_error: e_c,
            xi_sq,
        };
        (
            WheelTorqueCommand {
                left_nm: left,
                right_nm: right,
            },
            diag,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn model() -> AxleModel {
        AxleModel {
            mass_kg: 2.0,
            inertia_kgm2: 0.025,
            wheel_radius_m: 0.045,
            half_track_m: 0.1,
            torque_max_nm: 1.0,
        }
    }

    #[test]
    fn zero_error_gives_zero_torque() {
        let start = Pose::new(1.0, 2.0, 0.5);
        let mut c = AxleController::new(AxleGains::default(), model(), 0.001, start).unwrap();
        let r = AxleReference {
            v_mps: 0.0,
            omega_radps: 0.0,
        };
        let m = AxleMeasurement {
            pose: start,
            ..Default::default()
        };
        let (tau, diag) = c.step(&r, &m);
        assert_eq!(
            tau,
            WheelTorqueCommand {
                left_nm: 0.0,
                right_nm: 0.0
            }
        );
        assert_eq!(diag.error, [0.0; 3]);
    }

    /// At rest (v_r = 0) the paper's (21) leaves a heading error alone; `k_phi_rest` turns the
    /// axle towards its reference, and a negative one is refused.
    #[test]
    fn at_rest_the_heading_error_is_corrected_only_with_k_phi_rest() {
        let reference = Pose::new(0.0, 0.0, 0.2);
        let at_rest = AxleReference {
            v_mps: 0.0,
            omega_radps: 0.0,
        };
        let measured = AxleMeasurement::default();
        let moment = |k_phi_rest: f64| {
            let gains = AxleGains {
                k_phi_rest,
                ..Default::default()
            };
            let mut c = AxleController::new(gains, model(), 0.001, reference).unwrap();
            let (tau, diag) = c.step(&at_rest, &measured);
            assert!((diag.error[2] - 0.2).abs() < 1e-12);
            tau.right_nm - tau.left_nm
        };
        assert_eq!(moment(0.0), 0.0);
        // The reference heading is ahead (counter-clockwise): the right wheel pushes harder.
        assert!(moment(0.5) > 0.0, "{}", moment(0.5));
        assert!(moment(1.0) > moment(0.5));
        let gains = AxleGains {
            k_phi_rest: -0.1,
            ..Default::default()
        };
        let err = AxleController::new(gains, model(), 0.001, reference).unwrap_err();
        assert!(
            err.to_string()
                .contains("k_phi_rest = -0.1 must be finite and >= 0"),
            "{err}"
        );
    }

    #[test]
    fn a_too_stiff_gain_is_refused_naming_it() {
        let gains = AxleGains {
            k2: 30.0,
            ..Default::default()
        };
        let err = AxleController::new(gains, model(), 0.001, Pose::default()).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("axle_controller.k2 = 30 is too large"),
            "{err}"
        );
    }

    #[test]
    fn lagging_axle_is_pushed_forward_and_turned_toward_the_reference() {
        let mut c = AxleController::new(
            AxleGains::default(),
            model(),
            0.001,
            Pose::new(0.1, 0.02, 0.0),
        )
        .unwrap();
        let r = AxleReference {
            v_mps: 0.2,
            omega_radps: 0.0,
        };
        let (tau, diag) = c.step(&r, &AxleMeasurement::default());
        assert!(diag.error[0] > 0.0 && diag.error[1] > 0.0);
        // Forward force and a left (counter-clockwise) yaw moment: right wheel pushes harder.
        assert!(
            tau.left_nm + tau.right_nm > 0.0 && tau.right_nm > tau.left_nm,
            "{tau:?}"
        );
    }

    proptest! {
        #[test]
        fn torques_are_bounded_and_finite(
            vr in -1.0f64..1.0, wr in -5.0f64..5.0, x in -1.0f64..1.0, y in -1.0f64..1.0, h in -4.0f64..4.0,
            v in -1.0f64..1.0, w in -5.0f64..5.0, load in 0.0f64..1e6,
        ) {
            let mut c = AxleController::new(AxleGains::default(), model(), 0.001, Pose::default()).unwrap();
            let m = AxleMeasurement { pose: Pose::new(x, y, h), speed_mps: v, yaw_rate_radps: w, frame_load: load };
            let (tau, diag) = c.step(&AxleReference { v_mps: vr, omega_radps: wr }, &m);
            prop_assert!(tau.left_nm.abs() <= 1.0 + 1e-12 && tau.right_nm.abs() <= 1.0 + 1e-12);
            prop_assert!(diag.xi_sq <= c.xi_sq_max());
        }
    }
}
