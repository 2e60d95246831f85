//! The supervisor of `cfmmr launch`: cleans stale iceoryx2 resources, spawns one process per node
//! (the same binary, `cfmmr node ...`), hands them the resolved config, the common epoch and the
//! run id, watches them, and stops them all at the end of the run, on SIGINT or SIGTERM, and when
//! any one of them dies (naming it and how it died).
//!
//! A launch has two phases, so that its caller can say what it needs to before the nodes start:
//! [`prepare`] fixes the run (id, directory, epoch, the command of each remote node), and
//! [`Prepared::run`] starts, watches and stops it.

mod children;
mod verdict;

use crate::config::{Config, RecordOnError};
use crate::ipc::claim::{Claim, ClaimError, run_dir, sweep};
use crate::ipc::{Ports, clean_stale_resources};
use crate::node::DriveMode;
use crate::node::report::{AnyNodeReport, TelemetryReport};
use crate::node::roster::Roster;
use crate::rt;
use crate::step::SimulationReport;
use crate::wire::{NodeExit, NodeKind, TextBlob, Topic};
use cfmmr_telemetry::recover::Recovered;
use children::{NodeCommand, POLL, Running, Tell, announce_exits, reap, stop_all};
use serde::{Deserialize, Serialize};
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;
use verdict::Watched;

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
    /// The run id or the recording is another live run's.
    #[error(transparent)]
    Claimed(#[from] ClaimError),
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The plant ran all its steps, and every node its part.
    Completed,
    /// SIGINT or SIGTERM stopped the run.
    Interrupted,
    /// A node died, failed, or ended before its part of the run was done.
    NodeFailed,
    /// The recording could not be written (`record.on_error = "stop"`).
    RecordingFailed,
}

/// How a run ended, as the supervisor judged it: what `supervisor/outcome` carries into the
/// recording (the same fields `launch --json` prints).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunOutcome {
    /// How it ended.
    pub outcome: Outcome,
    /// The node that failed first, and how.
    pub failure: Option<String>,
    /// When the supervisor saw that failure (CLOCK_MONOTONIC ns).
    pub failure_detected_ns: Option<u64>,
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
    pub report: Option<AnyNodeReport>,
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
    /// Why a recording whose writer died could not be recovered.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording_recovery_error: Option<String>,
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
    pub telemetry: Option<TelemetryReport>,
    /// Wall-clock time of the run (s).
    pub wall_time_s: f64,
}

impl LaunchReport {
    /// The process exit status for this outcome: 0, 1, or 128 + the signal.
    pub fn exit_code(&self, signal: Option<i32>) -> u8 {
        match self.outcome {
            Outcome::Completed => 0,
            Outcome::NodeFailed | Outcome::RecordingFailed => 1,
            Outcome::Interrupted => (128 + signal.unwrap_or(libc::SIGTERM)).clamp(0, 255) as u8,
        }
    }
}

/// What to launch.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The driver.
    pub mode: DriveMode,
    /// The node binary (this executable).
    pub exe: PathBuf,
    /// The run id; `None`: a new one ([`new_run_id`]).
    pub run_id: Option<String>,
    /// Record every topic to this MCAP file (empty: `<run_id>.mcap` in the working directory).
    pub record: Option<PathBuf>,
    /// Serve the run to Foxglove on this `HOST:PORT`.
    pub live: Option<String>,
    /// Controllers that run on another host (over a bridge): not started here.
    pub remote: Vec<NodeKind>,
    /// How a recording whose writer (telemetry) died is rewritten whole up to its last flushed
    /// chunk. Recovery reads MCAP, which the runtime does not: its caller brings it.
    pub recover: RecoverFn,
}

/// Rewrites a recording whose writer died, in place; what it did, or why it could not.
pub type RecoverFn = fn(&std::path::Path) -> Result<Recovered, String>;

/// A run fixed and ready to start.
#[derive(Debug)]
pub struct Prepared {
    config: Config,
    options: LaunchOptions,
    run_id: String,
    record: Option<PathBuf>,
    dir: PathBuf,
    config_path: PathBuf,
    roster_path: PathBuf,
    epoch_ns: u64,
    steps: u64,
    stale_nodes_cleaned: u64,
    signal: Arc<AtomicUsize>,
    began: Instant,
    /// The run id's claim and the recording's: held until the run is over.
    _claims: Vec<Claim>,
}

