//! The supervisor's children: how a node's process is started (the same binary, `cfmmr node
//! ...`), watched, told of, and stopped.

use crate::config::Config;
use crate::ipc::Pub;
use crate::node::DriveMode;
use crate::node::report::AnyNodeReport;
use crate::rt;
use crate::wire::{NodeExit, NodeKind};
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
}

impl NodeCommand<'_> {
    /// The command line of node `kind` of the run; `record` and `live` go to the observers.
    pub(super) fn command(
        &self,
        kind: NodeKind,
        record: Option<&Path>,
        live: Option<&str>,
    ) -> Command {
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
        if let Some(path) = record.filter(|_| kind == NodeKind::Telemetry) {
            cmd.arg("--record").arg(path);
        }
        if let Some(addr) = live.filter(|_| kind == NodeKind::Live) {
            cmd.arg("--live").arg(addr);
        }
        cmd
    }

    /// The command line of node `kind` as one line of words, to print.
    pub(super) fn words(&self, kind: NodeKind) -> String {
        let cmd = self.command(kind, None, None);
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
            announced: false,
        })
    }

    /// The report the node printed (its last line that is one), once it has ended.
    pub(super) fn take_report(&mut self) -> Option<AnyNodeReport> {
        let text = self.stdout.take().and_then(|h| h.join().ok())?;
        text.lines()
            .rev()
            .find_map(|l| AnyNodeReport::parse(self.kind, l))
    }

    /// `plant (pid 42) exited 1`.
    pub(super) fn failure(&self, status: ExitStatus) -> String {
        format!(
            "{} (pid {}) {}",
            self.kind.name(),
            self.child.id(),
            describe(status)
        )
    }
}

/// Where the supervisor tells telemetry of every node's exit (so the recording holds it).
pub(super) type ExitPub = Option<Pub<NodeExit>>;

/// Announces on `supervisor/exits` every controller or plant exit not yet announced.
pub(super) fn announce_exits(running: &mut [Running], exits: &mut ExitPub) {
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
    for r in running.iter_mut().filter(|r| r.status.is_none()) {
        if let Ok(Some(status)) = r.child.try_wait() {
            r.status = Some(status);
        }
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
/// are announced, telemetry (so it records them and finalises its file). With `plant_hold`, the
/// plant runs that long after the controllers are gone (its watchdog puts the axles into safe
/// stop). Each gets SIGTERM, then SIGKILL if it is still alive after the grace period.
pub(super) fn stop_all(running: &mut [Running], exits: &mut ExitPub, plant_hold: Option<Duration>) {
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
