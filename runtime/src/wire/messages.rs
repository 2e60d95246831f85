//! The messages themselves: one `#[repr(C)]` struct per kind of sample, with its layout asserted
//! at compile time and its `ros2msg` schema, field by field in struct order.

use super::{AnySample, MAX_AXLES, WireMessage};
use iceoryx2::prelude::ZeroCopySend;

/// What one axle's encoders and frame-load sensor report at a plant step (topic `sensors/<i>`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::SensorSample")]
pub struct SensorSample {
    /// Plant step k.
    pub step: u64,
    /// Simulated time k / plant_hz (s).
    pub sim_time_s: f64,
    /// Monotonic time the plant published this sample (ns).
    pub stamp_ns: u64,
    /// Axle index (0 = front).
    pub axle: u64,
    /// Encoder counts [left, right].
    pub counts: [i64; 2],
    /// Forward speed from the encoders (m/s).
    pub speed_mps: f64,
    /// Yaw rate from the encoders (rad/s).
    pub yaw_rate_radps: f64,
    /// Odometric pose [x_m, y_m, heading_rad].
    pub odometry: [f64; 3],
    /// Frame load ||F_K,i||.
    pub frame_load: f64,
}

/// Ground truth of one axle, inside [`TruthSample`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::AxleTruth")]
pub struct AxleTruthWire {
    /// Pose [x_m, y_m, heading_rad].
    pub pose: [f64; 3],
    /// Forward speed (m/s).
    pub speed_mps: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate_radps: f64,
    /// Frame force on the axle [Fx N, Fy N, M N m].
    pub frame_force: [f64; 3],
    /// Lateral slip speed (m/s).
    pub lateral_slip_mps: f64,
    /// Torques the plant applied [left, right] (N m).
    pub applied_torque_nm: [f64; 2],
}

/// Ground truth of the whole robot at a plant step (topic `truth`, for telemetry only).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::TruthSample")]
pub struct TruthSample {
    /// Plant step k.
    pub step: u64,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Monotonic publish time (ns).
    pub stamp_ns: u64,
    /// Number of axles in use.
    pub n_axles: u64,
    /// O by ground truth.
    pub centre: [f64; 3],
    /// O by odometry.
    pub odometry_centre: [f64; 3],
    /// Per axle; slots past `n_axles` are zero.
    pub axles: [AxleTruthWire; MAX_AXLES],
    /// Per axle, the data age at actuation of the torque this step applies: publish time minus
    /// the stamp of the plant sample the torque descends from (ns); 0 before a first command.
    pub data_age_ns: [u64; MAX_AXLES],
    /// Bit i set: axle i is in safe stop (the watchdog found its command stale).
    pub safe_stop_mask: u64,
    /// Times any axle went into safe stop so far.
    pub safe_stops: u64,
}

/// One axle's reference from the kinematic layer (topic `reference/<i>`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::AxleReference")]
pub struct AxleReferenceMsg {
    /// Plant step of the sensor sample the kinematic layer used.
    pub step: u64,
    /// Simulated time of that sample (s).
    pub sim_time_s: f64,
    /// Stamp of that sample (ns).
    pub stamp_ns: u64,
    /// Axle index (0 = front).
    pub axle: u64,
    /// Reference speed v_r,i of (36) (m/s).
    pub v_mps: f64,
    /// Reference yaw rate omega_r,i of (36) (rad/s).
    pub omega_radps: f64,
    /// 1 on the first reference of a run: the axle's reference (18) starts at `init_pose`; 2 for
    /// a train's references, whose `init_pose` the axle takes at every step; 0 otherwise.
    pub init: u64,
    /// Two axles: the bent shape of psi(0) for this axle; a train: the pose on the leader's path
    /// at this axle's offset [x_m, y_m, heading_rad].
    pub init_pose: [f64; 3],
}

