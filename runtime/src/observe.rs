//! What telemetry derives from the streams of a run: per-node timing histograms, the data age at
//! actuation, the inter-axle actuation skew, and the run's events (overruns, watchdog safe stops
//! and recoveries, manoeuvres, node exits).
//!
//! The same [`RunTiming`] is fed live by the telemetry process and, by `cfmmr jitter FILE` and
//! `cfmmr check FILE`, from the recorded messages of a log: with nothing dropped, the two agree
//! exactly, and a test holds them to it.

use crate::closed_loop::ManoeuvreEntry;
use crate::node::{NodeKind, TopicStats};
use crate::rt;
use crate::wire::{KinematicStatus, LoopTiming, NodeExit, TorqueCommand, TruthSample};
use cfmmr_telemetry::timing::{LatencyHistogram, Percentiles};
use serde::{Deserialize, Serialize};

/// The name of the OS baseline probe among the nodes (a cyclictest-style loop in the telemetry
/// process, at the plant's rate and priority: the platform's jitter beside the application's).
pub const OS_BASELINE: &str = "os_baseline";

/// One node's loop timing as telemetry saw it (from its `timing/<node>` samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeTiming {
    /// The node.
    pub node: String,
    /// Wake-up latency: actual minus intended wake time (real time; 0 in lockstep).
    pub wake_latency: Percentiles,
    /// Execution time of a cycle.
    pub execution: Percentiles,
    /// Deadline misses (cycles that ended past their deadline; for the OS baseline, wake-ups
    /// more than a period late).
    pub deadline_misses: u64,
    /// Cycles skipped by the `skip` policy.
    pub skipped: u64,
    /// Data age at actuation of this axle's torque (axle nodes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_age: Option<Percentiles>,
}

/// One histogram's buckets in a final snapshot: (value ns, count) pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistogramBuckets {
    /// `<node>/wake_latency`, `<node>/execution`, `<axle>/data_age`, `data_age`, `actuation_skew`.
    pub name: String,
    /// (value ns, count), one pair per recorded bucket.
    pub buckets: Vec<[u64; 2]>,
}

/// A histogram snapshot (topic `telemetry/histograms`, JSON): written every second, and once
/// more at the end (`final`) with every histogram's buckets and the per-topic counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimingSnapshot {
    /// When it was taken (CLOCK_MONOTONIC ns).
    pub time_ns: u64,
    /// The last snapshot of the run.
    #[serde(rename = "final")]
    pub is_final: bool,
    /// Per node.
    pub nodes: Vec<NodeTiming>,
    /// Data age at actuation, all axles.
    pub data_age: Percentiles,
    /// Inter-axle actuation skew.
    pub actuation_skew: Percentiles,
    /// The histograms themselves (final snapshot only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub histograms: Vec<HistogramBuckets>,
    /// Received, dropped and unrecorded samples per topic (final snapshot only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub topics: Vec<TopicStats>,
}

/// Skew of one plant step's actuation across the axles.
#[derive(Clone, Copy, Default)]
struct SkewSlot {
    step: u64,
    seen: usize,
    first_ns: u64,
    last_ns: u64,
}

/// Timing histograms of a run, fed sample by sample (no allocation per sample).
#[derive(Clone)]
pub struct RunTiming {
    n_axles: usize,
    names: Vec<String>,
    wake: Vec<LatencyHistogram>,
    exec: Vec<LatencyHistogram>,
    last: Vec<LoopTiming>,
    data_age: LatencyHistogram,
    axle_data_age: Vec<LatencyHistogram>,
    skew: LatencyHistogram,
    slots: [SkewSlot; 64],
}

