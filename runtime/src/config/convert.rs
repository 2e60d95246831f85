//! The config seen by the pure crates: plant parameters, the kinematic law's limits, the
//! supervisor's parameters, the axle gains and model, poses and step counts.

use super::{Config, ConfigLoadError, invalid};
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::{AxleGains, AxleModel};
use cfmmr_controllers::interaction::{Case, LayerParams};
use cfmmr_controllers::kinematic::KinematicLimits;
use cfmmr_controllers::supervisor::SupervisorParams;
use cfmmr_plant::{PlantParams, PlantParamsError};

/// Gravity, for the wheels' normal load (m/s^2): the plant's.
const GRAVITY_MPS2: f64 = 9.81;

impl Config {
    /// The interaction case.
    pub fn case(&self) -> Option<Case> {
        Case::from_number(self.scenario.case)
    }

    /// Plant parameters from `[robot]`, `[frame]`, `[disturbance]`, `[slip]`, `[plant]` and `rates.plant_hz`.
    pub fn plant_params(&self) -> PlantParams {
        let r = &self.robot;
        let f = &self.frame;
        let d = &self.disturbance;
        let s = &self.slip;
        let model = self.axle_model();
        PlantParams {
            n_axles: r.n_axles,
            axle: cfmmr_plant::AxleParams {
                mass_kg: r.mass_kg,
                inertia_kgm2: r.inertia_kgm2,
                wheel_radius_m: r.wheel_radius_m,
                half_track_m: r.half_track_m,
                viscous_force_per_mps: r.viscous_force_per_mps,
                viscous_torque_per_radps: r.viscous_torque_per_radps,
                coulomb_force_n: r.coulomb_force_n,
                coulomb_torque_nm: r.coulomb_torque_nm,
                coulomb_smoothing_mps: r.coulomb_smoothing_mps,
                torque_max_nm: r.torque_max_nm,
                wheel_radius_scale: r.wheel_radius_scale,
            },
            frame: cfmmr_plant::FrameParams {
                length_m: f.length_m,
                bending_stiffness_nm2: f.bending_stiffness_nm2,
                axial_stiffness_n_per_m: f.axial_stiffness_n_per_m,
                axial_damping_ns_per_m: f.axial_damping_ns_per_m,
            },
            disturbance: cfmmr_plant::DisturbanceParams {
                force_max_n: d.force_max_n,
                torque_max_nm: d.torque_max_nm,
                time_constant_s: d.time_constant_s,
            },
            slip: cfmmr_plant::SlipParams {
                enabled: s.enabled,
                longitudinal_mps_per_n: s.longitudinal_mps_per_n,
                lateral_mps_per_n: s.lateral_mps_per_n,
                max_slip_mps: s.max_slip_mps,
                friction_coefficient: s.friction_coefficient,
            },
            encoder: cfmmr_plant::EncoderParams {
                counts_per_rev: self.plant.encoder_counts_per_rev,
                noise_counts: self.sensors.encoder_noise_counts,
                miss_rate: self.sensors.encoder_miss_rate,
            },
            odometry: cfmmr_plant::OdometryParams {
                wheel_radius_m: model.wheel_radius_m,
                half_track_m: model.half_track_m,
            },
            pose_fix: cfmmr_plant::PoseFixParams {
                every_steps: match self.sensors.pose_fix_hz {
                    0 => 0,
                    hz => u64::from(self.rates.plant_hz / hz),
                },
                noise_m: self.sensors.pose_fix_noise_m,
                noise_rad: self.sensors.pose_fix_noise_rad,
                gain: self.sensors.pose_fix_gain,
            },
            dt_s: self.plant_dt_s(),
            substeps: self.plant.substeps,
        }
    }

    /// The plant period (s).
    pub fn plant_dt_s(&self) -> f64 {
        1.0 / f64::from(self.rates.plant_hz)
    }

    /// The axle controllers' period (s).
    pub fn axle_dt_s(&self) -> f64 {
        1.0 / f64::from(self.rates.axle_hz)
    }

    /// The kinematic controller's period (s).
    pub fn kinematic_dt_s(&self) -> f64 {
        1.0 / f64::from(self.rates.kinematic_hz)
    }

    /// The kinematic law's limits.
    pub fn kinematic_limits(&self) -> KinematicLimits {
        let k = &self.kinematic;
        KinematicLimits {
            v_max_mps: k.v_max_mps,
            kappa_max_per_m: k.kappa_max_per_m,
            radius_m: k.radius_m,
            epsilon: k.epsilon,
            v_des_mps: k.v_des_mps,
            kappa_des_per_m: k.kappa_des_per_m,
            rest_speed_mps: k.rest_speed_mps,
        }
    }

    /// The supervisor's parameters.
    pub fn supervisor_params(&self) -> SupervisorParams {
        let k = &self.kinematic;
        SupervisorParams {
            enabled: k.supervisor,
            standoff_m: k.supervisor_standoff_m,
            progress_window_s: k.supervisor_progress_window_s,
            progress_min_m: k.supervisor_progress_min_m,
            progress_horizon_s: k.supervisor_progress_horizon_s,
            done_radius_m: k.supervisor_done_radius_m,
            speed_mps: k.supervisor_speed_mps,
            max_manoeuvres: k.supervisor_max_manoeuvres,
            // The kinematic layer sets a train's (n - 1) L.
            final_straight_m: 0.0,
            park_radius_m: 0.0,
        }
    }

