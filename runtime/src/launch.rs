//! The supervisor of `cfmmr launch`: cleans stale iceoryx2 resources, spawns one process per node
//! (the same binary, `cfmmr node ...`), hands them the resolved config, the common epoch and the
//! run id, watches them, and stops them all at the end of the run, on SIGINT or SIGTERM, and when
//! any one of them dies (naming it and how it died).

use crate::closed_loop::SimulationReport;
use crate::config::Config;
use crate::node::{DriveMode, NodeKind};
use crate::ports::{Ports, Pub, clean_stale_resources};
use crate::rt;
use crate::wire::NodeExit;
use cfmmr_telemetry::recover::{Recovered, recover};
use serde::Serialize;
use serde_json::Value;
use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// How long the supervisor waits between polls of its children.
const POLL: Duration = Duration::from_millis(2);
/// How long stopped children get to exit before they are killed.
const STOP_GRACE: Duration = Duration::from_millis(1500);

/// Launching the run failed before it started.
#[derive(Debug, Error)]
pub enum LaunchError {
    /// The run directory or the config file could not be written.
    #[error("cannot prepare the run directory {path}: {source}")]
    RunDir {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The resolved config could not be encoded.
    #[error("cannot encode the resolved config: {0}")]
    Encode(String),
    /// A node could not be spawned.
    #[error("cannot start node {node}: {source}")]
    Spawn {
        /// The node.
        node: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The signal handlers could not be installed.
    #[error("cannot install signal handlers: {0}")]
    Signals(std::io::Error),
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The plant ran all its steps.
    Completed,
    /// SIGINT or SIGTERM stopped the run.
    Interrupted,
    /// A node died or failed.
    NodeFailed,
}

/// One node's end.
#[derive(Debug, Clone, Serialize)]
pub struct NodeOutcome {
    /// `plant`, `kinematic`, `axle1`, ...
    pub node: String,
    /// Its process id.
    pub pid: u32,
    /// Its exit code, if it exited.
    pub exit_code: Option<i32>,
    /// The signal that killed it, if one did.
    pub signal: Option<i32>,
    /// In words: `exited 0`, `killed by SIGKILL (signal 9)`.
    pub exit: String,
    /// Loop cycles run.
    pub loops: u64,
    /// Overruns.
    pub overruns: u64,
    /// Skipped cycles.
    pub skipped: u64,
    /// The node's own report (its JSON line), if it printed one.
    pub report: Option<Value>,
}

/// The result of `cfmmr launch`: the summary `simulate` prints, plus the run's processes.
#[derive(Debug, Clone, Serialize)]
pub struct LaunchReport {
    /// The plant's summary (absent if the plant died before reporting).
    #[serde(flatten)]
    pub summary: Option<SimulationReport>,
    /// How the run ended.
    pub outcome: Outcome,
    /// The node that failed first, and how.
    pub failure: Option<String>,
    /// When the supervisor saw that failure (CLOCK_MONOTONIC ns): its detection latency is this
    /// minus the moment the node died. It polls its children every 2 ms.
    pub failure_detected_ns: Option<u64>,
    /// The recording, when its writer (telemetry) died before it finished the file: it was
    /// rewritten whole up to its last flushed chunk (`record.flush_ms`).
    pub recording_recovered: Option<Recovered>,
    /// Dead iceoryx2 nodes removed after the run (a node that was killed leaves its resources).
    pub stale_nodes_cleaned_at_exit: u64,
    /// The driver.
    pub mode: DriveMode,
    /// The run id (service-name prefix `cfmmr/<run_id>/`).
    pub run_id: String,
    /// Dead iceoryx2 nodes of earlier runs whose resources were removed before the start.
    pub stale_nodes_cleaned: u64,
    /// Every node's end.
    pub nodes: Vec<NodeOutcome>,
    /// What the telemetry process measured: per-node wake-up latency and execution time
    /// percentiles and deadline misses, data age at actuation, inter-axle skew, drops per topic.
    pub telemetry: Option<Value>,
    /// Wall-clock time of the run (s).
    pub wall_time_s: f64,
}

impl LaunchReport {
    /// The process exit status for this outcome: 0, 1, or 128 + the signal.
    pub fn exit_code(&self, signal: Option<i32>) -> u8 {
        match self.outcome {
            Outcome::Completed => 0,
            Outcome::NodeFailed => 1,
            Outcome::Interrupted => (128 + signal.unwrap_or(libc::SIGTERM)).clamp(0, 255) as u8,
        }
    }
}

struct Running {
    kind: NodeKind,
    child: Child,
    stdout: Option<JoinHandle<String>>,
    status: Option<ExitStatus>,
    /// Its exit went out on `supervisor/exits`.
    announced: bool,
}

/// Where the supervisor tells telemetry of every node's exit (so the recording holds it).
type ExitPub = Option<Pub<NodeExit>>;

/// Announces on `supervisor/exits` every controller or plant exit not yet announced.
fn announce_exits(running: &mut [Running], exits: &mut ExitPub) {
    for r in running
        .iter_mut()
        .filter(|r| !r.announced && !r.kind.observes())
    {
        let Some(status) = r.status else { continue };
        r.announced = true;
        let node = match r.kind {
            NodeKind::Plant => 0,
            NodeKind::Kinematic => 1,
            NodeKind::Axle(i) => 2 + i as u64,
            NodeKind::Telemetry | NodeKind::Live => continue,
        };
        if let Some(p) = exits.as_mut() {
            p.refresh();
            p.send(&NodeExit {
                stamp_ns: rt::now_ns(),
                node,
                pid: u64::from(r.child.id()),
                exit_code: status.code().map_or(-1, i64::from),
                signal: status.signal().map_or(0, i64::from),
            });
        }
    }
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited {c}"),
        (None, Some(s)) => format!("killed by {} (signal {s})", rt::signal_name(s)),
        _ => "ended".into(),
    }
}

/// A run id unique on this machine: process id and start time.
pub fn new_run_id() -> String {
    format!("r{}-{:x}", std::process::id(), rt::now_ns() & 0xffff_ffff)
}

/// Launches a run of `config` with the node binary `exe` and waits for its end.
/// Returns the report and the signal that interrupted it, if any.
pub fn launch(
    config: &Config,
    mode: DriveMode,
    exe: &Path,
    run_id: Option<String>,
    record: Option<PathBuf>,
    live: Option<String>,
    remote: &[NodeKind],
) -> Result<(LaunchReport, Option<i32>), LaunchError> {
    let began = Instant::now();
    let signal = Arc::new(AtomicUsize::new(0));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_usize(sig, Arc::clone(&signal), sig as usize)
            .map_err(LaunchError::Signals)?;
    }
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let (stale_nodes_cleaned, _) = clean_stale_resources();
    let run_id = run_id.unwrap_or_else(new_run_id);
    // `--record` without a path: `<run_id>.mcap` in the working directory.
    let record = record.map(|p| {
        if p.as_os_str().is_empty() {
            PathBuf::from(format!("{run_id}.mcap"))
        } else {
            p
        }
    });
    let dir = std::env::temp_dir().join(format!("cfmmr-{run_id}"));
    let dir_err = |source| LaunchError::RunDir {
        path: dir.display().to_string(),
        source,
    };
    std::fs::create_dir_all(&dir).map_err(dir_err)?;
    let config_path = dir.join("config.toml");
    let text = toml::to_string(config).map_err(|e| LaunchError::Encode(e.to_string()))?;
    std::fs::write(&config_path, text).map_err(dir_err)?;

