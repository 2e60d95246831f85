//! `cfmmr simulate CONFIG`: the whole closed loop in one process, deterministically.

use super::print::{print_json, print_simulation};
use super::{bad_input, load};
use anyhow::Context;
use cfmmr_runtime::simulate;
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr simulate`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario config (TOML).
    config: PathBuf,
    /// Override a config key with a TOML value, e.g. --set scenario.case=2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print one JSON object instead of the human summary.
    #[arg(long)]
    json: bool,
}

/// Runs the scenario for its duration and prints the summary.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let Some(cfg) = load(&a.config, &a.set) else {
        return Ok(bad_input());
    };
    let report = simulate(&cfg).context("building the closed loop")?;
    if a.json {
        print_json(&report)?;
    } else {
        print_simulation("simulate", &cfg, &report);
    }
    Ok(ExitCode::SUCCESS)
}
