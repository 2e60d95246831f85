//! The runtime of cfmmr (layer 1): the wire protocol and its one topic table (`wire`),
//! shared-memory ports (`ipc`), the clock and real-time setup (`rt`), the scenario config
//! (`config`), the step functions and the in-process closed loop (`step`), the control-node
//! processes and their drivers (`node`), and the supervisor of a run (`supervise`).
//!
//! It sits on the pure crates (plant, controllers, and telemetry's summary and histograms) and
//! under the observer (telemetry's process, the live view and the log tools), the bridge and the
//! binary. It never uses Zenoh, Foxglove, plotters or an MCAP reader: Cargo keeps them out (see
//! `Cargo.toml`).

pub mod config;
pub mod ipc;
pub mod node;
pub mod rt;
pub mod step;
pub mod supervise;
pub mod wire;

pub use config::{Config, ConfigLoadError};
pub use step::{ClosedLoop, SimulationReport, simulate};