/// The kinematic layer's state after a step (topic `kinematic`): what the plant needs for the
/// run summary, and the supervisor's counters and newest manoeuvre.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::KinematicStatus")]
pub struct KinematicStatus {
    /// Plant step of the sensor sample used.
    pub step: u64,
    /// Simulated time of that sample (s).
    pub sim_time_s: f64,
    /// Stamp of that sample (ns).
    pub stamp_ns: u64,
    /// Commanded v (m/s).
    pub v_mps: f64,
    /// Commanded kappa (1/m).
    pub kappa_per_m: f64,
    /// Commanded phi_dot (rad/s).
    pub phi_dot_radps: f64,
    /// Polar error (6) [e_m, theta_rad, alpha_rad].
    pub err: [f64; 3],
    /// Pose of O the law regulated.
    pub pose: [f64; 3],
    /// Target (frame R).
    pub target: [f64; 3],
    /// psi of (35) (rad).
    pub psi_rad: f64,
    /// 0 law, 1 manoeuvre, 2 parked (a train on its target).
    pub mode: u64,
    /// Counters: manoeuvres, non-conforming starts, no-progress, singular steps, inside-circle
    /// steps, speed clamps, curvature clamps.
    pub counters: [u64; 7],
    /// 1 when a manoeuvre started at this step; the fields below describe it.
    pub manoeuvre_started: u64,
    /// Time of the manoeuvre (s).
    pub manoeuvre_time_s: f64,
    /// Cause: 0 non-conforming start, 1 no progress, 2 a train's staging.
    pub manoeuvre_cause: u64,
    /// Dubins word: 0 LSL, 1 LSR, 2 RSL, 3 RSR, 4 RLR, 5 LRL.
    pub manoeuvre_path: u64,
    /// Path length (m).
    pub manoeuvre_length_m: f64,
    /// Start pose of the manoeuvre.
    pub manoeuvre_from: [f64; 3],
    /// Staging pose.
    pub manoeuvre_staging: [f64; 3],
    /// The largest reference speed v_r,i of any axle at this step (m/s).
    pub axle_v_max_mps: f64,
    /// The smallest (m/s).
    pub axle_v_min_mps: f64,
    /// The largest reference curvature |omega_r,i / v_r,i| of any axle (1/m; 1e9 |omega| for an
    /// axle asked to turn at v = 0).
    pub axle_kappa_max_per_m: f64,
    /// A train's axle references whose measured path curvature was clamped to kappa_max, so far.
    pub reference_clamps: u64,
}

/// One axle's wheel torques (topic `torque/<i>`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::TorqueCommand")]
pub struct TorqueCommand {
    /// Plant step of the sensor sample the torque descends from.
    pub step: u64,
    /// Simulated time of that sample (s).
    pub sim_time_s: f64,
    /// Stamp of the oldest plant sample it descends from (ns): data age = apply time - stamp.
    pub stamp_ns: u64,
    /// Axle index (0 = front).
    pub axle: u64,
    /// Left wheel torque (N m).
    pub left_nm: f64,
    /// Right wheel torque (N m).
    pub right_nm: f64,
    /// The axle's reference pose (18) after this step.
    pub reference_after: [f64; 3],
    /// Tracking error (20) [e_X, e_Y, e_phi].
    pub error: [f64; 3],
    /// Velocity error (23) [e_v, e_omega].
    pub velocity_error: [f64; 2],
    /// ||xi||^2 after the stability clamp.
    pub xi_sq: f64,
    /// Counters: torque saturations, xi clamps, rejected inputs.
    pub counters: [u64; 3],
    /// Monotonic time the axle controller computed this torque (ns; 0 in-process).
    pub acted_ns: u64,
}

/// One loop cycle's timing (topic `timing/<node>`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::LoopTiming")]
pub struct LoopTiming {
    /// Loop count of the node.
    pub cycle: u64,
    /// Plant step of the newest input used.
    pub step: u64,
    /// Monotonic time the cycle woke (ns).
    pub stamp_ns: u64,
    /// Actual minus intended wake time (ns); 0 in lockstep.
    pub wake_latency_ns: i64,
    /// Execution time of the cycle (ns).
    pub exec_ns: u64,
    /// Cycles that ended past their deadline, so far.
    pub overruns: u64,
    /// Cycles skipped by the `skip` policy, so far.
    pub skipped: u64,
    /// Input samples the node's guard refused so far (non-finite, out of order, wrong axle).
    pub rejected: u64,
    /// Cycles the node held its output safe so far because an input was stale (an axle with no
    /// fresh reference holds zero torque). Appended in protocol 2: absent (zero) before.
    pub stale_inputs: u64,
    /// Simulated time of `step` (s), to plot the loop's timing against the run's time.
    /// Appended in protocol 3: absent (zero) before, and zero for the OS baseline.
    pub sim_time_s: f64,
}

/// A node of the run ended, as its supervisor saw it (topic `supervisor/exits`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::NodeExit")]
pub struct NodeExit {
    /// When the supervisor noticed (CLOCK_MONOTONIC ns).
    pub stamp_ns: u64,
    /// The node: 0 plant, 1 kinematic, 2 + i axle i.
    pub node: u64,
    /// Its process id.
    pub pid: u64,
    /// Its exit code, or -1 when a signal ended it.
    pub exit_code: i64,
    /// The signal that ended it, or 0.
    pub signal: i64,
}

