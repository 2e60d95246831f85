//! The CFMMR plant: n axle modules (16) coupled by compliant frames, integrated with fixed-step RK4.
//!
//! Per axle i the state is the pose (X_i, Y_i, phi_i) of the axle midpoint C_i, the forward speed v_i,
//! the yaw rate omega_i and the two wheel angles, ordered [left, right]. With (4), (5) and
//! S^T M S = diag(m, J), S^T M S_dot = 0, the reduced dynamics (16) of each axle are
//!
//! ```text
//! m v_dot     = F - b_v v     - Fc sg(v / v_s)         + dist_F + f_frame . (cos phi, sin phi)
//! J omega_dot = M - b_w omega - Mc sg(omega d / v_s)   + dist_M + m_frame
//! X_dot = v cos phi - v_lat sin phi,  Y_dot = v sin phi + v_lat cos phi,  phi_dot = omega
//! thL_dot = (v - d omega + s_L) / r_w,  thR_dot = (v + d omega + s_R) / r_w
//! ```
//!
//! with F = (tau_L + tau_R) / r_w and M = d (tau_R - tau_L) / r_w from E (4). Deviation: Coulomb friction is
//! smoothed with the sigmoid sg(x) = x / sqrt(1 + x^2), because RK4 needs a smooth right-hand side. The lateral component of the frame force
//! is carried by the nonholonomic constraint (the lambda of (1)) unless lateral slip is enabled.
//!
//! Inputs (saturated torques, disturbances, slip) are computed once per plant step and held over all RK4
//! stages and substeps. Slip is lagged by one step: it uses the wheel forces and lateral frame forces of
//! the previous step, because a slip that reacts to the torque of the same step would be an algebraic loop.
//!
//! Cost: between RK4 stages and plant steps the headings and frame angles move by far less than 0.02 rad,
//! so their sines, cosines and chord directions come from short series in the increment over an exactly
//! evaluated base angle instead of fresh `sin_cos` and `atan2` calls; they agree with the fresh values to a
//! few ulps (tested), and a larger move re-evaluates the base. This keeps a two-axle step to a few thousand
//! instructions.
//!
//! The plant is pure and deterministic: no clock, no I/O, no threads, a fixed order of operations, and all
//! buffers allocated at construction, so [`Plant::step`] allocates nothing and cannot fail. Results are
//! bit-identical for the same parameters and seed wherever the platform's f64 `sin`, `cos`, `atan2`
//! and `exp` agree (Rust's std calls the platform math library for those).

use crate::disturbance::Disturbances;
use crate::frame::{ChordBase, FRAME_RANGE_RAD, FrameElement, FrameNode, NearAngle};
use crate::geometry::{Pose, centre_pose};
use crate::params::{PlantParams, PlantParamsError};
use crate::readings::{AxleSensors, AxleTruth};
use crate::sensors::{Sensing, frame_load};

/// Gravity, for the wheels' normal load of the traction limit (m/s^2).
const GRAVITY_MPS2: f64 = 9.81;

/// Commanded wheel torques of one axle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelTorques {
    /// Left wheel torque (N m).
    pub left_nm: f64,
    /// Right wheel torque (N m).
    pub right_nm: f64,
}

/// Events the step path counted instead of failing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlantCounters {
    /// Finite wheel torque commands clamped to +-torque_max_nm.
    pub torque_saturations: u64,
    /// Non-finite wheel torque commands replaced by zero.
    pub non_finite_commands: u64,
    /// Steps whose torque slice did not have n_axles entries (missing axles got zero torque).
    pub command_length_mismatches: u64,
    /// Steps that ended with a frame outside its model's range: an axle turned more than
    /// `frame::FRAME_RANGE_RAD` from its frame's chord (a frame folding up).
    pub frame_out_of_range_steps: u64,
}

/// Index of each quantity in an axle's state array.
const X: usize = 0;
const Y: usize = 1;
const PHI: usize = 2;
const V: usize = 3;
const OMEGA: usize = 4;
const TH_L: usize = 5;
const TH_R: usize = 6;
const STATE_LEN: usize = 7;

