//! Damaged recordings: a real (small) recording written through the recorder, then corrupted at
//! random; every reader must give an error or a partial result, never panic.

use super::check::{CheckOptions, check};
use super::{RunLog, Streams};
use cfmmr_runtime::Config;
use cfmmr_runtime::step::SimulationReport;
use cfmmr_runtime::wire::{
    AxleReferenceMsg, KinematicStatus, LoopTiming, SensorSample, TorqueCommand, TruthSample,
    WireMessage,
};
use cfmmr_telemetry::record::Recorder;
use proptest::prelude::*;
use std::collections::BTreeMap;

/// 400 lockstep steps of the scout, every topic the telemetry process records.
fn recording() -> Vec<u8> {
    recording_with(true)
}

/// [`recording`], with its metadata written before the messages (as the recorder does) or after.
fn recording_with(metadata_first: bool) -> Vec<u8> {
    let c = Config::default();
    let n = c.robot.n_axles;
    // One file per caller: the tests run in parallel.
    let path = std::env::temp_dir().join(format!(
        "cfmmr-recording-{}-{:?}.mcap",
        std::process::id(),
        std::thread::current().id()
    ));
    let mut rec = Recorder::create(&path).unwrap();
    let mut ch =
        |topic: &str, name: &str, schema: &str| rec.add_channel(topic, name, schema).unwrap();
    let sensor_ch: Vec<u16> = (0..n)
        .map(|i| {
            ch(
                &format!("sensors/{i}"),
                SensorSample::SCHEMA_NAME,
                SensorSample::SCHEMA,
            )
        })
        .collect();
    let ref_ch: Vec<u16> = (0..n)
        .map(|i| {
            ch(
                &format!("reference/{i}"),
                AxleReferenceMsg::SCHEMA_NAME,
                AxleReferenceMsg::SCHEMA,
            )
        })
        .collect();
    let torque_ch: Vec<u16> = (0..n)
        .map(|i| {
            ch(
                &format!("torque/{i}"),
                TorqueCommand::SCHEMA_NAME,
                TorqueCommand::SCHEMA,
            )
        })
        .collect();
    let truth_ch = ch("truth", TruthSample::SCHEMA_NAME, TruthSample::SCHEMA);
    let kin_ch = ch(
        "kinematic",
        KinematicStatus::SCHEMA_NAME,
        KinematicStatus::SCHEMA,
    );
    let timing_ch = ch("timing/plant", LoopTiming::SCHEMA_NAME, LoopTiming::SCHEMA);
    let summary_ch = rec
        .add_json_channel("summary", "cfmmr.SimulationReport", "{}")
        .unwrap();
    let events_ch = rec.add_json_channel("events", "cfmmr.Event", "{}").unwrap();
    let meta = |pairs: &[(&str, String)]| -> BTreeMap<String, String> {
        pairs
            .iter()
            .map(|(k, v)| ((*k).to_owned(), v.clone()))
            .collect()
    };
    let metadata = |rec: &mut Recorder| {
        rec.metadata("config", meta(&[("toml", c.to_toml().unwrap())]))
            .unwrap();
        rec.metadata(
            "run",
            meta(&[("mode", "lockstep".into()), ("run_id", "t".into())]),
        )
        .unwrap();
    };
    if metadata_first {
        metadata(&mut rec);
    }
    let plant = super::fixture::lockstep(&c, 400, |s| {
        let t = s.t;
        for (v, chn) in s.sensors.iter().zip(&sensor_ch) {
            rec.write(*chn, t, t, v.as_bytes()).unwrap();
        }
        rec.write(truth_ch, t, t, s.truth.as_bytes()).unwrap();
        rec.write(kin_ch, t, t, s.status.as_bytes()).unwrap();
        for (r, chn) in s.references.iter().zip(&ref_ch) {
            rec.write(*chn, t, t, r.as_bytes()).unwrap();
        }
        for (tq, chn) in s.torques.iter().zip(&torque_ch) {
            rec.write(*chn, t, t, tq.as_bytes()).unwrap();
        }
        let timing = LoopTiming {
            cycle: s.k + 1,
            step: s.k,
            stamp_ns: t,
            exec_ns: 1000,
            ..Default::default()
        };
        rec.write(timing_ch, t, t, timing.as_bytes()).unwrap();
    });
    let summary = SimulationReport::from_plant(&plant, c.scenario.case);
    rec.write_json(
        summary_ch,
        500_000_000,
        &serde_json::to_string(&summary).unwrap(),
    )
    .unwrap();
    rec.write_json(
        events_ch,
        1,
        r#"{"time_ns":1,"kind":"overrun","node":"plant","step":3,"count":1,"detail":"x"}"#,
    )
    .unwrap();
    if !metadata_first {
        metadata(&mut rec);
    }
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    bytes
}

