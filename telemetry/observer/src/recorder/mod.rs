//! The telemetry process of a run (`cfmmr node telemetry`): it follows every topic of the table
//! with queue subscribers of its own (beside the control loops' latest-value ones, so it never
//! slows a loop), keeps the timing histograms and finds the events, runs the OS baseline probe
//! beside the nodes in real time, and records everything to MCAP through a writer thread.
//!
//! In lockstep the plant keeps within reach of telemetry's progress (`telemetry/ready`) and the
//! recorder's queue waits for room, so a lockstep run loses nothing; in real time nothing waits
//! on telemetry and a full queue is a counted drop. The loop allocates only when an event
//! happens or a snapshot is due (once a second), never per sample.

mod baseline;
mod channels;
mod follow;
mod queue;
mod writer;

use crate::observe::{Event, Observers};
use cfmmr_runtime::config::RecordOnError;
use cfmmr_runtime::ipc::{PortCreateError, Pub, Sub};
use cfmmr_runtime::node::report::{
    LoopStats, RecordingReport, TelemetryDetail, TelemetryNodeReport, TelemetryReport, TopicStats,
};
use cfmmr_runtime::node::roster::Origins;
use cfmmr_runtime::node::{DriveMode, NodeRunError, RunArgs};
use cfmmr_runtime::rt::{self, RtGranted, RtRequest};
use cfmmr_runtime::wire::{LoopTiming, NodeKind, TextBlob, TimingSource, Topic};
use channels::OwnChannels;
use follow::Follow;
use queue::{Rec, Sink};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;
use thiserror::Error;

/// How often the telemetry loop drains its subscribers in real-time mode.
const TELEMETRY_POLL: Duration = Duration::from_millis(5);

/// How often a recording gets a histogram snapshot.
const SNAPSHOT_PERIOD_NS: u64 = 1_000_000_000;

/// Why the telemetry process could not run.
#[derive(Debug, Error)]
pub enum TelemetryRunError {
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// Installing the signal handlers failed.
    #[error("cannot install signal handlers: {0}")]
    Signals(std::io::Error),
    /// The recording could not be started (`record.on_error = "stop"`).
    #[error("recording: {}", .0.error.as_deref().unwrap_or("failed"))]
    Record(RecordingReport),
    /// The run's roster could not be read.
    #[error(transparent)]
    Node(#[from] NodeRunError),
}

impl TelemetryRunError {
    /// The recording that could not begin, when that is why.
    pub fn recording(&self) -> Option<&RecordingReport> {
        match self {
            Self::Record(r) => Some(r),
            _ => None,
        }
    }
}

/// The OS baseline probe's thread and what it measured.
struct Baseline {
    rx: crossbeam_channel::Receiver<LoopTiming>,
    /// `timing/os_baseline`, for the live view.
    publisher: Pub<LoopTiming>,
    thread: Option<JoinHandle<RtGranted>>,
    stop: Arc<AtomicBool>,
    index: usize,
    stats: TopicStats,
}

/// The telemetry loop's state.
struct Telemetry {
    followed: Vec<Box<dyn Follow>>,
    observers: Observers,
    /// Events found, and those the recording's queue had no room for.
    events: u64,
    events_dropped: u64,
    summary_sub: Sub<TextBlob>,
    /// The supervisor's verdict on the run (`supervisor/outcome`).
    outcome_sub: Sub<TextBlob>,
    /// The acknowledgement of the plant's summary: `cycle` counts the summaries received.
    summary_ack: Pub<LoopTiming>,
    summaries: u64,
    sink: Option<Sink>,
    own: OwnChannels,
    baseline: Option<Baseline>,
    /// The writer could not write (a full disk, an I/O error).
    write_failed: Arc<AtomicBool>,
    /// The recording that could not begin (`record.on_error = "continue"`).
    not_begun: Option<RecordingReport>,
}

impl Telemetry {
    /// Takes in everything waiting on every topic.
    fn drain(&mut self) {
        let Self {
            followed,
            observers,
            sink,
            own,
            events,
            events_dropped,
            ..
        } = self;
        let sink = sink.as_ref();
        let mut emit = |e: Event| {
            *events += 1;
            if let (Some(sink), Some(channel)) = (sink, own.events) {
                let text = serde_json::to_string(&e).unwrap_or_default();
                if !sink.push(Rec::Json {
                    channel,
                    log_time_ns: e.time_ns,
                    text: &text,
                }) {
                    *events_dropped += 1;
                }
            }
        };
        for f in followed.iter_mut() {
            f.drain(&mut |t, s| observers.on(t, s, &mut emit), sink);
        }
        if let Some(b) = self.baseline.as_mut() {
            baseline::drain_baseline(b, &mut observers.timing, sink, own.baseline);
        }
        let (ack, summaries) = (&mut self.summary_ack, &mut self.summaries);
        self.summary_sub.drain(|b| {
            *summaries += 1;
            ack.send(&LoopTiming {
                cycle: *summaries,
                ..LoopTiming::default()
            });
            if let (Some(sink), Some(channel)) = (sink, own.summary) {
                // The run is ending: wait for room rather than lose the summary.
                sink.push_waiting(Rec::Json {
                    channel,
                    log_time_ns: b.stamp_ns,
                    text: b.as_str(),
                });
            }
        });
        self.outcome_sub.drain(|b| {
            if let (Some(sink), Some(channel)) = (sink, own.outcome) {
                sink.push_waiting(Rec::Json {
                    channel,
                    log_time_ns: b.stamp_ns,
                    text: b.as_str(),
                });
            }
        });
        // One wake-up of the writer for all this cycle queued.
        if let Some(sink) = sink {
            sink.wake();
        }
    }

