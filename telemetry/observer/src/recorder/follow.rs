//! A topic telemetry follows: a queue subscriber that takes every sample in order, counts the
//! samples received and lost (a gap in the step or cycle sequence), and queues each for the
//! recording. One generic type serves every topic of the table, opened by a visit of its
//! message type.

use super::queue::{Rec, Sink};
use cfmmr_runtime::ipc::{Origin, PortCreateError, Ports, Sub};
use cfmmr_runtime::node::report::TopicStats;
use cfmmr_runtime::wire::topics::WireVisitor;
use cfmmr_runtime::wire::{AnySample, Topic, WireMessage};

/// A followed topic, whatever its message type.
pub(super) trait Follow {
    /// Drains the topic: every waiting sample, oldest first, to `on` and (with a sink and a
    /// channel) to the recording.
    fn drain(&mut self, on: &mut dyn FnMut(Topic, AnySample<'_>), sink: Option<&Sink>);
    /// The topic.
    fn topic(&self) -> Topic;
    /// Its counts.
    fn stats(&self) -> &TopicStats;
    /// The newest sequence number seen (step or cycle), if the topic has one.
    fn last(&self) -> Option<u64>;
    /// Records it on MCAP channel `channel`.
    fn record_on(&mut self, channel: u16);
}

/// A followed topic of message type `T`.
struct Followed<T: WireMessage> {
    topic: Topic,
    sub: Sub<T>,
    stats: TopicStats,
    /// The MCAP channel of this topic, when recording.
    channel: Option<u16>,
    /// The last sequence number seen; it starts one before the first expected (step 0, cycle 1),
    /// so samples missed at the start count as drops too.
    last: Option<u64>,
    /// Its place among the followed topics (the writer names its forged channel by it).
    slot: usize,
}

impl<T: WireMessage> Follow for Followed<T> {
    fn drain(&mut self, on: &mut dyn FnMut(Topic, AnySample<'_>), sink: Option<&Sink>) {
        let Self {
            topic,
            sub,
            stats,
            channel,
            last,
            slot,
        } = self;
        let topic = *topic;
        sub.drain_checked(|genuine, v| {
            if !genuine {
                // Forged traffic: kept apart from the genuine stream (its own channel in the
                // recording, no part in the timing or the events).
                stats.forged += 1;
                if let Some(sink) = sink
                    && !sink.push(Rec::late(*slot, true, v.any().stamp_ns(), v))
                {
                    stats.record_dropped += 1;
                }
                return;
            }
            stats.received += 1;
            let recorded = match (sink, *channel) {
                (Some(sink), Some(channel)) => sink.push(Rec::wire(channel, v.any().stamp_ns(), v)),
                // A topic recorded once it has a sample: its channel is made at the first.
                (Some(sink), None) if topic.recorded_late() => {
                    sink.push(Rec::late(*slot, false, v.any().stamp_ns(), v))
                }
                _ => true,
            };
            if !recorded {
                stats.record_dropped += 1;
            }
            let any = v.any();
            if let Some(n) = topic.sequence(any) {
                match *last {
                    Some(prev) if n > prev + 1 => stats.dropped += n - prev - 1,
                    // Expected to start at 0: everything before n was missed.
                    None if stats.received == 1 => stats.dropped += n,
                    _ => {}
                }
                *last = Some(n);
            }
            on(topic, any);
        });
    }

    fn topic(&self) -> Topic {
        self.topic
    }

    fn stats(&self) -> &TopicStats {
        &self.stats
    }

    fn last(&self) -> Option<u64> {
        self.last
    }

    fn record_on(&mut self, channel: u16) {
        self.channel = Some(channel);
    }
}

/// Opens a followed topic for the message type the visit is for.
struct Open<'a> {
    ports: &'a Ports,
    topic: Topic,
    origin: Origin,
    slot: usize,
}

impl WireVisitor for Open<'_> {
    type Output = Result<Box<dyn Follow>, PortCreateError>;
    fn visit<T: WireMessage>(self) -> Self::Output {
        let name = self.topic.name();
        let mut sub = self.ports.queue_subscriber(&name)?;
        sub.restrict_to(self.origin);
        Ok(Box::new(Followed::<T> {
            topic: self.topic,
            sub,
            stats: TopicStats {
                topic: name,
                ..TopicStats::default()
            },
            channel: None,
            last: self.topic.first_sequence().checked_sub(1),
            slot: self.slot,
        }))
    }
}

/// Follows `topic` (a topic of the table with a wire message type) from `origin` alone, as the
/// `slot`-th followed topic; `None` for a topic without a wire type.
pub(super) fn follow(
    ports: &Ports,
    topic: Topic,
    origin: Origin,
    slot: usize,
) -> Option<Result<Box<dyn Follow>, PortCreateError>> {
    topic.message().visit_wire(Open {
        ports,
        topic,
        origin,
        slot,
    })
}
