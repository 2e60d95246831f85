//! `cfmmr launch CONFIG`: a run as separate processes over shared memory, supervised.

use super::parse::{parse_live, parse_remote, parse_run_id};
use super::print::{print_json, print_simulation, print_timing_table};
use super::{Mode, bad_input, load};
use anyhow::Context;
use cfmmr_runtime::Config;
use cfmmr_runtime::node::report::TelemetryReport;
use cfmmr_runtime::rt::signal_name;
use cfmmr_runtime::supervise::{
    LaunchError, LaunchOptions, LaunchReport, Outcome, current_exe, prepare,
};
use cfmmr_runtime::wire::NodeKind;
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr launch`.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario config (TOML).
    config: PathBuf,
    /// Override a config key with a TOML value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Fixed-rate real-time loops, or lockstep (deterministic, equals `simulate`).
    #[arg(long, value_enum, default_value = "realtime")]
    mode: Mode,
    /// Run length (s); overrides scenario.duration_s.
    #[arg(long = "duration-s", value_name = "S")]
    duration_s: Option<f64>,
    /// The run's id, the service-name prefix `cfmmr/<RUN_ID>/` (default: from pid and time).
    #[arg(long = "run-id", value_name = "RUN_ID", value_parser = parse_run_id)]
    run_id: Option<String>,
    /// Record every topic to an MCAP file (without PATH: `<run_id>.mcap` in the working
    /// directory).
    #[arg(long, value_name = "PATH", num_args = 0..=1)]
    record: Option<Option<PathBuf>>,
    /// Serve the run live to Foxglove over its WebSocket protocol on HOST:PORT (default
    /// 127.0.0.1:8765; port 0 picks a free one).
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765", value_parser = parse_live)]
    live: Option<String>,
    /// A controller that runs on another host, over `cfmmr bridge`: `kinematic` or `axleN`
    /// (repeatable). It is not started here; the command that starts it is printed.
    #[arg(long = "remote", value_name = "NODE", value_parser = parse_remote)]
    remote: Vec<NodeKind>,
    /// Print one JSON object instead of the human summary.
    #[arg(long)]
    json: bool,
}

/// Launches the run, waits for its end, prints the report.
pub fn run(mut a: Args) -> anyhow::Result<ExitCode> {
    if let Some(d) = a.duration_s {
        a.set.push(format!("scenario.duration_s={d:?}"));
    }
    let Some(cfg) = load(&a.config, &a.set) else {
        return Ok(bad_input());
    };
    let n = cfg.robot.n_axles;
    if let Some(NodeKind::Axle(i)) = a
        .remote
        .iter()
        .find(|k| matches!(k, NodeKind::Axle(i) if *i >= n))
    {
        eprintln!(
            "cfmmr launch: --remote axle{}: the config has {n} axles (axle1-axle{n})",
            i + 1
        );
        return Ok(bad_input());
    }
    let options = LaunchOptions {
        mode: a.mode.into(),
        exe: current_exe(),
        run_id: a.run_id,
        // `--record` without a path: the supervisor names the file after the run.
        record: a.record.map(Option::unwrap_or_default),
        live: a.live,
        remote: a.remote,
        recover: |path| cfmmr_telemetry::recover::recover(path).map_err(|e| e.to_string()),
    };
    let prepared = match prepare(&cfg, options) {
        Ok(p) => p,
        // Another live run's id or recording: bad input, named.
        Err(e @ LaunchError::Claimed(_)) => {
            eprintln!("cfmmr launch: {e}");
            return Ok(bad_input());
        }
        Err(e) => return Err(e).context("launching the run"),
    };
    // A remote node runs on another host, over a bridge: say how to start it there.
    for (kind, command) in prepared.remote_commands() {
        eprintln!(
            "cfmmr launch: {} runs remotely; start it within {} ms: {command}",
            kind.name(),
            cfg.realtime.startup_ms
        );
    }
    let (report, signal) = prepared.run().context("launching the run")?;
    if a.json {
        print_json(&report)?;
    } else {
        print_report(&cfg, &report);
    }
    print_ending(&report, signal);
    Ok(ExitCode::from(report.exit_code(signal)))
}

/// The human report: the summary, each node's end, telemetry's figures.
fn print_report(cfg: &Config, report: &LaunchReport) {
    if let Some(s) = &report.summary {
        print_simulation("launch", cfg, s);
    }
    println!(
        "  run {} ({}), {:.2} s wall time, {} stale iceoryx2 nodes cleaned",
        report.run_id,
        report.mode.name(),
        report.wall_time_s,
        report.stale_nodes_cleaned
    );
    for n in &report.nodes {
        println!(
            "    {:<10} pid {:<7} {:<28} loops {:>8}  overruns {:>5}  skipped {:>5}",
            n.node, n.pid, n.exit, n.loops, n.overruns, n.skipped
        );
        for w in n.report.iter().flat_map(|r| &r.rt().warnings) {
            println!("      warning: {w}");
        }
    }
    if let Some(t) = &report.telemetry {
        print_telemetry(t);
    }
}

/// Telemetry's figures: the timing table, drops, the recording.
fn print_telemetry(t: &TelemetryReport) {
    println!("  telemetry (us):");
    print_timing_table(&t.nodes, &t.data_age, &t.actuation_skew);
    let dropped: u64 = t.topics.iter().map(|x| x.dropped).sum();
    println!("    samples dropped on any topic: {dropped}");
    if let Some(r) = &t.recording {
        let unrecorded: u64 = t.topics.iter().map(|x| x.record_dropped).sum();
        println!(
            "  recorded {} messages to {} ({:.2} MB), {unrecorded} not recorded{}",
            r.messages,
            r.path,
            r.bytes as f64 / 1e6,
            r.error
                .as_deref()
                .map_or(String::new(), |e| format!(", error: {e}"))
        );
    }
}

/// What ended the run, on standard error: a recovery, an interruption, a failure.
fn print_ending(report: &LaunchReport, signal: Option<i32>) {
    if let Some(r) = &report.recording_recovered {
        eprintln!(
            "cfmmr launch: the recorder died; its file was recovered whole with {} messages \
             ({} -> {} bytes; {})",
            r.messages,
            r.bytes_before,
            r.bytes_after,
            r.damage.as_deref().unwrap_or("it was whole")
        );
    }
    if let Some(e) = &report.recording_recovery_error {
        eprintln!("cfmmr launch: cannot recover the recording: {e}");
    }
    match report.outcome {
        Outcome::Completed => {}
        Outcome::Interrupted => eprintln!(
            "cfmmr launch: interrupted by {}",
            signal.map_or("a signal", signal_name)
        ),
        Outcome::NodeFailed => eprintln!(
            "cfmmr launch: node {}",
            report.failure.as_deref().unwrap_or("failed")
        ),
        Outcome::RecordingFailed => eprintln!(
            "cfmmr launch: {}",
            report.failure.as_deref().unwrap_or("the recording failed")
        ),
    }
}