impl RunTiming {
    /// The nodes of an `n_axles` run (plant, kinematic, axle1..), plus the OS baseline probe.
    pub fn new(n_axles: usize, baseline: bool) -> Self {
        let mut names = vec![NodeKind::Plant.name(), NodeKind::Kinematic.name()];
        names.extend((0..n_axles).map(|i| NodeKind::Axle(i).name()));
        if baseline {
            names.push(OS_BASELINE.to_owned());
        }
        let mut t = Self {
            n_axles,
            names: Vec::new(),
            wake: Vec::new(),
            exec: Vec::new(),
            last: Vec::new(),
            data_age: LatencyHistogram::new(),
            axle_data_age: vec![LatencyHistogram::new(); n_axles],
            skew: LatencyHistogram::new(),
            slots: [SkewSlot::default(); 64],
        };
        for name in names {
            t.node_index(&name);
        }
        t
    }

    /// The node names, in report order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The index of `node`, added if it is new (a log may hold nodes the reader did not expect).
    pub fn node_index(&mut self, node: &str) -> usize {
        if let Some(i) = self.names.iter().position(|n| n == node) {
            return i;
        }
        self.names.push(node.to_owned());
        self.wake.push(LatencyHistogram::new());
        self.exec.push(LatencyHistogram::new());
        self.last.push(LoopTiming::default());
        self.names.len() - 1
    }

    /// One cycle of node `i`.
    pub fn on_timing(&mut self, i: usize, t: &LoopTiming) {
        let (Some(wake), Some(exec), Some(last)) = (
            self.wake.get_mut(i),
            self.exec.get_mut(i),
            self.last.get_mut(i),
        ) else {
            return;
        };
        wake.record_ns(u64::try_from(t.wake_latency_ns).unwrap_or(0));
        exec.record_ns(t.exec_ns);
        *last = *t;
    }

    /// One plant step's ground truth: the data age of each axle's applied torque.
    pub fn on_truth(&mut self, t: &TruthSample) {
        let n = usize::try_from(t.n_axles)
            .unwrap_or(0)
            .min(t.data_age_ns.len());
        if self.axle_data_age.len() < n {
            self.axle_data_age.resize(n, LatencyHistogram::new());
            self.n_axles = n;
        }
        for (age, h) in t.data_age_ns.iter().take(n).zip(&mut self.axle_data_age) {
            if *age > 0 {
                self.data_age.record_ns(*age);
                h.record_ns(*age);
            }
        }
    }

    /// One axle's torque command: the skew between the first and the last axle acting on the
    /// same plant sample is recorded once all axles have.
    pub fn on_torque(&mut self, t: &TorqueCommand) {
        if t.acted_ns == 0 || self.n_axles == 0 {
            return;
        }
        let slot = &mut self.slots[(t.step % 64) as usize];
        if slot.step != t.step || slot.seen == 0 {
            *slot = SkewSlot {
                step: t.step,
                seen: 0,
                first_ns: t.acted_ns,
                last_ns: t.acted_ns,
            };
        }
        slot.seen += 1;
        slot.first_ns = slot.first_ns.min(t.acted_ns);
        slot.last_ns = slot.last_ns.max(t.acted_ns);
        if slot.seen == self.n_axles {
            self.skew.record_ns(slot.last_ns - slot.first_ns);
        }
    }

    /// Per node.
    pub fn nodes(&self) -> Vec<NodeTiming> {
        (0..self.names.len())
            .map(|i| NodeTiming {
                node: self.names[i].clone(),
                wake_latency: self.wake[i].percentiles(),
                execution: self.exec[i].percentiles(),
                deadline_misses: self.last[i].overruns,
                skipped: self.last[i].skipped,
                data_age: self
                    .axle_index(i)
                    .map(|a| self.axle_data_age[a].percentiles()),
            })
            .collect()
    }

    /// The axle index of node `i`, if it is an axle controller.
    fn axle_index(&self, i: usize) -> Option<usize> {
        let a = self.names[i].strip_prefix("axle")?.parse::<usize>().ok()?;
        (1..=self.axle_data_age.len()).contains(&a).then(|| a - 1)
    }