/// Runs every reader on `bytes`: whether `check` found the file whole and consistent, and
/// whether `verify` verified it.
fn all_readers(bytes: &[u8]) -> (bool, bool) {
    let path = std::env::temp_dir().join(format!(
        "cfmmr-corrupt-{}-{:?}.mcap",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::write(&path, bytes).unwrap();
    let (mut passed, mut verified) = (false, false);
    if let Ok(log) = RunLog::read(&path) {
        let _ = log.jitter();
        // `check`'s judgement of the file itself (the synthetic run has no final snapshot, so
        // the recording row fails for that alone): the file row, and no damage on the recording
        // row.
        passed = check(
            &log,
            &CheckOptions {
                max_misses: 0,
                max_data_age_us: None,
                percentile: 99.0,
                allow_incomplete: false,
            },
        )
        .is_ok_and(|r| {
            r.nodes.iter().all(|n| match n.node.as_str() {
                "file" => n.verdict == "pass",
                "recording" => !n.reasons.iter().any(|r| r.starts_with("damaged")),
                _ => true,
            })
        });
    }
    if let Ok(mut log) = RunLog::read_with(&path, Streams::Verify, |_, _| {}) {
        verified = log.verify().is_ok_and(|v| v.verified);
    }
    if let Ok(mut log) = RunLog::read_with(&path, Streams::Resimulate, |_, _| {}) {
        let _ = log.resimulate();
    }
    let _ = std::fs::remove_file(&path);
    (passed, verified)
}

#[test]
fn the_whole_recording_verifies_and_resimulates_exactly() {
    let bytes = recording();
    let path = std::env::temp_dir().join(format!("cfmmr-whole-{}.mcap", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    // What the property test's damaged files are held against: the whole file passes both.
    assert_eq!(all_readers(&bytes), (true, true));
    let read = |streams| RunLog::read_with(&path, streams, |_, _| {}).unwrap();
    let v = read(Streams::Verify).verify().unwrap();
    assert!(
        v.identical && v.compared == 400 * 5 && v.unverifiable == 0,
        "{v:?}"
    );
    let r = read(Streams::Resimulate).resimulate().unwrap();
    assert_eq!(r.max_path_difference_m, 0.0, "{r:?}");
    let log = RunLog::read(&path).unwrap();
    assert!(log.summary.is_some() && log.events.len() == 1);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_config_recorded_after_the_messages_is_read_in_a_second_pass() {
    // The re-runs need the config from the first control message on; a file written by another
    // tool may put its metadata at the end.
    let path = std::env::temp_dir().join(format!("cfmmr-late-{}.mcap", std::process::id()));
    std::fs::write(&path, recording_with(false)).unwrap();
    let read = |streams| RunLog::read_with(&path, streams, |_, _| {}).unwrap();
    let v = read(Streams::Verify).verify().unwrap();
    assert!(v.verified && v.compared == 400 * 5, "{v:?}");
    let r = read(Streams::Resimulate).resimulate().unwrap();
    assert_eq!((r.steps, r.max_path_difference_m), (400, 0.0), "{r:?}");
    let lines = read(Streams::Report).lines().unwrap();
    assert_eq!(lines.config.robot.n_axles, 2);
    let _ = std::fs::remove_file(&path);
}

/// Cases of the corruption property test: 64, or `CFMMR_FUZZ_CASES` for a long run.
fn fuzz_cases() -> u32 {
    std::env::var("CFMMR_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(fuzz_cases()))]
    /// Flipped bytes, a cut, or both: no reader panics, and a file that differs from the one
    /// written in any byte never passes `check` nor is `verified`.
    #[test]
    fn corrupted_recordings_never_panic(
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..6),
        cut in any::<prop::sample::Index>(),
        do_cut in any::<bool>(),
    ) {
        static FILE: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        let mut bytes = FILE.get_or_init(recording).clone();
        for (at, x) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= x;
        }
        if do_cut {
            bytes.truncate(cut.index(bytes.len()));
        }
        let (passed, verified) = all_readers(&bytes);
        if bytes != *FILE.get_or_init(recording) {
            prop_assert!(!passed, "check passed a damaged file");
            prop_assert!(!verified, "verify verified a damaged file");
        }
    }
}
