//! The Zenoh bridge (layer 2): `cfmmr bridge --prefix RUN` relays the topics of a run between this host's iceoryx2 and Zenoh,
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
//! - **One clock across hosts**: the bridges of a run estimate the offset between their hosts'
//!   CLOCK_MONOTONIC with NTP-style four-timestamp exchanges over Zenoh (every `clock_ms`,
//!   keeping the smallest round trip, tracking drift: [`clock`], [`exchange`]), and every
//!   sample that comes in has its stamps moved onto this host's clock with the estimate of the
//!   host it came from (named by the Zenoh id each sample carries as its attachment). Until a
//!   host's clock is known its samples are dropped and counted (`no_clock`). The estimates are
//!   published on this host's `clock` topic (telemetry records it; a remote node started with
//!   `--epoch-clock bridge` takes the run's epoch from it) and are in the report.
//!
//! The bridge is not a control loop: it polls every `poll_us` and wakes at once for a sample
//! from Zenoh. Zenoh puts allocate; no real-time node ever runs this code.
//!
//! It uses only the runtime's wire protocol (the topic table), its shared-memory ports and its
//! clock, and Zenoh.

mod clock;
mod exchange;
mod links;

use cfmmr_runtime::ipc::{PortCreateError, Ports, Pub, list_services, run_prefix};
use cfmmr_runtime::rt::now_ns;
use cfmmr_runtime::wire::topics::topic_selected;
use cfmmr_runtime::wire::{ClockOffset, Topic};
use clock::PeerClock;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use exchange::{Answer, PeerId, peer_code};
use links::{InLink, OpenIn, OpenOut, OutLink, zenoh_err};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;
use zenoh::Wait;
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
    /// Period of the clock exchanges with the other bridges (ms).
    pub clock_ms: u64,
    /// Move the stamps of the samples that come in onto this host's clock (else they pass as
    /// they are, as if the hosts' clocks agreed).
    pub clock_map: bool,
}

/// Allowed range of [`BridgeOptions::poll_us`].
pub const POLL_US_RANGE: std::ops::RangeInclusive<u64> = 10..=100_000;
/// Allowed range of [`BridgeOptions::discover_ms`].
pub const DISCOVER_MS_RANGE: std::ops::RangeInclusive<u64> = 10..=60_000;
/// Allowed range of [`BridgeOptions::clock_ms`].
pub const CLOCK_MS_RANGE: std::ops::RangeInclusive<u64> = 10..=10_000;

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
    /// In only: samples dropped because no clock exchange with their host had been answered
    /// yet (their stamps could not be put on this host's clock), or that named no host.
    pub no_clock: u64,
}

