//! Reading a run back from its recording, in one pass over the file: the resolved config, the
//! per-node timing rebuilt from the recorded `timing/*`, `truth` and `torque/*` messages (the same
//! [`RunTiming`] that telemetry fed live), the events, the final histogram snapshot, the summary,
//! and, when asked for, the control streams that `replay --verify`, `--resimulate` and `report`
//! re-run and draw ([`RecordedRun`]). Every message is dispatched by its topic in the table.
//!
//! A damaged file (telemetry killed, disk full, a bad chunk) is read up to the damage and says so;
//! a file that is not MCAP, or an MCAP file without cfmmr's topics, is an error naming it.
//!
//! The log tools over it: [`check`] (`cfmmr check`), [`verify`] and [`resimulate`] (`replay
//! --verify`, `--resimulate`), [`republish`] (`cfmmr replay`), [`report`] (`cfmmr report`).

pub mod check;
pub mod report;
pub mod republish;
pub mod resimulate;
pub mod verify;

#[cfg(test)]
mod corruption;

use crate::observe::{Event, RunTiming, TimingSnapshot};
use cfmmr_runtime::config::{Config, ConfigLoadError};
use cfmmr_runtime::node::report::{NodeTiming, TopicStats};
use cfmmr_runtime::step::SimulationReport;
use cfmmr_runtime::supervise::RunOutcome;
use cfmmr_runtime::wire::{
    AxleReferenceMsg, KinematicStatus, LoopTiming, MAX_AXLES, OS_BASELINE, SensorSample, Topic,
    TorqueCommand, TruthSample, WireMessage,
};
use cfmmr_telemetry::read::{LogError, LogMessage, LogScan, read_log_with_progress};
use cfmmr_telemetry::timing::Percentiles;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use thiserror::Error;

/// A recording could not be used.
#[derive(Debug, Error)]
pub enum RunLogError {
    /// The file could not be read as MCAP.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The file is MCAP but not a cfmmr recording.
    #[error("{path} is not a cfmmr recording: {reason}")]
    Foreign {
        /// The path.
        path: String,
        /// Why.
        reason: String,
    },
}

/// The recorded control streams of a run, each in recorded order.
#[derive(Debug, Clone, Default)]
pub struct RecordedRun {
    /// The file.
    pub path: String,
    /// The resolved config of the run.
    pub config: Config,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// `sensors/<i>`, per axle.
    pub sensors: Vec<Vec<SensorSample>>,
    /// `reference/<i>`, per axle.
    pub references: Vec<Vec<AxleReferenceMsg>>,
    /// `kinematic`.
    pub kinematic: Vec<KinematicStatus>,
    /// `torque/<i>`, per axle.
    pub torques: Vec<Vec<TorqueCommand>>,
    /// `truth`.
    pub truth: Vec<TruthSample>,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
    /// Each stretch the pass could not read.
    pub gaps: Vec<cfmmr_telemetry::read::LogGap>,
    /// Messages per topic as the file's statistics record them (empty without statistics).
    pub recorded_counts: std::collections::BTreeMap<String, u64>,
    /// Messages on cfmmr topics that did not decode.
    pub undecodable: u64,
}

/// A run, read back from its recording.
#[derive(Clone)]
pub struct RunLog {
    /// The file.
    pub path: String,
    /// What the pass over the file found (channels, metadata, damage).
    pub scan: LogScan,
    /// The resolved config of the run (`config` metadata), if it parses.
    pub config: Option<Config>,
    /// Timing rebuilt from the recorded messages.
    pub timing: RunTiming,
    /// The recorded events, in order.
    pub events: Vec<Event>,
    /// The last histogram snapshot, if the run ended cleanly (`final`).
    pub final_snapshot: Option<TimingSnapshot>,
    /// Histogram snapshots in the file.
    pub snapshots: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Messages on cfmmr topics whose payload did not decode (wrong size or header).
    pub undecodable: u64,
    /// The plant's summary of the run (topic `summary`), if it was recorded.
    pub summary: Option<SimulationReport>,
    /// The supervisor's verdict on the run (topic `supervisor/outcome`), if it was recorded.
    pub outcome: Option<RunOutcome>,
    /// The control streams, when they were asked for ([`Streams::Control`]).
    streams: Option<Box<ControlStreams>>,
}

