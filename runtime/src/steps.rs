//! The step functions of the three node kinds, over wire messages. Both drivers call exactly
//! these: the in-process closed loop (`closed_loop`) passes the messages by value, the processes
//! (`node`) pass them over iceoryx2. That is what makes a lockstep run equal `simulate` bit for bit.
//!
//! A step function is pure apart from its own state: it never reads a clock (stamps come in as
//! arguments), never allocates after construction and never fails.

use crate::config::{Config, ConfigLoadError};
use crate::wire::{
    AxleReferenceMsg, AxleTruthWire, KinematicStatus, SensorSample, TorqueCommand, TruthSample,
    pose, xyh,
};
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::{AxleController, AxleMeasurement};
use cfmmr_controllers::cascade::AxleReference;
use cfmmr_controllers::interaction::{KinematicLayer, LayerParams};
use cfmmr_controllers::supervisor::{ManoeuvreCause, Mode};
use cfmmr_plant::{Plant, WheelTorques};
use cfmmr_telemetry::summary::{StepObservation, SummaryBuilder};
use serde::{Deserialize, Serialize};

fn to_plant(p: Pose) -> cfmmr_plant::Pose {
    cfmmr_plant::Pose {
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: p.heading_rad,
    }
}

fn plant_xyh(p: cfmmr_plant::Pose) -> [f64; 3] {
    [p.x_m, p.y_m, p.heading_rad]
}

/// The Dubins words, by the code carried in [`KinematicStatus::manoeuvre_path`].
pub const PATH_WORDS: [&str; 6] = ["LSL", "LSR", "RSL", "RSR", "RLR", "LRL"];

/// The kinematic layer as a node step: sensors of every axle in, one reference per axle and the
/// layer's status out.
#[derive(Debug)]
pub struct KinematicStep {
    layer: KinematicLayer,
    measurements: Vec<AxleMeasurement>,
    references: Vec<AxleReference>,
    init_poses: Vec<Pose>,
    started: bool,
}

impl KinematicStep {
    /// The kinematic layer of a validated config.
    pub fn new(config: &Config) -> Result<Self, ConfigLoadError> {
        let n = config.robot.n_axles;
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
        Ok(Self {
            layer,
            measurements: vec![AxleMeasurement::default(); n],
            references: vec![AxleReference::default(); n],
            init_poses: vec![Pose::default(); n],
            started: false,
        })
    }

    /// The layer (for its counters and manoeuvre log).
    pub fn layer(&self) -> &KinematicLayer {
        &self.layer
    }

    /// One step from the sensor samples of every axle (front first, all of one plant step);
    /// writes one reference per axle into `out`.
    pub fn step(
        &mut self,
        sensors: &[SensorSample],
        out: &mut [AxleReferenceMsg],
    ) -> KinematicStatus {
        for (m, s) in self.measurements.iter_mut().zip(sensors) {
            *m = AxleMeasurement {
                pose: pose(s.odometry),
                speed_mps: s.speed_mps,
                yaw_rate_radps: s.yaw_rate_radps,
                frame_load: s.frame_load,
            };
        }
        let (step, sim_time_s, stamp_ns) = sensors
            .first()
            .map_or((0, 0.0, 0), |s| (s.step, s.sim_time_s, s.stamp_ns));
        let o = self.layer.step(&self.measurements, &mut self.references);
        let init = !self.started;
        if init {
            self.layer
                .initial_references(o.pose, o.psi_rad, &mut self.init_poses);
            self.started = true;
        }
        for (i, ((msg, r), p)) in out
            .iter_mut()
            .zip(&self.references)
            .zip(&self.init_poses)
            .enumerate()
        {
            *msg = AxleReferenceMsg {
                step,
                sim_time_s,
                stamp_ns,
                axle: i as u64,
                v_mps: r.v_mps,
                omega_radps: r.omega_radps,
                init: u64::from(init),
                // Every message carries the start shape: a real-time axle that missed the first
                // reference still starts (18) from it.
                init_pose: xyh(*p),
            };
        }
        let controller = self.layer.controller();
        let c = controller.counters();
        let mut status = KinematicStatus {
            step,
            sim_time_s,
            stamp_ns,
            v_mps: o.law.cmd.v_mps,
            kappa_per_m: o.law.cmd.kappa_per_m,
            phi_dot_radps: o.law.cmd.phi_dot_radps,
            err: [o.law.err.e_m, o.law.err.theta_rad, o.law.err.alpha_rad],
            pose: xyh(o.pose),
            target: xyh(controller.target()),
            psi_rad: o.psi_rad,
            mode: u64::from(o.law.mode == Mode::Manoeuvre),
            counters: [
                u64::from(c.manoeuvres),
                u64::from(c.non_conforming_starts),
                u64::from(c.no_progress),
                c.singular_denominator_steps,
                c.inside_circle_steps,
                c.speed_clamp_steps,
                c.curvature_clamp_steps,
            ],
            ..KinematicStatus::default()
        };
        if o.law.started.is_some()
            && let Some(m) = controller.manoeuvre_log().last()
        {
            status.manoeuvre_started = 1;
            status.manoeuvre_time_s = m.time_s;
            status.manoeuvre_cause = match m.cause {
                ManoeuvreCause::NonConformingStart => 0,
                ManoeuvreCause::NoProgress => 1,
            };
            status.manoeuvre_path =
                PATH_WORDS.iter().position(|w| *w == m.path).unwrap_or(0) as u64;
            status.manoeuvre_length_m = m.length_m;
            status.manoeuvre_from = xyh(m.from);
            status.manoeuvre_staging = xyh(m.staging);
        }
        status
    }
}

