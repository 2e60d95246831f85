//! The writer thread of a recording: records come from the telemetry loop through a bounded
//! queue (a slow disk never slows that loop; a full queue is a counted drop in real time, a wait
//! in lockstep), go into the MCAP file, and the file is finalised when the queue closes.

use cfmmr_runtime::node::report::RecordingReport;
use cfmmr_runtime::wire::{MAX_MESSAGE_BYTES, WireMessage};
use cfmmr_telemetry::record::Recorder;
use std::time::Duration;

/// One record on its way to the writer thread: a fixed-size value, so queueing a wire sample
/// never allocates.
// The size difference is the point: every slot of the preallocated queue holds any sample;
// boxing it would allocate per message.
#[allow(clippy::large_enum_variant)]
pub(super) enum Rec {
    /// A wire message: its struct's bytes (the writer adds the CDR header).
    Wire {
        channel: u16,
        log_time_ns: u64,
        len: usize,
        bytes: [u8; MAX_MESSAGE_BYTES],
    },
    /// A low-rate JSON message (an event, a histogram snapshot, the summary): the only kind that
    /// owns memory, allocated when it happens, never per sample.
    Json {
        channel: u16,
        log_time_ns: u64,
        text: String,
    },
}

impl Rec {
    /// A wire message on `channel`, logged at its stamp.
    pub(super) fn wire<T: WireMessage>(channel: u16, log_time_ns: u64, v: &T) -> Self {
        let src = v.as_bytes();
        let mut bytes = [0u8; MAX_MESSAGE_BYTES];
        let len = src.len().min(MAX_MESSAGE_BYTES);
        bytes[..len].copy_from_slice(&src[..len]);
        Self::Wire {
            channel,
            log_time_ns,
            len,
            bytes,
        }
    }
}

/// The queue to the writer thread.
pub(super) struct Sink {
    pub(super) tx: crossbeam_channel::Sender<Rec>,
    /// Lockstep: wait for room (the plant waits for telemetry in turn, so nothing is lost).
    /// Real time: never wait; a full queue is a counted drop.
    pub(super) wait: bool,
}

impl Sink {
    /// Queues `r`; false when it was dropped.
    pub(super) fn push(&self, r: Rec) -> bool {
        if self.wait {
            self.tx.send(r).is_ok()
        } else {
            self.tx.try_send(r).is_ok()
        }
    }

    /// Queues `r`, waiting for room whatever the mode (the run is ending: nothing may be lost).
    pub(super) fn push_waiting(&self, r: Rec) {
        let _ = self.tx.send(r);
    }
}

/// The writer thread: every queued record into the file, then the summary and indexes. With
/// `flush`, the open chunk is closed and written out at least that often, so a SIGKILL loses no
/// more than that (the supervisor recovers the file).
pub(super) fn write_records(
    mut rec: Recorder,
    rx: &crossbeam_channel::Receiver<Rec>,
    path: String,
    flush: Option<Duration>,
) -> RecordingReport {
    let mut messages = 0u64;
    let mut error = None;
    let mut flushed = std::time::Instant::now();
    let mut unflushed = false;
    loop {
        let next = match flush {
            Some(every) => rx.recv_timeout(every.saturating_sub(flushed.elapsed())),
            None => rx
                .recv()
                .map_err(|_| crossbeam_channel::RecvTimeoutError::Disconnected),
        };
        let r = match next {
            Ok(r) => r,
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                if unflushed && let Err(e) = rec.flush() {
                    error.get_or_insert(e.to_string());
                }
                unflushed = false;
                flushed = std::time::Instant::now();
                continue;
            }
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        };
        unflushed = true;
        if let Some(every) = flush
            && flushed.elapsed() >= every
        {
            if let Err(e) = rec.flush() {
                error.get_or_insert(e.to_string());
            }
            flushed = std::time::Instant::now();
        }
        let written = match &r {
            Rec::Json {
                channel,
                log_time_ns,
                text,
            } => rec.write_json(*channel, *log_time_ns, text),
            Rec::Wire {
                channel,
                log_time_ns,
                len,
                bytes,
            } => rec.write(*channel, *log_time_ns, *log_time_ns, &bytes[..*len]),
        };
        match written {
            Ok(()) => messages += 1,
            Err(e) => {
                error.get_or_insert(e.to_string());
            }
        }
    }
    if let Err(e) = rec.finish() {
        error.get_or_insert(e.to_string());
    }
    let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
    RecordingReport {
        path,
        messages,
        bytes,
        error,
    }
}
