//! The `cfmmr` command: parses arguments and the config, calls into the runtime, prints, and
//! returns an exit status (0 success, 1 failure, 2 bad input).

use anyhow::Context;
use cfmmr_runtime::config::{Config, ConfigLoadError};
use cfmmr_runtime::launch::{LaunchReport, Outcome, current_exe, launch};
use cfmmr_runtime::node::{self, DriveMode, NodeArgs, NodeKind};
use cfmmr_runtime::replay::{self, RecordedRun, ResimulateReport, VerifyReport};
use cfmmr_runtime::runlog::{CheckOptions, CheckReport, RecordedJitter, RunLog, check};
use cfmmr_runtime::scan::{ScanReport, scan};
use cfmmr_runtime::{SimulationReport, simulate};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "cfmmr",
    version,
    about = "Real-time control runtime for compliant framed wheeled modular mobile robots"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole closed loop in one process, deterministically, and print the summary.
    Simulate {
        /// Scenario config (TOML).
        config: PathBuf,
        /// Override a config key with a TOML value, e.g. --set scenario.case=2 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Print one JSON object instead of the human summary.
        #[arg(long)]
        json: bool,
    },
    /// Run plant, kinematic controller and one controller per axle as separate processes over
    /// iceoryx2 shared memory, and print the summary.
    Launch {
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
        /// Record every topic to an MCAP file (default: `<run_id>.mcap` in the working directory).
        #[arg(long, value_name = "PATH", num_args = 0..=1, default_missing_value = "")]
        record: Option<PathBuf>,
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
    },
    /// One node process of a run (started by `launch`).
    #[command(hide = true)]
    Node {
        /// plant, kinematic or axle.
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
        /// A telemetry node runs (the plant waits for it before step 0).
        #[arg(long = "with-telemetry")]
        with_telemetry: bool,
        /// The telemetry node records to this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// The live node serves Foxglove on HOST:PORT.
        #[arg(long)]
        live: Option<String>,
    },
    /// Measure the wake-up latency of a fixed-rate loop, as cyclictest does (mlockall, absolute
    /// CLOCK_MONOTONIC timer, histogram), to qualify a machine before a real-time run.
    ///
    /// With a recording (`cfmmr jitter run.mcap`), reports instead the recorded jitter of each
    /// node of that run.
    Jitter {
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
    },
    /// Check a recording against a timing contract, for CI: prints each node's verdict and exits
    /// 1 when a contract is broken (deadline misses, data age, a damaged or incomplete file).
    Check {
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
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Replay a recording: republish its samples over iceoryx2 with their recorded timing, under
    /// a run id of its own, for live nodes and viewers. `--verify` instead re-runs the recorded
    /// controllers against the recorded inputs and compares their outputs with the recorded ones
    /// (a lockstep run must match bit for bit); `--resimulate` re-runs the loop from the
    /// recorded start with ideal timing and reports how far the recorded run ended from it.
    Replay {
        /// A recording of `launch --record`.
        file: PathBuf,
        /// Re-run the recorded controllers and compare (exit 1 when a lockstep run differs).
        #[arg(long, conflicts_with = "resimulate")]
        verify: bool,
        /// Re-run plant and controllers with ideal timing and compare the outcome.
        #[arg(long)]
        resimulate: bool,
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
    },
    /// Report a recorded run: the paper's Table 1 columns, per-node timing, and plots (PNG and
    /// SVG: the paths (Fig. 6), the rear axle's angular velocity (Fig. 5), speed and curvature
    /// with their bounds, latency histograms).
    Report {
        /// A recording of `launch --record`.
        file: PathBuf,
        /// Where the plots go (default: `<file stem>-report` beside the file).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print one JSON object (the summary `launch --json` printed, plus timing and plots).
        #[arg(long)]
        json: bool,
    },
    /// Relay a run's topics between this host's iceoryx2 and Zenoh, both ways, so that telemetry,
    /// a replay or a controller on another host takes part in the run (through a bridge there).
    Bridge {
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
        /// Stop after S seconds (default: at SIGINT or SIGTERM).
        #[arg(long = "duration-s", value_name = "S", allow_negative_numbers = true)]
        duration_s: Option<f64>,
        /// Print one JSON object at the end instead of the summary.
        #[arg(long)]
        json: bool,
    },
    /// Sweep start poses (distances x bearings x headings) and report how many converge.
    Scan {
        /// Scenario config (TOML); its [scan] table sets the grid.
        config: PathBuf,
        /// Override a config key with a TOML value (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Print one JSON object instead of the human summary.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Mode {
    Realtime,
    Lockstep,
}

impl From<Mode> for DriveMode {
    fn from(m: Mode) -> Self {
        match m {
            Mode::Realtime => DriveMode::Realtime,
            Mode::Lockstep => DriveMode::Lockstep,
        }
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Kind {
    Plant,
    Kinematic,
    Axle,
    Telemetry,
    Live,
}

fn load(path: &Path, set: &[String]) -> Result<Config, ExitCode> {
    Config::load(path, set).map_err(|e: ConfigLoadError| {
        eprintln!("cfmmr: {e}");
        ExitCode::from(2)
    })
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            // Printing the usage can only fail on a closed terminal; nothing is left to do then.
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        Command::Simulate { config, set, json } => match load(&config, &set) {
            Ok(cfg) => run_simulate(&cfg, json),
            Err(code) => return code,
        },
        Command::Launch {
            config,
            mut set,
            mode,
            duration_s,
            run_id,
            record,
            live,
            remote,
            json,
        } => {
            if let Some(d) = duration_s {
                set.push(format!("scenario.duration_s={d:?}"));
            }
            match load(&config, &set) {
                Ok(cfg) => {
                    let n = cfg.robot.n_axles;
                    if let Some(NodeKind::Axle(i)) = remote
                        .iter()
                        .find(|k| matches!(k, NodeKind::Axle(i) if *i >= n))
                    {
                        eprintln!(
                            "cfmmr launch: --remote axle{}: the config has {n} axles (axle1-axle{n})",
                            i + 1
                        );
                        return ExitCode::from(2);
                    }
                    run_launch(&cfg, mode.into(), run_id, record, live, &remote, json)
                }
                Err(code) => return code,
            }
        }
        Command::Node {
            kind,
            index,
            config,
            run_id,
            mode,
            epoch_ns,
            steps,
            with_telemetry,
            record,
            live,
        } => {
            let cfg = match load(&config, &[]) {
                Ok(cfg) => cfg,
                Err(code) => return code,
            };
            let kind = match kind {
                Kind::Plant => NodeKind::Plant,
                Kind::Kinematic => NodeKind::Kinematic,
                Kind::Telemetry => NodeKind::Telemetry,
                Kind::Live => NodeKind::Live,
                Kind::Axle if index < cfg.robot.n_axles => NodeKind::Axle(index),
                Kind::Axle => {
                    eprintln!(
                        "cfmmr node: --index {index} is out of range for robot.n_axles = {}",
                        cfg.robot.n_axles
                    );
                    return ExitCode::from(2);
                }
            };
            let args = NodeArgs {
                kind,
                config: cfg,
                run_id,
                mode: mode.into(),
                epoch_ns,
                steps,
                with_telemetry,
                record,
                live,
            };
            run_node(&args)
        }
        Command::Jitter {
            file: Some(file),
            json,
            ..
        } => match RunLog::read(&file) {
            Ok(log) => print_recorded_jitter(&log.jitter(), json),
            Err(e) => {
                eprintln!("cfmmr jitter: {e}");
                return ExitCode::from(2);
            }
        },
        Command::Jitter {
            file: None,
            rate_hz,
            duration_s,
            priority,
            cpu,
            load,
            json,
        } => {
            let opts = cfmmr_runtime::jitter::JitterOptions {
                rate_hz: rate_hz.unwrap_or(1000.0),
                duration_s: duration_s.unwrap_or(10.0),
                priority: priority.unwrap_or(0),
                cpu,
                load,
                mlockall: true,
            };
            match cfmmr_runtime::jitter::measure(&opts) {
                Ok(r) => print_jitter(&r, json),
                Err(e @ cfmmr_runtime::jitter::JitterError::Invalid { .. }) => {
                    eprintln!("cfmmr jitter: {e}");
                    return ExitCode::from(2);
                }
                Err(e) => Err(e.into()),
            }
        }
        Command::Check {
            file,
            max_misses,
            max_data_age_us,
            percentile,
            json,
        } => {
            let log = match RunLog::read(&file) {
                Ok(log) => log,
                Err(e) => {
                    eprintln!("cfmmr check: {e}");
                    return ExitCode::from(2);
                }
            };
            let opts = CheckOptions {
                max_misses,
                max_data_age_us,
                percentile,
            };
            match check(&log, &opts) {
                Ok(r) => print_check(&r, json),
                Err(e) => {
                    eprintln!("cfmmr check: {e}");
                    return ExitCode::from(2);
                }
            }
        }
        Command::Replay {
            file,
            verify: false,
            resimulate: false,
            rate,
            looped,
            topics,
            start_offset_s,
            duration_s,
            run_id,
            live,
            json,
        } => {
            let opts = cfmmr_runtime::republish::ReplayOptions {
                rate,
                looped,
                topics,
                start_offset_s,
                duration_s,
                run_id: run_id.unwrap_or_else(|| format!("replay-{}", std::process::id())),
                live,
            };
            return run_republish(&file, &opts, json);
        }
        Command::Replay {
            file, verify, json, ..
        } => {
            let run = match RecordedRun::read(&file) {
                Ok(run) => run,
                Err(e) => {
                    eprintln!("cfmmr replay: {e}");
                    return ExitCode::from(2);
                }
            };
            // Without either flag the arm above republishes; --resimulate is the other one.
            if verify {
                replay::verify(&run)
                    .context("re-running the controllers")
                    .and_then(|r| print_verify(&r, json))
            } else {
                replay::resimulate(&run)
                    .context("re-running the loop")
                    .and_then(|r| print_resimulate(&r, json))
            }
        }
        Command::Report { file, out, json } => {
            let read = || {
                let log = RunLog::read_with_progress(&file, progress("reading", &file))?;
                let run = RecordedRun::read_with_progress(&file, progress("decoding", &file))?;
                Ok::<_, cfmmr_runtime::runlog::RunLogError>((log, run))
            };
            let (log, run) = match read() {
                Ok(x) => x,
                Err(e) => {
                    eprintln!("cfmmr report: {e}");
                    return ExitCode::from(2);
                }
            };
            let out = out.unwrap_or_else(|| cfmmr_runtime::report::default_out_dir(&file));
            cfmmr_runtime::report::report(&log, &run, &out)
                .context("drawing the plots")
                .and_then(|r| print_report(&r, &run.config, json))
        }
        Command::Scan { config, set, json } => match load(&config, &set) {
            Ok(cfg) => run_scan(&cfg, json),
            Err(code) => return code,
        },
        Command::Bridge {
            prefix,
            topics,
            zenoh_config,
            poll_us,
            discover_ms,
            duration_s,
            json,
        } => {
            let opts = cfmmr_runtime::bridge::BridgeOptions {
                run_id: prefix,
                topics,
                zenoh_config,
                poll_us,
                discover_ms,
                duration_s,
            };
            return run_bridge(&opts, json);
        }
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("cfmmr: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_simulate(cfg: &Config, json: bool) -> anyhow::Result<ExitCode> {
    let report = simulate(cfg).context("building the closed loop")?;
    if json {
        print_json(&report)?;
    } else {
        print_simulation("simulate", cfg, &report);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_simulation(command: &str, cfg: &Config, r: &SimulationReport) {
    let s = &r.summary;
    let f = &s.final_errors;
    let [tx, ty, th] = cfg.scenario.target;
    let [sx, sy, sh] = cfg.scenario.start;
    println!(
        "cfmmr {command}: {} axles, Case {}, {:.1} s, {} steps, start ({sx}, {sy}, {sh}) -> target ({tx}, {ty}, {th})",
        r.n_axles, r.case, r.duration_s, s.steps
    );
    let verdict = if s.converged {
        "converged"
    } else {
        "NOT converged"
    };
    match s.time_to_5cm_s {
        Some(t) => println!("  {verdict}: actual error below 5 cm from t = {t:.3} s"),
        None => println!(
            "  {verdict}: actual error {:.4} m at the end",
            f.actual_x_m.hypot(f.actual_y_m)
        ),
    }
    println!(
        "  bounds: max speed {:.4} m/s (v_max {}), max |curvature| {:.4} 1/m (kappa_max {}), {} violations",
        s.max_speed_mps,
        cfg.kinematic.v_max_mps,
        s.max_abs_curvature_per_m,
        cfg.kinematic.kappa_max_per_m,
        s.bound_violations
    );
    println!("  manoeuvres: {}", r.manoeuvres);
    for m in &r.manoeuvre_log {
        println!(
            "    t = {:.3} s ({}): {} path of {:.3} m from ({:.3}, {:.3}, {:.3}) to the staging pose ({:.3}, {:.3}, {:.3})",
            m.time_s,
            m.cause,
            m.path,
            m.length_m,
            m.start[0],
            m.start[1],
            m.start[2],
            m.staging[0],
            m.staging[1],
            m.staging[2]
        );
    }
    println!("  Table 1 (final; positions in the target frame, m and rad):");
    println!(
        "    e {:.4}  theta {:.4}  alpha {:.4}",
        f.e_m, f.theta_rad, f.alpha_rad
    );
    println!("    Xo-d {:.4}  Yo-d {:.4}", f.xo_d_m, f.yo_d_m);
    println!(
        "    odometry Xo {:.4}  Yo {:.4}  |Xo,Yo| {:.4}",
        f.odometry_x_m,
        f.odometry_y_m,
        f.odometry_x_m.hypot(f.odometry_y_m)
    );
    println!(
        "    actual   XA {:.4}  YA {:.4}  |XA,YA| {:.4}   DEV {:.4}",
        f.actual_x_m,
        f.actual_y_m,
        f.actual_x_m.hypot(f.actual_y_m),
        f.dev_m
    );
    let c = &r.counters;
    println!(
        "  guards: singular (13) {} steps, v clamped {}, kappa clamped {}; axle torque saturations {}, xi clamps {}",
        c.singular_denominator_steps,
        c.speed_clamp_steps,
        c.curvature_clamp_steps,
        c.axle_torque_saturations,
        c.axle_xi_clamps
    );
}

fn run_node(args: &NodeArgs) -> anyhow::Result<ExitCode> {
    let name = args.kind.name();
    let report = node::run(args).with_context(|| format!("node {name}"))?;
    println!(
        "{}",
        serde_json::to_string(&report).context("encoding the node report")?
    );
    Ok(ExitCode::SUCCESS)
}

/// Percentiles of a histogram (us) in one line.
fn percentiles_line(v: &serde_json::Value) -> String {
    format!(
        "p50 {:>8.1}  p99 {:>8.1}  p99.9 {:>8.1}  max {:>8.1}",
        v["p50_us"].as_f64().unwrap_or(0.0),
        v["p99_us"].as_f64().unwrap_or(0.0),
        v["p99_9_us"].as_f64().unwrap_or(0.0),
        v["max_us"].as_f64().unwrap_or(0.0)
    )
}

/// The per-node timing table of a telemetry report or a recording (`nodes`, `data_age`,
/// `actuation_skew`).
fn print_timing_table(t: &serde_json::Value) {
    let p = percentiles_line;
    for n in t["nodes"].as_array().into_iter().flatten() {
        println!(
            "    {:<11} wake {}   exec {}   deadline misses {}",
            n["node"].as_str().unwrap_or("?"),
            p(&n["wake_latency"]),
            p(&n["execution"]),
            n["deadline_misses"].as_u64().unwrap_or(0)
        );
    }
    println!("    data age at actuation   {}", p(&t["data_age"]));
    println!("    inter-axle skew         {}", p(&t["actuation_skew"]));
}

fn print_telemetry(t: &serde_json::Value) {
    println!("  telemetry (us):");
    print_timing_table(t);
    let dropped: u64 = t["topics"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|x| x["dropped"].as_u64().unwrap_or(0))
        .sum();
    println!("    samples dropped on any topic: {dropped}");
    let r = &t["recording"];
    if let Some(path) = r["path"].as_str() {
        let unrecorded: u64 = t["topics"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|x| x["record_dropped"].as_u64().unwrap_or(0))
            .sum();
        println!(
            "  recorded {} messages to {path} ({:.2} MB), {unrecorded} not recorded{}",
            r["messages"].as_u64().unwrap_or(0),
            r["bytes"].as_u64().unwrap_or(0) as f64 / 1e6,
            r["error"]
                .as_str()
                .map_or(String::new(), |e| format!(", error: {e}"))
        );
    }
}

fn parse_live(s: &str) -> Result<String, String> {
    cfmmr_runtime::live::parse_addr(s)
        .map(|_| s.to_owned())
        .map_err(|e| e.to_string())
}

fn parse_remote(s: &str) -> Result<NodeKind, String> {
    let axle = s
        .strip_prefix("axle")
        .and_then(|n| n.parse::<usize>().ok())
        .filter(|n| (1..=cfmmr_runtime::wire::MAX_AXLES).contains(n));
    match (s, axle) {
        ("kinematic", _) => Ok(NodeKind::Kinematic),
        (_, Some(n)) => Ok(NodeKind::Axle(n - 1)),
        _ => Err(format!(
            "must be kinematic or axleN with N in 1..={}",
            cfmmr_runtime::wire::MAX_AXLES
        )),
    }
}

fn parse_run_id(s: &str) -> Result<String, String> {
    let ok = !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(s.to_owned())
    } else {
        Err("must be 1-64 characters of [A-Za-z0-9_-]".into())
    }
}

fn run_launch(
    cfg: &Config,
    mode: DriveMode,
    run_id: Option<String>,
    record: Option<PathBuf>,
    live: Option<String>,
    remote: &[NodeKind],
    json: bool,
) -> anyhow::Result<ExitCode> {
    let (report, signal): (LaunchReport, Option<i32>) =
        launch(cfg, mode, &current_exe(), run_id, record, live, remote)
            .context("launching the run")?;
    if json {
        print_json(&report)?;
    } else {
        if let Some(s) = &report.summary {
            print_simulation("launch", cfg, s);
        }
        println!(
            "  run {} ({}), {:.2} s wall time, {} stale iceoryx2 nodes cleaned",
            report.run_id,
            match report.mode {
                DriveMode::Realtime => "realtime",
                DriveMode::Lockstep => "lockstep",
            },
            report.wall_time_s,
            report.stale_nodes_cleaned
        );
        for n in &report.nodes {
            println!(
                "    {:<10} pid {:<7} {:<28} loops {:>8}  overruns {:>5}  skipped {:>5}",
                n.node, n.pid, n.exit, n.loops, n.overruns, n.skipped
            );
            let warnings = n
                .report
                .as_ref()
                .and_then(|r| r["rt"]["warnings"].as_array().cloned())
                .unwrap_or_default();
            for w in warnings {
                println!("      warning: {}", w.as_str().unwrap_or_default());
            }
        }
    }
    if !json && let Some(t) = &report.telemetry {
        print_telemetry(t);
    }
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
    match report.outcome {
        Outcome::Completed => {}
        Outcome::Interrupted => eprintln!(
            "cfmmr launch: interrupted by {}",
            signal.map_or("a signal", cfmmr_runtime::rt::signal_name)
        ),
        Outcome::NodeFailed => eprintln!(
            "cfmmr launch: node {}",
            report.failure.as_deref().unwrap_or("failed")
        ),
    }
    Ok(ExitCode::from(report.exit_code(signal)))
}

fn print_jitter(r: &cfmmr_runtime::jitter::JitterReport, json: bool) -> anyhow::Result<ExitCode> {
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
        "  cycles that woke more than a period late: {}",
        r.over_period
    );
    Ok(ExitCode::SUCCESS)
}

/// Prints `report` as one line of JSON (what every `--json` gives).
fn print_json(report: &impl serde::Serialize) -> anyhow::Result<()> {
    println!(
        "{}",
        serde_json::to_string(report).context("encoding the report")?
    );
    Ok(())
}

fn print_recorded_jitter(r: &RecordedJitter, json: bool) -> anyhow::Result<ExitCode> {
    let value = serde_json::to_value(r).context("encoding the report")?;
    if json {
        println!("{value}");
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
    print_timing_table(&value);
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

fn print_verify(r: &VerifyReport, json: bool) -> anyhow::Result<ExitCode> {
    let lockstep = r.mode == "lockstep";
    if json {
        print_json(r)?;
    } else {
        println!(
            "cfmmr replay --verify: {} ({} run): {} recorded outputs re-computed, {} without their inputs",
            r.file, r.mode, r.compared, r.unverifiable
        );
        if let Some(d) = &r.damage {
            println!("  warning: {d}");
        }
        match &r.first_difference {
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
    // A lockstep run must replay exactly; a real-time one reports its differences.
    Ok(ExitCode::from(if lockstep && !r.identical { 1 } else { 0 }))
}

fn print_resimulate(r: &ResimulateReport, json: bool) -> anyhow::Result<ExitCode> {
    if json {
        print_json(r)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "cfmmr replay --resimulate: {} ({} run, {} steps) against ideal timing",
        r.file, r.mode, r.steps
    );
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
    Ok(ExitCode::SUCCESS)
}

/// `cfmmr bridge`: relays until SIGINT or SIGTERM, then prints its report.
fn run_bridge(opts: &cfmmr_runtime::bridge::BridgeOptions, json: bool) -> ExitCode {
    let stop = match cfmmr_runtime::rt::stop_on_signals() {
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
    let r = match cfmmr_runtime::bridge::run_bridge(opts, &stop, ready) {
        Ok(r) => r,
        Err(e) => {
            use cfmmr_runtime::bridge::BridgeError;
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
        let sum = |m: &std::collections::BTreeMap<String, cfmmr_runtime::bridge::TopicTraffic>| {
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
        if r.inbox_dropped > 0 {
            println!(
                "  {} samples from zenoh dropped (inbox full)",
                r.inbox_dropped
            );
        }
    }
    ExitCode::SUCCESS
}

/// `cfmmr replay FILE`: republishes, with a progress bar on a terminal; Ctrl-C stops it cleanly.
fn run_republish(
    file: &Path,
    opts: &cfmmr_runtime::republish::ReplayOptions,
    json: bool,
) -> ExitCode {
    use std::io::{IsTerminal, Write};
    let stop = match cfmmr_runtime::rt::stop_on_signals() {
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
    let result = cfmmr_runtime::republish::replay(file, opts, &stop, bar);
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

/// A progress reporter for reading a log: a percentage on standard error when it is a terminal
/// and the file is large enough for the wait to be noticed.
fn progress(what: &'static str, file: &Path) -> impl FnMut(u64, u64) {
    use std::io::{IsTerminal, Write};
    let show = std::io::stderr().is_terminal();
    let name = file.display().to_string();
    move |done, total| {
        if show && total > 8 << 20 {
            let mut err = std::io::stderr();
            let _ = write!(err, "\r{what} {name}: {:>3} %", done * 100 / total.max(1));
            if done >= total {
                let _ = writeln!(err);
            }
        }
    }
}

fn print_report(
    r: &cfmmr_runtime::report::RunReport,
    cfg: &Config,
    json: bool,
) -> anyhow::Result<ExitCode> {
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
    print_timing_table(&serde_json::to_value(&r.telemetry).context("encoding the timing")?);
    println!("  plots:");
    for p in &r.plots {
        println!("    {p}");
    }
    Ok(ExitCode::SUCCESS)
}

fn run_scan(cfg: &Config, json: bool) -> anyhow::Result<ExitCode> {
    let report: ScanReport = scan(cfg).context("scanning start poses")?;
    if json {
        print_json(&report)?;
    } else {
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
        println!("  bound violations: {} steps", report.bound_violations);
        println!(
            "  manoeuvres: {} in all, {:.3} per pose",
            report.manoeuvres,
            report.manoeuvres as f64 / report.poses.max(1) as f64
        );
        println!(
            "  wall time {:.1} s on {} threads",
            report.wall_time_s, report.threads
        );
    }
    Ok(ExitCode::SUCCESS)
}
