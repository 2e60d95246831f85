//! What one plant step yields for each axle: its ground truth and its sensors' readings.

use crate::geometry::Pose;

/// Ground truth of one axle after a step; only telemetry should see it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxleTruth {
    /// Pose of the axle midpoint C_i; the heading is unwrapped (it accumulates whole turns).
    pub pose: Pose,
    /// Forward speed v_i (m/s).
    pub speed_mps: f64,
    /// Yaw rate omega_i (rad/s).
    pub yaw_rate_radps: f64,
    /// Wheel angles [left, right] (rad).
    pub wheel_angle_rad: [f64; 2],
    /// Total frame force on this axle: [F_x N, F_y N, M N m], global frame, at the current state.
    pub frame_force: [f64; 3],
    /// Lateral slip velocity of the axle during the last step (m/s), along (-sin phi, cos phi).
    pub lateral_slip_mps: f64,
    /// Wheel torques [left, right] applied during the last step, after saturation (N m).
    pub applied_torque_nm: [f64; 2],
    /// Forward disturbance force during the last step (N).
    pub disturbance_force_n: f64,
    /// Yaw disturbance moment during the last step (N m).
    pub disturbance_torque_nm: f64,
}

/// What the sensors of one axle report after a step; this is all a controller may see.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxleSensors {
    /// Encoder counts [left, right], floor(theta * CPR / 2 pi) of the true wheel angle.
    pub counts: [i64; 2],
    /// Forward speed from the count increments over the last step (m/s).
    pub speed_mps: f64,
    /// Yaw rate from the count increments over the last step (rad/s).
    pub yaw_rate_radps: f64,
    /// Dead-reckoned pose from the count increments, starting at the true initial pose.
    pub odometry: Pose,
    /// Strain-gauge frame load sqrt(F_x^2 + F_y^2 + M^2) of the true frame force on this axle
    /// (mixed units: N and N m added as numbers).
    pub frame_load: f64,
}
