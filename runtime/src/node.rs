//! The node processes of `cfmmr launch`: the plant, the kinematic controller and one process per
//! axle controller, each binding its step function (`steps`) to iceoryx2 ports and a driver.
//!
//! Drivers:
//! - **lockstep**: the plant publishes step k and waits until the kinematic node (when it runs at
//!   k) and every axle node (when they run at k) have answered step k, then integrates. The order
//!   of operations is the one of the in-process loop, so the result is bit-identical to `simulate`.
//! - **realtime**: every node wakes on absolute deadlines from a common epoch
//!   (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), the plant at phase 0, the kinematic node
//!   at `kinematic_phase` and the axles at `axle_phase` of the plant period, so a chain completes
//!   within one period; each reads the newest sample of its inputs (latest-value). A cycle that
//!   ends past its deadline is an overrun, handled by the `skip` or `catch_up` policy.
//!
//! A node stops cleanly on SIGINT or SIGTERM and prints one JSON line (its [`NodeReport`]) on
//! standard output; the plant's carries the run summary.

use crate::closed_loop::SimulationReport;
use crate::config::{Config, ConfigLoadError, OverrunPolicy, RecordCompression};
use crate::guard::{Checked, Guard, Rejections, newest_step};
use crate::observe::{
    EVENT_JSONSCHEMA, Event, EventDetector, NodeTiming, OS_BASELINE, RunTiming,
    SNAPSHOT_JSONSCHEMA, SUMMARY_JSONSCHEMA,
};
use crate::ports::{PortCreateError, Ports, Pub, Sub, WaitError};
use crate::rt::{self, RtGranted, RtRequest};
use crate::steps::{AxleStep, KinematicStep, PlantStep};
use crate::wire::{
    AxleReferenceMsg, KinematicStatus, LoopTiming, NodeExit, SensorSample, TextBlob, TorqueCommand,
    TruthSample, WireMessage,
};
use cfmmr_telemetry::record::{Compression, RecordOptions, Recorder};
use cfmmr_telemetry::timing::Percentiles;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use thiserror::Error;

/// Which node a process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeKind {
    /// The plant.
    Plant,
    /// The kinematic controller.
    Kinematic,
    /// Axle controller `i` (0 = front).
    Axle(usize),
    /// The telemetry process: every topic, histograms, drops.
    Telemetry,
    /// The live view (`launch --live`): every topic served to Foxglove.
    Live,
}

impl NodeKind {
    /// The node's name in reports and messages: `plant`, `kinematic`, `axle1` (1-based, as in the paper).
    pub fn name(self) -> String {
        match self {
            Self::Plant => "plant".into(),
            Self::Kinematic => "kinematic".into(),
            Self::Axle(i) => format!("axle{}", i + 1),
            Self::Telemetry => "telemetry".into(),
            Self::Live => "live".into(),
        }
    }

    /// Telemetry and the live view: they follow the run and take no part in the control.
    pub fn observes(self) -> bool {
        matches!(self, Self::Telemetry | Self::Live)
    }
}

/// How the nodes of a run are driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveMode {
    /// Fixed-rate loops on absolute deadlines.
    Realtime,
    /// The plant advances step k once every controller has answered step k.
    Lockstep,
}

/// What a node process is given by the supervisor.
#[derive(Debug, Clone)]
pub struct NodeArgs {
    /// The node.
    pub kind: NodeKind,
    /// The resolved config of the run.
    pub config: Config,
    /// The run's id (the service-name prefix).
    pub run_id: String,
    /// The driver.
    pub mode: DriveMode,
    /// The common epoch of the real-time loops (CLOCK_MONOTONIC ns).
    pub epoch_ns: u64,
    /// Plant steps of the run.
    pub steps: u64,
    /// A telemetry node runs: the plant waits for it before step 0.
    pub with_telemetry: bool,
    /// The telemetry node records every topic to this MCAP file.
    pub record: Option<std::path::PathBuf>,
    /// The live node serves Foxglove on this `HOST:PORT`.
    pub live: Option<String>,
}

/// Why a node could not run.
#[derive(Debug, Error)]
pub enum NodeError {
    /// The config could not be turned into the node's step.
    #[error(transparent)]
    Config(#[from] ConfigLoadError),
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// A lockstep peer fell silent.
    #[error("{node}: no {what} for step {step} within {timeout_s} s (a peer is gone)")]
    PeerSilent {
        /// This node.
        node: String,
        /// The input it waited for.
        what: String,
        /// The step.
        step: u64,
        /// The timeout.
        timeout_s: f64,
    },
    /// Installing the signal handlers failed.
    #[error("cannot install signal handlers: {0}")]
    Signals(std::io::Error),
    /// The recording could not be started.
    #[error("recording: {0}")]
    Record(String),
    /// The live server could not be started.
    #[error("live view: {0}")]
    Live(String),
}

/// Samples the OS baseline probe's queue to the telemetry loop holds (4 s at 1 kHz).
const BASELINE_QUEUE: usize = 4096;

/// How many plant steps a lockstep plant may run ahead of telemetry (well inside QUEUE_DEPTH).
const TELEMETRY_LAG: u64 = 256;

/// Loop statistics of a node.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LoopStats {
    /// Cycles run.
    pub loops: u64,
    /// Cycles that ended past their deadline (real-time only).
    pub overruns: u64,
    /// Cycles skipped by the `skip` policy.
    pub skipped: u64,
    /// Largest wake-up latency (ns).
    pub max_wake_latency_ns: i64,
    /// Mean wake-up latency (ns).
    pub mean_wake_latency_ns: f64,
    /// Largest execution time of a cycle (ns).
    pub max_exec_ns: u64,
    /// Mean execution time (ns).
    pub mean_exec_ns: f64,
    /// Sends that failed.
    pub send_failures: u64,
    /// Input samples refused by the node's guard (the last good value was kept), by reason.
    pub rejected: Rejections,
    /// CPU time the process used, user plus system (s).
    pub cpu_s: f64,
}

/// The JSON line a node prints when it stops.
#[derive(Debug, Clone, Serialize)]
pub struct NodeReport {
    /// `plant`, `kinematic`, `axle1`, ...
    pub node: String,
    /// Its loop statistics.
    pub stats: LoopStats,
    /// What the OS granted of the real-time request.
    pub rt: RtGranted,
    /// It ran all its steps (false: stopped by a signal).
    pub completed: bool,
    /// The run summary (the plant only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<SimulationReport>,
    /// What telemetry measured (the telemetry node only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telemetry: Option<TelemetryReport>,
    /// What the live view served (the live node only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<crate::live::LiveReport>,
}

