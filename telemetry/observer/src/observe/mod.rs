//! What telemetry derives from the streams of a run: the timing histograms ([`timing`]) and the
//! events ([`events`]). The telemetry process, the live view's process (both from the run's
//! topics, through [`Observers`]) and the log tools (from a recording) feed them, sample by
//! sample.

mod clock;
pub mod events;
pub mod timing;

pub(crate) use clock::LogClock;
pub use events::{Event, EventDetector, EventKind};
pub use timing::{HistogramBuckets, RunTiming, TimingSnapshot};

use cfmmr_runtime::wire::{AnySample, NodeKind, TimingSource, Topic};

/// The timing and the events of a run, fed sample by sample from its topics.
pub(crate) struct Observers {
    pub(crate) timing: RunTiming,
    pub(crate) detector: EventDetector,
    /// The timed loops in `timing`'s order.
    pub(crate) sources: Vec<TimingSource>,
}

impl Observers {
    /// For a run of `n_axles`, with the OS baseline probe's loop or not.
    pub(crate) fn new(n_axles: usize, with_baseline: bool) -> Self {
        let mut sources: Vec<TimingSource> = NodeKind::controls(n_axles)
            .map(TimingSource::Node)
            .collect();
        if with_baseline {
            sources.push(TimingSource::OsBaseline);
        }
        Self {
            timing: RunTiming::new(n_axles, with_baseline),
            detector: EventDetector::default(),
            sources,
        }
    }

    /// One sample of `topic`; an event it shows goes to `emit`.
    pub(crate) fn on(&mut self, topic: Topic, s: AnySample<'_>, emit: &mut impl FnMut(Event)) {
        match (topic, s) {
            (_, AnySample::Truth(t)) => {
                self.timing.on_truth(t);
                self.detector.on_truth(t, emit);
            }
            (_, AnySample::Kinematic(k)) => self.detector.on_kinematic(k, emit),
            (_, AnySample::Torque(t)) => self.timing.on_torque(t),
            (Topic::Timing(src), AnySample::Timing(v)) => {
                if let Some(i) = self.sources.iter().position(|s| *s == src) {
                    self.timing.on_timing(i, v);
                    // The OS baseline probe is no node: its late cycles are the platform's, in
                    // its histogram only (as telemetry records them), never events.
                    if src != TimingSource::OsBaseline {
                        let name = &self.timing.names()[i];
                        self.detector.on_timing(i, name, v, emit);
                    }
                }
            }
            (_, AnySample::Exit(e)) => self.detector.on_exit(e, emit),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cfmmr_runtime::wire::LoopTiming;

    #[test]
    fn a_late_node_is_an_event_and_the_os_baseline_is_not() {
        let mut o = Observers::new(2, true);
        let mut events = Vec::new();
        let late = LoopTiming {
            overruns: 1,
            ..LoopTiming::default()
        };
        for src in [
            TimingSource::OsBaseline,
            TimingSource::Node(NodeKind::Plant),
        ] {
            o.on(Topic::Timing(src), AnySample::Timing(&late), &mut |e| {
                events.push(e)
            });
        }
        let nodes: Vec<&str> = events.iter().map(|e| e.node.as_str()).collect();
        assert_eq!(nodes, ["plant"]);
        // Both are in the histograms.
        let counted = |name: &str| {
            let nodes = o.timing.nodes();
            nodes
                .iter()
                .find(|n| n.node == name)
                .map(|n| n.execution.count)
        };
        assert_eq!(
            (counted("plant"), counted("os_baseline")),
            (Some(1), Some(1))
        );
    }
}
