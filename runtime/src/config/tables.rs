//! The tables of a scenario config, each a struct with the scout's values as defaults.

use cfmmr_controllers::axle::AxleGains;
use cfmmr_controllers::kinematic::KinematicLimits;
use cfmmr_controllers::supervisor::SupervisorParams;
use cfmmr_plant::PlantParams;
use serde::{Deserialize, Serialize};

/// `[robot]`: the axle modules (identical for every axle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// Number of axles n >= 2 (axle 1 is the front).
    pub n_axles: usize,
    /// Axle mass m of (4) (kg).
    pub mass_kg: f64,
    /// Axle yaw inertia J of (4) (kg m^2).
    pub inertia_kgm2: f64,
    /// Wheel radius r_w (m).
    pub wheel_radius_m: f64,
    /// Half the axle length d (m).
    pub half_track_m: f64,
    /// Viscous friction on v (N s/m).
    pub viscous_force_per_mps: f64,
    /// Viscous friction on omega (N m s/rad).
    pub viscous_torque_per_radps: f64,
    /// Coulomb friction force (N).
    pub coulomb_force_n: f64,
    /// Coulomb friction moment (N m).
    pub coulomb_torque_nm: f64,
    /// Speed over which Coulomb friction is smoothed (m/s).
    pub coulomb_smoothing_mps: f64,
    /// Motor torque limit per wheel (N m).
    pub torque_max_nm: f64,
    /// Each wheel's true radius as a multiple of `wheel_radius_m`, [left, right] (a worn tyre:
    /// 0.98); the controllers and the odometry keep `model.wheel_radius_m`.
    pub wheel_radius_scale: [f64; 2],
}

/// `[model]`: what the controllers and the odometry believe of an axle, apart from what the plant
/// is (`[robot]`). Each key left out takes the `[robot]` value: no mismatch. (The paper's law
/// (29)-(31) has no friction term, so there is no viscous friction to believe.)
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Believed axle mass (kg).
    pub mass_kg: Option<f64>,
    /// Believed yaw inertia (kg m^2).
    pub inertia_kgm2: Option<f64>,
    /// Believed wheel radius (m): the axle controllers' and the odometry's.
    pub wheel_radius_m: Option<f64>,
    /// Believed half track (m): the axle controllers' and the odometry's.
    pub half_track_m: Option<f64>,
    /// Believed traction limit mu (0: none): the axle controllers hold each wheel's torque to
    /// mu m g r_w / 2, traction control (the believed mass and radius); left out: the
    /// `slip.friction_coefficient` of the robot.
    pub friction_coefficient: Option<f64>,
}

/// `[sensors]`: the encoders' imperfections (seeded by `scenario.seed`; both 0 by default) and
/// an optional absolute pose fix fused into the odometry (off by default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorsConfig {
    /// Standard deviation of each reading's count noise (counts).
    pub encoder_noise_counts: f64,
    /// Counts lost per reading while a wheel turns, on average.
    pub encoder_miss_rate: f64,
    /// Fixes of every axle's pose a second (motion capture, a localisation system); 0: none.
    /// Must divide `rates.plant_hz`.
    pub pose_fix_hz: u32,
    /// Standard deviation of a fix's position, per axis (m).
    pub pose_fix_noise_m: f64,
    /// Standard deviation of a fix's heading (rad).
    pub pose_fix_noise_rad: f64,
    /// The share of the fix's difference from the odometry each fix takes, (0, 1].
    pub pose_fix_gain: f64,
}

impl Default for SensorsConfig {
    fn default() -> Self {
        let fix = cfmmr_plant::PoseFixParams::default();
        Self {
            encoder_noise_counts: 0.0,
            encoder_miss_rate: 0.0,
            pose_fix_hz: 0,
            pose_fix_noise_m: fix.noise_m,
            pose_fix_noise_rad: fix.noise_rad,
            pose_fix_gain: fix.gain,
        }
    }
}

/// `[frame]`: the compliant frame between neighbouring axles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrameConfig {
    /// Frame length L (m).
    pub length_m: f64,
    /// Bending stiffness EI (N m^2).
    pub bending_stiffness_nm2: f64,
    /// Axial stiffness against deviation from the pure-bending chord (N/m).
    pub axial_stiffness_n_per_m: f64,
    /// Axial damping (N s/m).
    pub axial_damping_ns_per_m: f64,
}