    /// The data age of `node`'s torques at percentile `p` (us); `None` for a non-axle node.
    pub fn axle_data_age_at(&self, node: &str, p: f64) -> Option<f64> {
        let i = self.names.iter().position(|n| n == node)?;
        self.axle_index(i)
            .map(|a| self.axle_data_age[a].at_percentile_us(p))
    }

    /// Data age at actuation, all axles.
    pub fn data_age(&self) -> Percentiles {
        self.data_age.percentiles()
    }

    /// Inter-axle actuation skew.
    pub fn actuation_skew(&self) -> Percentiles {
        self.skew.percentiles()
    }

    /// Cycles counted for node `i` so far.
    pub fn cycles(&self, i: usize) -> u64 {
        self.wake.get(i).map_or(0, LatencyHistogram::len)
    }

    /// A snapshot; a final one carries every histogram's buckets and `topics`.
    pub fn snapshot(&self, time_ns: u64, topics: Option<Vec<TopicStats>>) -> TimingSnapshot {
        let is_final = topics.is_some();
        let mut histograms = Vec::new();
        if is_final {
            for (i, name) in self.names.iter().enumerate() {
                histograms.push(HistogramBuckets {
                    name: format!("{name}/wake_latency"),
                    buckets: self.wake[i].buckets(),
                });
                histograms.push(HistogramBuckets {
                    name: format!("{name}/execution"),
                    buckets: self.exec[i].buckets(),
                });
                if let Some(a) = self.axle_index(i) {
                    histograms.push(HistogramBuckets {
                        name: format!("{name}/data_age"),
                        buckets: self.axle_data_age[a].buckets(),
                    });
                }
            }
            histograms.push(HistogramBuckets {
                name: "data_age".into(),
                buckets: self.data_age.buckets(),
            });
            histograms.push(HistogramBuckets {
                name: "actuation_skew".into(),
                buckets: self.skew.buckets(),
            });
        }
        TimingSnapshot {
            time_ns,
            is_final,
            nodes: self.nodes(),
            data_age: self.data_age(),
            actuation_skew: self.actuation_skew(),
            histograms,
            topics: topics.unwrap_or_default(),
        }
    }
}

/// What happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// A cycle of `node` ended past its deadline (`count`: its overruns so far).
    Overrun,
    /// The plant's watchdog put `node`'s axle into safe stop (its command went stale).
    SafeStop,
    /// Fresh commands lifted `node`'s safe stop.
    Recovered,
    /// The supervisor started a manoeuvre (`count`: manoeuvres so far).
    Manoeuvre,
    /// A node process ended.
    NodeExit,
    /// `node`'s input guard refused a sample (`count`: its rejections so far): a NaN or an
    /// infinity, a step out of order or from the future, or the wrong axle. It kept its last good
    /// value.
    RejectedInput,
}

/// One event of a run (topic `events`, JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// When (CLOCK_MONOTONIC ns): the stamp of the sample that showed it.
    pub time_ns: u64,
    /// What.
    pub kind: EventKind,
    /// Which node it concerns.
    pub node: String,
    /// The plant step it belongs to (0 for a node exit).
    pub step: u64,
    /// A running count (overruns of the node, manoeuvres), or the exit code.
    pub count: i64,
    /// In words.
    pub detail: String,
    /// The manoeuvre, for a manoeuvre event.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manoeuvre: Option<ManoeuvreEntry>,
}

/// Finds events in the streams; allocates only when one happens.
#[derive(Debug, Clone, Default)]
pub struct EventDetector {
    overruns: Vec<u64>,
    rejected: Vec<u64>,
    safe_stop_mask: u64,
    manoeuvres: i64,
}

