//! The MCAP file of a recording: its channels, one per recorded topic of the table in the
//! table's order, and its metadata (`config`: the resolved TOML; `run`: versions, id, mode,
//! epoch, host).

use super::follow::Follow;
use super::writer::SceneChannel;
use crate::observe::LogClock;
use cfmmr_runtime::config::RecordCompression;
use cfmmr_runtime::node::RunArgs;
use cfmmr_runtime::wire::{Message, TimingSource, Topic};
use cfmmr_telemetry::record::{Compression, RecordError, RecordOptions, Recorder};
use foxglove::Encode;
use foxglove::messages::SceneUpdate;
use std::collections::BTreeMap;
use std::path::Path;

/// The channels of the topics telemetry writes itself (not followed over shared memory).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct OwnChannels {
    /// `timing/os_baseline`, when the probe runs.
    pub(super) baseline: Option<u16>,
    /// `events`.
    pub(super) events: Option<u16>,
    /// `telemetry/histograms`.
    pub(super) snapshots: Option<u16>,
    /// `summary`.
    pub(super) summary: Option<u16>,
    /// `supervisor/outcome`.
    pub(super) outcome: Option<u16>,
}

/// Adds `topic`'s channel, with its message's schema and encoding.
fn add(rec: &mut Recorder, topic: Topic) -> Result<u16, RecordError> {
    let m: Message = topic.message();
    let name = topic.name();
    if m.is_json() {
        rec.add_json_channel(&name, m.schema_name(), m.schema())
    } else {
        rec.add_channel(&name, m.schema_name(), m.schema())
    }
}

/// Creates the recording at `path`: a channel per followed topic (each told its channel), then
/// the OS baseline's timing (`with_baseline`), the events, the histogram snapshots, the summary
/// and the run's outcome, and the 3D scene drawn from the truth (`record.scene_hz`); then the
/// metadata.
pub(super) fn create(
    path: &Path,
    run: &RunArgs,
    followed: &mut [Box<dyn Follow>],
    with_baseline: bool,
) -> Result<(Recorder, OwnChannels, Option<SceneChannel>, LogClock), RecordError> {
    let r = &run.config.record;
    let options = RecordOptions {
        compression: match r.compression {
            RecordCompression::Zstd => Some(Compression::Zstd),
            RecordCompression::Lz4 => Some(Compression::Lz4),
            RecordCompression::None => None,
        },
        zstd_level: r.zstd_level,
        chunk_bytes: u64::from(r.chunk_kib) * 1024,
        message_indexes: r.message_indexes,
    };
    let mut rec = Recorder::create_with(path, &options)?;
    let mut truth = None;
    for f in followed.iter_mut().filter(|f| !f.topic().recorded_late()) {
        let channel = add(&mut rec, f.topic())?;
        if f.topic() == Topic::Truth {
            truth = Some(channel);
        }
        f.record_on(channel);
    }
    let baseline = match with_baseline {
        true => Some(add(&mut rec, Topic::Timing(TimingSource::OsBaseline))?),
        false => None,
    };
    let own = OwnChannels {
        baseline,
        events: Some(add(&mut rec, Topic::Events)?),
        snapshots: Some(add(&mut rec, Topic::Histograms)?),
        summary: Some(add(&mut rec, Topic::Summary)?),
        outcome: Some(add(&mut rec, Topic::Outcome)?),
    };
    let scene = match (truth, r.scene_hz) {
        (Some(truth), hz) if hz > 0 => {
            let schema = SceneUpdate::get_schema().unwrap_or_else(|| foxglove::Schema {
                name: "foxglove.SceneUpdate".into(),
                encoding: "protobuf".into(),
                data: Vec::new().into(),
            });
            let channel = rec.add_channel_as(
                "scene",
                &schema.name,
                &schema.encoding,
                &schema.data,
                &SceneUpdate::get_message_encoding(),
            )?;
            Some(SceneChannel::new(channel, truth, hz, &run.config))
        }
        _ => None,
    };
    let clock = LogClock::start(run.mode);
    write_metadata(&mut rec, run, &clock)?;
    Ok((rec, own, scene, clock))
}

/// The `config` (the resolved TOML) and `run` (versions, id, mode, host, both epochs and how log
/// times are made) metadata records.
fn write_metadata(rec: &mut Recorder, run: &RunArgs, clock: &LogClock) -> Result<(), RecordError> {
    let c = &run.config;
    let meta = |pairs: &[(&str, String)]| -> BTreeMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect()
    };
    let config = c.to_toml().unwrap_or_default();
    rec.metadata("config", meta(&[("toml", config)]))?;
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    let mut entries = meta(&[
        ("cfmmr", env!("CARGO_PKG_VERSION").to_owned()),
        ("run_id", run.run_id.clone()),
        ("mode", run.mode.name().to_owned()),
        ("n_axles", c.robot.n_axles.to_string()),
        ("epoch_ns", run.epoch_ns.to_string()),
        ("steps", run.steps.to_string()),
        ("host", host.trim().to_owned()),
        ("kernel", kernel.trim().to_owned()),
        (
            "cpus",
            std::thread::available_parallelism()
                .map_or(0, |n| n.get())
                .to_string(),
        ),
    ]);
    entries.extend(clock.metadata(run.epoch_ns).map(|(k, v)| (k.to_owned(), v)));
    rec.metadata("run", entries)
}