/// One topic as telemetry saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TopicStats {
    /// The topic, e.g. `sensors/0`.
    pub topic: String,
    /// Samples received.
    pub received: u64,
    /// Samples missed: gaps in the step (sensors, truth) or cycle (timing) sequence.
    pub dropped: u64,
    /// Samples received but not recorded (the recorder's queue was full).
    pub record_dropped: u64,
}

/// What the recording held.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingReport {
    /// The MCAP file.
    pub path: String,
    /// Messages written.
    pub messages: u64,
    /// Size of the file (bytes).
    pub bytes: u64,
    /// The first write error, if any (the file is still finalised).
    pub error: Option<String>,
}

/// A sample on its way to the MCAP writer thread (a fixed-size value: queueing never allocates).
// The size difference is the point: every slot of the preallocated queue holds any sample;
// boxing the truth sample would allocate per message.
#[allow(clippy::large_enum_variant)]
enum Payload {
    Sensor(SensorSample),
    Truth(TruthSample),
    Reference(AxleReferenceMsg),
    Kinematic(KinematicStatus),
    Torque(TorqueCommand),
    Timing(LoopTiming),
    Exit(NodeExit),
    /// A low-rate JSON message (an event, a histogram snapshot): the only variant that owns
    /// memory, allocated when it happens, never per sample.
    Json(String),
}

impl Payload {
    fn bytes(&self) -> &[u8] {
        match self {
            Self::Json(s) => s.as_bytes(),
            Self::Sensor(v) => v.as_bytes(),
            Self::Truth(v) => v.as_bytes(),
            Self::Reference(v) => v.as_bytes(),
            Self::Kinematic(v) => v.as_bytes(),
            Self::Torque(v) => v.as_bytes(),
            Self::Timing(v) => v.as_bytes(),
            Self::Exit(v) => v.as_bytes(),
        }
    }
}

/// The queue to the MCAP writer thread.
struct Sink {
    tx: crossbeam_channel::Sender<Rec>,
    /// Lockstep: wait for room (the plant waits for telemetry in turn, so nothing is lost).
    /// Real time: never wait; a full queue is a counted drop.
    wait: bool,
}

impl Sink {
    fn push(&self, r: Rec) -> bool {
        if self.wait {
            self.tx.send(r).is_ok()
        } else {
            self.tx.try_send(r).is_ok()
        }
    }
}

/// One queued record.
struct Rec {
    channel: u16,
    log_time_ns: u64,
    payload: Payload,
}

/// A wire message telemetry records.
trait Recordable: WireMessage {
    fn payload(&self) -> Payload;
    /// MCAP log time: the stamp of the plant sample it belongs to (monotonic ns).
    fn log_time_ns(&self) -> u64;
}

macro_rules! recordable {
    ($($t:ty => $variant:ident),*) => {
        $(impl Recordable for $t {
            fn payload(&self) -> Payload {
                Payload::$variant(*self)
            }
            fn log_time_ns(&self) -> u64 {
                self.stamp_ns
            }
        })*
    };
}

recordable!(SensorSample => Sensor, TruthSample => Truth, AxleReferenceMsg => Reference, KinematicStatus => Kinematic, TorqueCommand => Torque, LoopTiming => Timing, NodeExit => Exit);

/// What the telemetry process measured over a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TelemetryReport {
    /// Per node.
    pub nodes: Vec<NodeTiming>,
    /// Data age at actuation: from a plant sample to the plant applying the torque computed from
    /// it, across every process in between (all axles).
    pub data_age: Percentiles,
    /// Inter-axle actuation skew: for one plant sample, the time between the first and the last
    /// axle controller acting on it.
    pub actuation_skew: Percentiles,
    /// Per topic.
    pub topics: Vec<TopicStats>,
    /// Events found (overruns, safe stops, recoveries, manoeuvres, node exits).
    pub events: u64,
    /// Events not recorded (the recorder's queue was full).
    pub events_dropped: u64,
    /// What the OS granted the baseline probe (real time only).
    pub os_baseline_rt: Option<RtGranted>,
    /// The MCAP recording, if one was made.
    pub recording: Option<RecordingReport>,
}

/// Counts a loop's timing and publishes it each cycle.
struct Timer {
    stats: LoopStats,
    sum_latency: f64,
    sum_exec: f64,
    timing: Pub<LoopTiming>,
}

impl Timer {
    fn record(&mut self, step: u64, woke_ns: u64, latency_ns: i64, exec_ns: u64) {
        let s = &mut self.stats;
        s.loops += 1;
        s.max_wake_latency_ns = s.max_wake_latency_ns.max(latency_ns);
        s.max_exec_ns = s.max_exec_ns.max(exec_ns);
        self.sum_latency += latency_ns as f64;
        self.sum_exec += exec_ns as f64;
        self.timing.send(&LoopTiming {
            cycle: s.loops,
            step,
            stamp_ns: woke_ns,
            wake_latency_ns: latency_ns,
            exec_ns,
            overruns: s.overruns,
            skipped: s.skipped,
            rejected: s.rejected.total(),
        });
    }

    fn finish(mut self, extra_send_failures: u64) -> LoopStats {
        let n = self.stats.loops.max(1) as f64;
        self.stats.mean_wake_latency_ns = self.sum_latency / n;
        self.stats.mean_exec_ns = self.sum_exec / n;
        self.stats.send_failures = self.timing.send_failures() + extra_send_failures;
        self.stats
    }
}

/// A fixed-rate schedule on absolute deadlines.
struct Schedule {
    next_ns: u64,
    period_ns: u64,
    policy: OverrunPolicy,
}

impl Schedule {
    /// A node's schedule: every `every` plant periods, starting `phase` of a plant period after
    /// the common epoch.
    fn new(args: &NodeArgs, phase: f64, every: u64) -> Self {
        let c = &args.config;
        let plant_period_ns = plant_period_ns(c);
        Self {
            next_ns: args.epoch_ns + (phase * plant_period_ns as f64) as u64,
            period_ns: plant_period_ns * every,
            policy: c.realtime.overrun,
        }
    }

    /// Real time: sleeps to the next deadline; lockstep: the time now, no latency.
    /// Returns (woke_ns, latency_ns).
    fn tick(&self, mode: DriveMode) -> (u64, i64) {
        if mode == DriveMode::Lockstep {
            return (rt::now_ns(), 0);
        }
        rt::sleep_until_ns(self.next_ns);
        let woke = rt::now_ns();
        (woke, woke as i64 - self.next_ns as i64)
    }

