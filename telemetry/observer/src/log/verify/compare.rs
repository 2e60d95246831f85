//! Comparing a replayed message with its recording, word by word, and keeping what differed.

use super::{FieldDifference, FirstDifference};
use cfmmr_runtime::wire::WireMessage;
use std::collections::HashMap;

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
pub(super) struct Comparer {
    pub(super) compared: u64,
    pub(super) unverifiable: u64,
    /// The earliest difference: of the lowest step, then of the first topic by name
    /// (`kinematic`, `reference/*`, `torque/*`: the order a step computes them in), then of
    /// the first word of the message. The comparisons come in the order the file delivers the
    /// inputs, not in step order.
    pub(super) first: Option<FirstDifference>,
    /// (topic, field) -> difference.
    pub(super) fields: HashMap<(String, String), FieldDifference>,
    /// Field names per schema name.
    names: HashMap<&'static str, Vec<(String, bool)>>,
}

impl Comparer {
    pub(super) fn new() -> Self {
        Self {
            compared: 0,
            unverifiable: 0,
            first: None,
            fields: HashMap::new(),
            names: HashMap::new(),
        }
    }

    /// Compares `replayed` with `recorded` on `topic` at `step`.
    pub(super) fn compare<T: WireMessage>(
        &mut self,
        topic: &str,
        step: u64,
        recorded: &T,
        replayed: &T,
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
            let earlier = |f: &FirstDifference| (step, topic) < (f.step, f.topic.as_str());
            if self.first.as_ref().is_none_or(earlier) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use cfmmr_runtime::wire::{AxleReferenceMsg, KinematicStatus, TorqueCommand};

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
        c.compare("torque/0", 7, &a, &a);
        c.compare("torque/0", 8, &a, &b);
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
