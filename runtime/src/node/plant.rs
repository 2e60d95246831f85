//! The plant's process: it publishes every axle's sensor samples and the ground truth at each
//! step, takes the kinematic status and the torques (the newest of each in real time; those of
//! step k in lockstep), integrates, and at its end hands the run summary to telemetry.

use super::report::{PlantDetail, PlantReport};
use super::roster::Origins;
use super::schedule::{
    Lockstep, Schedule, Started, await_step, every, input, report, start, timeout,
};
use super::{DriveMode, NodeRunError, RunArgs};
use crate::config::Config;
use crate::ipc::{Ports, Pub, Sub, WaitError};
use crate::rt;
use crate::step::guard::{Guard, Rejections};
use crate::step::{PlantStep, SimulationReport};
use crate::wire::{
    KinematicStatus, LoopTiming, NodeKind, SensorSample, TextBlob, Topic, TorqueCommand,
    TruthSample,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How many plant steps a lockstep plant may run ahead of telemetry (well inside the queue
/// subscribers' depth, `ipc::QUEUE_DEPTH`).
const TELEMETRY_LAG: u64 = 256;

/// The plant's ports and the guards of its inputs.
struct PlantPorts {
    sensors: Vec<Pub<SensorSample>>,
    truth: Pub<TruthSample>,
    kinematic: Sub<KinematicStatus>,
    torques: Vec<Sub<TorqueCommand>>,
    kinematic_guard: Guard,
    torque_guards: Vec<Guard>,
    /// Lockstep with telemetry: its progress (`telemetry/ready`), and the newest step it took.
    progress: Option<(Sub<LoopTiming>, u64)>,
    /// With telemetry: the summary's publisher and telemetry's acknowledgement.
    summary: Option<(Pub<TextBlob>, Sub<LoopTiming>)>,
}

impl PlantPorts {
    fn open(
        ports: &Ports,
        origins: &Origins,
        run: &RunArgs,
        with_telemetry: bool,
    ) -> Result<Self, NodeRunError> {
        let n = run.config.robot.n_axles;
        let lockstep = run.mode == DriveMode::Lockstep;
        Ok(Self {
            sensors: (0..n)
                .map(|i| ports.publisher(&Topic::Sensors(i).name()))
                .collect::<Result<_, _>>()?,
            truth: ports.publisher(&Topic::Truth.name())?,
            kinematic: input(ports, origins, Topic::Kinematic)?,
            torques: (0..n)
                .map(|i| input(ports, origins, Topic::Torque(i)))
                .collect::<Result<_, _>>()?,
            kinematic_guard: Guard::new(),
            torque_guards: (0..n).map(Guard::for_axle).collect(),
            progress: match with_telemetry && lockstep {
                true => Some((input(ports, origins, Topic::TelemetryReady)?, 0)),
                false => None,
            },
            summary: match with_telemetry {
                true => Some((
                    ports.publisher(&Topic::Summary.name())?,
                    input(ports, origins, Topic::SummaryAck)?,
                )),
                false => None,
            },
        })
    }

    /// Real time: the newest kinematic status and torques, computed from earlier samples
    /// (latest-value); the watchdog judges their age. None can descend from a step past `k`.
    fn take_newest(&mut self, plant: &mut PlantStep, k: u64, rejected: &mut Rejections) {
        let guard = &mut self.kinematic_guard;
        if let Some(s) = self.kinematic.newest(|s| guard.accept(s, k, rejected)) {
            plant.on_kinematic(&s);
        }
        for (sub, guard) in self.torques.iter_mut().zip(&mut self.torque_guards) {
            if let Some(t) = sub.newest(|t| guard.accept(t, k, rejected)) {
                plant.on_torque(&t);
            }
        }
    }

    /// Lockstep: the kinematic status and the torques of step `k`, when they run at `k`;
    /// `Ok(false)` when a stop was requested.
    fn await_inputs(
        &mut self,
        plant: &mut PlantStep,
        k: u64,
        ls: &Lockstep<'_>,
        rejected: &mut Rejections,
    ) -> Result<bool, NodeRunError> {
        let c = ls.config;
        let (sensors, truth) = (&self.sensors, &self.truth);
        if k.is_multiple_of(every(c, c.rates.kinematic_hz)) {
            let refresh = || {
                sensors.iter().for_each(Pub::refresh);
                truth.refresh();
            };
            let guard = &mut self.kinematic_guard;
            let topic = Topic::Kinematic;
            match await_step(&mut self.kinematic, k, ls, guard, rejected, refresh, topic)? {
                Some(s) => plant.on_kinematic(&s),
                None => return Ok(false),
            }
        }
        if k.is_multiple_of(every(c, c.rates.axle_hz)) {
            for (i, (sub, guard)) in self
                .torques
                .iter_mut()
                .zip(&mut self.torque_guards)
                .enumerate()
            {
                let refresh = || sensors.iter().for_each(Pub::refresh);
                let topic = Topic::Torque(i);
                match await_step(sub, k, ls, guard, rejected, refresh, topic)? {
                    Some(t) => plant.on_torque(&t),
                    None => return Ok(false),
                }
            }
        }
        Ok(true)
    }

    /// Lockstep runs faster than real time: keep within [`TELEMETRY_LAG`] steps of telemetry, so
    /// its queues never overflow and the recording is complete. `Ok(false)` when a stop was
    /// requested.
    fn keep_up_with_telemetry(
        &mut self,
        k: u64,
        stop: &AtomicBool,
        c: &Config,
    ) -> Result<bool, NodeRunError> {
        let sensors = &self.sensors;
        let Some((sub, taken)) = self.progress.as_mut() else {
            return Ok(true);
        };
        if let Some(p) = sub.latest() {
            *taken = (*taken).max(p.step);
        }
        if k <= *taken + TELEMETRY_LAG {
            return Ok(true);
        }
        let refresh = || sensors.iter().for_each(Pub::refresh);
        match sub.wait_for_step(|p| p.step + TELEMETRY_LAG >= k, stop, timeout(c), refresh) {
            Ok(p) => {
                *taken = p.step;
                Ok(true)
            }
            Err(WaitError::Stopped) => Ok(false),
            Err(WaitError::TimedOut) => Err(silent(Topic::TelemetryReady, k, c)),
        }
    }

    /// Telemetry records the summary with the run (`cfmmr report` reads it back). A sample lives
    /// in its publisher's memory: wait (1 s at most, even when stopping) until telemetry says it
    /// has it, before this process and its memory go.
    fn hand_over(&mut self, summary: &SimulationReport) {
        let Some((summary_pub, ack)) = self.summary.as_mut() else {
            return;
        };
        let json = serde_json::to_string(summary).unwrap_or_default();
        summary_pub.refresh();
        summary_pub.send(&TextBlob::new(rt::now_ns(), &json));
        let never = AtomicBool::new(false);
        let refresh = || summary_pub.refresh();
        let _ = ack.wait_for_step(|a| a.cycle >= 1, &never, Duration::from_secs(1), refresh);
    }

    /// Input samples refused so far because they came from another publisher than the topic's.
    fn refused_origin(&self) -> u64 {
        self.kinematic.refused_origin() + self.torques.iter().map(Sub::refused_origin).sum::<u64>()
    }

    fn send_failures(&self) -> u64 {
        self.sensors.iter().map(Pub::send_failures).sum::<u64>() + self.truth.send_failures()
    }
}

fn silent(topic: Topic, step: u64, c: &Config) -> NodeRunError {
    NodeRunError::PeerSilent {
        node: "plant".into(),
        what: topic.name(),
        peer: super::publisher_name(topic),
        step,
        timeout_s: c.realtime.lockstep_timeout_s,
    }
}

/// Waits for telemetry's `telemetry/ready` before step 0, so that nothing of the run's first
/// steps is missed; `Ok(false)` when a stop was requested.
fn wait_for_telemetry(
    ports: &Ports,
    origins: &Origins,
    io: &PlantPorts,
    stop: &AtomicBool,
    c: &Config,
) -> Result<bool, NodeRunError> {
    let mut ready = input::<LoopTiming>(ports, origins, Topic::TelemetryReady)?;
    let refresh = || io.sensors.iter().for_each(Pub::refresh);
    match ready.wait_for_step(|_| true, stop, timeout(c), refresh) {
        Ok(_) => Ok(true),
        Err(WaitError::Stopped) => Ok(false),
        Err(WaitError::TimedOut) => Err(silent(Topic::TelemetryReady, 0, c)),
    }
}

/// Runs the plant process to its end. With `with_telemetry`, a telemetry process runs: the plant
/// waits for it before step 0 (and, in lockstep, keeps within reach of it), and hands it the
/// summary at the end.
pub fn run_plant(run: &RunArgs, with_telemetry: bool) -> Result<PlantReport, NodeRunError> {
    let Started {
        stop,
        rt: granted,
        ports,
        mut timer,
        origins,
    } = start(run, NodeKind::Plant)?;
    let c = &run.config;
    let mut plant = PlantStep::new(c, c.start_pose())?;
    let mut io = PlantPorts::open(&ports, &origins, run, with_telemetry)?;
    let summary = |plant: &PlantStep| PlantDetail {
        summary: SimulationReport::from_plant(plant, c.scenario.case),
    };
    if with_telemetry && !wait_for_telemetry(&ports, &origins, &io, &stop, c)? {
        let detail = summary(&plant);
        return Ok(report(
            NodeKind::Plant,
            timer.finish(0),
            granted,
            false,
            detail,
        ));
    }
    let mut sensors = vec![SensorSample::default(); c.robot.n_axles];
    let ls = Lockstep {
        stop: &stop,
        config: c,
        node: "plant",
    };
    let mut schedule = Schedule::new(run, 0.0, 1);
    let mut completed = true;
    // Lockstep: the timing of the step before, sent once this step's samples are out (the
    // chain waits on those, not on it).
    let mut pending: Option<(u64, u64, i64, u64)> = None;
    for k in 0..run.steps {
        if stop.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let (woke, latency) = schedule.tick(run.mode);
        if run.mode == DriveMode::Realtime {
            io.take_newest(&mut plant, k, &mut timer.stats.rejected);
        }
        plant.sensors(woke, &mut sensors);
        for (p, s) in io.sensors.iter_mut().zip(&sensors) {
            p.send(s);
        }
        io.truth.send(&plant.truth(woke));
        if let Some((step, woke, latency, exec)) = pending.take() {
            timer.record(step, woke, latency, exec);
        }
        // Within reach of telemetry, this step's samples included.
        if !io.keep_up_with_telemetry(k, &stop, c)? {
            completed = false;
            break;
        }
        if run.mode == DriveMode::Lockstep
            && !io.await_inputs(&mut plant, k, &ls, &mut timer.stats.rejected)?
        {
            completed = false;
            break;
        }
        plant.advance();
        timer.stats.rejected.unknown_publisher = io.refused_origin();
        let end = rt::now_ns();
        let timing = (k, woke, latency, end.saturating_sub(woke));
        match run.mode {
            DriveMode::Lockstep => pending = Some(timing),
            DriveMode::Realtime => {
                timer.record(timing.0, timing.1, timing.2, timing.3);
                schedule.advance(end, &mut timer.stats);
            }
        }
    }
    if let Some((step, woke, latency, exec)) = pending {
        timer.record(step, woke, latency, exec);
    }
    let stats = timer.finish(io.send_failures());
    let detail = summary(&plant);
    io.hand_over(&detail.summary);
    Ok(report(NodeKind::Plant, stats, granted, completed, detail))
}
