//! The queue from the telemetry loop to the recording's writer thread: a single-producer,
//! single-consumer ring of bytes (`rtrb`) in which each record takes its own length, a 24-byte
//! header and the message's bytes, copied once from the sample it borrows.
//!
//! Before, the queue held fixed-size records, each as large as the largest message (the truth,
//! 1.6 KB): every 80-byte timing sample was zeroed, copied and moved as 1.6 KB, through 4096
//! slots (7 MB) that swept the caches the control loops share. Here a run's average record is
//! under 200 bytes and the ring defaults to 1 MiB.
//!
//! The writer sleeps while the ring is empty; the telemetry loop wakes it once per drain cycle
//! ([`Sink::wake`]), not once per record. A full ring is a counted drop in real time and a wait
//! in lockstep (the plant waits on telemetry in turn, so nothing is lost).
//!
//! Header, little-endian: body length (u32), kind (u8: 0 wire, 1 late genuine, 2 late forged,
//! 3 JSON), whether a simulated time follows (u8), channel or slot (u16), log time (u64),
//! simulated time (u64).

use cfmmr_runtime::wire::WireMessage;
use rtrb::{Consumer, Producer, RingBuffer};
use std::cell::RefCell;
use std::sync::OnceLock;
use std::thread::Thread;

const HEADER: usize = 24;

/// Bytes of ring per record of `record.queue_len`: 256, above a run's average record (under
/// 200 bytes with the header; the truth's 1.6 KB is one of 4 + 4 n a step).
pub(super) const BYTES_PER_RECORD: usize = 256;

/// One record, borrowed: the telemetry loop queues it straight from the sample, the writer
/// reads it straight from its buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Rec<'a> {
    /// A wire message's struct bytes (the writer adds the CDR header) on `channel`, its stamp and
    /// the simulated time of its step (what the writer's log clock makes its log time of).
    Wire {
        channel: u16,
        log_time_ns: u64,
        sim_ns: Option<u64>,
        bytes: &'a [u8],
    },
    /// A sample on a channel made at its first: one from a publisher that is not the topic's
    /// (`forged`: on `forged/<topic>`), or a genuine one of a topic that may never have any,
    /// recorded only once it does (`clock`, when a bridge runs); of the `slot`-th followed
    /// topic.
    Late {
        slot: u16,
        forged: bool,
        log_time_ns: u64,
        sim_ns: Option<u64>,
        bytes: &'a [u8],
    },
    /// A low-rate JSON message (an event, a histogram snapshot, the summary, the outcome).
    Json {
        channel: u16,
        log_time_ns: u64,
        text: &'a str,
    },
}

impl<'a> Rec<'a> {
    /// A wire message on `channel` with its stamp.
    pub(super) fn wire<T: WireMessage>(channel: u16, log_time_ns: u64, v: &'a T) -> Self {
        Self::wire_at(channel, log_time_ns, v.any().sim_time_ns(), v)
    }

    /// A wire message on `channel` with its stamp and the simulated time it belongs to (`None`:
    /// none, as for the OS baseline's timing).
    pub(super) fn wire_at<T: WireMessage>(
        channel: u16,
        log_time_ns: u64,
        sim_ns: Option<u64>,
        v: &'a T,
    ) -> Self {
        Self::Wire {
            channel,
            log_time_ns,
            sim_ns,
            bytes: v.as_bytes(),
        }
    }

    /// A sample of the `slot`-th followed topic on a channel made at its first (`forged`: one
    /// from a publisher that is not the topic's).
    pub(super) fn late<T: WireMessage>(
        slot: usize,
        forged: bool,
        log_time_ns: u64,
        v: &'a T,
    ) -> Self {
        Self::Late {
            slot: u16::try_from(slot).unwrap_or(u16::MAX),
            forged,
            log_time_ns,
            sim_ns: v.any().sim_time_ns(),
            bytes: v.as_bytes(),
        }
    }

