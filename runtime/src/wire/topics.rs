//! The topics of a run, in one table: each topic's name, the message it carries, that message's
//! schema and encoding in a recording, and what the topic is for. Everything that follows topics
//! (telemetry's recorder, the live view, the run log and `replay --verify`, republishing and the
//! bridge) dispatches through [`Topic`] and [`Message`]; no other code lists the wire types or
//! spells a topic name.
//!
//! | topic | message | in a recording |
//! |---|---|---|
//! | `sensors/<i>` | [`SensorSample`] | CDR |
//! | `truth` | [`TruthSample`] | CDR |
//! | `reference/<i>` | [`AxleReferenceMsg`] | CDR |
//! | `kinematic` | [`KinematicStatus`] | CDR |
//! | `torque/<i>` | [`TorqueCommand`] | CDR |
//! | `timing/<node>` | [`LoopTiming`] | CDR |
//! | `supervisor/exits` | [`NodeExit`] | CDR |
//! | `clock` | [`ClockOffset`] (a bridge's, of its own host) | CDR |
//! | `supervisor/outcome` | [`TextBlob`] (JSON text) | JSON, `cfmmr.RunOutcome` |
//! | `summary` | [`TextBlob`] (JSON text) | JSON, `cfmmr.SimulationReport` |
//! | `events` | (telemetry only) | JSON, `cfmmr.Event` |
//! | `telemetry/histograms` | (telemetry only) | JSON, `cfmmr.TimingSnapshot` |
//! | `telemetry/ready`, `summary/ack` | [`LoopTiming`] | not recorded (control plane) |
//!
//! Axle indices in topic names start at 0 (`sensors/0` is the front axle); node names start at 1,
//! as in the paper (`timing/axle1`).

use super::{
    AnySample, AxleReferenceMsg, ClockOffset, KinematicStatus, LoopTiming, NodeExit, Sample,
    SensorSample, TextBlob, TorqueCommand, TruthSample, WireMessage,
};

/// A process of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum NodeKind {
    /// The plant.
    Plant,
    /// The kinematic controller.
    Kinematic,
    /// Axle controller `i` (0 = front).
    Axle(usize),
    /// The telemetry process: every topic, histograms, drops, the recording.
    Telemetry,
    /// The live view (`launch --live`): every topic served to Foxglove.
    Live,
}

impl NodeKind {
    /// The node's name in topics, reports and messages: `plant`, `kinematic`, `axle1` (1-based,
    /// as in the paper), `telemetry`, `live`.
    pub fn name(self) -> String {
        match self {
            Self::Plant => "plant".into(),
            Self::Kinematic => "kinematic".into(),
            Self::Axle(i) => format!("axle{}", i + 1),
            Self::Telemetry => "telemetry".into(),
            Self::Live => "live".into(),
        }
    }

    /// The node of a name [`Self::name`] gives.
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "plant" => Self::Plant,
            "kinematic" => Self::Kinematic,
            "telemetry" => Self::Telemetry,
            "live" => Self::Live,
            _ => {
                let n = name.strip_prefix("axle")?;
                if n.starts_with('0') || !n.bytes().all(|b| b.is_ascii_digit()) {
                    return None;
                }
                Self::Axle(n.parse::<usize>().ok()?.checked_sub(1)?)
            }
        })
    }

    /// Telemetry and the live view: they follow the run and take no part in the control.
    pub fn observes(self) -> bool {
        matches!(self, Self::Telemetry | Self::Live)
    }

    /// The node's code in [`NodeExit::node`]: 0 plant, 1 kinematic, 2 + i axle i; `None` for the
    /// observers (their exits are not announced).
    pub fn exit_code(self) -> Option<u64> {
        match self {
            Self::Plant => Some(0),
            Self::Kinematic => Some(1),
            Self::Axle(i) => Some(2 + i as u64),
            Self::Telemetry | Self::Live => None,
        }
    }

    /// The node of a [`NodeExit::node`] code.
    pub fn from_exit_code(code: u64) -> Self {
        match code {
            0 => Self::Plant,
            1 => Self::Kinematic,
            n => Self::Axle(usize::try_from(n - 2).unwrap_or(usize::MAX)),
        }
    }

    /// The control nodes of an `n_axles` run, in report order: plant, kinematic, axle1, ...
    pub fn controls(n_axles: usize) -> impl Iterator<Item = Self> {
        [Self::Plant, Self::Kinematic]
            .into_iter()
            .chain((0..n_axles).map(Self::Axle))
    }
}

