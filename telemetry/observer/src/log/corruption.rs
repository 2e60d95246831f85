//! Damaged recordings: a real (small) recording written through the recorder, then corrupted at
//! random; every reader must give an error or a partial result, never panic.

use super::check::{CheckOptions, check};
use super::resimulate::resimulate;
use super::verify::verify;
use super::{RecordedRun, RunLog};
use cfmmr_runtime::Config;
use cfmmr_runtime::step::{AxleStep, KinematicStep, PlantStep, SimulationReport};
use cfmmr_runtime::wire::{
    AxleReferenceMsg, KinematicStatus, LoopTiming, SensorSample, TorqueCommand, TruthSample,
    WireMessage,
};
use cfmmr_telemetry::record::Recorder;
use proptest::prelude::*;
use std::collections::BTreeMap;

/// 400 lockstep steps of the scout, every topic the telemetry process records.
fn recording() -> Vec<u8> {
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
    rec.metadata("config", meta(&[("toml", c.to_toml().unwrap())]))
        .unwrap();
    rec.metadata(
        "run",
        meta(&[("mode", "lockstep".into()), ("run_id", "t".into())]),
    )
    .unwrap();
    let mut plant = PlantStep::new(&c, c.start_pose()).unwrap();
    let mut kinematic = KinematicStep::new(&c).unwrap();
    let mut axles: Vec<AxleStep> = (0..n).map(|i| AxleStep::new(&c, i).unwrap()).collect();
    let mut sensors = vec![SensorSample::default(); n];
    let mut refs = vec![AxleReferenceMsg::default(); n];
    for k in 0..400u64 {
        let t = 1_000_000 * (k + 1);
        plant.sensors(t, &mut sensors);
        for (s, chn) in sensors.iter().zip(&sensor_ch) {
            rec.write(*chn, t, t, s.as_bytes()).unwrap();
        }
        rec.write(truth_ch, t, t, plant.truth(t).as_bytes())
            .unwrap();
        let status = kinematic.step(&sensors, &mut refs);
        rec.write(kin_ch, t, t, status.as_bytes()).unwrap();
        plant.on_kinematic(&status);
        for ((a, r), chn) in axles.iter_mut().zip(&refs).zip(&ref_ch) {
            rec.write(*chn, t, t, r.as_bytes()).unwrap();
            a.on_reference(r);
        }
        for ((a, s), chn) in axles.iter_mut().zip(&sensors).zip(&torque_ch) {
            let tq = a.step(s, t + 1);
            rec.write(*chn, t, t, tq.as_bytes()).unwrap();
            plant.on_torque(&tq);
        }
        let timing = LoopTiming {
            cycle: k + 1,
            step: k,
            stamp_ns: t,
            exec_ns: 1000,
            ..Default::default()
        };
        rec.write(timing_ch, t, t, timing.as_bytes()).unwrap();
        plant.advance();
    }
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
    if let Ok(run) = RecordedRun::read(&path) {
        verified = verify(&run).is_ok_and(|v| v.verified);
        let _ = resimulate(&run);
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
    let run = RecordedRun::read(&path).unwrap();
    let v = verify(&run).unwrap();
    assert!(
        v.identical && v.compared == 400 * 5 && v.unverifiable == 0,
        "{v:?}"
    );
    let r = resimulate(&run).unwrap();
    assert_eq!(r.max_path_difference_m, 0.0, "{r:?}");
    let log = RunLog::read(&path).unwrap();
    assert!(log.summary.is_some() && log.events.len() == 1);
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