impl EventDetector {
    /// A cycle of node `i` (`name`): an overrun, or a rejected input, when its count went up.
    pub fn on_timing(&mut self, i: usize, name: &str, t: &LoopTiming, out: &mut impl FnMut(Event)) {
        if self.overruns.len() <= i {
            self.overruns.resize(i + 1, 0);
            self.rejected.resize(i + 1, 0);
        }
        if t.rejected > self.rejected[i] {
            out(Event {
                time_ns: t.stamp_ns,
                kind: EventKind::RejectedInput,
                node: name.to_owned(),
                step: t.step,
                count: i64::try_from(t.rejected).unwrap_or(i64::MAX),
                detail: format!(
                    "refused {} input sample(s) in cycle {} ({} so far: non-finite, out of order, \
                     from the future or for another axle); kept the last good value",
                    t.rejected - self.rejected[i],
                    t.cycle,
                    t.rejected
                ),
                manoeuvre: None,
            });
            self.rejected[i] = t.rejected;
        }
        if t.overruns > self.overruns[i] {
            out(Event {
                time_ns: t.stamp_ns,
                kind: EventKind::Overrun,
                node: name.to_owned(),
                step: t.step,
                count: i64::try_from(t.overruns).unwrap_or(i64::MAX),
                detail: format!(
                    "cycle {} ended past its deadline ({} overruns, {} cycles skipped so far)",
                    t.cycle, t.overruns, t.skipped
                ),
                manoeuvre: None,
            });
            self.overruns[i] = t.overruns;
        }
    }

    /// A plant step: safe stops and recoveries from the watchdog's mask.
    pub fn on_truth(&mut self, t: &TruthSample, out: &mut impl FnMut(Event)) {
        let changed = t.safe_stop_mask ^ self.safe_stop_mask;
        for axle in (0..64u64).filter(|a| changed & (1 << a) != 0) {
            let stopped = t.safe_stop_mask & (1 << axle) != 0;
            out(Event {
                time_ns: t.stamp_ns,
                kind: if stopped {
                    EventKind::SafeStop
                } else {
                    EventKind::Recovered
                },
                node: NodeKind::Axle(axle as usize).name(),
                step: t.step,
                count: i64::try_from(t.safe_stops).unwrap_or(i64::MAX),
                detail: if stopped {
                    "the plant's watchdog found the axle's command stale: safe stop (zero torque)"
                        .into()
                } else {
                    "fresh commands: the axle left safe stop".into()
                },
                manoeuvre: None,
            });
        }
        self.safe_stop_mask = t.safe_stop_mask;
    }

    /// A kinematic step: a manoeuvre it started.
    pub fn on_kinematic(&mut self, s: &KinematicStatus, out: &mut impl FnMut(Event)) {
        if s.manoeuvre_started == 0 {
            return;
        }
        self.manoeuvres += 1;
        let m = ManoeuvreEntry::from_status(s);
        out(Event {
            time_ns: s.stamp_ns,
            kind: EventKind::Manoeuvre,
            node: NodeKind::Kinematic.name(),
            step: s.step,
            count: self.manoeuvres,
            detail: format!(
                "{} manoeuvre: Dubins {} path, {:.2} m, to the staging pose",
                m.cause, m.path, m.length_m
            ),
            manoeuvre: Some(m),
        });
    }

    /// A node's exit, as the supervisor saw it.
    pub fn on_exit(&mut self, e: &NodeExit, out: &mut impl FnMut(Event)) {
        let node = match e.node {
            0 => NodeKind::Plant.name(),
            1 => NodeKind::Kinematic.name(),
            n => NodeKind::Axle((n - 2) as usize).name(),
        };
        let detail = if e.signal != 0 {
            let sig = i32::try_from(e.signal).unwrap_or(0);
            format!(
                "pid {} killed by {} (signal {sig})",
                e.pid,
                rt::signal_name(sig)
            )
        } else {
            format!("pid {} exited {}", e.pid, e.exit_code)
        };
        out(Event {
            time_ns: e.stamp_ns,
            kind: EventKind::NodeExit,
            node,
            step: 0,
            count: if e.signal != 0 { -1 } else { e.exit_code },
            detail,
            manoeuvre: None,
        });
    }
}