/// This bridge's estimate of another host's clock, at the end.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PeerClockReport {
    /// The peer's CLOCK_MONOTONIC minus this host's (ns).
    pub offset_ns: i64,
    /// The offset is within this of the truth: half the smallest round trip (ns).
    pub uncertainty_ns: u64,
    /// The smallest round trip of the recent exchanges (ns).
    pub round_trip_ns: u64,
    /// The peer's clock's drift against this host's (ppb).
    pub drift_ppb: f64,
    /// Exchanges answered.
    pub exchanges: u64,
    /// Answers with impossible timestamps, ignored.
    pub refused: u64,
    /// The peer is the run's host (the plant publishes there).
    pub run_host: bool,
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
    /// The stamps of samples that came in were moved onto this host's clock.
    pub clock_map: bool,
    /// This host is the run's host (the plant publishes here).
    pub run_host: bool,
    /// This bridge's estimate of each other bridge's host clock, by Zenoh id.
    pub clocks: BTreeMap<String, PeerClockReport>,
    /// Wall time the bridge ran (s).
    pub wall_s: f64,
    /// Stopped by a signal.
    pub interrupted: bool,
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
    if !CLOCK_MS_RANGE.contains(&options.clock_ms) {
        return Err(BridgeError::Invalid {
            key: "--clock-ms",
            value: options.clock_ms.to_string(),
            allowed: "must be in 10..=10000",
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

/// The relayed topic of a name: a topic of a run that crosses hosts.
fn relayed(name: &str) -> Option<Topic> {
    Topic::parse(name).filter(|t| t.relayed())
}

/// Counters the Zenoh callback shares with the bridge's loop.
#[derive(Default)]
struct Inbox {
    dropped: AtomicU64,
    unknown: AtomicU64,
}

/// The Zenoh subscriber on `cfmmr/<run>/**`: other sessions' samples of the selected topics go
/// to the bridge's loop through a bounded queue (Zenoh's callback runs on its own threads).
fn subscribe(
    session: &zenoh::Session,
    options: &BridgeOptions,
    prefix: &str,
    tx: Sender<Incoming>,
    inbox: &Arc<Inbox>,
) -> Result<zenoh::pubsub::Subscriber<()>, BridgeError> {
    let prefix = prefix.to_owned();
    let topics = options.topics.clone();
    let inbox = Arc::clone(inbox);
    session
        .declare_subscriber(format!("{prefix}**"))
        .allowed_origin(Locality::Remote)
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let Some(topic) = key.strip_prefix(prefix.as_str()) else {
                return;
            };
            if relayed(topic).is_none() {
                inbox.unknown.fetch_add(1, Ordering::Relaxed);
                return;
            }
            if !topic_selected(&topics, topic) {
                return;
            }
            let origin = sample
                .attachment()
                .and_then(|a| a.to_bytes().as_ref().try_into().ok());
            let item = Incoming {
                topic: topic.to_owned(),
                payload: sample.payload().to_bytes().into_owned(),
                origin,
            };
            if let Err(TrySendError::Full(_)) = tx.try_send(item) {
                inbox.dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(zenoh_err)
}

/// A sample from Zenoh: its topic, its bytes, and the bridge that sent it.
struct Incoming {
    topic: String,
    payload: Vec<u8>,
    origin: Option<PeerId>,
}

/// Another bridge's host clock: the estimate and its newest value (which says whether the peer
/// is the run's host).
#[derive(Default)]
struct Peer {
    clock: PeerClock,
    newest: Option<ClockOffset>,
}

/// The other hosts' clocks, and where their estimates go on this host.
struct Clocks {
    peers: BTreeMap<PeerId, Peer>,
    publisher: Pub<ClockOffset>,
    map: bool,
}

impl Clocks {
    /// Takes an answer to a clock exchange and publishes the peer's new estimate.
    fn take(&mut self, answer: Answer) {
        let peer = self.peers.entry(answer.peer).or_default();
        peer.clock.add(answer.exchange);
        // The estimate rests on an exchange up to a window old: carried forward to now (with
        // the drift), so that its stamp, a recording's log time, is the time it was published;
        // what the drift moved it by is added to its uncertainty (a drift can be wrong).
        let now = now_ns();
        peer.newest = peer
            .clock
            .estimate(peer_code(&answer.peer), answer.run_host)
            .map(|e| {
                let offset_ns = e.offset_at(now);
                ClockOffset {
                    stamp_ns: now,
                    offset_ns,
                    uncertainty_ns: e.uncertainty_ns + offset_ns.abs_diff(e.offset_ns),
                    ..e
                }
            });
        if let Some(estimate) = &peer.newest {
            self.publisher.send(estimate);
        }
    }

    /// What the stamps of a sample from `origin` need: `Ok(None)` when they pass as they are,
    /// `Err(())` when its host's clock is not known yet.
    fn mapping(&self, origin: Option<&PeerId>) -> Result<Option<(&ClockOffset, u64)>, ()> {
        if !self.map {
            return Ok(None);
        }
        let estimate = origin
            .and_then(|o| self.peers.get(o))
            .and_then(|p| p.newest.as_ref())
            .ok_or(())?;
        Ok(Some((estimate, now_ns())))
    }

    fn report(&self) -> BTreeMap<String, PeerClockReport> {
        self.peers
            .iter()
            .filter_map(|(id, p)| {
                let e = p.newest?;
                let (exchanges, refused) = p.clock.counts();
                let name = zenoh::session::ZenohId::try_from(&id[..])
                    .map_or_else(|_| format!("{:016x}", e.peer), |z| z.to_string());
                Some((
                    name,
                    PeerClockReport {
                        offset_ns: e.offset_ns,
                        uncertainty_ns: e.uncertainty_ns,
                        round_trip_ns: e.round_trip_ns,
                        drift_ppb: e.drift_ppb,
                        exchanges,
                        refused,
                        run_host: e.run_host == 1,
                    },
                ))
            })
            .collect()
    }
}

/// Both directions' links, by topic name.
#[derive(Default)]
struct Links {
    outbound: BTreeMap<String, Box<dyn OutLink>>,
    inbound: BTreeMap<String, Box<dyn InLink>>,
}

impl Links {
    /// Opens an outbound link for every selected topic of the run this host's iceoryx2 has and
    /// the bridge does not relay yet.
    fn discover(
        &mut self,
        ports: &Ports,
        session: &zenoh::Session,
        prefix: &str,
        options: &BridgeOptions,
    ) -> Result<(), BridgeError> {
        for service in list_services() {
            let Some(name) = service.strip_prefix(prefix) else {
                continue;
            };
            let Some(topic) = relayed(name) else {
                continue;
            };
            if self.outbound.contains_key(name) || !topic_selected(&options.topics, name) {
                continue;
            }
            let open = OpenOut {
                ports,
                session,
                key: format!("{prefix}{name}"),
                topic: name,
            };
            let Some(link) = topic.message().visit(open) else {
                continue;
            };
            let mut link = link?;
            if let Some(own) = self.inbound.get(name) {
                link.set_own(own.id());
            }
            self.outbound.insert(name.to_owned(), link);
        }
        Ok(())
    }

    /// Publishes a sample from Zenoh on this host's clock, opening the topic's inbound link at
    /// its first.
    fn take_in(
        &mut self,
        ports: &Ports,
        incoming: Incoming,
        clocks: &Clocks,
    ) -> Result<(), BridgeError> {
        let Incoming {
            topic,
            payload,
            origin,
        } = incoming;
        if !self.inbound.contains_key(&topic)
            && let Some(t) = relayed(&topic)
            && let Some(link) = t.message().visit(OpenIn {
                ports,
                topic: &topic,
            })
        {
            let link = link?;
            if let Some(out) = self.outbound.get_mut(&topic) {
                out.set_own(link.id());
            }
            self.inbound.insert(topic.clone(), link);
        }
        if let Some(link) = self.inbound.get_mut(&topic) {
            match clocks.mapping(origin.as_ref()) {
                Ok(clock) => link.publish(&payload, clock),
                Err(()) => link.no_clock(),
            }
        }
        Ok(())
    }

    /// This host is the run's: the plant's truth is published here, not relayed in.
    fn run_host(&self) -> bool {
        let truth = Topic::Truth.name();
        self.outbound.contains_key(&truth) && !self.inbound.contains_key(&truth)
    }

    fn pump(&mut self) {
        for link in self.outbound.values_mut() {
            link.pump();
        }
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
    let (tx, rx): (Sender<Incoming>, Receiver<_>) = crossbeam_channel::bounded(INBOX_DEPTH);
    let inbox = Arc::new(Inbox::default());
    let subscriber = subscribe(&session, options, &prefix, tx, &inbox)?;
    let run_host = Arc::new(AtomicBool::new(false));
    let queryable = exchange::serve(&session, &options.run_id, Arc::clone(&run_host))?;
    let (answer_tx, answers) = crossbeam_channel::bounded::<Answer>(1024);
    let mut clocks = Clocks {
        peers: BTreeMap::new(),
        publisher: ports.publisher(&Topic::Clock.name())?,
        map: options.clock_map,
    };
    let mut links = Links::default();
    let mut next_discovery = Instant::now();
    let mut next_exchange = Instant::now();
    let discover_every = Duration::from_millis(options.discover_ms);
    let exchange_every = Duration::from_millis(options.clock_ms);
    let poll = Duration::from_micros(options.poll_us);
    let deadline = options
        .duration_s
        .map(|d| began + Duration::from_secs_f64(d));
    let mut ready = Some(ready);
    while !stop.load(Ordering::Relaxed) && deadline.is_none_or(|d| Instant::now() < d) {
        if Instant::now() >= next_discovery {
            next_discovery = Instant::now() + discover_every;
            links.discover(&ports, &session, &prefix, options)?;
            run_host.store(links.run_host(), Ordering::Relaxed);
            if let Some(ready) = ready.take() {
                ready(&zenoh_id);
            }
        }
        if Instant::now() >= next_exchange {
            next_exchange = Instant::now() + exchange_every;
            exchange::ask(&session, &options.run_id, &answer_tx)?;
        }
        while let Ok(answer) = answers.try_recv() {
            clocks.take(answer);
        }
        links.pump();
        // Wait for Zenoh's samples up to one poll period, then take all that are waiting.
        let mut next = match rx.recv_timeout(poll) {
            Ok(item) => Some(item),
            Err(RecvTimeoutError::Timeout) => None,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        while let Some(incoming) = next {
            links.take_in(&ports, incoming, &clocks)?;
            next = rx.try_recv().ok();
        }
    }
    // What was on its way out goes before the bridge does.
    links.pump();
    let peers = session
        .info()
        .peers_zid()
        .wait()
        .map(|z| z.to_string())
        .collect();
    drop(subscriber);
    drop(queryable);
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
        to_zenoh: traffic(&links.outbound),
        from_zenoh: links
            .inbound
            .iter()
            .map(|(t, l)| (t.clone(), l.traffic().clone()))
            .collect(),
        inbox_dropped: inbox.dropped.load(Ordering::Relaxed),
        unknown_keys: inbox.unknown.load(Ordering::Relaxed),
        clock_map: options.clock_map,
        run_host: links.run_host(),
        clocks: clocks.report(),
        wall_s: began.elapsed().as_secs_f64(),
        interrupted: stop.load(Ordering::Relaxed),
    };
    drop(links);
    let _ = session.close().wait();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shared_memory_topic_of_a_run_is_relayed_as_its_message() {
        use cfmmr_runtime::wire::Message;
        for (topic, message) in [
            ("sensors/0", Message::Sensor),
            ("sensors/15", Message::Sensor),
            ("truth", Message::Truth),
            ("reference/3", Message::Reference),
            ("kinematic", Message::Kinematic),
            ("torque/1", Message::Torque),
            ("timing/axle2", Message::Timing),
            ("timing/os_baseline", Message::Timing),
            ("summary/ack", Message::Timing),
            ("supervisor/exits", Message::Exit),
            ("summary", Message::Summary),
        ] {
            assert_eq!(relayed(topic).map(Topic::message), Some(message), "{topic}");
        }
        for topic in [
            "sensors/",
            "sensors/x",
            "torque/1/2",
            "timing/",
            "timing/a/b",
            "other",
            "telemetry/ready",
            "events",
        ] {
            assert_eq!(relayed(topic), None, "{topic}");
        }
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
            clock_ms: 100,
            clock_map: true,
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
                    clock_ms: 5,
                    ..ok.clone()
                },
                "--clock-ms",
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
