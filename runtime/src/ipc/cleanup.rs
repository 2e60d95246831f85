//! The hygiene of shared memory: the iceoryx2 nodes and services on this machine, and the removal
//! of what dead nodes (a crashed or `kill -9`ed run) left behind.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// Removes the resources of dead iceoryx2 nodes on this machine (a crashed or `kill -9`ed run),
/// returning how many dead nodes were cleaned and how many could not be.
pub fn clean_stale_resources() -> (u64, u64) {
    set_log_level(LogLevel::Error);
    let (mut cleaned, mut failed) = (0, 0);
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    (cleaned, failed)
}

/// The names of the iceoryx2 nodes on this machine, alive or dead (a dead one left resources
/// behind); nodes whose details cannot be read are skipped.
pub fn list_nodes() -> Vec<(String, bool)> {
    set_log_level(LogLevel::Error);
    let mut nodes = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        let entry = match &state {
            NodeState::Alive(view) => view
                .details()
                .as_ref()
                .map(|d| (d.name().to_string(), true)),
            NodeState::Dead(view) => view
                .details()
                .as_ref()
                .map(|d| (d.name().to_string(), false)),
            _ => None,
        };
        nodes.extend(entry);
        CallbackProgression::Continue
    });
    nodes
}

/// The names of the iceoryx2 services on this machine (a run's are `cfmmr/<run_id>/...`); a
/// service outlives its run only when a node of it died and was not cleaned.
pub fn list_services() -> Vec<String> {
    set_log_level(LogLevel::Error);
    let mut services = Vec::new();
    let _ = ipc::Service::list(Config::global_config(), |s| {
        services.push(s.static_details.name().to_string());
        CallbackProgression::Continue
    });
    services
}