    /// The header and the body.
    fn encode(&self) -> ([u8; HEADER], &'a [u8]) {
        let (kind, id, log_time_ns, sim_ns, body) = match *self {
            Self::Wire {
                channel,
                log_time_ns,
                sim_ns,
                bytes,
            } => (0u8, channel, log_time_ns, sim_ns, bytes),
            Self::Late {
                slot,
                forged,
                log_time_ns,
                sim_ns,
                bytes,
            } => (1 + u8::from(forged), slot, log_time_ns, sim_ns, bytes),
            Self::Json {
                channel,
                log_time_ns,
                text,
            } => (3, channel, log_time_ns, None, text.as_bytes()),
        };
        let mut h = [0u8; HEADER];
        h[..4].copy_from_slice(&(body.len() as u32).to_le_bytes());
        h[4] = kind;
        h[5] = u8::from(sim_ns.is_some());
        h[6..8].copy_from_slice(&id.to_le_bytes());
        h[8..16].copy_from_slice(&log_time_ns.to_le_bytes());
        h[16..24].copy_from_slice(&sim_ns.unwrap_or(0).to_le_bytes());
        (h, body)
    }

    /// The record of a header and its body; `None` for a kind no [`Rec`] has.
    fn decode(h: &[u8; HEADER], body: &'a [u8]) -> Option<Self> {
        let id = u16::from_le_bytes([h[6], h[7]]);
        let word = |i: usize| {
            let mut w = [0u8; 8];
            w.copy_from_slice(&h[i..i + 8]);
            u64::from_le_bytes(w)
        };
        let log_time_ns = word(8);
        let sim_ns = (h[5] == 1).then(|| word(16));
        Some(match h[4] {
            0 => Self::Wire {
                channel: id,
                log_time_ns,
                sim_ns,
                bytes: body,
            },
            k @ (1 | 2) => Self::Late {
                slot: id,
                forged: k == 2,
                log_time_ns,
                sim_ns,
                bytes: body,
            },
            3 => Self::Json {
                channel: id,
                log_time_ns,
                text: std::str::from_utf8(body).ok()?,
            },
            _ => return None,
        })
    }
}

/// Copies `parts` one after the other into the two halves of a ring chunk.
fn copy_into(parts: [&[u8]; 2], (first, second): (&mut [u8], &mut [u8])) {
    let mut at = 0;
    for mut part in parts {
        while !part.is_empty() {
            let dst = if at < first.len() {
                &mut first[at..]
            } else {
                &mut second[at - first.len()..]
            };
            let n = part.len().min(dst.len());
            dst[..n].copy_from_slice(&part[..n]);
            part = &part[n..];
            at += n;
        }
    }
}

/// The telemetry loop's end of the queue.
pub(super) struct Sink {
    producer: RefCell<Producer<u8>>,
    /// Lockstep: wait for room (the plant waits for telemetry in turn, so nothing is lost).
    /// Real time: never wait; a full ring is a counted drop.
    wait: bool,
    /// The writer thread, woken after each drain cycle.
    writer: OnceLock<Thread>,
}

/// The writer thread's end of the queue.
pub(super) struct Source {
    consumer: Consumer<u8>,
    buf: Vec<u8>,
}

/// A queue of `bytes` bytes; `wait`: a full queue is waited on, not a drop.
pub(super) fn queue(bytes: usize, wait: bool) -> (Sink, Source) {
    let (producer, consumer) = RingBuffer::new(bytes.max(HEADER));
    (
        Sink {
            producer: RefCell::new(producer),
            wait,
            writer: OnceLock::new(),
        },
        Source {
            consumer,
            buf: Vec::with_capacity(64 * 1024),
        },
    )
}

impl Sink {
    /// The writer thread to wake.
    pub(super) fn wake_up(&self, writer: Thread) {
        let _ = self.writer.set(writer);
    }

    /// Queues `r`; false when it was dropped (a full ring in real time, or a record larger than
    /// the ring).
    pub(super) fn push(&self, r: Rec<'_>) -> bool {
        self.push_as(r, self.wait)
    }

    /// Queues `r`, waiting for room whatever the mode (the run is ending: nothing may be lost).
    pub(super) fn push_waiting(&self, r: Rec<'_>) {
        self.push_as(r, true);
    }

    fn push_as(&self, r: Rec<'_>, wait: bool) -> bool {
        let (header, body) = r.encode();
        let n = HEADER + body.len();
        let Ok(mut producer) = self.producer.try_borrow_mut() else {
            return false;
        };
        if n > producer.buffer().capacity() {
            return false;
        }
        loop {
            match producer.write_chunk(n) {
                Ok(mut chunk) => {
                    copy_into([&header, body], chunk.as_mut_slices());
                    chunk.commit_all();
                    return true;
                }
                Err(_) if wait => {
                    self.wake();
                    std::thread::yield_now();
                }
                Err(_) => return false,
            }
        }
    }

