//! The live node of `launch --live` (`cfmmr node live`): a process of its own that follows every
//! topic of the run like telemetry does, so the control loops never wait on a viewer, and serves
//! it to Foxglove until stopped.

use super::{LiveError, LiveSink};
use cfmmr_runtime::ipc::{Origin, PortCreateError, Ports, Sub};
use cfmmr_runtime::node::report::{LiveDetail, LiveNodeReport, LoopStats};
use cfmmr_runtime::node::roster::Origins;
use cfmmr_runtime::node::{DriveMode, NodeRunError, RunArgs};
use cfmmr_runtime::rt::{self, RtRequest};
use cfmmr_runtime::wire::topics::WireVisitor;
use cfmmr_runtime::wire::{AnySample, NodeKind, TimingSource, Topic, WireMessage};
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
    /// Logs every waiting sample on the topic's channel; truth also updates the scene.
    fn drain(&mut self, live: &mut LiveSink);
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
    fn drain(&mut self, live: &mut LiveSink) {
        let channel = self.channel;
        self.sub.drain_checked(|genuine, v| {
            // The live view shows the run, not what others publish on its topics.
            if !genuine {
                return;
            }
            let any = v.any();
            live.log_message(channel, any.stamp_ns(), v);
            if let AnySample::Truth(t) = any {
                live.on_truth(t, t.stamp_ns);
            }
        });
    }

    fn topic(&self) -> Topic {
        self.topic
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
    let mut live = LiveSink::start(addr, c)?;
    serving(live.url());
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
    let _ = rt::set_nice(c.realtime.telemetry_nice);
    let mut polls = 0u64;
    while !stop.load(Ordering::Relaxed) {
        // A client that falls behind has its queue fill up, and the server then takes what is
        // logged first after it drains: every other poll the timing topics go first, so that no
        // topic is starved by a fixed order.
        polls += 1;
        let timing_first = polls.is_multiple_of(2);
        for first in [true, false] {
            for f in forwards.iter_mut() {
                let timing = matches!(f.topic(), Topic::Timing(_));
                if (timing == timing_first) == first {
                    f.drain(&mut live);
                }
            }
        }
        live.note_clients();
        std::thread::sleep(LIVE_POLL);
    }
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