/// Who publishes a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Publisher {
    /// A node of the run.
    Node(NodeKind),
    /// The supervisor (`cfmmr launch`).
    Supervisor,
    /// This host's bridge (`cfmmr bridge`).
    Bridge,
}

/// The name of the OS baseline probe among the timed loops (a cyclictest-style loop in the
/// telemetry process, at the plant's rate and priority: the platform's jitter beside the
/// application's).
pub const OS_BASELINE: &str = "os_baseline";

/// The loop a `timing/<source>` topic times.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TimingSource {
    /// A node's loop.
    Node(NodeKind),
    /// The OS baseline probe.
    OsBaseline,
}

impl TimingSource {
    /// `plant`, `axle1`, `os_baseline`, ...
    pub fn name(self) -> String {
        match self {
            Self::Node(n) => n.name(),
            Self::OsBaseline => OS_BASELINE.to_owned(),
        }
    }

    /// The source a name gives.
    pub fn parse(name: &str) -> Option<Self> {
        if name == OS_BASELINE {
            return Some(Self::OsBaseline);
        }
        NodeKind::parse(name).map(Self::Node)
    }
}

/// A topic of a run (its service name is `cfmmr/<run_id>/<topic>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `sensors/<i>`: what axle i's encoders and frame-load sensor report, from the plant.
    Sensors(usize),
    /// `truth`: ground truth of the whole robot, from the plant, for telemetry only.
    Truth,
    /// `reference/<i>`: axle i's reference, from the kinematic node.
    Reference(usize),
    /// `kinematic`: the kinematic layer's status, from the kinematic node to the plant.
    Kinematic,
    /// `torque/<i>`: axle i's wheel torques, from its controller to the plant.
    Torque(usize),
    /// `timing/<node>`: one loop cycle's timing.
    Timing(TimingSource),
    /// `supervisor/exits`: how each node ended, from the supervisor.
    Exits,
    /// `supervisor/outcome`: how the run ended, as the supervisor judged it (JSON text).
    Outcome,
    /// `summary`: the plant's run summary at its end (JSON text).
    Summary,
    /// `events`: overruns, safe stops, recoveries, manoeuvres, node exits (recording only).
    Events,
    /// `telemetry/histograms`: histogram snapshots (recording only).
    Histograms,
    /// `telemetry/ready`: telemetry is up, and (in lockstep) how far it has read.
    TelemetryReady,
    /// `summary/ack`: telemetry has the summary.
    SummaryAck,
    /// `clock`: this host's bridge's estimate of each other host's clock.
    Clock,
}

/// What a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Message {
    /// [`SensorSample`].
    Sensor,
    /// [`TruthSample`].
    Truth,
    /// [`AxleReferenceMsg`].
    Reference,
    /// [`KinematicStatus`].
    Kinematic,
    /// [`TorqueCommand`].
    Torque,
    /// [`LoopTiming`].
    Timing,
    /// [`NodeExit`].
    Exit,
    /// [`ClockOffset`].
    Clock,
    /// [`TextBlob`] in shared memory; its text (a `cfmmr.SimulationReport`) in a recording.
    Summary,
    /// [`TextBlob`] in shared memory; its text (a `cfmmr.RunOutcome`) in a recording.
    Outcome,
    /// A `cfmmr.Event` (JSON), recorded by telemetry.
    Event,
    /// A `cfmmr.TimingSnapshot` (JSON), recorded by telemetry.
    Snapshot,
}