/// `[disturbance]`: bounded, seeded disturbances tau_d.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Bound on the disturbance force per axle (N).
    pub force_max_n: f64,
    /// Bound on the disturbance moment per axle (N m).
    pub torque_max_nm: f64,
    /// Correlation time of the disturbance (s).
    pub time_constant_s: f64,
}

/// `[slip]`: optional wheel slip (lagged one step).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlipConfig {
    /// Slip on or off.
    pub enabled: bool,
    /// Longitudinal slip per wheel force (m/s per N).
    pub longitudinal_mps_per_n: f64,
    /// Lateral slip per lateral frame force (m/s per N).
    pub lateral_mps_per_n: f64,
    /// Bound on either slip speed (m/s).
    pub max_slip_mps: f64,
    /// Traction limit mu (0: none): a wheel transmits at most mu m g / 2, an axle holds at most
    /// mu m g sideways; the excess spins the wheel or slides the axle (at the slip rates above,
    /// whether or not `enabled`).
    pub friction_coefficient: f64,
}

/// `[plant]`: integration and sensors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Encoder counts per wheel revolution.
    pub encoder_counts_per_rev: u64,
    /// RK4 substeps per plant step.
    pub substeps: u32,
    /// The watchdog puts an axle into safe stop when its torque command is older than this many
    /// axle periods.
    pub watchdog_periods: u32,
}

/// `[rates]`: loop rates. The controllers' rates must divide the plant's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RatesConfig {
    /// Plant rate (Hz).
    pub plant_hz: u32,
    /// Kinematic controller rate (Hz).
    pub kinematic_hz: u32,
    /// Axle controller rate (Hz).
    pub axle_hz: u32,
}

/// `[kinematic]`: the law (13)-(14), the cascade filter and the supervisor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KinematicConfig {
    /// v_max (m/s).
    pub v_max_mps: f64,
    /// kappa_max (1/m).
    pub kappa_max_per_m: f64,
    /// r of (7) (m), >= 1/kappa_max.
    pub radius_m: f64,
    /// epsilon of (10).
    pub epsilon: f64,
    /// v_des of (14) (m/s).
    pub v_des_mps: f64,
    /// kappa_des of (14) (1/m).
    pub kappa_des_per_m: f64,
    /// Time constant of the cascade's psi_dot filter (s).
    pub psi_filter_s: f64,
    /// Beyond the paper: below this speed O's curvature holds its last value (m/s); 0: the
    /// paper's kappa = phi_dot / v down to v = 0.
    pub rest_speed_mps: f64,
    /// Beyond the paper: two axles' bend psi changes by at most this much per metre O travels,
    /// never reversing an axle nor driving it past v_max (rad/m); 0: the paper's (35)-(36),
    /// psi from (35) at every step.
    pub bend_rate_per_m: f64,
    /// The supervisor on or off.
    pub supervisor: bool,
    /// Staging distance behind the target (m).
    pub supervisor_standoff_m: f64,
    /// No-progress window (s).
    pub supervisor_progress_window_s: f64,
    /// Progress expected per window (m).
    pub supervisor_progress_min_m: f64,
    /// A window that closes less than e window / horizon of the distance is a creep (s); 0: off.
    pub supervisor_progress_horizon_s: f64,
    /// No intervention within this distance of the target (m).
    pub supervisor_done_radius_m: f64,
    /// Manoeuvre speed (m/s).
    pub supervisor_speed_mps: f64,
    /// Manoeuvres allowed per run.
    pub supervisor_max_manoeuvres: u32,
}

/// `[axle_controller]`: the robust law (21), (29).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AxleControllerConfig {
    /// k_X of (21) (1/s).
    pub k_x: f64,
    /// k_Y of (21) (1/m^2).
    pub k_y: f64,
    /// k_phi of (21) (1/m).
    pub k_phi: f64,
    /// Our heading gain independent of v_r (1/s); 0 is the paper's (21).
    pub k_phi_rest: f64,
    /// K_1 of (29).
    pub k1: f64,
    /// K_2 of (29).
    pub k2: f64,
    /// Time constant of the v_r_dot filter (s).
    pub reference_filter_s: f64,
    /// Put the frame load into xi (28).
    pub use_frame_load: bool,
    /// An axle whose newest reference is older than this many kinematic periods holds zero
    /// torque (a safe stop) until a fresh one comes.
    pub reference_timeout_periods: u32,
    /// Ours: the axle's speed and yaw rate from its counts over this many samples (1: the
    /// paper's, one step's).
    pub speed_window_steps: u32,
}

