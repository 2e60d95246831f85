//! `cfmmr bridge --prefix RUN`: relays the topics of a run between this host's iceoryx2 and Zenoh,
//! in both directions, so that a process on another host (telemetry, a replay, an axle
//! controller) takes part in the run through a bridge of its own.
//!
//! - **Out to Zenoh**: every few hundred ms the bridge lists this host's iceoryx2 services under
//!   `cfmmr/<RUN>/`; for each topic it relays it opens a queue subscriber and a Zenoh publisher on
//!   the key of the same name (`cfmmr/<RUN>/<topic>`). Samples are put with the bytes MCAP holds:
//!   the CDR header and the struct (encoding `application/cdr;<schema name>`), so their stamps
//!   travel untouched and a Zenoh tool decodes them as the recording's readers do.
//! - **In from Zenoh**: one Zenoh subscriber on `cfmmr/<RUN>/**` that takes only other sessions'
//!   samples; a topic's iceoryx2 publisher is opened at its first sample.
//! - **No echo**: samples the bridge published itself into iceoryx2 are told apart by their
//!   publisher id and never sent back out; its Zenoh publishers reach only remote subscribers.
//!
//! The bridge is not a control loop: it polls every `poll_us` and wakes at once for a sample
//! from Zenoh. Zenoh puts allocate; no real-time node ever runs this code.

use crate::ports::{PortCreateError, Ports, Pub, Sub, list_services, run_prefix};
use crate::republish::topic_selected;
use crate::wire::{
    AxleReferenceMsg, CDR_HEADER, KinematicStatus, LoopTiming, NodeExit, SensorSample, TextBlob,
    TorqueCommand, TruthSample, WireMessage,
};
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Locality;

/// What to relay and how.
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeOptions {
    /// The run id whose topics are relayed (`cfmmr/<run_id>/...` on both sides).
    pub run_id: String,
    /// Topic patterns (`*` matches any run of characters); empty: every topic of the run.
    pub topics: Vec<String>,
    /// A Zenoh config file (JSON5); none: Zenoh's defaults (peer mode, multicast scouting).
    pub zenoh_config: Option<PathBuf>,
    /// Period of the poll of this host's iceoryx2 subscribers (us).
    pub poll_us: u64,
    /// Period of the search for new local topics (ms).
    pub discover_ms: u64,
    /// Stop after this long (s); none: until SIGINT or SIGTERM.
    pub duration_s: Option<f64>,
}

/// Allowed range of [`BridgeOptions::poll_us`].
pub const POLL_US_RANGE: std::ops::RangeInclusive<u64> = 10..=100_000;
/// Allowed range of [`BridgeOptions::discover_ms`].
pub const DISCOVER_MS_RANGE: std::ops::RangeInclusive<u64> = 10..=60_000;

/// Samples from Zenoh that may wait for the bridge's loop: at 20 topics of 1 kHz, 3 s.
const INBOX_DEPTH: usize = 65_536;

/// The bridge could not run.
#[derive(Debug, Error)]
pub enum BridgeError {
    /// The Zenoh config file could not be read or is not a valid config.
    #[error("--zenoh-config {file}: {message}")]
    ZenohConfig {
        /// The file.
        file: String,
        /// What is wrong with it.
        message: String,
    },
    /// The Zenoh session or one of its entities could not be opened.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// An iceoryx2 port could not be created.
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
}

/// One topic's traffic in one direction.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TopicTraffic {
    /// Samples relayed.
    pub messages: u64,
    /// Payload bytes relayed.
    pub bytes: u64,
    /// Samples that could not be relayed (a put that failed, a payload of the wrong size).
    pub failed: u64,
    /// Out only: samples put while no remote subscriber matched the key (no peer connected yet,
    /// or the link down). Zenoh keeps no history: they reached nobody.
    pub unmatched: u64,
}

