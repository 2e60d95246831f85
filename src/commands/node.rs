//! `cfmmr node KIND ...`: one process of a run, started by `launch` (or by hand, for a node on
//! another host). It runs until its end or SIGINT/SIGTERM and prints its report as one JSON line.

use super::print::print_json;
use super::{Mode, bad_input, load};
use anyhow::Context;
use cfmmr_runtime::node::{self, RunArgs};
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
    let run = RunArgs {
        config,
        run_id: a.run_id,
        mode: a.mode.into(),
        epoch_ns: a.epoch_ns,
        steps: a.steps,
    };
    let context = || format!("node {}", kind.name());
    match kind {
        NodeKind::Plant => {
            print_json(&node::run_plant(&run, a.with_telemetry).with_context(context)?)
        }
        NodeKind::Kinematic => print_json(&node::run_kinematic(&run).with_context(context)?),
        NodeKind::Axle(i) => print_json(&node::run_axle(&run, i).with_context(context)?),
        NodeKind::Telemetry => {
            let r = cfmmr_observer::recorder::run(&run, a.record.as_deref());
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
