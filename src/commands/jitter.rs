//! `cfmmr jitter`: the wake-up latency of a fixed-rate loop, measured as cyclictest does; or,
//! with a recording, the recorded jitter of each node of that run.

use super::bad_input;
use super::print::{print_json, print_timing_table};
use cfmmr_observer::log::{RecordedJitter, RunLog};
use cfmmr_runtime::rt::jitter::{JitterError, JitterOptions, JitterReport, measure};
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr jitter`.
#[derive(clap::Args)]
pub struct Args {
    /// A recording of `launch --record`: report its nodes' recorded jitter.
    #[arg(conflicts_with_all = ["rate_hz", "duration_s", "priority", "cpu", "load"])]
    file: Option<PathBuf>,
    /// Loop rate (Hz).
    #[arg(long = "rate-hz")]
    rate_hz: Option<f64>,
    /// Measurement time (s).
    #[arg(long = "duration-s")]
    duration_s: Option<f64>,
    /// SCHED_FIFO priority 1-99 (0: SCHED_OTHER); refused priority is a warning.
    #[arg(long)]
    priority: Option<u8>,
    /// Pin the loop to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// Load every core with a busy thread while measuring.
    #[arg(long)]
    load: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
}

/// Measures (or reads the recording) and prints.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if let Some(file) = &a.file {
        return match RunLog::read(file) {
            Ok(log) => print_recorded_jitter(&log.jitter(), a.json),
            Err(e) => {
                eprintln!("cfmmr jitter: {e}");
                Ok(bad_input())
            }
        };
    }
    let opts = JitterOptions {
        rate_hz: a.rate_hz.unwrap_or(1000.0),
        duration_s: a.duration_s.unwrap_or(10.0),
        priority: a.priority.unwrap_or(0),
        cpu: a.cpu,
        load: a.load,
        mlockall: true,
    };
    match measure(&opts) {
        Ok(r) => print_jitter(&r, a.json),
        Err(e @ JitterError::Invalid { .. }) => {
            eprintln!("cfmmr jitter: {e}");
            Ok(bad_input())
        }
        Err(e) => Err(e.into()),
    }
}

fn print_jitter(r: &JitterReport, json: bool) -> anyhow::Result<ExitCode> {
    if json {
        print_json(r)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "cfmmr jitter: {} Hz for {} s{}, priority {} (SCHED_{}), cpu {}, mlockall {}",
        r.rate_hz,
        r.duration_s,
        if r.load { " under load" } else { "" },
        r.rt.priority,
        if r.rt.priority > 0 { "FIFO" } else { "OTHER" },
        r.rt.cpu.map_or("any".into(), |c| c.to_string()),
        r.rt.mlockall
    );
    for w in &r.rt.warnings {
        println!("  warning: {w}");
    }
    println!("  wake-up latency (us), {} samples:", r.samples);
    println!(
        "    min {:.1}  mean {:.1}  p50 {:.1}  p90 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}",
        r.min_us, r.mean_us, r.p50_us, r.p90_us, r.p99_us, r.p99_9_us, r.max_us
    );
    println!(
        "  cycles that woke more than a period late: {}; periods skipped after them: {}",
        r.over_period, r.skipped
    );
    Ok(ExitCode::SUCCESS)
}

fn print_recorded_jitter(r: &RecordedJitter, json: bool) -> anyhow::Result<ExitCode> {
    if json {
        print_json(r)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "cfmmr jitter: {} ({} run, {} messages, {} events)",
        r.file,
        r.mode.as_deref().unwrap_or("unknown"),
        r.messages,
        r.events
    );
    if let Some(d) = &r.damage {
        println!("  warning: {d}");
    }
    print_timing_table(&r.nodes, &r.data_age, &r.actuation_skew);
    match r.snapshot_agrees {
        Some(true) => {
            println!("  the final histogram snapshot in the file agrees with these figures")
        }
        Some(false) => println!(
            "  warning: the final histogram snapshot in the file differs from these figures \
             (samples were lost before recording)"
        ),
        None => {
            println!("  the file has no final histogram snapshot (the run did not end cleanly)")
        }
    }
    Ok(ExitCode::SUCCESS)
}
