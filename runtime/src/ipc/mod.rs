//! Ports over iceoryx2 `ipc::Service` publish-subscribe: zero-copy (loan, write, send) with
//! latest-value semantics for control loops, under a per-run service-name prefix so two runs on
//! one machine never see each other.
//!
//! Every service of a run is configured by [`Ports::service`] alone, so every process opens it with
//! the same settings: history 1 and safe overflow. A control loop's subscriber has a buffer of 1
//! (the newest sample wins); telemetry's queue subscriber holds [`QUEUE_DEPTH`] samples.
//! A lockstep driver waits on a port by polling it with back-off ([`Sub::wait_for_step`]):
//! one node of the chain works at a time, so the waiters yield their core to it.

pub mod claim;
pub mod cleanup;
mod origin;

pub use cleanup::{clean_stale_resources, list_nodes, list_services};
pub use iceoryx2::identifiers::UniquePublisherId as PublisherId;
pub use origin::Origin;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Creating a node, service or port failed.
#[derive(Debug, Error)]
#[error("cannot create {what}: {message}")]
pub struct PortCreateError {
    /// What was being created, e.g. `service cfmmr/r1/sensors/0`.
    pub what: String,
    /// The iceoryx2 error.
    pub message: String,
}

fn failed(what: impl Into<String>, e: impl Debug) -> PortCreateError {
    PortCreateError {
        what: what.into(),
        message: format!("{e:?}"),
    }
}

/// Subscribers a topic of a run may have: every topic has one or two consumers in the run
/// (e.g. `sensors/<i>`: the kinematic node and axle i), plus telemetry, a replay or a probe.
/// A publisher's send walks every subscriber slot, so this is kept small.
pub const MAX_SUBSCRIBERS_PER_SERVICE: usize = 8;
/// Nodes that may open one service.
pub const MAX_NODES_PER_SERVICE: usize = 16;
/// Samples a queue subscriber (telemetry) can hold between two polls: at 1 kHz, half a second.
pub const QUEUE_DEPTH: usize = 512;

/// What a port carries: a plain `Copy` value iceoryx2 can send (every wire message, the summary's
/// text blob).
pub trait Payload: Debug + ZeroCopySend + Copy + 'static {}

impl<T: Debug + ZeroCopySend + Copy + 'static> Payload for T {}

/// An error of opening or creating a service that a moment later may be gone.
fn transient(
    e: &iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> bool {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError as Create;
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeOpenError as Open, PublishSubscribeOpenOrCreateError as Either,
    };
    matches!(
        e,
        Either::SystemInFlux
            | Either::PublishSubscribeOpenError(
                Open::HangsInCreation
                    | Open::ServiceInCorruptedState
                    | Open::IsMarkedForDestruction
                    | Open::Interrupt
            )
            | Either::PublishSubscribeCreateError(Create::Interrupt)
    )
}

/// One process's iceoryx2 node and the run it belongs to.
pub struct Ports {
    node: Node<ipc::Service>,
    prefix: String,
}

impl Debug for Ports {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ports")
            .field("prefix", &self.prefix)
            .finish()
    }
}

/// The service-name prefix of a run.
pub fn run_prefix(run_id: &str) -> String {
    format!("cfmmr/{run_id}/")
}

