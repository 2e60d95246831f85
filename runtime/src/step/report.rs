//! The report of a run: the plant's summary (the paper's Table 1 and the run-wide figures) plus
//! what the run did (manoeuvres, guard and saturation counters, the watchdog). `simulate --json`
//! prints it, the plant's node report carries it, and a recording holds it on `summary`.

use super::{PATH_WORDS, PlantStep, WatchdogCounters};
use crate::wire::KinematicStatus;
use cfmmr_controllers::supervisor::ManoeuvreCause;
use cfmmr_telemetry::summary::RunSummary;
use serde::{Deserialize, Serialize};

/// Counters of a run, reported beside the summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
// A recording made before a counter existed reads with 0.
#[serde(default)]
pub struct RunCounters {
    /// Steps (13)'s denominator was singular (v = 0).
    pub singular_denominator_steps: u64,
    /// Steps (13) ran inside the convergence circles (z < 0).
    pub inside_circle_steps: u64,
    /// Steps (13)'s v was clamped into [0, v_max].
    pub speed_clamp_steps: u64,
    /// Steps kappa was clamped into [-kappa_max, kappa_max].
    pub curvature_clamp_steps: u64,
    /// Manoeuvres started from a non-conforming pose (inside the circles).
    pub manoeuvres_non_conforming: u64,
    /// Manoeuvres started for lack of progress (a stall, or driving away).
    pub manoeuvres_no_progress: u64,
    /// A train's staging manoeuvres (its leader staged for a straight final segment).
    pub manoeuvres_staging: u64,
    /// A train's axle references whose measured path curvature was clamped to kappa_max.
    pub axle_reference_clamps: u64,
    /// Axle controller steps whose torques hit the motor limit (all axles).
    pub axle_torque_saturations: u64,
    /// Axle controller steps whose ||xi||^2 was clamped for sampled stability (all axles).
    pub axle_xi_clamps: u64,
    /// Axle controller steps that refused a non-finite input (all axles).
    pub axle_rejected_inputs: u64,
    /// Wheel torque commands the plant clamped to the motor limit.
    pub plant_torque_saturations: u64,
    /// Non-finite wheel torque commands the plant replaced by 0.
    pub plant_non_finite_commands: u64,
    /// Plant steps that ended with a frame outside its model's range (an axle turned more than
    /// a right angle from its frame's chord: the frame folding up).
    pub plant_frame_out_of_range_steps: u64,
}

/// One manoeuvre of the supervisor, as reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManoeuvreEntry {
    /// When it began (s).
    pub time_s: f64,
    /// `non_conforming_start` (inside the circles when (13) took over), `no_progress` (a stall,
    /// or driving away) or `staging` (a train's leader staged for a straight final segment).
    pub cause: String,
    /// The Dubins word of the path driven.
    pub path: String,
    /// Its length (m).
    pub length_m: f64,
    /// The pose of O it started from [x_m, y_m, heading_rad] (a train's front axle).
    pub start: [f64; 3],
    /// The staging pose behind the target it drove to (a train's, behind the front slot).
    pub staging: [f64; 3],
}

impl ManoeuvreEntry {
    /// The manoeuvre a kinematic status reports (`manoeuvre_started` set).
    pub fn from_status(m: &KinematicStatus) -> Self {
        Self {
            time_s: m.manoeuvre_time_s,
            cause: ManoeuvreCause::name_of(m.manoeuvre_cause).to_owned(),
            path: PATH_WORDS
                .get(m.manoeuvre_path as usize)
                .copied()
                .unwrap_or("?")
                .to_owned(),
            length_m: m.manoeuvre_length_m,
            start: m.manoeuvre_from,
            staging: m.manoeuvre_staging,
        }
    }
}

/// The summary of a run plus what it did: the object `simulate --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulationReport {
    /// Table 1 and the run-wide figures.
    #[serde(flatten)]
    pub summary: RunSummary,
    /// Manoeuvres the supervisor ran.
    pub manoeuvres: u64,
    /// What each manoeuvre did.
    pub manoeuvre_log: Vec<ManoeuvreEntry>,
    /// Interaction case, 1 to 3.
    pub case: u8,
    /// Number of axles.
    pub n_axles: usize,
    /// Simulated time (s).
    pub duration_s: f64,
    /// Guard and saturation counters.
    pub counters: RunCounters,
    /// The plant's watchdog.
    pub watchdog: WatchdogCounters,
}

impl SimulationReport {
    /// The report of a plant step function's run.
    pub fn from_plant(plant: &PlantStep, case: u8) -> Self {
        let k = plant.kinematic().map_or([0; 7], |s| s.counters);
        let axles = plant
            .axle_counters()
            .iter()
            .fold([0u64; 3], |a, c| [a[0] + c[0], a[1] + c[1], a[2] + c[2]]);
        let p = plant.plant().counters();
        Self {
            summary: plant.summary(),
            manoeuvres: k[0],
            manoeuvre_log: plant
                .manoeuvres()
                .iter()
                .map(ManoeuvreEntry::from_status)
                .collect(),
            case,
            n_axles: plant.plant().n_axles(),
            duration_s: plant.plant().time_s(),
            counters: RunCounters {
                manoeuvres_non_conforming: k[1],
                manoeuvres_no_progress: k[2],
                manoeuvres_staging: k[0].saturating_sub(k[1] + k[2]),
                axle_reference_clamps: plant.kinematic().map_or(0, |s| s.reference_clamps),
                singular_denominator_steps: k[3],
                inside_circle_steps: k[4],
                speed_clamp_steps: k[5],
                curvature_clamp_steps: k[6],
                axle_torque_saturations: axles[0],
                axle_xi_clamps: axles[1],
                axle_rejected_inputs: axles[2],
                plant_torque_saturations: p.torque_saturations,
                plant_non_finite_commands: p.non_finite_commands,
                plant_frame_out_of_range_steps: p.frame_out_of_range_steps,
            },
            watchdog: plant.watchdog(),
        }
    }
}