    /// Advances to the next deadline after a cycle that ended at `end_ns`; counts overruns.
    fn advance(&mut self, end_ns: u64, stats: &mut LoopStats) {
        self.next_ns += self.period_ns;
        if end_ns > self.next_ns {
            stats.overruns += 1;
            if self.policy == OverrunPolicy::Skip {
                let missed = (end_ns - self.next_ns) / self.period_ns + 1;
                stats.skipped += missed;
                self.next_ns += missed * self.period_ns;
            }
        }
    }
}

fn stop_flag() -> Result<Arc<AtomicBool>, NodeError> {
    rt::stop_on_signals().map_err(NodeError::Signals)
}

fn rt_request(config: &Config, kind: NodeKind, mode: DriveMode) -> RtRequest {
    if mode == DriveMode::Lockstep {
        // Lockstep waits poll; at FIFO priority they would starve the node that works.
        return RtRequest::default();
    }
    let rt = &config.realtime;
    let slot = match kind {
        NodeKind::Plant => 0,
        NodeKind::Kinematic => 1,
        NodeKind::Axle(i) => 2 + i,
        NodeKind::Telemetry | NodeKind::Live => return RtRequest::default(),
    };
    RtRequest {
        priority: rt.priority,
        cpu: (!rt.cpus.is_empty()).then(|| rt.cpus[slot % rt.cpus.len()] as usize),
        mlockall: rt.mlockall,
    }
}

/// Runs a node process to its end; the report is printed by the caller.
pub fn run(args: &NodeArgs) -> Result<NodeReport, NodeError> {
    let stop = stop_flag()?;
    let granted = rt::apply(&rt_request(&args.config, args.kind, args.mode));
    let name = args.kind.name();
    let ports = Ports::new(&args.run_id, &format!("cfmmr-{}-{name}", args.run_id))?;
    let timer = Timer {
        stats: LoopStats::default(),
        sum_latency: 0.0,
        sum_exec: 0.0,
        timing: ports.publisher(&format!("timing/{name}"))?,
    };
    let mut report = NodeReport {
        node: name,
        stats: LoopStats::default(),
        rt: granted,
        completed: false,
        summary: None,
        telemetry: None,
        live: None,
    };
    match args.kind {
        NodeKind::Plant => run_plant(args, &ports, timer, &stop, &mut report)?,
        NodeKind::Kinematic => run_kinematic(args, &ports, timer, &stop, &mut report)?,
        NodeKind::Axle(i) => run_axle(args, i, &ports, timer, &stop, &mut report)?,
        NodeKind::Telemetry => run_telemetry(args, &ports, &stop, &mut report)?,
        NodeKind::Live => {
            let addr = args.live.as_deref().unwrap_or("127.0.0.1:8765");
            report.live = Some(crate::live::run_live(args, &ports, &stop, addr)?);
            report.completed = true;
        }
    }
    report.stats.cpu_s = rt::process_cpu_s();
    Ok(report)
}

fn plant_period_ns(config: &Config) -> u64 {
    1_000_000_000 / u64::from(config.rates.plant_hz)
}

/// How long after the plant's last step on time a real-time controller that never saw it runs on.
const CONTROLLER_OVERRUN_NS: u64 = 5_000_000_000;

/// When a real-time controller gives up waiting for the plant's last step: 5 s after it was due
/// (a plant that skipped cycles ends later than epoch + steps x period).
fn controller_end_ns(args: &NodeArgs) -> u64 {
    let run_ns = args.steps.saturating_mul(plant_period_ns(&args.config));
    args.epoch_ns
        .saturating_add(run_ns)
        .saturating_add(CONTROLLER_OVERRUN_NS)
}

/// A real-time controller's run is over: it has seen the plant's last step (`plant_step`, guarded,
/// so never one the plant cannot have reached), or that step is long overdue. One started by
/// `launch` is stopped by it about then anyway; a remote one (on another host, over a bridge)
/// has no supervisor to stop it.
fn controller_done(args: &NodeArgs, plant_step: u64, woke_ns: u64, end_ns: u64) -> bool {
    args.mode == DriveMode::Realtime && (plant_step + 1 >= args.steps || woke_ns >= end_ns)
}

fn every(config: &Config, hz: u32) -> u64 {
    u64::from(config.rates.plant_hz / hz)
}

fn timeout(config: &Config) -> Duration {
    Duration::from_secs_f64(config.realtime.lockstep_timeout_s)
}

/// What a lockstep wait needs besides the port: the stop flag, the timeout and the node's name.
struct Lockstep<'a> {
    stop: &'a AtomicBool,
    config: &'a Config,
    node: &'a str,
}

/// The lockstep wait for the sample of `step`: `Ok(None)` when a stop was requested, an error
/// naming `what` when the peer stayed silent for `realtime.lockstep_timeout_s`. A sample that
/// fails its guard (non-finite, wrong axle, a step before the last one taken or after `step`) is
/// counted in `rejected` and skipped. A sound sample of an earlier step is skipped silently: a
/// node slower than the plant finds the steps it does not run in its buffer.
fn await_step<T: Checked + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static>(
    sub: &mut Sub<T>,
    step: u64,
    ls: &Lockstep<'_>,
    guard: &mut Guard,
    rejected: &mut Rejections,
    idle: impl FnMut(),
    what: impl FnOnce() -> String,
) -> Result<Option<T>, NodeError> {
    let is_step = |v: &T| match guard.judge(v, step) {
        Ok(()) => v.step() == step,
        Err(why) => {
            rejected.count(why);
            false
        }
    };
    match sub.wait_for_step(is_step, ls.stop, timeout(ls.config), idle) {
        Ok(v) => Ok(Some(v)),
        Err(WaitError::Stopped) => Ok(None),
        Err(WaitError::TimedOut) => Err(NodeError::PeerSilent {
            node: ls.node.into(),
            what: what(),
            step,
            timeout_s: ls.config.realtime.lockstep_timeout_s,
        }),
    }
}

