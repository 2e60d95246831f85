//! `cfmmr replay run.mcap`: republishes the recorded samples over iceoryx2 under a run prefix of
//! its own, with their recorded spacing (scaled by `--rate`), so that live nodes and viewers
//! consume them as they would a live run: a `cfmmr node axle` started against the replay's run
//! id runs from the replayed sensors and references.
//!
//! Only the wire topics are republished (the JSON events, snapshots and summary are not samples).
//! The send times are absolute (`clock_nanosleep` to the recorded offset from the first message),
//! so lateness does not accumulate; the report gives the percentiles of each message's lateness
//! against its intended time.
//!
//! The file is streamed, never loaded: a first pass finds the topics and the span of log time;
//! each pass of the replay then reads the file on a thread of its own, and the sender puts the
//! messages back in log-time order through a bounded reorder buffer ([`REORDER`] messages: the
//! file holds them in the order telemetry drained them, a few milliseconds apart at most).

use super::{RunLogError, recorded_config};
use crate::live::{LiveError, LiveSink};
use cfmmr_runtime::Config;
use cfmmr_runtime::ipc::claim::{Claim, ClaimError};
use cfmmr_runtime::ipc::{PortCreateError, Ports, Pub};
use cfmmr_runtime::node::report::LiveReport;
use cfmmr_runtime::rt;
use cfmmr_runtime::wire::topics::{WireVisitor, topic_selected};
use cfmmr_runtime::wire::{Topic, TruthSample, WireMessage};
use cfmmr_telemetry::read::{LogScan, read_log_while, read_log_with_progress};
use cfmmr_telemetry::timing::{LatencyHistogram, Percentiles};
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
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
    Live(#[from] LiveError),
    /// The run id is a live run's.
    #[error(transparent)]
    Claimed(#[from] ClaimError),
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
    /// Messages sent after one of a later log time: the file held them further out of order
    /// than the reorder buffer reaches (0 for any recording cfmmr writes).
    pub out_of_order: u64,
    /// Stopped by a signal before the end.
    pub interrupted: bool,
    /// What the live view served (`--live`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<LiveReport>,
}

/// A topic's publisher, whatever its message type: each recorded message goes to the one of its
/// topic.
trait Republish {
    /// Sends the recorded CDR payload; false if it does not decode as the topic's type.
    fn send(&mut self, data: &[u8]) -> bool;
    /// Connects subscribers that arrived since.
    fn refresh(&mut self);
}

impl<T: WireMessage> Republish for Pub<T> {
    fn send(&mut self, data: &[u8]) -> bool {
        T::from_cdr(data).map(|v| Pub::send(self, &v)).is_some()
    }
    fn refresh(&mut self) {
        Pub::refresh(self);
    }
}

/// Opens the publisher of a topic for the message type the visit is for.
struct OpenPub<'a> {
    ports: &'a Ports,
    topic: &'a str,
}

impl WireVisitor for OpenPub<'_> {
    type Output = Result<Box<dyn Republish>, PortCreateError>;
    fn visit<T: WireMessage>(self) -> Self::Output {
        Ok(Box::new(self.ports.publisher::<T>(self.topic)?))
    }
}

/// Messages the sender holds to put them back in log-time order (about a second of the scout).
const REORDER: usize = 1 << 14;

/// Messages read ahead of the sender.
const READ_AHEAD: usize = 1 << 12;

/// One recorded sample to send: its log time, its place in the file (ties keep file order), its
/// output, its payload.
type Recorded = (u64, u64, usize, Vec<u8>);