/// Code generic over the wire message types (the CDR ones), run for one of them by
/// [`Message::visit_wire`].
pub trait WireVisitor {
    /// What the visit gives.
    type Output;
    /// The visit, for message type `T`.
    fn visit<T: WireMessage>(self) -> Self::Output;
}

/// Code generic over every type that travels through shared memory (the wire messages and the
/// summary's [`TextBlob`]), run for one of them by [`Message::visit`].
pub trait MessageVisitor {
    /// What the visit gives.
    type Output;
    /// The visit, for sample type `T`.
    fn visit<T: Sample>(self) -> Self::Output;
}

impl Message {
    /// The schema's name in a recording.
    pub fn schema_name(self) -> &'static str {
        match self {
            Self::Summary => "cfmmr.SimulationReport",
            Self::Outcome => "cfmmr.RunOutcome",
            Self::Event => "cfmmr.Event",
            Self::Snapshot => "cfmmr.TimingSnapshot",
            wire => wire.visit_wire(SchemaOf).map_or("", |s| s.0),
        }
    }

    /// The schema's text in a recording (`ros2msg` or `jsonschema`).
    pub fn schema(self) -> &'static str {
        match self {
            Self::Summary => SUMMARY_JSONSCHEMA,
            Self::Outcome => OUTCOME_JSONSCHEMA,
            Self::Event => EVENT_JSONSCHEMA,
            Self::Snapshot => SNAPSHOT_JSONSCHEMA,
            wire => wire.visit_wire(SchemaOf).map_or("", |s| s.1),
        }
    }

    /// The message is JSON in a recording (else CDR with a `ros2msg` schema).
    pub fn is_json(self) -> bool {
        matches!(
            self,
            Self::Summary | Self::Outcome | Self::Event | Self::Snapshot
        )
    }

    /// Runs `v` for the CDR wire type of this message; `None` for the JSON ones.
    pub fn visit_wire<V: WireVisitor>(self, v: V) -> Option<V::Output> {
        Some(match self {
            Self::Sensor => v.visit::<SensorSample>(),
            Self::Truth => v.visit::<TruthSample>(),
            Self::Reference => v.visit::<AxleReferenceMsg>(),
            Self::Kinematic => v.visit::<KinematicStatus>(),
            Self::Torque => v.visit::<TorqueCommand>(),
            Self::Timing => v.visit::<LoopTiming>(),
            Self::Exit => v.visit::<NodeExit>(),
            Self::Clock => v.visit::<ClockOffset>(),
            Self::Summary | Self::Outcome | Self::Event | Self::Snapshot => return None,
        })
    }

    /// Runs `v` for the type this message has in shared memory; `None` for the messages only
    /// telemetry writes (events, snapshots).
    pub fn visit<V: MessageVisitor>(self, v: V) -> Option<V::Output> {
        match self {
            Self::Summary | Self::Outcome => Some(v.visit::<TextBlob>()),
            Self::Event | Self::Snapshot => None,
            wire => wire.visit_wire(AsSample(v)),
        }
    }
}

/// A wire type's schema name and text.
struct SchemaOf;

impl WireVisitor for SchemaOf {
    type Output = (&'static str, &'static str);
    fn visit<T: WireMessage>(self) -> Self::Output {
        (T::SCHEMA_NAME, T::SCHEMA)
    }
}

/// A [`MessageVisitor`] run for a wire type.
struct AsSample<V>(V);

impl<V: MessageVisitor> WireVisitor for AsSample<V> {
    type Output = V::Output;
    fn visit<T: WireMessage>(self) -> Self::Output {
        self.0.visit::<T>()
    }
}

impl Topic {
    /// The topic's name, e.g. `sensors/0` or `timing/axle1`.
    pub fn name(self) -> String {
        match self {
            Self::Sensors(i) => format!("sensors/{i}"),
            Self::Truth => "truth".into(),
            Self::Reference(i) => format!("reference/{i}"),
            Self::Kinematic => "kinematic".into(),
            Self::Torque(i) => format!("torque/{i}"),
            Self::Timing(s) => format!("timing/{}", s.name()),
            Self::Exits => "supervisor/exits".into(),
            Self::Outcome => "supervisor/outcome".into(),
            Self::Summary => "summary".into(),
            Self::Events => "events".into(),
            Self::Histograms => "telemetry/histograms".into(),
            Self::TelemetryReady => "telemetry/ready".into(),
            Self::SummaryAck => "summary/ack".into(),
            Self::Clock => "clock".into(),
        }
    }

