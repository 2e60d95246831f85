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
//!
//! A train of three or more axles (`crate::train`) is regulated by its front axle, which leads: the
//! same three cases feed back the front axle's pose (ideal, integrated from its measured
//! velocities, or measured), every axle's reference is re-anchored at every step to the path the
//! leader laid (so in Cases 2 and 3 the references follow measured motion, not an open-loop
//! integration), and the path starts as the measured shape of the train. The followers advance
//! along it by the leader's commanded travel (`crate::train::FOLLOW_SLACK_M`), and the train parks
//! within `PARK_RADIUS_M` of its front slot: otherwise the frame's forces nudge a measured leader
//! forward, the references follow and the train creeps past its target.

use crate::axle::AxleMeasurement;
use crate::cascade::{AxleReference, BendLimit, Cascade, bent_shape};
use crate::geometry::{Pose, centre_pose, wrap_angle};
use crate::kinematic::{KinematicCommand, KinematicLimits, PolarError};
use crate::supervisor::{KinematicController, KinematicOutput, SupervisorParams};
use crate::train::{FollowTheLeader, TrainCounters, front_slot, lined_up};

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
    /// Beyond the paper: two axles' bend changes by at most this much per metre O travels
    /// (`crate::cascade::BendLimit`, rad/m); 0 is the paper's (35) at every step.
    pub bend_rate_per_m: f64,
    /// The layer's period (s).
    pub dt_s: f64,
}

/// Within this lateral distance (m) and heading (rad) of the target's line a train counts as
/// lined up on it at the start (no staging).
const LINED_UP_M: f64 = 0.01;
const LINED_UP_RAD: f64 = 0.02;

/// A train parks within this distance of its front slot (`SupervisorParams::park_radius_m`).
const PARK_RADIUS_M: f64 = 0.005;

/// How the axles' references are made from the law's command.
#[derive(Debug, Clone)]
enum Generator {
    /// Two axles: the paper's cascade (35)-(36); the law regulates O.
    Cascade(Cascade),
    /// Three or more: follow-the-leader; the law regulates the front axle toward its slot.
    Train {
        follow: FollowTheLeader,
        /// O's target (the front axle's slot is the law's).
        target: Pose,
    },
}

/// The kinematic layer of one run: the fed-back pose, the supervised law and the axles'
/// reference generator.
#[derive(Debug, Clone)]
pub struct KinematicLayer {
    feedback: Feedback,
    frame_length_m: f64,
    controller: KinematicController,
    generator: Generator,
}

/// When the reference poses a step writes are to be taken by the axles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Anchor {
    /// The first step: every axle starts (18) at its pose.
    Start,
    /// A train: every axle takes its pose at every step (the path's pose at its offset).
    Every,
    /// Two axles after the start: the poses are the start shape, (18) integrates on its own.
    Held,
}

/// One step of the kinematic layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LayerOutput {
    /// The law's output.
    pub law: KinematicOutput,
    /// The pose the law regulated: O for two axles; O of the references for a train (the law
    /// regulates its front axle).
    pub pose: Pose,
    /// O's target.
    pub target: Pose,
    /// The polar error (6) of `pose` against `target` (the law's own for two axles).
    pub err: PolarError,
    /// psi of (35) for two axles; for a train, the mean bending half-angle of its references,
    /// (phi_1 - phi_n) / (2 (n - 1)).
    pub psi_rad: f64,
    /// When the axles take the reference poses written.
    pub anchor: Anchor,
}

impl KinematicLayer {
    /// A layer regulating O to `target`. Parameters must have been validated.
    pub fn new(p: &LayerParams, target: Pose) -> Self {
        let (controller, generator) = if p.n_axles <= 2 {
            (
                KinematicController::new(p.limits, p.supervisor, target),
                Generator::Cascade({
                    let c = Cascade::new(p.frame_length_m, p.n_axles, p.psi_filter_s);
                    if p.bend_rate_per_m > 0.0 {
                        c.with_bend_limit(BendLimit {
                            v_max_mps: p.limits.v_max_mps,
                            rate_per_m: p.bend_rate_per_m,
                        })
                    } else {
                        c
                    }
                }),
            )
        } else {
            let sup = SupervisorParams {
                final_straight_m: (p.n_axles - 1) as f64 * p.frame_length_m,
                park_radius_m: PARK_RADIUS_M.min(p.supervisor.done_radius_m),
                ..p.supervisor
            };
            let front = front_slot(target, p.frame_length_m, p.n_axles);
            // The curvature's hold at rest (`KinematicLimits::rest_speed_mps`) is for the two
            // axles' bend: a train's references follow the path its leader laid and never see
            // the leader's curvature at rest, and the hold slowed the leader's last centimetres
            // (a campaign of trains: 94.9 % converged with it at 0.01 m/s, 95.7 % without).
            let limits = KinematicLimits {
                rest_speed_mps: 0.0,
                ..p.limits
            };
            (
                KinematicController::new(limits, sup, front),
                Generator::Train {
                    follow: FollowTheLeader::new(
                        p.n_axles,
                        p.frame_length_m,
                        p.limits.kappa_max_per_m,
                    ),
                    target,
                },
            )
        };
        Self {
            feedback: Feedback {
                case: p.case,
                dt_s: p.dt_s,
                pose: None,
                last_cmd: KinematicCommand::default(),
            },
            frame_length_m: p.frame_length_m,
            controller,
            generator,
        }
    }

    /// The supervised kinematic controller.
    pub fn controller(&self) -> &KinematicController {
        &self.controller
    }

    /// The interaction case.
    pub fn case(&self) -> Case {
        self.feedback.case
    }

