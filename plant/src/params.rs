//! Plant parameters, their defaults and their validation.
//!
//! The plant step cannot fail (STYLE.md, Errors), so every number it relies on is checked once here,
//! at construction, including a rough RK4 stability bound on the integration step.

use thiserror::Error;

/// Physical parameters of one axle module, eqs. (4), (16); every axle of the train shares them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxleParams {
    /// Axle module mass m (kg).
    pub mass_kg: f64,
    /// Axle module yaw inertia J about C_i (kg m^2).
    pub inertia_kgm2: f64,
    /// Wheel radius r_w (m).
    pub wheel_radius_m: f64,
    /// Half track d: distance from C_i to each wheel (m).
    pub half_track_m: f64,
    /// Viscous friction on the forward speed b_v (N s/m).
    pub viscous_force_per_mps: f64,
    /// Viscous friction on the yaw rate b_w (N m s/rad).
    pub viscous_torque_per_radps: f64,
    /// Coulomb friction force Fc on the forward motion (N).
    pub coulomb_force_n: f64,
    /// Coulomb friction moment Mc on the yaw motion (N m).
    pub coulomb_torque_nm: f64,
    /// Speed over which the Coulomb force is smoothed (m/s): Coulomb force Fc v / sqrt(v^2 + v_s^2); the yaw rate uses this divided by d.
    pub coulomb_smoothing_mps: f64,
    /// Wheel torque saturation; commands are clamped to +-this (N m).
    pub torque_max_nm: f64,
    /// Each wheel's true radius as a multiple of `wheel_radius_m`, [left, right] (a worn tyre:
    /// 0.98). The odometry and the controllers keep their own radius ([`OdometryParams`]).
    pub wheel_radius_scale: [f64; 2],
}

/// Compliant frame module between two neighbouring axles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameParams {
    /// Unstrained (arc) length L of the frame between axle midpoints (m).
    pub length_m: f64,
    /// Bending stiffness EI of the frame (N m^2).
    pub bending_stiffness_nm2: f64,
    /// Axial stiffness k_ax of the frame about the pure-bending chord (N/m).
    pub axial_stiffness_n_per_m: f64,
    /// Viscous damping c_ax on the axial deformation rate (N s/m); zero makes the frame conservative.
    pub axial_damping_ns_per_m: f64,
}

/// Bounded disturbances tau_d of (16), per axle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbanceParams {
    /// Bound on the forward disturbance force (N); zero disables it.
    pub force_max_n: f64,
    /// Bound on the yaw disturbance moment (N m); zero disables it.
    pub torque_max_nm: f64,
    /// Correlation time of the filtered noise (s); zero gives white noise.
    pub time_constant_s: f64,
}

/// Optional wheel slip model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlipParams {
    /// Turns slip on; when false both slip velocities are exactly zero.
    pub enabled: bool,
    /// Longitudinal wheel slip velocity per unit of wheel force ((m/s)/N).
    pub longitudinal_mps_per_n: f64,
    /// Lateral axle slip velocity per unit of lateral frame force ((m/s)/N).
    pub lateral_mps_per_n: f64,
    /// Bound on every slip velocity (m/s).
    pub max_slip_mps: f64,
    /// Traction limit mu: a wheel transmits at most mu m g / 2 (its share of the axle's weight),
    /// the rest spins it (the encoder over-counts by `longitudinal_mps_per_n` per newton over
    /// the limit); a lateral frame force over mu m g slides the axle sideways (by
    /// `lateral_mps_per_n` per newton over). 0: no limit. Independent of `enabled`.
    pub friction_coefficient: f64,
}

/// Wheel encoders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderParams {
    /// Counts per wheel revolution (after any gearbox); must be > 0.
    pub counts_per_rev: u64,
    /// Standard deviation of each reading's count noise (counts; seeded, Gaussian, rounded to
    /// whole counts, not accumulated); 0: none.
    pub noise_counts: f64,
    /// Counts lost per reading while the wheel turns, on average (a missed edge stays missed:
    /// the count falls behind); 0: none.
    pub miss_rate: f64,
}

