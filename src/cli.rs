//! The command line: one subcommand per task, each with its arguments in its module under
//! `commands/`.

use crate::commands::{
    bridge, campaign, check, jitter, launch, node, replay, report, scan, simulate,
};
use clap::{Parser, Subcommand};

/// Real-time control runtime for compliant framed wheeled modular mobile robots.
#[derive(Parser)]
#[command(
    name = "cfmmr",
    version,
    about = "Real-time control runtime for compliant framed wheeled modular mobile robots"
)]
pub struct Cli {
    /// The task.
    #[command(subcommand)]
    pub command: Command,
}

/// The tasks.
#[derive(Subcommand)]
pub enum Command {
    /// Run the whole closed loop in one process, deterministically, and print the summary.
    Simulate(simulate::Args),
    /// Run plant, kinematic controller and one controller per axle as separate processes over
    /// iceoryx2 shared memory, and print the summary.
    Launch(launch::Args),
    /// One node process of a run (started by `launch`).
    #[command(hide = true)]
    Node(node::Args),
    /// Measure the wake-up latency of a fixed-rate loop, as cyclictest does (mlockall, absolute
    /// CLOCK_MONOTONIC timer, histogram), to qualify a machine before a real-time run.
    ///
    /// With a recording (`cfmmr jitter run.mcap`), reports instead the recorded jitter of each
    /// node of that run.
    Jitter(jitter::Args),
    /// Check a recording against a timing contract, for CI: prints each node's verdict and exits
    /// 1 when a contract is broken (deadline misses, data age, a damaged or incomplete file).
    Check(check::Args),
    /// Replay a recording: republish its samples over iceoryx2 with their recorded timing, under
    /// a run id of its own, for live nodes and viewers. `--verify` instead re-runs the recorded
    /// controllers against the recorded inputs and compares their outputs with the recorded ones
    /// (a lockstep run must match bit for bit); `--resimulate` re-runs the loop from the
    /// recorded start with ideal timing and reports how far the recorded run ended from it.
    Replay(replay::Args),
    /// Report a recorded run: the paper's Table 1 columns, per-node timing, and plots (PNG and
    /// SVG: the paths (Fig. 6), the rear axle's angular velocity (Fig. 5), speed and curvature
    /// with their bounds, latency histograms).
    Report(report::Args),
    /// Relay a run's topics between this host's iceoryx2 and Zenoh, both ways, so that telemetry,
    /// a replay or a controller on another host takes part in the run (through a bridge there).
    Bridge(bridge::Args),
    /// Sweep start poses (distances x bearings x headings) and report how many converge.
    Scan(scan::Args),
    /// Run a Monte Carlo campaign (the robot's mass, inertia, wheel radius and half track as the
    /// plant has them, the disturbances, the start pose and the Case drawn per run) on every
    /// core, or one shard of it for a cluster (`--shard I/N`, `--shard auto` under SLURM or a
    /// Kubernetes Indexed Job) written to a result file; `--merge` joins the shards' files into
    /// the whole campaign's report.
    Campaign(campaign::Args),
}
