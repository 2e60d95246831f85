//! `cfmmr replay run.mcap`: republishes the recorded samples over iceoryx2 under a run prefix of
//! its own, with their recorded spacing (scaled by `--rate`), so that live nodes and viewers
//! consume them as they would a live run: a `cfmmr node axle` started against the replay's run
//! id runs from the replayed sensors and references.
//!
//! Only the wire topics are republished (the JSON events, snapshots and summary are not samples).
//! The send times are absolute (`clock_nanosleep` to the recorded offset from the first message),
//! so lateness does not accumulate; the report gives the percentiles of each message's lateness
//! against its intended time.

use crate::ports::{PortCreateError, Ports, Pub};
use crate::rt;
use crate::runlog::RunLogError;
use crate::wire::{
    AxleReferenceMsg, KinematicStatus, LoopTiming, NodeExit, SensorSample, TorqueCommand,
    TruthSample, WireMessage,
};
use cfmmr_telemetry::read::read_log_with_progress;
use cfmmr_telemetry::timing::{LatencyHistogram, Percentiles};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use thiserror::Error;

/// What to replay and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// Speed factor: 1 is the recorded pace, 2 twice as fast, 0 as fast as possible.
    pub rate: f64,
    /// Start over at the end, until stopped.
    pub looped: bool,
    /// Topic patterns (`*` matches any run of characters); empty: every wire topic.
    pub topics: Vec<String>,
    /// Skip this much of the recording first (s of log time).
    pub start_offset_s: f64,
    /// Replay at most this much of it (s of log time).
    pub duration_s: Option<f64>,
    /// The run id to publish under (`cfmmr/<run_id>/...`).
    pub run_id: String,
    /// Also serve the samples to Foxglove on this `HOST:PORT` as they are sent.
    pub live: Option<String>,
}

