//! The writer thread of a recording: records come from the telemetry loop through a bounded
//! queue (a slow disk never slows that loop; a full queue is a counted drop in real time, a wait
//! in lockstep), go into the MCAP file, and the file is finalised when the queue closes.

use cfmmr_runtime::config::Config;
use cfmmr_runtime::node::report::RecordingReport;
use cfmmr_runtime::wire::{MAX_MESSAGE_BYTES, TruthSample, WireMessage};
use cfmmr_telemetry::record::Recorder;
use foxglove::Encode;
use std::time::Duration;

use crate::observe::LogClock;

/// The robot in 3D beside the truth it is drawn from: a `foxglove.SceneUpdate` (the live view's
/// scene) at most every `period_ns` of the run's simulated time (a lockstep run's log time is
/// squeezed), logged at its truth's log time, built and encoded here on the writer thread, never
/// in the telemetry loop.
pub(super) struct SceneChannel {
    channel: u16,
    truth: u16,
    period_ns: u64,
    next_ns: u64,
    target: [f64; 3],
    half_track_m: f64,
    buf: Vec<u8>,
    /// Scenes handed out to be written.
    written: u64,
}

impl SceneChannel {
    /// `hz` scenes a second on `channel`, drawn from the truth of channel `truth`.
    pub(super) fn new(channel: u16, truth: u16, hz: u32, config: &Config) -> Self {
        Self {
            channel,
            truth,
            period_ns: 1_000_000_000 / u64::from(hz.max(1)),
            next_ns: 0,
            target: config.scenario.target,
            half_track_m: config.robot.half_track_m,
            buf: Vec::with_capacity(4096),
            written: 0,
        }
    }

    /// The scene of the truth sample `bytes`, when one is due.
    fn of(&mut self, channel: u16, bytes: &[u8]) -> Option<&[u8]> {
        if channel != self.truth {
            return None;
        }
        let t = TruthSample::from_bytes(bytes)?;
        let sim_ns = (t.sim_time_s.max(0.0) * 1e9) as u64;
        if sim_ns < self.next_ns {
            return None;
        }
        self.next_ns = sim_ns.saturating_add(self.period_ns);
        self.buf.clear();
        crate::live::scene::scene(&t, self.target, self.half_track_m)
            .encode(&mut self.buf)
            .ok()?;
        self.written += 1;
        Some(&self.buf)
    }
}