/// What a bridge did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BridgeReport {
    /// The run id.
    pub run_id: String,
    /// This bridge's Zenoh session id.
    pub zenoh_id: String,
    /// Zenoh peers connected at the end.
    pub peers: Vec<String>,
    /// iceoryx2 to Zenoh, per topic.
    pub to_zenoh: BTreeMap<String, TopicTraffic>,
    /// Zenoh to iceoryx2, per topic.
    pub from_zenoh: BTreeMap<String, TopicTraffic>,
    /// Samples from Zenoh dropped because the bridge's inbox was full.
    pub inbox_dropped: u64,
    /// Samples from Zenoh on keys that are not a known topic of a run.
    pub unknown_keys: u64,
    /// Wall time the bridge ran (s).
    pub wall_s: f64,
    /// Stopped by a signal.
    pub interrupted: bool,
}

/// A sample the bridge can carry: its payload on Zenoh and back.
pub trait Relayed: Copy + Debug + ZeroCopySend + 'static {
    /// The schema name (the Zenoh encoding's schema).
    const NAME: &'static str;
    /// Appends the payload to `out`.
    fn encode(&self, out: &mut Vec<u8>);
    /// The sample from a payload; `None` when it is not one of this type.
    fn decode(payload: &[u8]) -> Option<Self>;
}

impl<T: WireMessage + Debug + ZeroCopySend + 'static> Relayed for T {
    const NAME: &'static str = T::SCHEMA_NAME;
    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&CDR_HEADER);
        out.extend_from_slice(self.as_bytes());
    }
    fn decode(payload: &[u8]) -> Option<Self> {
        T::from_cdr(payload)
    }
}

/// The run summary: its stamp and its text (UTF-8 JSON), not the 32 KiB of the whole blob.
impl Relayed for TextBlob {
    const NAME: &'static str = "cfmmr/msg/TextBlob";
    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.stamp_ns.to_le_bytes());
        out.extend_from_slice(self.as_str().as_bytes());
    }
    fn decode(payload: &[u8]) -> Option<Self> {
        let (stamp, text) = payload.split_at_checked(8)?;
        let stamp = u64::from_le_bytes(stamp.try_into().ok()?);
        Some(TextBlob::new(stamp, std::str::from_utf8(text).ok()?))
    }
}

/// The message type of each topic of a run, by its name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    /// `sensors/<i>`.
    Sensor,
    /// `truth`.
    Truth,
    /// `reference/<i>`.
    Reference,
    /// `kinematic`.
    Kinematic,
    /// `torque/<i>`.
    Torque,
    /// `timing/<node>` and `summary/ack`.
    Timing,
    /// `supervisor/exits`.
    Exit,
    /// `summary`.
    Summary,
}

impl TopicKind {
    /// The kind of `topic`, or `None` for a name no node of a run publishes.
    pub fn of(topic: &str) -> Option<Self> {
        let indexed = |head: &str| {
            topic
                .strip_prefix(head)
                .is_some_and(|i| !i.is_empty() && i.bytes().all(|b| b.is_ascii_digit()))
        };
        Some(match topic {
            "truth" => Self::Truth,
            "kinematic" => Self::Kinematic,
            "summary" => Self::Summary,
            "summary/ack" => Self::Timing,
            "supervisor/exits" => Self::Exit,
            _ if indexed("sensors/") => Self::Sensor,
            _ if indexed("reference/") => Self::Reference,
            _ if indexed("torque/") => Self::Torque,
            t if t
                .strip_prefix("timing/")
                .is_some_and(|n| !n.is_empty() && !n.contains('/')) =>
            {
                Self::Timing
            }
            _ => return None,
        })
    }
}

/// A topic relayed out: this host's samples to Zenoh.
struct Outbound<T: Relayed> {
    sub: Sub<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
    /// The bridge's own publisher on the topic (samples from Zenoh): never sent back.
    own: Option<UniquePublisherId>,
    traffic: TopicTraffic,
    buf: Vec<u8>,
}

/// A topic relayed in: Zenoh's samples to this host.
struct Inbound<T: Relayed> {
    publisher: Pub<T>,
    traffic: TopicTraffic,
}

trait OutLink {
    fn pump(&mut self) -> usize;
    fn set_own(&mut self, id: UniquePublisherId);
    fn traffic(&self) -> &TopicTraffic;
}

trait InLink {
    fn publish(&mut self, payload: &[u8]);
    fn id(&self) -> UniquePublisherId;
    fn traffic(&self) -> &TopicTraffic;
}