/// Replaying failed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The recording could not be read.
    #[error(transparent)]
    Log(#[from] RunLogError),
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// An option is out of range.
    #[error("{key} = {value} {allowed}")]
    Invalid {
        /// The flag.
        key: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        allowed: &'static str,
    },
    /// Nothing to replay.
    #[error("{0}")]
    Empty(String),
    /// The live server could not start.
    #[error(transparent)]
    Live(#[from] crate::live::LiveError),
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    /// The file.
    pub file: String,
    /// The run id it published under.
    pub run_id: String,
    /// The speed factor.
    pub rate: f64,
    /// Messages sent.
    pub messages: u64,
    /// Messages sent per topic.
    pub topics: BTreeMap<String, u64>,
    /// Passes over the recording (more than one with `--loop`).
    pub passes: u64,
    /// Log time covered by one pass (s).
    pub log_span_s: f64,
    /// Wall time the replay took (s).
    pub wall_s: f64,
    /// Lateness of each send against its intended time (real pace only).
    pub lateness: Percentiles,
    /// Stopped by a signal before the end.
    pub interrupted: bool,
    /// What the live view served (`--live`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<crate::live::LiveReport>,
}

/// One publisher per wire type; each recorded message goes to the one of its schema.
enum Out {
    Sensor(Pub<SensorSample>),
    Truth(Pub<TruthSample>),
    Reference(Pub<AxleReferenceMsg>),
    Kinematic(Pub<KinematicStatus>),
    Torque(Pub<TorqueCommand>),
    Timing(Pub<LoopTiming>),
    Exit(Pub<NodeExit>),
}

impl Out {
    fn for_schema(
        ports: &Ports,
        topic: &str,
        schema: &str,
    ) -> Result<Option<Self>, PortCreateError> {
        Ok(Some(match schema {
            s if s == SensorSample::SCHEMA_NAME => Self::Sensor(ports.publisher(topic)?),
            s if s == TruthSample::SCHEMA_NAME => Self::Truth(ports.publisher(topic)?),
            s if s == AxleReferenceMsg::SCHEMA_NAME => Self::Reference(ports.publisher(topic)?),
            s if s == KinematicStatus::SCHEMA_NAME => Self::Kinematic(ports.publisher(topic)?),
            s if s == TorqueCommand::SCHEMA_NAME => Self::Torque(ports.publisher(topic)?),
            s if s == LoopTiming::SCHEMA_NAME => Self::Timing(ports.publisher(topic)?),
            s if s == NodeExit::SCHEMA_NAME => Self::Exit(ports.publisher(topic)?),
            _ => return Ok(None),
        }))
    }

    /// Sends the recorded CDR payload; false if it does not decode as this type.
    fn send(&mut self, data: &[u8]) -> bool {
        fn go<T: WireMessage + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
            p: &mut Pub<T>,
            data: &[u8],
        ) -> bool {
            T::from_cdr(data).map(|v| p.send(&v)).is_some()
        }
        match self {
            Self::Sensor(p) => go(p, data),
            Self::Truth(p) => go(p, data),
            Self::Reference(p) => go(p, data),
            Self::Kinematic(p) => go(p, data),
            Self::Torque(p) => go(p, data),
            Self::Timing(p) => go(p, data),
            Self::Exit(p) => go(p, data),
        }
    }

    fn refresh(&mut self) {
        match self {
            Self::Sensor(p) => p.refresh(),
            Self::Truth(p) => p.refresh(),
            Self::Reference(p) => p.refresh(),
            Self::Kinematic(p) => p.refresh(),
            Self::Torque(p) => p.refresh(),
            Self::Timing(p) => p.refresh(),
            Self::Exit(p) => p.refresh(),
        }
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

/// One recorded sample to send.
struct Recorded {
    log_time_ns: u64,
    out: usize,
    data: Vec<u8>,
}

fn check(opts: &ReplayOptions) -> Result<(), ReplayError> {
    let bad = |key, value: f64, allowed| ReplayError::Invalid {
        key,
        value: value.to_string(),
        allowed,
    };
    if !(opts.rate.is_finite() && (0.0..=1000.0).contains(&opts.rate)) {
        return Err(bad(
            "--rate",
            opts.rate,
            "must be in [0, 1000] (0: as fast as possible)",
        ));
    }
    if !(opts.start_offset_s.is_finite() && opts.start_offset_s >= 0.0) {
        return Err(bad("--start-offset-s", opts.start_offset_s, "must be >= 0"));
    }
    if let Some(d) = opts.duration_s
        && !(d.is_finite() && d > 0.0)
    {
        return Err(bad("--duration-s", d, "must be > 0"));
    }
    Ok(())
}

/// Replays `path` until its end (or, with `looped`, until `stop`); `progress(done_s, span_s)`
/// is called about four times a second.
pub fn replay(
    path: &Path,
    opts: &ReplayOptions,
    stop: &AtomicBool,
    mut progress: impl FnMut(f64, f64),
) -> Result<ReplayReport, ReplayError> {
    check(opts)?;
    // A 1 ns timer slack (SCHED_OTHER sleepers otherwise wake ~50 us late).
    let _ = rt::apply(&rt::RtRequest::default());
    let ports = Ports::new(&opts.run_id, &format!("cfmmr-{}-replay", opts.run_id))?;
    let mut outs: Vec<Out> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    // Per output: its schema's name and text, for the live view.
    let mut schemas: Vec<(String, Vec<u8>)> = Vec::new();
    let mut by_channel: BTreeMap<u16, Option<usize>> = BTreeMap::new();
    let mut samples: Vec<Recorded> = Vec::new();
    let mut port_error = None;
    let shown = path.display().to_string();
    let scan = read_log_with_progress(
        path,
        |m| {
            let slot = by_channel.entry(m.channel.id).or_insert_with(|| {
                let topic = &m.channel.topic;
                if !topic_selected(&opts.topics, topic) || m.channel.message_encoding != "cdr" {
                    return None;
                }
                match Out::for_schema(&ports, topic, &m.channel.schema_name) {
                    Ok(Some(out)) => {
                        outs.push(out);
                        names.push(topic.clone());
                        schemas
                            .push((m.channel.schema_name.clone(), m.channel.schema_data.clone()));
                        Some(outs.len() - 1)
                    }
                    Ok(None) => None,
                    Err(e) => {
                        port_error.get_or_insert(e);
                        None
                    }
                }
            });
            if let Some(out) = *slot {
                samples.push(Recorded {
                    log_time_ns: m.log_time_ns,
                    out,
                    data: m.data.to_vec(),
                });
            }
        },
        |_, _| {},
    )
    .map_err(RunLogError::from)?;
    if let Some(e) = port_error {
        return Err(e.into());
    }
    // Send in log-time order (the file holds them in the order telemetry drained them).
    samples.sort_by_key(|s| s.log_time_ns);
    let first = samples.first().map_or(0, |s| s.log_time_ns);
    let from = first + (opts.start_offset_s * 1e9) as u64;
    let to = opts
        .duration_s
        .map_or(u64::MAX, |d| from.saturating_add((d * 1e9) as u64));
    samples.retain(|s| (from..=to).contains(&s.log_time_ns));
    if outs.is_empty() && opts.topics.is_empty() && scan.damage.is_none() {
        return Err(RunLogError::Foreign {
            path: shown,
            reason: format!(
                "none of its {} messages is on a cfmmr wire topic",
                scan.messages
            ),
        }
        .into());
    }
    let Some(window_start) = samples.first().map(|s| s.log_time_ns) else {
        return Err(ReplayError::Empty(format!(
            "{shown}: no recorded samples to replay{} ({} messages in the file{})",
            if opts.topics.is_empty() {
                String::new()
            } else {
                format!(" on the topics {:?}", opts.topics)
            },
            scan.messages,
            scan.damage
                .as_deref()
                .map_or(String::new(), |d| format!("; {d}"))
        )));
    };
    let span_ns = samples.last().map_or(0, |s| s.log_time_ns) - window_start;
    let mut live = match &opts.live {
        Some(addr) => {
            let config = match crate::runlog::recorded_config(&scan) {
                Some(Ok(c)) => c,
                _ => crate::Config::default(),
            };
            let mut sink = crate::live::LiveSink::start(addr, &config)?;
            for (topic, (name, schema)) in names.iter().zip(&schemas) {
                sink.declare(topic, name, schema)?;
            }
            eprintln!("cfmmr replay: serving to Foxglove at {}", sink.url());
            Some(sink)
        }
        None => None,
    };
    let is_truth: Vec<bool> = names.iter().map(|n| n == "truth").collect();
    for o in &mut outs {
        o.refresh();
    }
    let mut lateness = LatencyHistogram::new();
    let mut counts = vec![0u64; outs.len()];
    let (mut passes, mut interrupted) = (0u64, false);
    let began = rt::now_ns();
    'passes: loop {
        passes += 1;
        let pass_start = rt::now_ns();
        let mut next_progress = pass_start;
        for s in &samples {
            if stop.load(Ordering::Relaxed) {
                interrupted = true;
                break 'passes;
            }
            let offset = s.log_time_ns - window_start;
            if opts.rate > 0.0 {
                let due = pass_start + (offset as f64 / opts.rate) as u64;
                rt::sleep_until_ns(due);
                lateness.record_ns(rt::now_ns().saturating_sub(due));
            }
            if outs[s.out].send(&s.data) {
                counts[s.out] += 1;
            }
            if let Some(l) = live.as_mut() {
                l.log(s.out, s.log_time_ns, &s.data);
                if is_truth[s.out]
                    && let Some(t) = TruthSample::from_cdr(&s.data)
                {
                    l.on_truth(&t);
                }
            }
            let now = rt::now_ns();
            if now >= next_progress {
                progress(offset as f64 / 1e9, span_ns as f64 / 1e9);
                next_progress = now + 250_000_000;
                // A late subscriber (a node started after the replay) gets connected.
                for o in &mut outs {
                    o.refresh();
                }
                if let Some(l) = live.as_mut() {
                    l.note_clients();
                }
            }
        }
        progress(span_ns as f64 / 1e9, span_ns as f64 / 1e9);
        if !opts.looped {
            break;
        }
    }
    let mut topics = BTreeMap::new();
    for (name, c) in names.iter().zip(&counts) {
        *topics.entry(name.clone()).or_insert(0) += c;
    }
    Ok(ReplayReport {
        file: shown,
        run_id: opts.run_id.clone(),
        rate: opts.rate,
        messages: counts.iter().sum(),
        topics,
        passes,
        log_span_s: span_ns as f64 / 1e9,
        wall_s: (rt::now_ns() - began) as f64 / 1e9,
        lateness: lateness.percentiles(),
        interrupted,
        live: live.map(crate::live::LiveSink::finish),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
