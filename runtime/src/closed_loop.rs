//! The in-process closed loop: plant, kinematic layer and one robust controller per axle stepped in
//! one fixed order, deterministic (the same config and seed give bit-identical results on any
//! machine and load). This is `cfmmr simulate`, the reference the multi-process lockstep run must
//! equal, and the engine of `cfmmr scan`.
//!
//! Order within plant step k (t_k = k / plant_hz):
//! 1. the plant's sensors at t_k become the axles' measurements;
//! 2. if k is a multiple of plant_hz / kinematic_hz: the kinematic layer steps (pose per case,
//!    supervised law (13), cascade (35)-(36)) and updates every axle's reference velocities;
//!    at k = 0 the axles' reference poses (18) are set to the bent shape of psi(0);
//! 3. if k is a multiple of plant_hz / axle_hz: each axle controller steps, front to rear;
//! 4. the plant integrates t_k -> t_k+1 under the held torques.
//!
//! Nothing here allocates after construction.

use crate::config::{Config, ConfigLoadError};
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::{AxleController, AxleCounters, AxleMeasurement};
use cfmmr_controllers::cascade::AxleReference;
use cfmmr_controllers::interaction::{Case, KinematicLayer, LayerOutput, LayerParams};
use cfmmr_controllers::supervisor::{KinematicCounters, ManoeuvreCause, Mode};
use cfmmr_plant::{Plant, PlantCounters, WheelTorques};
use cfmmr_telemetry::summary::{RunSummary, StepObservation, SummaryBuilder};
use serde::Serialize;

fn to_plant(p: Pose) -> cfmmr_plant::Pose {
    cfmmr_plant::Pose {
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: p.heading_rad,
    }
}

fn from_plant(p: cfmmr_plant::Pose) -> Pose {
    Pose::new(p.x_m, p.y_m, p.heading_rad)
}

fn xyh(p: Pose) -> [f64; 3] {
    [p.x_m, p.y_m, p.heading_rad]
}

/// Counters of a run, reported beside the summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RunCounters {
    /// Steps (13)'s denominator was singular (v = 0).
    pub singular_denominator_steps: u64,
    /// Steps (13) ran inside the convergence circles (z < 0).
    pub inside_circle_steps: u64,
    /// Steps (13)'s v was clamped into [0, v_max].
    pub speed_clamp_steps: u64,
    /// Steps kappa was clamped into [-kappa_max, kappa_max].
    pub curvature_clamp_steps: u64,
    /// Manoeuvres started from a non-conforming pose (inside the circles).
    pub manoeuvres_non_conforming: u32,
    /// Manoeuvres started for lack of progress (a stall, or driving away).
    pub manoeuvres_no_progress: u32,
    /// Axle controller steps whose torques hit the motor limit (all axles).
    pub axle_torque_saturations: u64,
    /// Axle controller steps whose ||xi||^2 was clamped for sampled stability (all axles).
    pub axle_xi_clamps: u64,
    /// Axle controller steps that refused a non-finite input (all axles).
    pub axle_rejected_inputs: u64,
    /// Wheel torque commands the plant clamped to the motor limit.
    pub plant_torque_saturations: u64,
    /// Non-finite wheel torque commands the plant replaced by 0.
    pub plant_non_finite_commands: u64,
}

/// One manoeuvre of the supervisor, as reported.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ManoeuvreEntry {
    /// When it began (s).
    pub time_s: f64,
    /// `non_conforming_start` (inside the circles when (13) took over) or `no_progress` (a stall,
    /// or driving away).
    pub cause: &'static str,
    /// The Dubins word of the path driven.
    pub path: &'static str,
    /// Its length (m).
    pub length_m: f64,
    /// The pose of O it started from [x_m, y_m, heading_rad].
    pub start: [f64; 3],
    /// The staging pose behind the target it drove to.
    pub staging: [f64; 3],
}

/// The summary of a run plus what it did: the object `simulate --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimulationReport {
    /// Table 1 and the run-wide figures.
    #[serde(flatten)]
    pub summary: RunSummary,
    /// Manoeuvres the supervisor ran.
    pub manoeuvres: u32,
    /// What each manoeuvre did.
    pub manoeuvre_log: Vec<ManoeuvreEntry>,
    /// Interaction case, 1 to 3.
    pub case: u8,
    /// Number of axles.
    pub n_axles: usize,
    /// Simulated time (s).
    pub duration_s: f64,
    /// Guard and saturation counters.
    pub counters: RunCounters,
}

