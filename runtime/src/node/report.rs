//! What a node process reports when it ends: one JSON line on its standard output, read back by
//! the supervisor. Both sides use these types, so a report is never read by string key: a
//! common header ([`NodeReport`]) and, per node kind, its own part (`detail`, flattened into the
//! same object): the plant's run summary, telemetry's measurements, the live view's traffic.

use crate::rt::RtGranted;
use crate::step::SimulationReport;
use crate::step::guard::Rejections;
use cfmmr_telemetry::timing::Percentiles;
use serde::{Deserialize, Serialize};

/// The JSON line a node prints when it stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeReport<D> {
    /// `plant`, `kinematic`, `axle1`, `telemetry`, `live`.
    pub node: String,
    /// Its loop statistics.
    pub stats: LoopStats,
    /// What the OS granted of the real-time request.
    pub rt: RtGranted,
    /// It ran all its steps (false: stopped by a signal before its end).
    pub completed: bool,
    /// What only this kind of node reports.
    #[serde(flatten)]
    pub detail: D,
}

/// The part of a controller's report beyond the header: nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct NoDetail {}

/// The plant's part: the run summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantDetail {
    /// The run summary (what `simulate` prints).
    pub summary: SimulationReport,
}

/// Telemetry's part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TelemetryDetail {
    /// What telemetry measured.
    pub telemetry: TelemetryReport,
}

/// The live view's part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LiveDetail {
    /// What the live view served.
    pub live: LiveReport,
}

/// A controller's report (kinematic, axles).
pub type ControllerReport = NodeReport<NoDetail>;
/// The plant's report.
pub type PlantReport = NodeReport<PlantDetail>;

/// Loop statistics of a node.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopStats {
    /// Cycles run.
    pub loops: u64,
    /// The plant step of the newest input the node used (the plant: the last step it ran;
    /// telemetry: the newest it took in).
    #[serde(default)]
    pub last_step: u64,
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
    /// Cycles held safe because an input was stale (an axle without a fresh reference).
    #[serde(default)]
    pub stale_reference_cycles: u64,
    /// Input samples refused by the node's guard (the last good value was kept), by reason.
    pub rejected: Rejections,
    /// CPU time the process used, user plus system (s).
    pub cpu_s: f64,
}

/// One node's loop timing as telemetry saw it (from its `timing/<node>` samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeTiming {
    /// The node.
    pub node: String,
    /// Wake-up latency: actual minus intended wake time (real time; 0 in lockstep).
    pub wake_latency: Percentiles,
    /// Execution time of a cycle.
    pub execution: Percentiles,
    /// Deadline misses (cycles that ended past their deadline; for the OS baseline, wake-ups
    /// more than a period late).
    pub deadline_misses: u64,
    /// Cycles skipped by the `skip` policy.
    pub skipped: u64,
    /// Data age at actuation of this axle's torque (axle nodes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_age: Option<Percentiles>,
}

/// One topic as telemetry saw it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TopicStats {
    /// The topic, e.g. `sensors/0`.
    pub topic: String,
    /// Samples received.
    pub received: u64,
    /// Samples missed: gaps in the step (sensors, truth) or cycle (timing) sequence.
    pub dropped: u64,
    /// Samples received but not recorded (the recorder's queue was full).
    pub record_dropped: u64,
    /// Samples from a publisher that is not the topic's (forged traffic, recorded apart on
    /// `forged/<topic>`).
    #[serde(default)]
    pub forged: u64,
}

/// What the recording held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingReport {
    /// The MCAP file.
    pub path: String,
    /// Messages written.
    pub messages: u64,
    /// Size of the file (bytes).
    pub bytes: u64,
    /// The first write error, if any (with the OS's own words); nothing was written after it,
    /// and the file was finished as far as the disk let it.
    pub error: Option<String>,
    /// Messages not written because writing had failed.
    #[serde(default)]
    pub unwritten: u64,
}

/// What the telemetry process measured over a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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

/// What the live server did.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LiveReport {
    /// `ws://HOST:PORT` it served on.
    pub url: String,
    /// Channels advertised.
    pub channels: u64,
    /// Messages logged to the server (sent to every subscribed client).
    pub messages: u64,
    /// Scene updates logged.
    pub scenes: u64,
    /// Wire samples not sent because of `live.max_rate_hz`.
    pub decimated: u64,
    /// Most clients connected at once.
    pub max_clients: u64,
}

/// A lockstep peer that fell silent, as the node that waited for it saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SilentPeer {
    /// Who publishes the input it waited for: `kinematic`, `axle2`, `telemetry`, `supervisor`.
    pub peer: String,
    /// The input's topic.
    pub what: String,
    /// The plant step it waited for.
    pub step: u64,
    /// How long it waited (s).
    pub waited_s: f64,
}

/// What a node that could not run prints instead of its report (and then exits 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeFailure {
    /// The node.
    pub node: String,
    /// Why, in words.
    pub error: String,
    /// The peer it gave up waiting for, when that is why.
    pub silent: Option<SilentPeer>,
    /// The recording it could not write, when that is why (telemetry): the file and the error.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingReport>,
}

/// Telemetry's report.
pub type TelemetryNodeReport = NodeReport<TelemetryDetail>;
/// The live view's report.
pub type LiveNodeReport = NodeReport<LiveDetail>;

/// The report of any node, as the supervisor read it back: each kind's own type.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum AnyNodeReport {
    /// The plant's.
    Plant(PlantReport),
    /// The kinematic node's or an axle's.
    Controller(ControllerReport),
    /// Telemetry's.
    Telemetry(TelemetryNodeReport),
    /// The live view's.
    Live(LiveNodeReport),
}

impl AnyNodeReport {
    /// The report of node `kind` from the JSON line it printed; `None` when the line is not one.
    pub fn parse(kind: crate::wire::NodeKind, line: &str) -> Option<Self> {
        use crate::wire::NodeKind;
        let report = match kind {
            NodeKind::Plant => Self::Plant(serde_json::from_str(line).ok()?),
            NodeKind::Kinematic | NodeKind::Axle(_) => {
                Self::Controller(serde_json::from_str(line).ok()?)
            }
            NodeKind::Telemetry => Self::Telemetry(serde_json::from_str(line).ok()?),
            NodeKind::Live => Self::Live(serde_json::from_str(line).ok()?),
        };
        Some(report)
    }

    /// The loop statistics every report carries.
    pub fn stats(&self) -> &LoopStats {
        match self {
            Self::Plant(r) => &r.stats,
            Self::Controller(r) => &r.stats,
            Self::Telemetry(r) => &r.stats,
            Self::Live(r) => &r.stats,
        }
    }

    /// The node ran its whole part of the run.
    pub fn completed(&self) -> bool {
        match self {
            Self::Plant(r) => r.completed,
            Self::Controller(r) => r.completed,
            Self::Telemetry(r) => r.completed,
            Self::Live(r) => r.completed,
        }
    }

    /// What the OS granted the node.
    pub fn rt(&self) -> &RtGranted {
        match self {
            Self::Plant(r) => &r.rt,
            Self::Controller(r) => &r.rt,
            Self::Telemetry(r) => &r.rt,
            Self::Live(r) => &r.rt,
        }
    }
}