    /// The topic a name [`Self::name`] gives; `None` for a name no run has.
    pub fn parse(name: &str) -> Option<Self> {
        let indexed = |head: &str| {
            let i = name.strip_prefix(head)?;
            if i.is_empty() || !i.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            i.parse::<usize>().ok()
        };
        Some(match name {
            "truth" => Self::Truth,
            "kinematic" => Self::Kinematic,
            "supervisor/exits" => Self::Exits,
            "supervisor/outcome" => Self::Outcome,
            "summary" => Self::Summary,
            "events" => Self::Events,
            "telemetry/histograms" => Self::Histograms,
            "telemetry/ready" => Self::TelemetryReady,
            "summary/ack" => Self::SummaryAck,
            "clock" => Self::Clock,
            _ => {
                if let Some(i) = indexed("sensors/") {
                    Self::Sensors(i)
                } else if let Some(i) = indexed("reference/") {
                    Self::Reference(i)
                } else if let Some(i) = indexed("torque/") {
                    Self::Torque(i)
                } else {
                    Self::Timing(TimingSource::parse(name.strip_prefix("timing/")?)?)
                }
            }
        })
    }

    /// What the topic carries.
    pub fn message(self) -> Message {
        match self {
            Self::Sensors(_) => Message::Sensor,
            Self::Truth => Message::Truth,
            Self::Reference(_) => Message::Reference,
            Self::Kinematic => Message::Kinematic,
            Self::Torque(_) => Message::Torque,
            Self::Timing(_) | Self::TelemetryReady | Self::SummaryAck => Message::Timing,
            Self::Exits => Message::Exit,
            Self::Summary => Message::Summary,
            Self::Outcome => Message::Outcome,
            Self::Events => Message::Event,
            Self::Histograms => Message::Snapshot,
            Self::Clock => Message::Clock,
        }
    }

    /// Who publishes it: the one legitimate publisher of the topic in a run.
    pub fn publisher(self) -> Publisher {
        match self {
            Self::Sensors(_) | Self::Truth | Self::Summary => Publisher::Node(NodeKind::Plant),
            Self::Reference(_) | Self::Kinematic => Publisher::Node(NodeKind::Kinematic),
            Self::Torque(i) => Publisher::Node(NodeKind::Axle(i)),
            Self::Timing(TimingSource::Node(n)) => Publisher::Node(n),
            Self::Timing(TimingSource::OsBaseline)
            | Self::Events
            | Self::Histograms
            | Self::TelemetryReady
            | Self::SummaryAck => Publisher::Node(NodeKind::Telemetry),
            Self::Exits | Self::Outcome => Publisher::Supervisor,
            Self::Clock => Publisher::Bridge,
        }
    }

    /// The axle a per-axle topic belongs to.
    pub fn axle(self) -> Option<usize> {
        match self {
            Self::Sensors(i) | Self::Reference(i) | Self::Torque(i) => Some(i),
            _ => None,
        }
    }

    /// A bridge relays it between hosts: every shared-memory topic of a run but telemetry's
    /// progress, which only the plant of the same host waits on, and the clock, which is each
    /// host's own.
    pub fn relayed(self) -> bool {
        !matches!(
            self,
            Self::TelemetryReady | Self::Events | Self::Histograms | Self::Clock
        )
    }

    /// A recording has its channel only once it has a sample: `clock`, which only a host with a
    /// bridge has (a run on one host would show an empty topic).
    pub fn recorded_late(self) -> bool {
        self == Self::Clock
    }

