//! The kinematic layer as a node step: the sensor samples of every axle in, one reference per
//! axle and the layer's status out.

use super::{pose, xyh};
use crate::config::{Config, ConfigLoadError};
use crate::wire::{AxleReferenceMsg, KinematicStatus, SensorSample};
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::AxleMeasurement;
use cfmmr_controllers::cascade::AxleReference;
use cfmmr_controllers::interaction::{KinematicLayer, LayerParams};
use cfmmr_controllers::supervisor::{ManoeuvreCause, Mode};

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
