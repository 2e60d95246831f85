//! Re-running a recording: `cfmmr replay --verify` feeds the recorded controllers (the kinematic
//! node and every axle) their recorded inputs, step by step, and compares what they compute with
//! what they published; `cfmmr replay --resimulate` re-runs the whole loop from the recorded
//! start with ideal timing and says how far the recorded run ended from it.
//!
//! Which inputs a controller used is read off its outputs, so one procedure serves both modes:
//! - a kinematic status of step k was computed from the sensors of step k of every axle (a
//!   real-time kinematic node only steps on sensors of one plant step);
//! - a torque command carries the step of the sensor it used, and the stamp of the older of its
//!   two inputs (`min(sensor, reference)`): a stamp older than the sensor's names the reference's
//!   step; an equal stamp means the reference of the same step.
//!
//! In lockstep this is exactly what ran, and the replay must match bit for bit. In real time a
//! node reads the newest sample at its wake-up; the rule above then still finds the inputs in all
//! but rare cases (two kinematic cycles on one sensor step), and the report gives per-field
//! maximum differences instead of a verdict.

use crate::closed_loop::ClosedLoop;
use crate::config::Config;
use crate::runlog::{RunLogError, decode, recorded_config, run_metadata};
use crate::steps::{AxleStep, KinematicStep};
use crate::wire::{
    AxleReferenceMsg, KinematicStatus, SensorSample, TorqueCommand, TruthSample, WireMessage,
};
use cfmmr_telemetry::read::{LogMessage, read_log_with_progress};
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// The recorded streams of a run, each in recorded order.
#[derive(Debug, Clone, Default)]
pub struct RecordedRun {
    /// The file.
    pub path: String,
    /// The resolved config of the run.
    pub config: Config,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// `sensors/<i>`, per axle.
    pub sensors: Vec<Vec<SensorSample>>,
    /// `reference/<i>`, per axle.
    pub references: Vec<Vec<AxleReferenceMsg>>,
    /// `kinematic`.
    pub kinematic: Vec<KinematicStatus>,
    /// `torque/<i>`, per axle.
    pub torques: Vec<Vec<TorqueCommand>>,
    /// `truth`.
    pub truth: Vec<TruthSample>,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
    /// Messages on the control topics that did not decode.
    pub undecodable: u64,
}

fn decode_into<T: WireMessage>(m: &LogMessage<'_>, out: &mut Vec<T>, bad: &mut u64) {
    match decode::<T>(m) {
        Some(v) => out.push(v),
        None => *bad += 1,
    }
}

/// The axle index of a topic `<prefix><i>`, if below `n`.
fn axle_of(topic: &str, prefix: &str, n: usize) -> Option<usize> {
    topic
        .strip_prefix(prefix)?
        .parse::<usize>()
        .ok()
        .filter(|i| *i < n)
}

impl RecordedRun {
    /// Reads the control streams of `path`.
    pub fn read(path: &Path) -> Result<Self, RunLogError> {
        Self::read_with_progress(path, |_, _| {})
    }

    /// [`Self::read`], calling `progress(bytes_read, bytes_total)` as it goes.
    pub fn read_with_progress(
        path: &Path,
        progress: impl FnMut(u64, u64),
    ) -> Result<Self, RunLogError> {
        let shown = path.display().to_string();
        let foreign = |reason: &str| RunLogError::Foreign {
            path: shown.clone(),
            reason: reason.to_owned(),
        };
        // The config comes first in the file, but the visitor sees messages only: gather by
        // topic into up to MAX_AXLES slots, then cut to the configured axles.
        let n = crate::wire::MAX_AXLES;
        let mut run = Self {
            path: shown.clone(),
            sensors: vec![Vec::new(); n],
            references: vec![Vec::new(); n],
            torques: vec![Vec::new(); n],
            ..Self::default()
        };
        let mut bad = 0;
        let scan = read_log_with_progress(
            path,
            |m| {
                let topic = m.channel.topic.as_str();
                if let Some(i) = axle_of(topic, "sensors/", n) {
                    decode_into(m, &mut run.sensors[i], &mut bad);
                } else if let Some(i) = axle_of(topic, "reference/", n) {
                    decode_into(m, &mut run.references[i], &mut bad);
                } else if let Some(i) = axle_of(topic, "torque/", n) {
                    decode_into(m, &mut run.torques[i], &mut bad);
                } else if topic == "kinematic" {
                    decode_into(m, &mut run.kinematic, &mut bad);
                } else if topic == "truth" {
                    decode_into(m, &mut run.truth, &mut bad);
                }
            },
            progress,
        )?;
        run.config = recorded_config(&scan)
            .ok_or_else(|| foreign("it has no `config` metadata (the resolved config of the run)"))?
            .map_err(|e| foreign(&format!("its recorded config does not load: {e}")))?;
        run.mode = run_metadata(&scan, "mode").unwrap_or_default().to_owned();
        let axles = run.config.robot.n_axles;
        run.sensors.truncate(axles);
        run.references.truncate(axles);
        run.torques.truncate(axles);
        run.damage = scan.damage;
        run.undecodable = bad;
        Ok(run)
    }
}

