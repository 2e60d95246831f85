//! Re-running a recording: `cfmmr replay --verify` feeds the recorded controllers (the kinematic
//! node and every axle) their recorded inputs, step by step, and compares what they compute with
//! what they published; `cfmmr replay --resimulate` re-runs the whole loop from the recorded
//! start with ideal timing and says how far the recorded run ended from it (in `resimulate`).
//!
//! Which inputs a controller used is read off its outputs, so one procedure serves both modes:
//! - a kinematic status of step k was computed from the sensors of step k of every axle (a
//!   real-time kinematic node only steps on sensors of one plant step);
//! - a torque command carries the step of the sensor it used, and the stamp of the older of its
//!   two inputs (`min(sensor, reference)`): a stamp older than the sensor's names the reference's
//!   step; an equal stamp means the reference of the same step.
//!
//! In lockstep this is exactly what ran, and the replay must match bit for bit. In real time a
//! node reads the newest sample at its wake-up; the rule above then still finds the inputs in all
//! but rare cases (two kinematic cycles on one sensor step), and the report gives per-field
//! maximum differences instead of a verdict.
//!
//! The replay runs while the file is read ([`Verifier`]): each recorded output waits until its
//! inputs have been read (or the stream they come on has gone past them), and each input is
//! forgotten once no output can need it, so memory is a few bounded windows ([`super::window`]),
//! not the run.

mod compare;

use super::FileFacts;
use super::window::{Lookup, Stepped, WINDOW, Window};
use cfmmr_runtime::config::{Config, ConfigLoadError};
use cfmmr_runtime::step::{AxleStep, KinematicStep};
use cfmmr_runtime::wire::{AxleReferenceMsg, KinematicStatus, SensorSample, TorqueCommand};
use compare::Comparer;
use serde::Serialize;
use std::collections::VecDeque;

/// A field whose replayed value differed from the recorded one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldDifference {
    /// The topic (`kinematic`, `reference/0`, `torque/1`, ...).
    pub topic: String,
    /// The field, as in the schema (`left_nm`, `err[1]`, ...).
    pub field: String,
    /// Messages in which it differed.
    pub count: u64,
    /// The first plant step at which it differed.
    pub first_step: u64,
    /// The largest absolute difference (integer fields as numbers too).
    pub max_abs_difference: f64,
}

/// The first difference found, in replay order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FirstDifference {
    /// The plant step.
    pub step: u64,
    /// The topic.
    pub topic: String,
    /// The field.
    pub field: String,
    /// What the file holds.
    pub recorded: f64,
    /// What the replayed controller computed.
    pub replayed: f64,
}

/// What `replay --verify` found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyReport {
    /// The file.
    pub file: String,
    /// `lockstep` (judged bit for bit) or `realtime` (differences reported).
    pub mode: String,
    /// Recorded outputs compared with their replay.
    pub compared: u64,
    /// Recorded outputs whose inputs are not in the file (dropped or cut off): not compared.
    pub unverifiable: u64,
    /// Every compared output equals its replay bit for bit.
    pub identical: bool,
    /// The whole run is verified: outputs were compared, the file is whole, and (of a lockstep
    /// run) every output had its inputs and matched. A damaged file, or one where nothing could
    /// be compared, is never verified, however identical the part read.
    pub verified: bool,
    /// The first difference, if any.
    pub first_difference: Option<FirstDifference>,
    /// Every field that differed somewhere, with its largest difference.
    pub fields: Vec<FieldDifference>,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
    /// On a damaged file, how much was compared: `N of M outputs compared` (M from the file's
    /// statistics, when it has them). `None` on a whole file.
    pub partial: Option<String>,
    /// Each stretch of the file that could not be read.
    pub gaps: Vec<cfmmr_telemetry::read::LogGap>,
}

/// The recorded controllers re-run while the file is read.
pub struct Verifier {
    cmp: Comparer,
    sensors: Vec<Window<SensorSample>>,
    kinematic: KinematicChain,
    axles: Vec<AxleChain>,
}

