//! The input guard of every control node: a sample that crosses a process boundary is checked
//! before the node uses it. A sample with a non-finite value, a plant step older than the last
//! one accepted on its topic, a plant step that cannot exist yet, or the wrong axle index is
//! rejected and counted; the node keeps its last good value. Nothing here allocates.
//!
//! Telemetry does not guard: it records what was on the wire, forgeries included, so the log
//! shows what the controllers refused.

use crate::wire::{AxleReferenceMsg, KinematicStatus, SensorSample, TorqueCommand};
use serde::{Deserialize, Serialize};

/// A wire message's plant step and the check of its values.
pub trait Checked {
    /// The plant step it belongs to.
    fn step(&self) -> u64;
    /// Every floating-point field is finite.
    fn finite(&self) -> bool;
    /// The axle it is addressed to, for per-axle topics.
    fn axle(&self) -> Option<u64> {
        None
    }
}

fn all_finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

impl Checked for SensorSample {
    fn step(&self) -> u64 {
        self.step
    }
    fn finite(&self) -> bool {
        all_finite(&[
            self.sim_time_s,
            self.speed_mps,
            self.yaw_rate_radps,
            self.frame_load,
        ]) && all_finite(&self.odometry)
    }
    fn axle(&self) -> Option<u64> {
        Some(self.axle)
    }
}

impl Checked for AxleReferenceMsg {
    fn step(&self) -> u64 {
        self.step
    }
    fn finite(&self) -> bool {
        all_finite(&[self.sim_time_s, self.v_mps, self.omega_radps]) && all_finite(&self.init_pose)
    }
    fn axle(&self) -> Option<u64> {
        Some(self.axle)
    }
}

impl Checked for KinematicStatus {
    fn step(&self) -> u64 {
        self.step
    }
    fn finite(&self) -> bool {
        all_finite(&[
            self.sim_time_s,
            self.v_mps,
            self.kappa_per_m,
            self.phi_dot_radps,
            self.psi_rad,
            self.manoeuvre_time_s,
            self.manoeuvre_length_m,
        ]) && [
            &self.err,
            &self.pose,
            &self.target,
            &self.manoeuvre_from,
            &self.manoeuvre_staging,
        ]
        .iter()
        .all(|a| all_finite(&a[..]))
    }
}

impl Checked for TorqueCommand {
    fn step(&self) -> u64 {
        self.step
    }
    fn finite(&self) -> bool {
        all_finite(&[self.sim_time_s, self.left_nm, self.right_nm, self.xi_sq])
            && all_finite(&self.reference_after)
            && all_finite(&self.error)
            && all_finite(&self.velocity_error)
    }
    fn axle(&self) -> Option<u64> {
        Some(self.axle)
    }
}

/// Why a sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    /// A NaN or an infinity in one of its values.
    NonFinite,
    /// Its plant step is older than the last accepted on the topic.
    OutOfOrder,
    /// Its plant step is newer than any the plant can have published.
    FromTheFuture,
    /// It is addressed to another axle.
    WrongAxle,
}

/// Rejected samples of a node, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Rejections {
    /// Samples with a NaN or an infinity.
    pub non_finite: u64,
    /// Samples whose plant step went backwards.
    pub out_of_order: u64,
    /// Samples whose plant step the plant cannot have reached yet.
    pub from_the_future: u64,
    /// Samples addressed to another axle.
    pub wrong_axle: u64,
    /// Samples from a publisher that is not the topic's (a forged controller, a stray replay).
    #[serde(default)]
    pub unknown_publisher: u64,
}

impl Rejections {
    /// All rejected samples.
    pub fn total(&self) -> u64 {
        self.non_finite
            + self.out_of_order
            + self.from_the_future
            + self.wrong_axle
            + self.unknown_publisher
    }

    /// Counts one.
    pub fn count(&mut self, why: Reject) {
        let c = match why {
            Reject::NonFinite => &mut self.non_finite,
            Reject::OutOfOrder => &mut self.out_of_order,
            Reject::FromTheFuture => &mut self.from_the_future,
            Reject::WrongAxle => &mut self.wrong_axle,
        };
        *c = c.saturating_add(1);
    }
}

/// The guard of one input topic: the last accepted plant step and the axle it must carry.
#[derive(Debug, Clone, Copy, Default)]
pub struct Guard {
    last: Option<u64>,
    axle: Option<u64>,
}

