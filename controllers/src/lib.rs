//! Pure control laws of the CFMMR: the bounded kinematic law (13)-(14) with its supervisor, the
//! cascade (35)-(36) and, for trains of three or more axles, follow-the-leader references, the per-axle robust nonlinear damping law (18)-(31), and the three
//! interaction structures of Sect. V.B.
//!
//! Every law takes time as an argument, never reads a clock, never allocates per step and never
//! fails: parameters are validated at construction, then the step saturates and counts.

pub mod axle;
pub mod cascade;
pub mod geometry;
pub mod interaction;
pub mod kinematic;
pub mod supervisor;
pub mod train;

pub use geometry::{Pose, centre_pose, wrap_angle};