    let steps = config.steps_for(config.scenario.duration_s);
    let epoch_ns = rt::now_ns() + u64::from(config.realtime.startup_ms) * 1_000_000;
    // Telemetry first, so it follows every topic from the first sample.
    let mut kinds = vec![NodeKind::Telemetry];
    if live.is_some() {
        kinds.push(NodeKind::Live);
    }
    kinds.extend([NodeKind::Plant, NodeKind::Kinematic]);
    kinds.extend((0..config.robot.n_axles).map(NodeKind::Axle));
    kinds.retain(|k| !remote.contains(k));
    let mut running: Vec<Running> = Vec::with_capacity(kinds.len());
    let run = RunArgs {
        exe,
        config_path: &config_path,
        run_id: &run_id,
        mode,
        epoch_ns,
        steps,
    };
    // A remote node runs on another host, over a bridge: this supervisor neither starts nor
    // watches it, and says how to start it there (with a copy of the config file).
    for &kind in remote {
        let cmd = node_command(&run, kind, None, None);
        let words: Vec<String> = std::iter::once(cmd.get_program())
            .chain(cmd.get_args())
            .map(|w| w.to_string_lossy().into_owned())
            .collect();
        eprintln!(
            "cfmmr launch: {} runs remotely; start it within {} ms: {}",
            kind.name(),
            config.realtime.startup_ms,
            words.join(" ")
        );
    }
    for kind in kinds {
        let record = record.as_deref().filter(|_| kind == NodeKind::Telemetry);
        let live = live.as_deref().filter(|_| kind == NodeKind::Live);
        match spawn(&run, kind, record, live) {
            Ok(r) => running.push(r),
            Err(e) => {
                stop_all(&mut running, &mut None, None);
                let _ = std::fs::remove_dir_all(&dir);
                return Err(e);
            }
        }
    }