/// `[scenario]`: what the run does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Start pose of O: [x_m, y_m, heading_rad].
    pub start: [f64; 3],
    /// Target pose of O: [x_m, y_m, heading_rad].
    pub target: [f64; 3],
    /// Interaction structure, 1, 2 or 3 (Sect. V.B).
    pub case: u8,
    /// Run length (s).
    pub duration_s: f64,
    /// Seed of the disturbances.
    pub seed: u64,
}

/// What a real-time loop does after a cycle that ended past its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OverrunPolicy {
    /// Skip the missed periods and wake at the next future one (the skipped cycles are counted).
    Skip,
    /// Run the missed cycles back to back until the schedule is caught up.
    CatchUp,
}

/// `[realtime]`: how `cfmmr launch` runs its processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority 1-99 in real-time mode; 0 keeps SCHED_OTHER. Refusal is a warning.
    pub priority: u8,
    /// CPUs to pin the nodes to, handed out round-robin (plant, kinematic, axle 1, ...), in both
    /// modes (lockstep keeps SCHED_OTHER); empty: none.
    pub cpus: Vec<u32>,
    /// Lock every node's pages in memory (mlockall). Refusal is a warning.
    pub mlockall: bool,
    /// `skip` or `catch_up`.
    pub overrun: OverrunPolicy,
    /// Phase of the kinematic node's loop after the plant's, as a fraction of the plant period.
    pub kinematic_phase: f64,
    /// Phase of the axle nodes' loops after the plant's, as a fraction of the plant period.
    pub axle_phase: f64,
    /// Time from launch to the common epoch at which every loop starts (ms).
    pub startup_ms: u32,
    /// A lockstep node that hears nothing from its peers for this long gives up (s).
    pub lockstep_timeout_s: f64,
    /// Run the OS baseline probe (a cyclictest-style thread in the telemetry process at the
    /// plant's rate and priority) beside the nodes in real-time mode.
    pub os_baseline: bool,
    /// Nice value of the telemetry process and its writer thread in real-time mode, 0-19: under
    /// SCHED_OTHER the control loops then win the CPU over recording.
    pub telemetry_nice: i32,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            priority: 0,
            cpus: Vec::new(),
            mlockall: false,
            overrun: OverrunPolicy::Skip,
            kinematic_phase: 0.3,
            axle_phase: 0.6,
            startup_ms: 500,
            lockstep_timeout_s: 10.0,
            os_baseline: true,
            telemetry_nice: 10,
        }
    }
}

/// `[scan]`: the start-pose sweep of `cfmmr scan`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanConfig {
    /// Smallest and largest start distance from the target (m).
    pub distance_range_m: [f64; 2],
    /// Number of distances.
    pub distances: u32,
    /// Number of bearings of the start position seen from the target.
    pub bearings: u32,
    /// Number of start headings.
    pub headings: u32,
    /// Run length of each pose (s).
    pub duration_s: f64,
    /// Worker threads (0: one per core).
    pub threads: u32,
}

/// The compression of a recording's chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordCompression {
    /// zstd (smaller files).
    Zstd,
    /// lz4 (less CPU).
    Lz4,
    /// None.
    None,
}

/// What a run does when its recording cannot be written (a full disk, an I/O error).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordOnError {
    /// Stop the run: its outcome is `recording_failed` and `launch` exits 1.
    Stop,
    /// Stop recording, go on with the run, and report the error.
    Continue,
}

/// `[live]`: what the live view (`--live`) sends to a Foxglove client.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveConfig {
    /// Most samples a second of log time sent on each wire topic (0: every sample). The rest
    /// are counted (`decimated` in the live report), never recorded any less: `--record` keeps
    /// every sample. The JSON channels and the scene are not affected.
    pub max_rate_hz: u32,
}

