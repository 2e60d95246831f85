//! Reading a run back from its MCAP recording: the resolved config, the per-node timing rebuilt
//! from the recorded `timing/*`, `truth` and `torque/*` messages (the same [`RunTiming`] that
//! telemetry fed live), the events and the final histogram snapshot; and `cfmmr check`'s
//! deadline verdicts over it.
//!
//! A damaged file (telemetry killed, disk full, a bad chunk) is read up to the damage and says so;
//! a file that is not MCAP, or an MCAP file without cfmmr's topics, is an error naming it.

use crate::closed_loop::SimulationReport;
use crate::config::{Config, ConfigLoadError};
use crate::node::TopicStats;
use crate::observe::{Event, NodeTiming, OS_BASELINE, RunTiming, TimingSnapshot};
use crate::wire::{LoopTiming, TorqueCommand, TruthSample, WireMessage};
use cfmmr_telemetry::read::{LogError, LogMessage, LogScan, read_log_with_progress};
use cfmmr_telemetry::timing::Percentiles;
use serde::Serialize;
use std::collections::BTreeMap;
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
pub(crate) fn decode<T: WireMessage>(m: &LogMessage<'_>) -> Option<T> {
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

impl RunLog {
    /// Reads `path`.
    pub fn read(path: &Path) -> Result<Self, RunLogError> {
        Self::read_with_progress(path, |_, _| {})
    }

    /// [`Self::read`], calling `progress(bytes_read, bytes_total)` as it goes.
    pub fn read_with_progress(
        path: &Path,
        progress: impl FnMut(u64, u64),
    ) -> Result<Self, RunLogError> {
        let shown = path.display().to_string();
        let mut timing = RunTiming::new(0, false);
        let mut events = Vec::new();
        let mut final_snapshot = None;
        let mut snapshots = 0;
        let mut topics: BTreeMap<String, u64> = BTreeMap::new();
        let mut undecodable = 0;
        let mut cfmmr_messages = 0u64;
        let mut summary = None;
        let scan = read_log_with_progress(
            path,
            |m| {
                let topic = m.channel.topic.as_str();
                match topics.get_mut(topic) {
                    Some(c) => *c += 1,
                    None => {
                        topics.insert(topic.to_owned(), 1);
                    }
                }
                let ok = if let Some(node) = topic.strip_prefix("timing/") {
                    decode::<LoopTiming>(m).map(|t| {
                        let i = timing.node_index(node);
                        timing.on_timing(i, &t);
                    })
                } else if topic == "truth" {
                    decode::<TruthSample>(m).map(|t| timing.on_truth(&t))
                } else if topic.starts_with("torque/") {
                    decode::<TorqueCommand>(m).map(|t| timing.on_torque(&t))
                } else if topic == "events" {
                    serde_json::from_slice::<Event>(m.data)
                        .ok()
                        .map(|e| events.push(e))
                } else if topic == "telemetry/histograms" {
                    serde_json::from_slice::<TimingSnapshot>(m.data)
                        .ok()
                        .map(|s| {
                            snapshots += 1;
                            if s.is_final {
                                final_snapshot = Some(s);
                            }
                        })
                } else if topic == "summary" {
                    serde_json::from_slice::<SimulationReport>(m.data)
                        .ok()
                        .map(|s| summary = Some(s))
                } else if m.channel.schema_name.starts_with("cfmmr/") {
                    Some(())
                } else {
                    return;
                };
                cfmmr_messages += 1;
                if ok.is_none() {
                    undecodable += 1;
                }
            },
            progress,
        )?;
        if cfmmr_messages == 0 && !scan.metadata.contains_key("run") {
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
            timing,
            events,
            final_snapshot,
            snapshots,
            topics,
            undecodable,
            summary,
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

/// The timing contract `cfmmr check` holds a run to.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckOptions {
    /// Most deadline misses a node may have.
    pub max_misses: u64,
    /// Largest data age at actuation an axle may show at `percentile` (us); `None`: the plant
    /// period plus the axle period of the recorded config.
    pub max_data_age_us: Option<f64>,
    /// The percentile the data age is judged at, in (0, 100].
    pub percentile: f64,
}

/// One node's verdict.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeVerdict {
    /// The node (or `recording` for the file itself).
    pub node: String,
    /// `pass`, `fail`, or `info` (the OS baseline is reported, not judged).
    pub verdict: &'static str,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Data age at the percentile (us), axles only.
    pub data_age_us: Option<f64>,
    /// What broke the contract, in words.
    pub reasons: Vec<String>,
}

/// The verdicts of `cfmmr check`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CheckReport {
    /// The file.
    pub file: String,
    /// Every node passed and the recording is whole.
    pub pass: bool,
    /// Deadline misses allowed per node.
    pub max_misses: u64,
    /// Data age allowed (us).
    pub max_data_age_us: f64,
    /// The percentile the data age is judged at.
    pub percentile: f64,
    /// Per node, then the recording.
    pub nodes: Vec<NodeVerdict>,
}

/// A bad `cfmmr check` option.
#[derive(Debug, Error)]
#[error("{key} = {value} {allowed}")]
pub struct CheckOptionError {
    /// The flag.
    pub key: &'static str,
    /// Its value.
    pub value: String,
    /// The allowed range.
    pub allowed: &'static str,
}

/// Judges a run against a timing contract.
pub fn check(log: &RunLog, opts: &CheckOptions) -> Result<CheckReport, CheckOptionError> {
    if !(opts.percentile.is_finite() && opts.percentile > 0.0 && opts.percentile <= 100.0) {
        return Err(CheckOptionError {
            key: "--percentile",
            value: opts.percentile.to_string(),
            allowed: "must be in (0, 100]",
        });
    }
    if let Some(u) = opts.max_data_age_us
        && !(u.is_finite() && u > 0.0)
    {
        return Err(CheckOptionError {
            key: "--max-data-age-us",
            value: u.to_string(),
            allowed: "must be a positive number of microseconds",
        });
    }
    let max_data_age_us = opts.max_data_age_us.unwrap_or_else(|| {
        log.config.as_ref().map_or(2000.0, |c| {
            1e6 / f64::from(c.rates.plant_hz) + 1e6 / f64::from(c.rates.axle_hz)
        })
    });
    let mut nodes = Vec::new();
    for n in log.nodes() {
        let data_age_us = log.timing.axle_data_age_at(&n.node, opts.percentile);
        let mut reasons = Vec::new();
        if n.deadline_misses > opts.max_misses {
            reasons.push(format!(
                "{} deadline misses > {}",
                n.deadline_misses, opts.max_misses
            ));
        }
        if let Some(age) = data_age_us
            && age > max_data_age_us
        {
            reasons.push(format!(
                "data age p{} {age:.1} us > {max_data_age_us:.1} us",
                opts.percentile
            ));
        }
        if n.execution.count == 0 && n.node != OS_BASELINE {
            reasons.push("no timing recorded".into());
        }
        let verdict = if n.node == OS_BASELINE {
            // Reported beside the nodes, never judged.
            reasons.clear();
            "info"
        } else if reasons.is_empty() {
            "pass"
        } else {
            "fail"
        };
        nodes.push(NodeVerdict {
            node: n.node,
            verdict,
            deadline_misses: n.deadline_misses,
            data_age_us,
            reasons,
        });
    }
    let mut reasons = Vec::new();
    if let Some(d) = &log.scan.damage {
        reasons.push(d.clone());
    }
    match log.topic_stats() {
        None => reasons.push("no final histogram snapshot: the run did not end cleanly".into()),
        Some(topics) => {
            let dropped: u64 = topics.iter().map(|t| t.dropped).sum();
            let unrecorded: u64 = topics.iter().map(|t| t.record_dropped).sum();
            if dropped + unrecorded > 0 {
                reasons.push(format!(
                    "{dropped} samples dropped, {unrecorded} not recorded"
                ));
            }
        }
    }
    if log.undecodable > 0 {
        reasons.push(format!("{} messages do not decode", log.undecodable));
    }
    nodes.push(NodeVerdict {
        node: "recording".into(),
        verdict: if reasons.is_empty() { "pass" } else { "fail" },
        deadline_misses: 0,
        data_age_us: None,
        reasons,
    });
    Ok(CheckReport {
        file: log.path.clone(),
        pass: nodes.iter().all(|n| n.verdict != "fail"),
        max_misses: opts.max_misses,
        max_data_age_us,
        percentile: opts.percentile,
        nodes,
    })
}
