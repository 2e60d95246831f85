//! Where a sample comes from. Every sample's header carries its publisher's id; the service's
//! dynamic config maps that id to the iceoryx2 node that made the publisher, and the node's id to
//! its process. A subscriber restricted to an [`Origin`] takes samples from that process alone,
//! so a second publisher on a topic (a forged controller, a stray replay) is refused however
//! well-formed its samples are. The verdict for a publisher is worked out once, when its first
//! sample arrives, and kept in a small table: nothing is allocated per sample.

use super::PublisherId;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

/// Who may publish on a topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// Anyone (no run roster to check against: a node started by hand, a tool).
    Any,
    /// The process with this id: the node the supervisor started for the topic.
    Process(u32),
    /// A bridge of run `run_id` on this host (`cfmmr bridge --prefix <run_id>`): the topic's
    /// node runs on another host.
    Bridge(String),
}

/// Publishers whose verdict is kept (a topic has two at most, but publishers come and go).
const KNOWN: usize = 8;

/// The origin check of one subscriber: its [`Origin`] and the verdicts on the publishers seen.
#[derive(Debug)]
pub(super) struct OriginFilter {
    origin: Origin,
    known: [(u128, bool); KNOWN],
    len: usize,
    next: usize,
    /// Samples refused so far.
    pub(super) refused: u64,
}

impl OriginFilter {
    pub(super) fn any() -> Self {
        Self::new(Origin::Any)
    }

    pub(super) fn new(origin: Origin) -> Self {
        Self {
            origin,
            known: [(0, false); KNOWN],
            len: 0,
            next: 0,
            refused: 0,
        }
    }

    /// Whether a sample of publisher `id` on `service` is genuine; a refusal is counted.
    pub(super) fn genuine<T: super::Payload>(
        &mut self,
        id: PublisherId,
        service: &PubSubFactory<ipc::Service, T, ()>,
    ) -> bool {
        if self.origin == Origin::Any {
            return true;
        }
        let key = id.value();
        let verdict = match self.known[..self.len].iter().find(|(k, _)| *k == key) {
            Some((_, v)) => *v,
            None => {
                let v = self.judge(id, service);
                // A full table forgets its oldest verdict.
                self.known[self.next] = (key, v);
                self.next = (self.next + 1) % KNOWN;
                self.len = (self.len + 1).min(KNOWN);
                v
            }
        };
        self.refused += u64::from(!verdict);
        verdict
    }

    /// The verdict on a publisher seen for the first time: its process against the origin.
    fn judge<T: super::Payload>(
        &self,
        id: PublisherId,
        service: &PubSubFactory<ipc::Service, T, ()>,
    ) -> bool {
        let mut pid = None;
        service.dynamic_config().list_publishers(|d| {
            if d.publisher_id == id {
                pid = d.node_id.pid::<ipc::Service>().ok().map(|p| p.value());
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        let Some(pid) = pid.and_then(|p| u32::try_from(p).ok()) else {
            // Gone already, or not a publisher of this service: not genuine.
            return false;
        };
        match &self.origin {
            Origin::Any => true,
            Origin::Process(p) => pid == *p,
            Origin::Bridge(run_id) => is_bridge_of(pid, run_id),
        }
    }
}

/// Process `pid` is a `cfmmr bridge` relaying run `run_id`. (Read once per new publisher: the
/// only allocation of the check.)
fn is_bridge_of(pid: u32, run_id: &str) -> bool {
    let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
        return false;
    };
    let words: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
    let has = |w: &[u8]| words.contains(&w);
    has(b"bridge")
        && words
            .windows(2)
            .any(|p| p[0] == b"--prefix" && p[1] == run_id.as_bytes())
}
