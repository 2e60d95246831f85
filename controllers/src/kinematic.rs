//! The curvature-based bounded kinematic law of Sect. III: polar errors (6), the path manifold
//! (7)-(9), the control law (13) with the gains (14).
//!
//! `controllers::kinematic` knows nothing about iceoryx2, wire messages or clocks: it maps an error
//! to a bounded command. Conventions (DESIGN.md, checked against (6) by a test below):
//! beta = atan2(Y_t - Y, X_t - X); e = |p_t - p|; theta = wrap(beta - phi_t); alpha = wrap(beta - phi);
//! theta + alpha is the plain sum; U(0) = +1; e(0) in k2 is taken once at the start of a run (and
//! again when the supervisor hands control back to (13) from a new initial condition).

use crate::geometry::{Pose, wrap_angle};
use std::f64::consts::SQRT_2;
use thiserror::Error;

/// Below this distance the polar errors are singular; the law treats e as this value.
const E_MIN_M: f64 = 1e-9;
/// Below this speed the curvature kappa = phi_dot / v is 0/0; the law holds phi_dot = kappa v = 0.
const V_MIN_MPS: f64 = 1e-12;
/// A denominator of (13) at or below this (times e) is treated as singular.
const DEN_MIN: f64 = 1e-9;

/// Parameters of the kinematic law, validated once by [`KinematicLimits::validate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicLimits {
    /// Speed bound v_max: the law's v is held in [0, v_max] (m/s).
    pub v_max_mps: f64,
    /// Curvature bound kappa_max: |kappa| <= kappa_max at every step (1/m).
    pub kappa_max_per_m: f64,
    /// Radius r of the circular path manifold (7); must be >= 1/kappa_max (m).
    pub radius_m: f64,
    /// The perturbation epsilon of (10): the law settles at e = r sqrt(2 epsilon).
    pub epsilon: f64,
    /// Desired speed v_des of the reference frame R in (14); 0 for posture regulation (m/s).
    pub v_des_mps: f64,
    /// Desired curvature kappa_des of the reference frame R in (14) (1/m).
    pub kappa_des_per_m: f64,
    /// Beyond the paper: below this speed of O the curvature holds at its last value above it
    /// (m/s); 0 is the paper's kappa = phi_dot / v down to v = 0. At such speeds kappa is the
    /// ratio of two vanishing numbers and at v = 0 the guard below reports +-kappa_max by the
    /// sign of phi_dot, so near the target it swings between the bounds with the noise; what
    /// O does there changes by at most 2 kappa_max times this speed in yaw rate.
    pub rest_speed_mps: f64,
}

impl Default for KinematicLimits {
    /// The paper's two-axle scout: v_max 0.5 m/s, kappa_max 3 1/m; r and epsilon are our choice.
    fn default() -> Self {
        Self {
            v_max_mps: 0.5,
            kappa_max_per_m: 3.0,
            radius_m: 0.4,
            epsilon: 1e-4,
            v_des_mps: 0.0,
            kappa_des_per_m: 0.0,
            rest_speed_mps: 0.0,
        }
    }
}

/// A kinematic parameter outside its allowed range.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("kinematic.{key} = {value} {allowed}")]
pub struct KinematicLimitsError {
    /// The offending key, without the `kinematic.` table prefix.
    pub key: &'static str,
    /// Its value.
    pub value: f64,
    /// The allowed range, as a phrase.
    pub allowed: String,
}

