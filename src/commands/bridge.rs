//! `cfmmr bridge --prefix RUN`: a run's topics relayed between this host's iceoryx2 and Zenoh.

use super::parse::parse_run_id;
use super::print::print_json;
use cfmmr_bridge::{BridgeError, BridgeOptions, TopicTraffic, run_bridge};
use cfmmr_runtime::rt::stop_on_signals;
use std::path::PathBuf;
use std::process::ExitCode;

/// `cfmmr bridge`.
#[derive(clap::Args)]
pub struct Args {
    /// The run id whose topics are relayed (`cfmmr/<RUN>/...` on both sides).
    #[arg(long = "prefix", value_name = "RUN", value_parser = parse_run_id)]
    prefix: String,
    /// Only topics matching PATTERN (`*` matches anything; repeatable), e.g. 'torque/*'.
    #[arg(long = "topics", value_name = "PATTERN")]
    topics: Vec<String>,
    /// A Zenoh config file (JSON5), e.g. its `listen` or `connect` endpoints (default:
    /// Zenoh's peer mode with multicast scouting).
    #[arg(long = "zenoh-config", value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Poll this host's subscribers every US microseconds (10-100000).
    #[arg(long = "poll-us", value_name = "US", default_value_t = 100)]
    poll_us: u64,
    /// Look for new topics of the run every MS milliseconds (10-60000).
    #[arg(long = "discover-ms", value_name = "MS", default_value_t = 200)]
    discover_ms: u64,
    /// Exchange clock timestamps with the run's other bridges every MS milliseconds (10-10000).
    #[arg(long = "clock-ms", value_name = "MS", default_value_t = 100)]
    clock_ms: u64,
    /// Pass the stamps of samples that come in as they are, as if the hosts' CLOCK_MONOTONIC
    /// agreed (default: each moved onto this host's clock with the measured offset).
    #[arg(long = "no-clock-map")]
    no_clock_map: bool,
    /// Stop after S seconds (default: at SIGINT or SIGTERM).
    #[arg(long = "duration-s", value_name = "S", allow_negative_numbers = true)]
    duration_s: Option<f64>,
    /// Print one JSON object at the end instead of the summary.
    #[arg(long)]
    json: bool,
}

/// Relays until SIGINT or SIGTERM (or `--duration-s`).
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let opts = BridgeOptions {
        run_id: a.prefix,
        topics: a.topics,
        zenoh_config: a.zenoh_config,
        poll_us: a.poll_us,
        discover_ms: a.discover_ms,
        duration_s: a.duration_s,
        clock_ms: a.clock_ms,
        clock_map: !a.no_clock_map,
    };
    Ok(relay(&opts, a.json))
}

/// `cfmmr bridge`: relays until SIGINT or SIGTERM, then prints its report.
fn relay(opts: &BridgeOptions, json: bool) -> ExitCode {
    let stop = match stop_on_signals() {
        Ok(stop) => stop,
        Err(e) => {
            eprintln!("cfmmr bridge: cannot install signal handlers: {e}");
            return ExitCode::FAILURE;
        }
    };
    let ready = |zid: &str| {
        eprintln!(
            "cfmmr bridge: relaying cfmmr/{}/ as zenoh session {zid}",
            opts.run_id
        );
    };
    let r = match run_bridge(opts, &stop, ready) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cfmmr bridge: {e}");
            // Bad input is 2; a session or port that cannot open is a failure (1).
            let bad_input = matches!(
                e,
                BridgeError::Invalid { .. } | BridgeError::ZenohConfig { .. }
            );
            return ExitCode::from(if bad_input { 2 } else { 1 });
        }
    };
    if json {
        if let Err(e) = print_json(&r) {
            eprintln!("cfmmr bridge: {e:#}");
            return ExitCode::FAILURE;
        }
    } else {
        let sum = |m: &std::collections::BTreeMap<String, TopicTraffic>| {
            m.values().map(|t| t.messages).sum::<u64>()
        };
        println!(
            "bridge {}: {} samples out to zenoh on {} topics, {} in on {} topics, {:.1} s, {} peer(s)",
            r.run_id,
            sum(&r.to_zenoh),
            r.to_zenoh.len(),
            sum(&r.from_zenoh),
            r.from_zenoh.len(),
            r.wall_s,
            r.peers.len()
        );
        for (peer, c) in &r.clocks {
            println!(
                "  clock of {peer}{}: offset {:.3} ms +- {:.1} us, drift {:.0} ppb, {} exchanges",
                if c.run_host { " (the run's host)" } else { "" },
                c.offset_ns as f64 / 1e6,
                c.uncertainty_ns as f64 / 1e3,
                c.drift_ppb,
                c.exchanges
            );
        }
        let no_clock: u64 = r.from_zenoh.values().map(|t| t.no_clock).sum();
        if no_clock > 0 {
            println!("  {no_clock} samples from zenoh dropped before their host's clock was known");
        }
        if r.inbox_dropped > 0 {
            println!(
                "  {} samples from zenoh dropped (inbox full)",
                r.inbox_dropped
            );
        }
    }
    ExitCode::SUCCESS
}