/// Beyond the paper: an absolute pose fix of every axle (motion capture, a localisation system)
/// fused into its odometry, so that what encoders cannot observe (a tyre's radius, a track, a
/// wheel that spun) does not stay in the pose the controllers see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFixParams {
    /// Plant steps between fixes; 0: no fix.
    pub every_steps: u64,
    /// Standard deviation of a fix's position noise, per axis (m; seeded, Gaussian).
    pub noise_m: f64,
    /// Standard deviation of a fix's heading noise (rad).
    pub noise_rad: f64,
    /// The share of the difference between the fix and the odometry each fix takes, (0, 1]:
    /// a complementary filter, the odometry between fixes, the fixes over many.
    pub gain: f64,
}

impl Default for PoseFixParams {
    fn default() -> Self {
        Self {
            every_steps: 0,
            noise_m: 0.005,
            noise_rad: 0.01,
            gain: 0.1,
        }
    }
}

/// What the robot's odometry believes of its wheels (the controllers' model, not the truth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryParams {
    /// Wheel radius the counts are converted with (m).
    pub wheel_radius_m: f64,
    /// Half track the yaw rate is computed with (m).
    pub half_track_m: f64,
}

/// Everything the plant needs; validated by [`PlantParams::validate`] at construction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    /// Number of axles n (at least 2); axle index 0 is the front axle.
    pub n_axles: usize,
    /// Axle module parameters, shared by all axles.
    pub axle: AxleParams,
    /// Frame module parameters, shared by all n - 1 frames.
    pub frame: FrameParams,
    /// Disturbance bounds and correlation time.
    pub disturbance: DisturbanceParams,
    /// Wheel slip model.
    pub slip: SlipParams,
    /// Wheel encoders.
    pub encoder: EncoderParams,
    /// The odometry's model of the wheels.
    pub odometry: OdometryParams,
    /// An absolute pose fix fused into the odometry (off by default).
    pub pose_fix: PoseFixParams,
    /// Plant step: inputs are held and sensors sampled once per step (s).
    pub dt_s: f64,
    /// RK4 substeps per plant step (at least 1).
    pub substeps: u32,
}

impl Default for PlantParams {
    /// A plausible two-axle scout. The paper gives no numbers, so these are chosen, not quoted:
    /// a 2 kg axle module with 45 mm wheels on a 0.2 m track, a 0.35 m spring-steel frame
    /// (EI = 0.1 N m^2), a damped axial mode of 1900 N/m (the frame is a bent strip, whose chord gives
    /// way far more easily than EA / L says: 180 EI / (L^3 psi^2) at the most bent shape the law
    /// can command, psi = 0.468 rad), a motor encoder of 60000 counts per wheel
    /// revolution behind a gearbox, and a 1 kHz plant step. The RK4 stability check passes with one
    /// substep for these values (omega * h is about 0.2).
    fn default() -> Self {
        Self {
            n_axles: 2,
            axle: AxleParams {
                mass_kg: 2.0,
                inertia_kgm2: 0.025,
                wheel_radius_m: 0.045,
                half_track_m: 0.10,
                viscous_force_per_mps: 0.5,
                viscous_torque_per_radps: 0.02,
                coulomb_force_n: 0.3,
                coulomb_torque_nm: 0.01,
                coulomb_smoothing_mps: 0.01,
                torque_max_nm: 1.0,
                wheel_radius_scale: [1.0, 1.0],
            },
            frame: FrameParams {
                length_m: 0.35,
                bending_stiffness_nm2: 0.1,
                axial_stiffness_n_per_m: 1900.0,
                axial_damping_ns_per_m: 50.0,
            },
            disturbance: DisturbanceParams {
                force_max_n: 0.2,
                torque_max_nm: 0.01,
                time_constant_s: 0.05,
            },
            slip: SlipParams {
                enabled: false,
                longitudinal_mps_per_n: 0.002,
                lateral_mps_per_n: 0.005,
                max_slip_mps: 0.05,
                friction_coefficient: 0.0,
            },
            encoder: EncoderParams {
                counts_per_rev: 60_000,
                noise_counts: 0.0,
                miss_rate: 0.0,
            },
            odometry: OdometryParams {
                wheel_radius_m: 0.045,
                half_track_m: 0.10,
            },
            pose_fix: PoseFixParams::default(),
            dt_s: 0.001,
            substeps: 1,
        }
    }
}