/// A field whose replayed value differed from the recorded one.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldDifference {
    /// The topic (`kinematic`, `reference/0`, `torque/1`, ...).
    pub topic: String,
    /// The field, as in the schema (`left_nm`, `err[1]`, ...).
    pub field: String,
    /// Messages in which it differed.
    pub count: u64,
    /// The first plant step at which it differed.
    pub first_step: u64,
    /// The largest absolute difference (integer fields as numbers too).
    pub max_abs_difference: f64,
}

/// The first difference found, in replay order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FirstDifference {
    /// The plant step.
    pub step: u64,
    /// The topic.
    pub topic: String,
    /// The field.
    pub field: String,
    /// What the file holds.
    pub recorded: f64,
    /// What the replayed controller computed.
    pub replayed: f64,
}

/// What `replay --verify` found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VerifyReport {
    /// The file.
    pub file: String,
    /// `lockstep` (judged bit for bit) or `realtime` (differences reported).
    pub mode: String,
    /// Recorded outputs compared with their replay.
    pub compared: u64,
    /// Recorded outputs whose inputs are not in the file (dropped or cut off): not compared.
    pub unverifiable: u64,
    /// Every compared output equals its replay bit for bit.
    pub identical: bool,
    /// The first difference, if any.
    pub first_difference: Option<FirstDifference>,
    /// Every field that differed somewhere, with its largest difference.
    pub fields: Vec<FieldDifference>,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
}

/// The field names of a flat ros2msg schema, one per 8-byte word (`float64[3] err` gives
/// `err[0]`, `err[1]`, `err[2]`), each with whether it is a float.
fn words(schema: &str) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    for line in schema.lines() {
        if line.starts_with('=') {
            break;
        }
        let Some((ty, name)) = line.split_once(' ') else {
            continue;
        };
        let (base, len) = match ty.split_once('[') {
            Some((b, rest)) => (b, rest.trim_end_matches(']').parse::<usize>().unwrap_or(1)),
            None => (ty, 1),
        };
        let float = base == "float64";
        if len == 1 && !ty.contains('[') {
            out.push((name.to_owned(), float));
        } else {
            out.extend((0..len).map(|i| (format!("{name}[{i}]"), float)));
        }
    }
    out
}

/// Compares replayed messages with recorded ones, word by word.
struct Comparer {
    compared: u64,
    unverifiable: u64,
    first: Option<FirstDifference>,
    /// (topic, field) -> difference.
    fields: HashMap<(String, String), FieldDifference>,
    /// Field names per schema name.
    names: HashMap<&'static str, Vec<(String, bool)>>,
}

impl Comparer {
    fn new() -> Self {
        Self {
            compared: 0,
            unverifiable: 0,
            first: None,
            fields: HashMap::new(),
            names: HashMap::new(),
        }
    }

