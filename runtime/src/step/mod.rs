//! The step functions of the three node kinds, over wire messages ([`PlantStep`],
//! [`KinematicStep`], [`AxleStep`]), the input guard every control node puts in front of them,
//! the in-process closed loop that chains them ([`closed_loop`]), its report, the start-pose
//! scan and the Monte Carlo campaign. Both drivers call exactly these: the in-process loop passes
//! the messages by value, the processes (`node`) pass them over iceoryx2. That is what makes a
//! lockstep run equal `simulate` bit for bit.
//!
//! A step function is pure apart from its own state: it never reads a clock (stamps come in as
//! arguments), never allocates after construction and never fails. Nothing here knows of
//! iceoryx2, processes or the clock.

pub mod campaign;
pub mod closed_loop;
pub mod guard;
pub mod report;
pub mod scan;

mod axle;
mod kinematic;
mod plant;

pub use axle::AxleStep;
pub use closed_loop::{ClosedLoop, simulate};
pub use kinematic::{KinematicStep, PATH_WORDS};
pub use plant::{PlantStep, WatchdogCounters};
pub use report::{ManoeuvreEntry, RunCounters, SimulationReport};

use cfmmr_controllers::Pose;

fn to_plant(p: Pose) -> cfmmr_plant::Pose {
    cfmmr_plant::Pose {
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: p.heading_rad,
    }
}

fn plant_xyh(p: cfmmr_plant::Pose) -> [f64; 3] {
    [p.x_m, p.y_m, p.heading_rad]
}

/// A wire pose [x_m, y_m, heading_rad] of a controllers' pose.
pub fn xyh(p: Pose) -> [f64; 3] {
    [p.x_m, p.y_m, p.heading_rad]
}

/// The controllers' pose of a wire pose.
pub fn pose(a: [f64; 3]) -> Pose {
    Pose::new(a[0], a[1], a[2])
}

/// The controllers' wrapping of an angle to (-pi, pi], for readers of recorded poses.
pub fn wrap_angle(a: f64) -> f64 {
    cfmmr_controllers::wrap_angle(a)
}

/// The model's conversion of encoder count increments into speed and yaw rate, as the plant's
/// own speeds over one step are made (`cfmmr_plant::sensors`), over any number of plant steps.
#[derive(Debug, Clone, Copy)]
struct CountSpeeds {
    metres_per_count: f64,
    half_inv_track: f64,
    plant_dt_s: f64,
}

impl CountSpeeds {
    /// The model's wheel radius and half track, the encoders' counts per revolution.
    fn new(config: &crate::config::Config) -> Self {
        let model = config.axle_model();
        let cpr = config.plant.encoder_counts_per_rev as f64;
        Self {
            metres_per_count: 2.0 * std::f64::consts::PI * model.wheel_radius_m / cpr,
            half_inv_track: 0.5 / model.half_track_m,
            plant_dt_s: config.plant_dt_s(),
        }
    }

    /// The speed and yaw rate of `s`'s axle over the plant steps since `from` (a step and its
    /// counts); the sample's own over one step (or none), bit for bit.
    ///
    /// The increments of the counts over a period telescope: each reading's noise enters once,
    /// divided by the period, instead of once a step.
    fn since(&self, s: &crate::wire::SensorSample, from: Option<(u64, [i64; 2])>) -> (f64, f64) {
        match from {
            Some((step, counts)) if s.step > step + 1 => {
                let inv_t = 1.0 / ((s.step - step) as f64 * self.plant_dt_s);
                let ds_left_m = s.counts[0].wrapping_sub(counts[0]) as f64 * self.metres_per_count;
                let ds_right_m = s.counts[1].wrapping_sub(counts[1]) as f64 * self.metres_per_count;
                (
                    0.5 * (ds_right_m + ds_left_m) * inv_t,
                    (ds_right_m - ds_left_m) * self.half_inv_track * inv_t,
                )
            }
            _ => (s.speed_mps, s.yaw_rate_radps),
        }
    }
}
