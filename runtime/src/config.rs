//! The scenario config: one TOML file (plus `--set KEY=VALUE` overrides) that fixes the robot, the
//! plant options, the rates, both controllers and the scenario of a run.
//!
//! Loading is three steps, each of which names the offending key when it refuses:
//! 1. parse the file into a TOML table and apply the overrides to it (the override's value is TOML);
//! 2. deserialize it with unknown keys rejected (`deny_unknown_fields`), wrong types reported with
//!    the dotted path of the key (`serde_path_to_error`);
//! 3. check every value's range ([`Config::validate`]).
//!
//! Every table may be left out: its defaults are the paper's two-axle scout.

use cfmmr_controllers::Pose;
use cfmmr_controllers::axle::{AxleGains, AxleModel};
use cfmmr_controllers::interaction::Case;
use cfmmr_controllers::kinematic::KinematicLimits;
use cfmmr_controllers::supervisor::SupervisorParams;
use cfmmr_plant::{PlantParams, PlantParamsError};
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// The largest train the runtime supports (the wire messages of the multi-process runtime are
/// sized for it).
pub const MAX_AXLES: usize = 16;

/// Why a config was refused. Every message names the key (or file) and, for a value, the allowed range.
#[derive(Debug, Error)]
pub enum ConfigLoadError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The path as given.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file holds no table and no key.
    #[error("{path} is empty (no table, no key): say at least which scenario to run")]
    Empty {
        /// The path as given.
        path: String,
    },
    /// The file is not valid TOML.
    #[error("{path} is not valid TOML: {message}")]
    Syntax {
        /// The path as given.
        path: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A `--set` argument is not `KEY=VALUE` with a TOML value, or sets into a non-table.
    #[error("--set {arg}: {message}")]
    Override {
        /// The argument as given.
        arg: String,
        /// What is wrong with it.
        message: String,
    },
    /// A key is unknown or a value has the wrong type.
    #[error("{key}: {message}")]
    Schema {
        /// The dotted key.
        key: String,
        /// The deserializer's message.
        message: String,
    },
    /// A value is out of range.
    #[error("{key} = {value} {allowed}")]
    Invalid {
        /// The dotted key.
        key: String,
        /// The value as written.
        value: String,
        /// The allowed range, as a phrase.
        allowed: String,
    },
}

fn invalid(
    key: &str,
    value: impl std::fmt::Display,
    allowed: impl Into<String>,
) -> ConfigLoadError {
    ConfigLoadError::Invalid {
        key: key.to_owned(),
        value: value.to_string(),
        allowed: allowed.into(),
    }
}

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
    /// The supervisor on or off.
    pub supervisor: bool,
    /// Staging distance behind the target (m).
    pub supervisor_standoff_m: f64,
    /// No-progress window (s).
    pub supervisor_progress_window_s: f64,
    /// Progress expected per window (m).
    pub supervisor_progress_min_m: f64,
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
    /// K_1 of (29).
    pub k1: f64,
    /// K_2 of (29).
    pub k2: f64,
    /// Time constant of the v_r_dot filter (s).
    pub reference_filter_s: f64,
    /// Put the frame load into xi (28).
    pub use_frame_load: bool,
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
    /// CPUs to pin the nodes to, handed out round-robin (plant, kinematic, axle 1, ...); empty: none.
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
    /// Samples the queue to the writer thread holds (each slot holds the largest message).
    pub queue_len: u32,
    /// Write a message index after every chunk (16 bytes a message; readers seek by time within
    /// a chunk with it; the chunk indexes in the summary are written in any case).
    pub message_indexes: bool,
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
        }
    }
}