impl Guard {
    /// A guard for a topic of any axle.
    pub fn new() -> Self {
        Self::default()
    }

    /// A guard for a topic addressed to `axle` (0 = front).
    pub fn for_axle(axle: usize) -> Self {
        Self {
            last: None,
            axle: Some(axle as u64),
        }
    }

    /// Judges `v`: `Ok` when its values are finite, it is addressed to this guard's axle, and its
    /// step lies between the last accepted and `newest`, the newest step the plant can have
    /// published. An accepted step becomes the new lower bound; a rejected one changes nothing.
    pub fn judge<T: Checked>(&mut self, v: &T, newest: u64) -> Result<(), Reject> {
        if !v.finite() {
            return Err(Reject::NonFinite);
        }
        if self.axle.is_some() && v.axle() != self.axle {
            return Err(Reject::WrongAxle);
        }
        let step = v.step();
        if self.last.is_some_and(|last| step < last) {
            return Err(Reject::OutOfOrder);
        }
        if step > newest {
            return Err(Reject::FromTheFuture);
        }
        self.last = Some(step);
        Ok(())
    }

    /// [`Guard::judge`], counting a rejection in `counts`; true when `v` may be used.
    pub fn accept<T: Checked>(&mut self, v: &T, newest: u64, counts: &mut Rejections) -> bool {
        match self.judge(v, newest) {
            Ok(()) => true,
            Err(why) => {
                counts.count(why);
                false
            }
        }
    }
}

/// The newest plant step that can exist at monotonic time `now_ns` of a real-time run: the plant's
/// step k never starts before `epoch_ns + k * plant_period_ns` (it may start later, never earlier).
pub fn newest_step(now_ns: u64, epoch_ns: u64, plant_period_ns: u64) -> u64 {
    now_ns.saturating_sub(epoch_ns) / plant_period_ns.max(1) + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn torque(axle: u64, step: u64, left_nm: f64) -> TorqueCommand {
        TorqueCommand {
            step,
            axle,
            left_nm,
            ..TorqueCommand::default()
        }
    }

    #[test]
    fn refuses_non_finite_values_old_and_future_steps_and_other_axles() {
        let mut g = Guard::for_axle(1);
        let mut counts = Rejections::default();
        assert!(g.accept(&torque(1, 10, 0.5), 100, &mut counts));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(g.judge(&torque(1, 11, bad), 100), Err(Reject::NonFinite));
        }
        assert_eq!(g.judge(&torque(1, 9, 0.0), 100), Err(Reject::OutOfOrder));
        assert_eq!(
            g.judge(&torque(1, 101, 0.0), 100),
            Err(Reject::FromTheFuture)
        );
        assert_eq!(g.judge(&torque(0, 12, 0.0), 100), Err(Reject::WrongAxle));
        // A repeat of the last step (a controller that ran twice on one sample) is fine.
        assert_eq!(g.judge(&torque(1, 10, 0.0), 100), Ok(()));
        // Rejections leave the bound where it was: the next good sample goes through.
        assert!(g.accept(&torque(1, 12, 0.1), 100, &mut counts));
        assert!(!g.accept(&torque(1, u64::MAX, 0.1), 100, &mut counts));
        assert!(g.accept(&torque(1, 13, 0.1), 100, &mut counts));
        assert_eq!(counts.from_the_future, 1);
        assert_eq!(counts.total(), 1);
    }

    #[test]
    fn every_float_field_is_checked() {
        let good = KinematicStatus::default();
        assert!(good.finite());
        let mut s = good;
        s.manoeuvre_staging[2] = f64::NAN;
        assert!(!s.finite());
        let mut r = AxleReferenceMsg::default();
        r.init_pose[1] = f64::INFINITY;
        assert!(!r.finite());
        let mut x = SensorSample::default();
        x.odometry[0] = f64::NAN;
        assert!(!x.finite());
        let mut t = TorqueCommand::default();
        t.reference_after[2] = f64::NAN;
        assert!(!t.finite());
    }

    #[test]
    fn the_newest_step_follows_the_clock_from_the_epoch() {
        assert_eq!(newest_step(500, 1_000, 1_000_000), 1);
        assert_eq!(newest_step(1_000, 1_000, 1_000_000), 1);
        assert_eq!(newest_step(1_000 + 2_500_000, 1_000, 1_000_000), 3);
    }
}
