//! `cfmmr replay FILE`: a recording republished over iceoryx2 at its recorded pace; with
//! `--verify`, its controllers re-run on their recorded inputs; with `--resimulate`, its loop
//! re-run with ideal timing.

use super::bad_input;
use super::parse::parse_live;
use super::print::{print_json, progress};
use cfmmr_observer::log::republish::{ReplayOptions, replay};
use cfmmr_observer::log::resimulate::ResimulateReport;
use cfmmr_observer::log::verify::VerifyReport;
use cfmmr_observer::log::{RunLog, Streams};
use cfmmr_runtime::rt::stop_on_signals;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `cfmmr replay`.
#[derive(clap::Args)]
pub struct Args {
    /// A recording of `launch --record`.
    file: PathBuf,
    /// Re-run the recorded controllers and compare (exit 1 when a lockstep run differs).
    #[arg(long, conflicts_with = "resimulate")]
    verify: bool,
    /// Re-run plant and controllers with ideal timing and compare the outcome.
    #[arg(long)]
    resimulate: bool,
    /// With --verify or --resimulate: a partial comparison (a damaged or cut file) exits 0 when
    /// what was compared holds; it is still reported as partial.
    #[arg(long = "allow-partial")]
    allow_partial: bool,
    /// Speed factor: 1 the recorded pace, 0 as fast as possible.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    rate: f64,
    /// Start over at the end, until Ctrl-C.
    #[arg(long = "loop")]
    looped: bool,
    /// Only topics matching PATTERN (`*` matches anything; repeatable), e.g. 'sensors/*'.
    #[arg(long = "topics", value_name = "PATTERN")]
    topics: Vec<String>,
    /// Skip this much of the recording first (s).
    #[arg(
        long = "start-offset-s",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    start_offset_s: f64,
    /// Replay at most this much of it (s).
    #[arg(long = "duration-s", allow_negative_numbers = true)]
    duration_s: Option<f64>,
    /// Publish under `cfmmr/<ID>/...` (default: `replay-<pid>`).
    #[arg(long = "run-id")]
    run_id: Option<String>,
    /// Also serve the replay live to Foxglove on HOST:PORT (default 127.0.0.1:8765).
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765", value_parser = parse_live)]
    live: Option<String>,
    /// Print one JSON object instead of the summary.
    #[arg(long)]
    json: bool,
}

/// Republishes, verifies or resimulates, as the flags say.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if !a.verify && !a.resimulate {
        let opts = ReplayOptions {
            rate: a.rate,
            looped: a.looped,
            topics: a.topics,
            start_offset_s: a.start_offset_s,
            duration_s: a.duration_s,
            run_id: a
                .run_id
                .unwrap_or_else(|| format!("replay-{}", std::process::id())),
            live: a.live,
        };
        return Ok(republish(&a.file, &opts, a.json));
    }
    // The controllers (or the ideal loop) run while the file is read.
    let streams = match a.verify {
        true => Streams::Verify,
        false => Streams::Resimulate,
    };
    let read = RunLog::read_with(&a.file, streams, progress("reading", &a.file));
    let printed = read.and_then(|mut log| match a.verify {
        true => log
            .verify()
            .map(|r| print_verify(&r, a.json, a.allow_partial)),
        false => log
            .resimulate()
            .map(|r| print_resimulate(&r, a.json, a.allow_partial)),
    });
    printed.unwrap_or_else(|e| {
        eprintln!("cfmmr replay: {e}");
        Ok(bad_input())
    })
}

fn print_verify(r: &VerifyReport, json: bool, allow_partial: bool) -> anyhow::Result<ExitCode> {
    let lockstep = r.mode == "lockstep";
    if json {
        print_json(r)?;
    } else {
        println!(
            "cfmmr replay --verify: {} ({} run): {} recorded outputs re-computed, {} without their inputs",
            r.file, r.mode, r.compared, r.unverifiable
        );
        if let Some(d) = &r.damage {
            println!("  damage: {d}");
        }
        if let Some(p) = &r.partial {
            println!("  partial: {p}");
        }
        match &r.first_difference {
            None if r.compared == 0 => println!("  nothing compared: NOT verified"),
            None if !r.verified => {
                println!("  identical as far as read, but NOT verified: the file is not whole")
            }
            None => println!("  identical: every output matches its replay bit for bit"),
            Some(f) => {
                println!(
                    "  first difference: step {}, {} {}: recorded {:e}, replayed {:e}",
                    f.step, f.topic, f.field, f.recorded, f.replayed
                );
                println!("  fields that differ (largest absolute difference):");
                for d in &r.fields {
                    println!(
                        "    {:<12} {:<20} {:>8} times from step {:>6}  max {:.3e}",
                        d.topic, d.field, d.count, d.first_step, d.max_abs_difference
                    );
                }
            }
        }
    }
    // A lockstep run must replay exactly and whole; a real-time one reports its differences,
    // but nothing compared or a damaged file fails either. `--allow-partial` accepts a damaged
    // file's partial comparison, never an empty one or a difference.
    let failed = match (lockstep, allow_partial && r.partial.is_some()) {
        (_, true) => r.compared == 0 || (lockstep && r.first_difference.is_some()),
        (true, false) => !r.verified,
        (false, false) => r.compared == 0 || r.damage.is_some(),
    };
    Ok(ExitCode::from(u8::from(failed)))
}

