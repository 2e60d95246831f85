//! The writer thread of a recording: records come from the telemetry loop through a bounded
//! queue of bytes (`queue`: a slow disk never slows that loop; a full queue is a counted drop in
//! real time, a wait in lockstep), go into the MCAP file, and the file is finalised when the
//! queue closes.

use super::queue::{Next, Rec, Source};
use cfmmr_runtime::config::Config;
use cfmmr_runtime::node::report::RecordingReport;
use cfmmr_runtime::wire::{TruthSample, WireMessage};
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

/// The writer thread: every queued record into the file, then the summary and indexes. With
/// `flush`, the open chunk is closed and written out at least that often, so a SIGKILL loses no
/// more than that (the supervisor recovers the file). At the first write error (a full disk, an
/// I/O error) it stops writing, says so on `failed`, and counts what it could not write; the
/// file is finished as far as the disk lets it.
pub(super) fn write_records(
    rec: Recorder,
    mut source: Source,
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
        // Whether the telemetry loop had gone before this pass: then what it read is all.
        let closed = source.closed();
        let mut took = false;
        loop {
            match source.next() {
                Next::Record(r) => w.write(&r),
                Next::Garbled => w.unwritten += 1,
                Next::Empty => break,
            }
            took = true;
        }
        if took {
            unflushed = true;
            if w.error.is_some() {
                failed.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        }
        if closed {
            break;
        }
        if let Some(every) = flush
            && unflushed
            && flushed.elapsed() >= every
        {
            w.flush();
            unflushed = false;
            flushed = std::time::Instant::now();
        }
        // Asleep until the telemetry loop wakes it after a drain, or a flush is due.
        let nap = flush.map_or(IDLE_NAP, |every| every.saturating_sub(flushed.elapsed()));
        std::thread::park_timeout(nap.clamp(Duration::from_millis(1), IDLE_NAP));
    }
    w.finish(path)
}

/// The longest the writer sleeps without being woken (it looks for records and for the end).
const IDLE_NAP: Duration = Duration::from_millis(50);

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
    fn write(&mut self, r: &Rec<'_>) {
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
                bytes,
            } => {
                let t = clock.log_time(*log_time_ns, *sim_ns);
                rec.write(*channel, t, t, bytes).and_then(|()| {
                    let Some(s) = self.scene.as_mut() else {
                        return Ok(());
                    };
                    let scene_channel = s.channel;
                    match s.of(*channel, bytes) {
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
                bytes,
            } => match self.late.channel(rec, usize::from(*slot), *forged) {
                Some(c) => {
                    let t = clock.log_time(*log_time_ns, *sim_ns);
                    rec.write(c, t, t, bytes)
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