impl KinematicLimits {
    /// Checks every field; the error names the key, the value and the allowed range.
    pub fn validate(&self) -> Result<(), KinematicLimitsError> {
        let err = |key, value, allowed: String| {
            Err(KinematicLimitsError {
                key,
                value,
                allowed,
            })
        };
        let positive = |key, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                err(key, value, "must be finite and > 0".into())
            }
        };
        positive("v_max_mps", self.v_max_mps)?;
        positive("kappa_max_per_m", self.kappa_max_per_m)?;
        positive("radius_m", self.radius_m)?;
        let r_min = 1.0 / self.kappa_max_per_m;
        if self.radius_m < r_min {
            return err(
                "radius_m",
                self.radius_m,
                format!(
                    "is below 1/kappa_max_per_m = {r_min:.6}: the manifold (7) needs r >= 1/kappa_max"
                ),
            );
        }
        if !(self.epsilon.is_finite() && self.epsilon > 0.0 && self.epsilon <= 0.1) {
            return err("epsilon", self.epsilon, "must be in (0, 0.1]".into());
        }
        if !(self.v_des_mps.is_finite() && (0.0..=self.v_max_mps).contains(&self.v_des_mps)) {
            return err(
                "v_des_mps",
                self.v_des_mps,
                format!("must be in [0, v_max_mps = {}]", self.v_max_mps),
            );
        }
        if !(self.rest_speed_mps.is_finite()
            && (0.0..=0.1 * self.v_max_mps).contains(&self.rest_speed_mps))
        {
            return err(
                "rest_speed_mps",
                self.rest_speed_mps,
                format!("must be in [0, v_max_mps / 10 = {}]", 0.1 * self.v_max_mps),
            );
        }
        if !(self.kappa_des_per_m.is_finite() && self.kappa_des_per_m.abs() <= self.kappa_max_per_m)
        {
            return err(
                "kappa_des_per_m",
                self.kappa_des_per_m,
                format!(
                    "must be in [-{k}, {k}] (kappa_max_per_m)",
                    k = self.kappa_max_per_m
                ),
            );
        }
        Ok(())
    }
}

/// The polar errors of eq. (6) of a pose relative to a target pose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PolarError {
    /// Distance e from the pose to the target (m).
    pub e_m: f64,
    /// theta = wrap(beta - phi_t), beta the bearing of the target from the pose (rad).
    pub theta_rad: f64,
    /// alpha = wrap(beta - phi) (rad).
    pub alpha_rad: f64,
}

impl PolarError {
    /// The polar errors of `pose` relative to `target`, with the conventions of this module.
    pub fn of(pose: Pose, target: Pose) -> Self {
        let dx = target.x_m - pose.x_m;
        let dy = target.y_m - pose.y_m;
        let beta = dy.atan2(dx);
        Self {
            // No overflow at a robot's scale: the square root, not `hypot`.
            e_m: (dx * dx + dy * dy).sqrt(),
            theta_rad: wrap_angle(beta - target.heading_rad),
            alpha_rad: wrap_angle(beta - pose.heading_rad),
        }
    }

    /// The distance of the manifold (7) at this theta (with the perturbation of (10)):
    /// z = e - r sqrt(2) sqrt(zeta - cos 2 theta). z < 0 means inside the convergence circles.
    pub fn manifold_gap_m(&self, radius_m: f64, epsilon: f64) -> f64 {
        let sin_theta = self.theta_rad.sin();
        // zeta - cos 2 theta = epsilon + 2 sin^2 theta, without the cancellation near theta = 0.
        self.e_m - radius_m * SQRT_2 * (epsilon + 2.0 * sin_theta * sin_theta).sqrt()
    }
}

/// A bounded command of the kinematic layer for the centre point O.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KinematicCommand {
    /// Forward speed v in [0, v_max] (m/s).
    pub v_mps: f64,
    /// Path curvature kappa in [-kappa_max, kappa_max] (1/m).
    pub kappa_per_m: f64,
    /// Yaw rate phi_dot = kappa v (rad/s).
    pub phi_dot_radps: f64,
}

/// What one evaluation of (13) had to guard.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LawGuards {
    /// The denominator of (13) was at or below zero (or singular): v was set to 0.
    pub singular_denominator: bool,
    /// z < 0 (inside the convergence circles): tanh(z) < 0 drives v to 0.
    pub inside_manifold: bool,
    /// v from (13) left [0, v_max] and was clamped.
    pub speed_clamped: bool,
    /// kappa left [-kappa_max, kappa_max] and was clamped.
    pub curvature_clamped: bool,
}

/// The reference frame's speed and curvature of (14): v_r = v_des tanh(0.1/e), kappa_r = kappa_des.
pub fn reference_motion(limits: &KinematicLimits, e_m: f64) -> (f64, f64) {
    // A reference frame at rest (v_des = 0, the paper's regulation) needs no tanh: 0 times it
    // is +0 whatever e.
    let v_r = if limits.v_des_mps == 0.0 {
        0.0
    } else {
        limits.v_des_mps * (0.1 / e_m.max(E_MIN_M)).tanh()
    };
    (v_r, limits.kappa_des_per_m)
}

