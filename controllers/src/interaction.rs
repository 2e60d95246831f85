//! The three controller interaction structures of Sect. V.B, and the kinematic layer that combines
//! the pose they feed back, the kinematic controller and the cascade.
//!
//! - Case 1: the kinematic law is driven by ideal unicycle kinematics: it integrates its own
//!   command; the robot's measured positions and velocities reach only the axle controllers.
//! - Case 2: the measured velocities of O also drive the kinematic law: it integrates them
//!   (speed cos(Psi) (v_1 + v_n) / 2 with Psi = (phi_1 - phi_n) / 2, yaw rate (omega_1 + omega_n) / 2);
//!   positions reach only the axle controllers.
//! - Case 3: the measured (odometric) position of O drives the kinematic law; velocities reach only
//!   the axle controllers.
//!
//! In every case the pose starts at O's odometric pose at t = 0 and each axle's reference (18)
//! starts in the bent shape of psi(0) around it.

use crate::axle::AxleMeasurement;
use crate::cascade::{AxleReference, Cascade, bent_shape};
use crate::geometry::{Pose, centre_pose, wrap_angle};
use crate::kinematic::{KinematicCommand, KinematicLimits};
use crate::supervisor::{KinematicController, KinematicOutput, SupervisorParams};

/// A controller interaction structure of Sect. V.B.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// Case 1: ideal unicycle kinematics drive the kinematic law.
    IdealKinematics,
    /// Case 2: measured velocities drive the kinematic law.
    VelocityFeedback,
    /// Case 3: measured positions drive the kinematic law.
    PositionFeedback,
}

impl Case {
    /// The case from its number in the paper, 1 to 3.
    pub fn from_number(n: u8) -> Option<Self> {
        match n {
            1 => Some(Self::IdealKinematics),
            2 => Some(Self::VelocityFeedback),
            3 => Some(Self::PositionFeedback),
            _ => None,
        }
    }

    /// The case's number in the paper.
    pub fn number(self) -> u8 {
        match self {
            Self::IdealKinematics => 1,
            Self::VelocityFeedback => 2,
            Self::PositionFeedback => 3,
        }
    }
}

/// The measured centre pose of O from the front and rear axles' odometry.
pub fn measured_centre(axles: &[AxleMeasurement]) -> Pose {
    match (axles.first(), axles.last()) {
        (Some(f), Some(r)) => centre_pose(f.pose, r.pose),
        _ => Pose::default(),
    }
}

/// The measured speed and yaw rate of O from the front and rear axles.
pub fn measured_centre_velocity(axles: &[AxleMeasurement]) -> (f64, f64) {
    match (axles.first(), axles.last()) {
        (Some(f), Some(r)) => {
            let half_psi = 0.5 * wrap_angle(f.pose.heading_rad - r.pose.heading_rad);
            (
                half_psi.cos() * 0.5 * (f.speed_mps + r.speed_mps),
                0.5 * (f.yaw_rate_radps + r.yaw_rate_radps),
            )
        }
        _ => (0.0, 0.0),
    }
}

/// Parameters of a [`KinematicLayer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LayerParams {
    /// The interaction structure.
    pub case: Case,
    /// The law's limits.
    pub limits: KinematicLimits,
    /// The supervisor's parameters.
    pub supervisor: SupervisorParams,
    /// Frame length L of (35) (m).
    pub frame_length_m: f64,
    /// Number of axles.
    pub n_axles: usize,
    /// Time constant of the psi_dot filter (s).
    pub psi_filter_s: f64,
    /// The layer's period (s).
    pub dt_s: f64,
}

/// The kinematic layer of one run: the fed-back pose of O, the supervised law and the cascade.
#[derive(Debug, Clone)]
pub struct KinematicLayer {
    case: Case,
    dt_s: f64,
    frame_length_m: f64,
    pose: Option<Pose>,
    last_cmd: KinematicCommand,
    controller: KinematicController,
    cascade: Cascade,
}

/// One step of the kinematic layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LayerOutput {
    /// The law's output.
    pub law: KinematicOutput,
    /// The pose of O the law regulated.
    pub pose: Pose,
    /// psi of (35) for the command.
    pub psi_rad: f64,
}

