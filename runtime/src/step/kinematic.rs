//! The kinematic layer as a node step: the sensor samples of every axle in, one reference per
//! axle and the layer's status out.

use super::{CountSpeeds, pose, xyh};
use crate::config::{Config, ConfigLoadError};
use crate::wire::{AxleReferenceMsg, KinematicStatus, SensorSample};
use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::AxleMeasurement;
use cfmmr_controllers::cascade::AxleReference;
use cfmmr_controllers::interaction::{Anchor, KinematicLayer};
use cfmmr_controllers::supervisor::Mode;

/// The Dubins words, by the code carried in [`KinematicStatus::manoeuvre_path`].
pub const PATH_WORDS: [&str; 6] = ["LSL", "LSR", "RSL", "RSR", "RLR", "LRL"];

/// `AxleReferenceMsg::init` on the first reference of a run: (18) starts at `init_pose`.
pub const INIT_START: u64 = 1;
/// `AxleReferenceMsg::init` of a train's references: the axle takes `init_pose` at every step.
pub const INIT_ANCHOR: u64 = 2;

/// Below this speed an axle reference's curvature |omega / v| is that of a turn in place.
const V_TINY_MPS: f64 = 1e-9;

/// The extremes of one step's axle references.
#[derive(Debug, Clone, Copy)]
struct AxleBounds {
    v_max_mps: f64,
    v_min_mps: f64,
    kappa_max_per_m: f64,
}

impl Default for AxleBounds {
    fn default() -> Self {
        Self {
            v_max_mps: f64::NEG_INFINITY,
            v_min_mps: f64::INFINITY,
            kappa_max_per_m: 0.0,
        }
    }
}

impl AxleBounds {
    fn take(&mut self, r: &AxleReference) {
        self.v_max_mps = self.v_max_mps.max(r.v_mps);
        self.v_min_mps = self.v_min_mps.min(r.v_mps);
        let kappa = if r.omega_radps == 0.0 {
            0.0
        } else {
            r.omega_radps.abs() / r.v_mps.abs().max(V_TINY_MPS)
        };
        // NaN propagates as a violation.
        self.kappa_max_per_m = if kappa.is_nan() {
            f64::NAN
        } else {
            self.kappa_max_per_m.max(kappa)
        };
    }
}

/// The kinematic layer as a node step: sensors of every axle in, one reference per axle and the
/// layer's status out.
#[derive(Debug)]
pub struct KinematicStep {
    layer: KinematicLayer,
    measurements: Vec<AxleMeasurement>,
    references: Vec<AxleReference>,
    poses: Vec<Pose>,
    /// Each axle's plant step and counts at the last step, for the speeds over the period.
    ///
    /// A kinematic layer slower than the plant sees one sample in k: the last step's speed,
    /// whose count noise (about 24 mm/s at 5 counts) Case 2 then integrated over k steps, a
    /// random walk (0.13 rad of heading in 30 s at 100 Hz). Over the whole period the
    /// increments telescope: what the encoders say the axle moved in it.
    last_counts: Vec<Option<(u64, [i64; 2])>>,
    speeds: CountSpeeds,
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
        let layer = KinematicLayer::new(&config.layer_params(case), config.target_pose());
        Ok(Self {
            layer,
            measurements: vec![AxleMeasurement::default(); n],
            references: vec![AxleReference::default(); n],
            poses: vec![Pose::default(); n],
            last_counts: vec![None; n],
            speeds: CountSpeeds::new(config),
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
        for ((m, s), last) in self
            .measurements
            .iter_mut()
            .zip(sensors)
            .zip(self.last_counts.iter_mut())
        {
            let (speed_mps, yaw_rate_radps) = self.speeds.since(s, *last);
            if last.is_none_or(|(step, _)| s.step > step) {
                *last = Some((s.step, s.counts));
            }
            *m = AxleMeasurement {
                pose: pose(s.odometry),
                speed_mps,
                yaw_rate_radps,
                frame_load: s.frame_load,
            };
        }
        let (step, sim_time_s, stamp_ns) = sensors
            .first()
            .map_or((0, 0.0, 0), |s| (s.step, s.sim_time_s, s.stamp_ns));
        let o = self
            .layer
            .step(&self.measurements, &mut self.references, &mut self.poses);
        let init = match o.anchor {
            Anchor::Start => INIT_START,
            Anchor::Every => INIT_ANCHOR,
            Anchor::Held => 0,
        };
        let mut bounds = AxleBounds::default();
        for (i, ((msg, r), p)) in out
            .iter_mut()
            .zip(&self.references)
            .zip(&self.poses)
            .enumerate()
        {
            bounds.take(r);
            *msg = AxleReferenceMsg {
                step,
                sim_time_s,
                stamp_ns,
                axle: i as u64,
                v_mps: r.v_mps,
                omega_radps: r.omega_radps,
                init,
                // Two axles: every message carries the start shape, so a real-time axle that
                // missed the first reference still starts (18) from it. A train: the path's pose.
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
            err: [o.err.e_m, o.err.theta_rad, o.err.alpha_rad],
            pose: xyh(o.pose),
            target: xyh(o.target),
            psi_rad: o.psi_rad,
            mode: match o.law.mode {
                Mode::Law => 0,
                Mode::Manoeuvre => 1,
                Mode::Parked => 2,
            },
            counters: [
                u64::from(c.manoeuvres),
                u64::from(c.non_conforming_starts),
                u64::from(c.no_progress),
                c.singular_denominator_steps,
                c.inside_circle_steps,
                c.speed_clamp_steps,
                c.curvature_clamp_steps,
            ],
            axle_v_max_mps: bounds.v_max_mps,
            axle_v_min_mps: bounds.v_min_mps,
            axle_kappa_max_per_m: bounds.kappa_max_per_m,
            reference_clamps: self.layer.train_counters().curvature_clamps,
            ..KinematicStatus::default()
        };
        if o.law.started.is_some()
            && let Some(m) = controller.manoeuvre_log().last()
        {
            status.manoeuvre_started = 1;
            status.manoeuvre_time_s = m.time_s;
            status.manoeuvre_cause = m.cause.code();
            status.manoeuvre_path =
                PATH_WORDS.iter().position(|w| *w == m.path).unwrap_or(0) as u64;
            status.manoeuvre_length_m = m.length_m;
            status.manoeuvre_from = xyh(m.from);
            status.manoeuvre_staging = xyh(m.staging);
        }
        status
    }
}
