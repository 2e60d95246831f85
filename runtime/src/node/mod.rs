//! The control-node processes of `cfmmr launch`: the plant, the kinematic controller and one
//! process per axle controller, each binding its step function (`step`) to iceoryx2 ports and a
//! driver. (Telemetry and the live view are processes of a run too; they live in the observer
//! crate, above this one.)
//!
//! Drivers:
//! - **lockstep**: the plant publishes step k and waits until the kinematic node (when it runs at
//!   k) and every axle node (when they run at k) have answered step k, then integrates. The order
//!   of operations is the one of the in-process loop, so the result is bit-identical to `simulate`.
//! - **realtime**: every node wakes on absolute deadlines from a common epoch
//!   (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), the plant at phase 0, the kinematic node
//!   at `kinematic_phase` and the axles at `axle_phase` of the plant period, so a chain completes
//!   within one period; each reads the newest sample of its inputs (latest-value). A cycle that
//!   ends past its deadline is an overrun, handled by the `skip` or `catch_up` policy.
//!
//! A node stops cleanly on SIGINT or SIGTERM and returns its report ([`report::NodeReport`]),
//! which the binary prints as one JSON line; the plant's carries the run summary.

mod axle;
pub mod epoch;
mod kinematic;
mod plant;
pub mod report;
pub mod roster;
mod schedule;

pub use axle::run_axle;
pub use kinematic::run_kinematic;
pub use plant::run_plant;

use crate::config::{Config, ConfigLoadError};
use crate::ipc::{PortCreateError, Ports};
use crate::wire::NodeKind;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How the nodes of a run are driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveMode {
    /// Fixed-rate loops on absolute deadlines.
    Realtime,
    /// The plant advances step k once every controller has answered step k.
    Lockstep,
}

impl DriveMode {
    /// `realtime` or `lockstep`, as on the command line and in a recording.
    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// What every process of a run is started with.
#[derive(Debug, Clone)]
pub struct RunArgs {
    /// The resolved config of the run.
    pub config: Config,
    /// The run's id (the service-name prefix).
    pub run_id: String,
    /// The driver.
    pub mode: DriveMode,
    /// The common epoch of the real-time loops (CLOCK_MONOTONIC ns).
    pub epoch_ns: u64,
    /// Plant steps of the run.
    pub steps: u64,
    /// The run's roster (written by the supervisor once every node is started); `None` for a
    /// node started without one, which then takes its inputs from any publisher.
    pub roster: Option<std::path::PathBuf>,
}

impl NodeRunError {
    /// What the node reports when it gives up because a peer fell silent.
    pub fn silence(&self) -> Option<report::SilentPeer> {
        match self {
            Self::PeerSilent {
                what,
                peer,
                step,
                timeout_s,
                ..
            } => Some(report::SilentPeer {
                peer: peer.clone(),
                what: what.clone(),
                step: *step,
                waited_s: *timeout_s,
            }),
            _ => None,
        }
    }
}

/// The name of whoever publishes `topic`.
pub(crate) fn publisher_name(topic: crate::wire::Topic) -> String {
    match topic.publisher() {
        crate::wire::topics::Publisher::Node(n) => n.name(),
        crate::wire::topics::Publisher::Supervisor => "supervisor".into(),
        crate::wire::topics::Publisher::Bridge => "bridge".into(),
    }
}

impl RunArgs {
    /// The plant period (ns).
    pub fn plant_period_ns(&self) -> u64 {
        1_000_000_000 / u64::from(self.config.rates.plant_hz)
    }

    /// The iceoryx2 node of process `kind` of this run (named `cfmmr-<run_id>-<node>`).
    pub fn ports(&self, kind: NodeKind) -> Result<Ports, PortCreateError> {
        Ports::new(
            &self.run_id,
            &format!("cfmmr-{}-{}", self.run_id, kind.name()),
        )
    }
}

/// Why a node process could not run.
#[derive(Debug, Error)]
pub enum NodeRunError {
    /// The config could not be turned into the node's step.
    #[error(transparent)]
    Config(#[from] ConfigLoadError),
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// A lockstep peer fell silent.
    #[error("{node}: no {what} for step {step} within {timeout_s} s: {peer} is silent")]
    PeerSilent {
        /// This node.
        node: String,
        /// The input it waited for (its topic).
        what: String,
        /// Who publishes that input: `kinematic`, `axle2`, `telemetry`, `supervisor`.
        peer: String,
        /// The step.
        step: u64,
        /// The timeout.
        timeout_s: f64,
    },
    /// Installing the signal handlers failed.
    #[error("cannot install signal handlers: {0}")]
    Signals(std::io::Error),
    /// `--epoch-clock bridge`, and no bridge on this host published the run host's clock.
    #[error(
        "no estimate of the run host's clock on this host's `clock` topic within {waited_s} s \
         (--epoch-clock bridge needs `cfmmr bridge --prefix {run_id}` running here and on the \
         run's host)"
    )]
    NoClock {
        /// The run.
        run_id: String,
        /// How long the node waited.
        waited_s: f64,
    },
    /// The run's roster could not be read.
    #[error("the run's roster {path}: {message}")]
    Roster {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}