type AxleState = [f64; STATE_LEN];

/// Inputs of one axle, held constant over a plant step.
#[derive(Debug, Clone, Copy, Default)]
struct AxleInputs {
    force_n: f64,
    moment_nm: f64,
    dist_force_n: f64,
    dist_moment_nm: f64,
    wheel_slip_mps: [f64; 2],
    lateral_slip_mps: f64,
}

/// The smooth sign x / sqrt(1 + x^2) that replaces sign() in Coulomb friction.
///
/// RK4 needs a smooth right-hand side, so Coulomb friction is smoothed. This algebraic sigmoid
/// is odd, bounded by 1, has slope 1 at 0 like tanh, and costs one square root instead of an
/// exponential (tanh was a tenth of the closed loop's time). It approaches +-1 more slowly than
/// tanh (1 - 1/(2 x^2) against 1 - 2 e^(-2x)): at 10 smoothing speeds it gives 99.5 % of the force.
#[inline]
fn smooth_sign(x: f64) -> f64 {
    x / (1.0 + x * x).sqrt()
}

/// Per-axle scratch of one right-hand-side evaluation.
#[derive(Debug, Clone, Copy, Default)]
struct NodeScratch {
    cos_phi: f64,
    sin_phi: f64,
    /// Total frame force [F_x, F_y, M] on the axle.
    frame: [f64; 3],
    /// Base for the heading's sine and cosine.
    heading: NearAngle,
    /// Base angles of the frame behind this axle (unused on the rear axle).
    chord: ChordBase,
    /// The larger end rotation from its chord of the frame behind this axle, at the last
    /// evaluation (rad; 0 on the rear axle).
    end_rotation_rad: f64,
}

/// How a right-hand-side evaluation gets its frame forces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FrameEval {
    /// The scratch already holds the frame forces at this state.
    Reuse,
    /// Compute them.
    Compute,
}

/// The right-hand side with its constants precomputed.
#[derive(Debug, Clone, Copy)]
struct Dynamics {
    inv_mass_per_kg: f64,
    inv_inertia_per_kgm2: f64,
    /// 1 / the true radius of each wheel, [left, right].
    inv_wheel_radius_per_m: [f64; 2],
    half_track_m: f64,
    viscous_force_per_mps: f64,
    viscous_torque_per_radps: f64,
    coulomb_force_n: f64,
    coulomb_torque_nm: f64,
    inv_speed_smoothing_s_per_m: f64,
    inv_yaw_smoothing_s_per_rad: f64,
    element: FrameElement,
}

impl Dynamics {
    fn new(params: &PlantParams) -> Self {
        let a = &params.axle;
        Self {
            inv_mass_per_kg: 1.0 / a.mass_kg,
            inv_inertia_per_kgm2: 1.0 / a.inertia_kgm2,
            inv_wheel_radius_per_m: a
                .wheel_radius_scale
                .map(|scale| 1.0 / (a.wheel_radius_m * scale)),
            half_track_m: a.half_track_m,
            viscous_force_per_mps: a.viscous_force_per_mps,
            viscous_torque_per_radps: a.viscous_torque_per_radps,
            coulomb_force_n: a.coulomb_force_n,
            coulomb_torque_nm: a.coulomb_torque_nm,
            inv_speed_smoothing_s_per_m: 1.0 / a.coulomb_smoothing_mps,
            // The yaw smoothing rate is the speed smoothing seen at the wheels: v_s / d.
            inv_yaw_smoothing_s_per_rad: a.half_track_m / a.coulomb_smoothing_mps,
            element: FrameElement::new(&params.frame),
        }
    }