/// One axle's robust controller as a node step.
#[derive(Debug)]
pub struct AxleStep {
    index: usize,
    controller: AxleController,
    reference: AxleReference,
    reference_stamp_ns: u64,
    started: bool,
}

impl AxleStep {
    /// Axle `index` (0 = front) of a validated config.
    pub fn new(config: &Config, index: usize) -> Result<Self, ConfigLoadError> {
        let controller = AxleController::new(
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
        Ok(Self {
            index,
            controller,
            reference: AxleReference::default(),
            reference_stamp_ns: 0,
            started: false,
        })
    }

    /// Takes a new reference; the first of a run (or the first this axle hears) also restarts (18)
    /// at its bent-shape pose.
    pub fn on_reference(&mut self, r: &AxleReferenceMsg) {
        if r.init != 0 || !self.started {
            self.controller.set_reference(pose(r.init_pose));
            self.started = true;
        }
        self.reference = AxleReference {
            v_mps: r.v_mps,
            omega_radps: r.omega_radps,
        };
        self.reference_stamp_ns = r.stamp_ns;
    }

    /// One step from the axle's own sensor sample, at monotonic time `now_ns` (0 in-process).
    pub fn step(&mut self, s: &SensorSample, now_ns: u64) -> TorqueCommand {
        let m = AxleMeasurement {
            pose: pose(s.odometry),
            speed_mps: s.speed_mps,
            yaw_rate_radps: s.yaw_rate_radps,
            frame_load: s.frame_load,
        };
        let (cmd, diag) = self.controller.step(&self.reference, &m);
        let c = self.controller.counters();
        TorqueCommand {
            step: s.step,
            sim_time_s: s.sim_time_s,
            stamp_ns: s.stamp_ns.min(self.reference_stamp_ns),
            axle: self.index as u64,
            left_nm: cmd.left_nm,
            right_nm: cmd.right_nm,
            reference_after: xyh(self.controller.reference()),
            error: diag.error,
            velocity_error: diag.velocity_error,
            xi_sq: diag.xi_sq,
            counters: [c.torque_saturations, c.xi_clamps, c.rejected_inputs],
            acted_ns: now_ns,
        }
    }
}

/// What the plant's watchdog did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct WatchdogCounters {
    /// Times an axle went into safe stop (its torque command was too old).
    pub safe_stops: u64,
    /// Axle-steps spent in safe stop.
    pub safe_stop_steps: u64,
    /// Times an axle left safe stop because fresh commands arrived.
    pub recoveries: u64,
}

/// The plant as a node step, with the run summary and the watchdog.
#[derive(Debug)]
pub struct PlantStep {
    plant: Plant,
    summary: SummaryBuilder,
    torques: Vec<WheelTorques>,
    torque_step: Vec<Option<u64>>,
    torque_stamp_ns: Vec<u64>,
    safe_stop: Vec<bool>,
    references_after: Vec<[f64; 3]>,
    axle_counters: Vec<[u64; 3]>,
    kinematic: Option<KinematicStatus>,
    manoeuvres: Vec<KinematicStatus>,
    watchdog_limit_steps: u64,
    watchdog: WatchdogCounters,
    plant_dt_s: f64,
}

