//! The runtime of cfmmr: the scenario config, the deterministic in-process closed loop that
//! `cfmmr simulate` runs, the start-pose scan, the multi-process drivers over iceoryx2 that
//! `cfmmr launch` supervises, telemetry, and the readers of its recordings.

pub mod bridge;
pub mod closed_loop;
pub mod config;
pub mod guard;
pub mod jitter;
pub mod launch;
pub mod live;
pub mod node;
pub mod observe;
pub mod ports;
pub mod replay;
pub mod report;
pub mod republish;
pub mod rt;
pub mod runlog;
pub mod scan;
pub mod steps;
pub mod wire;

pub use closed_loop::{ClosedLoop, SimulationReport, simulate};
pub use config::{Config, ConfigLoadError};