    /// Compares `replayed` with `recorded` on `topic` at `step`, skipping the fields in `skip`.
    fn compare<T: WireMessage>(
        &mut self,
        topic: &str,
        step: u64,
        recorded: &T,
        replayed: &T,
        skip: &[&str],
    ) {
        self.compared += 1;
        let (a, b) = (recorded.as_bytes(), replayed.as_bytes());
        if a == b {
            return;
        }
        let names = self
            .names
            .entry(T::SCHEMA_NAME)
            .or_insert_with(|| words(T::SCHEMA));
        for (i, (wa, wb)) in a.chunks_exact(8).zip(b.chunks_exact(8)).enumerate() {
            if wa == wb {
                continue;
            }
            let (name, float) = names
                .get(i)
                .cloned()
                .unwrap_or_else(|| (format!("word{i}"), false));
            if skip.contains(&name.as_str()) {
                continue;
            }
            let word = |w: &[u8]| {
                let mut x = [0u8; 8];
                x.copy_from_slice(w);
                x
            };
            let value = |w: [u8; 8]| {
                if float {
                    f64::from_le_bytes(w)
                } else {
                    i64::from_le_bytes(w) as f64
                }
            };
            let (ra, rb) = (value(word(wa)), value(word(wb)));
            let diff = if ra.is_finite() && rb.is_finite() {
                (ra - rb).abs()
            } else {
                f64::INFINITY
            };
            if self.first.is_none() {
                self.first = Some(FirstDifference {
                    step,
                    topic: topic.to_owned(),
                    field: name.clone(),
                    recorded: ra,
                    replayed: rb,
                });
            }
            let entry = self
                .fields
                .entry((topic.to_owned(), name.clone()))
                .or_insert_with(|| FieldDifference {
                    topic: topic.to_owned(),
                    field: name,
                    count: 0,
                    first_step: step,
                    max_abs_difference: 0.0,
                });
            entry.count += 1;
            entry.max_abs_difference = entry.max_abs_difference.max(diff);
        }
    }
}

/// Sensor samples of one axle by step.
fn by_step<T: Copy>(v: &[T], step: impl Fn(&T) -> u64) -> HashMap<u64, T> {
    v.iter().map(|x| (step(x), *x)).collect()
}

/// Re-runs the recorded controllers on their recorded inputs and compares.
pub fn verify(run: &RecordedRun) -> Result<VerifyReport, crate::config::ConfigLoadError> {
    let c = &run.config;
    let n = c.robot.n_axles;
    let mut cmp = Comparer::new();
    let sensors: Vec<HashMap<u64, SensorSample>> =
        run.sensors.iter().map(|v| by_step(v, |s| s.step)).collect();

    // The kinematic node: each recorded status, from the sensors of its step.
    let mut kinematic = KinematicStep::new(c)?;
    let mut inputs = vec![SensorSample::default(); n];
    let mut outputs = vec![AxleReferenceMsg::default(); n];
    for (j, recorded) in run.kinematic.iter().enumerate() {
        let k = recorded.step;
        let found = inputs
            .iter_mut()
            .zip(&sensors)
            .all(|(slot, s)| s.get(&k).map(|v| *slot = *v).is_some());
        if !found {
            // Without its inputs the node's state cannot be followed past this point.
            cmp.unverifiable += (run.kinematic.len() - j) as u64;
            break;
        }
        let status = kinematic.step(&inputs, &mut outputs);
        cmp.compare("kinematic", k, recorded, &status, &[]);
        for (i, out) in outputs.iter().enumerate() {
            // Every status comes with one reference per axle, in the same order.
            match run.references[i].get(j) {
                Some(r) => cmp.compare(&format!("reference/{i}"), k, r, out, &[]),
                None => cmp.unverifiable += 1,
            }
        }
    }

    // Every axle: each recorded torque, from its sensor and the reference its stamp names.
    for (i, sensors) in sensors.iter().enumerate() {
        let mut axle = AxleStep::new(c, i)?;
        let refs = &run.references[i];
        let topic = format!("torque/{i}");
        let mut applied: Option<usize> = None;
        let mut next_ref = 0;
        for (j, recorded) in run.torques[i].iter().enumerate() {
            let Some(sensor) = sensors.get(&recorded.step) else {
                cmp.unverifiable += (run.torques[i].len() - j) as u64;
                break;
            };
            // References up to this torque's step, newest last.
            while next_ref < refs.len() && refs[next_ref].step <= recorded.step {
                next_ref += 1;
            }
            let wanted = if recorded.stamp_ns < sensor.stamp_ns {
                refs[..next_ref]
                    .iter()
                    .rposition(|r| r.stamp_ns == recorded.stamp_ns)
            } else {
                refs[..next_ref]
                    .iter()
                    .rposition(|r| r.step == recorded.step)
            };
            let Some(r) = wanted else {
                cmp.unverifiable += (run.torques[i].len() - j) as u64;
                break;
            };
            if applied != Some(r) {
                axle.on_reference(&refs[r]);
                applied = Some(r);
            }
            let replayed = axle.step(sensor, recorded.acted_ns);
            cmp.compare(&topic, recorded.step, recorded, &replayed, &[]);
        }
    }

    let mut fields: Vec<FieldDifference> = cmp.fields.into_values().collect();
    fields.sort_by(|a, b| {
        (a.first_step, &a.topic, &a.field).cmp(&(b.first_step, &b.topic, &b.field))
    });
    Ok(VerifyReport {
        file: run.path.clone(),
        mode: run.mode.clone(),
        compared: cmp.compared,
        unverifiable: cmp.unverifiable,
        identical: cmp.first.is_none(),
        first_difference: cmp.first,
        fields,
        damage: run.damage.clone(),
    })
}