impl Verifier {
    /// The controllers of `config`, before any step.
    pub fn new(config: &Config) -> Result<Self, ConfigLoadError> {
        let n = config.robot.n_axles;
        Ok(Self {
            cmp: Comparer::new(),
            sensors: (0..n).map(|_| Window::default()).collect(),
            kinematic: KinematicChain::new(config)?,
            axles: (0..n)
                .map(|i| AxleChain::new(config, i))
                .collect::<Result<_, _>>()?,
        })
    }

    /// A recorded `sensors/<i>` sample.
    pub fn sensor(&mut self, i: usize, s: &SensorSample) {
        if let Some(w) = self.sensors.get_mut(i) {
            w.push(*s);
            self.advance(false);
        }
    }

    /// A recorded `reference/<i>` message.
    pub fn reference(&mut self, i: usize, r: &AxleReferenceMsg) {
        if i < self.axles.len() {
            self.kinematic.recorded(i, *r, &mut self.cmp);
            self.axles[i].reference(*r);
            self.advance(false);
        }
    }

    /// A recorded `kinematic` status.
    pub fn status(&mut self, s: &KinematicStatus) {
        self.kinematic.output(*s, &mut self.cmp);
        self.advance(false);
    }

    /// A recorded `torque/<i>` command.
    pub fn torque(&mut self, i: usize, t: &TorqueCommand) {
        if let Some(a) = self.axles.get_mut(i) {
            a.output(*t, &mut self.cmp);
            self.advance(false);
        }
    }

    /// Replays what the inputs read allow; at the end of the file (`end`) every output left is
    /// judged with what was read.
    fn advance(&mut self, end: bool) {
        self.kinematic.advance(&self.sensors, end, &mut self.cmp);
        for (a, s) in self.axles.iter_mut().zip(&self.sensors) {
            a.advance(s, end, &mut self.cmp);
        }
        // A sensor sample is kept while the kinematic node or its axle may still need it.
        for (a, s) in self.axles.iter().zip(&mut self.sensors) {
            let needed = [self.kinematic.queue.needs(), a.queue.needs()]
                .into_iter()
                .flatten()
                .min();
            s.forget_before(needed.unwrap_or(u64::MAX));
        }
    }

    /// The verdict, once the file has been read.
    pub fn finish(mut self, facts: &FileFacts) -> VerifyReport {
        self.sensors.iter_mut().for_each(Window::end);
        self.advance(true);
        self.kinematic.finish(&mut self.cmp);
        let cmp = self.cmp;
        let mut fields: Vec<FieldDifference> = cmp.fields.into_values().collect();
        fields.sort_by(|a, b| {
            (a.first_step, &a.topic, &a.field).cmp(&(b.first_step, &b.topic, &b.field))
        });
        let identical = cmp.first.is_none();
        let whole = cmp.compared > 0 && facts.damage.is_none();
        let verified = if facts.mode == "lockstep" {
            whole && identical && cmp.unverifiable == 0
        } else {
            whole
        };
        VerifyReport {
            file: facts.path.clone(),
            mode: facts.mode.clone(),
            compared: cmp.compared,
            unverifiable: cmp.unverifiable,
            identical,
            verified,
            first_difference: cmp.first,
            fields,
            damage: facts.damage.clone(),
            partial: facts
                .damage
                .as_ref()
                .map(|_| partial_outputs(facts, cmp.compared)),
            gaps: facts.gaps.clone(),
        }
    }
}

/// The kinematic node re-run: each recorded status from the sensors of its step of every axle,
/// and the references it sent with it compared with the recorded ones (the j-th status comes
/// with the j-th reference of each axle).
struct KinematicChain {
    step: KinematicStep,
    /// Recorded statuses awaiting their sensors.
    queue: Queue<KinematicStatus>,
    inputs: Vec<SensorSample>,
    outputs: Vec<AxleReferenceMsg>,
    /// Per axle: replayed references awaiting their recorded one, with their step.
    replayed: Vec<VecDeque<(u64, AxleReferenceMsg)>>,
    /// Per axle: recorded references awaiting their replayed one.
    recorded: Vec<VecDeque<AxleReferenceMsg>>,
    topics: Vec<String>,
}

