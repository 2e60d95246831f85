//! `cfmmr check FILE`: a recording against a timing contract, for CI.

use super::bad_input;
use super::print::print_json;
use cfmmr_observer::log::RunLog;
use cfmmr_observer::log::check::{CheckOptions, CheckReport, check};
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr check`.
#[derive(clap::Args)]
pub struct Args {
    /// A recording of `launch --record`.
    file: PathBuf,
    /// Most deadline misses a node may have.
    #[arg(long = "max-misses", default_value_t = 0)]
    max_misses: u64,
    /// Largest data age at actuation an axle may show at --percentile (us); default: the
    /// plant period plus the axle period of the recorded config.
    #[arg(long = "max-data-age-us", allow_negative_numbers = true)]
    max_data_age_us: Option<f64>,
    /// The percentile the data age is judged at, in (0, 100].
    #[arg(long, default_value_t = 99.0, allow_negative_numbers = true)]
    percentile: f64,
    /// Report a run that did not complete (no run summary, fewer steps than planned, a failed
    /// outcome) instead of failing it: a deliberate partial check.
    #[arg(long = "allow-incomplete")]
    allow_incomplete: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// Judges the recording; exit 1 when a contract is broken.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let log = match RunLog::read(&a.file) {
        Ok(log) => log,
        Err(e) => {
            eprintln!("cfmmr check: {e}");
            return Ok(bad_input());
        }
    };
    let opts = CheckOptions {
        max_misses: a.max_misses,
        max_data_age_us: a.max_data_age_us,
        percentile: a.percentile,
        allow_incomplete: a.allow_incomplete,
    };
    match check(&log, &opts) {
        Ok(r) => print_check(&r, a.json),
        Err(e) => {
            eprintln!("cfmmr check: {e}");
            Ok(bad_input())
        }
    }
}

fn print_check(r: &CheckReport, json: bool) -> anyhow::Result<ExitCode> {
    if json {
        print_json(r)?;
    } else {
        println!(
            "cfmmr check: {} (at most {} deadline misses per node, data age p{} <= {:.1} us)",
            r.file, r.max_misses, r.percentile, r.max_data_age_us
        );
        for n in &r.nodes {
            let age = n
                .data_age_us
                .map_or(String::new(), |a| format!("  data age {a:.1} us"));
            println!(
                "  {:<12} {:<5} misses {:>6}{age}{}",
                n.node,
                n.verdict.to_uppercase(),
                n.deadline_misses,
                if n.reasons.is_empty() {
                    String::new()
                } else {
                    format!("  ({})", n.reasons.join("; "))
                }
            );
        }
        println!("  {}", if r.pass { "PASS" } else { "FAIL" });
    }
    Ok(ExitCode::from(if r.pass { 0 } else { 1 }))
}