/// One record on its way to the writer thread: a fixed-size value, so queueing a wire sample
/// never allocates.
// The size difference is the point: every slot of the preallocated queue holds any sample;
// boxing it would allocate per message.
#[allow(clippy::large_enum_variant)]
pub(super) enum Rec {
    /// A wire message: its struct's bytes (the writer adds the CDR header), its stamp and the
    /// simulated time of its step (what the writer's [`LogClock`] makes its log time of).
    Wire {
        channel: u16,
        log_time_ns: u64,
        sim_ns: Option<u64>,
        len: usize,
        bytes: [u8; MAX_MESSAGE_BYTES],
    },
    /// A sample on a channel made at its first: a sample from a publisher that is not the
    /// topic's (`forged`: on `forged/<topic>`), or a genuine one of a topic that may never
    /// have any, recorded only once it does (`clock`, when a bridge runs); of the `slot`-th
    /// followed topic.
    Late {
        slot: usize,
        forged: bool,
        log_time_ns: u64,
        sim_ns: Option<u64>,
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

/// A wire message's bytes in a fixed-size buffer, and how many of them are in use.
fn copy<T: WireMessage>(v: &T) -> (usize, [u8; MAX_MESSAGE_BYTES]) {
    let src = v.as_bytes();
    let mut bytes = [0u8; MAX_MESSAGE_BYTES];
    let len = src.len().min(MAX_MESSAGE_BYTES);
    bytes[..len].copy_from_slice(&src[..len]);
    (len, bytes)
}

impl Rec {
    /// A wire message on `channel` with its stamp.
    pub(super) fn wire<T: WireMessage>(channel: u16, log_time_ns: u64, v: &T) -> Self {
        Self::wire_at(channel, log_time_ns, v.any().sim_time_ns(), v)
    }

    /// A wire message on `channel` with its stamp and the simulated time it belongs to (`None`:
    /// none, as for the OS baseline's timing).
    pub(super) fn wire_at<T: WireMessage>(
        channel: u16,
        log_time_ns: u64,
        sim_ns: Option<u64>,
        v: &T,
    ) -> Self {
        let (len, bytes) = copy(v);
        Self::Wire {
            channel,
            log_time_ns,
            sim_ns,
            len,
            bytes,
        }
    }

    /// A sample of the `slot`-th followed topic on a channel made at its first (`forged`: one
    /// from a publisher that is not the topic's).
    pub(super) fn late<T: WireMessage>(slot: usize, forged: bool, log_time_ns: u64, v: &T) -> Self {
        let (len, bytes) = copy(v);
        Self::Late {
            slot,
            forged,
            log_time_ns,
            sim_ns: v.any().sim_time_ns(),
            len,
            bytes,
        }
    }
}

/// Channels made at their first sample: per followed topic, its name and schema, and its
/// `forged/<topic>` channel and its own (for a topic recorded only once it has a sample) once
/// made.
pub(super) struct LateChannels {
    topics: Vec<(String, &'static str, &'static str)>,
    channels: Vec<[Option<u16>; 2]>,
}

impl LateChannels {
    /// For the followed topics, in order: (name, schema name, ros2msg schema).
    pub(super) fn new(topics: Vec<(String, &'static str, &'static str)>) -> Self {
        let channels = vec![[None; 2]; topics.len()];
        Self { topics, channels }
    }

    /// The `slot`-th topic's channel of forgeries (`forged`) or its own, made the first time.
    fn channel(&mut self, rec: &mut Recorder, slot: usize, forged: bool) -> Option<u16> {
        let which = usize::from(!forged);
        if let Some(c) = self.channels.get(slot).and_then(|c| c[which]) {
            return Some(c);
        }
        let (topic, name, schema) = self.topics.get(slot)?;
        let channel_name = match forged {
            true => format!("forged/{topic}"),
            false => topic.clone(),
        };
        let c = rec.add_channel(&channel_name, name, schema).ok()?;
        self.channels[slot][which] = Some(c);
        Some(c)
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
/// more than that (the supervisor recovers the file). At the first write error (a full disk, an
/// I/O error) it stops writing, says so on `failed`, and counts what it could not write; the
/// file is finished as far as the disk lets it.
pub(super) fn write_records(
    rec: Recorder,
    rx: &crossbeam_channel::Receiver<Rec>,
    path: String,
    flush: Option<Duration>,
    (late, scene, clock): (LateChannels, Option<SceneChannel>, LogClock),
    failed: &std::sync::atomic::AtomicBool,
) -> RecordingReport {
    let mut w = Writer {
        rec,
        late,
        scene,
        clock,
        messages: 0,
        unwritten: 0,
        error: None,
    };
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
                if unflushed {
                    w.flush();
                }
                unflushed = false;
                flushed = std::time::Instant::now();
                continue;
            }
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        };
        unflushed = true;
        if flush.is_some_and(|every| flushed.elapsed() >= every) {
            w.flush();
            flushed = std::time::Instant::now();
        }
        w.write(&r);
        if w.error.is_some() {
            failed.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
    w.finish(path)
}

/// The recorder behind the queue, and what it has written.
struct Writer {
    rec: Recorder,
    late: LateChannels,
    scene: Option<SceneChannel>,
    clock: LogClock,
    messages: u64,
    /// Records not written because writing had failed.
    unwritten: u64,
    /// The first write error.
    error: Option<String>,
}

impl Writer {
    fn write(&mut self, r: &Rec) {
        if self.error.is_some() {
            self.unwritten += 1;
            return;
        }
        let rec = &mut self.rec;
        let clock = &mut self.clock;
        let written = match r {
            Rec::Json {
                channel,
                log_time_ns,
                text,
            } => rec.write_json(*channel, clock.log_time(*log_time_ns, None), text),
            Rec::Wire {
                channel,
                log_time_ns,
                sim_ns,
                len,
                bytes,
            } => {
                let t = clock.log_time(*log_time_ns, *sim_ns);
                rec.write(*channel, t, t, &bytes[..*len]).and_then(|()| {
                    let Some(s) = self.scene.as_mut() else {
                        return Ok(());
                    };
                    let scene_channel = s.channel;
                    match s.of(*channel, &bytes[..*len]) {
                        Some(scene) => rec.write_encoded(scene_channel, t, scene),
                        None => Ok(()),
                    }
                })
            }
            Rec::Late {
                slot,
                forged,
                log_time_ns,
                sim_ns,
                len,
                bytes,
            } => match self.late.channel(rec, *slot, *forged) {
                Some(c) => {
                    let t = clock.log_time(*log_time_ns, *sim_ns);
                    rec.write(c, t, t, &bytes[..*len])
                }
                None => Ok(()),
            },
        };
        match written {
            Ok(()) => self.messages += 1,
            Err(e) => self.fail(&e),
        }
    }

    /// Closes the open chunk and writes it out.
    fn flush(&mut self) {
        if self.error.is_none()
            && let Err(e) = self.rec.flush()
        {
            self.fail(&e);
        }
    }

    fn fail(&mut self, e: &cfmmr_telemetry::record::RecordError) {
        self.error.get_or_insert(e.to_string());
    }

    /// Writes the summary and indexes (as far as the disk lets it) and reports.
    fn finish(self, path: String) -> RecordingReport {
        let mut error = self.error;
        if let Err(e) = self.rec.finish()
            && error.is_none()
        {
            error = Some(e.to_string());
        }
        let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
        RecordingReport {
            path,
            // The scenes are messages of the file too.
            messages: self.messages + self.scene.as_ref().map_or(0, |s| s.written),
            bytes,
            error,
            unwritten: self.unwritten,
        }
    }
}