impl KinematicChain {
    fn new(config: &Config) -> Result<Self, ConfigLoadError> {
        let n = config.robot.n_axles;
        Ok(Self {
            step: KinematicStep::new(config)?,
            queue: Queue::default(),
            inputs: vec![SensorSample::default(); n],
            outputs: vec![AxleReferenceMsg::default(); n],
            replayed: vec![VecDeque::new(); n],
            recorded: vec![VecDeque::new(); n],
            topics: (0..n).map(|i| format!("reference/{i}")).collect(),
        })
    }

    fn output(&mut self, s: KinematicStatus, cmp: &mut Comparer) {
        self.queue.push(s, cmp);
    }

    fn recorded(&mut self, i: usize, r: AxleReferenceMsg, cmp: &mut Comparer) {
        if self.queue.stopped && self.replayed[i].is_empty() {
            return;
        }
        self.recorded[i].push_back(r);
        if self.recorded[i].len() > WINDOW {
            // No status came with this axle's last WINDOW references: a file without the
            // kinematic stream, whose references cannot be paired any more.
            self.queue.stop(cmp);
            self.recorded[i].clear();
        }
        self.pair(i, cmp);
    }

    fn advance(&mut self, sensors: &[Window<SensorSample>], end: bool, cmp: &mut Comparer) {
        while let Some(recorded) = self.queue.next() {
            let force = end || self.queue.full();
            let (mut missing, mut waiting) = (false, false);
            for (slot, w) in self.inputs.iter_mut().zip(sensors) {
                match w.lookup(recorded.step, force) {
                    Lookup::Found(s) => *slot = s,
                    Lookup::Missing => missing = true,
                    Lookup::Pending => waiting = true,
                }
            }
            if missing || (waiting && force) {
                return self.queue.stop(cmp);
            }
            if waiting {
                return;
            }
            let status = self.step.step(&self.inputs, &mut self.outputs);
            cmp.compare("kinematic", recorded.step, &recorded, &status);
            for (q, out) in self.replayed.iter_mut().zip(&self.outputs) {
                q.push_back((recorded.step, *out));
            }
            self.queue.done(recorded.step);
            (0..self.replayed.len()).for_each(|i| self.pair(i, cmp));
        }
    }

    fn pair(&mut self, i: usize, cmp: &mut Comparer) {
        while !self.replayed[i].is_empty() && !self.recorded[i].is_empty() {
            if let (Some((k, out)), Some(r)) =
                (self.replayed[i].pop_front(), self.recorded[i].pop_front())
            {
                cmp.compare(&self.topics[i], k, &r, &out);
            }
        }
    }

    /// A replayed reference whose recorded one is not in the file is unverifiable.
    fn finish(&mut self, cmp: &mut Comparer) {
        cmp.unverifiable += self.replayed.iter().map(|q| q.len() as u64).sum::<u64>();
    }
}

/// Axle controller `i` re-run: each recorded torque from its sensor and the reference its stamp
/// names.
struct AxleChain {
    step: AxleStep,
    topic: String,
    /// Recorded torques awaiting their inputs.
    queue: Queue<TorqueCommand>,
    /// Recorded references in the order read, from the applied one on; `base` is the index
    /// (in the stream) of the first.
    refs: VecDeque<AxleReferenceMsg>,
    base: u64,
    /// The index of the first reference past the last torque's step.
    next_ref: u64,
    /// The index of the reference the controller holds.
    applied: Option<u64>,
}

impl AxleChain {
    fn new(config: &Config, i: usize) -> Result<Self, ConfigLoadError> {
        Ok(Self {
            step: AxleStep::new(config, i)?,
            topic: format!("torque/{i}"),
            queue: Queue::default(),
            refs: VecDeque::new(),
            base: 0,
            next_ref: 0,
            applied: None,
        })
    }

    fn output(&mut self, t: TorqueCommand, cmp: &mut Comparer) {
        self.queue.push(t, cmp);
    }

