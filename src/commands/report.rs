//! `cfmmr report FILE`: a recorded run's summary, timing and plots.

use super::bad_input;
use super::print::{print_json, print_simulation, print_timing_table, progress};
use anyhow::Context;
use cfmmr_observer::log::report::{RunReport, default_out_dir, report};
use cfmmr_observer::log::{RunLog, Streams};
use cfmmr_runtime::Config;
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr report`.
#[derive(clap::Args)]
pub struct Args {
    /// A recording of `launch --record`.
    file: PathBuf,
    /// Where the plots go (default: `<file stem>-report` beside the file).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object (the summary `launch --json` printed, plus timing and plots).
    #[arg(long)]
    json: bool,
}

/// Reads the recording once, draws the plots, prints the report.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let read = RunLog::read_with(&a.file, Streams::Report, progress("reading", &a.file))
        .and_then(|mut log| log.lines().map(|lines| (log, lines)));
    let (log, run) = match read {
        Ok(x) => x,
        Err(e) => {
            eprintln!("cfmmr report: {e}");
            return Ok(bad_input());
        }
    };
    let out = a.out.unwrap_or_else(|| default_out_dir(&a.file));
    report(&log, &run, &out)
        .context("drawing the plots")
        .and_then(|r| print_report(&r, &run.config, a.json))
}

fn print_report(r: &RunReport, cfg: &Config, json: bool) -> anyhow::Result<ExitCode> {
    if json {
        print_json(r)?;
        return Ok(ExitCode::SUCCESS);
    }
    match &r.summary {
        Some(s) => print_simulation("report", cfg, s),
        None => println!(
            "cfmmr report: {}: no run summary recorded (the run did not end cleanly)",
            r.file
        ),
    }
    println!("  run {} ({}), from {}", r.run_id, r.mode, r.file);
    if let Some(d) = &r.damage {
        println!("  warning: {d}");
    }
    println!("  timing (us), from the recorded messages:");
    let t = &r.telemetry;
    print_timing_table(&t.nodes, &t.data_age, &t.actuation_skew);
    println!("  plots:");
    for p in &r.plots {
        println!("    {p}");
    }
    Ok(ExitCode::SUCCESS)
}