/// A closed loop ready to step.
#[derive(Debug)]
pub struct ClosedLoop {
    plant: Plant,
    layer: KinematicLayer,
    axles: Vec<AxleController>,
    measurements: Vec<AxleMeasurement>,
    references: Vec<AxleReference>,
    torques: Vec<WheelTorques>,
    scratch_poses: Vec<Pose>,
    kinematic_every: u64,
    axle_every: u64,
    last_layer: Option<LayerOutput>,
    summary: SummaryBuilder,
    case: Case,
    plant_dt_s: f64,
}

impl ClosedLoop {
    /// Builds the loop for a validated config.
    pub fn new(config: &Config) -> Result<Self, ConfigLoadError> {
        Self::with_start(config, config.start_pose())
    }

    /// Builds the loop for a validated config from another start pose (the scan uses it).
    pub fn with_start(config: &Config, start: Pose) -> Result<Self, ConfigLoadError> {
        let plant_params = config.plant_params();
        let n = plant_params.n_axles;
        let plant =
            Plant::new(&plant_params, to_plant(start), config.scenario.seed).map_err(|e| {
                ConfigLoadError::Invalid {
                    key: "robot".into(),
                    value: "?".into(),
                    allowed: e.to_string(),
                }
            })?;
        let case = config.case().ok_or_else(|| ConfigLoadError::Invalid {
            key: "scenario.case".into(),
            value: config.scenario.case.to_string(),
            allowed: "must be 1, 2 or 3".into(),
        })?;
        let layer = KinematicLayer::new(
            &LayerParams {
                case,
                limits: config.kinematic_limits(),
                supervisor: config.supervisor_params(),
                frame_length_m: config.frame.length_m,
                n_axles: n,
                psi_filter_s: config.kinematic.psi_filter_s,
                dt_s: config.kinematic_dt_s(),
            },
            config.target_pose(),
        );
        let mut axles = Vec::with_capacity(n);
        for _ in 0..n {
            let axle = AxleController::new(
                config.axle_gains(),
                config.axle_model(),
                config.axle_dt_s(),
                Pose::default(),
            )
            .map_err(|e| ConfigLoadError::Invalid {
                key: "axle_controller".into(),
                value: "?".into(),
                allowed: e.to_string(),
            })?;
            axles.push(axle);
        }
        let limits = config.kinematic_limits();
        let plant_hz = u64::from(config.rates.plant_hz);
        Ok(Self {
            plant,
            layer,
            axles,
            measurements: vec![AxleMeasurement::default(); n],
            references: vec![AxleReference::default(); n],
            torques: vec![WheelTorques::default(); n],
            scratch_poses: vec![Pose::default(); n],
            kinematic_every: plant_hz / u64::from(config.rates.kinematic_hz),
            axle_every: plant_hz / u64::from(config.rates.axle_hz),
            last_layer: None,
            summary: SummaryBuilder::new(limits.v_max_mps, limits.kappa_max_per_m),
            case,
            plant_dt_s: config.plant_dt_s(),
        })
    }

    /// One plant step in the fixed order of the module doc.
    pub fn step(&mut self) {
        let k = self.plant.step_count();
        for (m, s) in self.measurements.iter_mut().zip(self.plant.sensors()) {
            *m = AxleMeasurement {
                pose: from_plant(s.odometry),
                speed_mps: s.speed_mps,
                yaw_rate_radps: s.yaw_rate_radps,
                frame_load: s.frame_load,
            };
        }
        if k.is_multiple_of(self.kinematic_every) {
            let out = self.layer.step(&self.measurements, &mut self.references);
            if k == 0 {
                self.layer
                    .initial_references(out.pose, out.psi_rad, &mut self.scratch_poses);
                for (axle, pose) in self.axles.iter_mut().zip(&self.scratch_poses) {
                    axle.set_reference(*pose);
                }
            }
            self.last_layer = Some(out);
        }
        if k.is_multiple_of(self.axle_every) {
            for ((axle, (r, m)), t) in self
                .axles
                .iter_mut()
                .zip(self.references.iter().zip(&self.measurements))
                .zip(self.torques.iter_mut())
            {
                let (cmd, _) = axle.step(r, m);
                *t = WheelTorques {
                    left_nm: cmd.left_nm,
                    right_nm: cmd.right_nm,
                };
            }
        }
        self.observe(k);
        self.plant.step(&self.torques);
    }

