//! One axle's robust controller as a node step: its sensor sample and its newest reference in,
//! its wheel torques out.

use super::{CountSpeeds, pose, xyh};
use crate::config::{Config, ConfigLoadError};
use crate::wire::{AxleReferenceMsg, SensorSample, TorqueCommand};
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::{AxleController, AxleMeasurement};
use cfmmr_controllers::cascade::AxleReference;

/// One axle's robust controller as a node step.
#[derive(Debug)]
pub struct AxleStep {
    index: usize,
    controller: AxleController,
    reference: AxleReference,
    reference_stamp_ns: u64,
    started: bool,
    /// The last `axle_controller.speed_window_steps` samples' steps and counts (a ring, sized
    /// once): the speeds are taken over the window.
    window: Vec<(u64, [i64; 2])>,
    window_next: usize,
    speeds: CountSpeeds,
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
            window: Vec::with_capacity(config.axle_controller.speed_window_steps as usize),
            window_next: 0,
            speeds: CountSpeeds::new(config),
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

    /// A cycle held safe, when the reference is stale (the kinematic node is late or gone): zero
    /// torque, so friction brakes the axle, and the reference (18) not advanced on old
    /// velocities. The command is fresh, so the plant's watchdog does not also trip.
    pub fn hold(&self, s: &SensorSample, now_ns: u64) -> TorqueCommand {
        self.command(s, now_ns, 0.0, 0.0)
    }

    /// One step from the axle's own sensor sample, at monotonic time `now_ns` (0 in-process).
    pub fn step(&mut self, s: &SensorSample, now_ns: u64) -> TorqueCommand {
        let (speed_mps, yaw_rate_radps) = self.window_speeds(s);
        let m = AxleMeasurement {
            pose: pose(s.odometry),
            speed_mps,
            yaw_rate_radps,
            frame_load: s.frame_load,
        };
        let (cmd, diag) = self.controller.step(&self.reference, &m);
        TorqueCommand {
            error: diag.error,
            velocity_error: diag.velocity_error,
            xi_sq: diag.xi_sq,
            ..self.command(s, now_ns, cmd.left_nm, cmd.right_nm)
        }
    }

    /// The speeds over the window ending at `s` (the sample's own with a window of one, or
    /// before a second sample), and `s` taken into the window.
    ///
    /// Beyond the paper (`axle_controller.speed_window_steps`): (29) multiplies the velocity
    /// error by K ||xi||^2 (up to 400 N per m/s at the xi clamp), and one step's count noise is
    /// about 24 mm/s at 5 counts; over w steps the counts' increments telescope, the noise falls
    /// w-fold for a lag of w/2 steps.
    fn window_speeds(&mut self, s: &SensorSample) -> (f64, f64) {
        let capacity = self.window.capacity();
        if capacity <= 1 {
            return (s.speed_mps, s.yaw_rate_radps);
        }
        // The oldest entry is the one about to be overwritten, once the ring is full.
        let oldest = if self.window.len() < capacity {
            self.window.first().copied()
        } else {
            self.window.get(self.window_next).copied()
        };
        let speeds = self.speeds.since(s, oldest);
        if self.window.len() < capacity {
            self.window.push((s.step, s.counts));
        } else if let Some(slot) = self.window.get_mut(self.window_next) {
            *slot = (s.step, s.counts);
        }
        self.window_next = (self.window_next + 1) % capacity;
        speeds
    }

    /// The command of torques `left_nm`, `right_nm` for sensor sample `s`: its step and stamps,
    /// the reference (18) after the cycle and the controller's counters so far.
    fn command(&self, s: &SensorSample, now_ns: u64, left_nm: f64, right_nm: f64) -> TorqueCommand {
        let c = self.controller.counters();
        TorqueCommand {
            step: s.step,
            sim_time_s: s.sim_time_s,
            stamp_ns: s.stamp_ns.min(self.reference_stamp_ns),
            axle: self.index as u64,
            left_nm,
            right_nm,
            reference_after: xyh(self.controller.reference()),
            counters: [c.torque_saturations, c.xi_clamps, c.rejected_inputs],
            acted_ns: now_ns,
            ..TorqueCommand::default()
        }
    }
}
