//! Pure model of a compliant framed wheeled modular mobile robot (CFMMR): the plant the controllers drive.
//!
//! It implements the axle dynamics (16) of the paper with E (4) and S (5), a corotational compliant frame
//! between neighbouring axles, smoothed friction, bounded seeded disturbances, optional wheel slip, torque
//! saturation, quantised wheel encoders and odometry. Ground truth ([`AxleTruth`]) is kept apart from what
//! the sensors report ([`AxleSensors`]).
//!
//! Architecture Invariant: this crate knows nothing about processes, ports, clocks or I/O; time enters only
//! as the fixed step `dt_s`, and a step never allocates, fails or panics.

mod disturbance;
mod frame;
mod geometry;
mod params;
mod plant;
mod readings;
mod sensors;

pub use frame::{FrameElement, FrameElementForces, FrameNode, frame_element_forces};
pub use geometry::{Pose, centre_pose, wrap_angle};
pub use params::{
    AxleParams, DisturbanceParams, EncoderParams, FrameParams, OdometryParams, PlantParams,
    PlantParamsError, PoseFixParams, SlipParams,
};
pub use plant::{Plant, PlantCounters, WheelTorques};
pub use readings::{AxleSensors, AxleTruth};
