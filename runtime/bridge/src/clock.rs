//! One clock across hosts: the offset between this host's CLOCK_MONOTONIC and a peer's,
//! estimated from NTP-style four-timestamp exchanges (RFC 5905's on-wire method) between the
//! two bridges over Zenoh, and used to move every stamp that crosses onto this host's clock.
//!
//! An exchange: this bridge asks at `t1` (its clock), the peer's bridge takes the query at `t2`
//! and answers at `t3` (the peer's clock), the answer arrives at `t4`. Then
//! `offset = ((t2 - t1) + (t3 - t4)) / 2` (peer minus here) and `round trip = (t4 - t1) -
//! (t3 - t2)`; whatever the asymmetry of the two ways, the true offset lies within half the round
//! trip of the estimate. So among recent exchanges the one with the smallest round trip is the
//! most precise (NTP's clock filter): the estimate rests on it, its half round trip is the
//! uncertainty, and the drift is the slope of a least-squares line through the best exchange of
//! each block of [`BLOCK`] exchanges over the last [`BLOCKS`] blocks.
//!
//! Pure: no clock is read here, the bridge's loop feeds the timestamps.

use cfmmr_runtime::wire::ClockOffset;
use std::collections::VecDeque;

/// Exchanges in the window the best one is picked from.
pub(crate) const WINDOW: usize = 32;
/// Exchanges per block of the drift fit.
pub(crate) const BLOCK: usize = 8;
/// Blocks the drift is fitted over.
pub(crate) const BLOCKS: usize = 64;
/// The fit wants blocks spanning at least this long (ns) before it trusts a drift.
const DRIFT_SPAN_NS: u64 = 2_000_000_000;
/// The fit wants at least this many blocks: with three, one degree of freedom is left and a
/// slope of pure noise passes the significance test often enough to move a run's stamps by more
/// than their uncertainty (seen once in a fresh-clone CI run: a recorded estimate off by more
/// than its half round trip, on two clocks exactly 37 s apart).
const DRIFT_MIN_BLOCKS: usize = 8;
/// A fitted drift is used only when it is this many standard errors from zero: the offsets of
/// exchanges a few hundred us apart make a slope over seconds that is mostly noise, and
/// extrapolating noise would move every stamp.
const DRIFT_SIGNIFICANCE: f64 = 3.0;

/// One exchange's four timestamps (ns): t1, t4 on this host's clock; t2, t3 on the peer's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Exchange {
    pub(crate) t1: u64,
    pub(crate) t2: u64,
    pub(crate) t3: u64,
    pub(crate) t4: u64,
}

/// What an exchange measured.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Measured {
    /// This host's time halfway through the exchange (ns).
    at_ns: u64,
    /// Peer minus here (ns).
    offset_ns: i64,
    round_trip_ns: u64,
}

impl Exchange {
    /// The exchange's offset and round trip; `None` for timestamps no exchange can give (an
    /// answer before its question, a peer that answered before it was asked).
    fn measured(self) -> Option<Measured> {
        let Self { t1, t2, t3, t4 } = self;
        if t4 < t1 || t3 < t2 {
            return None;
        }
        let (t1, t2, t3, t4) = (
            i128::from(t1),
            i128::from(t2),
            i128::from(t3),
            i128::from(t4),
        );
        let offset = ((t2 - t1) + (t3 - t4)) / 2;
        let round_trip = ((t4 - t1) - (t3 - t2)).max(0);
        Some(Measured {
            at_ns: u64::try_from(t1 + (t4 - t1) / 2).ok()?,
            offset_ns: i64::try_from(offset).ok()?,
            round_trip_ns: u64::try_from(round_trip).ok()?,
        })
    }
}

/// The estimate of one peer's clock.
#[derive(Debug, Clone, Default)]
pub(crate) struct PeerClock {
    window: VecDeque<Measured>,
    /// The best exchange of each finished block, oldest first.
    blocks: VecDeque<Measured>,
    /// The best exchange of the block being filled, and how many it has.
    block: Option<Measured>,
    in_block: usize,
    exchanges: u64,
    refused: u64,
}

fn better(a: Measured, b: Option<Measured>) -> Measured {
    match b {
        Some(b) if b.round_trip_ns <= a.round_trip_ns => b,
        _ => a,
    }
}

