//! Wire messages: every sample that crosses a process boundary, defined in one place, and the
//! one table of the topics that carry them ([`topics`]).
//!
//! Each message is a fixed-size `#[repr(C)]` struct whose fields are all 8 bytes wide (`f64`,
//! `u64`, `i64`, or arrays and structs of them), so the layout has no padding and the bytes are
//! the same in every process; field order is part of the protocol. Each carries the plant step it
//! belongs to, the simulated time, and the monotonic timestamp (`stamp_ns`, CLOCK_MONOTONIC) of
//! the plant sample it descends from, so latency can be traced end to end. Layouts are asserted
//! at compile time in [`messages`].
//!
//! The in-process closed loop passes the same structs between the same step functions, which is
//! what makes the multi-process lockstep run equal `simulate` bit for bit.
//!
//! Behind the 4-byte CDR little-endian header `00 01 00 00`, the bytes of each struct are valid
//! CDR for the `ros2msg` schema of [`WireMessage::SCHEMA`] (every field 8-byte aligned, fixed
//! arrays without a length): MCAP records them with zero serialisation cost, and Foxglove and the
//! official readers decode them.
//!
//! This module knows nothing of the plant, the controllers or any process: it is the protocol.

#![allow(unsafe_code)]

pub mod messages;
pub mod topics;

pub use messages::{
    AxleReferenceMsg, AxleTruthWire, ClockOffset, KinematicStatus, LoopTiming, NodeExit,
    SensorSample, TEXT_BLOB_BYTES, TextBlob, TorqueCommand, TruthSample,
};
pub use topics::{
    Message, MessageVisitor, NodeKind, OS_BASELINE, TimingSource, Topic, WireVisitor,
};

use iceoryx2::prelude::ZeroCopySend;
use std::fmt::Debug;

/// The CDR encapsulation header for little-endian plain CDR.
pub const CDR_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The largest train the messages carry (`TruthSample` has one slot per axle), and so the
/// largest the runtime runs.
pub const MAX_AXLES: usize = 16;

/// A sample that travels through shared memory: a plain `Copy` value iceoryx2 can send, with the
/// bytes it is carried as elsewhere (in a recording, over a bridge).
pub trait Sample: Copy + Debug + ZeroCopySend + 'static {
    /// Its type's name (the ros2msg schema name of a [`WireMessage`]).
    const TYPE_NAME: &'static str;
    /// Appends the bytes it travels as to `out`.
    fn to_payload(&self, out: &mut Vec<u8>);
    /// The sample from such bytes; `None` when they are not one of this type.
    fn from_payload(payload: &[u8]) -> Option<Self>;
    /// Replaces each CLOCK_MONOTONIC time it carries (its stamp, an axle's `acted_ns`) with
    /// `f` of it: how a bridge moves a sample onto the receiving host's clock.
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64);
}