    /// The kinematic layer's parameters for `case`.
    pub fn layer_params(&self, case: Case) -> LayerParams {
        LayerParams {
            case,
            limits: self.kinematic_limits(),
            supervisor: self.supervisor_params(),
            frame_length_m: self.frame.length_m,
            n_axles: self.robot.n_axles,
            psi_filter_s: self.kinematic.psi_filter_s,
            bend_rate_per_m: self.kinematic.bend_rate_per_m,
            dt_s: self.kinematic_dt_s(),
        }
    }

    /// The axle controllers' gains.
    pub fn axle_gains(&self) -> AxleGains {
        let a = &self.axle_controller;
        AxleGains {
            k_x: a.k_x,
            k_y: a.k_y,
            k_phi: a.k_phi,
            k_phi_rest: a.k_phi_rest,
            k1: a.k1,
            k2: a.k2,
            reference_filter_s: a.reference_filter_s,
            use_frame_load: a.use_frame_load,
        }
    }

    /// What the axle controllers and the odometry believe of an axle: `[model]`, each key left
    /// out taking the `[robot]` value.
    ///
    /// Where a traction limit is believed (`model.friction_coefficient`, else the robot's), the
    /// torque limit is the lower of the motor's and what a wheel's contact transmits,
    /// mu m g r_w / 2 (traction control): the nonlinear damping law is high-gain, and asks the
    /// motors' full torque of wheels that then spin, corrupting the odometry (in Case 2 the
    /// kinematic law's pose too).
    pub fn axle_model(&self) -> AxleModel {
        let (r, m) = (&self.robot, &self.model);
        let mass_kg = m.mass_kg.unwrap_or(r.mass_kg);
        let wheel_radius_m = m.wheel_radius_m.unwrap_or(r.wheel_radius_m);
        let mu = self.believed_friction_coefficient();
        let traction_nm = if mu > 0.0 {
            0.5 * mu * mass_kg * GRAVITY_MPS2 * wheel_radius_m
        } else {
            f64::INFINITY
        };
        AxleModel {
            mass_kg,
            inertia_kgm2: m.inertia_kgm2.unwrap_or(r.inertia_kgm2),
            wheel_radius_m,
            half_track_m: m.half_track_m.unwrap_or(r.half_track_m),
            torque_max_nm: r.torque_max_nm.min(traction_nm),
        }
    }

    /// The traction limit the controllers believe: `model.friction_coefficient`, else the
    /// robot's `slip.friction_coefficient` (0: none).
    pub fn believed_friction_coefficient(&self) -> f64 {
        self.model
            .friction_coefficient
            .unwrap_or(self.slip.friction_coefficient)
    }

    /// Start pose of O.
    pub fn start_pose(&self) -> Pose {
        let [x, y, h] = self.scenario.start;
        Pose::new(x, y, h)
    }

    /// Target pose of O.
    pub fn target_pose(&self) -> Pose {
        let [x, y, h] = self.scenario.target;
        Pose::new(x, y, h)
    }

    /// Number of plant steps of a run of `duration_s`.
    pub fn steps_for(&self, duration_s: f64) -> u64 {
        (duration_s * f64::from(self.rates.plant_hz)).round() as u64
    }
}

/// Renames the plant's parameter keys to the config's.
pub(super) fn plant_error(e: PlantParamsError) -> ConfigLoadError {
    match e {
        PlantParamsError::Invalid { key, value, rule } => {
            let key = match key {
                "n_axles" => "robot.n_axles".to_owned(),
                "dt_s" => "rates.plant_hz".to_owned(),
                "substeps" => "plant.substeps".to_owned(),
                "encoder.counts_per_rev" => "plant.encoder_counts_per_rev".to_owned(),
                "encoder.noise_counts" => "sensors.encoder_noise_counts".to_owned(),
                "encoder.miss_rate" => "sensors.encoder_miss_rate".to_owned(),
                "pose_fix.noise_m" => "sensors.pose_fix_noise_m".to_owned(),
                "pose_fix.noise_rad" => "sensors.pose_fix_noise_rad".to_owned(),
                "pose_fix.gain" => "sensors.pose_fix_gain".to_owned(),
                "odometry.wheel_radius_m" => "model.wheel_radius_m".to_owned(),
                "odometry.half_track_m" => "model.half_track_m".to_owned(),
                k => k
                    .strip_prefix("axle.")
                    .map_or_else(|| k.to_owned(), |rest| format!("robot.{rest}")),
            };
            invalid(&key, value, format!("must be {rule}"))
        }
        PlantParamsError::Unstable {
            substeps,
            needed,
            omega_h,
            limit,
        } => invalid(
            "plant.substeps",
            substeps,
            format!(
                "is too few for RK4 on the stiffest mode (omega h = {omega_h:.3}, must be < {limit}): must be >= {needed}"
            ),
        ),
        other => invalid("robot", "?", other.to_string()),
    }
}