impl PeerClock {
    /// Takes one exchange; one with impossible timestamps is counted and ignored.
    pub(crate) fn add(&mut self, exchange: Exchange) {
        let Some(m) = exchange.measured() else {
            self.refused += 1;
            return;
        };
        self.exchanges += 1;
        if self.window.len() == WINDOW {
            self.window.pop_front();
        }
        self.window.push_back(m);
        self.block = Some(better(m, self.block));
        self.in_block += 1;
        if self.in_block == BLOCK {
            if self.blocks.len() == BLOCKS {
                self.blocks.pop_front();
            }
            self.blocks.extend(self.block.take());
            self.in_block = 0;
        }
    }

    /// Exchanges taken, and those refused.
    pub(crate) fn counts(&self) -> (u64, u64) {
        (self.exchanges, self.refused)
    }

    /// The drift (ppb): the least-squares slope of the blocks' best offsets against time, once
    /// there are [`DRIFT_MIN_BLOCKS`] spanning [`DRIFT_SPAN_NS`] and when it is [`DRIFT_SIGNIFICANCE`] standard errors from
    /// zero; 0 otherwise.
    fn drift_ppb(&self) -> f64 {
        let (Some(first), Some(last)) = (self.blocks.front(), self.blocks.back()) else {
            return 0.0;
        };
        if self.blocks.len() < DRIFT_MIN_BLOCKS || last.at_ns - first.at_ns < DRIFT_SPAN_NS {
            return 0.0;
        }
        let n = self.blocks.len() as f64;
        let x = |m: &Measured| (m.at_ns - first.at_ns) as f64 * 1e-9;
        let y = |m: &Measured| (m.offset_ns - first.offset_ns) as f64;
        let (mx, my) = self
            .blocks
            .iter()
            .fold((0.0, 0.0), |(a, b), m| (a + x(m) / n, b + y(m) / n));
        let (sxy, sxx) = self.blocks.iter().fold((0.0, 0.0), |(a, b), m| {
            (a + (x(m) - mx) * (y(m) - my), b + (x(m) - mx) * (x(m) - mx))
        });
        if sxx <= 0.0 {
            return 0.0;
        }
        let slope = sxy / sxx;
        let residual = self.blocks.iter().fold(0.0, |a, m| {
            let r = y(m) - my - slope * (x(m) - mx);
            a + r * r
        });
        let standard_error = (residual / (n - 2.0) / sxx).sqrt();
        if slope.abs() >= DRIFT_SIGNIFICANCE * standard_error {
            slope
        } else {
            0.0
        }
    }

