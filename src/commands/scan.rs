//! `cfmmr scan CONFIG`: the closed loop from a grid of start poses, on every core.

use super::print::print_json;
use super::{bad_input, load};
use anyhow::Context;
use cfmmr_runtime::step::scan::{ScanReport, scan};
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr scan`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario config (TOML); its [scan] table sets the grid.
    config: PathBuf,
    /// Override a config key with a TOML value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print one JSON object instead of the human summary.
    #[arg(long)]
    json: bool,
}

/// Runs the scan and prints the shares that converge and stall.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let Some(cfg) = load(&a.config, &a.set) else {
        return Ok(bad_input());
    };
    let report: ScanReport = scan(&cfg).context("scanning start poses")?;
    if a.json {
        print_json(&report)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "cfmmr scan: {} poses ({} distances in [{}, {}] m x {} bearings x {} headings), {:.0} s each, supervisor {}",
        report.poses,
        cfg.scan.distances,
        cfg.scan.distance_range_m[0],
        cfg.scan.distance_range_m[1],
        cfg.scan.bearings,
        cfg.scan.headings,
        cfg.scan.duration_s,
        if cfg.kinematic.supervisor {
            "on"
        } else {
            "off"
        }
    );
    println!(
        "  converged {:.2} %  stalled {:.2} %  other {:.2} %",
        100.0 * report.converged_share,
        100.0 * report.stalled_share,
        100.0 * (1.0 - report.converged_share - report.stalled_share)
    );
    println!(
        "  bound violations: {} steps ({} of them by an axle's reference)",
        report.bound_violations, report.axle_bound_violations
    );
    println!(
        "  manoeuvres: {} in all, {:.3} per pose",
        report.manoeuvres,
        report.manoeuvres as f64 / report.poses.max(1) as f64
    );
    println!(
        "  wall time {:.1} s on {} threads",
        report.wall_time_s, report.threads
    );
    Ok(ExitCode::SUCCESS)
}
