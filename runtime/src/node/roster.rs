//! The roster of a run: which process the supervisor started for each node, which nodes run on
//! other hosts, and the supervisor's own process. The supervisor writes it into the run
//! directory once every node is started; each node reads it before it takes its first input,
//! and from then on takes every input from its topic's one legitimate publisher alone.

use super::{NodeRunError, RunArgs};
use crate::ipc::Origin;
use crate::wire::topics::Publisher;
use crate::wire::{NodeKind, Topic};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// Who runs what in a run.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Roster {
    /// The supervisor's process id (it publishes `supervisor/exits` and `supervisor/outcome`).
    pub supervisor: u32,
    /// Each node started on this host, by name (`plant`, `axle1`, `telemetry`, ...): its pid.
    pub nodes: BTreeMap<String, u32>,
    /// Nodes that run on another host, by name: their samples come through a bridge.
    pub remote: Vec<String>,
}

impl Roster {
    /// The one legitimate publisher of `topic` in run `run_id`. A node the roster does not know
    /// has no legitimate publisher: nothing of it is taken.
    pub fn origin(&self, topic: Topic, run_id: &str) -> Origin {
        match topic.publisher() {
            Publisher::Supervisor => Origin::Process(self.supervisor),
            Publisher::Bridge => Origin::Bridge(run_id.to_owned()),
            Publisher::Node(kind) => self.origin_of_node(kind, run_id),
        }
    }

    fn origin_of_node(&self, kind: NodeKind, run_id: &str) -> Origin {
        let name = kind.name();
        if self.remote.contains(&name) {
            return Origin::Bridge(run_id.to_owned());
        }
        Origin::Process(self.nodes.get(&name).copied().unwrap_or(0))
    }

    /// Writes the roster to `path`, whole or not at all (a reader never sees half of it).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string(self).map_err(std::io::Error::other)?;
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, path)
    }

    /// Reads the roster at `path`, waiting for the supervisor to write it (up to `timeout`).
    pub fn wait_for(path: &Path, timeout: Duration) -> Result<Self, NodeRunError> {
        let began = Instant::now();
        loop {
            if let Ok(text) = std::fs::read_to_string(path) {
                return serde_json::from_str(&text).map_err(|e| NodeRunError::Roster {
                    path: path.display().to_string(),
                    message: e.to_string(),
                });
            }
            if began.elapsed() > timeout {
                return Err(NodeRunError::Roster {
                    path: path.display().to_string(),
                    message: format!("not written within {} s", timeout.as_secs_f64()),
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

impl RunArgs {
    /// The run's roster, once the supervisor has written it; `None` for a node started without
    /// one (by hand, on another host), which then takes its inputs from anyone.
    pub fn roster(&self) -> Result<Option<Roster>, NodeRunError> {
        let Some(path) = &self.roster else {
            return Ok(None);
        };
        let timeout = Duration::from_secs_f64(self.config.realtime.lockstep_timeout_s);
        Roster::wait_for(path, timeout).map(Some)
    }
}

/// Who may publish each input: the roster's answer, or anyone without a roster.
#[derive(Debug, Clone, Default)]
pub struct Origins {
    roster: Option<Roster>,
    run_id: String,
}

impl Origins {
    /// The origins of run `run` (its roster read, waiting for it).
    pub fn of(run: &RunArgs) -> Result<Self, NodeRunError> {
        Ok(Self {
            roster: run.roster()?,
            run_id: run.run_id.clone(),
        })
    }

    /// The one legitimate publisher of `topic`.
    pub fn of_topic(&self, topic: Topic) -> Origin {
        match &self.roster {
            Some(r) => r.origin(topic, &self.run_id),
            None => Origin::Any,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::TimingSource;

    #[test]
    fn each_topic_has_its_publishers_process_or_a_bridge() {
        let roster = Roster {
            supervisor: 10,
            nodes: [
                ("plant", 11),
                ("kinematic", 12),
                ("axle1", 13),
                ("telemetry", 14),
            ]
            .map(|(n, p)| (n.to_owned(), p))
            .into(),
            remote: vec!["axle2".into()],
        };
        let o = |t| roster.origin(t, "r1");
        assert_eq!(o(Topic::Sensors(1)), Origin::Process(11));
        assert_eq!(o(Topic::Reference(0)), Origin::Process(12));
        assert_eq!(o(Topic::Torque(0)), Origin::Process(13));
        assert_eq!(o(Topic::Torque(1)), Origin::Bridge("r1".into()));
        assert_eq!(
            o(Topic::Timing(TimingSource::Node(NodeKind::Axle(1)))),
            Origin::Bridge("r1".into())
        );
        assert_eq!(o(Topic::TelemetryReady), Origin::Process(14));
        assert_eq!(o(Topic::Exits), Origin::Process(10));
        // A node nobody started: nothing of it is taken.
        assert_eq!(o(Topic::Torque(7)), Origin::Process(0));
    }
}
