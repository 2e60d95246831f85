//! The supervisor's children: how a node's process is started (the same binary, `cfmmr node
//! ...`), watched, told of, and stopped.

use crate::config::Config;
use crate::ipc::Pub;
use crate::node::DriveMode;
use crate::node::report::{AnyNodeReport, NodeFailure};
use crate::rt;
use crate::wire::{NodeExit, NodeKind, TextBlob};
use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long the supervisor waits between polls of its children.
pub(super) const POLL: Duration = Duration::from_millis(2);
/// How long stopped children get to exit before they are killed.
const STOP_GRACE: Duration = Duration::from_millis(1500);

/// What every node of a run is started with.
#[derive(Debug, Clone, Copy)]
pub(super) struct NodeCommand<'a> {
    pub(super) exe: &'a Path,
    pub(super) config_path: &'a Path,
    pub(super) run_id: &'a str,
    pub(super) mode: DriveMode,
    pub(super) epoch_ns: u64,
    pub(super) steps: u64,
    /// A telemetry process runs (the plant waits for it).
    pub(super) with_telemetry: bool,
    /// The run's roster, which every node on this host reads before its first input.
    pub(super) roster: &'a Path,
}

impl NodeCommand<'_> {
    /// The command line of node `kind` of the run, started here; `record` and `live` go to the
    /// observers.
    pub(super) fn command(
        &self,
        kind: NodeKind,
        record: Option<&Path>,
        live: Option<&str>,
    ) -> Command {
        let mut cmd = self.remote_command(kind);
        cmd.arg("--roster").arg(self.roster);
        if let Some(path) = record.filter(|_| kind == NodeKind::Telemetry) {
            cmd.arg("--record").arg(path);
        }
        if let Some(addr) = live.filter(|_| kind == NodeKind::Live) {
            cmd.arg("--live").arg(addr);
        }
        cmd
    }

    /// The command line of node `kind` as another host runs it (no roster there: its inputs
    /// come through that host's bridge).
    fn remote_command(&self, kind: NodeKind) -> Command {
        let mut cmd = Command::new(self.exe);
        cmd.arg("node");
        match kind {
            NodeKind::Plant => cmd.arg("plant"),
            NodeKind::Kinematic => cmd.arg("kinematic"),
            NodeKind::Axle(i) => cmd.arg("axle").arg("--index").arg(i.to_string()),
            NodeKind::Telemetry => cmd.arg("telemetry"),
            NodeKind::Live => cmd.arg("live"),
        };
        cmd.arg("--config")
            .arg(self.config_path)
            .arg("--run-id")
            .arg(self.run_id)
            .arg("--mode")
            .arg(self.mode.name())
            .arg("--epoch-ns")
            .arg(self.epoch_ns.to_string())
            .arg("--steps")
            .arg(self.steps.to_string());
        if kind == NodeKind::Plant && self.with_telemetry {
            cmd.arg("--with-telemetry");
        }
        cmd
    }

    /// The command line of node `kind` as one line of words, to print for another host: its
    /// epoch is on this host's clock, which that host's bridge measures.
    pub(super) fn words(&self, kind: NodeKind) -> String {
        let mut cmd = self.remote_command(kind);
        cmd.arg("--epoch-clock").arg("bridge");
        let words: Vec<String> = std::iter::once(cmd.get_program())
            .chain(cmd.get_args())
            .map(|w| w.to_string_lossy().into_owned())
            .collect();
        words.join(" ")
    }
}

/// A node process of the run.
pub(super) struct Running {
    pub(super) kind: NodeKind,
    pub(super) child: Child,
    stdout: Option<JoinHandle<String>>,
    pub(super) status: Option<ExitStatus>,
    /// The report it printed, once it has ended.
    pub(super) report: Option<AnyNodeReport>,
    /// What it printed instead when it could not run.
    pub(super) failure: Option<NodeFailure>,
    /// The supervisor asked it to stop (SIGTERM, then SIGKILL).
    pub(super) stopped: bool,
    /// Its exit went out on `supervisor/exits`.
    announced: bool,
}