    fn observe(&mut self, k: u64) {
        let Some(out) = self.last_layer else { return };
        let n = self.axles.len();
        let reference_centre = cfmmr_controllers::centre_pose(
            self.axles[0].reference(),
            self.axles[n - 1].reference(),
        );
        self.summary.observe(&StepObservation {
            time_s: k as f64 * self.plant_dt_s,
            v_mps: out.law.cmd.v_mps,
            kappa_per_m: out.law.cmd.kappa_per_m,
            kinematic_error: [
                out.law.err.e_m,
                out.law.err.theta_rad,
                out.law.err.alpha_rad,
            ],
            truth_centre: xyh(from_plant(self.plant.truth_centre())),
            odometry_centre: xyh(from_plant(self.plant.odometry_centre())),
            reference_centre: xyh(reference_centre),
            target: xyh(self.layer.controller().target()),
        });
    }

    /// Runs `steps` plant steps.
    pub fn run(&mut self, steps: u64) {
        for _ in 0..steps {
            self.step();
        }
    }

    /// The plant (ground truth and sensors).
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The kinematic layer.
    pub fn layer(&self) -> &KinematicLayer {
        &self.layer
    }

    /// The last kinematic output.
    pub fn last_layer_output(&self) -> Option<LayerOutput> {
        self.last_layer
    }

    /// True while the supervisor is manoeuvring.
    pub fn manoeuvring(&self) -> bool {
        self.last_layer
            .is_some_and(|o| o.law.mode == Mode::Manoeuvre)
    }

    /// The report of the run so far.
    pub fn report(&self) -> SimulationReport {
        let k: KinematicCounters = self.layer.controller().counters();
        let axles = self.axles.iter().map(AxleController::counters).fold(
            AxleCounters::default(),
            |a, c| AxleCounters {
                torque_saturations: a.torque_saturations + c.torque_saturations,
                xi_clamps: a.xi_clamps + c.xi_clamps,
                rejected_inputs: a.rejected_inputs + c.rejected_inputs,
            },
        );
        let p: PlantCounters = self.plant.counters();
        SimulationReport {
            summary: self.summary.summary(),
            manoeuvres: k.manoeuvres,
            manoeuvre_log: self
                .layer
                .controller()
                .manoeuvre_log()
                .iter()
                .map(|m| ManoeuvreEntry {
                    time_s: m.time_s,
                    cause: match m.cause {
                        ManoeuvreCause::NonConformingStart => "non_conforming_start",
                        ManoeuvreCause::NoProgress => "no_progress",
                    },
                    path: m.path,
                    length_m: m.length_m,
                    start: xyh(m.from),
                    staging: xyh(m.staging),
                })
                .collect(),
            case: self.case.number(),
            n_axles: self.axles.len(),
            duration_s: self.plant.time_s(),
            counters: RunCounters {
                singular_denominator_steps: k.singular_denominator_steps,
                inside_circle_steps: k.inside_circle_steps,
                speed_clamp_steps: k.speed_clamp_steps,
                curvature_clamp_steps: k.curvature_clamp_steps,
                manoeuvres_non_conforming: k.non_conforming_starts,
                manoeuvres_no_progress: k.no_progress,
                axle_torque_saturations: axles.torque_saturations,
                axle_xi_clamps: axles.xi_clamps,
                axle_rejected_inputs: axles.rejected_inputs,
                plant_torque_saturations: p.torque_saturations,
                plant_non_finite_commands: p.non_finite_commands,
            },
        }
    }
}

