//! The log time of a run's messages, on the wall clock: what the recording and the live view
//! stamp every message with (its `stamp_ns` fields stay on CLOCK_MONOTONIC).

/// Every log time on the wall clock, so a viewer shows the run on the day it happened.
#[derive(Debug, Clone, Copy)]
pub(crate) enum LogClock {
    /// A real-time run: a record's CLOCK_MONOTONIC stamp moved by `offset_ns`, CLOCK_REALTIME
    /// minus CLOCK_MONOTONIC read at the start.
    Realtime { offset_ns: i64 },
    /// A lockstep run: the wall-clock start plus the simulated time of the record's step (or of
    /// the newest step, for what has none), so the timeline has the run's simulated length.
    Lockstep { wall_start_ns: u64, sim_ns: u64 },
}

impl LogClock {
    /// The clock of a run of `mode`, read now.
    pub(crate) fn start(mode: cfmmr_runtime::node::DriveMode) -> Self {
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        match mode {
            cfmmr_runtime::node::DriveMode::Realtime => Self::Realtime {
                offset_ns: (wall as i128 - i128::from(cfmmr_runtime::rt::now_ns())) as i64,
            },
            cfmmr_runtime::node::DriveMode::Lockstep => Self::Lockstep {
                wall_start_ns: wall,
                sim_ns: 0,
            },
        }
    }

    /// The log time of a record stamped `stamp_ns` whose step's simulated time is `sim_ns`.
    pub(crate) fn log_time(&mut self, stamp_ns: u64, sim: Option<u64>) -> u64 {
        match self {
            Self::Realtime { offset_ns } => stamp_ns.saturating_add_signed(*offset_ns),
            Self::Lockstep {
                wall_start_ns,
                sim_ns,
            } => {
                if let Some(s) = sim {
                    *sim_ns = (*sim_ns).max(s);
                }
                wall_start_ns.saturating_add(sim.unwrap_or(*sim_ns))
            }
        }
    }

    /// What the `run` metadata says of it: the clock and its constant.
    pub(crate) fn metadata(&self, epoch_ns: u64) -> [(&'static str, String); 3] {
        match self {
            Self::Realtime { offset_ns } => [
                (
                    "log_time",
                    "CLOCK_REALTIME: stamp_ns + log_time_offset_ns".to_owned(),
                ),
                ("log_time_offset_ns", offset_ns.to_string()),
                (
                    "epoch_wall_ns",
                    epoch_ns.saturating_add_signed(*offset_ns).to_string(),
                ),
            ],
            Self::Lockstep { wall_start_ns, .. } => [
                ("log_time", "wall_start_ns + simulated time".to_owned()),
                ("wall_start_ns", wall_start_ns.to_string()),
                ("epoch_wall_ns", wall_start_ns.to_string()),
            ],
        }
    }
}
