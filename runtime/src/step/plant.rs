//! The plant as a node step: sensor samples and ground truth out, the kinematic status and every
//! axle's torques in; the run summary, fed step by step, and the plant's watchdog, which puts an
//! axle whose commands went stale into safe stop.

use super::{plant_xyh, pose, to_plant, xyh};
use crate::config::{Config, ConfigLoadError};
use crate::wire::{AxleTruthWire, KinematicStatus, SensorSample, TorqueCommand, TruthSample};
use cfmmr_controllers::Pose;
use cfmmr_plant::{Plant, WheelTorques};
use cfmmr_telemetry::summary::{StepObservation, SummaryBuilder};
use serde::{Deserialize, Serialize};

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
    frame_length_m: f64,
    /// The target heading's bits and its (sin, cos), kept across steps: the target rarely moves.
    target_trig: (u64, f64, f64),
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
            frame_length_m: config.frame.length_m,
            target_trig: (0f64.to_bits(), 0.0, 1.0),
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
        let truth_centre = plant_xyh(self.plant.truth_centre());
        let max_axle_offset_m = self.max_axle_offset_m(pose(s.target));
        self.summary.observe(&StepObservation {
            time_s: k as f64 * self.plant_dt_s,
            v_mps: s.v_mps,
            kappa_per_m: s.kappa_per_m,
            kinematic_error: s.err,
            truth_centre,
            odometry_centre: plant_xyh(self.plant.odometry_centre()),
            reference_centre: xyh(reference_centre),
            target: s.target,
            axle_v_max_mps: s.axle_v_max_mps,
            axle_v_min_mps: s.axle_v_min_mps,
            axle_kappa_max_per_m: s.axle_kappa_max_per_m,
            heading_error_rad: cfmmr_controllers::wrap_angle(truth_centre[2] - s.target[2]),
            max_axle_offset_m,
        });
    }

    /// The largest distance of any axle (ground truth) from its slot in the straight train
    /// centred on `target` (m).
    fn max_axle_offset_m(&mut self, target: Pose) -> f64 {
        let n = self.plant.n_axles();
        if self.target_trig.0 != target.heading_rad.to_bits() {
            let (s, c) = target.heading_rad.sin_cos();
            self.target_trig = (target.heading_rad.to_bits(), s, c);
        }
        let (_, s, c) = self.target_trig;
        self.plant
            .truth()
            .iter()
            .enumerate()
            .map(|(i, a)| {
                // Axle i's slot: (n - 1 - 2 i) L / 2 ahead of the target along its heading.
                let along = 0.5 * self.frame_length_m * (n as f64 - 1.0 - 2.0 * i as f64);
                let dx = a.pose.x_m - target.x_m - along * c;
                let dy = a.pose.y_m - target.y_m - along * s;
                dx * dx + dy * dy
            })
            .fold(0.0, f64::max)
            // One square root of the largest square, not a `hypot` per axle and step.
            .sqrt()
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
