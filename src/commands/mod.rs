//! One module per task of the command line, each with its arguments (`Args`) and its `run`,
//! which calls into the library crates and prints; `print` holds what several tasks print alike.

pub mod bridge;
pub mod campaign;
mod campaign_plots;
pub mod check;
pub mod jitter;
pub mod launch;
pub mod node;
pub mod replay;
pub mod report;
pub mod scan;
pub mod simulate;

mod parse;
mod print;

use cfmmr_runtime::Config;
use std::path::Path;
use std::process::ExitCode;

/// The exit status of bad input.
fn bad_input() -> ExitCode {
    ExitCode::from(2)
}

/// Loads a config with its overrides; `None` (the error printed, naming the key) when it is refused.
fn load(path: &Path, set: &[String]) -> Option<Config> {
    match Config::load(path, set) {
        Ok(c) => Some(c),
        Err(e) => {
            eprintln!("cfmmr: {e}");
            None
        }
    }
}

/// How a node's run was chosen on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Mode {
    /// Fixed-rate real-time loops.
    Realtime,
    /// Lockstep: deterministic, equals `simulate`.
    Lockstep,
}

impl From<Mode> for cfmmr_runtime::node::DriveMode {
    fn from(m: Mode) -> Self {
        match m {
            Mode::Realtime => Self::Realtime,
            Mode::Lockstep => Self::Lockstep,
        }
    }
}