    /// The sample's sequence number on this topic when a gap in it is a lost sample: the plant
    /// step on `sensors/<i>` and `truth` (every step has one), the cycle on `timing/<node>`.
    pub fn sequence(self, s: AnySample<'_>) -> Option<u64> {
        match (self, s) {
            (Self::Sensors(_), AnySample::Sensor(v)) => Some(v.step),
            (Self::Truth, AnySample::Truth(v)) => Some(v.step),
            (Self::Timing(_), AnySample::Timing(v)) => Some(v.cycle),
            _ => None,
        }
    }

    /// The first sequence number of [`Self::sequence`] (step 0, cycle 1).
    pub fn first_sequence(self) -> u64 {
        u64::from(matches!(self, Self::Timing(_)))
    }

    /// The shared-memory topics of an `n_axles` run that telemetry follows and records and the
    /// live view serves, in recording order: per-axle sensors, truth, references, the kinematic
    /// status, torques, each control node's timing, the supervisor's exits.
    pub fn of_run(n_axles: usize) -> Vec<Self> {
        let mut topics: Vec<Self> = (0..n_axles).map(Self::Sensors).collect();
        topics.push(Self::Truth);
        topics.extend((0..n_axles).map(Self::Reference));
        topics.push(Self::Kinematic);
        topics.extend((0..n_axles).map(Self::Torque));
        topics.extend(NodeKind::controls(n_axles).map(|n| Self::Timing(TimingSource::Node(n))));
        topics.push(Self::Exits);
        topics
    }
}

/// `topic` is one of those `patterns` select: any of them matches it, or there are none.
pub fn topic_selected(patterns: &[String], topic: &str) -> bool {
    patterns.is_empty() || patterns.iter().any(|p| topic_matches(p, topic))
}

/// `*` matches any run of characters, everything else itself.
pub fn topic_matches(pattern: &str, topic: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == topic,
        Some((head, rest)) => {
            let Some(tail) = topic.strip_prefix(head) else {
                return false;
            };
            (0..=tail.len())
                .filter(|i| tail.is_char_boundary(*i))
                .any(|i| topic_matches(rest, &tail[i..]))
        }
    }
}

/// The jsonschema of `cfmmr.Event` (topic `events`).
const EVENT_JSONSCHEMA: &str = r#"{"title":"cfmmr.Event","type":"object","properties":{"time_ns":{"type":"integer"},"kind":{"type":"string","enum":["overrun","safe_stop","recovered","manoeuvre","node_exit","rejected_input","stale_reference","fresh_reference"]},"node":{"type":"string"},"step":{"type":"integer"},"count":{"type":"integer"},"detail":{"type":"string"},"manoeuvre":{"type":"object"}},"required":["time_ns","kind","node","step","count","detail"]}"#;

/// The jsonschema of `cfmmr.TimingSnapshot` (topic `telemetry/histograms`).
const SNAPSHOT_JSONSCHEMA: &str = r##"{"title":"cfmmr.TimingSnapshot","type":"object","$defs":{"p":{"type":"object","properties":{"count":{"type":"integer"},"p50_us":{"type":"number"},"p90_us":{"type":"number"},"p99_us":{"type":"number"},"p99_9_us":{"type":"number"},"max_us":{"type":"number"}}}},"properties":{"time_ns":{"type":"integer"},"final":{"type":"boolean"},"nodes":{"type":"array","items":{"type":"object","properties":{"node":{"type":"string"},"wake_latency":{"$ref":"#/$defs/p"},"execution":{"$ref":"#/$defs/p"},"deadline_misses":{"type":"integer"},"skipped":{"type":"integer"},"data_age":{"$ref":"#/$defs/p"}}}},"data_age":{"$ref":"#/$defs/p"},"actuation_skew":{"$ref":"#/$defs/p"},"histograms":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"buckets":{"type":"array","items":{"type":"array","items":{"type":"integer"}}}}}},"topics":{"type":"array"}},"required":["time_ns","final","nodes","data_age","actuation_skew"]}"##;

/// The jsonschema of the run's outcome (topic `supervisor/outcome`).
const OUTCOME_JSONSCHEMA: &str = r#"{"title":"cfmmr.RunOutcome","type":"object","properties":{"outcome":{"type":"string","enum":["completed","interrupted","node_failed","recording_failed"]},"failure":{"type":["string","null"]},"failure_detected_ns":{"type":["integer","null"]}},"required":["outcome"]}"#;