/// What `replay --resimulate` found: the recorded run against the same config run with ideal
/// timing (the deterministic in-process loop).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ResimulateReport {
    /// The file.
    pub file: String,
    /// `realtime` or `lockstep`.
    pub mode: String,
    /// Plant steps compared (the recorded run's, up to its end).
    pub steps: u64,
    /// The centre point O at the end, recorded [x_m, y_m, heading_rad].
    pub recorded_final: [f64; 3],
    /// The same with ideal timing.
    pub ideal_final: [f64; 3],
    /// Distance between the two final positions of O (m).
    pub final_position_difference_m: f64,
    /// Their final heading difference (rad, wrapped).
    pub final_heading_difference_rad: f64,
    /// Largest distance between the two paths of O at the same step (m).
    pub max_path_difference_m: f64,
    /// Largest difference of the tracking error e of (6) at the same step (m).
    pub max_tracking_error_difference_m: f64,
    /// Actual final error to the target, recorded and ideal (m).
    pub recorded_final_error_m: f64,
    /// See `recorded_final_error_m`.
    pub ideal_final_error_m: f64,
    /// Whether each converged (actual error under 5 cm at the end).
    pub recorded_converged: bool,
    /// See `recorded_converged`.
    pub ideal_converged: bool,
    /// Did the timing change the outcome (convergence differs)?
    pub outcome_changed: bool,
}