impl PlantStep {
    /// The plant of a validated config, from `start`.
    pub fn new(config: &Config, start: Pose) -> Result<Self, ConfigLoadError> {
        let params = config.plant_params();
        let n = params.n_axles;
        let plant = Plant::new(&params, to_plant(start), config.scenario.seed).map_err(|e| {
            ConfigLoadError::Invalid {
                key: "robot".into(),
                value: "?".into(),
                allowed: e.to_string(),
            }
        })?;
        let limits = config.kinematic_limits();
        let axle_every = u64::from(config.rates.plant_hz / config.rates.axle_hz);
        Ok(Self {
            plant,
            summary: SummaryBuilder::new(limits.v_max_mps, limits.kappa_max_per_m),
            torques: vec![WheelTorques::default(); n],
            torque_step: vec![None; n],
            torque_stamp_ns: vec![0; n],
            safe_stop: vec![false; n],
            references_after: vec![[0.0; 3]; n],
            axle_counters: vec![[0; 3]; n],
            kinematic: None,
            manoeuvres: Vec::with_capacity(config.kinematic.supervisor_max_manoeuvres as usize),
            watchdog_limit_steps: u64::from(config.plant.watchdog_periods) * axle_every,
            watchdog: WatchdogCounters::default(),
            plant_dt_s: config.plant_dt_s(),
        })
    }

    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The current plant step k.
    pub fn step_count(&self) -> u64 {
        self.plant.step_count()
    }

    /// The sensor samples at the current step, stamped `stamp_ns` (front first).
    pub fn sensors(&self, stamp_ns: u64, out: &mut [SensorSample]) {
        let k = self.plant.step_count();
        let t = k as f64 * self.plant_dt_s;
        for (i, (o, s)) in out.iter_mut().zip(self.plant.sensors()).enumerate() {
            *o = SensorSample {
                step: k,
                sim_time_s: t,
                stamp_ns,
                axle: i as u64,
                counts: s.counts,
                speed_mps: s.speed_mps,
                yaw_rate_radps: s.yaw_rate_radps,
                odometry: plant_xyh(s.odometry),
                frame_load: s.frame_load,
            };
        }
    }

    /// Ground truth at the current step.
    pub fn truth(&self, stamp_ns: u64) -> TruthSample {
        let k = self.plant.step_count();
        let mut t = TruthSample {
            step: k,
            sim_time_s: k as f64 * self.plant_dt_s,
            stamp_ns,
            n_axles: self.plant.n_axles() as u64,
            centre: plant_xyh(self.plant.truth_centre()),
            odometry_centre: plant_xyh(self.plant.odometry_centre()),
            safe_stop_mask: self
                .safe_stop
                .iter()
                .enumerate()
                .filter(|(_, s)| **s)
                .fold(0, |m, (i, _)| m | (1u64 << (i as u64 % 64))),
            safe_stops: self.watchdog.safe_stops,
            ..TruthSample::default()
        };
        for (age, s) in t.data_age_ns.iter_mut().zip(&self.torque_stamp_ns) {
            *age = if *s == 0 {
                0
            } else {
                stamp_ns.saturating_sub(*s)
            };
        }
        for (w, a) in t.axles.iter_mut().zip(self.plant.truth()) {
            *w = AxleTruthWire {
                pose: plant_xyh(a.pose),
                speed_mps: a.speed_mps,
                yaw_rate_radps: a.yaw_rate_radps,
                frame_force: a.frame_force,
                lateral_slip_mps: a.lateral_slip_mps,
                applied_torque_nm: a.applied_torque_nm,
            };
        }
        t
    }

    /// Takes the kinematic layer's status (newest wins); records a manoeuvre it reports.
    pub fn on_kinematic(&mut self, s: &KinematicStatus) {
        if s.manoeuvre_started != 0 && self.manoeuvres.len() < self.manoeuvres.capacity() {
            self.manoeuvres.push(*s);
        }
        self.kinematic = Some(*s);
    }

    /// Takes one axle's torque command (newest wins).
    pub fn on_torque(&mut self, t: &TorqueCommand) {
        let Some(i) = usize::try_from(t.axle)
            .ok()
            .filter(|i| *i < self.torques.len())
        else {
            return;
        };
        self.torques[i] = WheelTorques {
            left_nm: t.left_nm,
            right_nm: t.right_nm,
        };
        self.torque_step[i] = Some(t.step);
        self.torque_stamp_ns[i] = t.stamp_ns;
        self.references_after[i] = t.reference_after;
        self.axle_counters[i] = t.counters;
    }