/// A run id unique on this machine: process id and start time.
pub fn new_run_id() -> String {
    format!("r{}-{:x}", std::process::id(), rt::now_ns() & 0xffff_ffff)
}

/// Where the node binary is: this executable.
pub fn current_exe() -> PathBuf {
    std::env::current_exe().unwrap_or_else(|_| PathBuf::from("cfmmr"))
}

/// Fixes a run of `config`: installs the signal handlers, cleans stale iceoryx2 resources, writes
/// the resolved config into the run directory and sets the common epoch.
pub fn prepare(config: &Config, options: LaunchOptions) -> Result<Prepared, LaunchError> {
    let began = Instant::now();
    let signal = Arc::new(AtomicUsize::new(0));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_usize(sig, Arc::clone(&signal), sig as usize)
            .map_err(LaunchError::Signals)?;
    }
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let (stale_nodes_cleaned, _) = clean_stale_resources();
    let run_id = options.run_id.clone().unwrap_or_else(new_run_id);
    // A run id and a recording have one owner: a live run's are refused, a dead run's taken
    // over (and whatever dead runs left behind is swept).
    let mut claims = vec![Claim::run_id(&run_id)?];
    sweep();
    // `--record` without a path: `<run_id>.mcap` in the working directory.
    let record = options.record.clone().map(|p| {
        if p.as_os_str().is_empty() {
            PathBuf::from(format!("{run_id}.mcap"))
        } else {
            p
        }
    });
    claims.extend(
        record
            .as_deref()
            .map(Claim::recording)
            .transpose()?
            .flatten(),
    );
    let dir = run_dir(&run_id);
    let dir_err = |source| LaunchError::RunDir {
        path: dir.display().to_string(),
        source,
    };
    std::fs::create_dir_all(&dir).map_err(dir_err)?;
    let config_path = dir.join("config.toml");
    let text = config
        .to_toml()
        .map_err(|e| LaunchError::Encode(e.to_string()))?;
    std::fs::write(&config_path, text).map_err(dir_err)?;
    Ok(Prepared {
        roster_path: dir.join("roster.json"),
        config: config.clone(),
        steps: config.steps_for(config.scenario.duration_s),
        epoch_ns: rt::now_ns() + u64::from(config.realtime.startup_ms) * 1_000_000,
        options,
        run_id,
        record,
        dir,
        config_path,
        stale_nodes_cleaned,
        signal,
        began,
        _claims: claims,
    })
}

impl Prepared {
    /// The run's id.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// Each remote node with the command line that starts it on its host (with a copy of the
    /// config file); it must start within `realtime.startup_ms`.
    pub fn remote_commands(&self) -> Vec<(NodeKind, String)> {
        let cmd = self.node_command();
        self.options
            .remote
            .iter()
            .map(|&k| (k, cmd.words(k)))
            .collect()
    }

