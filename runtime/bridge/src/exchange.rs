//! The clock exchanges over Zenoh ([`crate::clock`] holds the estimate): each bridge answers
//! on `cfmmr-clock/<RUN>/<its Zenoh id>` with the times it took the query and sent the answer,
//! and asks every other bridge of the run every `clock_ms`. The key space is apart from the
//! run's topics (`cfmmr/<RUN>/...`), so the relay never sees it.
//!
//! An answer's payload, little-endian: `t2` (u64), `t3` (u64), flags (u64: bit 0, this host is
//! the run's host), the answering bridge's Zenoh id (16 bytes).

use crate::BridgeError;
use crate::clock::Exchange;
use crate::links::zenoh_err;
use cfmmr_runtime::rt::now_ns;
use crossbeam_channel::Sender;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::sample::Locality;

/// A bridge's Zenoh id, as its answers and samples carry it.
pub(crate) type PeerId = [u8; 16];

/// The low 64 bits of a peer's id (in [`cfmmr_runtime::wire::ClockOffset::peer`]).
pub(crate) fn peer_code(id: &PeerId) -> u64 {
    let mut low = [0; 8];
    low.copy_from_slice(&id[..8]);
    u64::from_le_bytes(low)
}

/// How long an exchange waits for its answers: one that takes longer says little of the clock.
const ANSWER_TIMEOUT: Duration = Duration::from_millis(500);

const ANSWER_BYTES: usize = 8 * 3 + 16;

/// One answer to this bridge's question.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Answer {
    pub(crate) peer: PeerId,
    pub(crate) exchange: Exchange,
    pub(crate) run_host: bool,
}

fn key(run_id: &str, id: &str) -> String {
    format!("cfmmr-clock/{run_id}/{id}")
}

/// Answers the other bridges' questions until dropped; `run_host` says whether this host is
/// the run's, at the time of each answer.
pub(crate) fn serve(
    session: &zenoh::Session,
    run_id: &str,
    run_host: Arc<AtomicBool>,
) -> Result<zenoh::query::Queryable<()>, BridgeError> {
    let id: PeerId = session.zid().to_le_bytes();
    let own = key(run_id, &session.zid().to_string());
    let reply_key = own.clone();
    session
        .declare_queryable(own)
        .allowed_origin(Locality::Remote)
        .callback(move |query| {
            let t2 = now_ns();
            let mut payload = Vec::with_capacity(ANSWER_BYTES);
            payload.extend_from_slice(&t2.to_le_bytes());
            let flags = u64::from(run_host.load(Ordering::Relaxed));
            let t3 = now_ns();
            payload.extend_from_slice(&t3.to_le_bytes());
            payload.extend_from_slice(&flags.to_le_bytes());
            payload.extend_from_slice(&id);
            let _ = query.reply(reply_key.as_str(), payload).wait();
        })
        .wait()
        .map_err(zenoh_err)
}

/// Asks every other bridge of the run; their answers go to `answers` as they come.
pub(crate) fn ask(
    session: &zenoh::Session,
    run_id: &str,
    answers: &Sender<Answer>,
) -> Result<(), BridgeError> {
    let answers = answers.clone();
    let t1 = now_ns();
    session
        .get(key(run_id, "*"))
        .allowed_destination(Locality::Remote)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(ANSWER_TIMEOUT)
        .callback(move |reply| {
            let t4 = now_ns();
            if let Ok(sample) = reply.result()
                && let Some(answer) = parse(&sample.payload().to_bytes(), t1, t4)
            {
                let _ = answers.try_send(answer);
            }
        })
        .wait()
        .map_err(zenoh_err)
}

/// An answer from its payload and this bridge's two times.
fn parse(payload: &[u8], t1: u64, t4: u64) -> Option<Answer> {
    if payload.len() != ANSWER_BYTES {
        return None;
    }
    let word = |i: usize| {
        let mut w = [0; 8];
        w.copy_from_slice(&payload[i * 8..i * 8 + 8]);
        u64::from_le_bytes(w)
    };
    let mut peer = [0; 16];
    peer.copy_from_slice(&payload[24..]);
    Some(Answer {
        peer,
        exchange: Exchange {
            t1,
            t2: word(0),
            t3: word(1),
            t4,
        },
        run_host: word(2) & 1 == 1,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_answer_parses_back_and_a_short_one_is_refused() {
        let mut payload = Vec::new();
        for w in [20_u64, 25, 1] {
            payload.extend_from_slice(&w.to_le_bytes());
        }
        let id: PeerId = std::array::from_fn(|i| i as u8);
        payload.extend_from_slice(&id);
        let a = parse(&payload, 10, 40).expect("an answer");
        assert_eq!(
            a,
            Answer {
                peer: id,
                exchange: Exchange {
                    t1: 10,
                    t2: 20,
                    t3: 25,
                    t4: 40
                },
                run_host: true,
            }
        );
        assert_eq!(peer_code(&id), u64::from_le_bytes([0, 1, 2, 3, 4, 5, 6, 7]));
        assert!(parse(&payload[..30], 10, 40).is_none());
    }
}