/// `[record]`: how `launch --record` writes its MCAP file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordConfig {
    /// `zstd`, `lz4` or `none`.
    pub compression: RecordCompression,
    /// zstd level, 1-19 (ignored by the others).
    pub zstd_level: u32,
    /// Uncompressed size at which a chunk is closed (KiB).
    pub chunk_kib: u32,
    /// A chunk is also closed and written out this often (ms; 0: only at `chunk_kib`): what a
    /// recorder killed by SIGKILL loses at most, since `launch` recovers the file up to its last
    /// whole chunk.
    pub flush_ms: u32,
    /// The queue to the writer thread holds this many times 256 bytes (a record takes its own
    /// length: about 180 bytes on average, 1.6 KB for a truth sample).
    pub queue_len: u32,
    /// Write a message index after every chunk (16 bytes a message; readers seek by time within
    /// a chunk with it; the chunk indexes in the summary are written in any case).
    pub message_indexes: bool,
    /// `stop` (the default: a recording that fails fails the run) or `continue`.
    pub on_error: RecordOnError,
    /// The robot in 3D (`scene`, a `foxglove.SceneUpdate` over protobuf, as the live view
    /// shows it) this many times a second of the run's simulated time; 0: none.
    pub scene_hz: u32,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            compression: RecordCompression::Zstd,
            zstd_level: 1,
            chunk_kib: 768,
            flush_ms: 50,
            queue_len: 4096,
            message_indexes: true,
            on_error: RecordOnError::Stop,
            scene_hz: 30,
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        let p = PlantParams::default();
        let a = p.axle;
        Self {
            n_axles: p.n_axles,
            mass_kg: a.mass_kg,
            inertia_kgm2: a.inertia_kgm2,
            wheel_radius_m: a.wheel_radius_m,
            half_track_m: a.half_track_m,
            viscous_force_per_mps: a.viscous_force_per_mps,
            viscous_torque_per_radps: a.viscous_torque_per_radps,
            coulomb_force_n: a.coulomb_force_n,
            coulomb_torque_nm: a.coulomb_torque_nm,
            coulomb_smoothing_mps: a.coulomb_smoothing_mps,
            torque_max_nm: a.torque_max_nm,
            wheel_radius_scale: a.wheel_radius_scale,
        }
    }
}

impl Default for FrameConfig {
    fn default() -> Self {
        let f = PlantParams::default().frame;
        Self {
            length_m: f.length_m,
            bending_stiffness_nm2: f.bending_stiffness_nm2,
            axial_stiffness_n_per_m: f.axial_stiffness_n_per_m,
            axial_damping_ns_per_m: f.axial_damping_ns_per_m,
        }
    }
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        let d = PlantParams::default().disturbance;
        Self {
            force_max_n: d.force_max_n,
            torque_max_nm: d.torque_max_nm,
            time_constant_s: d.time_constant_s,
        }
    }
}

impl Default for SlipConfig {
    fn default() -> Self {
        let s = PlantParams::default().slip;
        Self {
            enabled: s.enabled,
            longitudinal_mps_per_n: s.longitudinal_mps_per_n,
            lateral_mps_per_n: s.lateral_mps_per_n,
            max_slip_mps: s.max_slip_mps,
            friction_coefficient: s.friction_coefficient,
        }
    }
}

impl Default for PlantConfig {
    fn default() -> Self {
        let p = PlantParams::default();
        Self {
            encoder_counts_per_rev: p.encoder.counts_per_rev,
            substeps: p.substeps,
            watchdog_periods: 5,
        }
    }
}

impl Default for RatesConfig {
    fn default() -> Self {
        Self {
            plant_hz: 1000,
            kinematic_hz: 1000,
            axle_hz: 1000,
        }
    }
}

impl Default for KinematicConfig {
    fn default() -> Self {
        let l = KinematicLimits::default();
        let s = SupervisorParams::default();
        Self {
            v_max_mps: l.v_max_mps,
            kappa_max_per_m: l.kappa_max_per_m,
            radius_m: l.radius_m,
            epsilon: l.epsilon,
            v_des_mps: l.v_des_mps,
            kappa_des_per_m: l.kappa_des_per_m,
            psi_filter_s: 0.05,
            rest_speed_mps: 0.01,
            bend_rate_per_m: 30.0,
            supervisor: s.enabled,
            supervisor_standoff_m: s.standoff_m,
            supervisor_progress_window_s: s.progress_window_s,
            supervisor_progress_min_m: s.progress_min_m,
            supervisor_progress_horizon_s: s.progress_horizon_s,
            supervisor_done_radius_m: s.done_radius_m,
            supervisor_speed_mps: s.speed_mps,
            supervisor_max_manoeuvres: s.max_manoeuvres,
        }
    }
}