/// The jsonschema of [`Event`] (topic `events`).
pub const EVENT_JSONSCHEMA: &str = r#"{"title":"cfmmr.Event","type":"object","properties":{"time_ns":{"type":"integer"},"kind":{"type":"string","enum":["overrun","safe_stop","recovered","manoeuvre","node_exit","rejected_input"]},"node":{"type":"string"},"step":{"type":"integer"},"count":{"type":"integer"},"detail":{"type":"string"},"manoeuvre":{"type":"object"}},"required":["time_ns","kind","node","step","count","detail"]}"#;

/// The jsonschema of [`TimingSnapshot`] (topic `telemetry/histograms`).
pub const SNAPSHOT_JSONSCHEMA: &str = r##"{"title":"cfmmr.TimingSnapshot","type":"object","$defs":{"p":{"type":"object","properties":{"count":{"type":"integer"},"p50_us":{"type":"number"},"p90_us":{"type":"number"},"p99_us":{"type":"number"},"p99_9_us":{"type":"number"},"max_us":{"type":"number"}}}},"properties":{"time_ns":{"type":"integer"},"final":{"type":"boolean"},"nodes":{"type":"array","items":{"type":"object","properties":{"node":{"type":"string"},"wake_latency":{"$ref":"#/$defs/p"},"execution":{"$ref":"#/$defs/p"},"deadline_misses":{"type":"integer"},"skipped":{"type":"integer"},"data_age":{"$ref":"#/$defs/p"}}}},"data_age":{"$ref":"#/$defs/p"},"actuation_skew":{"$ref":"#/$defs/p"},"histograms":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"buckets":{"type":"array","items":{"type":"array","items":{"type":"integer"}}}}}},"topics":{"type":"array"}},"required":["time_ns","final","nodes","data_age","actuation_skew"]}"##;