/// Why a set of plant parameters or initial poses was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlantParamsError {
    /// A scalar parameter is non-finite or out of its range.
    #[error("{key} = {value} must be {rule}")]
    Invalid {
        /// Dotted name of the parameter, e.g. `axle.mass_kg`.
        key: &'static str,
        /// The refused value.
        value: f64,
        /// The requirement it broke, e.g. `> 0`.
        rule: &'static str,
    },
    /// The integration step is too long for RK4 on the stiffest mode.
    #[error(
        "substeps = {substeps} is too few for rk4 stability: the stiffest mode gives omega * h = {omega_h:.3} \
         (must be < {limit}); substeps must be >= {needed}"
    )]
    Unstable {
        /// The configured substeps.
        substeps: u32,
        /// The smallest substeps that passes the check.
        needed: u64,
        /// Estimated stiffest eigenvalue magnitude times the substep.
        omega_h: f64,
        /// The bound omega * h must stay under.
        limit: f64,
    },
    /// The number of initial poses does not match `n_axles`.
    #[error("poses.len() = {got} must equal n_axles = {expected}")]
    PoseCount {
        /// `n_axles`.
        expected: usize,
        /// The number of poses given.
        got: usize,
    },
    /// An initial pose has a non-finite coordinate.
    #[error("poses[{index}] = {pose:?} must be finite")]
    PoseNotFinite {
        /// Index of the offending axle (0 = front).
        index: usize,
        /// The refused pose.
        pose: crate::Pose,
    },
    /// Two neighbouring axles start at the same point, so the frame between them has no direction.
    #[error("poses[{index}] and poses[{next}] coincide: distance {distance_m} m must be > 0", next = index + 1)]
    PosesCoincide {
        /// Index of the front axle of the frame (0 = front).
        index: usize,
        /// Their distance (m).
        distance_m: f64,
    },
}

/// RK4's stability region reaches about 2.8 on the imaginary axis and 2.78 on the real axis;
/// 2.5 keeps a margin.
pub(crate) const RK4_OMEGA_H_LIMIT: f64 = 2.5;

fn positive(key: &'static str, value: f64) -> Result<(), PlantParamsError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(PlantParamsError::Invalid {
            key,
            value,
            rule: "finite and > 0",
        })
    }
}

fn within(
    key: &'static str,
    value: f64,
    (lo, hi): (f64, f64),
    rule: &'static str,
) -> Result<(), PlantParamsError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(PlantParamsError::Invalid { key, value, rule })
    }
}

fn non_negative(key: &'static str, value: f64) -> Result<(), PlantParamsError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(PlantParamsError::Invalid {
            key,
            value,
            rule: "finite and >= 0",
        })
    }
}

