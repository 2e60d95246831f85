//! The parts every control-node driver shares: the fixed-rate schedule on absolute deadlines,
//! the loop's timing counters (published each cycle on `timing/<node>`), the real-time request,
//! the lockstep wait for the sample of a step, and when a real-time controller's run is over.

use super::report::LoopStats;
use super::{DriveMode, NodeRunError, RunArgs};
use crate::config::{Config, OverrunPolicy};
use crate::ipc::{Payload, Pub, Sub, WaitError};
use crate::rt::{self, RtRequest};
use crate::step::guard::{Checked, Guard, Rejections};
use crate::wire::{LoopTiming, NodeKind, Topic};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Counts a loop's timing and publishes it each cycle.
pub(super) struct Timer {
    pub(super) stats: LoopStats,
    sum_latency: f64,
    sum_exec: f64,
    timing: Pub<LoopTiming>,
    /// The plant's period (s): a step's simulated time.
    plant_dt_s: f64,
}

impl Timer {
    pub(super) fn record(&mut self, step: u64, woke_ns: u64, latency_ns: i64, exec_ns: u64) {
        let s = &mut self.stats;
        s.loops += 1;
        s.max_wake_latency_ns = s.max_wake_latency_ns.max(latency_ns);
        s.max_exec_ns = s.max_exec_ns.max(exec_ns);
        s.last_step = step;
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
            stale_inputs: s.stale_reference_cycles,
            sim_time_s: step as f64 * self.plant_dt_s,
        });
    }

    pub(super) fn finish(mut self, extra_send_failures: u64) -> LoopStats {
        let n = self.stats.loops.max(1) as f64;
        self.stats.mean_wake_latency_ns = self.sum_latency / n;
        self.stats.mean_exec_ns = self.sum_exec / n;
        self.stats.send_failures = self.timing.send_failures() + extra_send_failures;
        self.stats
    }
}

/// A fixed-rate schedule on absolute deadlines.
pub(super) struct Schedule {
    next_ns: u64,
    period_ns: u64,
    policy: OverrunPolicy,
}

impl Schedule {
    /// A node's schedule: every `every` plant periods, starting `phase` of a plant period after
    /// the common epoch.
    pub(super) fn new(args: &RunArgs, phase: f64, every: u64) -> Self {
        let c = &args.config;
        let plant_period_ns = args.plant_period_ns();
        Self {
            next_ns: args.epoch_ns + (phase * plant_period_ns as f64) as u64,
            period_ns: plant_period_ns * every,
            policy: c.realtime.overrun,
        }
    }

    /// Real time: sleeps to the next deadline; lockstep: the time now, no latency.
    /// Returns (woke_ns, latency_ns).
    pub(super) fn tick(&self, mode: DriveMode) -> (u64, i64) {
        if mode == DriveMode::Lockstep {
            return (rt::now_ns(), 0);
        }
        rt::sleep_until_ns(self.next_ns);
        let woke = rt::now_ns();
        (woke, woke as i64 - self.next_ns as i64)
    }

    /// Advances to the next deadline after a cycle that ended at `end_ns`; counts overruns.
    pub(super) fn advance(&mut self, end_ns: u64, stats: &mut LoopStats) {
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

/// Lockstep: a controller has sent its outputs, and the node waiting on them may share its CPU;
/// let that one run before the controller's timing sample, which nobody in the chain waits on.
pub(super) fn let_consumer_run(mode: DriveMode) {
    if mode == DriveMode::Lockstep {
        std::thread::yield_now();
    }
}

pub(super) fn rt_request(config: &Config, kind: NodeKind, mode: DriveMode) -> RtRequest {
    let rt = &config.realtime;
    let slot = match kind {
        NodeKind::Plant => 0,
        NodeKind::Kinematic => 1,
        NodeKind::Axle(i) => 2 + i,
        NodeKind::Telemetry | NodeKind::Live => return RtRequest::default(),
    };
    RtRequest {
        // Lockstep waits poll; at FIFO priority they would starve the node that works. Its nodes
        // are pinned all the same: with `cpus = [0, 1]` the plant and the kinematic node, whose
        // hand-overs make the chain, work on different CPUs from the first step.
        priority: match mode {
            DriveMode::Realtime => rt.priority,
            DriveMode::Lockstep => 0,
        },
        cpu: (!rt.cpus.is_empty()).then(|| rt.cpus[slot % rt.cpus.len()] as usize),
        mlockall: rt.mlockall,
    }
}

/// How long a real-time controller waits on a plant that sends no new step before it gives up.
const PLANT_SILENCE_NS: u64 = 5_000_000_000;

/// Why a real-time controller's run is over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ControllerEnd {
    /// It has seen the plant's last step: its run is complete.
    LastStep,
    /// The plant has sent no new step for [`PLANT_SILENCE_NS`]: it gives up (an incomplete run).
    PlantSilent,
}

/// When a real-time controller's run is over: it has seen the plant's last step (a guarded
/// input, so never one the plant cannot have reached), or the plant has sent no new step for
/// 5 s. One started by `launch` is stopped by it about then anyway; a remote one (on another
/// host, over a bridge) has no supervisor to stop it. A plant that runs late (skipped cycles on
/// a loaded machine) is waited for as long as its steps keep coming. A lockstep controller ends
/// with its steps.
#[derive(Debug)]
pub(super) struct RunEnd {
    realtime: bool,
    steps: u64,
    newest_step: u64,
    newest_at_ns: u64,
}

impl RunEnd {
    pub(super) fn new(run: &RunArgs) -> Self {
        Self {
            realtime: run.mode == DriveMode::Realtime,
            steps: run.steps,
            newest_step: 0,
            newest_at_ns: run.epoch_ns,
        }
    }