/// A wire message: a `#[repr(C)]` struct without padding, recordable as CDR.
///
/// # Safety
/// Implementors are `#[repr(C)]`, `Copy`, and made only of 8-byte fields (so no padding bytes).
pub unsafe trait WireMessage: Copy + Debug + ZeroCopySend + 'static {
    /// The ros2msg schema name.
    const SCHEMA_NAME: &'static str;
    /// The ros2msg schema text, field by field in struct order.
    const SCHEMA: &'static str;
    /// The sizes of this message in earlier versions of the protocol: fields are only ever
    /// appended, so an older message is a prefix of this one, read with its new fields zero.
    const PREVIOUS_SIZES: &'static [usize] = &[];

    /// The message, by reference, as one of the closed set.
    fn any(&self) -> AnySample<'_>;

    /// [`Sample::map_stamps`]: each CLOCK_MONOTONIC time of the message replaced by `f` of it.
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64);

    /// The struct's bytes (host order: little-endian on every target this runs on).
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: the trait's contract: repr(C), no padding, plain 8-byte fields, so every byte
        // of the struct is initialised and the slice covers exactly the struct.
        unsafe { std::slice::from_raw_parts((self as *const Self).cast::<u8>(), size_of::<Self>()) }
    }

    /// The message from a recorded CDR payload (the 4-byte little-endian CDR header, then the
    /// struct's bytes); `None` when the header or the length is not that of this type.
    fn from_cdr(data: &[u8]) -> Option<Self> {
        let body = data.strip_prefix(&CDR_HEADER[..])?;
        Self::from_bytes(body)
    }

    /// The message from the struct's bytes alone (or an earlier version's, a prefix of them);
    /// `None` when the length is not one of this type's.
    fn from_bytes(body: &[u8]) -> Option<Self> {
        if body.len() == size_of::<Self>() {
            // SAFETY: `body` holds exactly size_of::<Self>() bytes; every bit pattern is a valid
            // value of a struct made only of u64, i64 and f64 fields (the trait's contract),
            // and read_unaligned makes no alignment demand on the slice.
            return Some(unsafe { std::ptr::read_unaligned(body.as_ptr().cast::<Self>()) });
        }
        if !Self::PREVIOUS_SIZES.contains(&body.len()) || body.len() > size_of::<Self>() {
            return None;
        }
        // SAFETY: all-zero bytes are a valid value of a struct made only of u64, i64 and f64
        // fields (the trait's contract); the copy writes body.len() <= size_of::<Self>() bytes
        // (checked above) into the value's own bytes, which it owns.
        unsafe {
            let mut v: Self = std::mem::zeroed();
            std::ptr::copy_nonoverlapping(
                body.as_ptr(),
                (&mut v as *mut Self).cast::<u8>(),
                body.len(),
            );
            Some(v)
        }
    }
}

/// A wire message travels as its CDR payload: the header, then the struct's bytes.
impl<T: WireMessage> Sample for T {
    const TYPE_NAME: &'static str = T::SCHEMA_NAME;
    fn to_payload(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&CDR_HEADER);
        out.extend_from_slice(self.as_bytes());
    }
    fn from_payload(payload: &[u8]) -> Option<Self> {
        T::from_cdr(payload)
    }
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        WireMessage::map_stamps(self, f);
    }
}

/// The run summary travels as its stamp and its text (UTF-8 JSON), not the 32 KiB of the blob.
impl Sample for TextBlob {
    const TYPE_NAME: &'static str = "cfmmr/msg/TextBlob";
    fn to_payload(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.stamp_ns.to_le_bytes());
        out.extend_from_slice(self.as_str().as_bytes());
    }
    fn from_payload(payload: &[u8]) -> Option<Self> {
        let (stamp, text) = payload.split_at_checked(8)?;
        let stamp = u64::from_le_bytes(stamp.try_into().ok()?);
        Some(TextBlob::new(stamp, std::str::from_utf8(text).ok()?))
    }
    fn map_stamps(&mut self, f: &mut dyn FnMut(u64) -> u64) {
        self.stamp_ns = f(self.stamp_ns);
    }
}