impl PlantParams {
    /// Checks every field (finite, in range) and a rough RK4 stability bound.
    ///
    /// The stability bound estimates the largest eigenvalue magnitude of the linearised plant as the
    /// sum of an undamped frequency and a damping rate, for the axial frame mode
    /// (omega^2 ~ 2 (k_ax + 12 EI / L^3) / m, plus the axial damping rate 2 c_ax / m), the bending mode (omega^2 ~ 2 (3 k_b + k_ax (L / 2 pi)^2) / J,
    /// with k_b = 2 EI / L and the second term the worst-case geometric coupling through dL_c/dpsi),
    /// and the friction slopes; it requires omega * dt / substeps < 2.5.
    pub fn validate(&self) -> Result<(), PlantParamsError> {
        if self.n_axles < 2 {
            return Err(PlantParamsError::Invalid {
                key: "n_axles",
                value: self.n_axles as f64,
                rule: ">= 2",
            });
        }
        let a = &self.axle;
        positive("axle.mass_kg", a.mass_kg)?;
        positive("axle.inertia_kgm2", a.inertia_kgm2)?;
        positive("axle.wheel_radius_m", a.wheel_radius_m)?;
        positive("axle.half_track_m", a.half_track_m)?;
        non_negative("axle.viscous_force_per_mps", a.viscous_force_per_mps)?;
        non_negative("axle.viscous_torque_per_radps", a.viscous_torque_per_radps)?;
        non_negative("axle.coulomb_force_n", a.coulomb_force_n)?;
        non_negative("axle.coulomb_torque_nm", a.coulomb_torque_nm)?;
        positive("axle.coulomb_smoothing_mps", a.coulomb_smoothing_mps)?;
        positive("axle.torque_max_nm", a.torque_max_nm)?;
        for scale in a.wheel_radius_scale {
            within(
                "axle.wheel_radius_scale",
                scale,
                (0.5, 1.5),
                "in [0.5, 1.5]",
            )?;
        }
        let f = &self.frame;
        positive("frame.length_m", f.length_m)?;
        positive("frame.bending_stiffness_nm2", f.bending_stiffness_nm2)?;
        positive("frame.axial_stiffness_n_per_m", f.axial_stiffness_n_per_m)?;
        non_negative("frame.axial_damping_ns_per_m", f.axial_damping_ns_per_m)?;
        let d = &self.disturbance;
        non_negative("disturbance.force_max_n", d.force_max_n)?;
        non_negative("disturbance.torque_max_nm", d.torque_max_nm)?;
        non_negative("disturbance.time_constant_s", d.time_constant_s)?;
        let s = &self.slip;
        non_negative("slip.longitudinal_mps_per_n", s.longitudinal_mps_per_n)?;
        non_negative("slip.lateral_mps_per_n", s.lateral_mps_per_n)?;
        non_negative("slip.max_slip_mps", s.max_slip_mps)?;
        let e = &self.encoder;
        let f = s.friction_coefficient;
        within("slip.friction_coefficient", f, (0.0, 10.0), "in [0, 10]")?;
        within(
            "encoder.noise_counts",
            e.noise_counts,
            (0.0, 1e3),
            "in [0, 1000]",
        )?;
        within(
            "encoder.miss_rate",
            e.miss_rate,
            (0.0, 100.0),
            "in [0, 100]",
        )?;
        let fix = &self.pose_fix;
        within("pose_fix.noise_m", fix.noise_m, (0.0, 1.0), "in [0, 1]")?;
        within("pose_fix.noise_rad", fix.noise_rad, (0.0, 1.0), "in [0, 1]")?;
        if !(fix.gain.is_finite() && fix.gain > 0.0 && fix.gain <= 1.0) {
            return Err(PlantParamsError::Invalid {
                key: "pose_fix.gain",
                value: fix.gain,
                rule: "in (0, 1]",
            });
        }
        positive("odometry.wheel_radius_m", self.odometry.wheel_radius_m)?;
        positive("odometry.half_track_m", self.odometry.half_track_m)?;
        if self.encoder.counts_per_rev == 0 {
            return Err(PlantParamsError::Invalid {
                key: "encoder.counts_per_rev",
                value: 0.0,
                rule: "> 0",
            });
        }
        positive("dt_s", self.dt_s)?;
        if self.substeps == 0 {
            return Err(PlantParamsError::Invalid {
                key: "substeps",
                value: 0.0,
                rule: ">= 1",
            });
        }
        let omega_dt = self.stiffest_rate_per_s() * self.dt_s;
        let omega_h = omega_dt / f64::from(self.substeps);
        // Written so that a NaN estimate is refused too.
        if omega_h.is_nan() || omega_h >= RK4_OMEGA_H_LIMIT {
            // The float-to-int cast saturates, so a huge ratio cannot overflow.
            let needed = (omega_dt / RK4_OMEGA_H_LIMIT).floor() as u64 + 1;
            return Err(PlantParamsError::Unstable {
                substeps: self.substeps,
                needed,
                omega_h,
                limit: RK4_OMEGA_H_LIMIT,
            });
        }
        Ok(())
    }