/// A recording readied for replay: one publisher per replayed topic, and the log time to replay.
struct Loaded {
    outs: Vec<Box<dyn Republish>>,
    /// Per output: its topic, its schema's name and text (for the live view).
    names: Vec<String>,
    schemas: Vec<(String, Vec<u8>)>,
    /// Per channel of the file: its output, if it is replayed.
    by_channel: BTreeMap<u16, Option<usize>>,
    /// The log time replayed: from the first message (plus `--start-offset-s`) to the last
    /// (or `--duration-s` later); `None` when nothing is to be replayed.
    window: Option<(u64, u64)>,
    scan: LogScan,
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

/// Reads `path` once, keeping no message: a publisher for every wire topic the options select,
/// and the span of their log times.
fn load(path: &Path, opts: &ReplayOptions, ports: &Ports) -> Result<Loaded, ReplayError> {
    let mut outs: Vec<Box<dyn Republish>> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let mut schemas: Vec<(String, Vec<u8>)> = Vec::new();
    let mut by_channel: BTreeMap<u16, Option<usize>> = BTreeMap::new();
    let mut span: Option<(u64, u64)> = None;
    let mut port_error = None;
    let scan = read_log_with_progress(
        path,
        |m| {
            let slot = by_channel.entry(m.channel.id).or_insert_with(|| {
                let name = &m.channel.topic;
                let message = Topic::parse(name)?.message();
                // Only the wire topics are republished, each as its schema says.
                if !topic_selected(&opts.topics, name)
                    || message.is_json()
                    || m.channel.message_encoding != "cdr"
                    || m.channel.schema_name != message.schema_name()
                {
                    return None;
                }
                let open = OpenPub { ports, topic: name };
                match message.visit_wire(open)? {
                    Ok(out) => {
                        outs.push(out);
                        names.push(name.clone());
                        schemas
                            .push((m.channel.schema_name.clone(), m.channel.schema_data.clone()));
                        Some(outs.len() - 1)
                    }
                    Err(e) => {
                        port_error.get_or_insert(e);
                        None
                    }
                }
            });
            if slot.is_some() {
                let t = m.log_time_ns;
                span = Some(span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
            }
        },
        |_, _| {},
    )
    .map_err(RunLogError::from)?;
    if let Some(e) = port_error {
        return Err(e.into());
    }
    let window = span.and_then(|(first, last)| {
        let from = first.saturating_add((opts.start_offset_s * 1e9) as u64);
        let to = opts
            .duration_s
            .map_or(last, |d| from.saturating_add((d * 1e9) as u64).min(last));
        (from <= to).then_some((from, to))
    });
    Ok(Loaded {
        outs,
        names,
        schemas,
        by_channel,
        window,
        scan,
    })
}

/// The error for a recording with nothing to replay.
fn nothing_to_replay(shown: &str, opts: &ReplayOptions, l: &Loaded) -> ReplayError {
    if l.outs.is_empty() && opts.topics.is_empty() && l.scan.damage.is_none() {
        return RunLogError::Foreign {
            path: shown.to_owned(),
            reason: format!(
                "none of its {} messages is on a cfmmr wire topic",
                l.scan.messages
            ),
        }
        .into();
    }
    ReplayError::Empty(format!(
        "{shown}: no recorded samples to replay{} ({} messages in the file{})",
        if opts.topics.is_empty() {
            String::new()
        } else {
            format!(" on the topics {:?}", opts.topics)
        },
        l.scan.messages,
        l.scan
            .damage
            .as_deref()
            .map_or(String::new(), |d| format!("; {d}"))
    ))
}

/// The live view of a replay (`--live`): every replayed topic declared, for the robot of the
/// recorded config.
fn serve_live(addr: &str, l: &Loaded) -> Result<LiveSink, ReplayError> {
    let config = match recorded_config(&l.scan) {
        Some(Ok(c)) => c,
        _ => Config::default(),
    };
    let mut sink = LiveSink::new(addr, &config)?;
    for (topic, (name, schema)) in l.names.iter().zip(&l.schemas) {
        sink.declare(topic, name, schema)?;
    }
    sink.listen()?;
    Ok(sink)
}

/// What the passes of a replay sent.
struct Sent {
    counts: Vec<u64>,
    lateness: LatencyHistogram,
    passes: u64,
    out_of_order: u64,
    interrupted: bool,
}

/// Sends every sample at its recorded offset from the start of the window (scaled by the rate),
/// pass after pass with `--loop`, each pass reading `path` again; `progress(done_s, span_s)`
/// about four times a second.
fn send_all(
    path: &Path,
    l: &mut Loaded,
    opts: &ReplayOptions,
    live: &mut Option<LiveSink>,
    stop: &AtomicBool,
    mut progress: impl FnMut(f64, f64),
) -> Sent {
    let (from, to) = l.window.unwrap_or_default();
    let span_ns = to - from;
    for o in &mut l.outs {
        o.refresh();
    }
    let mut sent = Sent {
        counts: vec![0u64; l.outs.len()],
        lateness: LatencyHistogram::new(),
        passes: 0,
        out_of_order: 0,
        interrupted: false,
    };
    // The reader thread's, while the sender holds the publishers.
    let by_channel = std::mem::take(&mut l.by_channel);
    loop {
        sent.passes += 1;
        let by_channel = &by_channel;
        let quit = AtomicBool::new(false);
        let (tx, rx) = crossbeam_channel::bounded::<Recorded>(READ_AHEAD);
        std::thread::scope(|scope| {
            scope.spawn(|| {
                let mut place = 0u64;
                let visit = |m: &cfmmr_telemetry::read::LogMessage<'_>| {
                    let Some(Some(out)) = by_channel.get(&m.channel.id) else {
                        return;
                    };
                    if !(from..=to).contains(&m.log_time_ns) {
                        return;
                    }
                    place += 1;
                    let r = (m.log_time_ns, place, *out, m.data.to_vec());
                    if tx.send(r).is_err() {
                        quit.store(true, Ordering::Relaxed);
                    }
                };
                let going = || !quit.load(Ordering::Relaxed) && !stop.load(Ordering::Relaxed);
                // A read error ends the pass where it happened; the first pass reported it.
                let _ = read_log_while(path, visit, |_, _| {}, going);
                drop(tx);
            });
            let pace = Pace {
                from,
                span_ns,
                start: rt::now_ns(),
                rate: opts.rate,
                stop,
            };
            send_pass(&rx, l, &pace, live, &mut sent, &mut progress);
            quit.store(true, Ordering::Relaxed);
            drop(rx);
        });
        progress(span_ns as f64 / 1e9, span_ns as f64 / 1e9);
        if sent.interrupted || !opts.looped {
            break;
        }
    }
    sent
}

/// The clock of one pass: the window's start in log time, its span, when the pass began, the
/// speed factor, and the flag that interrupts it.
struct Pace<'a> {
    from: u64,
    span_ns: u64,
    start: u64,
    rate: f64,
    stop: &'a AtomicBool,
}