/// One wire message of any type, by reference: what a consumer of every topic (telemetry, the
/// live view) matches on to pick the ones it has a use for.
#[derive(Debug, Clone, Copy)]
pub enum AnySample<'a> {
    /// `sensors/<i>`.
    Sensor(&'a SensorSample),
    /// `truth`.
    Truth(&'a TruthSample),
    /// `reference/<i>`.
    Reference(&'a AxleReferenceMsg),
    /// `kinematic`.
    Kinematic(&'a KinematicStatus),
    /// `torque/<i>`.
    Torque(&'a TorqueCommand),
    /// `timing/<node>` and the control-plane topics.
    Timing(&'a LoopTiming),
    /// `supervisor/exits`.
    Exit(&'a NodeExit),
    /// `clock`.
    Clock(&'a ClockOffset),
}

impl AnySample<'_> {
    /// The monotonic stamp the sample carries (ns): its log time in a recording.
    pub fn stamp_ns(self) -> u64 {
        match self {
            Self::Sensor(s) => s.stamp_ns,
            Self::Truth(s) => s.stamp_ns,
            Self::Reference(s) => s.stamp_ns,
            Self::Kinematic(s) => s.stamp_ns,
            Self::Torque(s) => s.stamp_ns,
            Self::Timing(s) => s.stamp_ns,
            Self::Exit(s) => s.stamp_ns,
            Self::Clock(s) => s.stamp_ns,
        }
    }

    /// The simulated time of the plant step the sample belongs to (ns); `None` for a node's
    /// exit, which has none. (The OS baseline's timing says 0: its recorder knows it has none.)
    pub fn sim_time_ns(self) -> Option<u64> {
        let s = match self {
            Self::Sensor(s) => s.sim_time_s,
            Self::Truth(s) => s.sim_time_s,
            Self::Reference(s) => s.sim_time_s,
            Self::Kinematic(s) => s.sim_time_s,
            Self::Torque(s) => s.sim_time_s,
            Self::Timing(s) => s.sim_time_s,
            Self::Exit(_) | Self::Clock(_) => return None,
        };
        (s.is_finite() && s >= 0.0).then(|| (s * 1e9).round() as u64)
    }
}

/// The largest wire message, in bytes: a buffer this large holds any of them.
pub const MAX_MESSAGE_BYTES: usize = {
    let sizes = [
        size_of::<SensorSample>(),
        size_of::<TruthSample>(),
        size_of::<AxleReferenceMsg>(),
        size_of::<KinematicStatus>(),
        size_of::<TorqueCommand>(),
        size_of::<LoopTiming>(),
        size_of::<NodeExit>(),
        size_of::<ClockOffset>(),
    ];
    let mut max = 0;
    let mut i = 0;
    while i < sizes.len() {
        if sizes[i] > max {
            max = sizes[i];
        }
        i += 1;
    }
    max
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wire_messages_round_trip_through_cdr() {
        let t = LoopTiming {
            cycle: 3,
            wake_latency_ns: -5,
            ..LoopTiming::default()
        };
        let mut cdr = CDR_HEADER.to_vec();
        cdr.extend_from_slice(t.as_bytes());
        assert_eq!(LoopTiming::from_cdr(&cdr), Some(t));
        assert_eq!(LoopTiming::from_cdr(&cdr[..cdr.len() - 1]), None);
        assert_eq!(LoopTiming::from_cdr(t.as_bytes()), None);
        assert_eq!(NodeExit::from_cdr(&cdr), None);
        // A message of an earlier protocol version reads with its new fields zero.
        let old = &t.as_bytes()[..8 * 8];
        assert_eq!(LoopTiming::from_bytes(old), Some(t));
        assert_eq!(LoopTiming::from_bytes(&old[..7 * 8]), None);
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
        s.to_payload(&mut buf);
        assert_eq!(&buf[..4], &CDR_HEADER);
        assert_eq!(&buf[4..], s.as_bytes());
        assert_eq!(SensorSample::from_payload(&buf), Some(s));
        assert_eq!(
            TorqueCommand::from_payload(&buf),
            None,
            "another type's size is refused"
        );

        let blob = TextBlob::new(42, r#"{"converged":true}"#);
        buf.clear();
        blob.to_payload(&mut buf);
        assert_eq!(buf.len(), 8 + blob.as_str().len());
        let back = TextBlob::from_payload(&buf).expect("decodes");
        assert_eq!((back.stamp_ns, back.as_str()), (42, blob.as_str()));
        assert!(TextBlob::from_payload(&[1, 2, 3]).is_none());
    }

    #[test]
    fn the_largest_message_is_the_truth() {
        assert_eq!(MAX_MESSAGE_BYTES, size_of::<TruthSample>());
    }
}