    fn reference(&mut self, r: AxleReferenceMsg) {
        if self.queue.stopped {
            return;
        }
        self.refs.push_back(r);
        if self.refs.len() > WINDOW {
            // No torque named these for WINDOW references (a file without this axle's torques).
            self.refs.pop_front();
            self.base += 1;
            self.next_ref = self.next_ref.max(self.base);
        }
    }

    fn advance(&mut self, sensors: &Window<SensorSample>, end: bool, cmp: &mut Comparer) {
        while let Some(recorded) = self.queue.next() {
            let force = end || self.queue.full();
            let sensor = match sensors.lookup(recorded.step, force) {
                Lookup::Found(s) => s,
                Lookup::Pending if !force => return,
                Lookup::Missing | Lookup::Pending => return self.stop(cmp),
            };
            // The references up to this torque's step, newest last: all read once one past it
            // has been.
            let at = |i: u64| self.refs.get((i - self.base) as usize);
            while at(self.next_ref).is_some_and(|r| r.step <= recorded.step) {
                self.next_ref += 1;
            }
            if at(self.next_ref).is_none() && !force {
                return;
            }
            let wanted = (self.base..self.next_ref).rev().find(|&i| {
                at(i).is_some_and(|r| match recorded.stamp_ns < sensor.stamp_ns {
                    true => r.stamp_ns == recorded.stamp_ns,
                    false => r.step == recorded.step,
                })
            });
            let Some(r) = wanted else {
                return self.stop(cmp);
            };
            if self.applied != Some(r)
                && let Some(reference) = at(r)
            {
                self.step.on_reference(reference);
                self.applied = Some(r);
            }
            let replayed = self.step.step(&sensor, recorded.acted_ns);
            cmp.compare(&self.topic, recorded.step, &recorded, &replayed);
            self.queue.done(recorded.step);
            // References before the applied one are never named again.
            while self.base < r {
                self.refs.pop_front();
                self.base += 1;
            }
        }
    }

    fn stop(&mut self, cmp: &mut Comparer) {
        self.queue.stop(cmp);
        self.refs.clear();
    }
}

/// A controller's recorded outputs awaiting their inputs, in the order read.
struct Queue<T> {
    pending: VecDeque<T>,
    /// The step of the last one replayed.
    last: Option<u64>,
    /// An input was missing: the controller's state cannot be followed further.
    stopped: bool,
}

impl<T> Default for Queue<T> {
    fn default() -> Self {
        Self {
            pending: VecDeque::new(),
            last: None,
            stopped: false,
        }
    }
}

impl<T: Stepped> Queue<T> {
    /// One more recorded output (unverifiable once the controller cannot be followed).
    fn push(&mut self, v: T, cmp: &mut Comparer) {
        match self.stopped {
            true => cmp.unverifiable += 1,
            false => self.pending.push_back(v),
        }
    }

    /// The oldest output awaiting its inputs.
    fn next(&self) -> Option<T> {
        self.pending.front().copied()
    }

    /// More outputs wait than a window holds: the oldest is judged with what has been read.
    fn full(&self) -> bool {
        self.pending.len() > WINDOW
    }

    /// The oldest output, of `step`, has been replayed.
    fn done(&mut self, step: u64) {
        self.pending.pop_front();
        self.last = Some(step);
    }

    /// The first step whose inputs may still be needed (`None` once stopped).
    fn needs(&self) -> Option<u64> {
        (!self.stopped).then(|| self.next().map_or(self.last.unwrap_or(0), |v| v.at()))
    }

    /// Without its inputs the controller's state cannot be followed past this point: what is
    /// left is unverifiable.
    fn stop(&mut self, cmp: &mut Comparer) {
        cmp.unverifiable += self.pending.len() as u64;
        self.pending.clear();
        self.stopped = true;
    }
}