/// The jsonschema of the run summary (topic `summary`): the object `simulate --json` prints.
const SUMMARY_JSONSCHEMA: &str = r#"{"title":"cfmmr.SimulationReport","type":"object","properties":{"final":{"type":"object"},"converged":{"type":"boolean"},"time_to_5cm_s":{"type":["number","null"]},"time_to_converge_s":{"type":["number","null"]},"max_speed_mps":{"type":"number"},"max_abs_curvature_per_m":{"type":"number"},"max_axle_speed_mps":{"type":"number"},"min_axle_speed_mps":{"type":"number"},"max_axle_abs_curvature_per_m":{"type":"number"},"bound_violations":{"type":"integer"},"axle_bound_violations":{"type":"integer"},"manoeuvres":{"type":"integer"},"manoeuvre_log":{"type":"array"},"steps":{"type":"integer"},"case":{"type":"integer"},"n_axles":{"type":"integer"},"duration_s":{"type":"number"},"counters":{"type":"object"}}}"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_of_a_run_parses_back_from_its_name() {
        let mut all = Topic::of_run(16);
        all.extend([
            Topic::Timing(TimingSource::OsBaseline),
            Topic::Summary,
            Topic::Outcome,
            Topic::Events,
            Topic::Histograms,
            Topic::TelemetryReady,
            Topic::SummaryAck,
            Topic::Clock,
        ]);
        for t in all {
            assert_eq!(Topic::parse(&t.name()), Some(t), "{}", t.name());
        }
        for (name, message) in [
            ("sensors/15", Message::Sensor),
            ("timing/axle2", Message::Timing),
            ("timing/os_baseline", Message::Timing),
            ("summary/ack", Message::Timing),
            ("supervisor/exits", Message::Exit),
            ("summary", Message::Summary),
            ("clock", Message::Clock),
        ] {
            assert_eq!(
                Topic::parse(name).map(Topic::message),
                Some(message),
                "{name}"
            );
        }
        for name in [
            "sensors/",
            "sensors/x",
            "torque/1/2",
            "timing/",
            "timing/a/b",
            "timing/axle0",
            "other",
        ] {
            assert_eq!(Topic::parse(name), None, "{name}");
        }
    }

    #[test]
    fn node_names_and_exit_codes_round_trip() {
        for n in [
            NodeKind::Plant,
            NodeKind::Kinematic,
            NodeKind::Axle(0),
            NodeKind::Axle(15),
            NodeKind::Telemetry,
            NodeKind::Live,
        ] {
            assert_eq!(NodeKind::parse(&n.name()), Some(n));
            if let Some(code) = n.exit_code() {
                assert_eq!(NodeKind::from_exit_code(code), n);
            }
        }
        assert_eq!(NodeKind::parse("axle01"), None);
    }

    #[test]
    fn every_message_has_its_schema() {
        for m in [
            Message::Sensor,
            Message::Truth,
            Message::Reference,
            Message::Kinematic,
            Message::Torque,
            Message::Timing,
            Message::Exit,
            Message::Clock,
            Message::Summary,
            Message::Outcome,
            Message::Event,
            Message::Snapshot,
        ] {
            assert!(
                !m.schema_name().is_empty() && !m.schema().is_empty(),
                "{m:?}"
            );
        }
        assert_eq!(Message::Torque.schema_name(), TorqueCommand::SCHEMA_NAME);
    }

    #[test]
    fn topic_patterns() {
        assert!(topic_matches("sensors/*", "sensors/0"));
        assert!(topic_matches("*", "truth"));
        assert!(topic_matches("truth", "truth"));
        assert!(!topic_matches("truth", "truth2"));
        assert!(topic_matches("timing/*e*", "timing/kinematic"));
        assert!(!topic_matches("torque/*", "sensors/0"));
        assert!(topic_matches("*/1", "torque/1"));
    }
}