impl std::fmt::Debug for RunLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunLog")
            .field("path", &self.path)
            .field("messages", &self.scan.messages)
            .field("damage", &self.scan.damage)
            .finish()
    }
}

/// What a pass keeps of the control topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Streams {
    /// Nothing but their counts (`check`, `jitter FILE`).
    Counts,
    /// Every sample (`replay --verify`, `--resimulate`, `report`).
    Control,
}

/// The control streams gathered during the pass, by axle slot (up to [`MAX_AXLES`]).
#[derive(Debug, Clone, Default)]
struct ControlStreams {
    sensors: Vec<Vec<SensorSample>>,
    references: Vec<Vec<AxleReferenceMsg>>,
    kinematic: Vec<KinematicStatus>,
    torques: Vec<Vec<TorqueCommand>>,
    truth: Vec<TruthSample>,
}

impl ControlStreams {
    fn new() -> Self {
        Self {
            sensors: vec![Vec::new(); MAX_AXLES],
            references: vec![Vec::new(); MAX_AXLES],
            torques: vec![Vec::new(); MAX_AXLES],
            ..Self::default()
        }
    }
}

/// Decodes a cfmmr message of the schema `T` (`None` for another schema or a bad payload).
fn decode<T: WireMessage>(m: &LogMessage<'_>) -> Option<T> {
    (m.channel.schema_name == T::SCHEMA_NAME)
        .then(|| T::from_cdr(m.data))
        .flatten()
}

/// A value of a recording's `run` metadata (`mode`, `run_id`, `n_axles`, ...).
pub fn run_metadata<'a>(scan: &'a LogScan, key: &str) -> Option<&'a str> {
    scan.metadata
        .get("run")
        .and_then(|m| m.get(key))
        .map(String::as_str)
}

/// The resolved config a recording holds (`config` metadata): `None` when it has none.
pub fn recorded_config(scan: &LogScan) -> Option<Result<Config, ConfigLoadError>> {
    let toml = scan.metadata.get("config")?.get("toml")?;
    Some(Config::from_toml_str(toml, "the recorded config", &[]))
}

/// Keeps `v` in `slot`, when the streams are kept.
fn keep<T>(slot: Option<&mut Vec<T>>, v: T) {
    if let Some(s) = slot {
        s.push(v);
    }
}

/// What the pass builds, message by message.
struct Pass {
    timing: RunTiming,
    events: Vec<Event>,
    final_snapshot: Option<TimingSnapshot>,
    snapshots: u64,
    topics: BTreeMap<String, u64>,
    undecodable: u64,
    cfmmr_messages: u64,
    summary: Option<SimulationReport>,
    outcome: Option<RunOutcome>,
    streams: Option<ControlStreams>,
    /// Per channel: its topic in the table (`None`: not a topic of a run), and for a timing
    /// topic its node's index in `timing`.
    channels: HashMap<u16, Option<(Topic, Option<usize>)>>,
}

impl Pass {
    fn new(streams: Streams) -> Self {
        Self {
            timing: RunTiming::new(0, false),
            events: Vec::new(),
            final_snapshot: None,
            snapshots: 0,
            topics: BTreeMap::new(),
            undecodable: 0,
            cfmmr_messages: 0,
            summary: None,
            outcome: None,
            streams: (streams == Streams::Control).then(ControlStreams::new),
            channels: HashMap::new(),
        }
    }

    /// One message of the file.
    fn visit(&mut self, m: &LogMessage<'_>) {
        let name = m.channel.topic.as_str();
        match self.topics.get_mut(name) {
            Some(c) => *c += 1,
            None => {
                self.topics.insert(name.to_owned(), 1);
            }
        }
        let timing = &mut self.timing;
        let slot = *self.channels.entry(m.channel.id).or_insert_with(|| {
            let topic = Topic::parse(name)?;
            let index = match topic {
                Topic::Timing(source) => Some(timing.node_index(&source.name())),
                _ => None,
            };
            Some((topic, index))
        });
        let decoded = match slot {
            Some((topic, index)) => self.take(topic, index, m),
            // A cfmmr message on a topic no run has: counted, not used.
            None if m.channel.schema_name.starts_with("cfmmr/") => true,
            None => return,
        };
        self.cfmmr_messages += 1;
        if !decoded {
            self.undecodable += 1;
        }
    }

