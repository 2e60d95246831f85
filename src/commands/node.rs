//! `cfmmr node KIND ...`: one process of a run, started by `launch` (or by hand, for a node on
//! another host). It runs until its end or SIGINT/SIGTERM and prints its report as one JSON line.

use super::print::print_json;
use super::{Mode, bad_input, load};
use anyhow::Context;
use cfmmr_runtime::node::epoch::{CLOCK_WAIT, EpochClock, epoch_on_this_host};
use cfmmr_runtime::node::report::NodeFailure;
use cfmmr_runtime::node::{self, NodeRunError, RunArgs};
use cfmmr_runtime::wire::NodeKind;
use std::path::PathBuf;
use std::process::ExitCode;

/// Which node a process runs.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Kind {
    Plant,
    Kinematic,
    Axle,
    Telemetry,
    Live,
}

/// Which clock `--epoch-ns` is on.
#[derive(Clone, Copy, clap::ValueEnum)]
enum EpochClockArg {
    /// This host's.
    Local,
    /// The run host's, moved onto this host's through this host's bridge.
    Bridge,
}

/// `cfmmr node`.
#[derive(clap::Args)]
pub struct Args {
    /// plant, kinematic, axle, telemetry or live.
    #[arg(value_enum)]
    kind: Kind,
    /// Axle index (0 = front), for `axle`.
    #[arg(long, default_value_t = 0)]
    index: usize,
    /// The run's resolved config.
    #[arg(long)]
    config: PathBuf,
    /// The run id.
    #[arg(long = "run-id")]
    run_id: String,
    /// The driver.
    #[arg(long, value_enum)]
    mode: Mode,
    /// The common epoch of the real-time loops (CLOCK_MONOTONIC ns).
    #[arg(long = "epoch-ns")]
    epoch_ns: u64,
    /// Which clock `--epoch-ns` is on: `local` (this host's), or `bridge` (the run host's:
    /// moved onto this host's with the offset this host's `cfmmr bridge` measured; `launch`
    /// prints it in a remote node's command).
    #[arg(long = "epoch-clock", value_enum, default_value = "local")]
    epoch_clock: EpochClockArg,
    /// Plant steps of the run.
    #[arg(long)]
    steps: u64,
    /// For `plant`: a telemetry node runs (the plant waits for it before step 0).
    #[arg(long = "with-telemetry")]
    with_telemetry: bool,
    /// For `telemetry`: record to this MCAP file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// For `live`: serve Foxglove on HOST:PORT.
    #[arg(long)]
    live: Option<String>,
    /// The run's roster (from `launch`): who may publish each input. Without it a node takes
    /// its inputs from any publisher (a node started by hand on another host).
    #[arg(long)]
    roster: Option<PathBuf>,
}

/// A control node's result; when it could not run, what it says of why goes to the supervisor
/// first (a line of JSON: the peer it waited for, when one fell silent).
fn failed<T>(kind: NodeKind, r: Result<T, NodeRunError>) -> anyhow::Result<T> {
    r.map_err(|e| {
        let failure = NodeFailure {
            node: kind.name(),
            error: e.to_string(),
            silent: e.silence(),
            recording: None,
        };
        let _ = print_json(&failure);
        anyhow::Error::new(e).context(format!("node {}", kind.name()))
    })
}

/// Runs the node to its end and prints its report.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let Some(config) = load(&a.config, &[]) else {
        return Ok(bad_input());
    };
    let kind = match a.kind {
        Kind::Plant => NodeKind::Plant,
        Kind::Kinematic => NodeKind::Kinematic,
        Kind::Telemetry => NodeKind::Telemetry,
        Kind::Live => NodeKind::Live,
        Kind::Axle if a.index < config.robot.n_axles => NodeKind::Axle(a.index),
        Kind::Axle => {
            eprintln!(
                "cfmmr node: --index {} is out of range for robot.n_axles = {}",
                a.index, config.robot.n_axles
            );
            return Ok(bad_input());
        }
    };
    let mut run = RunArgs {
        config,
        run_id: a.run_id,
        mode: a.mode.into(),
        epoch_ns: a.epoch_ns,
        steps: a.steps,
        roster: a.roster,
    };
    let clock = match a.epoch_clock {
        EpochClockArg::Local => EpochClock::Local,
        EpochClockArg::Bridge => EpochClock::Bridge,
    };
    run.epoch_ns = failed(kind, epoch_on_this_host(&run, clock, CLOCK_WAIT))?;
    let context = || format!("node {}", kind.name());
    match kind {
        NodeKind::Plant => print_json(&failed(kind, node::run_plant(&run, a.with_telemetry))?),
        NodeKind::Kinematic => print_json(&failed(kind, node::run_kinematic(&run))?),
        NodeKind::Axle(i) => print_json(&failed(kind, node::run_axle(&run, i))?),
        NodeKind::Telemetry => {
            let r = cfmmr_observer::recorder::run(&run, a.record.as_deref()).inspect_err(|e| {
                // A recording that cannot even begin is said as such to the supervisor.
                if let Some(recording) = e.recording().cloned() {
                    let _ = print_json(&NodeFailure {
                        node: kind.name(),
                        error: e.to_string(),
                        silent: None,
                        recording: Some(recording),
                    });
                }
            });
            print_json(&r.with_context(context)?)
        }
        NodeKind::Live => {
            let addr = a.live.as_deref().unwrap_or("127.0.0.1:8765");
            let serving = |url: &str| {
                eprintln!(
                    "cfmmr: serving run {} to Foxglove at {url} (open it with Open connection > \
                     Foxglove WebSocket)",
                    run.run_id
                );
            };
            let r = cfmmr_observer::live::run(&run, addr, serving);
            print_json(&r.with_context(context)?)
        }
    }?;
    Ok(ExitCode::SUCCESS)
}
