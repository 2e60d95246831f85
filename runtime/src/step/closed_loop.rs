//! The in-process closed loop: plant, kinematic layer and one robust controller per axle stepped in
//! one fixed order, deterministic (the same config and seed give bit-identical results on any
//! machine and load). This is `cfmmr simulate`, the reference the multi-process lockstep run must
//! equal, and the engine of `cfmmr scan`. It calls the same step functions (`step`) over the same
//! wire messages as the node processes.
//!
//! Order within plant step k (t_k = k / plant_hz):
//! 1. the plant's sensor samples at t_k;
//! 2. if k is a multiple of plant_hz / kinematic_hz: the kinematic layer steps (pose per case,
//!    supervised law (13), cascade (35)-(36)) and sends every axle its reference; the first
//!    reference of a run starts each axle's (18) in the bent shape of psi(0);
//! 3. if k is a multiple of plant_hz / axle_hz: each axle controller steps, front to rear;
//! 4. the plant observes step k for the summary and integrates t_k -> t_k+1 under the held torques.
//!
//! Nothing here allocates after construction.

use super::{AxleStep, KinematicStep, PlantStep, SimulationReport};
use crate::config::{Config, ConfigLoadError};
use crate::wire::{AxleReferenceMsg, KinematicStatus, SensorSample};
use cfmmr_controllers::Pose;

/// A closed loop ready to step.
#[derive(Debug)]
pub struct ClosedLoop {
    plant: PlantStep,
    kinematic: KinematicStep,
    axles: Vec<AxleStep>,
    sensors: Vec<SensorSample>,
    references: Vec<AxleReferenceMsg>,
    kinematic_every: u64,
    axle_every: u64,
    last_speed_mps: f64,
    case: u8,
}

impl ClosedLoop {
    /// Builds the loop for a validated config.
    pub fn new(config: &Config) -> Result<Self, ConfigLoadError> {
        Self::with_start(config, config.start_pose())
    }

    /// Builds the loop for a validated config from another start pose (the scan uses it).
    pub fn with_start(config: &Config, start: Pose) -> Result<Self, ConfigLoadError> {
        let n = config.robot.n_axles;
        let axles = (0..n)
            .map(|i| AxleStep::new(config, i))
            .collect::<Result<Vec<_>, _>>()?;
        let plant_hz = u64::from(config.rates.plant_hz);
        Ok(Self {
            plant: PlantStep::new(config, start)?,
            kinematic: KinematicStep::new(config)?,
            axles,
            sensors: vec![SensorSample::default(); n],
            references: vec![AxleReferenceMsg::default(); n],
            kinematic_every: plant_hz / u64::from(config.rates.kinematic_hz),
            axle_every: plant_hz / u64::from(config.rates.axle_hz),
            last_speed_mps: 0.0,
            case: config.scenario.case,
        })
    }

    /// One plant step in the fixed order of the module doc.
    pub fn step(&mut self) {
        let k = self.plant.step_count();
        self.plant.sensors(0, &mut self.sensors);
        if k.is_multiple_of(self.kinematic_every) {
            let status = self.kinematic.step(&self.sensors, &mut self.references);
            self.last_speed_mps = status.v_mps;
            self.plant.on_kinematic(&status);
            for (axle, r) in self.axles.iter_mut().zip(&self.references) {
                axle.on_reference(r);
            }
        }
        if k.is_multiple_of(self.axle_every) {
            for (axle, s) in self.axles.iter_mut().zip(&self.sensors) {
                let t = axle.step(s, 0);
                self.plant.on_torque(&t);
            }
        }
        self.plant.advance();
    }

    /// Runs `steps` plant steps.
    pub fn run(&mut self, steps: u64) {
        for _ in 0..steps {
            self.step();
        }
    }

    /// The plant step function (ground truth and sensors through `plant()`).
    pub fn plant(&self) -> &cfmmr_plant::Plant {
        self.plant.plant()
    }

    /// The newest kinematic status the plant has taken (that of the last kinematic step).
    pub fn status(&self) -> Option<&KinematicStatus> {
        self.plant.kinematic()
    }

    /// The kinematic layer.
    pub fn kinematic(&self) -> &KinematicStep {
        &self.kinematic
    }

