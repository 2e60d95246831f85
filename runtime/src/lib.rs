//! The runtime of cfmmr: the scenario config, the deterministic in-process closed loop that
//! `cfmmr simulate` runs, and the start-pose scan. (The multi-process drivers over iceoryx2 come
//! with `cfmmr launch`.)

pub mod closed_loop;
pub mod config;
pub mod jitter;
pub mod launch;
pub mod node;
pub mod ports;
pub mod rt;
pub mod scan;
pub mod steps;
pub mod wire;

pub use closed_loop::{ClosedLoop, SimulationReport, simulate};
pub use config::{Config, ConfigLoadError};