/// A whole scenario config.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// `[robot]`.
    pub robot: RobotConfig,
    /// `[frame]`.
    pub frame: FrameConfig,
    /// `[disturbance]`.
    pub disturbance: DisturbanceConfig,
    /// `[slip]`.
    pub slip: SlipConfig,
    /// `[plant]`.
    pub plant: PlantConfig,
    /// `[rates]`.
    pub rates: RatesConfig,
    /// `[kinematic]`.
    pub kinematic: KinematicConfig,
    /// `[axle_controller]`.
    pub axle_controller: AxleControllerConfig,
    /// `[scenario]`.
    pub scenario: ScenarioConfig,
    /// `[scan]`.
    pub scan: ScanConfig,
    /// `[realtime]`.
    pub realtime: RealtimeConfig,
    /// `[record]`.
    pub record: RecordConfig,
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
            supervisor: s.enabled,
            supervisor_standoff_m: s.standoff_m,
            supervisor_progress_window_s: s.progress_window_s,
            supervisor_progress_min_m: s.progress_min_m,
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
            k1: g.k1,
            k2: g.k2,
            reference_filter_s: g.reference_filter_s,
            use_frame_load: g.use_frame_load,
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

impl Config {
    /// Loads `path`, applies `overrides` (each `KEY=VALUE`, VALUE in TOML syntax) and validates.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigLoadError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigLoadError::Read {
            path: shown.clone(),
            source,
        })?;
        // Every table may be left out, but a file that says nothing at all is taken for a
        // mistake (a truncated copy, the wrong path), not for "all defaults".
        if text.parse::<toml::Table>().is_ok_and(|t| t.is_empty()) {
            return Err(ConfigLoadError::Empty { path: shown });
        }
        Self::from_toml_str(&text, &shown, overrides)
    }

    /// Parses `text` (named `origin` in messages), applies `overrides` and validates.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        overrides: &[String],
    ) -> Result<Self, ConfigLoadError> {
        let mut table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigLoadError::Syntax {
                    path: origin.to_owned(),
                    message: one_line(&e.to_string()),
                })?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let config: Config =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
                let path = e.path().to_string();
                let message = one_line(&e.inner().to_string());
                ConfigLoadError::Schema {
                    key: if path == "." {
                        "config".to_owned()
                    } else {
                        path
                    },
                    message,
                }
            })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every value's range; the error names the key, the value and the allowed range.
    pub fn validate(&self) -> Result<(), ConfigLoadError> {
        let r = &self.robot;
        if !(2..=MAX_AXLES).contains(&r.n_axles) {
            return Err(invalid(
                "robot.n_axles",
                r.n_axles,
                format!("must be in [2, {MAX_AXLES}] (the wire messages hold {MAX_AXLES} axles)"),
            ));
        }
        let rates = &self.rates;
        if !(1..=100_000).contains(&rates.plant_hz) {
            return Err(invalid(
                "rates.plant_hz",
                rates.plant_hz,
                "must be in [1, 100000]",
            ));
        }
        for (key, hz) in [
            ("rates.kinematic_hz", rates.kinematic_hz),
            ("rates.axle_hz", rates.axle_hz),
        ] {
            if hz == 0 || hz > rates.plant_hz || !rates.plant_hz.is_multiple_of(hz) {
                return Err(invalid(
                    key,
                    hz,
                    format!(
                        "must divide rates.plant_hz = {} (controllers run every k-th plant step)",
                        rates.plant_hz
                    ),
                ));
            }
        }
        // The plant checks its own parameters, RK4 stability included; its keys are renamed to ours.
        self.plant_params().validate().map_err(plant_error)?;
        self.kinematic_limits()
            .validate()
            .map_err(|e| invalid(&format!("kinematic.{}", e.key), e.value, e.allowed))?;
        self.supervisor_params()
            .validate(&self.kinematic_limits())
            .map_err(|e| invalid(&format!("kinematic.{}", e.key), e.value, e.allowed))?;
        if !(1..=100_000).contains(&self.plant.watchdog_periods) {
            return Err(invalid(
                "plant.watchdog_periods",
                self.plant.watchdog_periods,
                "must be in [1, 100000]",
            ));
        }
        let k = &self.kinematic;
        if !(k.psi_filter_s.is_finite() && (0.0..=10.0).contains(&k.psi_filter_s)) {
            return Err(invalid(
                "kinematic.psi_filter_s",
                k.psi_filter_s,
                "must be in [0, 10]",
            ));
        }
        // The axle gains against the sampled-stability bound are checked by constructing one.
        cfmmr_controllers::axle::AxleController::new(
            self.axle_gains(),
            self.axle_model(),
            self.axle_dt_s(),
            Pose::default(),
        )
        .map_err(|e| {
            let (key, value) = match &e {
                cfmmr_controllers::axle::AxleGainsError::NotPositive { key, value } => {
                    (*key, *value)
                }
                cfmmr_controllers::axle::AxleGainsError::TooStiff { key, value, .. } => {
                    (*key, *value)
                }
            };
            let text = e.to_string();
            let allowed = text
                .split_once(&format!("= {value} "))
                .map_or(text.clone(), |(_, rest)| rest.to_owned());
            invalid(&format!("axle_controller.{key}"), value, allowed)
        })?;
        let s = &self.scenario;
        for (key, pose) in [("scenario.start", s.start), ("scenario.target", s.target)] {
            if pose.iter().any(|v| !v.is_finite() || v.abs() > 1e6) {
                return Err(invalid(
                    key,
                    format!("{pose:?}"),
                    "must be [x_m, y_m, heading_rad], finite, |value| <= 1e6",
                ));
            }
        }
        if self.case().is_none() {
            return Err(invalid("scenario.case", s.case, "must be 1, 2 or 3"));
        }
        if !(s.duration_s.is_finite() && s.duration_s > 0.0 && s.duration_s <= 86_400.0) {
            return Err(invalid(
                "scenario.duration_s",
                s.duration_s,
                "must be in (0, 86400]",
            ));
        }
        let rt = &self.realtime;
        if rt.priority > 99 {
            return Err(invalid(
                "realtime.priority",
                rt.priority,
                "must be in [0, 99] (0: SCHED_OTHER)",
            ));
        }
        if let Some(cpu) = rt.cpus.iter().find(|c| **c >= 1024) {
            return Err(invalid(
                "realtime.cpus",
                cpu,
                "must hold CPU indices in [0, 1023]",
            ));
        }
        for (key, phase) in [
            ("realtime.kinematic_phase", rt.kinematic_phase),
            ("realtime.axle_phase", rt.axle_phase),
        ] {
            if !(phase.is_finite() && (0.0..1.0).contains(&phase)) {
                return Err(invalid(
                    key,
                    phase,
                    "must be in [0, 1) (a fraction of the plant period)",
                ));
            }
        }
        if rt.axle_phase < rt.kinematic_phase {
            return Err(invalid(
                "realtime.axle_phase",
                rt.axle_phase,
                format!(
                    "must be >= realtime.kinematic_phase = {} (the axles act on the kinematic reference)",
                    rt.kinematic_phase
                ),
            ));
        }
        if rt.startup_ms > 60_000 {
            return Err(invalid(
                "realtime.startup_ms",
                rt.startup_ms,
                "must be in [0, 60000]",
            ));
        }
        if !(rt.lockstep_timeout_s.is_finite()
            && rt.lockstep_timeout_s > 0.0
            && rt.lockstep_timeout_s <= 3600.0)
        {
            return Err(invalid(
                "realtime.lockstep_timeout_s",
                rt.lockstep_timeout_s,
                "must be in (0, 3600]",
            ));
        }
        if !(0..=19).contains(&rt.telemetry_nice) {
            return Err(invalid(
                "realtime.telemetry_nice",
                rt.telemetry_nice,
                "must be in [0, 19]",
            ));
        }
        let rec = &self.record;
        if !(1..=19).contains(&rec.zstd_level) {
            return Err(invalid(
                "record.zstd_level",
                rec.zstd_level,
                "must be in [1, 19]",
            ));
        }
        if !(16..=65_536).contains(&rec.chunk_kib) {
            return Err(invalid(
                "record.chunk_kib",
                rec.chunk_kib,
                "must be in [16, 65536]",
            ));
        }
        if rec.flush_ms > 60_000 {
            return Err(invalid(
                "record.flush_ms",
                rec.flush_ms,
                "must be in [0, 60000] (0: only when a chunk is full)",
            ));
        }
        if !(64..=1_048_576).contains(&rec.queue_len) {
            return Err(invalid(
                "record.queue_len",
                rec.queue_len,
                "must be in [64, 1048576]",
            ));
        }
        let sc = &self.scan;
        let [lo, hi] = sc.distance_range_m;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo && hi <= 1e3) {
            return Err(invalid(
                "scan.distance_range_m",
                format!("{:?}", sc.distance_range_m),
                "must be [lo, hi] with 0 < lo <= hi <= 1000",
            ));
        }
        for (key, n) in [
            ("scan.distances", sc.distances),
            ("scan.bearings", sc.bearings),
            ("scan.headings", sc.headings),
        ] {
            if !(1..=10_000).contains(&n) {
                return Err(invalid(key, n, "must be in [1, 10000]"));
            }
        }
        if !(sc.duration_s.is_finite() && sc.duration_s > 0.0 && sc.duration_s <= 86_400.0) {
            return Err(invalid(
                "scan.duration_s",
                sc.duration_s,
                "must be in (0, 86400]",
            ));
        }
        if sc.threads > 256 {
            return Err(invalid(
                "scan.threads",
                sc.threads,
                "must be in [0, 256] (0: one per core)",
            ));
        }
        Ok(())
    }

    /// The interaction case.
    pub fn case(&self) -> Option<Case> {
        Case::from_number(self.scenario.case)
    }

    /// Plant parameters from `[robot]`, `[frame]`, `[disturbance]`, `[slip]`, `[plant]` and `rates.plant_hz`.
    pub fn plant_params(&self) -> PlantParams {
        let r = &self.robot;
        let f = &self.frame;
        let d = &self.disturbance;
        let s = &self.slip;
        PlantParams {
            n_axles: r.n_axles,
            axle: cfmmr_plant::AxleParams {
                mass_kg: r.mass_kg,
                inertia_kgm2: r.inertia_kgm2,
                wheel_radius_m: r.wheel_radius_m,
                half_track_m: r.half_track_m,
                viscous_force_per_mps: r.viscous_force_per_mps,
                viscous_torque_per_radps: r.viscous_torque_per_radps,
                coulomb_force_n: r.coulomb_force_n,
                coulomb_torque_nm: r.coulomb_torque_nm,
                coulomb_smoothing_mps: r.coulomb_smoothing_mps,
                torque_max_nm: r.torque_max_nm,
            },
            frame: cfmmr_plant::FrameParams {
                length_m: f.length_m,
                bending_stiffness_nm2: f.bending_stiffness_nm2,
                axial_stiffness_n_per_m: f.axial_stiffness_n_per_m,
                axial_damping_ns_per_m: f.axial_damping_ns_per_m,
            },
            disturbance: cfmmr_plant::DisturbanceParams {
                force_max_n: d.force_max_n,
                torque_max_nm: d.torque_max_nm,
                time_constant_s: d.time_constant_s,
            },
            slip: cfmmr_plant::SlipParams {
                enabled: s.enabled,
                longitudinal_mps_per_n: s.longitudinal_mps_per_n,
                lateral_mps_per_n: s.lateral_mps_per_n,
                max_slip_mps: s.max_slip_mps,
            },
            encoder: cfmmr_plant::EncoderParams {
                counts_per_rev: self.plant.encoder_counts_per_rev,
            },
            dt_s: self.plant_dt_s(),
            substeps: self.plant.substeps,
        }
    }

    /// The plant period (s).
    pub fn plant_dt_s(&self) -> f64 {
        1.0 / f64::from(self.rates.plant_hz)
    }

    /// The axle controllers' period (s).
    pub fn axle_dt_s(&self) -> f64 {
        1.0 / f64::from(self.rates.axle_hz)
    }

    /// The kinematic controller's period (s).
    pub fn kinematic_dt_s(&self) -> f64 {
        1.0 / f64::from(self.rates.kinematic_hz)
    }

    /// The kinematic law's limits.
    pub fn kinematic_limits(&self) -> KinematicLimits {
        let k = &self.kinematic;
        KinematicLimits {
            v_max_mps: k.v_max_mps,
            kappa_max_per_m: k.kappa_max_per_m,
            radius_m: k.radius_m,
            epsilon: k.epsilon,
            v_des_mps: k.v_des_mps,
            kappa_des_per_m: k.kappa_des_per_m,
        }
    }

    /// The supervisor's parameters.
    pub fn supervisor_params(&self) -> SupervisorParams {
        let k = &self.kinematic;
        SupervisorParams {
            enabled: k.supervisor,
            standoff_m: k.supervisor_standoff_m,
            progress_window_s: k.supervisor_progress_window_s,
            progress_min_m: k.supervisor_progress_min_m,
            done_radius_m: k.supervisor_done_radius_m,
            speed_mps: k.supervisor_speed_mps,
            max_manoeuvres: k.supervisor_max_manoeuvres,
        }
    }

    /// The axle controllers' gains.
    pub fn axle_gains(&self) -> AxleGains {
        let a = &self.axle_controller;
        AxleGains {
            k_x: a.k_x,
            k_y: a.k_y,
            k_phi: a.k_phi,
            k1: a.k1,
            k2: a.k2,
            reference_filter_s: a.reference_filter_s,
            use_frame_load: a.use_frame_load,
        }
    }

    /// What the axle controllers know of an axle: the nominal `[robot]` values.
    pub fn axle_model(&self) -> AxleModel {
        let r = &self.robot;
        AxleModel {
            mass_kg: r.mass_kg,
            inertia_kgm2: r.inertia_kgm2,
            wheel_radius_m: r.wheel_radius_m,
            half_track_m: r.half_track_m,
            torque_max_nm: r.torque_max_nm,
        }
    }

    /// Start pose of O.
    pub fn start_pose(&self) -> Pose {
        let [x, y, h] = self.scenario.start;
        Pose::new(x, y, h)
    }

    /// Target pose of O.
    pub fn target_pose(&self) -> Pose {
        let [x, y, h] = self.scenario.target;
        Pose::new(x, y, h)
    }

    /// Number of plant steps of a run of `duration_s`.
    pub fn steps_for(&self, duration_s: f64) -> u64 {
        (duration_s * f64::from(self.rates.plant_hz)).round() as u64
    }
}