fn run_plant(
    args: &NodeArgs,
    ports: &Ports,
    mut timer: Timer,
    stop: &AtomicBool,
    report: &mut NodeReport,
) -> Result<(), NodeError> {
    let c = &args.config;
    let n = c.robot.n_axles;
    let mut plant = PlantStep::new(c, c.start_pose())?;
    let mut sensor_pubs = (0..n)
        .map(|i| ports.publisher::<SensorSample>(&format!("sensors/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut truth_pub = ports.publisher::<TruthSample>("truth")?;
    let mut kinematic_sub = ports.subscriber::<KinematicStatus>("kinematic")?;
    let mut torque_subs = (0..n)
        .map(|i| ports.subscriber::<TorqueCommand>(&format!("torque/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut sensors = vec![SensorSample::default(); n];
    let mut kinematic_guard = Guard::new();
    let mut torque_guards: Vec<Guard> = (0..n).map(Guard::for_axle).collect();
    let ls = Lockstep {
        stop,
        config: c,
        node: "plant",
    };
    let (kin_every, axle_every) = (every(c, c.rates.kinematic_hz), every(c, c.rates.axle_hz));
    if args.with_telemetry {
        let mut ready = ports.subscriber::<LoopTiming>("telemetry/ready")?;
        let refresh = || sensor_pubs.iter().for_each(Pub::refresh);
        match ready.wait_for_step(|_| true, stop, timeout(c), refresh) {
            Ok(_) => {}
            Err(WaitError::Stopped) => {
                report.summary = Some(SimulationReport::from_plant(&plant, c.scenario.case));
                return Ok(());
            }
            Err(WaitError::TimedOut) => {
                return Err(NodeError::PeerSilent {
                    node: "plant".into(),
                    what: "telemetry ready".into(),
                    step: 0,
                    timeout_s: c.realtime.lockstep_timeout_s,
                });
            }
        }
    }
    let mut telemetry_sub = if args.with_telemetry && args.mode == DriveMode::Lockstep {
        Some(ports.subscriber::<LoopTiming>("telemetry/ready")?)
    } else {
        None
    };
    let mut summary_ports = if args.with_telemetry {
        Some((
            ports.publisher::<TextBlob>("summary")?,
            ports.subscriber::<LoopTiming>("summary/ack")?,
        ))
    } else {
        None
    };
    let mut telemetry_step = 0u64;
    let mut schedule = Schedule::new(args, 0.0, 1);
    let mut completed = true;
    for k in 0..args.steps {
        if stop.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let (woke, latency) = schedule.tick(args.mode);
        if args.mode == DriveMode::Realtime {
            // Inputs computed from earlier samples (latest-value); the watchdog judges their age.
            // None can descend from a step past this one.
            let rejected = &mut timer.stats.rejected;
            if let Some(s) = kinematic_sub.newest(|s| kinematic_guard.accept(s, k, rejected)) {
                plant.on_kinematic(&s);
            }
            for (sub, guard) in torque_subs.iter_mut().zip(&mut torque_guards) {
                if let Some(t) = sub.newest(|t| guard.accept(t, k, rejected)) {
                    plant.on_torque(&t);
                }
            }
        }
        // Lockstep runs faster than real time: keep within TELEMETRY_LAG steps of telemetry, so
        // its queues (QUEUE_DEPTH deep) never overflow and the recording is complete.
        if let Some(p) = telemetry_sub.as_mut().and_then(Sub::latest) {
            telemetry_step = telemetry_step.max(p.step);
        }
        if let Some(sub) = telemetry_sub.as_mut()
            && k > telemetry_step + TELEMETRY_LAG
        {
            let refresh = || sensor_pubs.iter().for_each(Pub::refresh);
            match sub.wait_for_step(|p| p.step + TELEMETRY_LAG >= k, stop, timeout(c), refresh) {
                Ok(p) => telemetry_step = p.step,
                Err(WaitError::Stopped) => {
                    completed = false;
                    break;
                }
                Err(WaitError::TimedOut) => {
                    return Err(NodeError::PeerSilent {
                        node: "plant".into(),
                        what: "telemetry progress".into(),
                        step: k,
                        timeout_s: c.realtime.lockstep_timeout_s,
                    });
                }
            }
        }
        plant.sensors(woke, &mut sensors);
        for (p, s) in sensor_pubs.iter_mut().zip(&sensors) {
            p.send(s);
        }
        truth_pub.send(&plant.truth(woke));
        if args.mode == DriveMode::Lockstep {
            if k.is_multiple_of(kin_every) {
                let refresh = || {
                    sensor_pubs.iter().for_each(Pub::refresh);
                    truth_pub.refresh();
                };
                let rejected = &mut timer.stats.rejected;
                let guard = &mut kinematic_guard;
                let what = || "kinematic status".into();
                let Some(s) =
                    await_step(&mut kinematic_sub, k, &ls, guard, rejected, refresh, what)?
                else {
                    completed = false;
                    break;
                };
                plant.on_kinematic(&s);
            }
            if k.is_multiple_of(axle_every) {
                for (i, (sub, guard)) in torque_subs.iter_mut().zip(&mut torque_guards).enumerate()
                {
                    let refresh = || sensor_pubs.iter().for_each(Pub::refresh);
                    let what = || format!("torque of axle{}", i + 1);
                    let rejected = &mut timer.stats.rejected;
                    let Some(t) = await_step(sub, k, &ls, guard, rejected, refresh, what)? else {
                        completed = false;
                        break;
                    };
                    plant.on_torque(&t);
                }
                if !completed {
                    break;
                }
            }
        }
        plant.advance();
        let end = rt::now_ns();
        timer.record(k, woke, latency, end.saturating_sub(woke));
        if args.mode == DriveMode::Realtime {
            schedule.advance(end, &mut timer.stats);
        }
    }
    let send_failures =
        sensor_pubs.iter().map(Pub::send_failures).sum::<u64>() + truth_pub.send_failures();
    report.stats = timer.finish(send_failures);
    report.completed = completed;
    let summary = SimulationReport::from_plant(&plant, c.scenario.case);
    // Telemetry records the summary with the run (`cfmmr report` reads it back). A sample lives
    // in its publisher's memory: wait (1 s at most, even when stopping) until telemetry says it
    // has it, before this process and its memory go.
    if let Some((summary_pub, ack)) = summary_ports.as_mut() {
        let json = serde_json::to_string(&summary).unwrap_or_default();
        summary_pub.refresh();
        summary_pub.send(&TextBlob::new(rt::now_ns(), &json));
        let never = AtomicBool::new(false);
        let refresh = || summary_pub.refresh();
        let _ = ack.wait_for_step(|a| a.cycle >= 1, &never, Duration::from_secs(1), refresh);
    }
    report.summary = Some(summary);
    Ok(())
}

fn run_kinematic(
    args: &NodeArgs,
    ports: &Ports,
    mut timer: Timer,
    stop: &AtomicBool,
    report: &mut NodeReport,
) -> Result<(), NodeError> {
    let c = &args.config;
    let n = c.robot.n_axles;
    let mut kinematic = KinematicStep::new(c)?;
    let mut sensor_subs = (0..n)
        .map(|i| ports.subscriber::<SensorSample>(&format!("sensors/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut reference_pubs = (0..n)
        .map(|i| ports.publisher::<AxleReferenceMsg>(&format!("reference/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut status_pub = ports.publisher::<KinematicStatus>("kinematic")?;
    let mut sensors = vec![SensorSample::default(); n];
    let mut references = vec![AxleReferenceMsg::default(); n];
    let mut guards: Vec<Guard> = (0..n).map(Guard::for_axle).collect();
    let ls = Lockstep {
        stop,
        config: c,
        node: "kinematic",
    };
    let kin_every = every(c, c.rates.kinematic_hz);
    let mut schedule = Schedule::new(args, c.realtime.kinematic_phase, kin_every);
    let end_ns = controller_end_ns(args);
    let mut completed = true;
    let mut have_all = false;
    let mut k = 0;
    while k < args.steps {
        if stop.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let (woke, latency) = schedule.tick(args.mode);
        if controller_done(args, sensors[0].step, woke, end_ns) {
            break;
        }
        let mut fresh = true;
        match args.mode {
            DriveMode::Lockstep => {
                for (i, (sub, guard)) in sensor_subs.iter_mut().zip(&mut guards).enumerate() {
                    let refresh = || {
                        reference_pubs.iter().for_each(Pub::refresh);
                        status_pub.refresh();
                    };
                    let what = || format!("sensors of axle{}", i + 1);
                    let rejected = &mut timer.stats.rejected;
                    let Some(s) = await_step(sub, k, &ls, guard, rejected, refresh, what)? else {
                        completed = false;
                        break;
                    };
                    sensors[i] = s;
                }
                if !completed {
                    break;
                }
            }
            DriveMode::Realtime => {
                let newest = newest_step(woke, args.epoch_ns, plant_period_ns(c));
                let rejected = &mut timer.stats.rejected;
                for ((slot, sub), guard) in
                    sensors.iter_mut().zip(&mut sensor_subs).zip(&mut guards)
                {
                    if let Some(s) = sub.newest(|s| guard.accept(s, newest, rejected)) {
                        *slot = s;
                    }
                }
                // Until every axle has reported once there is nothing to control; all samples
                // must also be of one plant step.
                have_all = have_all || sensors.iter().all(|s| s.stamp_ns != 0);
                fresh = have_all && sensors.iter().all(|s| s.step == sensors[0].step);
            }
        }
        if fresh {
            let status = kinematic.step(&sensors, &mut references);
            for (p, r) in reference_pubs.iter_mut().zip(&references) {
                p.send(r);
            }
            status_pub.send(&status);
        }
        let end = rt::now_ns();
        timer.record(sensors[0].step, woke, latency, end.saturating_sub(woke));
        match args.mode {
            DriveMode::Realtime => schedule.advance(end, &mut timer.stats),
            DriveMode::Lockstep => k += kin_every,
        }
    }
    let send_failures =
        reference_pubs.iter().map(Pub::send_failures).sum::<u64>() + status_pub.send_failures();
    report.stats = timer.finish(send_failures);
    // A real-time controller runs until the supervisor stops it: that is its normal end.
    report.completed = completed || args.mode == DriveMode::Realtime;
    Ok(())
}

fn run_axle(
    args: &NodeArgs,
    index: usize,
    ports: &Ports,
    mut timer: Timer,
    stop: &AtomicBool,
    report: &mut NodeReport,
) -> Result<(), NodeError> {
    let c = &args.config;
    let name = NodeKind::Axle(index).name();
    let mut axle = AxleStep::new(c, index)?;
    let mut sensor_sub: Sub<SensorSample> = ports.subscriber(&format!("sensors/{index}"))?;
    let mut reference_sub: Sub<AxleReferenceMsg> =
        ports.subscriber(&format!("reference/{index}"))?;
    let mut torque_pub: Pub<TorqueCommand> = ports.publisher(&format!("torque/{index}"))?;
    let (kin_every, axle_every) = (every(c, c.rates.kinematic_hz), every(c, c.rates.axle_hz));
    let mut schedule = Schedule::new(args, c.realtime.axle_phase, axle_every);
    let end_ns = controller_end_ns(args);
    let mut completed = true;
    let mut sensor = SensorSample::default();
    let mut have_reference = false;
    let mut last_reference: Option<u64> = None;
    let (mut sensor_guard, mut reference_guard) = (Guard::for_axle(index), Guard::for_axle(index));
    let ls = Lockstep {
        stop,
        config: c,
        node: &name,
    };
    let mut k = 0;
    while k < args.steps {
        if stop.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let (woke, latency) = schedule.tick(args.mode);
        if controller_done(args, sensor.step, woke, end_ns) {
            break;
        }
        let mut act = true;
        match args.mode {
            DriveMode::Lockstep => {
                let Some(s) = await_step(
                    &mut sensor_sub,
                    k,
                    &ls,
                    &mut sensor_guard,
                    &mut timer.stats.rejected,
                    || torque_pub.refresh(),
                    || "sensors".into(),
                )?
                else {
                    completed = false;
                    break;
                };
                sensor = s;
                // The newest kinematic step at or before k: its reference is published before the
                // plant moves past it, and a newer one overwrites an older (as in-process).
                let kk = k - k % kin_every;
                if last_reference.is_none_or(|last| last < kk) {
                    let refresh = || torque_pub.refresh();
                    let (guard, rejected) = (&mut reference_guard, &mut timer.stats.rejected);
                    let what = || "reference".into();
                    let Some(r) =
                        await_step(&mut reference_sub, kk, &ls, guard, rejected, refresh, what)?
                    else {
                        completed = false;
                        break;
                    };
                    axle.on_reference(&r);
                    last_reference = Some(kk);
                }
            }
            DriveMode::Realtime => {
                let newest = newest_step(woke, args.epoch_ns, plant_period_ns(c));
                let rejected = &mut timer.stats.rejected;
                if let Some(s) = sensor_sub.newest(|s| sensor_guard.accept(s, newest, rejected)) {
                    sensor = s;
                }
                if let Some(r) =
                    reference_sub.newest(|r| reference_guard.accept(r, newest, rejected))
                {
                    axle.on_reference(&r);
                    have_reference = true;
                }
                // No torque before the first reference (the plant's watchdog holds the axle).
                act = have_reference && sensor.stamp_ns != 0;
            }
        }
        if act {
            torque_pub.send(&axle.step(&sensor, rt::now_ns()));
        }
        let end = rt::now_ns();
        timer.record(sensor.step, woke, latency, end.saturating_sub(woke));
        match args.mode {
            DriveMode::Realtime => schedule.advance(end, &mut timer.stats),
            DriveMode::Lockstep => k += axle_every,
        }
    }
    report.stats = timer.finish(torque_pub.send_failures());
    // A real-time controller runs until the supervisor stops it: that is its normal end.
    report.completed = completed || args.mode == DriveMode::Realtime;
    Ok(())
}

/// A topic telemetry follows, with its drop count.
struct Followed<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> {
    sub: Sub<T>,
    stats: TopicStats,
    /// The MCAP channel of this topic, when recording.
    channel: Option<u16>,
    /// The last sequence number seen; it starts one before the first expected (step 0, cycle 1),
    /// so samples missed at the start count as drops too.
    last: Option<u64>,
}

impl<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Copy + 'static> Followed<T> {
    fn new(ports: &Ports, topic: &str) -> Result<Self, NodeError> {
        Ok(Self {
            sub: ports.queue_subscriber(topic)?,
            stats: TopicStats {
                topic: topic.into(),
                received: 0,
                dropped: 0,
                record_dropped: 0,
            },
            channel: None,
            last: None,
        })
    }

    /// Expect the sequence to start at `first`.
    fn expect_first(mut self, first: u64) -> Self {
        self.last = first.checked_sub(1);
        if first == 0 {
            self.stats.dropped = 0;
        }
        self
    }

    /// Drains the topic; `seq` gives a sample's sequence number (step or cycle) when gaps in it
    /// are drops. When recording, each sample is also queued for the writer thread.
    fn drain(&mut self, seq: impl Fn(&T) -> Option<u64>, mut f: impl FnMut(&T), sink: Option<&Sink>)
    where
        T: Recordable,
    {
        let (stats, last, channel) = (&mut self.stats, &mut self.last, self.channel);
        self.sub.drain(|v| {
            stats.received += 1;
            if let (Some(sink), Some(channel)) = (sink, channel)
                && !sink.push(Rec {
                    channel,
                    log_time_ns: v.log_time_ns(),
                    payload: v.payload(),
                })
            {
                stats.record_dropped += 1;
            }
            if let Some(n) = seq(v) {
                match *last {
                    Some(prev) if n > prev + 1 => stats.dropped += n - prev - 1,
                    // Expected to start at 0: everything before n was missed.
                    None if stats.received == 1 => stats.dropped += n,
                    _ => {}
                }
                *last = Some(n);
            }
            f(v);
        });
    }
}

/// When the OS baseline probe wakes, as a fraction of the plant period after each plant
/// deadline: where no node wakes with the default phases (kinematic 0.3, axles 0.6).
const BASELINE_PHASE: f64 = 0.9;

/// How often the telemetry loop drains its subscribers in real-time mode.
const TELEMETRY_POLL: Duration = Duration::from_millis(5);

/// How often a recording gets a histogram snapshot.
const SNAPSHOT_PERIOD_NS: u64 = 1_000_000_000;

/// The OS baseline probe: a cyclictest-style loop at the plant's rate, priority and CPU, in its
/// own thread of the telemetry process; its cycles go to telemetry as `LoopTiming` samples.
fn start_baseline(
    args: &NodeArgs,
    stop: &Arc<AtomicBool>,
) -> (
    crossbeam_channel::Receiver<LoopTiming>,
    std::thread::JoinHandle<RtGranted>,
) {
    let c = &args.config;
    let request = RtRequest {
        priority: c.realtime.priority,
        cpu: c.realtime.cpus.first().map(|&cpu| cpu as usize),
        mlockall: false,
    };
    let period_ns = 1_000_000_000 / u64::from(c.rates.plant_hz);
    let first_ns = args.epoch_ns + (BASELINE_PHASE * period_ns as f64) as u64;
    let (tx, rx) = crossbeam_channel::bounded::<LoopTiming>(BASELINE_QUEUE);
    let stop = Arc::clone(stop);
    let thread = std::thread::spawn(move || {
        let granted = rt::apply(&request);
        let mut over_period = 0;
        crate::jitter::probe(period_ns, first_ns, None, &stop, |cycle, intended, woke| {
            let latency = woke.saturating_sub(intended);
            over_period += u64::from(latency > period_ns);
            // A full queue loses a probe sample, never blocks the probe.
            let _ = tx.try_send(LoopTiming {
                cycle,
                step: cycle - 1,
                stamp_ns: woke,
                wake_latency_ns: latency as i64,
                exec_ns: 0,
                overruns: over_period,
                skipped: 0,
                rejected: 0,
            });
        });
        granted
    });
    (rx, thread)
}

fn run_telemetry(
    args: &NodeArgs,
    ports: &Ports,
    stop: &AtomicBool,
    report: &mut NodeReport,
) -> Result<(), NodeError> {
    let c = &args.config;
    let n = c.robot.n_axles;
    let with_baseline = args.mode == DriveMode::Realtime && c.realtime.os_baseline;
    let mut timing = RunTiming::new(n, with_baseline);
    let names = timing.names().to_vec();
    // The nodes that publish `timing/<node>` (the baseline's samples come from its thread).
    let published = &names[..names.len() - usize::from(with_baseline)];
    let baseline_index = with_baseline.then(|| names.len() - 1);
    let mut sensors = (0..n)
        .map(|i| Followed::<SensorSample>::new(ports, &format!("sensors/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut truth = Followed::<TruthSample>::new(ports, "truth")?;
    let mut references = (0..n)
        .map(|i| Followed::<AxleReferenceMsg>::new(ports, &format!("reference/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut kinematic = Followed::<KinematicStatus>::new(ports, "kinematic")?;
    let mut torques = (0..n)
        .map(|i| Followed::<TorqueCommand>::new(ports, &format!("torque/{i}")))
        .collect::<Result<Vec<_>, _>>()?;
    let mut timings = published
        .iter()
        .map(|name| {
            Followed::<LoopTiming>::new(ports, &format!("timing/{name}")).map(|f| f.expect_first(1))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut exits = Followed::<NodeExit>::new(ports, "supervisor/exits")?;
    let mut summary_sub = ports.queue_subscriber::<TextBlob>("summary")?;
    // The acknowledgement of the plant's summary: `cycle` counts the summaries received.
    let mut summary_ack = ports.publisher::<LoopTiming>("summary/ack")?;
    let mut summaries = 0u64;
    // The probe first, at the nodes' scheduling; then, in real time, this thread and the writer
    // thread it spawns step back (nice), so that under SCHED_OTHER the control loops win the
    // CPU. (In lockstep the plant waits on telemetry's progress: no stepping back there.)
    let probe_stop = Arc::new(AtomicBool::new(false));
    let probe = with_baseline.then(|| start_baseline(args, &probe_stop));
    let nice = match args.mode {
        DriveMode::Realtime => rt::set_nice(c.realtime.telemetry_nice),
        DriveMode::Lockstep => Ok(()),
    };
    // Recording: channels added here, then the recorder moves to its writer thread, fed through
    // a bounded queue so that a slow disk never slows this loop (a full queue counts a drop).
    let mut writer = None;
    let mut sink = None;
    let mut baseline_channel = None;
    let mut events_channel = None;
    let mut snapshot_channel = None;
    let mut summary_channel = None;
    if let Some(path) = &args.record {
        let options = RecordOptions {
            compression: match c.record.compression {
                RecordCompression::Zstd => Some(Compression::Zstd),
                RecordCompression::Lz4 => Some(Compression::Lz4),
                RecordCompression::None => None,
            },
            zstd_level: c.record.zstd_level,
            chunk_bytes: u64::from(c.record.chunk_kib) * 1024,
            message_indexes: c.record.message_indexes,
        };
        let mut rec =
            Recorder::create_with(path, &options).map_err(|e| NodeError::Record(e.to_string()))?;
        let channels = add_channels(
            &mut rec,
            with_baseline,
            &mut sensors,
            &mut truth,
            &mut references,
            &mut kinematic,
            &mut torques,
            &mut timings,
            &mut exits,
        );
        let channels = channels.map_err(|e| NodeError::Record(e.to_string()))?;
        (
            baseline_channel,
            events_channel,
            snapshot_channel,
            summary_channel,
        ) = (
            channels.0,
            Some(channels.1),
            Some(channels.2),
            Some(channels.3),
        );
        write_metadata(&mut rec, args).map_err(|e| NodeError::Record(e.to_string()))?;
        let (tx, rx) = crossbeam_channel::bounded::<Rec>(c.record.queue_len as usize);
        sink = Some(Sink {
            tx,
            wait: args.mode == DriveMode::Lockstep,
        });
        let path = path.display().to_string();
        let flush =
            (c.record.flush_ms > 0).then(|| Duration::from_millis(u64::from(c.record.flush_ms)));
        writer = Some(std::thread::spawn(move || {
            write_records(rec, &rx, path, flush)
        }));
    }
    let sink_ref = sink.as_ref();
    // Every subscriber is up: tell the plant it may start (it waits for this, so nothing of the
    // run's first steps is missed).
    let mut ready = ports.publisher::<LoopTiming>("telemetry/ready")?;
    ready.send(&LoopTiming::default());
    let mut detector = EventDetector::default();
    let (mut events, mut events_dropped) = (0u64, 0u64);
    let mut emit = |e: Event| {
        events += 1;
        if let (Some(sink), Some(channel)) = (sink_ref, events_channel) {
            let json = serde_json::to_string(&e).unwrap_or_default();
            if !sink.push(Rec {
                channel,
                log_time_ns: e.time_ns,
                payload: Payload::Json(json),
            }) {
                events_dropped += 1;
            }
        }
    };
    let mut baseline_stats = TopicStats {
        topic: format!("timing/{OS_BASELINE}"),
        received: 0,
        dropped: 0,
        record_dropped: 0,
    };
    // Lockstep runs faster than real time and the plant waits on telemetry's progress: poll
    // often. In real time, waking less often costs the machine less (queues hold 512 samples).
    let poll = match args.mode {
        DriveMode::Lockstep => Duration::from_millis(1),
        DriveMode::Realtime => TELEMETRY_POLL,
    };
    let mut cycles = 0u64;
    let mut last_snapshot_ns = rt::now_ns();
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        for s in &mut sensors {
            s.drain(|v| Some(v.step), |_| {}, sink_ref);
        }
        truth.drain(
            |v| Some(v.step),
            |t| {
                timing.on_truth(t);
                detector.on_truth(t, &mut emit);
            },
            sink_ref,
        );
        for r in &mut references {
            r.drain(|_| None, |_| {}, sink_ref);
        }
        kinematic.drain(|_| None, |s| detector.on_kinematic(s, &mut emit), sink_ref);
        for t in &mut torques {
            t.drain(|_| None, |t| timing.on_torque(t), sink_ref);
        }
        for (i, t) in timings.iter_mut().enumerate() {
            t.drain(
                |v| Some(v.cycle),
                |v| {
                    timing.on_timing(i, v);
                    detector.on_timing(i, &names[i], v, &mut emit);
                },
                sink_ref,
            );
        }
        if let (Some((rx, _)), Some(i)) = (probe.as_ref(), baseline_index) {
            drain_baseline(
                rx,
                &mut timing,
                i,
                &mut baseline_stats,
                sink_ref,
                baseline_channel,
            );
        }
        exits.drain(|_| None, |e| detector.on_exit(e, &mut emit), sink_ref);
        summary_sub.drain(|b| {
            summaries += 1;
            summary_ack.send(&LoopTiming {
                cycle: summaries,
                ..LoopTiming::default()
            });
            if let (Some(sink), Some(channel)) = (sink_ref, summary_channel) {
                // The run is ending: wait for room rather than lose the summary.
                let _ = sink.tx.send(Rec {
                    channel,
                    log_time_ns: b.stamp_ns,
                    payload: Payload::Json(b.as_str().to_owned()),
                });
            }
        });
        cycles += 1;
        if stopping {
            break;
        }
        let now = rt::now_ns();
        if let (Some(sink), Some(channel)) = (sink_ref, snapshot_channel)
            && now - last_snapshot_ns >= SNAPSHOT_PERIOD_NS
        {
            last_snapshot_ns = now;
            let json = serde_json::to_string(&timing.snapshot(now, None)).unwrap_or_default();
            sink.push(Rec {
                channel,
                log_time_ns: now,
                payload: Payload::Json(json),
            });
        }
        // Progress: the newest plant step telemetry has taken in. A lockstep plant keeps within
        // TELEMETRY_LAG steps of it.
        ready.send(&LoopTiming {
            cycle: cycles,
            step: truth.last.unwrap_or(0),
            ..LoopTiming::default()
        });
        std::thread::sleep(poll);
    }
    probe_stop.store(true, Ordering::Relaxed);
    let baseline_rt = probe.and_then(|(rx, thread)| {
        let granted = thread.join().ok();
        // Samples of the probe's last cycles.
        if let Some(i) = baseline_index {
            drain_baseline(
                &rx,
                &mut timing,
                i,
                &mut baseline_stats,
                sink_ref,
                baseline_channel,
            );
        }
        granted
    });
    let mut topics: Vec<TopicStats> = Vec::new();
    topics.extend(sensors.iter().map(|f| f.stats.clone()));
    topics.push(truth.stats.clone());
    topics.extend(references.iter().map(|f| f.stats.clone()));
    topics.push(kinematic.stats.clone());
    topics.extend(torques.iter().map(|f| f.stats.clone()));
    topics.extend(timings.iter().map(|f| f.stats.clone()));
    if with_baseline {
        topics.push(baseline_stats);
    }
    topics.push(exits.stats.clone());
    if let (Some(sink), Some(channel)) = (sink_ref, snapshot_channel) {
        let now = rt::now_ns();
        let snapshot = timing.snapshot(now, Some(topics.clone()));
        // The loop is over: wait for room rather than lose the final snapshot.
        let _ = sink.tx.send(Rec {
            channel,
            log_time_ns: now,
            payload: Payload::Json(serde_json::to_string(&snapshot).unwrap_or_default()),
        });
    }
    // Closing the queue ends the writer thread, which finalises the file.
    drop(sink);
    let recording = writer.and_then(|w| w.join().ok());
    report.stats.loops = cycles;
    report.completed = true;
    if let Err(w) = nice {
        report.rt.warnings.push(w);
    }
    report.telemetry = Some(TelemetryReport {
        nodes: timing.nodes(),
        data_age: timing.data_age(),
        actuation_skew: timing.actuation_skew(),
        topics,
        events,
        events_dropped,
        os_baseline_rt: baseline_rt,
        recording,
    });
    Ok(())
}

/// The OS baseline probe's waiting cycles: into its histograms, and into the recording.
fn drain_baseline(
    rx: &crossbeam_channel::Receiver<LoopTiming>,
    timing: &mut RunTiming,
    index: usize,
    stats: &mut TopicStats,
    sink: Option<&Sink>,
    channel: Option<u16>,
) {
    for v in rx.try_iter() {
        stats.received += 1;
        timing.on_timing(index, &v);
        if let (Some(sink), Some(channel)) = (sink, channel)
            && !sink.push(Rec {
                channel,
                log_time_ns: v.stamp_ns,
                payload: Payload::Timing(v),
            })
        {
            stats.record_dropped += 1;
        }
    }
}

/// The MCAP channels of every followed topic, plus (returned) the OS baseline's timing, the
/// events and the histogram snapshots.
#[allow(clippy::too_many_arguments)]
fn add_channels(
    rec: &mut Recorder,
    with_baseline: bool,
    sensors: &mut [Followed<SensorSample>],
    truth: &mut Followed<TruthSample>,
    references: &mut [Followed<AxleReferenceMsg>],
    kinematic: &mut Followed<KinematicStatus>,
    torques: &mut [Followed<TorqueCommand>],
    timings: &mut [Followed<LoopTiming>],
    exits: &mut Followed<NodeExit>,
) -> Result<(Option<u16>, u16, u16, u16), cfmmr_telemetry::record::RecordError> {
    fn follow<T: WireMessage + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
        rec: &mut Recorder,
        f: &mut Followed<T>,
    ) -> Result<(), cfmmr_telemetry::record::RecordError> {
        f.channel = Some(rec.add_channel(&f.stats.topic, T::SCHEMA_NAME, T::SCHEMA)?);
        Ok(())
    }
    for f in sensors {
        follow(rec, f)?;
    }
    follow(rec, truth)?;
    for f in references {
        follow(rec, f)?;
    }
    follow(rec, kinematic)?;
    for f in torques {
        follow(rec, f)?;
    }
    for f in timings {
        follow(rec, f)?;
    }
    follow(rec, exits)?;
    let baseline = if with_baseline {
        Some(rec.add_channel(
            &format!("timing/{OS_BASELINE}"),
            LoopTiming::SCHEMA_NAME,
            LoopTiming::SCHEMA,
        )?)
    } else {
        None
    };
    Ok((
        baseline,
        rec.add_json_channel("events", "cfmmr.Event", EVENT_JSONSCHEMA)?,
        rec.add_json_channel(
            "telemetry/histograms",
            "cfmmr.TimingSnapshot",
            SNAPSHOT_JSONSCHEMA,
        )?,
        rec.add_json_channel("summary", "cfmmr.SimulationReport", SUMMARY_JSONSCHEMA)?,
    ))
}

/// The `config` (the resolved TOML) and `run` (versions, id, mode, host) metadata records.
fn write_metadata(
    rec: &mut Recorder,
    args: &NodeArgs,
) -> Result<(), cfmmr_telemetry::record::RecordError> {
    let c = &args.config;
    let meta = |pairs: &[(&str, String)]| {
        pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect()
    };
    let config = toml::to_string(c).unwrap_or_default();
    rec.metadata("config", meta(&[("toml", config)]))?;
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let run = meta(&[
        ("cfmmr", env!("CARGO_PKG_VERSION").to_owned()),
        ("run_id", args.run_id.clone()),
        ("mode", format!("{:?}", args.mode).to_lowercase()),
        ("n_axles", c.robot.n_axles.to_string()),
        ("epoch_ns", args.epoch_ns.to_string()),
        ("steps", args.steps.to_string()),
        ("host", host.trim().to_owned()),
        ("kernel", kernel.trim().to_owned()),
        (
            "cpus",
            std::thread::available_parallelism()
                .map_or(0, |n| n.get())
                .to_string(),
        ),
    ]);
    rec.metadata("run", run)
}

/// The writer thread: every queued record into the file, then the summary and indexes. With
/// `flush`, the open chunk is closed and written out at least that often, so a SIGKILL loses no
/// more than that (the supervisor recovers the file).
fn write_records(
    mut rec: Recorder,
    rx: &crossbeam_channel::Receiver<Rec>,
    path: String,
    flush: Option<Duration>,
) -> RecordingReport {
    let mut messages = 0u64;
    let mut error = None;
    let mut flushed = std::time::Instant::now();
    let mut unflushed = false;
    loop {
        let next = match flush {
            Some(every) => rx.recv_timeout(every.saturating_sub(flushed.elapsed())),
            None => rx
                .recv()
                .map_err(|_| crossbeam_channel::RecvTimeoutError::Disconnected),
        };
        let r = match next {
            Ok(r) => r,
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                if unflushed && let Err(e) = rec.flush() {
                    error.get_or_insert(e.to_string());
                }
                unflushed = false;
                flushed = std::time::Instant::now();
                continue;
            }
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        };
        unflushed = true;
        if let Some(every) = flush
            && flushed.elapsed() >= every
        {
            if let Err(e) = rec.flush() {
                error.get_or_insert(e.to_string());
            }
            flushed = std::time::Instant::now();
        }
        let written = match &r.payload {
            Payload::Json(json) => rec.write_json(r.channel, r.log_time_ns, json),
            p => rec.write(r.channel, r.log_time_ns, r.log_time_ns, p.bytes()),
        };
        match written {
            Ok(()) => messages += 1,
            Err(e) => {
                error.get_or_insert(e.to_string());
            }
        }
    }
    if let Err(e) = rec.finish() {
        error.get_or_insert(e.to_string());
    }
    let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
    RecordingReport {
        path,
        messages,
        bytes,
        error,
    }
}