impl KinematicLayer {
    /// A layer regulating to `target`. Parameters must have been validated.
    pub fn new(p: &LayerParams, target: Pose) -> Self {
        Self {
            case: p.case,
            dt_s: p.dt_s,
            frame_length_m: p.frame_length_m,
            pose: None,
            last_cmd: KinematicCommand::default(),
            controller: KinematicController::new(p.limits, p.supervisor, target),
            cascade: Cascade::new(p.frame_length_m, p.n_axles, p.psi_filter_s),
        }
    }

    /// The supervised kinematic controller.
    pub fn controller(&self) -> &KinematicController {
        &self.controller
    }

    /// The interaction case.
    pub fn case(&self) -> Case {
        self.case
    }

    /// One step from the axles' measurements: writes each axle's reference velocities into `refs`.
    pub fn step(&mut self, axles: &[AxleMeasurement], refs: &mut [AxleReference]) -> LayerOutput {
        let measured = measured_centre(axles);
        let pose = match (self.pose, self.case) {
            (None, _) | (_, Case::PositionFeedback) => measured,
            (Some(p), Case::IdealKinematics) => {
                p.advance_arc(self.last_cmd.v_mps, self.last_cmd.phi_dot_radps, self.dt_s)
            }
            (Some(p), Case::VelocityFeedback) => {
                let (v, w) = measured_centre_velocity(axles);
                p.advance_arc(v, w, self.dt_s)
            }
        };
        self.pose = Some(pose);
        let law = self.controller.step(pose, self.dt_s);
        self.last_cmd = law.cmd;
        self.cascade.step(&law.cmd, self.dt_s, refs);
        LayerOutput {
            law,
            pose,
            psi_rad: self.cascade.psi_rad(),
        }
    }

    /// The axle reference poses (18) start from: the bent shape of `psi_rad` around `centre`.
    pub fn initial_references(&self, centre: Pose, psi_rad: f64, out: &mut [Pose]) {
        bent_shape(centre, psi_rad, self.frame_length_m, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_numbers_round_trip() {
        for n in 1..=3 {
            assert_eq!(Case::from_number(n).map(Case::number), Some(n));
        }
        assert_eq!(Case::from_number(0), None);
        assert_eq!(Case::from_number(4), None);
    }

    #[test]
    fn centre_velocity_uses_cos_psi() {
        let f = AxleMeasurement {
            pose: Pose::new(0.2, 0.0, 0.3),
            speed_mps: 0.4,
            yaw_rate_radps: 1.0,
            frame_load: 0.0,
        };
        let r = AxleMeasurement {
            pose: Pose::new(-0.2, 0.0, -0.3),
            speed_mps: 0.2,
            yaw_rate_radps: 0.5,
            frame_load: 0.0,
        };
        let (v, w) = measured_centre_velocity(&[f, r]);
        assert!((v - 0.3f64.cos() * 0.3).abs() < 1e-15);
        assert!((w - 0.75).abs() < 1e-15);
    }

    #[test]
    fn case_1_ignores_measured_positions_after_the_start() {
        let limits = KinematicLimits {
            radius_m: 0.35,
            ..Default::default()
        };
        let params = LayerParams {
            case: Case::IdealKinematics,
            limits,
            supervisor: SupervisorParams::default(),
            frame_length_m: 0.35,
            n_axles: 2,
            psi_filter_s: 0.05,
            dt_s: 0.001,
        };
        let mut layer = KinematicLayer::new(&params, Pose::new(1.0, 0.5, 0.0));
        let mut refs = [AxleReference::default(); 2];
        let axles = [
            AxleMeasurement {
                pose: Pose::new(0.175, 0.0, 0.0),
                ..Default::default()
            },
            AxleMeasurement {
                pose: Pose::new(-0.175, 0.0, 0.0),
                ..Default::default()
            },
        ];
        let first = layer.step(&axles, &mut refs);
        assert_eq!(first.pose, Pose::new(0.0, 0.0, 0.0));
        let moved = [
            AxleMeasurement {
                pose: Pose::new(5.0, 5.0, 1.0),
                ..axles[0]
            },
            AxleMeasurement {
                pose: Pose::new(4.0, 5.0, 1.0),
                ..axles[1]
            },
        ];
        let second = layer.step(&moved, &mut refs);
        let expected =
            first
                .pose
                .advance_arc(first.law.cmd.v_mps, first.law.cmd.phi_dot_radps, 0.001);
        assert_eq!(second.pose, expected);
    }
}