/// The bounded control law (13) with the gains (14), for the polar error `err` and the distance
/// `e0_m` at the start (e(0) of k2).
///
/// Order within the step (DESIGN.md): clamp v to [0, v_max], compute phi_dot with that v,
/// kappa = phi_dot / v, clamp kappa to +-kappa_max, apply phi_dot = kappa v; guard 0/0 as v -> 0.
/// Bounds hold by construction for every finite input; a non-finite input gives v = 0.
pub fn bounded_law(
    limits: &KinematicLimits,
    err: PolarError,
    e0_m: f64,
) -> (KinematicCommand, LawGuards) {
    let mut guards = LawGuards::default();
    if !(err.e_m.is_finite()
        && err.theta_rad.is_finite()
        && err.alpha_rad.is_finite()
        && e0_m.is_finite())
    {
        guards.singular_denominator = true;
        return (KinematicCommand::default(), guards);
    }
    let e = err.e_m.max(E_MIN_M);
    let (theta, alpha) = (err.theta_rad, err.alpha_rad);
    let r = limits.radius_m;
    let (sin_t, cos_t) = theta.sin_cos();
    // zeta - cos 2 theta = epsilon + 2 sin^2 theta (one sin_cos for theta and 2 theta).
    let s = (limits.epsilon + 2.0 * sin_t * sin_t).sqrt();
    let z = e - r * SQRT_2 * s;
    guards.inside_manifold = z < 0.0;

    // (14). Choice: the typesetting "0.3/e(0)tanh(1/2|alpha|)" admits three groupings. We read it as
    // (0.3 / e(0)) * tanh(1 / (2 |alpha|)) + 0.3 tanh(1 / e). On the ideal unicycle over the scan grid
    // (1536 poses, 60 s, r = 0.35) the bare law converged from 77 % of the poses with this reading,
    // 66 % with tanh(|alpha| / 2) and 73 % with 0.3 / (e(0) tanh(1 / (2 |alpha|))).
    // As alpha -> 0, tanh(1 / (2|alpha|)) -> 1: the heading gain stays up near alignment.
    let k1 = 0.2 + 0.3 * (1.0 - (1.3 / e).tanh());
    let k2 = 0.3 / e0_m.max(E_MIN_M) * (1.0 / (2.0 * alpha.abs())).tanh() + 0.3 * (1.0 / e).tanh();
    let (v_r, kappa_r) = reference_motion(limits, e);

    // (13), speed.
    let sin2t = 2.0 * sin_t * cos_t;
    let num = k1 * e * s * z.tanh()
        + v_r * e * cos_t * s
        + v_r * r * SQRT_2 * sin2t * (sin_t + kappa_r * e);
    let den = e * s + r * SQRT_2 * sin2t * alpha.sin();
    let v_raw = if den > DEN_MIN * e && num.is_finite() {
        num / den
    } else {
        guards.singular_denominator = true;
        0.0
    };
    let v = if v_raw.is_finite() {
        v_raw.clamp(0.0, limits.v_max_mps)
    } else {
        0.0
    };
    guards.speed_clamped = v != v_raw;

    // (13), curvature: phi_dot from (11) with the clamped v, then kappa = phi_dot / v, clamped.
    let phi_dot_raw =
        k2 * (theta + alpha).tanh() + 2.0 / e * (v * alpha.sin() - v_r * sin_t) - v_r * kappa_r;
    let kappa_max = limits.kappa_max_per_m;
    let kappa = if v > V_MIN_MPS && phi_dot_raw.is_finite() {
        let k = phi_dot_raw / v;
        guards.curvature_clamped = k.abs() > kappa_max;
        k.clamp(-kappa_max, kappa_max)
    } else {
        // 0/0 as v -> 0: the robot cannot turn in place; report the curvature it asks for, bounded.
        kappa_max
            * phi_dot_raw.signum()
            * f64::from(u8::from(phi_dot_raw.is_finite() && phi_dot_raw != 0.0))
    };
    let cmd = KinematicCommand {
        v_mps: v,
        kappa_per_m: kappa,
        phi_dot_radps: kappa * v,
    };
    (cmd, guards)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn limits() -> KinematicLimits {
        KinematicLimits::default()
    }

    #[test]
    fn validate_refuses_radius_below_inverse_curvature() {
        let l = KinematicLimits {
            radius_m: 0.2,
            ..limits()
        };
        let e = l.validate().unwrap_err();
        assert_eq!(e.key, "radius_m");
        assert!(
            e.to_string()
                .contains("kinematic.radius_m = 0.2 is below 1/kappa_max_per_m = 0.333333"),
            "{e}"
        );
        assert!(limits().validate().is_ok());
    }

    #[test]
    fn on_the_target_the_correction_is_zero() {
        let target = Pose::new(1.0, 0.5, 0.3);
        // At the law's equilibrium e = r sqrt(2 eps) with theta = alpha = 0 ahead of the robot.
        let (cmd, _) = bounded_law(
            &limits(),
            PolarError {
                e_m: 0.0,
                theta_rad: 0.0,
                alpha_rad: 0.0,
            },
            1.0,
        );
        assert_eq!(cmd.v_mps, 0.0);
        assert_eq!(cmd.phi_dot_radps, 0.0);
        // On the target itself the bearing is undefined (atan2(0, 0) = 0), theta = alpha: no correction.
        let err = PolarError::of(target, target);
        assert_eq!(err.e_m, 0.0);
        assert_eq!(err.theta_rad, err.alpha_rad);
        let (cmd, _) = bounded_law(&limits(), err, 1.0);
        assert_eq!((cmd.v_mps, cmd.phi_dot_radps), (0.0, 0.0));
    }

    #[test]
    fn straight_ahead_target_gives_straight_motion() {
        let (cmd, g) = bounded_law(
            &limits(),
            PolarError::of(Pose::default(), Pose::new(2.0, 0.0, 0.0)),
            2.0,
        );
        assert!(cmd.v_mps > 0.0 && cmd.kappa_per_m == 0.0, "{cmd:?} {g:?}");
    }

    /// Eq. (6) is the time derivative of the pose-to-polar map: check it by finite differences.
    #[test]
    fn error_dynamics_match_finite_difference() {
        let target = Pose::new(0.3, -0.2, 0.4);
        let (v, w, dt) = (0.37, -0.8, 1e-6);
        for &p in &[
            Pose::new(-1.0, 0.5, 0.1),
            Pose::new(2.0, 1.0, 2.5),
            Pose::new(0.5, -1.5, -1.0),
        ] {
            let a = PolarError::of(p, target);
            let next = Pose {
                x_m: p.x_m + v * p.heading_rad.cos() * dt,
                y_m: p.y_m + v * p.heading_rad.sin() * dt,
                heading_rad: p.heading_rad + w * dt,
            };
            let b = PolarError::of(next, target);
            let fd = (
                (b.e_m - a.e_m) / dt,
                (b.theta_rad - a.theta_rad) / dt,
                (b.alpha_rad - a.alpha_rad) / dt,
            );
            // (6) with v_r = 0 and phi_r_dot = 0 (a fixed target).
            let e_dot = -v * a.alpha_rad.cos();
            let theta_dot = v * a.alpha_rad.sin() / a.e_m;
            let alpha_dot = v * a.alpha_rad.sin() / a.e_m - w;
            assert!((fd.0 - e_dot).abs() < 1e-5, "e_dot {} vs {}", fd.0, e_dot);
            assert!(
                (fd.1 - theta_dot).abs() < 1e-5,
                "theta_dot {} vs {}",
                fd.1,
                theta_dot
            );
            assert!(
                (fd.2 - alpha_dot).abs() < 1e-5,
                "alpha_dot {} vs {}",
                fd.2,
                alpha_dot
            );
        }
    }

    proptest! {
        #[test]
        fn bounds_hold_for_random_states(
            e in 0.0f64..10.0, theta in -4.0f64..4.0, alpha in -4.0f64..4.0, e0 in 0.0f64..10.0,
            v_des in 0.0f64..0.5, kappa_des in -3.0f64..3.0,
        ) {
            let l = KinematicLimits { v_des_mps: v_des, kappa_des_per_m: kappa_des, ..limits() };
            let (cmd, _) = bounded_law(&l, PolarError { e_m: e, theta_rad: theta, alpha_rad: alpha }, e0);
            prop_assert!(cmd.v_mps >= 0.0 && cmd.v_mps <= l.v_max_mps);
            prop_assert!(cmd.kappa_per_m.abs() <= l.kappa_max_per_m);
            prop_assert!((cmd.phi_dot_radps - cmd.kappa_per_m * cmd.v_mps).abs() <= 1e-15);
        }

        #[test]
        fn non_finite_inputs_give_a_bounded_stop(theta in -4.0f64..4.0) {
            for e in [f64::NAN, f64::INFINITY] {
                let (cmd, _) = bounded_law(&limits(), PolarError { e_m: e, theta_rad: theta, alpha_rad: 0.1 }, 1.0);
                prop_assert!(cmd.v_mps == 0.0 && cmd.kappa_per_m.abs() <= 3.0 && cmd.phi_dot_radps == 0.0);
            }
        }
    }
}