    /// The follow-the-leader counters (zero for two axles).
    pub fn train_counters(&self) -> TrainCounters {
        match &self.generator {
            Generator::Cascade(_) => TrainCounters::default(),
            Generator::Train { follow, .. } => follow.counters(),
        }
    }

    /// A train's leader travel so far, the arc length of the path it laid (m); none for two
    /// axles.
    pub fn leader_travel_m(&self) -> Option<f64> {
        match &self.generator {
            Generator::Cascade(_) => None,
            Generator::Train { follow, .. } => Some(follow.path().head_s_m()),
        }
    }

    /// One step from the axles' measurements: writes each axle's reference velocities into
    /// `refs` and reference poses into `poses` (taken by the axles as `anchor` says).
    pub fn step(
        &mut self,
        axles: &[AxleMeasurement],
        refs: &mut [AxleReference],
        poses: &mut [Pose],
    ) -> LayerOutput {
        let first = self.feedback.pose.is_none();
        let controller = &mut self.controller;
        match &mut self.generator {
            Generator::Cascade(cascade) => {
                let pose = self
                    .feedback
                    .next(measured_centre(axles), || measured_centre_velocity(axles));
                let mut law = controller.step(pose, self.feedback.dt_s);
                // The command O is given: the law's, or what the bend allows of it.
                law.cmd = cascade.step(&law.cmd, self.feedback.dt_s, refs);
                self.feedback.last_cmd = law.cmd;
                let psi_rad = cascade.psi_rad();
                if first {
                    bent_shape(pose, psi_rad, self.frame_length_m, poses);
                }
                LayerOutput {
                    law,
                    pose,
                    target: controller.target(),
                    err: law.err,
                    psi_rad,
                    anchor: if first { Anchor::Start } else { Anchor::Held },
                }
            }
            Generator::Train { follow, target } => {
                let front = axles.first().copied().unwrap_or_default();
                let leader = self
                    .feedback
                    .next(front.pose, || (front.speed_mps, front.yaw_rate_radps));
                if first {
                    for (p, a) in poses.iter_mut().zip(axles) {
                        *p = a.pose;
                    }
                    if lined_up(poses, controller.target(), LINED_UP_M, LINED_UP_RAD) {
                        controller.waive_staging();
                    }
                    follow.start(poses);
                }
                let law = controller.step(leader, self.feedback.dt_s);
                self.feedback.last_cmd = law.cmd;
                follow.step(leader, &law.cmd, self.feedback.dt_s, refs, poses);
                let (f, r) = match (poses.first(), poses.last()) {
                    (Some(f), Some(r)) => (*f, *r),
                    _ => (leader, leader),
                };
                let pose = centre_pose(f, r);
                let bends = poses.len().saturating_sub(1).max(1) as f64;
                LayerOutput {
                    law,
                    pose,
                    target: *target,
                    err: PolarError::of(pose, *target),
                    psi_rad: 0.5 * wrap_angle(f.heading_rad - r.heading_rad) / bends,
                    anchor: if first { Anchor::Start } else { Anchor::Every },
                }
            }
        }
    }
}

/// The least time (s) a train of three or more axles standing in `shape` (front first) needs to
/// reach `target`: its staging manoeuvre at the supervisor's speed, then the straight drive in
/// to the front slot at v_max (the law's final approach is slower still). None for two axles,
/// whose law needs no staging.
pub fn train_least_time_s(p: &LayerParams, target: Pose, shape: &[Pose]) -> Option<f64> {
    let layer = KinematicLayer::new(p, target);
    if !matches!(layer.generator, Generator::Train { .. }) {
        return None;
    }
    let c = &layer.controller;
    let front = shape.first().copied().unwrap_or_default();
    let v_max = p.limits.v_max_mps;
    if lined_up(shape, c.target(), LINED_UP_M, LINED_UP_RAD) {
        return Some(front.distance_m(c.target()) / v_max);
    }
    let staging = c.staging_path_length_m(front)?;
    Some(staging / p.supervisor.speed_mps + c.staging_pose().distance_m(c.target()) / v_max)
}

/// The pose the law regulates, fed back by the interaction case.
#[derive(Debug, Clone)]
struct Feedback {
    case: Case,
    dt_s: f64,
    pose: Option<Pose>,
    last_cmd: KinematicCommand,
}

impl Feedback {
    /// This step's pose from `measured` (the regulated point as measured) and, evaluated only
    /// by the case that feeds it back, its measured speed and yaw rate.
    fn next(&mut self, measured: Pose, velocity: impl FnOnce() -> (f64, f64)) -> Pose {
        let pose = match (self.pose, self.case) {
            (None, _) | (_, Case::PositionFeedback) => measured,
            (Some(p), Case::IdealKinematics) => {
                p.advance_arc(self.last_cmd.v_mps, self.last_cmd.phi_dot_radps, self.dt_s)
            }
            (Some(p), Case::VelocityFeedback) => {
                let (v, w) = velocity();
                p.advance_arc(v, w, self.dt_s)
            }
        };
        self.pose = Some(pose);
        pose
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
            bend_rate_per_m: 0.0,
            dt_s: 0.001,
        };
        let mut layer = KinematicLayer::new(&params, Pose::new(1.0, 0.5, 0.0));
        let mut refs = [AxleReference::default(); 2];
        let mut poses = [Pose::default(); 2];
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
        let first = layer.step(&axles, &mut refs, &mut poses);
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
        let second = layer.step(&moved, &mut refs, &mut poses);
        let expected =
            first
                .pose
                .advance_arc(first.law.cmd.v_mps, first.law.cmd.phi_dot_radps, 0.001);
        assert_eq!(second.pose, expected);
    }
}