    /// The newest commanded speed of O (m/s).
    pub fn last_speed_mps(&self) -> f64 {
        self.last_speed_mps
    }

    /// The report of the run so far.
    pub fn report(&self) -> SimulationReport {
        SimulationReport::from_plant(&self.plant, self.case)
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
        let text = include_str!("../../../configs/scout.toml");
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
        if r.n_axles > 2 {
            assert_eq!(s.bound_violations, 0, "{what}: {r:?}");
        } else {
            // The paper's cascade (36) pivots the two axles as v -> 0 (|omega_i| > 0 at
            // v_i ~ 0): counted, but O's command never leaves its bounds.
            assert_eq!(s.bound_violations, s.axle_bound_violations, "{what}: {r:?}");
        }
        assert!(
            s.max_speed_mps <= 0.5 && s.max_abs_curvature_per_m <= 3.0,
            "{what}: {r:?}"
        );
        assert!(s.time_to_5cm_s.is_some(), "{what}: {r:?}");
    }

    /// With `k_phi_rest = 0` the axle law is the paper's (21), and with the kinematic layer's
    /// choices beyond the paper off (`rest_speed_mps`, `bend_rate_per_m`, the supervisor's
    /// `progress_horizon_s`) the law and cascade are (13)-(14) and (35)-(36). The scout's
    /// Table 1 is pinned byte for byte.
    ///
    /// Re-pinned on 2026-12-22, for the plant: the frame's rest chord now foreshortens with the
    /// S part of its bend, its bend is continuous through any relative heading, and its default
    /// axial stiffness is the strip's at the most bent shape (35) allows (1900 N/m, not 500).
    /// At the old stiffness every figure stays within 1.1e-3 (the last digit but one) of the
    /// one measured on 2026-12-14 before any of it (the most: Case 2's alpha; the rest within
    /// 3.4e-4): the S term changed the loop that little, the stiffness the rest (headings
    /// 0.070 / 0.022 / 0.064 rad against 0.096 / 0.009 / 0.070).
    #[test]
    fn scout_table_1_with_the_papers_law_is_pinned() {
        let pinned = [
            r#"{"e_m":0.010190987170028296,"theta_rad":0.0073599128507562785,"alpha_rad":-0.007359850285502221,"xo_d_m":0.001475932398557922,"yo_d_m":0.0066463381733505855,"odometry_x_m":-0.010164376617314175,"odometry_y_m":0.008271284932323875,"actual_x_m":-0.01016250912577421,"actual_y_m":0.0082712184699677,"dev_m":1.8686738336654173e-6,"heading_error_rad":0.07035367199025006,"max_axle_offset_m":0.028897287349713262}"#,
            r#"{"e_m":0.009507798216124127,"theta_rad":-0.006297101831028045,"alpha_rad":-0.027926967250997164,"xo_d_m":0.003927704103335317,"yo_d_m":0.0045410803839126546,"odometry_x_m":-0.011405998984818089,"odometry_y_m":0.004007495355207391,"actual_x_m":-0.011403437877124611,"actual_y_m":0.004007416323293711,"dev_m":2.5623268060433787e-6,"heading_error_rad":0.021621052865264057,"max_axle_offset_m":0.02151340593706061}"#,
            r#"{"e_m":0.029296644258271946,"theta_rad":-0.04249567577674453,"alpha_rad":-0.10659594688240467,"xo_d_m":0.0030805421219899376,"yo_d_m":0.0035925038467061188,"odometry_x_m":-0.029270195090974616,"odometry_y_m":0.0012446060147790483,"actual_x_m":-0.029267162957859916,"actual_y_m":0.0012448826885070874,"dev_m":3.0447298036191117e-6,"heading_error_rad":0.06410611675046585,"max_axle_offset_m":0.041354075527957036}"#,
        ];
        let measured_2026_12_14 = [
            r#"{"e_m":0.010190987170029184,"theta_rad":0.007359912850761084,"alpha_rad":-0.007359850285504995,"xo_d_m":0.0005283583496096256,"yo_d_m":0.006925676187431673,"odometry_x_m":-0.01111195066626336,"odometry_y_m":0.008550622946405517,"actual_x_m":-0.011108675883029218,"actual_y_m":0.008550789900294564,"dev_m":3.2790362656859874e-6,"heading_error_rad":0.09627856488648202,"max_axle_offset_m":0.030289754670374355}"#,
            r#"{"e_m":0.00875340634671599,"theta_rad":-0.004697647276115106,"alpha_rad":-0.013898586760319517,"xo_d_m":0.003804885220824339,"yo_d_m":0.005644343029467536,"odometry_x_m":-0.010672431733095955,"odometry_y_m":0.004117252253899029,"actual_x_m":-0.010670148570054994,"actual_y_m":0.00411710818031652,"dev_m":2.287704235426674e-6,"heading_error_rad":0.009213490885487063,"max_axle_offset_m":0.019263867663582797}"#,
            r#"{"e_m":0.03012582651734775,"theta_rad":-0.03452207615247935,"alpha_rad":-0.10421830917233924,"xo_d_m":0.0029760760169295075,"yo_d_m":0.0041616589561149775,"odometry_x_m":-0.03010787671563131,"odometry_y_m":0.0010397995141750993,"actual_x_m":-0.030105643486942446,"actual_y_m":0.0010406325394091143,"dev_m":2.383535486891248e-6,"heading_error_rad":0.06969536560323203,"max_axle_offset_m":0.04246231226894667}"#,
        ];
        let paper = |case: u8, extra: &[&str]| {
            let case = format!("scenario.case={case}");
            let mut sets = vec![
                case.as_str(),
                "axle_controller.k_phi_rest=0",
                "kinematic.rest_speed_mps=0",
                "kinematic.bend_rate_per_m=0",
                "kinematic.supervisor_progress_horizon_s=0",
            ];
            sets.extend(extra);
            let r = run(&sets);
            serde_json::to_string(&r.summary.final_errors).unwrap_or_default()
        };
        let printed: Vec<String> = (1..=3).map(|c| paper(c, &[])).collect();
        for ((case, now), (pinned, then)) in (1..=3)
            .zip(&printed)
            .zip(pinned.iter().zip(measured_2026_12_14))
        {
            assert_eq!(now, pinned, "Case {case}; all three: {printed:#?}");
            let old = paper(case, &["frame.axial_stiffness_n_per_m=500"]);
            let now_v: serde_json::Value = serde_json::from_str(&old).unwrap_or_default();
            let then_v: serde_json::Value = serde_json::from_str(then).unwrap_or_default();
            let fields = then_v.as_object().map(|o| o.len()).unwrap_or(0);
            assert_eq!(fields, 12, "Case {case}: {then}");
            for (key, old) in then_v.as_object().into_iter().flatten() {
                let (a, b) = (now_v[key].as_f64(), old.as_f64());
                let close = matches!((a, b), (Some(a), Some(b)) if (a - b).abs() <= 1.1e-3);
                assert!(
                    close,
                    "Case {case} at 500 N/m: {key} = {a:?}, 2026-12-14 {b:?}"
                );
            }
        }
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
    fn four_axle_train_converges_in_every_case() {
        for case in ["scenario.case=1", "scenario.case=2", "scenario.case=3"] {
            let r = run(&[
                case,
                "robot.n_axles=4",
                "scenario.duration_s=40.0",
                "scenario.target=[3.0, 0.5, 0.0]",
            ]);
            assert_eq!(r.n_axles, 4);
            assert_converged_within_bounds(&r, &format!("four axles, {case}"));
        }
    }

    /// A train standing on its slots with the realistic profile's encoder noise (5 counts of
    /// 60000 a revolution, `configs/scout-realistic.toml`), its leader fed back measured (Cases
    /// 2 and 3): the path the leader lays grows by the leader's true travel only (the
    /// difference, phantom travel, below 0.1 mm/s). When each step's measured displacement was
    /// rectified, the noise became about 9 mm/s of phantom travel and the followers' references
    /// crowded the leader.
    #[test]
    fn encoder_noise_at_rest_lays_no_phantom_travel() {
        let (front_slot_x_m, duration_s) = (3.0 + 1.5 * 0.35, 20.0);
        for case in ["scenario.case=2", "scenario.case=3"] {
            let c = scout(&[
                case,
                "robot.n_axles=4",
                "scenario.start=[3.0, 0.5, 0.0]",
                "scenario.target=[3.0, 0.5, 0.0]",
                "sensors.encoder_noise_counts=5",
                "scenario.duration_s=20.0",
            ]);
            let mut run = match ClosedLoop::new(&c) {
                Ok(r) => r,
                Err(e) => panic!("{e}"),
            };
            run.run(c.steps_for(duration_s));
            let travel = run
                .kinematic()
                .layer()
                .leader_travel_m()
                .unwrap_or(f64::NAN);
            // The train stands along x: the front axle's true travel is its change of x.
            let moved = run
                .plant()
                .truth()
                .first()
                .map_or(f64::NAN, |a| a.pose.x_m - front_slot_x_m);
            let phantom_mps = (travel - moved) / duration_s;
            assert!(
                phantom_mps.abs() < 1e-4,
                "{case}: path {travel} m, truly {moved} m in {duration_s} s"
            );
            assert!(moved.abs() < 0.01, "{case}: the front axle moved {moved} m");
        }
    }

    /// Run 195 of `cfmmr campaign configs/scout.toml --set campaign.seed=12` (Case 2), its
    /// reproduce line. With (35)-(36) at every step, the law's curvature at v ~ 0 swung between
    /// +-kappa_max with the noise near the target, psi by +-0.468 rad, and the axles were asked
    /// to pivot and reverse (-0.50 m/s) until the frame folded and the run ended 1.57 m off
    /// (with today's frame it still reverses, at -0.11 m/s). With the curvature held at rest
    /// and the bend changing only as O travels, no axle is asked to reverse and the run
    /// converges.
    #[test]
    fn no_axle_reverses_at_rest_on_seed_12_run_195() {
        let run_195 = [
            "robot.mass_kg=2.034279355400739",
            "robot.inertia_kgm2=0.0272929982056893",
            "model.mass_kg=2.0",
            "model.inertia_kgm2=0.025",
            "disturbance.force_max_n=0.28566453787422774",
            "disturbance.torque_max_nm=0.014283226893711387",
            "scenario.start=[1.5441593630815293, -0.7955801487128533, -3.07487628184578]",
            "scenario.case=2",
            "scenario.seed=2726386929085270528",
            "scenario.duration_s=60.0",
        ];
        let r = run(&run_195);
        let s = &r.summary;
        assert!(s.min_axle_speed_mps >= 0.0, "{r:?}");
        assert!(s.max_axle_speed_mps <= 0.5, "{r:?}");
        assert!(s.converged, "{r:?}");
        // Every new choice off: what the run was before them.
        let mut paper = run_195.to_vec();
        paper.extend([
            "kinematic.rest_speed_mps=0",
            "kinematic.bend_rate_per_m=0",
            "kinematic.supervisor_progress_horizon_s=0",
        ]);
        let p = run(&paper);
        assert!(p.summary.min_axle_speed_mps < -0.05, "{p:?}");
    }

    /// The frame's default axial stiffness is the bent strip's chord stiffness 180 EI / (L^3
    /// psi^2) (ARCHITECTURE.md, "The frame's stiffness") at the most bent shape (35) allows,
    /// psi at kappa_max, to two significant digits: every bend the law can command is as
    /// stiff or stiffer. (500 N/m belonged to psi = 0.92 rad, which (35) cannot reach.)
    #[test]
    fn the_default_axial_stiffness_is_the_strips_at_the_largest_bend() {
        let c = scout(&[]);
        let f = &c.frame;
        let psi = cfmmr_controllers::cascade::solve_psi(c.kinematic.kappa_max_per_m, f.length_m, 2);
        let derived = 180.0 * f.bending_stiffness_nm2 / (f.length_m.powi(3) * psi * psi);
        assert!((psi - 0.4684).abs() < 1e-4, "{psi}");
        assert!((1900.0..1950.0).contains(&derived), "{derived}");
        let rounded = (derived / 100.0).round() * 100.0;
        assert_eq!(f.axial_stiffness_n_per_m, rounded, "derived {derived}");
        assert_eq!(
            cfmmr_plant::PlantParams::default()
                .frame
                .axial_stiffness_n_per_m,
            rounded
        );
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