impl Ports {
    /// A node named `node_name` in run `run_id`. iceoryx2's own signal handling is off: the
    /// drivers handle SIGINT and SIGTERM themselves.
    pub fn new(run_id: &str, node_name: &str) -> Result<Self, PortCreateError> {
        // iceoryx2 warns on every start that no config file was loaded; errors still show.
        set_log_level(LogLevel::Error);
        let name =
            NodeName::new(node_name).map_err(|e| failed(format!("node name {node_name}"), e))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| failed(format!("node {node_name}"), e))?;
        Ok(Self {
            node,
            prefix: run_prefix(run_id),
        })
    }

    /// The full service name of `topic` in this run.
    pub fn service_name(&self, topic: &str) -> String {
        format!("{}{topic}", self.prefix)
    }

    fn service<T: Payload>(
        &self,
        topic: &str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        PortCreateError,
    > {
        let full = self.service_name(topic);
        let name =
            ServiceName::new(&full).map_err(|e| failed(format!("service name {full}"), e))?;
        // A service another process is creating or removing while this one opens it (a cleanup
        // of stale nodes running at that moment) reads as "hangs in creation", "corrupted" or
        // "in flux" for a moment, and a signal that interrupts iceoryx2's wait for it reads as
        // "interrupt" (the node is stopping, but it finishes its setup and stops cleanly): those
        // are tried again, a few times, before they are an error. (iceoryx2 itself waits up to
        // its creation timeout, 1 s, before it says a service hangs in creation.)
        let mut attempts = 0;
        loop {
            let opened = self
                .node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .history_size(1)
                .subscriber_max_buffer_size(QUEUE_DEPTH)
                .enable_safe_overflow(true)
                .max_publishers(2)
                .max_subscribers(MAX_SUBSCRIBERS_PER_SERVICE)
                .max_nodes(MAX_NODES_PER_SERVICE)
                .open_or_create();
            match opened {
                Ok(service) => return Ok(service),
                Err(e) if attempts < 3 && transient(&e) => {
                    attempts += 1;
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                Err(e) => return Err(failed(format!("service {full}"), e)),
            }
        }
    }

    /// A publisher on `topic`.
    pub fn publisher<T: Payload>(&self, topic: &str) -> Result<Pub<T>, PortCreateError> {
        let service = self.service::<T>(topic)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| failed(format!("publisher {topic}"), e))?;
        Ok(Pub {
            publisher,
            send_failures: 0,
        })
    }

    /// A queue subscriber on `topic` that holds up to [`QUEUE_DEPTH`] samples (telemetry: every
    /// sample, in order; the oldest is overwritten when it falls behind).
    pub fn queue_subscriber<T: Payload>(&self, topic: &str) -> Result<Sub<T>, PortCreateError> {
        self.subscriber_with(topic, QUEUE_DEPTH)
    }

    /// A latest-value subscriber on `topic`.
    pub fn subscriber<T: Payload>(&self, topic: &str) -> Result<Sub<T>, PortCreateError> {
        self.subscriber_with(topic, 1)
    }

    fn subscriber_with<T: Payload>(
        &self,
        topic: &str,
        depth: usize,
    ) -> Result<Sub<T>, PortCreateError> {
        let service = self.service::<T>(topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(depth)
            .create()
            .map_err(|e| failed(format!("subscriber {topic} (buffer {depth})"), e))?;
        Ok(Sub {
            subscriber,
            service,
            origin: origin::OriginFilter::any(),
            receive_failures: 0,
        })
    }
}

/// A zero-copy publisher.
pub struct Pub<T: Payload> {
    publisher: Publisher<ipc::Service, T, ()>,
    send_failures: u64,
}

impl<T: Payload> Pub<T> {
    /// Loans a sample in shared memory, writes `value` into it and sends it. A failure is counted,
    /// never raised: the hot loop carries on.
    pub fn send(&mut self, value: &T) {
        let sent = match self.publisher.loan_uninit() {
            Ok(sample) => sample.write_payload(*value).send().is_ok(),
            Err(_) => false,
        };
        self.send_failures += u64::from(!sent);
    }

    /// Connects subscribers that arrived since the last send and hands them the newest sample
    /// (the history of 1). A lockstep node calls it while it waits: a late subscriber would
    /// otherwise never see the sample the chain is waiting on.
    pub fn refresh(&self) {
        let _ = self.publisher.update_connections();
    }

    /// Sends that failed so far.
    pub fn send_failures(&self) -> u64 {
        self.send_failures
    }

    /// This publisher's id, as the header of each of its samples carries it (a bridge tells its
    /// own samples from others' by it).
    pub fn id(&self) -> PublisherId {
        self.publisher.id()
    }
}

/// A latest-value subscriber.
pub struct Sub<T: Payload> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    /// Its service, whose dynamic config names each publisher's process.
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    /// Who may publish to it.
    origin: origin::OriginFilter,
    receive_failures: u64,
}

/// Why a lockstep wait ended without the sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitError {
    /// A stop was requested (SIGINT, SIGTERM).
    Stopped,
    /// Nothing arrived within the timeout: a peer is gone.
    TimedOut,
}