    /// Observes step k for the summary, applies the watchdog, and integrates to k + 1.
    pub fn advance(&mut self) {
        let k = self.plant.step_count();
        self.observe(k);
        self.apply_watchdog(k);
        self.plant.step(&self.torques);
    }

    /// A torque command older than `watchdog_periods` axle periods puts its axle into safe stop:
    /// zero torque, so friction brakes the wheels. Fresh commands lift it.
    fn apply_watchdog(&mut self, k: u64) {
        for ((t, seen), stopped) in self
            .torques
            .iter_mut()
            .zip(&self.torque_step)
            .zip(self.safe_stop.iter_mut())
        {
            let stale = seen.is_none_or(|s| k.saturating_sub(s) > self.watchdog_limit_steps);
            if stale {
                *t = WheelTorques::default();
                // Before an axle's first command it simply waits; only a command gone stale counts.
                if seen.is_some() {
                    self.watchdog.safe_stop_steps += 1;
                    if !*stopped {
                        self.watchdog.safe_stops += 1;
                    }
                }
            } else if *stopped {
                self.watchdog.recoveries += 1;
            }
            // Only a command gone stale is a safe stop (not the wait for an axle's first command).
            *stopped = stale && seen.is_some();
        }
    }

    fn observe(&mut self, k: u64) {
        let Some(s) = self.kinematic else { return };
        let n = self.references_after.len();
        let reference_centre = cfmmr_controllers::centre_pose(
            pose(self.references_after[0]),
            pose(self.references_after[n - 1]),
        );
        self.summary.observe(&StepObservation {
            time_s: k as f64 * self.plant_dt_s,
            v_mps: s.v_mps,
            kappa_per_m: s.kappa_per_m,
            kinematic_error: s.err,
            truth_centre: plant_xyh(self.plant.truth_centre()),
            odometry_centre: plant_xyh(self.plant.odometry_centre()),
            reference_centre: xyh(reference_centre),
            target: s.target,
        });
    }

    /// The watchdog's counters.
    pub fn watchdog(&self) -> WatchdogCounters {
        self.watchdog
    }

    /// The run summary so far.
    pub fn summary(&self) -> cfmmr_telemetry::summary::RunSummary {
        self.summary.summary()
    }

    /// The newest kinematic status.
    pub fn kinematic(&self) -> Option<&KinematicStatus> {
        self.kinematic.as_ref()
    }

    /// The kinematic statuses that reported a manoeuvre, in order.
    pub fn manoeuvres(&self) -> &[KinematicStatus] {
        &self.manoeuvres
    }

    /// The newest counters of every axle controller.
    pub fn axle_counters(&self) -> &[[u64; 3]] {
        &self.axle_counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        match Config::from_toml_str("", "default", &["plant.watchdog_periods=3".to_owned()]) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        }
    }

    fn torque(axle: u64, step: u64) -> TorqueCommand {
        TorqueCommand {
            axle,
            step,
            left_nm: 0.5,
            right_nm: 0.5,
            ..TorqueCommand::default()
        }
    }

    #[test]
    fn watchdog_stops_an_axle_with_stale_commands_and_resumes_on_fresh_ones() {
        let mut p = match PlantStep::new(&config(), Pose::default()) {
            Ok(p) => p,
            Err(e) => panic!("{e}"),
        };
        // Fresh commands for both axles: no safe stop.
        for k in 0..10 {
            p.on_torque(&torque(0, k));
            p.on_torque(&torque(1, k));
            p.advance();
        }
        assert_eq!(p.watchdog(), WatchdogCounters::default());
        // Axle 1 (index 1) falls silent: after 3 periods its command is stale.
        for k in 10..20 {
            p.on_torque(&torque(0, k));
            p.advance();
        }
        let w = p.watchdog();
        assert_eq!(w.safe_stops, 1, "{w:?}");
        // Steps 13..19 judged stale: the command of step 9 is more than 3 steps old from k = 13.
        assert_eq!(w.safe_stop_steps, 7, "{w:?}");
        assert_eq!(
            p.plant().truth()[1].applied_torque_nm,
            [0.0, 0.0],
            "safe stop applies zero torque"
        );
        assert!(p.plant().truth()[0].applied_torque_nm[0] > 0.0);
        // Fresh commands again.
        p.on_torque(&torque(0, 20));
        p.on_torque(&torque(1, 20));
        p.advance();
        assert_eq!(p.watchdog().recoveries, 1);
        assert!(p.plant().truth()[1].applied_torque_nm[0] > 0.0);
    }
}