/// The jsonschema of the run summary (topic `summary`): the object `simulate --json` prints.
pub const SUMMARY_JSONSCHEMA: &str = r#"{"title":"cfmmr.SimulationReport","type":"object","properties":{"final":{"type":"object"},"converged":{"type":"boolean"},"time_to_5cm_s":{"type":["number","null"]},"max_speed_mps":{"type":"number"},"max_abs_curvature_per_m":{"type":"number"},"bound_violations":{"type":"integer"},"manoeuvres":{"type":"integer"},"manoeuvre_log":{"type":"array"},"steps":{"type":"integer"},"case":{"type":"integer"},"n_axles":{"type":"integer"},"duration_s":{"type":"number"},"counters":{"type":"object"}}}"#;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::WireMessage;

    #[test]
    fn timing_percentiles_data_age_and_skew() {
        let mut t = RunTiming::new(2, true);
        assert_eq!(
            t.names(),
            ["plant", "kinematic", "axle1", "axle2", OS_BASELINE]
        );
        for c in 1..=100u64 {
            t.on_timing(
                0,
                &LoopTiming {
                    cycle: c,
                    wake_latency_ns: (c * 1000) as i64,
                    exec_ns: 10_000,
                    overruns: c / 50,
                    ..LoopTiming::default()
                },
            );
        }
        let mut truth = TruthSample {
            n_axles: 2,
            ..TruthSample::default()
        };
        truth.data_age_ns[0] = 1_000_000;
        truth.data_age_ns[1] = 2_000_000;
        t.on_truth(&truth);
        for (axle, acted) in [(0, 5_000u64), (1, 17_000)] {
            t.on_torque(&TorqueCommand {
                step: 3,
                axle,
                acted_ns: acted,
                ..TorqueCommand::default()
            });
        }
        let nodes = t.nodes();
        assert_eq!(nodes[0].wake_latency.count, 100);
        assert!((nodes[0].wake_latency.p50_us - 50.0).abs() < 0.1);
        assert_eq!(nodes[0].deadline_misses, 2);
        assert_eq!(nodes[0].data_age, None);
        assert!((nodes[3].data_age.unwrap().max_us - 2000.0).abs() < 2.0);
        assert_eq!(t.data_age().count, 2);
        assert!((t.actuation_skew().max_us - 12.0).abs() < 0.1);
        assert_eq!(
            t.axle_data_age_at("axle1", 99.0).map(f64::round),
            Some(1000.0)
        );
        assert_eq!(t.axle_data_age_at("plant", 99.0), None);
        // A final snapshot rebuilds every histogram exactly.
        let snap = t.snapshot(7, Some(Vec::new()));
        let json = serde_json::to_string(&snap).unwrap();
        let back: TimingSnapshot = serde_json::from_str(&json).unwrap();
        assert_eq!(back, snap);
        let wake = &back.histograms[0];
        assert_eq!(wake.name, "plant/wake_latency");
        assert_eq!(
            LatencyHistogram::from_buckets(&wake.buckets).percentiles(),
            nodes[0].wake_latency
        );
    }

    #[test]
    fn events_from_overruns_watchdog_manoeuvres_and_exits() {
        let mut d = EventDetector::default();
        let mut events = Vec::new();
        let mut out = |e: Event| events.push(e);
        let cycle = |overruns| LoopTiming {
            overruns,
            ..LoopTiming::default()
        };
        for o in [0, 0, 1, 1, 3] {
            d.on_timing(2, "axle1", &cycle(o), &mut out);
        }
        let refused = LoopTiming {
            overruns: 3,
            rejected: 2,
            ..LoopTiming::default()
        };
        d.on_timing(2, "axle1", &refused, &mut out);
        d.on_timing(2, "axle1", &refused, &mut out);
        let mut truth = TruthSample::default();
        for mask in [0, 0b10, 0b10, 0] {
            truth.safe_stop_mask = mask;
            d.on_truth(&truth, &mut out);
        }
        d.on_kinematic(&KinematicStatus::default(), &mut out);
        d.on_kinematic(
            &KinematicStatus {
                manoeuvre_started: 1,
                manoeuvre_cause: 1,
                ..KinematicStatus::default()
            },
            &mut out,
        );
        d.on_exit(
            &NodeExit {
                node: 3,
                pid: 42,
                signal: 9,
                exit_code: -1,
                ..NodeExit::default()
            },
            &mut out,
        );
        let kinds: Vec<_> = events.iter().map(|e| (e.kind, e.node.as_str())).collect();
        assert_eq!(
            kinds,
            [
                (EventKind::Overrun, "axle1"),
                (EventKind::Overrun, "axle1"),
                (EventKind::RejectedInput, "axle1"),
                (EventKind::SafeStop, "axle2"),
                (EventKind::Recovered, "axle2"),
                (EventKind::Manoeuvre, "kinematic"),
                (EventKind::NodeExit, "axle2"),
            ]
        );
        assert!(events[6].detail.contains("SIGKILL"), "{}", events[6].detail);
        assert!(
            events[2].detail.contains("refused 2"),
            "{}",
            events[2].detail
        );
        assert_eq!(events[5].manoeuvre.as_ref().unwrap().cause, "no_progress");
    }

    #[test]
    fn wire_messages_round_trip_through_cdr() {
        let t = LoopTiming {
            cycle: 3,
            wake_latency_ns: -5,
            ..LoopTiming::default()
        };
        let mut cdr = crate::wire::CDR_HEADER.to_vec();
        cdr.extend_from_slice(t.as_bytes());
        assert_eq!(LoopTiming::from_cdr(&cdr), Some(t));
        assert_eq!(LoopTiming::from_cdr(&cdr[..cdr.len() - 1]), None);
        assert_eq!(LoopTiming::from_cdr(t.as_bytes()), None);
        assert_eq!(NodeExit::from_cdr(&cdr), None);
    }
}