impl Default for AxleControllerConfig {
    fn default() -> Self {
        let g = AxleGains::default();
        Self {
            k_x: g.k_x,
            k_y: g.k_y,
            k_phi: g.k_phi,
            k_phi_rest: g.k_phi_rest,
            k1: g.k1,
            k2: g.k2,
            reference_filter_s: g.reference_filter_s,
            use_frame_load: g.use_frame_load,
            reference_timeout_periods: 10,
            speed_window_steps: 1,
        }
    }
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            start: [0.0, 0.0, 0.0],
            target: [1.0, 0.5, 0.0],
            case: 1,
            duration_s: 30.0,
            seed: 1,
        }
    }
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            distance_range_m: [0.5, 3.0],
            distances: 6,
            bearings: 16,
            headings: 16,
            duration_s: 90.0,
            threads: 0,
        }
    }
}

/// `[campaign]`: the Monte Carlo campaign of `cfmmr campaign`. Each run draws its values
/// uniformly from these ranges (`runtime::step::campaign`); the scales multiply what the plant
/// is, while the controllers keep the nominal values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CampaignConfig {
    /// Runs in the campaign, 1-10_000_000.
    pub runs: u32,
    /// The campaign's seed: with the run index it fixes every draw of a run.
    pub seed: u64,
    /// Range of the scale on every axle's mass [lo, hi].
    pub mass_scale: [f64; 2],
    /// Range of the scale on every axle's yaw inertia [lo, hi].
    pub inertia_scale: [f64; 2],
    /// Range of the scale on the true wheel radius [lo, hi]. [1, 1] by default: the odometry
    /// converts with the model's radius, so a scale off 1 drifts the odometry by that much of the
    /// path, an error no controller that trusts it can remove (`configs/scout-realistic.toml`).
    pub wheel_radius_scale: [f64; 2],
    /// Range of the scale on the true half track [lo, hi]; [1, 1] by default, as the radius.
    pub half_track_scale: [f64; 2],
    /// Range of the scale on both disturbance bounds [lo, hi].
    pub disturbance_scale: [f64; 2],
    /// Range of the start distance of O from the target (m) [lo, hi].
    pub start_distance_m: [f64; 2],
    /// Range of the start bearing, seen from the target and measured from its heading (rad).
    pub start_bearing_rad: [f64; 2],
    /// Range of the start heading of O in the world (rad).
    pub start_heading_rad: [f64; 2],
    /// The interaction cases drawn from, each 1, 2 or 3, distinct.
    pub cases: Vec<u8>,
    /// The train lengths drawn from, each 2-16 axles, distinct; left out: `robot.n_axles`.
    pub n_axles: Option<Vec<usize>>,
    /// Range of each encoder reading's noise (counts) [lo, hi]; left out: `[sensors]`'s.
    pub encoder_noise_counts: Option<[f64; 2]>,
    /// Range of the counts lost per reading while a wheel turns [lo, hi]; left out: `[sensors]`'s.
    pub encoder_miss_rate: Option<[f64; 2]>,
    /// Range of the traction limit mu [lo, hi] (0: none); left out: `slip.friction_coefficient`.
    pub friction_coefficient: Option<[f64; 2]>,
    /// Range of each wheel's own radius scale [lo, hi], drawn for the left and the right wheel
    /// apart (a tyre worn or inflated; an error the encoders cannot observe); left out:
    /// `robot.wheel_radius_scale`.
    pub tyre_scale: Option<[f64; 2]>,
    /// Run length of each run (s).
    pub duration_s: f64,
    /// Worker threads (0: one per core).
    pub threads: u32,
}

impl Default for CampaignConfig {
    fn default() -> Self {
        use std::f64::consts::PI;
        Self {
            runs: 256,
            seed: 1,
            mass_scale: [0.9, 1.1],
            inertia_scale: [0.9, 1.1],
            wheel_radius_scale: [1.0, 1.0],
            half_track_scale: [1.0, 1.0],
            disturbance_scale: [0.5, 2.0],
            start_distance_m: [0.5, 1.5],
            start_bearing_rad: [-PI, PI],
            start_heading_rad: [-PI, PI],
            cases: vec![1, 2, 3],
            n_axles: None,
            encoder_noise_counts: None,
            encoder_miss_rate: None,
            friction_coefficient: None,
            tyre_scale: None,
            duration_s: 60.0,
            threads: 0,
        }
    }
}