impl<T: Relayed> OutLink for Outbound<T> {
    fn pump(&mut self) -> usize {
        let Self {
            sub,
            publisher,
            own,
            traffic,
            buf,
        } = self;
        // Whether a remote subscriber matches, asked once per batch.
        let mut matched: Option<bool> = None;
        sub.drain_from(|from, v| {
            if Some(from) == *own {
                return;
            }
            buf.clear();
            v.encode(buf);
            let matched = *matched.get_or_insert_with(|| {
                publisher
                    .matching_status()
                    .wait()
                    .map_or(true, |m| m.matching())
            });
            traffic.unmatched += u64::from(!matched);
            match publisher.put(buf.as_slice()).wait() {
                Ok(()) => {
                    traffic.messages += 1;
                    traffic.bytes += buf.len() as u64;
                }
                Err(_) => traffic.failed += 1,
            }
        })
    }
    fn set_own(&mut self, id: UniquePublisherId) {
        self.own = Some(id);
    }
    fn traffic(&self) -> &TopicTraffic {
        &self.traffic
    }
}

impl<T: Relayed> InLink for Inbound<T> {
    fn publish(&mut self, payload: &[u8]) {
        match T::decode(payload) {
            Some(v) => {
                self.publisher.send(&v);
                self.traffic.messages += 1;
                self.traffic.bytes += payload.len() as u64;
            }
            None => self.traffic.failed += 1,
        }
    }
    fn id(&self) -> UniquePublisherId {
        self.publisher.id()
    }
    fn traffic(&self) -> &TopicTraffic {
        &self.traffic
    }
}

fn zenoh_err(e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh(e.to_string())
}

fn open_out<T: Relayed>(
    ports: &Ports,
    session: &zenoh::Session,
    key: String,
    topic: &str,
) -> Result<Box<dyn OutLink>, BridgeError> {
    let publisher = session
        .declare_publisher(key)
        .encoding(Encoding::APPLICATION_CDR.with_schema(T::NAME))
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
    }))
}

fn open_in<T: Relayed>(ports: &Ports, topic: &str) -> Result<Box<dyn InLink>, BridgeError> {
    Ok(Box::new(Inbound::<T> {
        publisher: ports.publisher(topic)?,
        traffic: TopicTraffic::default(),
    }))
}

macro_rules! by_kind {
    ($kind:expr, $f:ident, $($arg:expr),*) => {
        match $kind {
            TopicKind::Sensor => $f::<SensorSample>($($arg),*),
            TopicKind::Truth => $f::<TruthSample>($($arg),*),
            TopicKind::Reference => $f::<AxleReferenceMsg>($($arg),*),
            TopicKind::Kinematic => $f::<KinematicStatus>($($arg),*),
            TopicKind::Torque => $f::<TorqueCommand>($($arg),*),
            TopicKind::Timing => $f::<LoopTiming>($($arg),*),
            TopicKind::Exit => $f::<NodeExit>($($arg),*),
            TopicKind::Summary => $f::<TextBlob>($($arg),*),
        }
    };
}

/// Checks the options' ranges.
pub fn validate(options: &BridgeOptions) -> Result<(), BridgeError> {
    if !POLL_US_RANGE.contains(&options.poll_us) {
        return Err(BridgeError::Invalid {
            key: "--poll-us",
            value: options.poll_us.to_string(),
            allowed: "must be in 10..=100000",
        });
    }
    if !DISCOVER_MS_RANGE.contains(&options.discover_ms) {
        return Err(BridgeError::Invalid {
            key: "--discover-ms",
            value: options.discover_ms.to_string(),
            allowed: "must be in 10..=60000",
        });
    }
    if let Some(d) = options.duration_s
        && !(d.is_finite() && d > 0.0)
    {
        return Err(BridgeError::Invalid {
            key: "--duration-s",
            value: d.to_string(),
            allowed: "must be a finite number > 0",
        });
    }
    Ok(())
}

/// The Zenoh config: the file's, or Zenoh's defaults.
fn zenoh_config(options: &BridgeOptions) -> Result<zenoh::Config, BridgeError> {
    match &options.zenoh_config {
        None => Ok(zenoh::Config::default()),
        Some(path) => zenoh::Config::from_file(path).map_err(|e| BridgeError::ZenohConfig {
            file: path.display().to_string(),
            message: e.to_string(),
        }),
    }
}