/// A bridge's estimate of another host's CLOCK_MONOTONIC (topic `clock`, on the bridge's own
/// host only): what its NTP-style exchanges with that host's bridge over Zenoh measured. A stamp
/// `s` of the peer is `s - offset_ns` on this host's clock (with the drift since `stamp_ns`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("cfmmr::ClockOffset")]
pub struct ClockOffset {
    /// This host's CLOCK_MONOTONIC the offset is given at (when it was published, ns).
    pub stamp_ns: u64,
    /// The peer: the low 64 bits of its bridge's Zenoh id.
    pub peer: u64,
    /// 1 when the peer is the run's host (the plant publishes there): the clock of the run's
    /// epoch; 0 otherwise.
    pub run_host: u64,
    /// The peer's clock minus this host's at `stamp_ns` (ns).
    pub offset_ns: i64,
    /// Half the round trip of the exchange the estimate rests on: the offset is within this of
    /// the truth whatever the asymmetry of the two ways (ns).
    pub uncertainty_ns: u64,
    /// The smallest round trip of the exchanges in the estimate's window (ns).
    pub round_trip_ns: u64,
    /// How fast the offset changes: the peer's clock against this host's (ns per s, ppb).
    pub drift_ppb: f64,
    /// Exchanges answered so far.
    pub exchanges: u64,
}

impl ClockOffset {
    /// The offset at this host's time `now_ns`, with the drift since the estimate (ns).
    pub fn offset_at(&self, now_ns: u64) -> i64 {
        let since_s = (now_ns as i64).wrapping_sub(self.stamp_ns as i64) as f64 * 1e-9;
        self.offset_ns + (self.drift_ppb * since_s).round() as i64
    }

    /// A stamp of the peer's clock on this host's, at this host's time `now_ns`; 0 (no stamp)
    /// stays 0. An offset within its uncertainty of zero is taken as zero: as far as the
    /// exchanges can tell the clocks agree (two hosts on one machine), and stamps cross
    /// unchanged, bit for bit.
    pub fn to_local(&self, peer_stamp_ns: u64, now_ns: u64) -> u64 {
        let offset = self.offset_at(now_ns);
        if peer_stamp_ns == 0 || offset.unsigned_abs() <= self.uncertainty_ns {
            return peer_stamp_ns;
        }
        (peer_stamp_ns as i64).wrapping_sub(offset).max(1) as u64
    }
}

/// Bytes a [`TextBlob`] holds.
pub const TEXT_BLOB_BYTES: usize = 32 * 1024;

/// A low-rate text message (UTF-8, e.g. JSON) in a fixed-size sample: the plant's run summary at
/// its end (topic `summary`). Longer texts are cut, and `truncated` says so.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cfmmr::TextBlob")]
pub struct TextBlob {
    /// CLOCK_MONOTONIC ns when it was sent.
    pub stamp_ns: u64,
    /// Bytes of `text` in use.
    pub len: u64,
    /// 1 when the text did not fit.
    pub truncated: u64,
    /// The text, `len` bytes of it.
    pub text: [u8; TEXT_BLOB_BYTES],
}

impl Default for TextBlob {
    fn default() -> Self {
        Self {
            stamp_ns: 0,
            len: 0,
            truncated: 0,
            text: [0; TEXT_BLOB_BYTES],
        }
    }
}

impl TextBlob {
    /// `text` in a blob, cut at a character boundary if it is too long.
    pub fn new(stamp_ns: u64, text: &str) -> Self {
        let mut end = text.len().min(TEXT_BLOB_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut b = Self {
            stamp_ns,
            len: end as u64,
            truncated: u64::from(end < text.len()),
            ..Self::default()
        };
        b.text[..end].copy_from_slice(&text.as_bytes()[..end]);
        b
    }

    /// The text it holds (empty if it is not UTF-8).
    pub fn as_str(&self) -> &str {
        let len = (self.len as usize).min(TEXT_BLOB_BYTES);
        std::str::from_utf8(&self.text[..len]).unwrap_or_default()
    }
}

// Layout: no padding, sizes fixed (field order and size are part of the protocol).
const _: () = assert!(size_of::<SensorSample>() == 12 * 8);
const _: () = assert!(size_of::<AxleTruthWire>() == 11 * 8);
const _: () = assert!(size_of::<TruthSample>() == 12 * 8 + MAX_AXLES * 12 * 8);
const _: () = assert!(size_of::<AxleReferenceMsg>() == 10 * 8);
const _: () = assert!(size_of::<KinematicStatus>() == 39 * 8);
const _: () = assert!(size_of::<TorqueCommand>() == 19 * 8);
const _: () = assert!(size_of::<LoopTiming>() == 10 * 8);
const _: () = assert!(size_of::<NodeExit>() == 5 * 8);
const _: () = assert!(size_of::<ClockOffset>() == 8 * 8);
const _: () = assert!(align_of::<TruthSample>() == 8 && align_of::<KinematicStatus>() == 8);

// SAFETY (all impls below): each struct is #[repr(C)], Copy, and made only of u64, i64 and f64
// fields or arrays of them (or of AxleTruthWire, itself such a struct); its size is asserted above.
unsafe impl WireMessage for SensorSample {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/SensorSample";
    const SCHEMA: &'static str = "uint64 step\nfloat64 sim_time_s\nuint64 stamp_ns\nuint64 axle\nint64[2] counts\nfloat64 speed_mps\nfloat64 yaw_rate_radps\nfloat64[3] odometry\nfloat64 frame_load\n";
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Sensor(self)
    }
}