    // The supervisor's own port: node exits, for the recording. Without it the run goes on.
    let supervisor_ports = Ports::new(&run_id, &format!("cfmmr-{run_id}-supervisor")).ok();
    let mut exits: ExitPub = supervisor_ports
        .as_ref()
        .and_then(|p| p.publisher::<NodeExit>("supervisor/exits").ok());
    let mut outcome = None;
    let mut failure = None;
    let mut failure_detected_ns = None;
    // When a controller dies in real time, the plant runs on until its watchdog has put the
    // axles into safe stop (zero torque), and only then is stopped.
    let plant_hold = match mode {
        DriveMode::Realtime => Some(watchdog_window(config)),
        DriveMode::Lockstep => None,
    };
    let mut failed_kind = None;
    while running.iter().any(|r| r.status.is_none()) {
        let sig = signal.load(Ordering::Relaxed);
        if sig != 0 && outcome.is_none() {
            outcome = Some(Outcome::Interrupted);
            stop_all(&mut running, &mut exits, None);
            break;
        }
        for r in running.iter_mut().filter(|r| r.status.is_none()) {
            if let Ok(Some(status)) = r.child.try_wait() {
                r.status = Some(status);
                let plant_done = r.kind == NodeKind::Plant && status.success();
                if outcome.is_none() && !plant_done && !status.success() {
                    failure_detected_ns = Some(rt::now_ns());
                    failed_kind = Some(r.kind);
                    outcome = Some(Outcome::NodeFailed);
                    failure = Some(format!(
                        "{} (pid {}) {}",
                        r.kind.name(),
                        r.child.id(),
                        describe(status)
                    ));
                } else if outcome.is_none() && plant_done {
                    outcome = Some(Outcome::Completed);
                }
            }
        }
        announce_exits(&mut running, &mut exits);
        match outcome {
            Some(Outcome::NodeFailed) => {
                let controller =
                    matches!(failed_kind, Some(NodeKind::Kinematic | NodeKind::Axle(_)));
                stop_all(&mut running, &mut exits, plant_hold.filter(|_| controller));
                break;
            }
            Some(Outcome::Completed) => {
                // Lockstep controllers end on their own with the plant; real-time ones, and
                // telemetry (which drains and finalises its recording), are stopped.
                let grace = Instant::now();
                while running
                    .iter()
                    .any(|r| r.status.is_none() && !r.kind.observes())
                    && grace.elapsed() < Duration::from_millis(300)
                {
                    reap(&mut running);
                    announce_exits(&mut running, &mut exits);
                    std::thread::sleep(POLL);
                }
                stop_all(&mut running, &mut exits, None);
                break;
            }
            _ => std::thread::sleep(POLL),
        }
    }
    let sig = signal.load(Ordering::Relaxed);
    if sig != 0 && outcome.is_none() {
        outcome = Some(Outcome::Interrupted);
    }
    // A controller that failed while the others were being stopped after completion still fails the run.
    if outcome == Some(Outcome::Completed)
        && let Some(r) = running.iter().find(|r| {
            r.status
                .is_some_and(|s| !s.success() && s.signal() != Some(libc::SIGKILL))
        })
        && let Some(status) = r.status
    {
        outcome = Some(Outcome::NodeFailed);
        failure = Some(format!(
            "{} (pid {}) {}",
            r.kind.name(),
            r.child.id(),
            describe(status)
        ));
    }

