//! Reading a run back from its recording, in one pass over the file: the resolved config, the
//! per-node timing rebuilt from the recorded `timing/*`, `truth` and `torque/*` messages (the same
//! [`RunTiming`] that telemetry fed live), the events, the final histogram snapshot, the summary,
//! and, when asked for, what `replay --verify`, `--resimulate` and `report` make of the control
//! streams while they are read ([`control`]). Every message is dispatched by its topic in the
//! table. Nothing grows with the run's length but the events.
//!
//! A damaged file (telemetry killed, disk full, a bad chunk) is read up to the damage and says so;
//! a file that is not MCAP, or an MCAP file without cfmmr's topics, is an error naming it.
//!
//! The log tools over it: [`check`] (`cfmmr check`), [`verify`] and [`resimulate`] (`replay
//! --verify`, `--resimulate`), [`republish`] (`cfmmr replay`), [`report`] (`cfmmr report`).

pub mod check;
mod control;
pub mod report;
pub mod republish;
pub mod resimulate;
pub mod verify;
mod window;

#[cfg(test)]
mod corruption;
#[cfg(test)]
mod fixture;

pub use control::Streams;

use crate::observe::{Event, RunTiming, TimingSnapshot};
use cfmmr_runtime::config::{Config, ConfigLoadError};
use cfmmr_runtime::node::report::{NodeTiming, TopicStats};
use cfmmr_runtime::step::SimulationReport;
use cfmmr_runtime::supervise::RunOutcome;
use cfmmr_runtime::wire::{
    AxleReferenceMsg, ClockOffset, KinematicStatus, LoopTiming, OS_BASELINE, SensorSample, Topic,
    TorqueCommand, TruthSample, WireMessage,
};
use cfmmr_telemetry::read::{LogError, LogMessage, LogScan, read_log_with_progress};
use cfmmr_telemetry::timing::Percentiles;
use control::{Control, Decoded, Reader};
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

/// What the readers that re-run a recording say of its file besides their comparison.
#[derive(Debug, Clone, Default)]
pub struct FileFacts {
    /// The file.
    pub path: String,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
    /// Each stretch the pass could not read.
    pub gaps: Vec<cfmmr_telemetry::read::LogGap>,
    /// Messages per topic as the file's statistics record them (empty without statistics).
    pub recorded_counts: BTreeMap<String, u64>,
}

/// A run, read back from its recording.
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
    /// What was made of the control streams, when it was asked for.
    control: Option<Control>,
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
    config_in(&scan.metadata)
}

/// The resolved config among a recording's metadata records (by name), as far as they were read.
fn config_in(
    metadata: &BTreeMap<String, BTreeMap<String, String>>,
) -> Option<Result<Config, ConfigLoadError>> {
    let toml = metadata.get("config")?.get("toml")?;
    Some(Config::from_toml_str(toml, "the recorded config", &[]))
}

/// The error of a file that is not a recording the readers can use, for `reason`; on a damaged
/// file, what is missing may be what the damage took.
fn foreign(path: &str, scan: &LogScan, reason: &str) -> RunLogError {
    RunLogError::Foreign {
        path: path.to_owned(),
        reason: match &scan.damage {
            Some(d) => format!("{reason}; {d}"),
            None => reason.to_owned(),
        },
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
    control: Control,
    /// Per channel: its topic in the table (`None`: not a topic of a run), and for a timing
    /// topic its node's index in `timing`.
    channels: HashMap<u16, Option<(Topic, Option<usize>)>>,
}

impl Pass {
    fn new(control: Control) -> Self {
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
            control,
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
        let mut control = |d: Decoded<'_>| self.control.take(topic, &d, m.gaps_before, m.metadata);
        match topic {
            Topic::Timing(_) => decode::<LoopTiming>(m)
                .map(|t| self.timing.on_timing(timing_index.unwrap_or(0), &t))
                .is_some(),
            Topic::Truth => decode::<TruthSample>(m)
                .map(|t| {
                    self.timing.on_truth(&t);
                    control(Decoded::Truth(&t));
                })
                .is_some(),
            Topic::Torque(_) => decode::<TorqueCommand>(m)
                .map(|t| {
                    self.timing.on_torque(&t);
                    control(Decoded::Torque(&t));
                })
                .is_some(),
            Topic::Sensors(_) => decode::<SensorSample>(m)
                .map(|v| control(Decoded::Sensor(&v)))
                .is_some(),
            Topic::Reference(_) => decode::<AxleReferenceMsg>(m)
                .map(|v| control(Decoded::Reference(&v)))
                .is_some(),
            Topic::Kinematic => decode::<KinematicStatus>(m)
                .map(|v| control(Decoded::Status(&v)))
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
            Topic::Clock => decode::<ClockOffset>(m).is_some(),
            Topic::Exits | Topic::TelemetryReady | Topic::SummaryAck => true,
        }
    }
}

impl RunLog {
    /// Reads `path`, keeping only the counts of the control topics.
    pub fn read(path: &Path) -> Result<Self, RunLogError> {
        Self::read_with(path, Streams::Counts, |_, _| {})
    }

    /// Reads `path` in one pass, doing with the control streams what `streams` says, and
    /// calling `progress(bytes_read, bytes_total)` as it goes. A file whose config comes after
    /// its first control message is read twice.
    pub fn read_with(
        path: &Path,
        streams: Streams,
        mut progress: impl FnMut(u64, u64),
    ) -> Result<Self, RunLogError> {
        let shown = path.display().to_string();
        let mut pass = Pass::new(Control::new(streams));
        let mut scan = read_log_with_progress(path, |m| pass.visit(m), &mut progress)?;
        if let Some(control) = pass.control.second_pass(&scan) {
            pass = Pass::new(control);
            scan = read_log_with_progress(path, |m| pass.visit(m), &mut progress)?;
        }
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
            control: Some(pass.control),
        })
    }

    /// What the re-runs say of the file besides their comparison.
    pub fn facts(&self) -> FileFacts {
        FileFacts {
            path: self.path.clone(),
            mode: self.mode().unwrap_or_default().to_owned(),
            damage: self.scan.damage.clone(),
            gaps: self.scan.gaps.clone(),
            recorded_counts: self.scan.recorded_counts.clone(),
        }
    }

    /// The reader of the control streams the pass ran; an error when the file has no config
    /// that runs it, or none was asked for.
    fn reader(&mut self) -> Result<Reader, RunLogError> {
        let control = self.control.take().unwrap_or(Control::Off);
        control.finish(&self.path, &self.scan)
    }

    /// `replay --verify`'s verdict (read with [`Streams::Verify`]).
    pub fn verify(&mut self) -> Result<verify::VerifyReport, RunLogError> {
        match self.reader()? {
            Reader::Verify(v) => Ok(v.finish(&self.facts())),
            _ => Err(foreign(&self.path, &self.scan, "it was not read to verify")),
        }
    }

    /// `replay --resimulate`'s comparison (read with [`Streams::Resimulate`]).
    pub fn resimulate(&mut self) -> Result<resimulate::ResimulateReport, RunLogError> {
        match self.reader()? {
            Reader::Resimulate(r) => Ok(r.finish(&self.facts())),
            _ => Err(foreign(
                &self.path,
                &self.scan,
                "it was not read to resimulate",
            )),
        }
    }

    /// The lines of the report's plots (read with [`Streams::Report`]).
    pub fn lines(&mut self) -> Result<report::Lines, RunLogError> {
        match self.reader()? {
            Reader::Report(l) => Ok(*l),
            _ => Err(foreign(
                &self.path,
                &self.scan,
                "it was not read for a report",
            )),
        }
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
