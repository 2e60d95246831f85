//! What a pass over a recording does with its control streams, while it reads them: `replay
//! --verify` re-runs the controllers ([`Verifier`]), `--resimulate` the ideal loop
//! ([`Resimulator`]), `report` draws its lines ([`Lines`]). None keeps the streams: each holds
//! bounded windows, so a reader's memory does not grow with the run.
//!
//! They need the run's config from the first control message on. A recorder writes its `config`
//! metadata before any message, and the message hands over the metadata read so far; a file
//! whose config comes later is read a second time with it ([`Control::Preset`]).

use super::report::Lines;
use super::resimulate::Resimulator;
use super::verify::Verifier;
use super::{RunLogError, foreign};
use cfmmr_runtime::config::Config;
use cfmmr_runtime::wire::{AxleReferenceMsg, KinematicStatus, SensorSample, TorqueCommand};
use cfmmr_runtime::wire::{Topic, TruthSample};
use cfmmr_telemetry::read::LogScan;

/// What a pass keeps of the control topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Streams {
    /// Nothing but their counts (`check`, `jitter FILE`).
    Counts,
    /// The controllers re-run as the file is read (`replay --verify`).
    Verify,
    /// The ideal loop run beside the recorded one (`replay --resimulate`).
    Resimulate,
    /// The lines of the report's plots (`report`).
    Report,
}

/// A reader of the control streams, at work.
pub(super) enum Reader {
    Verify(Box<Verifier>),
    Resimulate(Box<Resimulator>),
    Report(Box<Lines>),
}

impl Reader {
    /// The reader `want` asks for, of a run of `config`.
    fn new(want: Streams, config: &Config) -> Result<Option<Self>, String> {
        let e = |e: cfmmr_runtime::config::ConfigLoadError| e.to_string();
        Ok(match want {
            Streams::Counts => None,
            Streams::Verify => Some(Self::Verify(Box::new(Verifier::new(config).map_err(e)?))),
            Streams::Resimulate => Some(Self::Resimulate(Box::new(
                Resimulator::new(config).map_err(e)?,
            ))),
            Streams::Report => Some(Self::Report(Box::new(Lines::new(config)))),
        })
    }

    /// Takes one decoded control message of `topic`; `gaps_before` is the gaps read past. The
    /// re-runs follow a state, which cannot be followed across a gap: they stop at the first;
    /// the report draws the rest of the run.
    fn take(&mut self, topic: Topic, m: &Decoded, gaps_before: usize) {
        match self {
            Self::Verify(v) if gaps_before == 0 => match (topic, m) {
                (Topic::Sensors(i), Decoded::Sensor(s)) => v.sensor(i, s),
                (Topic::Reference(i), Decoded::Reference(r)) => v.reference(i, r),
                (Topic::Kinematic, Decoded::Status(s)) => v.status(s),
                (Topic::Torque(i), Decoded::Torque(t)) => v.torque(i, t),
                _ => {}
            },
            Self::Resimulate(r) if gaps_before == 0 => match m {
                Decoded::Truth(t) => r.truth(t),
                Decoded::Status(s) => r.status(s),
                _ => {}
            },
            Self::Report(l) => match (topic, m) {
                (_, Decoded::Truth(t)) => l.truth(t),
                (Topic::Reference(i), Decoded::Reference(r)) => l.reference(i, r),
                (_, Decoded::Status(s)) => l.status(s),
                _ => {}
            },
            _ => {}
        }
    }
}

/// A control message, decoded.
pub(super) enum Decoded<'a> {
    Sensor(&'a SensorSample),
    Reference(&'a AxleReferenceMsg),
    Status(&'a KinematicStatus),
    Torque(&'a TorqueCommand),
    Truth(&'a TruthSample),
}

/// The control streams' reader through a pass.
pub(super) enum Control {
    /// Not asked for.
    Off,
    /// Asked for, no control message read yet.
    Waiting(Streams),
    /// Asked for, with the config to use (the second pass over a file whose config came late).
    Preset(Streams, Box<Config>),
    /// At work.
    Reading(Reader),
    /// The first control message came before the config: a second pass is needed.
    Late(Streams),
    /// The config does not run the controllers (why).
    Failed(String),
}

impl Control {
    pub(super) fn new(want: Streams) -> Self {
        match want {
            Streams::Counts => Self::Off,
            w => Self::Waiting(w),
        }
    }

    /// The reader `want` asks for at work on a run of `config` (or why it cannot be).
    fn start(want: Streams, config: &Config) -> Self {
        match Reader::new(want, config) {
            Ok(Some(r)) => Self::Reading(r),
            Ok(None) => Self::Off,
            Err(e) => Self::Failed(e),
        }
    }

    /// One decoded control message of `topic`, with the metadata read before it.
    pub(super) fn take(
        &mut self,
        topic: Topic,
        m: &Decoded,
        gaps_before: usize,
        metadata: &std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>,
    ) {
        match self {
            Self::Waiting(want) => {
                *self = match super::config_in(metadata) {
                    Some(Ok(c)) => Self::start(*want, &c),
                    // Judged at the end, as the file's own config.
                    Some(Err(_)) | None => Self::Late(*want),
                };
            }
            Self::Preset(want, c) => *self = Self::start(*want, c),
            _ => {}
        }
        if let Self::Reading(r) = self {
            r.take(topic, m, gaps_before);
        }
    }

    /// The second pass the file needs, if it does: its config came after its first control
    /// message.
    pub(super) fn second_pass(&self, scan: &LogScan) -> Option<Self> {
        let Self::Late(want) = self else {
            return None;
        };
        match super::recorded_config(scan) {
            Some(Ok(c)) => Some(Self::Preset(*want, Box::new(c))),
            _ => None,
        }
    }

    /// The reader at the end of the pass; `path` and `scan` name what is missing.
    pub(super) fn finish(self, path: &str, scan: &LogScan) -> Result<Reader, RunLogError> {
        let want = match self {
            Self::Reading(r) => return Ok(r),
            Self::Failed(e) => {
                let reason = format!("its recorded config cannot run the controllers: {e}");
                return Err(foreign(path, scan, &reason));
            }
            Self::Off => return Err(foreign(path, scan, "its control streams were not read")),
            Self::Preset(w, c) => return Self::start(w, &c).finish(path, scan),
            Self::Waiting(w) | Self::Late(w) => w,
        };
        // No control message was read: the readers judge an empty run of the file's config.
        let config = super::recorded_config(scan)
            .ok_or_else(|| {
                let reason = "it has no `config` metadata (the resolved config of the run)";
                foreign(path, scan, reason)
            })?
            .map_err(|e| {
                foreign(
                    path,
                    scan,
                    &format!("its recorded config does not load: {e}"),
                )
            })?;
        Self::start(want, &config).finish(path, scan)
    }
}
