//! The live node of `launch --live` (`cfmmr node live`): a process of its own that follows every
//! topic of the run like telemetry does, so the control loops never wait on a viewer, and serves
//! it to Foxglove until stopped: every wire topic (the OS baseline's timing too, which telemetry
//! publishes), the events and histogram snapshots it derives as telemetry does (the same
//! [`Observers`]), the plant's summary and the supervisor's outcome, each message at its log time
//! on the wall clock (the recording's [`LogClock`]).

use super::{LiveError, LiveSink};
use crate::observe::{Event, LogClock, Observers};
use cfmmr_runtime::ipc::{Origin, PortCreateError, Ports, Sub};
use cfmmr_runtime::node::report::{LiveDetail, LiveNodeReport, LoopStats};
use cfmmr_runtime::node::roster::Origins;
use cfmmr_runtime::node::{DriveMode, NodeRunError, RunArgs};
use cfmmr_runtime::rt::{self, RtRequest};
use cfmmr_runtime::wire::topics::WireVisitor;
use cfmmr_runtime::wire::{AnySample, NodeKind, TextBlob, TimingSource, Topic, WireMessage};
use std::sync::atomic::Ordering;
use std::time::Duration;
use thiserror::Error;

/// Why the live node could not run.
#[derive(Debug, Error)]
pub enum LiveRunError {
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// Installing the signal handlers failed.
    #[error("cannot install signal handlers: {0}")]
    Signals(std::io::Error),
    /// The server could not start.
    #[error("live view: {0}")]
    Live(#[from] LiveError),
    /// The run's roster could not be read.
    #[error(transparent)]
    Node(#[from] NodeRunError),
}

/// One followed topic of the live node, whatever its message type.
trait Forward {
    /// Logs every waiting sample on the topic's channel at its log time on `clock` (truth also
    /// updates the scene), and hands each to `on`.
    fn drain(
        &mut self,
        live: &mut LiveSink,
        clock: &mut LogClock,
        on: &mut dyn FnMut(Topic, AnySample<'_>),
    );
    /// The topic.
    fn topic(&self) -> Topic;
}

/// One followed topic of message type `T`: its queue subscriber and its channel.
struct Forwarded<T: WireMessage> {
    topic: Topic,
    sub: Sub<T>,
    channel: usize,
}

impl<T: WireMessage> Forward for Forwarded<T> {
    fn drain(
        &mut self,
        live: &mut LiveSink,
        clock: &mut LogClock,
        on: &mut dyn FnMut(Topic, AnySample<'_>),
    ) {
        let (channel, topic) = (self.channel, self.topic);
        self.sub.drain_checked(|genuine, v| {
            // The live view shows the run, not what others publish on its topics.
            if !genuine {
                return;
            }
            let any = v.any();
            let log_time = clock.log_time(any.stamp_ns(), any.sim_time_ns());
            live.log_message(channel, log_time, v);
            if let AnySample::Truth(t) = any {
                live.on_truth(t, log_time);
            }
            on(topic, any);
        });
    }

    fn topic(&self) -> Topic {
        self.topic
    }
}

/// What the live view serves besides the wire topics, as JSON: the events and histogram
/// snapshots it derives, the plant's summary and the supervisor's outcome.
struct Derived {
    observers: Observers,
    found: Vec<Event>,
    events: usize,
    histograms: usize,
    /// The text topics (`summary`, `supervisor/outcome`) and their channels.
    texts: Vec<(Sub<TextBlob>, usize)>,
    last_snapshot_ns: u64,
}

impl Derived {
    fn open(run: &RunArgs, ports: &Ports, live: &mut LiveSink) -> Result<Self, LiveRunError> {
        let c = &run.config;
        let json = |live: &mut LiveSink, topic: Topic| {
            let m = topic.message();
            live.declare_json(&topic.name(), m.schema_name(), m.schema())
        };
        let origins = Origins::of(run)?;
        let mut texts = Vec::new();
        for topic in [Topic::Summary, Topic::Outcome] {
            let mut sub = ports.queue_subscriber::<TextBlob>(&topic.name())?;
            sub.restrict_to(origins.of_topic(topic));
            texts.push((sub, json(live, topic)?));
        }
        let with_baseline = run.mode == DriveMode::Realtime && c.realtime.os_baseline;
        Ok(Self {
            observers: Observers::new(c.robot.n_axles, with_baseline),
            found: Vec::new(),
            events: json(live, Topic::Events)?,
            histograms: json(live, Topic::Histograms)?,
            texts,
            last_snapshot_ns: rt::now_ns(),
        })
    }

    /// Drains every followed topic into the view, the events found on the way, the text topics,
    /// and a histogram snapshot every [`SNAPSHOT_PERIOD_NS`] (or now, when `last`).
    fn drain(
        &mut self,
        forwards: &mut [Box<dyn Forward>],
        live: &mut LiveSink,
        clock: &mut LogClock,
        timing_first: bool,
        last: bool,
    ) {
        let (observers, found) = (&mut self.observers, &mut self.found);
        let mut on = |t: Topic, s: AnySample<'_>| observers.on(t, s, &mut |e| found.push(e));
        // A client that falls behind has its queue fill up, and the server then takes what is
        // logged first after it drains: every other poll the timing topics go first, so that no
        // topic is starved by a fixed order.
        for first in [true, false] {
            for f in forwards.iter_mut() {
                let timing = matches!(f.topic(), Topic::Timing(_));
                if (timing == timing_first) == first {
                    f.drain(live, clock, &mut on);
                }
            }
        }
        for e in self.found.drain(..) {
            let text = serde_json::to_string(&e).unwrap_or_default();
            live.log(
                self.events,
                clock.log_time(e.time_ns, None),
                text.as_bytes(),
            );
        }
        for (sub, channel) in &mut self.texts {
            sub.drain(|b| {
                live.log(
                    *channel,
                    clock.log_time(b.stamp_ns, None),
                    b.as_str().as_bytes(),
                )
            });
        }
        let now = rt::now_ns();
        if last || now - self.last_snapshot_ns >= SNAPSHOT_PERIOD_NS {
            self.last_snapshot_ns = now;
            let snapshot = self.observers.timing.snapshot(now, None);
            let text = serde_json::to_string(&snapshot).unwrap_or_default();
            live.log(self.histograms, clock.log_time(now, None), text.as_bytes());
        }
    }
}

/// Opens a followed topic for the message type the visit is for.
struct Open<'a> {
    ports: &'a Ports,
    live: &'a mut LiveSink,
    topic: Topic,
    origin: Origin,
}

impl WireVisitor for Open<'_> {
    type Output = Result<Box<dyn Forward>, LiveRunError>;
    fn visit<T: WireMessage>(self) -> Self::Output {
        let name = self.topic.name();
        let channel = self
            .live
            .declare(&name, T::SCHEMA_NAME, T::SCHEMA.as_bytes())?;
        let mut sub = self.ports.queue_subscriber(&name)?;
        sub.restrict_to(self.origin);
        Ok(Box::new(Forwarded::<T> {
            topic: self.topic,
            sub,
            channel,
        }))
    }
}

/// How often the live node drains its queues (they hold 512 samples: half a second at 1 kHz).
const LIVE_POLL: Duration = Duration::from_millis(10);

/// How often it serves a histogram snapshot (as telemetry records one).
const SNAPSHOT_PERIOD_NS: u64 = 1_000_000_000;

/// How long the server stays up after the last drain, so that clients receive what was logged.
const LINGER: Duration = Duration::from_millis(300);

/// Runs the live node until stopped, serving the run on `addr` (`HOST:PORT`); `serving` is told
/// the server's `ws://` URL once it listens.
pub fn run(
    run: &RunArgs,
    addr: &str,
    serving: impl FnOnce(&str),
) -> Result<LiveNodeReport, LiveRunError> {
    let stop = rt::stop_on_signals().map_err(LiveRunError::Signals)?;
    let granted = rt::apply(&RtRequest::default());
    let ports = run.ports(NodeKind::Live)?;
    let c = &run.config;
    let mut live = LiveSink::new(addr, c)?;
    let mut clock = LogClock::start(run.mode);
    let mut topics = Topic::of_run(c.robot.n_axles);
    if run.mode == DriveMode::Realtime && c.realtime.os_baseline {
        topics.push(Topic::Timing(TimingSource::OsBaseline));
    }
    let origins = Origins::of(run)?;
    let mut forwards = Vec::with_capacity(topics.len());
    for topic in topics {
        let open = Open {
            ports: &ports,
            live: &mut live,
            topic,
            origin: origins.of_topic(topic),
        };
        if let Some(f) = topic.message().visit_wire(open) {
            forwards.push(f?);
        }
    }
    let mut derived = Derived::open(run, &ports, &mut live)?;
    live.listen()?;
    serving(live.url());
    let _ = rt::set_nice(c.realtime.telemetry_nice);
    let mut polls = 0u64;
    loop {
        // After the stop, one more drain: the last exits are told just before it.
        let stopping = stop.load(Ordering::Relaxed);
        polls += 1;
        let timing_first = polls.is_multiple_of(2);
        derived.drain(&mut forwards, &mut live, &mut clock, timing_first, stopping);
        live.note_clients();
        if stopping {
            break;
        }
        std::thread::sleep(LIVE_POLL);
    }
    std::thread::sleep(LINGER);
    Ok(LiveNodeReport {
        node: NodeKind::Live.name(),
        stats: LoopStats {
            cpu_s: rt::process_cpu_s(),
            ..LoopStats::default()
        },
        rt: granted,
        completed: true,
        detail: LiveDetail {
            live: live.finish(),
        },
    })
}
