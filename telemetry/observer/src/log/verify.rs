//! Re-running a recording: `cfmmr replay --verify` feeds the recorded controllers (the kinematic
//! node and every axle) their recorded inputs, step by step, and compares what they compute with
//! what they published; `cfmmr replay --resimulate` re-runs the whole loop from the recorded
//! start with ideal timing and says how far the recorded run ended from it (in `resimulate`).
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

use super::RecordedRun;
use cfmmr_runtime::config::ConfigLoadError;
use cfmmr_runtime::step::{AxleStep, KinematicStep};
use cfmmr_runtime::wire::{AxleReferenceMsg, SensorSample, WireMessage};
use serde::Serialize;
use std::collections::HashMap;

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
    /// The whole run is verified: outputs were compared, the file is whole, and (of a lockstep
    /// run) every output had its inputs and matched. A damaged file, or one where nothing could
    /// be compared, is never verified, however identical the part read.
    pub verified: bool,
    /// The first difference, if any.
    pub first_difference: Option<FirstDifference>,
    /// Every field that differed somewhere, with its largest difference.
    pub fields: Vec<FieldDifference>,
    /// What cut the file short, if anything.
    pub damage: Option<String>,
    /// On a damaged file, how much was compared: `N of M outputs compared` (M from the file's
    /// statistics, when it has them). `None` on a whole file.
    pub partial: Option<String>,
    /// Each stretch of the file that could not be read.
    pub gaps: Vec<cfmmr_telemetry::read::LogGap>,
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
pub fn verify(run: &RecordedRun) -> Result<VerifyReport, ConfigLoadError> {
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
    let identical = cmp.first.is_none();
    let whole = cmp.compared > 0 && run.damage.is_none();
    let verified = if run.mode == "lockstep" {
        whole && identical && cmp.unverifiable == 0
    } else {
        whole
    };
    Ok(VerifyReport {
        file: run.path.clone(),
        mode: run.mode.clone(),
        compared: cmp.compared,
        unverifiable: cmp.unverifiable,
        identical,
        verified,
        first_difference: cmp.first,
        fields,
        damage: run.damage.clone(),
        partial: run
            .damage
            .as_ref()
            .map(|_| partial_outputs(run, cmp.compared)),
        gaps: run.gaps.clone(),
    })
}

/// `N of M outputs compared`, M the outputs the file's statistics say it recorded (those of the
/// kinematic node, its references and the torques).
fn partial_outputs(run: &RecordedRun, compared: u64) -> String {
    let recorded: u64 = run
        .recorded_counts
        .iter()
        .filter(|(t, _)| {
            *t == "kinematic" || t.starts_with("reference/") || t.starts_with("torque/")
        })
        .map(|(_, n)| n)
        .sum();
    if recorded == 0 {
        format!("{compared} of an unknown number of outputs compared (the file has no statistics)")
    } else {
        format!("{compared} of {recorded} outputs compared")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cfmmr_runtime::wire::{KinematicStatus, TorqueCommand};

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
