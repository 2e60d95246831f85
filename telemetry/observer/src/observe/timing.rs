//! The timing histograms of a run: per node, its wake-up latency and execution time; per axle,
//! the data age at actuation; across axles, the actuation skew. Fed sample by sample, with no
//! allocation per sample; a snapshot of them is what a recording holds.
//!
//! The same [`RunTiming`] is fed live by the telemetry process and, by `cfmmr jitter FILE` and
//! `cfmmr check FILE`, from the recorded messages of a log: with nothing dropped, the two agree
//! exactly, and a test holds them to it.

use cfmmr_runtime::node::report::{NodeTiming, TopicStats};
use cfmmr_runtime::wire::{LoopTiming, NodeKind, OS_BASELINE, TorqueCommand, TruthSample};
use cfmmr_telemetry::timing::{LatencyHistogram, Percentiles};
use serde::{Deserialize, Serialize};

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
        let mut names: Vec<String> = NodeKind::controls(n_axles).map(NodeKind::name).collect();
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