    let mut nodes = Vec::with_capacity(running.len());
    let mut summary = None;
    let mut telemetry = None;
    for r in &mut running {
        let text = r
            .stdout
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        let report: Option<Value> = text
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str(l).ok());
        let stat = |k: &str| {
            report
                .as_ref()
                .and_then(|v| v["stats"][k].as_u64())
                .unwrap_or(0)
        };
        if r.kind == NodeKind::Plant {
            summary = report
                .as_ref()
                .and_then(|v| v.get("summary"))
                .and_then(|s| serde_json::from_value::<SimulationReport>(s.clone()).ok());
        }
        if r.kind == NodeKind::Telemetry {
            telemetry = report.as_ref().and_then(|v| v.get("telemetry")).cloned();
        }
        let status = r.status;
        nodes.push(NodeOutcome {
            node: r.kind.name(),
            pid: r.child.id(),
            exit_code: status.and_then(|s| s.code()),
            signal: status.and_then(|s| s.signal()),
            exit: status.map_or_else(|| "still running".into(), describe),
            loops: stat("loops"),
            overruns: stat("overruns"),
            skipped: stat("skipped"),
            report,
        });
    }
    let _ = std::fs::remove_dir_all(&dir);
    // A recorder that died left its file without summary and indexes: rewrite it whole.
    let telemetry_failed = running
        .iter()
        .any(|r| r.kind == NodeKind::Telemetry && r.status.is_some_and(|s| !s.success()));
    let recording_recovered = match &record {
        Some(path) if telemetry_failed && path.exists() => match recover(path) {
            Ok(r) => Some(r),
            Err(e) => {
                eprintln!("cfmmr launch: cannot recover the recording: {e}");
                None
            }
        },
        _ => None,
    };
    drop(exits);
    drop(supervisor_ports);
    let (stale_nodes_cleaned_at_exit, _) = clean_stale_resources();
    let sig = (sig != 0).then_some(sig as i32);
    let report = LaunchReport {
        summary,
        outcome: outcome.unwrap_or(Outcome::NodeFailed),
        failure,
        failure_detected_ns,
        recording_recovered,
        stale_nodes_cleaned_at_exit,
        mode,
        run_id,
        stale_nodes_cleaned,
        nodes,
        telemetry,
        wall_time_s: began.elapsed().as_secs_f64(),
    };
    Ok((report, sig))
}

/// What every node of a run is started with.
struct RunArgs<'a> {
    exe: &'a Path,
    config_path: &'a Path,
    run_id: &'a str,
    mode: DriveMode,
    epoch_ns: u64,
    steps: u64,
}