    /// The end, if this cycle (woken at `woke_ns`, on plant step `plant_step`) is past it.
    pub(super) fn check(&mut self, plant_step: u64, woke_ns: u64) -> Option<ControllerEnd> {
        if !self.realtime {
            return None;
        }
        if plant_step + 1 >= self.steps {
            return Some(ControllerEnd::LastStep);
        }
        if plant_step > self.newest_step {
            self.newest_step = plant_step;
            self.newest_at_ns = woke_ns;
        }
        (woke_ns.saturating_sub(self.newest_at_ns) >= PLANT_SILENCE_NS)
            .then_some(ControllerEnd::PlantSilent)
    }
}

pub(super) fn every(config: &Config, hz: u32) -> u64 {
    u64::from(config.rates.plant_hz / hz)
}

pub(super) fn timeout(config: &Config) -> Duration {
    Duration::from_secs_f64(config.realtime.lockstep_timeout_s)
}

/// What a lockstep wait needs besides the port: the stop flag, the timeout and the node's name.
pub(super) struct Lockstep<'a> {
    pub(super) stop: &'a AtomicBool,
    pub(super) config: &'a Config,
    pub(super) node: &'a str,
}

/// The lockstep wait for the sample of `step`: `Ok(None)` when a stop was requested, an error
/// naming `topic` and its publisher when the peer stayed silent for `realtime.lockstep_timeout_s`. A sample that
/// fails its guard (non-finite, wrong axle, a step before the last one taken or after `step`) is
/// counted in `rejected` and skipped. A sound sample of an earlier step is skipped silently: a
/// node slower than the plant finds the steps it does not run in its buffer.
pub(super) fn await_step<T: Checked + Payload>(
    sub: &mut Sub<T>,
    step: u64,
    ls: &Lockstep<'_>,
    guard: &mut Guard,
    rejected: &mut Rejections,
    idle: impl FnMut(),
    topic: Topic,
) -> Result<Option<T>, NodeRunError> {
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
        Err(WaitError::TimedOut) => Err(NodeRunError::PeerSilent {
            node: ls.node.into(),
            what: topic.name(),
            peer: super::publisher_name(topic),
            step,
            timeout_s: ls.config.realtime.lockstep_timeout_s,
        }),
    }
}

/// What every control node sets up before its loop.
pub(super) struct Started {
    /// Set by SIGINT or SIGTERM.
    pub(super) stop: std::sync::Arc<AtomicBool>,
    /// What the OS granted of the real-time request.
    pub(super) rt: rt::RtGranted,
    /// The node's iceoryx2 node.
    pub(super) ports: crate::ipc::Ports,
    /// The loop's counters, published on `timing/<node>`.
    pub(super) timer: Timer,
    /// Who may publish each input (from the run's roster).
    pub(super) origins: super::roster::Origins,
}

/// Installs the stop flag, applies the real-time request (a refusal is a warning), and opens the
/// node's ports and its `timing/<node>` publisher.
pub(super) fn start(run: &RunArgs, kind: NodeKind) -> Result<Started, NodeRunError> {
    let stop = rt::stop_on_signals().map_err(NodeRunError::Signals)?;
    let granted = rt::apply(&rt_request(&run.config, kind, run.mode));
    let ports = run.ports(kind)?;
    let origins = super::roster::Origins::of(run)?;
    let topic = crate::wire::Topic::Timing(crate::wire::TimingSource::Node(kind));
    let timer = Timer {
        stats: LoopStats::default(),
        sum_latency: 0.0,
        sum_exec: 0.0,
        timing: ports.publisher(&topic.name())?,
        plant_dt_s: 1.0 / f64::from(run.config.rates.plant_hz),
    };
    Ok(Started {
        stop,
        rt: granted,
        ports,
        timer,
        origins,
    })
}

/// A latest-value subscriber on `topic` that takes samples of its legitimate publisher alone.
pub(super) fn input<T: Payload>(
    ports: &crate::ipc::Ports,
    origins: &super::roster::Origins,
    topic: Topic,
) -> Result<Sub<T>, crate::ipc::PortCreateError> {
    let mut sub = ports.subscriber(&topic.name())?;
    sub.restrict_to(origins.of_topic(topic));
    Ok(sub)
}

/// The report of a node that ran, with its process's CPU time.
pub(super) fn report<D>(
    kind: NodeKind,
    mut stats: LoopStats,
    rt: rt::RtGranted,
    completed: bool,
    detail: D,
) -> super::report::NodeReport<D> {
    stats.cpu_s = rt::process_cpu_s();
    super::report::NodeReport {
        node: kind.name(),
        stats,
        rt,
        completed,
        detail,
    }
}