    /// Rough upper bound on the magnitude of the plant's eigenvalues (1/s), see [`Self::validate`].
    pub(crate) fn stiffest_rate_per_s(&self) -> f64 {
        let a = &self.axle;
        let f = &self.frame;
        let l = f.length_m;
        let k_b = 2.0 * f.bending_stiffness_nm2 / l;
        let shear_stiffness = 12.0 * f.bending_stiffness_nm2 / (l * l * l);
        let omega_axial = (2.0 * (f.axial_stiffness_n_per_m + shear_stiffness) / a.mass_kg).sqrt()
            + 2.0 * f.axial_damping_ns_per_m / a.mass_kg;
        let geometric = f.axial_stiffness_n_per_m * (l / (2.0 * std::f64::consts::PI)).powi(2);
        let omega_bending = (2.0 * (3.0 * k_b + geometric) / a.inertia_kgm2).sqrt();
        let yaw_smoothing = a.coulomb_smoothing_mps / a.half_track_m;
        let rate_forward =
            (a.viscous_force_per_mps + a.coulomb_force_n / a.coulomb_smoothing_mps) / a.mass_kg;
        let rate_yaw =
            (a.viscous_torque_per_radps + a.coulomb_torque_nm / yaw_smoothing) / a.inertia_kgm2;
        omega_axial
            .max(omega_bending)
            .max(rate_forward)
            .max(rate_yaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_params_are_valid() {
        assert_eq!(PlantParams::default().validate(), Ok(()));
    }

    #[test]
    fn negative_mass_is_refused_by_name() {
        let mut p = PlantParams::default();
        p.axle.mass_kg = -1.0;
        let err = p.validate().err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("axle.mass_kg = -1 must be finite and > 0")
        );
    }

    #[test]
    fn one_axle_is_refused() {
        let p = PlantParams {
            n_axles: 1,
            ..PlantParams::default()
        };
        let err = p.validate().err().map(|e| e.to_string());
        assert_eq!(err.as_deref(), Some("n_axles = 1 must be >= 2"));
    }

    #[test]
    fn zero_counts_per_rev_is_refused() {
        let mut p = PlantParams::default();
        p.encoder.counts_per_rev = 0;
        let err = p.validate().err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("encoder.counts_per_rev = 0 must be > 0")
        );
    }

    #[test]
    fn nan_values_are_refused_by_name() {
        let mut p = PlantParams::default();
        p.frame.axial_damping_ns_per_m = f64::NAN;
        let err = p.validate().err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("frame.axial_damping_ns_per_m = NaN must be finite and >= 0")
        );
        let p = PlantParams {
            dt_s: f64::INFINITY,
            ..PlantParams::default()
        };
        let err = p.validate().err().map(|e| e.to_string());
        assert_eq!(err.as_deref(), Some("dt_s = inf must be finite and > 0"));
    }

    #[test]
    fn zero_substeps_is_refused() {
        let p = PlantParams {
            substeps: 0,
            ..PlantParams::default()
        };
        let err = p.validate().err().map(|e| e.to_string());
        assert_eq!(err.as_deref(), Some("substeps = 0 must be >= 1"));
    }

    #[test]
    fn stiff_frame_asks_for_more_substeps() {
        let mut p = PlantParams::default();
        p.frame.axial_stiffness_n_per_m = 1.0e9;
        let Err(PlantParamsError::Unstable {
            substeps, needed, ..
        }) = p.validate()
        else {
            panic!("a stiff frame with one substep must be refused as unstable");
        };
        assert_eq!(substeps, 1);
        assert!(needed > 1);
        let p = PlantParams {
            substeps: u32::try_from(needed).unwrap_or(u32::MAX),
            ..p
        };
        assert_eq!(p.validate(), Ok(()));
        let msg = PlantParams { substeps: 1, ..p }
            .validate()
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(msg.starts_with("substeps = 1 is too few"), "{msg}");
    }
}