/// Re-runs the recorded config from its start with ideal timing and compares trajectories.
pub fn resimulate(run: &RecordedRun) -> Result<ResimulateReport, crate::config::ConfigLoadError> {
    let c = &run.config;
    let mut ideal = ClosedLoop::new(c)?;
    let target = c.target_pose();
    let truth: HashMap<u64, [f64; 3]> = run.truth.iter().map(|t| (t.step, t.centre)).collect();
    let errors: HashMap<u64, f64> = run.kinematic.iter().map(|s| (s.step, s.err[0])).collect();
    let last = run.truth.iter().map(|t| t.step).max().unwrap_or(0);
    let (mut max_path, mut max_err) = (0.0f64, 0.0f64);
    let mut ideal_final = [0.0; 3];
    for k in 0..=last {
        let centre = ideal.plant().truth_centre();
        ideal_final = [centre.x_m, centre.y_m, centre.heading_rad];
        if let Some(r) = truth.get(&k) {
            max_path = max_path.max((r[0] - centre.x_m).hypot(r[1] - centre.y_m));
        }
        if k == last {
            break;
        }
        ideal.step();
        if let (Some(e), Some(s)) = (errors.get(&k), ideal.status())
            && s.step == k
        {
            max_err = max_err.max((e - s.err[0]).abs());
        }
    }
    let recorded_final = truth.get(&last).copied().unwrap_or_default();
    let error_to_target = |p: [f64; 3]| (p[0] - target.x_m).hypot(p[1] - target.y_m);
    let (re, ie) = (
        error_to_target(recorded_final),
        error_to_target(ideal_final),
    );
    let wrap = |a: f64| cfmmr_controllers::wrap_angle(a);
    Ok(ResimulateReport {
        file: run.path.clone(),
        mode: run.mode.clone(),
        steps: last + 1,
        recorded_final,
        ideal_final,
        final_position_difference_m: (recorded_final[0] - ideal_final[0])
            .hypot(recorded_final[1] - ideal_final[1]),
        final_heading_difference_rad: wrap(recorded_final[2] - ideal_final[2]),
        max_path_difference_m: max_path,
        max_tracking_error_difference_m: max_err,
        recorded_final_error_m: re,
        ideal_final_error_m: ie,
        recorded_converged: re < 0.05,
        ideal_converged: ie < 0.05,
        outcome_changed: (re < 0.05) != (ie < 0.05),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_words_name_every_field_of_a_wire_message() {
        let w = words(TorqueCommand::SCHEMA);
        assert_eq!(w.len(), size_of::<TorqueCommand>() / 8);
        assert_eq!(w[4], ("left_nm".to_owned(), true));
        assert_eq!(w[6], ("reference_after[0]".to_owned(), true));
        assert_eq!(w[0], ("step".to_owned(), false));
        assert_eq!(
            words(KinematicStatus::SCHEMA).len(),
            size_of::<KinematicStatus>() / 8
        );
        assert_eq!(
            words(AxleReferenceMsg::SCHEMA).len(),
            size_of::<AxleReferenceMsg>() / 8
        );
    }

    #[test]
    fn a_differing_word_is_reported_once_with_its_field() {
        let mut c = Comparer::new();
        let a = TorqueCommand {
            left_nm: 1.0,
            ..TorqueCommand::default()
        };
        let b = TorqueCommand { left_nm: 1.5, ..a };
        c.compare("torque/0", 7, &a, &a, &[]);
        c.compare("torque/0", 8, &a, &b, &[]);
        assert_eq!(c.compared, 2);
        let f = c.first.unwrap();
        assert_eq!(
            (f.step, f.field.as_str(), f.recorded, f.replayed),
            (8, "left_nm", 1.0, 1.5)
        );
        let d = &c.fields[&("torque/0".to_owned(), "left_nm".to_owned())];
        assert_eq!((d.count, d.max_abs_difference), (1, 0.5));
    }
}

/// Damaged recordings: a real (small) recording written through the recorder, then corrupted at
/// random; every reader of the runtime must give an error or a partial result, never panic.
#[cfg(test)]
mod corruption {
    use super::*;
    use crate::closed_loop::SimulationReport;
    use crate::runlog::{CheckOptions, RunLog, check};
    use crate::steps::PlantStep;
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
        let timing_ch = ch(
            "timing/plant",
            crate::wire::LoopTiming::SCHEMA_NAME,
            crate::wire::LoopTiming::SCHEMA,
        );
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
        rec.metadata("config", meta(&[("toml", toml::to_string(&c).unwrap())]))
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
            let timing = crate::wire::LoopTiming {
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

    fn all_readers(bytes: &[u8]) {
        let path = std::env::temp_dir().join(format!(
            "cfmmr-corrupt-{}-{:?}.mcap",
            std::process::id(),
            std::thread::current().id()
        ));
        std::fs::write(&path, bytes).unwrap();
        if let Ok(log) = RunLog::read(&path) {
            let _ = log.jitter();
            let _ = check(
                &log,
                &CheckOptions {
                    max_misses: 0,
                    max_data_age_us: None,
                    percentile: 99.0,
                },
            );
        }
        if let Ok(run) = RecordedRun::read(&path) {
            let _ = verify(&run);
            let _ = resimulate(&run);
        }
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn the_whole_recording_verifies_and_resimulates_exactly() {
        let bytes = recording();
        let path = std::env::temp_dir().join(format!("cfmmr-whole-{}.mcap", std::process::id()));
        std::fs::write(&path, &bytes).unwrap();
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
        /// Flipped bytes, a cut, or both: no reader panics.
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
            all_readers(&bytes);
        }
    }
}