    /// Takes one message of `topic`; false when it does not decode.
    fn take(&mut self, topic: Topic, timing_index: Option<usize>, m: &LogMessage<'_>) -> bool {
        // The control streams (what verify and resimulate re-run) end at the first gap: a
        // controller's state cannot be followed across one. Timing covers the rest of the run.
        let streams = self.streams.as_mut().filter(|_| m.gaps_before == 0);
        match topic {
            Topic::Timing(_) => decode::<LoopTiming>(m)
                .map(|t| self.timing.on_timing(timing_index.unwrap_or(0), &t))
                .is_some(),
            Topic::Truth => decode::<TruthSample>(m)
                .map(|t| {
                    self.timing.on_truth(&t);
                    keep(streams.map(|s| &mut s.truth), t);
                })
                .is_some(),
            Topic::Torque(i) => decode::<TorqueCommand>(m)
                .map(|t| {
                    self.timing.on_torque(&t);
                    keep(streams.and_then(|s| s.torques.get_mut(i)), t);
                })
                .is_some(),
            Topic::Sensors(i) => decode::<SensorSample>(m)
                .map(|v| keep(streams.and_then(|s| s.sensors.get_mut(i)), v))
                .is_some(),
            Topic::Reference(i) => decode::<AxleReferenceMsg>(m)
                .map(|v| keep(streams.and_then(|s| s.references.get_mut(i)), v))
                .is_some(),
            Topic::Kinematic => decode::<KinematicStatus>(m)
                .map(|v| keep(streams.map(|s| &mut s.kinematic), v))
                .is_some(),
            Topic::Events => serde_json::from_slice::<Event>(m.data)
                .map(|e| self.events.push(e))
                .is_ok(),
            Topic::Histograms => serde_json::from_slice::<TimingSnapshot>(m.data)
                .map(|s| {
                    self.snapshots += 1;
                    if s.is_final {
                        self.final_snapshot = Some(s);
                    }
                })
                .is_ok(),
            Topic::Summary => serde_json::from_slice::<SimulationReport>(m.data)
                .map(|s| self.summary = Some(s))
                .is_ok(),
            Topic::Outcome => serde_json::from_slice::<RunOutcome>(m.data)
                .map(|o| self.outcome = Some(o))
                .is_ok(),
            Topic::Exits | Topic::TelemetryReady | Topic::SummaryAck => true,
        }
    }
}

impl RunLog {
    /// Reads `path`, keeping only the counts of the control topics.
    pub fn read(path: &Path) -> Result<Self, RunLogError> {
        Self::read_with(path, Streams::Counts, |_, _| {})
    }

    /// Reads `path` in one pass, keeping what `streams` says, and calling
    /// `progress(bytes_read, bytes_total)` as it goes.
    pub fn read_with(
        path: &Path,
        streams: Streams,
        progress: impl FnMut(u64, u64),
    ) -> Result<Self, RunLogError> {
        let shown = path.display().to_string();
        let mut pass = Pass::new(streams);
        let scan = read_log_with_progress(path, |m| pass.visit(m), progress)?;
        if pass.cfmmr_messages == 0 && !scan.metadata.contains_key("run") {
            return Err(RunLogError::Foreign {
                path: shown,
                reason: format!(
                    "none of its {} messages is on a cfmmr topic, and it has no `run` metadata",
                    scan.messages
                ),
            });
        }
        let config = recorded_config(&scan).and_then(Result::ok);
        Ok(Self {
            path: shown,
            scan,
            config,
            timing: pass.timing,
            events: pass.events,
            final_snapshot: pass.final_snapshot,
            snapshots: pass.snapshots,
            topics: pass.topics,
            undecodable: pass.undecodable,
            summary: pass.summary,
            outcome: pass.outcome,
            streams: pass.streams.map(Box::new),
        })
    }