    /// Wakes the writer: there is something to write (once per drain cycle).
    pub(super) fn wake(&self) {
        if let Some(t) = self.writer.get() {
            t.unpark();
        }
    }
}

impl Drop for Sink {
    /// The writer finishes once it has written what is left.
    fn drop(&mut self) {
        self.wake();
    }
}

/// What [`Source::next`] found.
pub(super) enum Next<'a> {
    /// A record.
    Record(Rec<'a>),
    /// Bytes that are no record (cannot happen with this queue's own writer; skipped).
    Garbled,
    /// Nothing queued.
    Empty,
}

impl Source {
    /// The next record, if one is queued.
    pub(super) fn next(&mut self) -> Next<'_> {
        let c = &mut self.consumer;
        if c.slots() < HEADER {
            return Next::Empty;
        }
        let mut h = [0u8; HEADER];
        if let Ok(chunk) = c.read_chunk(HEADER) {
            let (a, b) = chunk.as_slices();
            h[..a.len()].copy_from_slice(a);
            h[a.len()..].copy_from_slice(b);
        }
        let len = u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize;
        let Ok(chunk) = c.read_chunk(HEADER + len) else {
            // The producer commits a record whole: its body cannot be missing.
            return Next::Empty;
        };
        let (a, b) = chunk.as_slices();
        self.buf.clear();
        self.buf.extend_from_slice(a);
        self.buf.extend_from_slice(b);
        chunk.commit_all();
        match Rec::decode(&h, &self.buf[HEADER..]) {
            Some(r) => Next::Record(r),
            None => Next::Garbled,
        }
    }

    /// The telemetry loop is gone (its end dropped): what is queued is all there will be.
    pub(super) fn closed(&self) -> bool {
        self.consumer.is_abandoned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cfmmr_runtime::wire::{LoopTiming, TruthSample};

    fn take(source: &mut Source) -> Vec<String> {
        let mut seen = Vec::new();
        while let Next::Record(r) = source.next() {
            seen.push(format!("{r:?}"));
        }
        seen
    }

    #[test]
    fn records_come_out_as_they_went_in_across_the_ring_s_end() {
        let (sink, mut source) = queue(1000, false);
        let timing = LoopTiming {
            cycle: 7,
            sim_time_s: 0.25,
            ..LoopTiming::default()
        };
        let mut expected = Vec::new();
        // 13 rounds of 3 records (about 250 bytes a round) wrap the 1000-byte ring many times.
        for round in 0..13u64 {
            let records = [
                Rec::wire(3, 100 + round, &timing),
                Rec::late(2, round % 2 == 0, 200 + round, &timing),
                Rec::Json {
                    channel: 9,
                    log_time_ns: 300 + round,
                    text: "{\"kind\":\"overrun\"}",
                },
            ];
            for r in records {
                assert!(sink.push(r), "round {round}");
                expected.push(format!("{r:?}"));
            }
            let seen = take(&mut source);
            assert_eq!(seen, expected[expected.len() - 3..], "round {round}");
        }
        assert!(!source.closed());
        drop(sink);
        assert!(source.closed());
    }

    #[test]
    fn a_full_ring_drops_in_real_time_and_a_record_larger_than_it_is_refused() {
        let (sink, mut source) = queue(400, false);
        let truth = TruthSample::default();
        assert!(!sink.push(Rec::wire(1, 1, &truth)), "1.6 KB into 400 bytes");
        let timing = LoopTiming::default();
        let fits = (0..10)
            .filter(|_| sink.push(Rec::wire(1, 1, &timing)))
            .count();
        // 104 bytes a record: three fit in 400.
        assert_eq!(fits, 3);
        assert_eq!(take(&mut source).len(), 3);
        assert!(sink.push(Rec::wire(1, 1, &timing)), "room again once read");
    }

    #[test]
    fn a_waiting_sink_blocks_until_the_writer_makes_room() {
        let (sink, mut source) = queue(300, true);
        let timing = LoopTiming::default();
        let reader = std::thread::spawn(move || {
            let mut n = 0;
            while n < 50 {
                match source.next() {
                    Next::Record(_) => n += 1,
                    _ => std::thread::yield_now(),
                }
            }
            n
        });
        for _ in 0..50 {
            assert!(sink.push(Rec::wire(1, 1, &timing)));
        }
        assert_eq!(reader.join().ok(), Some(50));
    }
}
