//! The bridge's links: a topic relayed out (this host's iceoryx2 samples put on Zenoh) and a
//! topic relayed in (Zenoh's samples published into this host's iceoryx2), generic over the
//! sample type and opened by a visit of the topic's message in the table.

use crate::{BridgeError, TopicTraffic};
use cfmmr_runtime::ipc::{Ports, Pub, PublisherId, Sub};
use cfmmr_runtime::wire::topics::MessageVisitor;
use cfmmr_runtime::wire::{ClockOffset, Sample};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Locality;

/// A topic relayed out: this host's samples to Zenoh.
pub(crate) struct Outbound<T: Sample> {
    sub: Sub<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// The bridge's own publisher on the topic (samples from Zenoh): never sent back.
    own: Option<PublisherId>,
    traffic: TopicTraffic,
    buf: Vec<u8>,
    /// This bridge's Zenoh id, sent with every sample: the receiver maps the stamps with its
    /// estimate of this host's clock.
    origin: [u8; 16],
}

/// A topic relayed in: Zenoh's samples to this host.
pub(crate) struct Inbound<T: Sample> {
    publisher: Pub<T>,
    traffic: TopicTraffic,
}

pub(crate) trait OutLink {
    fn pump(&mut self) -> usize;
    fn set_own(&mut self, id: PublisherId);
    fn traffic(&self) -> &TopicTraffic;
}

pub(crate) trait InLink {
    /// Publishes a sample from Zenoh; `clock` (the sender's host's clock and this host's time
    /// now) moves its stamps onto this host's clock.
    fn publish(&mut self, payload: &[u8], clock: Option<(&ClockOffset, u64)>);
    /// Counts a sample dropped because its sender's clock is not known yet.
    fn no_clock(&mut self);
    fn id(&self) -> PublisherId;
    fn traffic(&self) -> &TopicTraffic;
}

impl<T: Sample> OutLink for Outbound<T> {
    fn pump(&mut self) -> usize {
        let Self {
            sub,
            publisher,
            own,
            traffic,
            buf,
            origin,
        } = self;
        // Whether a remote subscriber matches, asked once per batch.
        let mut matched: Option<bool> = None;
        sub.drain_from(|from, v| {
            if Some(from) == *own {
                return;
            }
            buf.clear();
            v.to_payload(buf);
            let matched = *matched.get_or_insert_with(|| {
                publisher
                    .matching_status()
                    .wait()
                    .map_or(true, |m| m.matching())
            });
            traffic.unmatched += u64::from(!matched);
            match publisher
                .put(buf.as_slice())
                .attachment(origin.to_vec())
                .wait()
            {
                Ok(()) => {
                    traffic.messages += 1;
                    traffic.bytes += buf.len() as u64;
                }
                Err(_) => traffic.failed += 1,
            }
        })
    }
    fn set_own(&mut self, id: PublisherId) {
        self.own = Some(id);
    }
    fn traffic(&self) -> &TopicTraffic {
        &self.traffic
    }
}

impl<T: Sample> InLink for Inbound<T> {
    fn publish(&mut self, payload: &[u8], clock: Option<(&ClockOffset, u64)>) {
        match T::from_payload(payload) {
            Some(mut v) => {
                if let Some((offset, now)) = clock {
                    v.map_stamps(&mut |s| offset.to_local(s, now));
                }
                self.publisher.send(&v);
                self.traffic.messages += 1;
                self.traffic.bytes += payload.len() as u64;
            }
            None => self.traffic.failed += 1,
        }
    }
    fn no_clock(&mut self) {
        self.traffic.no_clock += 1;
    }
    fn id(&self) -> PublisherId {
        self.publisher.id()
    }
    fn traffic(&self) -> &TopicTraffic {
        &self.traffic
    }
}

pub(crate) fn zenoh_err(e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh(e.to_string())
}

pub(crate) fn open_out<T: Sample>(
    ports: &Ports,
    session: &zenoh::Session,
    key: String,
    topic: &str,
) -> Result<Box<dyn OutLink>, BridgeError> {
    let origin = session.zid().to_le_bytes();
    let publisher = session
        .declare_publisher(key)
        .encoding(Encoding::APPLICATION_CDR.with_schema(T::TYPE_NAME))
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::DataHigh)
        .express(false)
        .allowed_destination(Locality::Remote)
        .wait()
        .map_err(zenoh_err)?;
    Ok(Box::new(Outbound::<T> {
        sub: ports.queue_subscriber(topic)?,
        publisher,
        own: None,
        traffic: TopicTraffic::default(),
        buf: Vec::with_capacity(4096),
        origin,
    }))
}

pub(crate) fn open_in<T: Sample>(
    ports: &Ports,
    topic: &str,
) -> Result<Box<dyn InLink>, BridgeError> {
    Ok(Box::new(Inbound::<T> {
        publisher: ports.publisher(topic)?,
        traffic: TopicTraffic::default(),
    }))
}

/// Opens the outbound link of a topic for the sample type the visit is for.
pub(crate) struct OpenOut<'a> {
    pub(crate) ports: &'a Ports,
    pub(crate) session: &'a zenoh::Session,
    pub(crate) key: String,
    pub(crate) topic: &'a str,
}

impl MessageVisitor for OpenOut<'_> {
    type Output = Result<Box<dyn OutLink>, BridgeError>;
    fn visit<T: Sample>(self) -> Self::Output {
        open_out::<T>(self.ports, self.session, self.key, self.topic)
    }
}

/// Opens the inbound link of a topic for the sample type the visit is for.
pub(crate) struct OpenIn<'a> {
    pub(crate) ports: &'a Ports,
    pub(crate) topic: &'a str,
}

impl MessageVisitor for OpenIn<'_> {
    type Output = Result<Box<dyn InLink>, BridgeError>;
    fn visit<T: Sample>(self) -> Self::Output {
        open_in::<T>(self.ports, self.topic)
    }
}