    fn node_command(&self) -> NodeCommand<'_> {
        NodeCommand {
            exe: &self.options.exe,
            config_path: &self.config_path,
            run_id: &self.run_id,
            mode: self.options.mode,
            epoch_ns: self.epoch_ns,
            steps: self.steps,
            with_telemetry: true,
            roster: &self.roster_path,
        }
    }

    /// Starts the run's nodes, watches them and stops them; returns the report and the signal
    /// that interrupted the run, if any.
    pub fn run(self) -> Result<(LaunchReport, Option<i32>), LaunchError> {
        // The supervisor's own port first (node exits and the outcome, for the recording): it
        // publishes those services, so it makes them before any node opens them. Without it the
        // run goes on untold.
        let supervisor_ports =
            Ports::new(&self.run_id, &format!("cfmmr-{}-supervisor", self.run_id)).ok();
        let mut tell = Tell {
            exits: supervisor_ports
                .as_ref()
                .and_then(|p| p.publisher::<NodeExit>(&Topic::Exits.name()).ok()),
            outcome: supervisor_ports
                .as_ref()
                .and_then(|p| p.publisher::<TextBlob>(&Topic::Outcome.name()).ok()),
        };
        let mut running = self.spawn_all()?;
        // Every node is started: the roster tells each who may publish its inputs.
        let roster = Roster {
            supervisor: std::process::id(),
            nodes: running
                .iter()
                .map(|r| (r.kind.name(), r.child.id()))
                .collect(),
            remote: self.options.remote.iter().map(|k| k.name()).collect(),
        };
        if let Err(source) = roster.write(&self.roster_path) {
            stop_all(&mut running, &mut tell, None, None);
            return Err(LaunchError::RunDir {
                path: self.roster_path.display().to_string(),
                source,
            });
        }
        let mut watched = self.watch(&mut running, &mut tell);
        let sig = self.signal.load(Ordering::Relaxed);
        if sig != 0 && watched.outcome.is_none() {
            watched.outcome = Some(Outcome::Interrupted);
        }
        // A node that failed while the others were being stopped after completion still fails
        // the run.
        if watched.outcome == Some(Outcome::Completed)
            && let Some(r) = running.iter().find(|r| {
                r.status
                    .is_some_and(|s| !s.success() && s.signal() != Some(libc::SIGKILL))
            })
        {
            watched.outcome = Some(Outcome::NodeFailed);
            watched.failure = Some(r.end(self.steps));
        }
        // A recording that failed at its very end (the file's summary) still fails the run.
        if watched.outcome == Some(Outcome::Completed)
            && self.config.record.on_error == RecordOnError::Stop
            && let Some(e) = running.iter().find_map(recording_error)
        {
            watched.outcome = Some(Outcome::RecordingFailed);
            watched.failure = Some(e);
        }
        let report = self.finish(&mut running, watched, tell, supervisor_ports);
        Ok((report, (sig != 0).then_some(sig as i32)))
    }

    /// Telemetry first, so it follows every topic from the first sample; remote nodes are left
    /// to their hosts.
    fn spawn_all(&self) -> Result<Vec<Running>, LaunchError> {
        let config = &self.config;
        let mut kinds = vec![NodeKind::Telemetry];
        if self.options.live.is_some() {
            kinds.push(NodeKind::Live);
        }
        kinds.extend(NodeKind::controls(config.robot.n_axles));
        kinds.retain(|k| !self.options.remote.contains(k));
        let cmd = self.node_command();
        let mut running: Vec<Running> = Vec::with_capacity(kinds.len());
        for kind in kinds {
            let live = self.options.live.as_deref();
            match Running::spawn(&cmd, kind, self.record.as_deref(), live) {
                Ok(r) => running.push(r),
                Err(source) => {
                    stop_all(&mut running, &mut Tell::default(), None, None);
                    let _ = std::fs::remove_dir_all(&self.dir);
                    return Err(LaunchError::Spawn {
                        node: kind.name(),
                        source,
                    });
                }
            }
        }
        Ok(running)
    }

    /// Watches the children until the run ends and stops the rest. The run ends when the plant
    /// has run all its steps, on a signal, or when any node ends before its part of the run is
    /// done, by any exit status or signal (a node the supervisor did not stop). When a controller
    /// ends early in real time, the plant runs on until its watchdog has put the axles into safe
    /// stop (zero torque), and only then is stopped.
    fn watch(&self, running: &mut [Running], tell: &mut Tell) -> Watched {
        let plant_hold = match self.options.mode {
            DriveMode::Realtime => Some(children::watchdog_window(&self.config)),
            DriveMode::Lockstep => None,
        };
        let mut w = Watched::default();
        let mut failed_kind = None;
        while running.iter().any(|r| r.status.is_none()) {
            if self.signal.load(Ordering::Relaxed) != 0 && w.outcome.is_none() {
                w.outcome = Some(Outcome::Interrupted);
                stop_all(running, tell, None, Some(&w.json()));
                break;
            }
            for i in 0..running.len() {
                if !running[i].poll() || w.outcome.is_some() {
                    continue;
                }
                if !running[i].ended_well(self.steps) {
                    failed_kind = w.ended_badly(running, i, self.steps).or(failed_kind);
                } else if running[i].kind == NodeKind::Plant && !w.weighing() {
                    w.outcome = Some(Outcome::Completed);
                }
            }
            failed_kind = w.settle(running, self.steps).or(failed_kind);
            announce_exits(running, tell);
            match w.outcome {
                Some(Outcome::NodeFailed | Outcome::RecordingFailed) => {
                    let controller =
                        matches!(failed_kind, Some(NodeKind::Kinematic | NodeKind::Axle(_)));
                    let hold = plant_hold.filter(|_| controller);
                    stop_all(running, tell, hold, Some(&w.json()));
                    break;
                }
                Some(Outcome::Completed) => {
                    end_after_completion(running, tell, &w.json());
                    break;
                }
                _ => std::thread::sleep(POLL),
            }
        }
        w
    }

    /// Gathers every node's report, recovers a recording whose writer died, cleans up.
    fn finish(
        self,
        running: &mut [Running],
        watched: Watched,
        tell: Tell,
        supervisor_ports: Option<Ports>,
    ) -> LaunchReport {
        let mut nodes = Vec::with_capacity(running.len());
        let mut summary = None;
        let mut telemetry = None;
        for r in running.iter_mut() {
            let report = r.report.take();
            let stats = report.as_ref().map(|r| *r.stats()).unwrap_or_default();
            match &report {
                Some(AnyNodeReport::Plant(p)) => summary = Some(p.detail.summary.clone()),
                Some(AnyNodeReport::Telemetry(t)) => telemetry = Some(t.detail.telemetry.clone()),
                _ => {}
            }
            let status = r.status;
            nodes.push(NodeOutcome {
                node: r.kind.name(),
                pid: r.child.id(),
                exit_code: status.and_then(|s| s.code()),
                signal: status.and_then(|s| s.signal()),
                exit: status.map_or_else(|| "still running".into(), children::describe),
                loops: stats.loops,
                overruns: stats.overruns,
                skipped: stats.skipped,
                report,
            });
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        let (recording_recovered, recording_recovery_error) =
            recover_recording(running, &self.record, self.options.recover);
        drop(tell);
        drop(supervisor_ports);
        let (stale_nodes_cleaned_at_exit, _) = clean_stale_resources();
        LaunchReport {
            summary,
            outcome: watched.outcome.unwrap_or(Outcome::NodeFailed),
            failure: watched.failure,
            failure_detected_ns: watched.failure_detected_ns,
            recording_recovered,
            recording_recovery_error,
            stale_nodes_cleaned_at_exit,
            mode: self.options.mode,
            run_id: self.run_id,
            stale_nodes_cleaned: self.stale_nodes_cleaned,
            nodes,
            telemetry,
            wall_time_s: self.began.elapsed().as_secs_f64(),
        }
    }
}