unsafe impl WireMessage for TruthSample {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/TruthSample";
    const SCHEMA: &'static str = "uint64 step\nfloat64 sim_time_s\nuint64 stamp_ns\nuint64 n_axles\nfloat64[3] centre\nfloat64[3] odometry_centre\nAxleTruth[16] axles\nuint64[16] data_age_ns\nuint64 safe_stop_mask\nuint64 safe_stops\n================================================================================\nMSG: cfmmr/AxleTruth\nfloat64[3] pose\nfloat64 speed_mps\nfloat64 yaw_rate_radps\nfloat64[3] frame_force\nfloat64 lateral_slip_mps\nfloat64[2] applied_torque_nm\n";
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Truth(self)
    }
}

unsafe impl WireMessage for AxleReferenceMsg {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/AxleReference";
    const SCHEMA: &'static str = "uint64 step\nfloat64 sim_time_s\nuint64 stamp_ns\nuint64 axle\nfloat64 v_mps\nfloat64 omega_radps\nuint64 init\nfloat64[3] init_pose\n";
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Reference(self)
    }
}

unsafe impl WireMessage for KinematicStatus {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/KinematicStatus";
    const SCHEMA: &'static str = "uint64 step\nfloat64 sim_time_s\nuint64 stamp_ns\nfloat64 v_mps\nfloat64 kappa_per_m\nfloat64 phi_dot_radps\nfloat64[3] err\nfloat64[3] pose\nfloat64[3] target\nfloat64 psi_rad\nuint64 mode\nuint64[7] counters\nuint64 manoeuvre_started\nfloat64 manoeuvre_time_s\nuint64 manoeuvre_cause\nuint64 manoeuvre_path\nfloat64 manoeuvre_length_m\nfloat64[3] manoeuvre_from\nfloat64[3] manoeuvre_staging\nfloat64 axle_v_max_mps\nfloat64 axle_v_min_mps\nfloat64 axle_kappa_max_per_m\nuint64 reference_clamps\n";
    const PREVIOUS_SIZES: &'static [usize] = &[35 * 8];
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Kinematic(self)
    }
}

unsafe impl WireMessage for TorqueCommand {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/TorqueCommand";
    const SCHEMA: &'static str = "uint64 step\nfloat64 sim_time_s\nuint64 stamp_ns\nuint64 axle\nfloat64 left_nm\nfloat64 right_nm\nfloat64[3] reference_after\nfloat64[3] error\nfloat64[2] velocity_error\nfloat64 xi_sq\nuint64[3] counters\nuint64 acted_ns\n";
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
        self.acted_ns = f(self.acted_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Torque(self)
    }
}

unsafe impl WireMessage for LoopTiming {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/LoopTiming";
    const SCHEMA: &'static str = "uint64 cycle\nuint64 step\nuint64 stamp_ns\nint64 wake_latency_ns\nuint64 exec_ns\nuint64 overruns\nuint64 skipped\nuint64 rejected\nuint64 stale_inputs\nfloat64 sim_time_s\n";
    const PREVIOUS_SIZES: &'static [usize] = &[8 * 8, 9 * 8];
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Timing(self)
    }
}

unsafe impl WireMessage for NodeExit {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/NodeExit";
    const SCHEMA: &'static str =
        "uint64 stamp_ns\nuint64 node\nuint64 pid\nint64 exit_code\nint64 signal\n";
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Exit(self)
    }
}

unsafe impl WireMessage for ClockOffset {
    const SCHEMA_NAME: &'static str = "cfmmr/msg/ClockOffset";
    const SCHEMA: &'static str = "uint64 stamp_ns\nuint64 peer\nuint64 run_host\nint64 offset_ns\nuint64 uncertainty_ns\nuint64 round_trip_ns\nfloat64 drift_ppb\nuint64 exchanges\n";
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
    fn any(&self) -> AnySample<'_> {
        AnySample::Clock(self)
    }
}