/// Runs the scenario of `config` for its duration and returns the report.
pub fn simulate(config: &Config) -> Result<SimulationReport, ConfigLoadError> {
    let mut run = ClosedLoop::new(config)?;
    run.run(config.steps_for(config.scenario.duration_s));
    Ok(run.report())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scout(sets: &[&str]) -> Config {
        let text = include_str!("../../configs/scout.toml");
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        match Config::from_toml_str(text, "scout.toml", &sets) {
            Ok(c) => c,
            Err(e) => panic!("scout.toml with {sets:?}: {e}"),
        }
    }

    fn run(sets: &[&str]) -> SimulationReport {
        match simulate(&scout(sets)) {
            Ok(r) => r,
            Err(e) => panic!("{e}"),
        }
    }

    fn assert_converged_within_bounds(r: &SimulationReport, what: &str) {
        let s = &r.summary;
        assert!(s.converged, "{what} did not converge: {r:?}");
        assert_eq!(s.bound_violations, 0, "{what}: {r:?}");
        assert!(
            s.max_speed_mps <= 0.5 && s.max_abs_curvature_per_m <= 3.0,
            "{what}: {r:?}"
        );
        assert!(s.time_to_5cm_s.is_some(), "{what}: {r:?}");
    }

    #[test]
    fn scout_converges_in_every_case_with_the_bounds_held() {
        for case in ["scenario.case=1", "scenario.case=2", "scenario.case=3"] {
            let r = run(&[case]);
            assert_converged_within_bounds(&r, case);
            assert_eq!(r.manoeuvres, 0, "{case}: the scout starts conforming");
            assert_eq!(r.summary.steps, 30_000);
        }
    }

    #[test]
    fn the_same_config_gives_bit_identical_results() {
        let a = serde_json::to_string(&run(&["scenario.case=3"])).unwrap_or_default();
        let b = serde_json::to_string(&run(&["scenario.case=3"])).unwrap_or_default();
        assert!(!a.is_empty());
        assert_eq!(a, b);
        let other_seed = serde_json::to_string(&run(&["scenario.case=3", "scenario.seed=2"]))
            .unwrap_or_default();
        assert_ne!(a, other_seed, "the seed drives the disturbances");
    }

    #[test]
    fn four_axle_train_converges_in_case_1() {
        // Cases 2 and 3 with four axles do not converge yet: the inner axles' references drift
        // from the frame's shape and the frame loads up (see the issue notes).
        let r = run(&[
            "robot.n_axles=4",
            "scenario.duration_s=60.0",
            "scenario.target=[3.0, 1.0, 0.0]",
        ]);
        assert_eq!(r.n_axles, 4);
        assert_converged_within_bounds(&r, "four axles, Case 1");
    }

    #[test]
    fn slower_controllers_than_the_plant_still_converge() {
        let r = run(&["rates.kinematic_hz=100", "rates.axle_hz=500"]);
        assert_converged_within_bounds(&r, "100 Hz kinematic, 500 Hz axles");
    }

    #[test]
    fn a_start_inside_the_circles_is_rescued_by_the_supervisor() {
        // Beside the target, facing along it: inside the convergence circle of radius 0.4 m.
        let start = "scenario.start=[1.0, 0.85, 0.0]";
        let bare = run(&[
            start,
            "kinematic.supervisor=false",
            "scenario.duration_s=60.0",
        ]);
        assert!(
            !bare.summary.converged,
            "the bare law should stall here: {bare:?}"
        );
        assert_eq!(bare.manoeuvres, 0);
        assert_eq!(bare.summary.bound_violations, 0);
        let r = run(&[start, "scenario.duration_s=60.0"]);
        assert!(
            r.manoeuvres >= 1 && r.counters.manoeuvres_non_conforming >= 1,
            "{r:?}"
        );
        assert_converged_within_bounds(&r, "rescued start");
    }

    #[test]
    fn zero_error_start_stays_put() {
        let r = run(&[
            "scenario.start=[1.0, 0.5, 0.0]",
            "disturbance.force_max_n=0.0",
            "disturbance.torque_max_nm=0.0",
        ]);
        assert!(r.summary.converged);
        assert_eq!(r.summary.max_speed_mps, 0.0);
        assert!(
            r.summary
                .final_errors
                .actual_x_m
                .hypot(r.summary.final_errors.actual_y_m)
                < 1e-6,
            "{r:?}"
        );
    }
}