/// The recording's failure, when `r` is telemetry and it says it could not write, in its report
/// or instead of one (a recording that could not begin).
fn recording_error(r: &Running) -> Option<String> {
    let rec = match (&r.report, &r.failure) {
        (Some(AnyNodeReport::Telemetry(t)), _) => t.detail.telemetry.recording.as_ref()?,
        (_, Some(f)) => f.recording.as_ref()?,
        _ => return None,
    };
    let e = rec.error.as_ref()?;
    Some(format!("recording to {} failed: {e}", rec.path))
}

/// After the plant completed: lockstep controllers end on their own with the plant; real-time
/// ones, and telemetry (which drains and finalises its recording), are stopped.
fn end_after_completion(running: &mut [Running], tell: &mut Tell, outcome: &str) {
    let grace = Instant::now();
    while running
        .iter()
        .any(|r| r.status.is_none() && !r.kind.observes())
        && grace.elapsed() < Duration::from_millis(300)
    {
        reap(running);
        announce_exits(running, tell);
        std::thread::sleep(POLL);
    }
    stop_all(running, tell, None, Some(outcome));
}

/// A recorder that died left its file without summary and indexes: rewrite it whole.
fn recover_recording(
    running: &[Running],
    record: &Option<PathBuf>,
    recover: RecoverFn,
) -> (Option<Recovered>, Option<String>) {
    let telemetry_failed = running.iter().any(|r| {
        r.kind == NodeKind::Telemetry && r.status.is_some_and(|s| !s.success())
            || recording_error(r).is_some()
    });
    // A file the recorder never wrote to (it died first) holds nothing to recover: it goes.
    if let Some(path) = record
        && std::fs::metadata(path).is_ok_and(|m| m.is_file() && m.len() == 0)
    {
        let _ = std::fs::remove_file(path);
        return (None, None);
    }
    match record {
        Some(path) if telemetry_failed && std::fs::metadata(path).is_ok_and(|m| m.is_file()) => {
            match recover(path) {
                Ok(r) => (Some(r), None),
                Err(e) => (None, Some(e)),
            }
        }
        _ => (None, None),
    }
}

/// Launches a run of `config` and waits for its end (both phases at once, for a caller with
/// nothing to say in between). Returns the report and the signal that interrupted it, if any.
pub fn launch(
    config: &Config,
    options: LaunchOptions,
) -> Result<(LaunchReport, Option<i32>), LaunchError> {
    prepare(config, options)?.run()
}
