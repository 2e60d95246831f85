//! The run's epoch on this host's clock. A node started on another host (`--remote`) is given
//! the epoch on the run host's CLOCK_MONOTONIC; with `--epoch-clock bridge` it moves it onto its
//! own with the offset this host's bridge measured of the run host's clock (topic `clock`, see
//! `cfmmr-bridge`), so that its deadlines, its guard's newest possible step and its end hold
//! whatever the two clocks read. The offset is taken once, at start: a drift of d ppb shifts the
//! node's phase by d ns per second of run from then on (stamps that cross are mapped with the
//! drift, by the bridges).

use super::{NodeRunError, RunArgs};
use crate::ipc::Ports;
use crate::rt;
use crate::wire::{ClockOffset, Topic};
use std::time::{Duration, Instant};

/// Which clock the epoch a node is given is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EpochClock {
    /// This host's: the node runs where `launch` does (or the hosts' clocks agree).
    #[default]
    Local,
    /// The run host's: moved onto this host's clock through this host's bridge.
    Bridge,
}

/// How long a node waits for its bridge's estimate of the run host's clock.
pub const CLOCK_WAIT: Duration = Duration::from_secs(20);

/// The run's epoch on this host's clock: as given for [`EpochClock::Local`]; for
/// [`EpochClock::Bridge`], moved with the newest estimate of the run host's clock that this
/// host's bridge publishes (waiting up to `wait` for one).
pub fn epoch_on_this_host(
    run: &RunArgs,
    clock: EpochClock,
    wait: Duration,
) -> Result<u64, NodeRunError> {
    if clock == EpochClock::Local {
        return Ok(run.epoch_ns);
    }
    let ports = Ports::new(
        &run.run_id,
        &format!("cfmmr-{}-epoch-{}", run.run_id, std::process::id()),
    )?;
    let mut sub = ports.queue_subscriber::<ClockOffset>(&Topic::Clock.name())?;
    let began = Instant::now();
    loop {
        let mut newest = None;
        sub.drain(|c| {
            if c.run_host == 1 {
                newest = Some(*c);
            }
        });
        if let Some(c) = newest {
            return Ok(epoch_from(run.epoch_ns, &c, rt::now_ns()));
        }
        if began.elapsed() >= wait {
            return Err(NodeRunError::NoClock {
                run_id: run.run_id.clone(),
                waited_s: wait.as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The run host's `epoch_ns` on this host's clock, with `c` taken at this host's `now_ns`.
fn epoch_from(epoch_ns: u64, c: &ClockOffset, now_ns: u64) -> u64 {
    c.to_local(epoch_ns, now_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_epoch_on_a_clock_37_s_behind_is_37_s_later_here() {
        // This host's clock reads 37 s more than the run host's: the peer minus here is -37 s.
        let c = ClockOffset {
            stamp_ns: 100_000_000_000,
            run_host: 1,
            offset_ns: -37_000_000_000,
            ..ClockOffset::default()
        };
        let run_host_epoch = 63_000_000_000 + 3_000_000_000;
        assert_eq!(
            epoch_from(run_host_epoch, &c, 100_000_000_000),
            103_000_000_000
        );
    }
}