/// `N of M outputs compared`, M the outputs the file's statistics say it recorded (those of the
/// kinematic node, its references and the torques).
fn partial_outputs(facts: &FileFacts, compared: u64) -> String {
    let recorded: u64 = facts
        .recorded_counts
        .iter()
        .filter(|(t, _)| {
            *t == "kinematic" || t.starts_with("reference/") || t.starts_with("torque/")
        })
        .map(|(_, n)| n)
        .sum();
    if recorded == 0 {
        format!("{compared} of an unknown number of outputs compared (the file has no statistics)")
    } else {
        format!("{compared} of {recorded} outputs compared")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::fixture::lockstep;

    fn facts() -> FileFacts {
        FileFacts {
            mode: "lockstep".into(),
            ..FileFacts::default()
        }
    }

    /// The messages of `steps` lockstep steps of the scout, by stream.
    #[derive(Default)]
    struct Streams {
        sensors: Vec<(usize, SensorSample)>,
        references: Vec<(usize, AxleReferenceMsg)>,
        statuses: Vec<KinematicStatus>,
        torques: Vec<(usize, TorqueCommand)>,
    }

    fn streams(c: &Config, steps: u64) -> Streams {
        let mut out = Streams::default();
        lockstep(c, steps, |s| {
            out.sensors.extend(s.sensors.iter().copied().enumerate());
            out.references
                .extend(s.references.iter().copied().enumerate());
            out.statuses.push(s.status);
            out.torques.extend(s.torques.iter().copied().enumerate());
        });
        out
    }

    #[test]
    fn outputs_read_before_their_inputs_wait_for_them() {
        let c = Config::default();
        let s = streams(&c, 300);
        let mut v = Verifier::new(&c).unwrap();
        // Stream by stream, the outputs first: every output waits in its window.
        s.torques.iter().for_each(|(i, t)| v.torque(*i, t));
        s.statuses.iter().for_each(|t| v.status(t));
        s.references.iter().for_each(|(i, r)| v.reference(*i, r));
        s.sensors.iter().for_each(|(i, x)| v.sensor(*i, x));
        let r = v.finish(&facts());
        assert!(r.verified && r.compared == 300 * 5, "{r:?}");
    }

    #[test]
    fn a_long_run_is_verified_in_bounded_windows() {
        let c = Config::default();
        let mut v = Verifier::new(&c).unwrap();
        let mut most = 0;
        lockstep(&c, 50_000, |s| {
            s.sensors
                .iter()
                .enumerate()
                .for_each(|(i, x)| v.sensor(i, x));
            v.status(&s.status);
            s.references
                .iter()
                .enumerate()
                .for_each(|(i, r)| v.reference(i, r));
            s.torques
                .iter()
                .enumerate()
                .for_each(|(i, t)| v.torque(i, t));
            let held = v.sensors.iter().map(Window::len).sum::<usize>()
                + v.kinematic.queue.pending.len()
                + v.axles
                    .iter()
                    .map(|a| a.refs.len() + a.queue.pending.len())
                    .sum::<usize>();
            most = most.max(held);
        });
        let r = v.finish(&facts());
        assert!(r.verified && r.compared == 50_000 * 5, "{r:?}");
        assert!(most <= 16, "held at most {most} samples");
    }

    #[test]
    fn the_earliest_difference_is_first_whatever_the_order_read() {
        let c = Config::default();
        let mut s = streams(&c, 400);
        // Axle 2's torque of step 350 and axle 1's of step 300 changed.
        for (i, t) in s.torques.iter_mut() {
            if (*i, t.step) == (1, 350) || (*i, t.step) == (0, 300) {
                t.left_nm += 0.25;
            }
        }
        let mut v = Verifier::new(&c).unwrap();
        s.torques.iter().for_each(|(i, t)| v.torque(*i, t));
        s.statuses.iter().for_each(|t| v.status(t));
        s.references.iter().for_each(|(i, r)| v.reference(*i, r));
        // Axle 2's sensors first: its torques are replayed (and its difference found) before
        // axle 1's.
        s.sensors.sort_by_key(|(i, _)| std::cmp::Reverse(*i));
        s.sensors.iter().for_each(|(i, x)| v.sensor(*i, x));
        let r = v.finish(&facts());
        let first = r
            .first_difference
            .as_ref()
            .map(|f| (f.step, f.topic.as_str()));
        assert_eq!(first, Some((300, "torque/0")), "{r:?}");
        assert!(!r.verified && !r.identical);
    }
}