    /// A histogram snapshot into the recording; a final one carries the per-topic counts.
    fn snapshot(&self, topics: Option<Vec<TopicStats>>) {
        let (Some(sink), Some(channel)) = (self.sink.as_ref(), self.own.snapshots) else {
            return;
        };
        let now = rt::now_ns();
        let is_final = topics.is_some();
        let text =
            serde_json::to_string(&self.observers.timing.snapshot(now, topics)).unwrap_or_default();
        let r = Rec::Json {
            channel,
            log_time_ns: now,
            text: &text,
        };
        if is_final {
            // The loop is over: wait for room rather than lose the final snapshot.
            sink.push_waiting(r);
        } else {
            sink.push(r);
        }
    }

    /// Stops the OS baseline probe and takes in its last cycles; what the OS granted it.
    fn stop_baseline(&mut self) -> Option<RtGranted> {
        let b = self.baseline.as_mut()?;
        b.stop.store(true, Ordering::Relaxed);
        let granted = b.thread.take().and_then(|h| h.join().ok());
        baseline::drain_baseline(
            b,
            &mut self.observers.timing,
            self.sink.as_ref(),
            self.own.baseline,
        );
        granted
    }

    /// The newest plant step telemetry has taken in.
    fn progress(&self) -> u64 {
        self.followed
            .iter()
            .find(|f| f.topic() == Topic::Truth)
            .and_then(|f| f.last())
            .unwrap_or(0)
    }