fn print_resimulate(
    r: &ResimulateReport,
    json: bool,
    allow_partial: bool,
) -> anyhow::Result<ExitCode> {
    // A partial comparison (a damaged or cut file, fewer steps than planned) fails unless
    // allowed; nothing compared always does.
    let failed = r.steps == 0 || (r.partial.is_some() && !allow_partial);
    let code = ExitCode::from(u8::from(failed));
    if json {
        print_json(r)?;
        return Ok(code);
    }
    println!(
        "cfmmr replay --resimulate: {} ({} run, {} steps) against ideal timing",
        r.file, r.mode, r.steps
    );
    if let Some(d) = &r.damage {
        println!("  damage: {d}");
    }
    if let Some(p) = &r.partial {
        println!("  partial: {p}");
    }
    println!(
        "  final O recorded ({:.4}, {:.4}, {:.4}), ideal ({:.4}, {:.4}, {:.4}): {:.4} m and {:.4} rad apart",
        r.recorded_final[0],
        r.recorded_final[1],
        r.recorded_final[2],
        r.ideal_final[0],
        r.ideal_final[1],
        r.ideal_final[2],
        r.final_position_difference_m,
        r.final_heading_difference_rad
    );
    println!(
        "  largest path difference {:.4} m, largest tracking-error (e) difference {:.4} m",
        r.max_path_difference_m, r.max_tracking_error_difference_m
    );
    println!(
        "  final error to the target: recorded {:.4} m ({}), ideal {:.4} m ({}); jitter {} the outcome",
        r.recorded_final_error_m,
        if r.recorded_converged {
            "converged"
        } else {
            "not converged"
        },
        r.ideal_final_error_m,
        if r.ideal_converged {
            "converged"
        } else {
            "not converged"
        },
        if r.outcome_changed {
            "changed"
        } else {
            "did not change"
        }
    );
    Ok(code)
}

/// `cfmmr replay FILE`: republishes, with a progress bar on a terminal; Ctrl-C stops it cleanly.
fn republish(file: &Path, opts: &ReplayOptions, json: bool) -> ExitCode {
    use std::io::{IsTerminal, Write};
    let stop = match stop_on_signals() {
        Ok(stop) => stop,
        Err(e) => {
            eprintln!("cfmmr replay: cannot install signal handlers: {e}");
            return ExitCode::FAILURE;
        }
    };
    let terminal = std::io::stderr().is_terminal();
    let bar = |done: f64, span: f64| {
        if terminal {
            let width = 40;
            let filled = ((done / span.max(1e-9)) * width as f64).clamp(0.0, width as f64) as usize;
            let _ = write!(
                std::io::stderr(),
                "\r[{}{}] {done:7.1} s / {span:.1} s",
                "=".repeat(filled),
                " ".repeat(width - filled)
            );
        }
    };
    let serving = |url: &str| eprintln!("cfmmr replay: serving to Foxglove at {url}");
    let result = replay(file, opts, &stop, bar, serving);
    if terminal {
        eprintln!();
    }
    let r = match result {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cfmmr replay: {e}");
            return ExitCode::from(2);
        }
    };
    if json {
        if let Err(e) = print_json(&r) {
            eprintln!("cfmmr replay: {e:#}");
            return ExitCode::FAILURE;
        }
    } else {
        println!(
            "cfmmr replay: {} -> cfmmr/{}/..., {} messages on {} topics, {} pass(es) of {:.3} s of log in {:.3} s (rate {})",
            r.file,
            r.run_id,
            r.messages,
            r.topics.len(),
            r.passes,
            r.log_span_s,
            r.wall_s,
            r.rate
        );
        if r.rate > 0.0 {
            let l = &r.lateness;
            println!(
                "  send lateness (us): p50 {:.1}  p90 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}",
                l.p50_us, l.p90_us, l.p99_us, l.p99_9_us, l.max_us
            );
        }
    }
    if r.interrupted {
        eprintln!("cfmmr replay: interrupted");
        return ExitCode::from(130);
    }
    ExitCode::SUCCESS
}
