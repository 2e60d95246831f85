//! Bounded disturbances tau_d of (16): a seeded, filtered, clamped random process per axle.
//!
//! Each axle has a forward force and a yaw moment disturbance. Each follows
//! x_{k+1} = clamp(a x_k + sqrt(1 - a^2) * bound * w_k, -bound, bound) with w_k uniform on [-1, 1) and
//! a = exp(-dt / tau): an Ornstein-Uhlenbeck-like first-order filter whose input gain keeps the stationary
//! spread that of the uniform noise (standard deviation bound / sqrt(3)) whatever the time constant, and
//! the clamp makes the bound hard, as the robust controller's analysis assumes. The process is sampled
//! once per plant step. The random source is ChaCha8 seeded from a u64, and uniforms are built from the
//! top 53 bits of `next_u64`, so a seed gives the same sequence on every machine. A zero bound draws no
//! numbers and yields exactly zero.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::params::DisturbanceParams;

/// Per-axle disturbance generator; owns its RNG and filter states.
#[derive(Debug, Clone)]
pub(crate) struct Disturbances {
    rng: ChaCha8Rng,
    decay: f64,
    gain: f64,
    force_max_n: f64,
    torque_max_nm: f64,
    /// Current [force N, moment N m] per axle.
    values: Vec<[f64; 2]>,
}

/// A uniform number on [-1, 1) from 53 random bits.
#[inline]
fn uniform_symmetric(rng: &mut ChaCha8Rng) -> f64 {
    let unit = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    2.0 * unit - 1.0
}

impl Disturbances {
    /// Builds the generator with all disturbances at zero.
    pub(crate) fn new(params: &DisturbanceParams, n_axles: usize, dt_s: f64, seed: u64) -> Self {
        let decay = if params.time_constant_s > 0.0 {
            (-dt_s / params.time_constant_s).exp()
        } else {
            0.0
        };
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            decay,
            gain: (1.0 - decay * decay).sqrt(),
            force_max_n: params.force_max_n,
            torque_max_nm: params.torque_max_nm,
            values: vec![[0.0; 2]; n_axles],
        }
    }

    /// Advances every axle's process by one plant step; draws in axle order, force before moment.
    #[inline]
    pub(crate) fn advance(&mut self) {
        let (decay, gain) = (self.decay, self.gain);
        let bounds = [self.force_max_n, self.torque_max_nm];
        for value in self.values.iter_mut() {
            for (x, &bound) in value.iter_mut().zip(bounds.iter()) {
                if bound > 0.0 {
                    let w = uniform_symmetric(&mut self.rng);
                    *x = (decay * *x + gain * bound * w).clamp(-bound, bound);
                }
            }
        }
    }

    /// Current [force N, moment N m] per axle.
    #[inline]
    pub(crate) fn values(&self) -> &[[f64; 2]] {
        &self.values
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> DisturbanceParams {
        DisturbanceParams {
            force_max_n: 0.2,
            torque_max_nm: 0.01,
            time_constant_s: 0.05,
        }
    }

    #[test]
    fn stays_inside_the_bounds_and_moves() {
        let mut d = Disturbances::new(&params(), 3, 0.001, 7);
        let mut peak = [0.0f64; 2];
        for _ in 0..20_000 {
            d.advance();
            for v in d.values() {
                assert!(v[0].abs() <= 0.2 && v[1].abs() <= 0.01);
                peak[0] = peak[0].max(v[0].abs());
                peak[1] = peak[1].max(v[1].abs());
            }
        }
        // The stationary spread is bound / sqrt(3), so the peaks come close to the bounds.
        assert!(peak[0] > 0.1 && peak[1] > 0.005, "{peak:?}");
    }

    #[test]
    fn zero_bounds_give_exact_zero() {
        let p = DisturbanceParams {
            force_max_n: 0.0,
            torque_max_nm: 0.0,
            time_constant_s: 0.0,
        };
        let mut d = Disturbances::new(&p, 2, 0.001, 1);
        for _ in 0..100 {
            d.advance();
        }
        assert!(
            d.values()
                .iter()
                .all(|v| v[0].to_bits() == 0 && v[1].to_bits() == 0)
        );
    }

    #[test]
    fn same_seed_same_sequence() {
        let mut a = Disturbances::new(&params(), 2, 0.001, 42);
        let mut b = Disturbances::new(&params(), 2, 0.001, 42);
        for _ in 0..1000 {
            a.advance();
            b.advance();
        }
        assert_eq!(a.values(), b.values());
    }
}