    /// Every topic's counts, in the table's order, the OS baseline's after them.
    fn topics(&self) -> Vec<TopicStats> {
        let mut topics: Vec<TopicStats> = Vec::with_capacity(self.followed.len() + 1);
        let (exits, rest): (Vec<_>, Vec<_>) = self
            .followed
            .iter()
            .partition(|f| f.topic() == Topic::Exits);
        // A topic recorded once it has a sample is reported once it has one too.
        let had = |s: &TopicStats| s.received + s.forged > 0;
        topics.extend(
            rest.iter()
                .filter(|f| !f.topic().recorded_late() || had(f.stats()))
                .map(|f| f.stats().clone()),
        );
        if let Some(b) = &self.baseline {
            topics.push(b.stats.clone());
        }
        topics.extend(exits.iter().map(|f| f.stats().clone()));
        topics
    }
}

/// What [`open`] gives: the loop's state, the writer thread, and the result of stepping back.
type Opened = (
    Telemetry,
    Option<JoinHandle<RecordingReport>>,
    Result<(), String>,
);

/// Opens every followed topic, the summary's ports, the probe and the recording. The probe
/// starts at the nodes' scheduling; then, in real time, this thread steps back (nice), and the
/// writer thread it spawns inherits that, so that under SCHED_OTHER the control loops win the
/// CPU. (In lockstep the plant waits on telemetry's progress: no stepping back there.)
fn open(
    run: &RunArgs,
    ports: &cfmmr_runtime::ipc::Ports,
    record: Option<&Path>,
) -> Result<Opened, TelemetryRunError> {
    let c = &run.config;
    let n = c.robot.n_axles;
    let with_baseline = run.mode == DriveMode::Realtime && c.realtime.os_baseline;
    let observers = Observers::new(n, with_baseline);
    let origins = Origins::of(run)?;
    let mut followed = Vec::new();
    let mut late = Vec::new();
    // The run's topics, and this host's bridge's clock estimates when a bridge runs.
    for topic in Topic::of_run(n).into_iter().chain([Topic::Clock]) {
        let m = topic.message();
        if let Some(f) = follow::follow(ports, topic, origins.of_topic(topic), followed.len()) {
            followed.push(f?);
            late.push((topic.name(), m.schema_name(), m.schema()));
        }
    }
    let text_input = |topic: Topic| {
        let mut sub = ports.queue_subscriber::<TextBlob>(&topic.name())?;
        sub.restrict_to(origins.of_topic(topic));
        Ok::<_, PortCreateError>(sub)
    };
    let summary_sub = text_input(Topic::Summary)?;
    let summary_ack = ports.publisher::<LoopTiming>(&Topic::SummaryAck.name())?;
    let outcome_sub = text_input(Topic::Outcome)?;
    let baseline_pub = match with_baseline {
        true => {
            Some(ports.publisher::<LoopTiming>(&Topic::Timing(TimingSource::OsBaseline).name())?)
        }
        false => None,
    };
    let baseline = baseline_pub.map(|publisher| {
        let stop = Arc::new(AtomicBool::new(false));
        let (rx, thread) = baseline::start_baseline(run, &stop);
        Baseline {
            rx,
            publisher,
            thread: Some(thread),
            stop,
            index: observers.sources.len() - 1,
            stats: TopicStats {
                topic: Topic::Timing(TimingSource::OsBaseline).name(),
                ..TopicStats::default()
            },
        }
    });
    let nice = match run.mode {
        DriveMode::Realtime => rt::set_nice(c.realtime.telemetry_nice),
        DriveMode::Lockstep => Ok(()),
    };
    // Recording: channels added here, then the recorder moves to its writer thread, fed through
    // a bounded queue so that a slow disk never slows this loop (a full queue counts a drop).
    let (mut sink, mut own, mut writer) = (None, OwnChannels::default(), None);
    let write_failed = Arc::new(AtomicBool::new(false));
    let mut not_begun = None;
    if let Some(path) = record {
        match channels::create(path, run, &mut followed, with_baseline) {
            Ok((rec, channels, scene, clock)) => {
                own = channels;
                let bytes = c.record.queue_len as usize * queue::BYTES_PER_RECORD;
                let (s, source) = queue::queue(bytes, run.mode == DriveMode::Lockstep);
                let path = path.display().to_string();
                let flush = (c.record.flush_ms > 0)
                    .then(|| Duration::from_millis(u64::from(c.record.flush_ms)));
                let late = writer::LateChannels::new(late);
                let failed = Arc::clone(&write_failed);
                let thread = std::thread::spawn(move || {
                    writer::write_records(rec, source, path, flush, (late, scene, clock), &failed)
                });
                s.wake_up(thread.thread().clone());
                (sink, writer) = (Some(s), Some(thread));
            }
            Err(e) => {
                let failed = RecordingReport {
                    path: path.display().to_string(),
                    messages: 0,
                    bytes: 0,
                    error: Some(e.to_string()),
                    unwritten: 0,
                };
                if c.record.on_error == RecordOnError::Stop {
                    return Err(TelemetryRunError::Record(failed));
                }
                // The run goes on unrecorded; the report says why.
                not_begun = Some(failed);
            }
        }
    }
    let t = Telemetry {
        followed,
        observers,
        events: 0,
        events_dropped: 0,
        summary_sub,
        outcome_sub,
        summary_ack,
        summaries: 0,
        sink,
        own,
        baseline,
        write_failed,
        not_begun,
    };
    Ok((t, writer, nice))
}

/// Runs the telemetry process until stopped; with `record`, records the run to that MCAP file.
pub fn run(run: &RunArgs, record: Option<&Path>) -> Result<TelemetryNodeReport, TelemetryRunError> {
    let stop = rt::stop_on_signals().map_err(TelemetryRunError::Signals)?;
    let mut granted = rt::apply(&RtRequest::default());
    let ports = run.ports(NodeKind::Telemetry)?;
    let (mut t, writer, nice) = open(run, &ports, record)?;
    // Every subscriber is up: tell the plant it may start (it waits for this, so nothing of the
    // run's first steps is missed).
    let mut ready = ports.publisher::<LoopTiming>(&Topic::TelemetryReady.name())?;
    ready.send(&LoopTiming::default());
    // Lockstep runs faster than real time and the plant waits on telemetry's progress: poll
    // often. In real time, waking less often costs the machine less (queues hold 512 samples).
    let poll = match run.mode {
        DriveMode::Lockstep => Duration::from_millis(1),
        DriveMode::Realtime => TELEMETRY_POLL,
    };
    let mut cycles = 0u64;
    let mut last_snapshot_ns = rt::now_ns();
    // A recording that fails ends telemetry's part early when the run must stop for it.
    let stop_on_error = run.config.record.on_error == RecordOnError::Stop;
    let mut completed = true;
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        t.drain();
        cycles += 1;
        if stopping {
            break;
        }
        if stop_on_error && t.write_failed.load(Ordering::Relaxed) {
            completed = false;
            break;
        }
        let now = rt::now_ns();
        if now - last_snapshot_ns >= SNAPSHOT_PERIOD_NS {
            last_snapshot_ns = now;
            t.snapshot(None);
        }
        // Progress: a lockstep plant keeps within reach of it.
        ready.send(&LoopTiming {
            cycle: cycles,
            step: t.progress(),
            ..LoopTiming::default()
        });
        std::thread::sleep(poll);
    }
    let os_baseline_rt = t.stop_baseline();
    let topics = t.topics();
    t.snapshot(Some(topics.clone()));
    // Closing the queue ends the writer thread, which finalises the file.
    drop(t.sink.take());
    let recording = writer.and_then(|w| w.join().ok()).or(t.not_begun.take());
    if let Err(w) = nice {
        granted.warnings.push(w);
    }
    let o = &t.observers;
    let telemetry = TelemetryReport {
        nodes: o.timing.nodes(),
        data_age: o.timing.data_age(),
        actuation_skew: o.timing.actuation_skew(),
        topics,
        events: t.events,
        events_dropped: t.events_dropped,
        os_baseline_rt,
        recording,
    };
    Ok(TelemetryNodeReport {
        node: NodeKind::Telemetry.name(),
        stats: LoopStats {
            loops: cycles,
            last_step: t.progress(),
            cpu_s: rt::process_cpu_s(),
            ..LoopStats::default()
        },
        rt: granted,
        completed,
        detail: TelemetryDetail { telemetry },
    })
}