/// The command line of node `kind` of the run.
fn node_command(
    run: &RunArgs<'_>,
    kind: NodeKind,
    record: Option<&Path>,
    live: Option<&str>,
) -> Command {
    let RunArgs {
        exe,
        config_path,
        run_id,
        mode,
        epoch_ns,
        steps,
    } = *run;
    let mut cmd = Command::new(exe);
    cmd.arg("node");
    match kind {
        NodeKind::Plant => cmd.arg("plant"),
        NodeKind::Kinematic => cmd.arg("kinematic"),
        NodeKind::Axle(i) => cmd.arg("axle").arg("--index").arg(i.to_string()),
        NodeKind::Telemetry => cmd.arg("telemetry"),
        NodeKind::Live => cmd.arg("live"),
    };
    cmd.arg("--config")
        .arg(config_path)
        .arg("--run-id")
        .arg(run_id)
        .arg("--mode")
        .arg(match mode {
            DriveMode::Realtime => "realtime",
            DriveMode::Lockstep => "lockstep",
        })
        .arg("--epoch-ns")
        .arg(epoch_ns.to_string())
        .arg("--steps")
        .arg(steps.to_string())
        .arg("--with-telemetry");
    if let Some(path) = record {
        cmd.arg("--record").arg(path);
    }
    if let Some(addr) = live {
        cmd.arg("--live").arg(addr);
    }
    cmd
}

fn spawn(
    run: &RunArgs<'_>,
    kind: NodeKind,
    record: Option<&Path>,
    live: Option<&str>,
) -> Result<Running, LaunchError> {
    let mut cmd = node_command(run, kind, record, live);
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    // A supervisor killed by SIGKILL leaves no node running: each gets SIGTERM and stops cleanly.
    rt::stop_with_parent(&mut cmd);
    let mut child = cmd.spawn().map_err(|source| LaunchError::Spawn {
        node: kind.name(),
        source,
    })?;
    let stdout = child.stdout.take().map(|mut out| {
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = out.read_to_string(&mut s);
            s
        })
    });
    Ok(Running {
        kind,
        child,
        stdout,
        status: None,
        announced: false,
    })
}

fn reap(running: &mut [Running]) {
    for r in running.iter_mut().filter(|r| r.status.is_none()) {
        if let Ok(Some(status)) = r.child.try_wait() {
            r.status = Some(status);
        }
    }
}

/// How long the plant's watchdog takes to find a dead controller's commands stale, with margin:
/// `plant.watchdog_periods` axle periods, twice over, plus 20 ms; 2 s at most (a watchdog slower
/// than that is not waited for: the plant is stopped, and the simulated robot with it).
fn watchdog_window(config: &Config) -> Duration {
    let axle_period_s = 1.0 / f64::from(config.rates.axle_hz);
    let window = 2.0 * f64::from(config.plant.watchdog_periods) * axle_period_s + 0.02;
    Duration::from_secs_f64(window.min(2.0))
}

/// Stops every live child in three groups: the controllers, the plant, then, once their exits
/// are announced, telemetry (so it records them and finalises its file). With `plant_hold`, the
/// plant runs that long after the controllers are gone (its watchdog puts the axles into safe
/// stop). Each gets SIGTERM, then SIGKILL if it is still alive after the grace period.
fn stop_all(running: &mut [Running], exits: &mut ExitPub, plant_hold: Option<Duration>) {
    let groups: [fn(NodeKind) -> bool; 3] = [
        |k| matches!(k, NodeKind::Kinematic | NodeKind::Axle(_)),
        |k| k == NodeKind::Plant,
        NodeKind::observes,
    ];
    for (g, in_group) in groups.into_iter().enumerate() {
        if g == 1
            && let Some(hold) = plant_hold
        {
            let began = Instant::now();
            while began.elapsed() < hold {
                reap(running);
                announce_exits(running, exits);
                std::thread::sleep(POLL);
            }
        }
        let group = |r: &Running| r.status.is_none() && in_group(r.kind);
        for r in running.iter().filter(|r| group(r)) {
            rt::send_signal(r.child.id(), libc::SIGTERM);
        }
        let began = Instant::now();
        while running.iter().any(group) && began.elapsed() < STOP_GRACE {
            reap(running);
            std::thread::sleep(POLL);
        }
        for r in running.iter_mut().filter(|r| group(r)) {
            let _ = r.child.kill();
            r.status = r.child.wait().ok();
        }
        announce_exits(running, exits);
    }
}

/// Where the node binary is: this executable.
pub fn current_exe() -> PathBuf {
    std::env::current_exe().unwrap_or_else(|_| PathBuf::from("cfmmr"))
}