    /// Fills each axle's heading cosine and sine and its total frame force at `states`.
    #[inline]
    fn frame_forces(
        &self,
        states: &[AxleState],
        inputs: &[AxleInputs],
        scratch: &mut [NodeScratch],
    ) {
        for (s, x) in scratch.iter_mut().zip(states) {
            let (sin_phi, cos_phi) = s.heading.sin_cos(x[PHI]);
            s.cos_phi = cos_phi;
            s.sin_phi = sin_phi;
            s.frame = [0.0; 3];
        }
        let node = |x: &AxleState, s: &NodeScratch, input: &AxleInputs| {
            let v = x[V];
            let v_lat = input.lateral_slip_mps;
            FrameNode {
                x_m: x[X],
                y_m: x[Y],
                heading_rad: x[PHI],
                vx_mps: v * s.cos_phi - v_lat * s.sin_phi,
                vy_mps: v * s.sin_phi + v_lat * s.cos_phi,
                yaw_rate_radps: x[OMEGA],
            }
        };
        let n = states.len().min(inputs.len()).min(scratch.len());
        for j in 1..n {
            let front = node(&states[j - 1], &scratch[j - 1], &inputs[j - 1]);
            let rear = node(&states[j], &scratch[j], &inputs[j]);
            let chord = self
                .element
                .chord_near(&front, &rear, &mut scratch[j - 1].chord);
            let f = self.element.forces_at(&chord, &front, &rear);
            scratch[j - 1].end_rotation_rad = chord.max_end_rotation_rad();
            for k in 0..3 {
                scratch[j - 1].frame[k] += f.on_front[k];
                scratch[j].frame[k] += f.on_rear[k];
            }
        }
    }

    /// Writes the state derivative of every axle, (16) with the frame and slip terms.
    #[inline]
    fn derivative(
        &self,
        states: &[AxleState],
        inputs: &[AxleInputs],
        scratch: &mut [NodeScratch],
        out: &mut [AxleState],
        eval: FrameEval,
    ) {
        match eval {
            FrameEval::Reuse => {}
            FrameEval::Compute => self.frame_forces(states, inputs, scratch),
        }
        let d = self.half_track_m;
        for (((o, x), input), s) in out.iter_mut().zip(states).zip(inputs).zip(scratch.iter()) {
            let v = x[V];
            let omega = x[OMEGA];
            let v_lat = input.lateral_slip_mps;
            let frame_forward_n = s.frame[0] * s.cos_phi + s.frame[1] * s.sin_phi;
            let force_n = input.force_n
                - self.viscous_force_per_mps * v
                - self.coulomb_force_n * smooth_sign(v * self.inv_speed_smoothing_s_per_m)
                + input.dist_force_n
                + frame_forward_n;
            let moment_nm = input.moment_nm
                - self.viscous_torque_per_radps * omega
                - self.coulomb_torque_nm * smooth_sign(omega * self.inv_yaw_smoothing_s_per_rad)
                + input.dist_moment_nm
                + s.frame[2];
            *o = [
                v * s.cos_phi - v_lat * s.sin_phi,
                v * s.sin_phi + v_lat * s.cos_phi,
                omega,
                force_n * self.inv_mass_per_kg,
                moment_nm * self.inv_inertia_per_kgm2,
                (v - d * omega + input.wheel_slip_mps[0]) * self.inv_wheel_radius_per_m[0],
                (v + d * omega + input.wheel_slip_mps[1]) * self.inv_wheel_radius_per_m[1],
            ];
        }
    }
}

/// The traction limit of `slip.friction_coefficient` (beyond the paper): a friction circle at
/// each wheel.
///
/// A wheel's contact transmits at most mu m g / 2 in any direction: its longitudinal force and
/// its half of the lateral force the axle holds against the frame share that circle. Where
/// their sum is over it, both are scaled back onto it together; the longitudinal rest spins the
/// wheel and the lateral rest slides the axle. (Capped apart, as before, the combined force could
/// reach sqrt(2) mu m g / 2.)
#[derive(Debug, Clone, Copy)]
struct Traction {
    /// Most force one wheel transmits: mu m g / 2 (N).
    wheel_n: f64,
}

/// What the wheels of one axle transmit under a [`Traction`] limit.
#[derive(Debug, Clone, Copy)]
struct Grip {
    /// Longitudinal forces sent, [left, right] (N).
    sent_n: [f64; 2],
    /// Longitudinal force over the circle that spins each wheel, lagged one step (N).
    spin_n: [f64; 2],
    /// Lateral force over what the wheels hold (N, signed).
    lateral_excess_n: f64,
}

