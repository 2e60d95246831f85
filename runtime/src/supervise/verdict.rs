//! Whom a failed run blames. A lockstep node that gives up because a peer fell silent names the
//! peer, but the peer may itself be waiting for a third node: when the kinematic node freezes,
//! the plant waits for its status while the axles wait for the plant's sensors, and an axle
//! that times out a moment before the plant names the plant. So a silence is not judged at once:
//! the supervisor follows the chain of nodes that named each other to the one that did not
//! report (still running, frozen) or ended on its own, waiting up to the reporter's timeout
//! (plus a second) for the rest of the chain to report.

use super::children::Running;
use super::{Outcome, RunOutcome, recording_error};
use crate::node::report::SilentPeer;
use crate::rt;
use crate::wire::NodeKind;
use std::time::{Duration, Instant};

/// How much longer than the first reporter's own timeout the others get to report.
const CHAIN_MARGIN: Duration = Duration::from_secs(1);

/// What the supervisor saw of the run while it watched.
#[derive(Debug, Default)]
pub(super) struct Watched {
    pub(super) outcome: Option<Outcome>,
    pub(super) failure: Option<String>,
    pub(super) failure_detected_ns: Option<u64>,
    /// A silence reported and not yet judged: the first reporter, and until when the others
    /// may report.
    weighing: Option<(usize, Instant)>,
}

impl Watched {
    /// The outcome so far as the JSON `supervisor/outcome` carries.
    pub(super) fn json(&self) -> String {
        let o = RunOutcome {
            outcome: self.outcome.unwrap_or(Outcome::NodeFailed),
            failure: self.failure.clone(),
            failure_detected_ns: self.failure_detected_ns,
        };
        serde_json::to_string(&o).unwrap_or_default()
    }

    /// A silence has been reported and is not judged yet.
    pub(super) fn weighing(&self) -> bool {
        self.weighing.is_some()
    }

    /// Node `r` (of `all`) ended before its part was done: the failure, when it can be judged
    /// now (the node to blame); a silence it reports is judged by [`Watched::settle`].
    pub(super) fn ended_badly(
        &mut self,
        all: &[Running],
        r: usize,
        steps: u64,
    ) -> Option<NodeKind> {
        self.failure_detected_ns.get_or_insert_with(rt::now_ns);
        if self.weighing.is_some() {
            return None;
        }
        match silence(&all[r]) {
            Some(s) if recording_error(&all[r]).is_none() => {
                let wait = Duration::from_secs_f64(s.waited_s.max(0.0)) + CHAIN_MARGIN;
                self.weighing = Some((r, Instant::now() + wait));
                None
            }
            _ => Some(self.failed(all, r, steps)),
        }
    }

    /// Judges a reported silence once the chain of nodes that named each other ends at one
    /// that ended on its own, or once the others have had their time to report: the node to
    /// blame.
    pub(super) fn settle(&mut self, all: &[Running], steps: u64) -> Option<NodeKind> {
        let (first, until) = self.weighing?;
        let last = chain_end(all, first);
        let waiting_on_a_live_peer = peer(all, last).is_some_and(|p| all[p].status.is_none());
        if waiting_on_a_live_peer && Instant::now() < until {
            return None;
        }
        self.weighing = None;
        Some(self.failed(all, last, steps))
    }

    /// The failure of the run: `r` (of `all`) ended before its part was done. A node that gave
    /// up because a peer fell silent names that peer, and the peer is blamed.
    fn failed(&mut self, all: &[Running], r: usize, steps: u64) -> NodeKind {
        self.outcome = Some(Outcome::NodeFailed);
        let node = &all[r];
        if let Some(e) = recording_error(node) {
            self.outcome = Some(Outcome::RecordingFailed);
            self.failure = Some(e);
            return node.kind;
        }
        match (silence(node), peer(all, r)) {
            (Some(s), Some(p)) => {
                let p = &all[p];
                self.failure = Some(format!(
                    "{} (pid {}) fell silent at step {}: {} waited {} s for its {}",
                    p.kind.name(),
                    p.child.id(),
                    s.step,
                    node.kind.name(),
                    s.waited_s,
                    s.what
                ));
                p.kind
            }
            _ => {
                self.failure = Some(node.end(steps));
                node.kind
            }
        }
    }
}

/// The silence node `r` reported, if it gave up on one.
fn silence(r: &Running) -> Option<&SilentPeer> {
    r.failure.as_ref()?.silent.as_ref()
}

/// The node `all[r]` named as silent, if it named one of the run's nodes.
fn peer(all: &[Running], r: usize) -> Option<usize> {
    let kind = NodeKind::parse(&silence(&all[r])?.peer)?;
    all.iter().position(|p| p.kind == kind)
}

/// Follows the nodes that named each other as silent from `r`: the last one whose peer has not
/// ended (or ended on its own, not on a silence), or that closes a circle.
fn chain_end(all: &[Running], mut r: usize) -> usize {
    let mut seen = vec![r];
    while let Some(p) = peer(all, r) {
        if all[p].status.is_none() || seen.contains(&p) {
            break;
        }
        seen.push(p);
        r = p;
        if silence(&all[r]).is_none() {
            break;
        }
    }
    r
}