    /// The estimate: the best exchange of the window, its half round trip, the drift; `None`
    /// before a first exchange.
    pub(crate) fn estimate(&self, peer: u64, run_host: bool) -> Option<ClockOffset> {
        let best = self
            .window
            .iter()
            .copied()
            .reduce(|a, b| better(a, Some(b)))?;
        Some(ClockOffset {
            stamp_ns: best.at_ns,
            peer,
            run_host: u64::from(run_host),
            offset_ns: best.offset_ns,
            uncertainty_ns: best.round_trip_ns.div_ceil(2),
            round_trip_ns: best.round_trip_ns,
            drift_ppb: self.drift_ppb(),
            exchanges: self.exchanges,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exchange with a peer whose clock reads `offset` more than ours, asked at `t1`, with
    /// `out` and `back` ns on the two ways and `serve` ns in the peer.
    fn exchange(offset: i64, t1: u64, out: u64, serve: u64, back: u64) -> Exchange {
        let t2 = (t1 + out) as i64 + offset;
        Exchange {
            t1,
            t2: t2 as u64,
            t3: t2 as u64 + serve,
            t4: t1 + out + serve + back,
        }
    }

    #[test]
    fn the_offset_of_a_symmetric_exchange_is_exact_and_an_asymmetric_one_within_half_its_round_trip()
     {
        let offset = -37_000_000_000;
        let mut c = PeerClock::default();
        c.add(exchange(offset, 40_000_000_000, 80_000, 20_000, 80_000));
        let e = c.estimate(7, true).expect("an estimate");
        assert_eq!(
            (e.offset_ns, e.round_trip_ns, e.uncertainty_ns),
            (offset, 160_000, 80_000)
        );
        assert_eq!((e.peer, e.run_host, e.exchanges), (7, 1, 1));

        let mut c = PeerClock::default();
        c.add(exchange(offset, 40_000_000_000, 10_000, 5_000, 290_000));
        let e = c.estimate(7, false).expect("an estimate");
        assert!(
            (e.offset_ns - offset).unsigned_abs() <= e.uncertainty_ns,
            "{e:?}"
        );
        assert_ne!(e.offset_ns, offset, "an asymmetric path biases the offset");
    }

    #[test]
    fn the_estimate_rests_on_the_exchange_with_the_smallest_round_trip() {
        let offset = 5_000_000;
        let mut c = PeerClock::default();
        for (i, (out, back)) in [(400_000, 100_000), (30_000, 31_000), (900_000, 50_000)]
            .into_iter()
            .enumerate()
        {
            c.add(exchange(
                offset,
                1_000_000_000 * (i as u64 + 1),
                out,
                1_000,
                back,
            ));
        }
        let e = c.estimate(1, false).expect("an estimate");
        assert_eq!(e.round_trip_ns, 61_000);
        assert!((e.offset_ns - offset).abs() <= 500, "{e:?}");
        assert_eq!(c.counts(), (3, 0));
    }

    #[test]
    fn a_drifting_peer_clock_is_tracked_and_mapped_with_its_drift() {
        // The peer runs 50 ppm fast: its offset grows by 50 us a second.
        let (base, ppb) = (1_000_000_000_i64, 50_000.0);
        let mut c = PeerClock::default();
        let period = 100_000_000;
        for i in 0..(BLOCK * 8) as u64 {
            let t1 = 10_000_000_000 + i * period;
            let offset = base + (ppb * (t1 - 10_000_000_000) as f64 * 1e-9) as i64;
            // Round trips of 100 to 370 us: the best of each block lies anywhere in it.
            let jitter = (i * 7919) % 271 * 1_000;
            c.add(exchange(
                offset,
                t1,
                50_000 + jitter / 2,
                1_000,
                50_000 + jitter / 2,
            ));
        }
        let e = c.estimate(1, true).expect("an estimate");
        assert!((e.drift_ppb - ppb).abs() < 0.02 * ppb, "{e:?}");
        assert_eq!(c.counts(), ((BLOCK * 8) as u64, 0));
        // A stamp of the peer a second after the estimate, mapped onto our clock.
        let later = e.stamp_ns + 1_000_000_000;
        let true_offset = base + (ppb * (later - 10_000_000_000) as f64 * 1e-9) as i64;
        let peer_stamp = (later as i64 + true_offset) as u64;
        let mapped = e.to_local(peer_stamp, later);
        assert!(mapped.abs_diff(later) < 2_000, "{mapped} vs {later}");
        assert_eq!(e.to_local(0, later), 0, "no stamp stays no stamp");
    }

    #[test]
    fn clocks_that_agree_within_the_uncertainty_leave_stamps_unchanged() {
        // Two hosts on one machine: the estimate is off zero by less than its half round trip.
        let mut c = PeerClock::default();
        c.add(exchange(0, 5_000_000_000, 30_000, 2_000, 70_000));
        let e = c.estimate(1, true).expect("an estimate");
        assert!(
            e.offset_ns != 0 && e.offset_ns.unsigned_abs() <= e.uncertainty_ns,
            "{e:?}"
        );
        assert_eq!(e.to_local(4_999_000_123, 5_000_200_000), 4_999_000_123);
    }

    #[test]
    fn a_slope_in_the_noise_of_the_round_trips_is_no_drift() {
        // One clock, exchanges 100 to 400 us long whose asymmetry wanders: no drift to apply.
        let mut c = PeerClock::default();
        for i in 0..(BLOCK * 40) as u64 {
            let skew = (i * 104_729) % 300_000;
            c.add(exchange(
                0,
                1_000_000_000 + i * 100_000_000,
                50_000 + skew,
                1_000,
                50_000,
            ));
        }
        let e = c.estimate(1, true).expect("an estimate");
        assert_eq!(e.drift_ppb, 0.0, "{e:?}");
    }

    #[test]
    fn impossible_timestamps_are_refused_and_counted() {
        let mut c = PeerClock::default();
        c.add(Exchange {
            t1: 10,
            t2: 5,
            t3: 6,
            t4: 9,
        });
        c.add(Exchange {
            t1: 10,
            t2: 7,
            t3: 5,
            t4: 20,
        });
        assert_eq!(c.counts(), (0, 2));
        assert!(c.estimate(1, false).is_none());
    }
}