impl<T: Payload> Sub<T> {
    /// Takes samples from `origin` alone from now on; any other publisher's are refused and
    /// counted ([`Sub::refused_origin`]).
    pub fn restrict_to(&mut self, origin: Origin) {
        self.origin = origin::OriginFilter::new(origin);
    }

    /// Samples refused so far because their publisher is not the topic's origin.
    pub fn refused_origin(&self) -> u64 {
        self.origin.refused
    }

    /// The newest genuine sample, if one arrived since the last call.
    ///
    /// Invariant: the subscriber's buffer holds one sample per publisher (`buffer_size(1)` with
    /// safe overflow), so the first genuine sample received is the newest.
    pub fn latest(&mut self) -> Option<T> {
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    let id = sample.header().publisher_id();
                    if self.origin.genuine(id, &self.service) {
                        return Some(*sample);
                    }
                }
                Ok(None) => return None,
                Err(_) => {
                    self.receive_failures += 1;
                    return None;
                }
            }
        }
    }

    /// Receives every waiting sample (one per publisher at most: each has a buffer of 1) and
    /// returns the last genuine one for which `accept` holds. A control loop passes its input
    /// guard: a second publisher on the topic (a forger, a replay) is refused by origin and
    /// cannot hide behind the genuine one, and a refused sample never displaces a good one.
    pub fn newest(&mut self, mut accept: impl FnMut(&T) -> bool) -> Option<T> {
        let mut newest = None;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    let id = sample.header().publisher_id();
                    if self.origin.genuine(id, &self.service) && accept(&sample) {
                        newest = Some(*sample);
                    }
                }
                Ok(None) => return newest,
                Err(_) => {
                    self.receive_failures += 1;
                    return newest;
                }
            }
        }
    }

    /// Hands every waiting sample, oldest first, to `f` (a queue subscriber); returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(&T)) -> usize {
        self.drain_from(|_, v| f(v))
    }

    /// [`Sub::drain`], telling of each sample whether its publisher is the topic's origin (a
    /// queue subscriber that keeps the genuine stream apart from the forged traffic).
    pub fn drain_checked(&mut self, mut f: impl FnMut(bool, &T)) -> usize {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    let genuine = self
                        .origin
                        .genuine(sample.header().publisher_id(), &self.service);
                    f(genuine, &sample);
                    n += 1;
                }
                Ok(None) => return n,
                Err(_) => {
                    self.receive_failures += 1;
                    return n;
                }
            }
        }
    }

    /// [`Sub::drain`], with the id of the publisher of each sample.
    pub fn drain_from(&mut self, mut f: impl FnMut(PublisherId, &T)) -> usize {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    f(sample.header().publisher_id(), &sample);
                    n += 1;
                }
                Ok(None) => return n,
                Err(_) => {
                    self.receive_failures += 1;
                    return n;
                }
            }
        }
    }

    /// Receive calls that failed so far.
    pub fn receive_failures(&self) -> u64 {
        self.receive_failures
    }

    /// Waits for a sample for which `is_step` holds (the lockstep driver: the sample of step k),
    /// polling with back-off: yield the core between polls (one node of the chain works at a time;
    /// spinning instead was measured to slow a 2-core lockstep run down tenfold), then, after
    /// 2048 empty polls, sleep 20 us between polls. `idle` runs every 256 polls (the node refreshes
    /// its own publishers there).
    pub fn wait_for_step(
        &mut self,
        mut is_step: impl FnMut(&T) -> bool,
        stop: &AtomicBool,
        timeout: Duration,
        mut idle: impl FnMut(),
    ) -> Result<T, WaitError> {
        let began = Instant::now();
        let mut polls: u32 = 0;
        loop {
            if let Some(v) = self.latest()
                && is_step(&v)
            {
                return Ok(v);
            }
            if stop.load(Ordering::Relaxed) {
                return Err(WaitError::Stopped);
            }
            polls = polls.saturating_add(1);
            if polls.is_multiple_of(256) {
                idle();
            }
            if polls < 2048 {
                std::thread::yield_now();
            } else {
                if began.elapsed() > timeout {
                    return Err(WaitError::TimedOut);
                }
                std::thread::sleep(Duration::from_micros(20));
            }
        }
    }
}