impl Traction {
    /// None when there is no limit (mu = 0).
    fn new(params: &PlantParams) -> Option<Self> {
        let mu = params.slip.friction_coefficient;
        (mu > 0.0).then_some(Self {
            wheel_n: 0.5 * mu * params.axle.mass_kg * GRAVITY_MPS2,
        })
    }

    /// The share of (longitudinal `f`, lateral `half_lateral`) a wheel's circle transmits, 1 when
    /// within it.
    #[inline]
    fn share(self, f: f64, half_lateral: f64) -> f64 {
        let total = (f * f + half_lateral * half_lateral).sqrt();
        if total > self.wheel_n {
            self.wheel_n / total
        } else {
            1.0
        }
    }

    /// The wheels' forces for the longitudinal demand `wheel` (N, [left, right]) with the axle
    /// holding `lateral_n` sideways; the spin is lagged one step (from `previous`, at the same
    /// lateral force).
    fn wheels(self, previous: &[f64; 2], wheel: [f64; 2], lateral_n: f64) -> Grip {
        let half = 0.5 * lateral_n;
        let shares = wheel.map(|f| self.share(f, half));
        let spin_n = [0, 1].map(|w| previous[w] * (1.0 - self.share(previous[w], half)));
        Grip {
            sent_n: [wheel[0] * shares[0], wheel[1] * shares[1]],
            spin_n,
            lateral_excess_n: half * ((1.0 - shares[0]) + (1.0 - shares[1])),
        }
    }
}

/// Clamps a torque command to +-max, counting saturations and replacing non-finite values by zero.
#[inline]
fn saturate(command_nm: f64, max_nm: f64, counters: &mut PlantCounters) -> f64 {
    if !command_nm.is_finite() {
        counters.non_finite_commands += 1;
        0.0
    } else if command_nm.abs() > max_nm {
        counters.torque_saturations += 1;
        command_nm.clamp(-max_nm, max_nm)
    } else {
        command_nm
    }
}

/// out = x + h k, element-wise over all axles.
#[inline]
fn stage_state(out: &mut [AxleState], x: &[AxleState], h: f64, k: &[AxleState]) {
    // Flat slices let the compiler vectorise across axles.
    let flat = out.as_flattened_mut().iter_mut();
    for ((o, x), k) in flat.zip(x.as_flattened()).zip(k.as_flattened()) {
        *o = x + h * k;
    }
}

/// sum += a k, element-wise over all axles.
#[inline]
fn accumulate(sum: &mut [AxleState], a: f64, k: &[AxleState]) {
    for (s, k) in sum.as_flattened_mut().iter_mut().zip(k.as_flattened()) {
        *s += a * k;
    }
}

/// The simulated CFMMR; see the module documentation for the model.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParams,
    dynamics: Dynamics,
    state: Vec<AxleState>,
    stage: Vec<AxleState>,
    slope: Vec<AxleState>,
    slope_sum: Vec<AxleState>,
    scratch: Vec<NodeScratch>,
    inputs: Vec<AxleInputs>,
    /// Wheel forces [left, right] (N) of the previous step, for the lagged longitudinal slip.
    prev_wheel_force_n: Vec<[f64; 2]>,
    disturbances: Disturbances,
    truth: Vec<AxleTruth>,
    sensors: Vec<AxleSensors>,
    sensing: Sensing,
    counters: PlantCounters,
    step_count: u64,
    substep_s: f64,
}