/// One pass: the messages from `rx`, put back in log-time order, each sent at its time.
fn send_pass(
    rx: &crossbeam_channel::Receiver<Recorded>,
    l: &mut Loaded,
    pace: &Pace<'_>,
    live: &mut Option<LiveSink>,
    sent: &mut Sent,
    progress: &mut impl FnMut(f64, f64),
) {
    let is_truth: Vec<bool> = l.names.iter().map(|n| *n == Topic::Truth.name()).collect();
    let mut next_progress = pace.start;
    let mut held: BinaryHeap<Reverse<Recorded>> = BinaryHeap::with_capacity(REORDER + 1);
    let mut newest_sent = 0;
    loop {
        while held.len() < REORDER {
            match rx.recv() {
                Ok(r) => held.push(Reverse(r)),
                Err(_) => break,
            }
        }
        let Some(Reverse((log_time_ns, _, out, data))) = held.pop() else {
            return;
        };
        if pace.stop.load(Ordering::Relaxed) {
            sent.interrupted = true;
            return;
        }
        if log_time_ns < newest_sent {
            sent.out_of_order += 1;
        }
        newest_sent = newest_sent.max(log_time_ns);
        let offset = log_time_ns.saturating_sub(pace.from);
        if pace.rate > 0.0 {
            let due = pace.start + (offset as f64 / pace.rate) as u64;
            rt::sleep_until_ns(due);
            sent.lateness.record_ns(rt::now_ns().saturating_sub(due));
        }
        if l.outs[out].send(&data) {
            sent.counts[out] += 1;
        }
        if let Some(v) = live.as_mut() {
            v.log(out, log_time_ns, &data);
            if is_truth[out]
                && let Some(t) = TruthSample::from_cdr(&data)
            {
                v.on_truth(&t, log_time_ns);
            }
        }
        let now = rt::now_ns();
        if now >= next_progress {
            progress(offset as f64 / 1e9, pace.span_ns as f64 / 1e9);
            next_progress = now + 250_000_000;
            // A late subscriber (a node started after the replay) gets connected.
            for o in &mut l.outs {
                o.refresh();
            }
            if let Some(v) = live.as_mut() {
                v.note_clients();
            }
        }
    }
}

/// Replays `path` until its end (or, with `looped`, until `stop`); `progress(done_s, span_s)`
/// is called about four times a second, and `serving` with the live view's URL (`--live`) once
/// it listens.
pub fn replay(
    path: &Path,
    opts: &ReplayOptions,
    stop: &AtomicBool,
    progress: impl FnMut(f64, f64),
    serving: impl FnOnce(&str),
) -> Result<ReplayReport, ReplayError> {
    check(opts)?;
    // A replay publishes under a run id of its own: never a live run's.
    let _claim = Claim::run_id(&opts.run_id)?;
    // A 1 ns timer slack (SCHED_OTHER sleepers otherwise wake ~50 us late).
    let _ = rt::apply(&rt::RtRequest::default());
    let ports = Ports::new(&opts.run_id, &format!("cfmmr-{}-replay", opts.run_id))?;
    let shown = path.display().to_string();
    let mut loaded = load(path, opts, &ports)?;
    let Some((from, to)) = loaded.window else {
        return Err(nothing_to_replay(&shown, opts, &loaded));
    };
    let span_ns = to - from;
    let mut live = match &opts.live {
        Some(addr) => {
            let sink = serve_live(addr, &loaded)?;
            serving(sink.url());
            Some(sink)
        }
        None => None,
    };
    let began = rt::now_ns();
    let sent = send_all(path, &mut loaded, opts, &mut live, stop, progress);
    let mut topics = BTreeMap::new();
    for (name, c) in loaded.names.iter().zip(&sent.counts) {
        *topics.entry(name.clone()).or_insert(0) += c;
    }
    Ok(ReplayReport {
        file: shown,
        run_id: opts.run_id.clone(),
        rate: opts.rate,
        messages: sent.counts.iter().sum(),
        topics,
        passes: sent.passes,
        log_span_s: span_ns as f64 / 1e9,
        wall_s: (rt::now_ns() - began) as f64 / 1e9,
        lateness: sent.lateness.percentiles(),
        out_of_order: sent.out_of_order,
        interrupted: sent.interrupted,
        live: live.map(LiveSink::finish),
    })
}