    /// The control streams of the run (read with [`Streams::Control`]), cut to the configured
    /// axles and moved out of the log (not copied: they are most of a long run's memory); an
    /// error when the file has no loadable config or the streams were not kept.
    pub fn recorded_run(&mut self) -> Result<RecordedRun, RunLogError> {
        // On a damaged file, what is missing may be what the damage took.
        let foreign = |reason: &str| RunLogError::Foreign {
            path: self.path.clone(),
            reason: match &self.scan.damage {
                Some(d) => format!("{reason}; {d}"),
                None => reason.to_owned(),
            },
        };
        let config = recorded_config(&self.scan)
            .ok_or_else(|| foreign("it has no `config` metadata (the resolved config of the run)"))?
            .map_err(|e| foreign(&format!("its recorded config does not load: {e}")))?;
        let mut s = self
            .streams
            .take()
            .ok_or_else(|| foreign("its control streams were not read"))?;
        let axles = config.robot.n_axles;
        s.sensors.truncate(axles);
        s.references.truncate(axles);
        s.torques.truncate(axles);
        Ok(RecordedRun {
            path: self.path.clone(),
            mode: self.mode().unwrap_or_default().to_owned(),
            sensors: s.sensors,
            references: s.references,
            torques: s.torques,
            kinematic: s.kinematic,
            truth: s.truth,
            damage: self.scan.damage.clone(),
            gaps: self.scan.gaps.clone(),
            recorded_counts: self.scan.recorded_counts.clone(),
            undecodable: self.undecodable,
            config,
        })
    }

    /// The nodes' timing rebuilt from the recorded messages, in report order (plant, kinematic,
    /// axles, the OS baseline, then anything else).
    pub fn nodes(&self) -> Vec<NodeTiming> {
        let mut nodes = self.timing.nodes();
        nodes.sort_by_key(|n| node_order(&n.node));
        nodes
    }

    /// The run's mode (`realtime` or `lockstep`), from the `run` metadata.
    pub fn mode(&self) -> Option<&str> {
        run_metadata(&self.scan, "mode")
    }

    /// Per-topic drops, from the final snapshot (absent when the run did not end cleanly).
    pub fn topic_stats(&self) -> Option<&[TopicStats]> {
        self.final_snapshot.as_ref().map(|s| s.topics.as_slice())
    }

    /// The jitter report of the recording (`cfmmr jitter FILE`).
    pub fn jitter(&self) -> RecordedJitter {
        let nodes = self.nodes();
        let snapshot_agrees = self.final_snapshot.as_ref().map(|s| {
            let mut theirs = s.nodes.clone();
            theirs.sort_by_key(|n| node_order(&n.node));
            theirs == nodes
                && s.data_age == self.timing.data_age()
                && s.actuation_skew == self.timing.actuation_skew()
        });
        RecordedJitter {
            file: self.path.clone(),
            mode: self.mode().map(str::to_owned),
            messages: self.scan.messages,
            damage: self.scan.damage.clone(),
            gaps: self.scan.gaps.clone(),
            nodes,
            data_age: self.timing.data_age(),
            actuation_skew: self.timing.actuation_skew(),
            events: self.events.len() as u64,
            snapshot_agrees,
        }
    }
}

impl RecordedRun {
    /// Reads the control streams of `path` in one pass.
    pub fn read(path: &Path) -> Result<Self, RunLogError> {
        RunLog::read_with(path, Streams::Control, |_, _| {})?.recorded_run()
    }
}

/// Report order of a node name.
pub(crate) fn node_order(name: &str) -> (u8, usize, String) {
    let axle = name
        .strip_prefix("axle")
        .and_then(|n| n.parse::<usize>().ok());
    match (name, axle) {
        ("plant", _) => (0, 0, String::new()),
        ("kinematic", _) => (1, 0, String::new()),
        (_, Some(i)) => (2, i, String::new()),
        (OS_BASELINE, _) => (3, 0, String::new()),
        _ => (4, 0, name.to_owned()),
    }
}

/// The recorded jitter of each node of a run (`cfmmr jitter FILE --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordedJitter {
    /// The file.
    pub file: String,
    /// `realtime` or `lockstep`.
    pub mode: Option<String>,
    /// Messages read.
    pub messages: u64,
    /// What cut the file short, if anything (the figures cover what was read).
    pub damage: Option<String>,
    /// Each stretch that could not be read (the figures cover the rest of the run).
    pub gaps: Vec<cfmmr_telemetry::read::LogGap>,
    /// Per node, rebuilt from the recorded `timing/<node>` messages.
    pub nodes: Vec<NodeTiming>,
    /// Data age at actuation, all axles (from `truth`).
    pub data_age: Percentiles,
    /// Inter-axle actuation skew (from `torque/*`).
    pub actuation_skew: Percentiles,
    /// Events recorded.
    pub events: u64,
    /// The final histogram snapshot telemetry wrote equals these figures (`None`: the file has
    /// no final snapshot, e.g. telemetry was killed).
    pub snapshot_agrees: Option<bool>,
}