impl Plant {
    /// Builds a straight train (psi = 0) whose centre point O sits at `start`, axles along its heading:
    /// C_i = O + ((n - 1) / 2 - i) L (cos h, sin h) for 0-based i, all at rest, wheel angles zero.
    pub fn new(params: &PlantParams, start: Pose, seed: u64) -> Result<Self, PlantParamsError> {
        params.validate()?;
        if !start.is_finite() {
            return Err(PlantParamsError::PoseNotFinite {
                index: 0,
                pose: start,
            });
        }
        let (sin_h, cos_h) = start.heading_rad.sin_cos();
        let half_span = 0.5 * (params.n_axles as f64 - 1.0);
        let poses: Vec<Pose> = (0..params.n_axles)
            .map(|i| {
                let offset_m = (half_span - i as f64) * params.frame.length_m;
                Pose::new(
                    start.x_m + offset_m * cos_h,
                    start.y_m + offset_m * sin_h,
                    start.heading_rad,
                )
            })
            .collect();
        Self::with_axle_poses(params, &poses, seed)
    }

    /// Builds a train from explicit axle poses (index 0 = front), all at rest, wheel angles zero.
    pub fn with_axle_poses(
        params: &PlantParams,
        poses: &[Pose],
        seed: u64,
    ) -> Result<Self, PlantParamsError> {
        params.validate()?;
        let n = params.n_axles;
        if poses.len() != n {
            return Err(PlantParamsError::PoseCount {
                expected: n,
                got: poses.len(),
            });
        }
        if let Some((index, pose)) = poses.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(PlantParamsError::PoseNotFinite { index, pose: *pose });
        }
        for (index, pair) in poses.windows(2).enumerate() {
            let distance_m = (pair[0].x_m - pair[1].x_m).hypot(pair[0].y_m - pair[1].y_m);
            if distance_m.is_nan() || distance_m <= 0.0 {
                return Err(PlantParamsError::PosesCoincide { index, distance_m });
            }
        }
        let state: Vec<AxleState> = poses
            .iter()
            .map(|p| [p.x_m, p.y_m, p.heading_rad, 0.0, 0.0, 0.0, 0.0])
            .collect();
        let mut plant = Self {
            params: *params,
            dynamics: Dynamics::new(params),
            stage: state.clone(),
            slope: state.clone(),
            slope_sum: state.clone(),
            state,
            scratch: vec![NodeScratch::default(); n],
            inputs: vec![AxleInputs::default(); n],
            prev_wheel_force_n: vec![[0.0; 2]; n],
            disturbances: Disturbances::new(&params.disturbance, n, params.dt_s, seed),
            truth: vec![AxleTruth::default(); n],
            sensors: vec![AxleSensors::default(); n],
            sensing: Sensing::new(&params.encoder, &params.odometry, &params.pose_fix, n, seed),
            counters: PlantCounters::default(),
            step_count: 0,
            substep_s: params.dt_s / f64::from(params.substeps),
        };
        plant.update_truth();
        for ((s, t), p) in plant.sensors.iter_mut().zip(&plant.truth).zip(poses) {
            *s = AxleSensors {
                counts: [0, 0],
                speed_mps: 0.0,
                yaw_rate_radps: 0.0,
                odometry: *p,
                frame_load: frame_load(&t.frame_force),
            };
        }
        Ok(plant)
    }

    /// Advances the plant by one step of `dt_s`, holding `torques` (one per axle, front first).
    ///
    /// Commands are clamped to +-torque_max_nm and non-finite ones replaced by zero, both counted. A slice
    /// of the wrong length is counted too: missing axles get zero torque and extra entries are ignored.
    /// This never panics and never allocates.
    pub fn step(&mut self, torques: &[WheelTorques]) {
        if torques.len() != self.state.len() {
            self.counters.command_length_mismatches += 1;
        }
        self.disturbances.advance();
        self.set_inputs(torques);
        // With slip off and no traction limit the lateral slip is always zero, so the frame forces
        // computed at the end of the last step are exactly those the first RK4 stage would compute;
        // reuse them.
        let slip = &self.params.slip;
        let mut first = if slip.enabled || slip.friction_coefficient > 0.0 {
            FrameEval::Compute
        } else {
            FrameEval::Reuse
        };
        for _ in 0..self.params.substeps {
            self.rk4_substep(first);
            first = FrameEval::Compute;
        }
        self.step_count += 1;
        self.update_truth();
        let folded = self
            .scratch
            .iter()
            .any(|s| s.end_rotation_rad > FRAME_RANGE_RAD);
        self.counters.frame_out_of_range_steps += u64::from(folded);
        self.update_sensors();
    }

    /// Computes this step's held inputs from the commands, the disturbances and last step's forces.
    #[inline]
    fn set_inputs(&mut self, torques: &[WheelTorques]) {
        let torque_max_nm = self.params.axle.torque_max_nm;
        let inv_r = self.dynamics.inv_wheel_radius_per_m;
        let d = self.dynamics.half_track_m;
        let slip = self.params.slip;
        let traction = Traction::new(&self.params);
        let axles = self
            .inputs
            .iter_mut()
            .zip(self.prev_wheel_force_n.iter_mut())
            .zip(self.truth.iter_mut())
            .zip(self.disturbances.values())
            .zip(self.scratch.iter())
            .enumerate();
        for (i, ((((input, prev_force), truth), dist), trig)) in axles {
            let command = torques.get(i).copied().unwrap_or_default();
            let left_nm = saturate(command.left_nm, torque_max_nm, &mut self.counters);
            let right_nm = saturate(command.right_nm, torque_max_nm, &mut self.counters);
            // The scratch still holds the heading's sine and cosine at the current state.
            let lateral_n =
                -truth.frame_force[0] * trig.sin_phi + truth.frame_force[1] * trig.cos_phi;
            let (mut wheel_slip_mps, mut lateral_slip_mps) = if slip.enabled {
                (
                    [
                        slip.longitudinal_mps_per_n * prev_force[0],
                        slip.longitudinal_mps_per_n * prev_force[1],
                    ],
                    slip.lateral_mps_per_n * lateral_n,
                )
            } else {
                ([0.0; 2], 0.0)
            };
            let (force_n, moment_nm) = if inv_r[0] == inv_r[1] && traction.is_none() {
                // One radius: the arithmetic of the single-radius model, bit for bit.
                *prev_force = [left_nm * inv_r[0], right_nm * inv_r[0]];
                (
                    (left_nm + right_nm) * inv_r[0],
                    d * (right_nm - left_nm) * inv_r[0],
                )
            } else {
                let wheel = [left_nm * inv_r[0], right_nm * inv_r[1]];
                let grip = traction.map(|t| t.wheels(prev_force, wheel, lateral_n));
                *prev_force = wheel;
                let sent = grip.map_or(wheel, |g| g.sent_n);
                if let Some(g) = grip {
                    wheel_slip_mps[0] += slip.longitudinal_mps_per_n * g.spin_n[0];
                    wheel_slip_mps[1] += slip.longitudinal_mps_per_n * g.spin_n[1];
                    lateral_slip_mps += slip.lateral_mps_per_n * g.lateral_excess_n;
                }
                (sent[0] + sent[1], d * (sent[1] - sent[0]))
            };
            if slip.enabled || traction.is_some() {
                let clamp = |s: f64| s.clamp(-slip.max_slip_mps, slip.max_slip_mps);
                wheel_slip_mps = wheel_slip_mps.map(clamp);
                lateral_slip_mps = clamp(lateral_slip_mps);
            }
            *input = AxleInputs {
                force_n,
                moment_nm,
                dist_force_n: dist[0],
                dist_moment_nm: dist[1],
                wheel_slip_mps,
                lateral_slip_mps,
            };
            truth.applied_torque_nm = [left_nm, right_nm];
            truth.disturbance_force_n = dist[0];
            truth.disturbance_torque_nm = dist[1];
            truth.lateral_slip_mps = lateral_slip_mps;
        }
    }

    /// One classic RK4 substep of length dt_s / substeps.
    #[inline]
    fn rk4_substep(&mut self, first: FrameEval) {
        let h = self.substep_s;
        let dy = &self.dynamics;
        let (x, stage, k, sum) = (
            &mut self.state,
            &mut self.stage,
            &mut self.slope,
            &mut self.slope_sum,
        );
        dy.derivative(x, &self.inputs, &mut self.scratch, k, first);
        sum.copy_from_slice(k);
        stage_state(stage, x, 0.5 * h, k);
        dy.derivative(
            stage,
            &self.inputs,
            &mut self.scratch,
            k,
            FrameEval::Compute,
        );
        accumulate(sum, 2.0, k);
        stage_state(stage, x, 0.5 * h, k);
        dy.derivative(
            stage,
            &self.inputs,
            &mut self.scratch,
            k,
            FrameEval::Compute,
        );
        accumulate(sum, 2.0, k);
        stage_state(stage, x, h, k);
        dy.derivative(
            stage,
            &self.inputs,
            &mut self.scratch,
            k,
            FrameEval::Compute,
        );
        let h6 = h / 6.0;
        let flat = x.as_flattened_mut().iter_mut();
        for ((x, s), k) in flat.zip(sum.as_flattened()).zip(k.as_flattened()) {
            *x += h6 * (s + k);
        }
    }

    /// Copies the state and the frame forces at it into the ground truth.
    ///
    /// This leaves `scratch` holding the frame forces at the current state, which the next step's first
    /// RK4 stage may reuse.
    fn update_truth(&mut self) {
        self.dynamics
            .frame_forces(&self.state, &self.inputs, &mut self.scratch);

        for ((t, x), s) in self.truth.iter_mut().zip(&self.state).zip(&self.scratch) {
            t.pose = Pose::new(x[X], x[Y], x[PHI]);
            t.speed_mps = x[V];
            t.yaw_rate_radps = x[OMEGA];
            t.wheel_angle_rad = [x[TH_L], x[TH_R]];
            t.frame_force = s.frame;
        }
    }

    /// Reads the encoders and integrates the odometry (`crate::sensors`).
    fn update_sensors(&mut self) {
        self.sensing
            .update(&mut self.sensors, &self.truth, self.params.dt_s);
    }

    /// Ground truth per axle (index 0 = front), as of the last step.
    pub fn truth(&self) -> &[AxleTruth] {
        &self.truth
    }

    /// Sensor readings per axle (index 0 = front), as of the last step.
    pub fn sensors(&self) -> &[AxleSensors] {
        &self.sensors
    }

    /// Simulated time: step_count * dt_s, computed rather than accumulated (s).
    pub fn time_s(&self) -> f64 {
        self.step_count as f64 * self.params.dt_s
    }

    /// Number of steps taken since construction.
    pub fn step_count(&self) -> u64 {
        self.step_count
    }

    /// Saturation and bad-command counts since construction.
    pub fn counters(&self) -> PlantCounters {
        self.counters
    }

    /// Number of axles n.
    pub fn n_axles(&self) -> usize {
        self.state.len()
    }

    /// The validated parameters the plant was built with.
    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// True pose of the centre point O (midpoint of the front and rear axles).
    pub fn truth_centre(&self) -> Pose {
        match (self.truth.first(), self.truth.last()) {
            (Some(front), Some(rear)) => centre_pose(front.pose, rear.pose),
            _ => Pose::default(),
        }
    }

    /// Pose of the centre point O according to the axles' odometry.
    pub fn odometry_centre(&self) -> Pose {
        match (self.sensors.first(), self.sensors.last()) {
            (Some(front), Some(rear)) => centre_pose(front.odometry, rear.odometry),
            _ => Pose::default(),
        }
    }

    /// Kinetic energy of the axles plus the strain energy of the frames (J).
    pub fn mechanical_energy_j(&self) -> f64 {
        let a = &self.params.axle;
        let kinetic: f64 = self
            .state
            .iter()
            .map(|x| 0.5 * a.mass_kg * x[V] * x[V] + 0.5 * a.inertia_kgm2 * x[OMEGA] * x[OMEGA])
            .sum();
        let node = |x: &AxleState| FrameNode {
            x_m: x[X],
            y_m: x[Y],
            heading_rad: x[PHI],
            ..FrameNode::default()
        };
        let strain: f64 = self
            .state
            .windows(2)
            .map(|pair| {
                self.dynamics
                    .element
                    .energy_j(&node(&pair[0]), &node(&pair[1]))
            })
            .sum();
        kinetic + strain
    }
}

#[cfg(test)]
mod tests;