/// Renames the plant's parameter keys to the config's.
fn plant_error(e: PlantParamsError) -> ConfigLoadError {
    match e {
        PlantParamsError::Invalid { key, value, rule } => {
            let key = match key {
                "n_axles" => "robot.n_axles".to_owned(),
                "dt_s" => "rates.plant_hz".to_owned(),
                "substeps" => "plant.substeps".to_owned(),
                "encoder.counts_per_rev" => "plant.encoder_counts_per_rev".to_owned(),
                k => k
                    .strip_prefix("axle.")
                    .map_or_else(|| k.to_owned(), |rest| format!("robot.{rest}")),
            };
            invalid(&key, value, format!("must be {rule}"))
        }
        PlantParamsError::Unstable {
            substeps,
            needed,
            omega_h,
            limit,
        } => invalid(
            "plant.substeps",
            substeps,
            format!(
                "is too few for RK4 on the stiffest mode (omega h = {omega_h:.3}, must be < {limit}): must be >= {needed}"
            ),
        ),
        other => invalid("robot", "?", other.to_string()),
    }
}

/// Applies one `KEY=VALUE` override to the table.
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigLoadError> {
    let fail = |message: String| ConfigLoadError::Override {
        arg: arg.to_owned(),
        message,
    };
    let (key, value) = arg
        .split_once('=')
        .ok_or_else(|| fail("expected KEY=VALUE".into()))?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if key.is_empty() || parts.iter().any(|p| p.is_empty()) {
        return Err(fail(
            "the key must be dotted names like scenario.case".into(),
        ));
    }
    // The value is TOML: parse it as the right-hand side of an assignment.
    let doc: toml::Table =
        format!("v = {}", value.trim())
            .parse()
            .map_err(|e: toml::de::Error| {
                fail(format!("the value is not TOML: {}", one_line(e.message())))
            })?;
    let value = doc
        .get("v")
        .cloned()
        .ok_or_else(|| fail("the value is empty".into()))?;
    let (last, tables) = parts.split_last().ok_or_else(|| fail("empty key".into()))?;
    let mut cur = table;
    for (i, part) in tables.iter().enumerate() {
        let entry = cur
            .entry((*part).to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry
            .as_table_mut()
            .ok_or_else(|| fail(format!("{} is not a table", parts[..=i].join("."))))?;
    }
    cur.insert((*last).to_owned(), value);
    Ok(())
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str, sets: &[&str]) -> Result<Config, ConfigLoadError> {
        let sets: Vec<String> = sets.iter().map(|s| (*s).to_owned()).collect();
        Config::from_toml_str(text, "test.toml", &sets)
    }

    fn refused(text: &str, sets: &[&str]) -> String {
        match load(text, sets) {
            Ok(c) => panic!("accepted: {c:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn empty_config_is_the_scout() {
        assert_eq!(load("", &[]).unwrap(), Config::default());
    }

    #[test]
    fn overrides_take_toml_values() {
        let c = load(
            "",
            &[
                "scenario.case=2",
                "scenario.start=[-1.0, 1.0, 0.0]",
                "kinematic.supervisor=false",
            ],
        )
        .unwrap();
        assert_eq!(c.scenario.case, 2);
        assert_eq!(c.scenario.start, [-1.0, 1.0, 0.0]);
        assert!(!c.kinematic.supervisor);
    }

    #[test]
    fn refusals_name_the_key_value_and_range() {
        let cases: &[(&str, &[&str], &str)] = &[
            (
                "[kinematic]\nradius_m = 0.2\n",
                &[],
                "kinematic.radius_m = 0.2 is below 1/kappa_max_per_m = 0.333333",
            ),
            (
                "[robot]\nmass_kg = -1.0\n",
                &[],
                "robot.mass_kg = -1 must be finite and > 0",
            ),
            (
                "[robot]\nn_axles = 1\n",
                &[],
                "robot.n_axles = 1 must be in [2, 16]",
            ),
            (
                "[robot]\nmass = 1.0\n",
                &[],
                "robot.mass: unknown field `mass`, expected one of `n_axles`, `mass_kg`",
            ),
            (
                "[robot]\nmass_kg = \"heavy\"\n",
                &[],
                "robot.mass_kg: invalid type: string \"heavy\"",
            ),
            (
                "[scenario]\ncase = 4\n",
                &[],
                "scenario.case = 4 must be 1, 2 or 3",
            ),
            (
                "[rates]\naxle_hz = 300\n",
                &[],
                "rates.axle_hz = 300 must divide rates.plant_hz = 1000",
            ),
            (
                "",
                &["scenario.duration_s=-1.0"],
                "scenario.duration_s = -1 must be in (0, 86400]",
            ),
            ("", &["scenario.start=[0.0, 0.0]"], "scenario.start"),
            ("", &["nonsense=1"], "unknown field `nonsense`"),
            (
                "",
                &["scenario.case"],
                "--set scenario.case: expected KEY=VALUE",
            ),
            (
                "",
                &["axle_controller.k2=30.0"],
                "axle_controller.k2 = 30 is too large for the axle rate",
            ),
            (
                "[plant]\nsubsteps = 0\n",
                &[],
                "plant.substeps = 0 must be >= 1",
            ),
            ("[scenario\n", &[], "test.toml is not valid TOML"),
        ];
        for (text, sets, expected) in cases {
            let msg = refused(text, sets);
            assert!(msg.contains(expected), "{text:?} {sets:?}: {msg}");
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}
