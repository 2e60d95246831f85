//! The events of a run, found in its streams: overruns, refused inputs, the watchdog's safe stops
//! and recoveries, manoeuvres, node exits. Each is one JSON message on `events`.

use cfmmr_runtime::rt;
use cfmmr_runtime::step::ManoeuvreEntry;
use cfmmr_runtime::wire::{KinematicStatus, LoopTiming, NodeExit, NodeKind, TruthSample};
use serde::{Deserialize, Serialize};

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
    /// `node` (an axle) holds zero torque: its reference is older than
    /// `axle_controller.reference_timeout_periods` kinematic periods (`count`: cycles held so
    /// far).
    StaleReference,
    /// Fresh references came: `node` drives again.
    FreshReference,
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
    /// Per node: its held cycles so far, and whether its last cycle was held.
    stale: Vec<(u64, bool)>,
    safe_stop_mask: u64,
    manoeuvres: i64,
}

impl EventDetector {
    /// A cycle of node `i` (`name`): an overrun, or a rejected input, when its count went up.
    pub fn on_timing(&mut self, i: usize, name: &str, t: &LoopTiming, out: &mut impl FnMut(Event)) {
        if self.overruns.len() <= i {
            self.overruns.resize(i + 1, 0);
            self.rejected.resize(i + 1, 0);
            self.stale.resize(i + 1, (0, false));
        }
        self.on_stale(i, name, t, out);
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

    /// A node's held cycles: an event where a hold begins and where it ends.
    fn on_stale(&mut self, i: usize, name: &str, t: &LoopTiming, out: &mut impl FnMut(Event)) {
        let (count, held) = self.stale[i];
        let now_held = t.stale_inputs > count;
        if now_held != held {
            out(Event {
                time_ns: t.stamp_ns,
                kind: if now_held {
                    EventKind::StaleReference
                } else {
                    EventKind::FreshReference
                },
                node: name.to_owned(),
                step: t.step,
                count: i64::try_from(t.stale_inputs).unwrap_or(i64::MAX),
                detail: if now_held {
                    "its reference went stale: it holds zero torque until a fresh one comes".into()
                } else {
                    format!(
                        "fresh references: it drives again ({} cycles held so far)",
                        t.stale_inputs
                    )
                },
                manoeuvre: None,
            });
        }
        self.stale[i] = (t.stale_inputs, now_held);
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
        let node = NodeKind::from_exit_code(e.node).name();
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