impl Running {
    /// Starts node `kind`, its standard output read on a thread of its own.
    pub(super) fn spawn(
        run: &NodeCommand<'_>,
        kind: NodeKind,
        record: Option<&Path>,
        live: Option<&str>,
    ) -> std::io::Result<Self> {
        let mut cmd = run.command(kind, record, live);
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        // A supervisor killed by SIGKILL leaves no node running: each gets SIGTERM and stops cleanly.
        rt::stop_with_parent(&mut cmd);
        rt::default_stop_signals(&mut cmd);
        let mut child = cmd.spawn()?;
        let stdout = child.stdout.take().map(|mut out| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = out.read_to_string(&mut s);
                s
            })
        });
        Ok(Self {
            kind,
            child,
            stdout,
            status: None,
            report: None,
            failure: None,
            stopped: false,
            announced: false,
        })
    }

    /// Notes that the node ended with `status`, and reads the report it printed (its last line
    /// that is one; its standard output closes when it exits).
    pub(super) fn ended(&mut self, status: ExitStatus) {
        self.status = Some(status);
        let text = self.stdout.take().and_then(|h| h.join().ok());
        let lines = || text.iter().flat_map(|t| t.lines().rev());
        self.report = lines().find_map(|l| AnyNodeReport::parse(self.kind, l));
        self.failure = lines().find_map(|l| serde_json::from_str::<NodeFailure>(l).ok());
    }

    /// Polls the node: true when it has just ended.
    pub(super) fn poll(&mut self) -> bool {
        if self.status.is_some() {
            return false;
        }
        match self.child.try_wait() {
            Ok(Some(status)) => {
                self.ended(status);
                true
            }
            _ => false,
        }
    }

    /// The node ended as its part of the run asks: exit 0 with its report saying it ran its
    /// whole part (the plant every one of `steps`). Telemetry and the live view never end on
    /// their own.
    pub(super) fn ended_well(&self, steps: u64) -> bool {
        let (Some(status), Some(report)) = (self.status, &self.report) else {
            return false;
        };
        let whole = match self.kind {
            NodeKind::Plant => report.stats().loops >= steps,
            NodeKind::Kinematic | NodeKind::Axle(_) => true,
            NodeKind::Telemetry | NodeKind::Live => false,
        };
        status.success() && report.completed() && whole
    }

    /// How the node ended, in words: `plant (pid 42) exited 0 at step 1006 of 6000`,
    /// `axle1 (pid 43) killed by SIGKILL (signal 9)`.
    pub(super) fn end(&self, steps: u64) -> String {
        let end = self.status.map_or_else(|| "ended".into(), describe);
        let at = self.report.as_ref().map_or(String::new(), |r| {
            let step = match self.kind {
                NodeKind::Plant => r.stats().loops,
                _ => r.stats().last_step,
            };
            format!(" at step {step} of {steps}")
        });
        format!("{} (pid {}) {end}{at}", self.kind.name(), self.child.id())
    }
}

/// What the supervisor tells telemetry, so that the recording holds it: every node's exit
/// (`supervisor/exits`) and the run's outcome (`supervisor/outcome`). Without its port the run
/// goes on untold.
#[derive(Default)]
pub(super) struct Tell {
    pub(super) exits: Option<Pub<NodeExit>>,
    pub(super) outcome: Option<Pub<TextBlob>>,
}

impl Tell {
    /// Sends the run's outcome (JSON), before telemetry is stopped.
    pub(super) fn outcome(&mut self, json: &str) {
        if let Some(p) = self.outcome.as_mut() {
            p.refresh();
            p.send(&TextBlob::new(rt::now_ns(), json));
        }
    }
}

/// Announces on `supervisor/exits` every controller or plant exit not yet announced.
pub(super) fn announce_exits(running: &mut [Running], tell: &mut Tell) {
    let exits = &mut tell.exits;
    for r in running.iter_mut().filter(|r| !r.announced) {
        let (Some(status), Some(node)) = (r.status, r.kind.exit_code()) else {
            continue;
        };
        r.announced = true;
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

/// `exited 0`, `killed by SIGKILL (signal 9)`.
pub(super) fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited {c}"),
        (None, Some(s)) => format!("killed by {} (signal {s})", rt::signal_name(s)),
        _ => "ended".into(),
    }
}

/// Notes the exit of every child that has ended.
pub(super) fn reap(running: &mut [Running]) {
    for r in running.iter_mut() {
        r.poll();
    }
}

/// How long the plant's watchdog takes to find a dead controller's commands stale, with margin:
/// `plant.watchdog_periods` axle periods, twice over, plus 20 ms; 2 s at most (a watchdog slower
/// than that is not waited for: the plant is stopped, and the simulated robot with it).
pub(super) fn watchdog_window(config: &Config) -> Duration {
    let axle_period_s = 1.0 / f64::from(config.rates.axle_hz);
    let window = 2.0 * f64::from(config.plant.watchdog_periods) * axle_period_s + 0.02;
    Duration::from_secs_f64(window.min(2.0))
}

/// Stops every live child in three groups: the controllers, the plant, then, once their exits
/// and the run's outcome (`outcome`, JSON) are told, telemetry (so it records them and finalises
/// its file). With `plant_hold`, the plant runs that long after the controllers are gone (its
/// watchdog puts the axles into safe stop). Each gets SIGTERM, then SIGKILL if it is still alive
/// after the grace period.
pub(super) fn stop_all(
    running: &mut [Running],
    tell: &mut Tell,
    plant_hold: Option<Duration>,
    outcome: Option<&str>,
) {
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
                announce_exits(running, tell);
                std::thread::sleep(POLL);
            }
        }
        if g == 2
            && let Some(json) = outcome
        {
            tell.outcome(json);
        }
        let group = |r: &Running| r.status.is_none() && in_group(r.kind);
        for r in running.iter_mut().filter(|r| group(r)) {
            r.stopped = true;
            rt::send_signal(r.child.id(), libc::SIGTERM);
        }
        let began = Instant::now();
        while running.iter().any(group) && began.elapsed() < STOP_GRACE {
            reap(running);
            std::thread::sleep(POLL);
        }
        for r in running.iter_mut().filter(|r| group(r)) {
            let _ = r.child.kill();
            if let Ok(status) = r.child.wait() {
                r.ended(status);
            }
        }
        announce_exits(running, tell);
    }
}
