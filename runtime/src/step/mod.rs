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