/// Runs the bridge until `stop` (or `duration_s`); `ready` is called with the Zenoh session id
/// once both directions are open.
pub fn run_bridge(
    options: &BridgeOptions,
    stop: &AtomicBool,
    ready: impl FnOnce(&str),
) -> Result<BridgeReport, BridgeError> {
    validate(options)?;
    let config = zenoh_config(options)?;
    let began = Instant::now();
    let prefix = run_prefix(&options.run_id);
    let ports = Ports::new(
        &options.run_id,
        &format!("cfmmr-{}-bridge-{}", options.run_id, std::process::id()),
    )?;
    let session = zenoh::open(config).wait().map_err(zenoh_err)?;
    let zenoh_id = session.zid().to_string();

    // Zenoh's callback runs on its own threads; the samples come to this loop through a queue.
    let (tx, rx): (Sender<(String, Vec<u8>)>, Receiver<_>) =
        crossbeam_channel::bounded(INBOX_DEPTH);
    let dropped = Arc::new(AtomicU64::new(0));
    let unknown = Arc::new(AtomicU64::new(0));
    let subscriber = {
        let prefix = prefix.clone();
        let topics = options.topics.clone();
        let (dropped, unknown) = (Arc::clone(&dropped), Arc::clone(&unknown));
        session
            .declare_subscriber(format!("{prefix}**"))
            .allowed_origin(Locality::Remote)
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let Some(topic) = key.strip_prefix(prefix.as_str()) else {
                    return;
                };
                if TopicKind::of(topic).is_none() {
                    unknown.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                if !topic_selected(&topics, topic) {
                    return;
                }
                let item = (topic.to_owned(), sample.payload().to_bytes().into_owned());
                if let Err(TrySendError::Full(_)) = tx.try_send(item) {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(zenoh_err)?
    };

    let mut outbound: BTreeMap<String, Box<dyn OutLink>> = BTreeMap::new();
    let mut inbound: BTreeMap<String, Box<dyn InLink>> = BTreeMap::new();
    let mut next_discovery = Instant::now();
    let discover_every = Duration::from_millis(options.discover_ms);
    let poll = Duration::from_micros(options.poll_us);
    let deadline = options
        .duration_s
        .map(|d| began + Duration::from_secs_f64(d));
    let mut ready = Some(ready);
    while !stop.load(Ordering::Relaxed) && deadline.is_none_or(|d| Instant::now() < d) {
        if Instant::now() >= next_discovery {
            next_discovery = Instant::now() + discover_every;
            for service in list_services() {
                let Some(topic) = service.strip_prefix(prefix.as_str()) else {
                    continue;
                };
                let Some(kind) = TopicKind::of(topic) else {
                    continue;
                };
                if outbound.contains_key(topic) || !topic_selected(&options.topics, topic) {
                    continue;
                }
                let key = format!("{prefix}{topic}");
                let mut link = by_kind!(kind, open_out, &ports, &session, key, topic)?;
                if let Some(own) = inbound.get(topic) {
                    link.set_own(own.id());
                }
                outbound.insert(topic.to_owned(), link);
            }
            if let Some(ready) = ready.take() {
                ready(&zenoh_id);
            }
        }
        for link in outbound.values_mut() {
            link.pump();
        }
        // Wait for Zenoh's samples up to one poll period, then take all that are waiting.
        let mut next = match rx.recv_timeout(poll) {
            Ok(item) => Some(item),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        while let Some((topic, payload)) = next {
            if !inbound.contains_key(&topic)
                && let Some(kind) = TopicKind::of(&topic)
            {
                let link = by_kind!(kind, open_in, &ports, &topic)?;
                if let Some(out) = outbound.get_mut(&topic) {
                    out.set_own(link.id());
                }
                inbound.insert(topic.clone(), link);
            }
            if let Some(link) = inbound.get_mut(&topic) {
                link.publish(&payload);
            }
            next = rx.try_recv().ok();
        }
    }
    // What was on its way out goes before the bridge does.
    for link in outbound.values_mut() {
        link.pump();
    }
    let peers = session
        .info()
        .peers_zid()
        .wait()
        .map(|z| z.to_string())
        .collect();
    drop(subscriber);
    let traffic = |links: &BTreeMap<String, Box<dyn OutLink>>| {
        links
            .iter()
            .map(|(t, l)| (t.clone(), l.traffic().clone()))
            .collect()
    };
    let report = BridgeReport {
        run_id: options.run_id.clone(),
        zenoh_id,
        peers,
        to_zenoh: traffic(&outbound),
        from_zenoh: inbound
            .iter()
            .map(|(t, l)| (t.clone(), l.traffic().clone()))
            .collect(),
        inbox_dropped: dropped.load(Ordering::Relaxed),
        unknown_keys: unknown.load(Ordering::Relaxed),
        wall_s: began.elapsed().as_secs_f64(),
        interrupted: stop.load(Ordering::Relaxed),
    };
    drop(outbound);
    let _ = session.close().wait();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_of_a_run_has_a_kind() {
        for (topic, kind) in [
            ("sensors/0", TopicKind::Sensor),
            ("sensors/15", TopicKind::Sensor),
            ("truth", TopicKind::Truth),
            ("reference/3", TopicKind::Reference),
            ("kinematic", TopicKind::Kinematic),
            ("torque/1", TopicKind::Torque),
            ("timing/axle2", TopicKind::Timing),
            ("timing/os_baseline", TopicKind::Timing),
            ("summary/ack", TopicKind::Timing),
            ("supervisor/exits", TopicKind::Exit),
            ("summary", TopicKind::Summary),
        ] {
            assert_eq!(TopicKind::of(topic), Some(kind), "{topic}");
        }
        for topic in [
            "sensors/",
            "sensors/x",
            "torque/1/2",
            "timing/",
            "timing/a/b",
            "other",
        ] {
            assert_eq!(TopicKind::of(topic), None, "{topic}");
        }
    }

    #[test]
    fn payloads_are_the_recorded_bytes_and_come_back_whole() {
        let s = SensorSample {
            step: 7,
            stamp_ns: 123_456_789,
            speed_mps: 0.25,
            ..SensorSample::default()
        };
        let mut buf = Vec::new();
        s.encode(&mut buf);
        assert_eq!(&buf[..4], &CDR_HEADER);
        assert_eq!(&buf[4..], s.as_bytes());
        assert_eq!(SensorSample::decode(&buf), Some(s));
        assert_eq!(
            TorqueCommand::decode(&buf),
            None,
            "another type's size is refused"
        );

        let blob = TextBlob::new(42, r#"{"converged":true}"#);
        buf.clear();
        blob.encode(&mut buf);
        assert_eq!(buf.len(), 8 + blob.as_str().len());
        let back = TextBlob::decode(&buf).expect("decodes");
        assert_eq!((back.stamp_ns, back.as_str()), (42, blob.as_str()));
        assert!(TextBlob::decode(&[1, 2, 3]).is_none());
    }

    #[test]
    fn out_of_range_options_are_refused_by_name() {
        let ok = BridgeOptions {
            run_id: "r".into(),
            topics: vec![],
            zenoh_config: None,
            poll_us: 100,
            discover_ms: 200,
            duration_s: None,
        };
        assert!(validate(&ok).is_ok());
        for (bad, key) in [
            (
                BridgeOptions {
                    poll_us: 0,
                    ..ok.clone()
                },
                "--poll-us",
            ),
            (
                BridgeOptions {
                    discover_ms: 1,
                    ..ok.clone()
                },
                "--discover-ms",
            ),
            (
                BridgeOptions {
                    duration_s: Some(f64::NAN),
                    ..ok.clone()
                },
                "--duration-s",
            ),
        ] {
            let e = validate(&bad).expect_err("refused").to_string();
            assert!(e.starts_with(key), "{e}");
        }
        let missing = BridgeOptions {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..ok
        };
        let e = zenoh_config(&missing).expect_err("refused").to_string();
        assert!(
            e.starts_with("--zenoh-config /nonexistent/zenoh.json5"),
            "{e}"
        );
    }
}
