//! What the robot senses: wheel encoders and the odometry it integrates from them.
//!
//! Each reading quantises the true wheel angle, floor(theta CPR / 2 pi). Beyond the paper, two
//! seeded imperfections, both off by default (and then the arithmetic is exactly the ideal one):
//! - **missed counts**: while a wheel turns, `miss_rate` counts per reading are lost on average
//!   (floor(rate) always, one more with the fractional part's probability, never more than the
//!   edges that passed); a missed edge stays missed, so the count falls behind the wheel;
//! - **noise**: each reading is off by a Gaussian of standard deviation `noise_counts`, rounded to
//!   whole counts; it is not accumulated (the next reading has its own).
//!
//! Speeds, yaw rates and odometry come from the increments of the reported counts, converted with
//! the robot's own model of its wheels ([`OdometryParams`]): a true radius or track that differs
//! from the model's (a worn tyre) shows as odometry drift, as on a real robot.
//!
//! Beyond the paper, an absolute **pose fix** ([`PoseFixParams`], off by default): every so many
//! readings each axle's true pose, with its own seeded Gaussian noise, pulls the odometry a
//! share `gain` of the way toward it (a complementary filter: the encoders between fixes, the
//! fixes over many). It is what removes an error the encoders cannot observe: a tyre's true
//! radius, a half track, a wheel that spun.
//!
//! The random source is ChaCha8 seeded from the plant's seed mixed with a constant, separate from
//! the disturbances' stream, so turning the imperfections on changes no disturbance.

use std::f64::consts::PI;

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::frame::NearAngle;
use crate::geometry::floor_to_i64;
use crate::geometry::wrap_angle;
use crate::params::{EncoderParams, OdometryParams, PoseFixParams};
use crate::readings::{AxleSensors, AxleTruth};

/// Mixed into the plant's seed for the sensors' stream (the 64-bit golden ratio).
const SENSOR_SEED_MIX: u64 = 0x9E37_79B9_7F4A_7C15;

/// The encoders and odometry of every axle.
#[derive(Debug, Clone)]
pub(crate) struct Sensing {
    counts_per_rad: f64,
    metres_per_count: f64,
    half_inv_track: f64,
    noise_counts: f64,
    miss_rate: f64,
    rng: ChaCha8Rng,
    /// Counts each wheel's encoder missed so far, [left, right] per axle (signed).
    missed: Vec<[i64; 2]>,
    /// The true counts at the last reading, [left, right] per axle.
    last_true: Vec<[i64; 2]>,
    /// Sine and cosine bases of each axle's odometry heading.
    headings: Vec<NearAngle>,
    pose_fix: PoseFixParams,
    /// Readings taken so far.
    readings: u64,
}

/// A uniform in [0, 1) from the top 53 bits (the same on every machine).
fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard Gaussian by Box-Muller (one of the pair).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - unit(rng);
    let u2 = unit(rng);
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

impl Sensing {
    pub(crate) fn new(
        encoder: &EncoderParams,
        odometry: &OdometryParams,
        pose_fix: &PoseFixParams,
        n_axles: usize,
        seed: u64,
    ) -> Self {
        let cpr = encoder.counts_per_rev as f64;
        Self {
            counts_per_rad: cpr / (2.0 * PI),
            metres_per_count: 2.0 * PI * odometry.wheel_radius_m / cpr,
            half_inv_track: 0.5 / odometry.half_track_m,
            noise_counts: encoder.noise_counts,
            miss_rate: encoder.miss_rate,
            rng: ChaCha8Rng::seed_from_u64(seed ^ SENSOR_SEED_MIX),
            missed: vec![[0; 2]; n_axles],
            last_true: vec![[0; 2]; n_axles],
            headings: vec![NearAngle::default(); n_axles],
            pose_fix: *pose_fix,
            readings: 0,
        }
    }

    /// Counts lost of `edges` passed this reading.
    fn lost(&mut self, edges: i64) -> i64 {
        let whole = self.miss_rate.floor();
        let extra = unit(&mut self.rng) < self.miss_rate - whole;
        (whole as i64 + i64::from(extra)).min(edges.abs())
    }

    /// The reported count of one wheel whose true count is `truth`.
    fn read(&mut self, axle: usize, wheel: usize, truth: i64) -> i64 {
        if self.miss_rate > 0.0 {
            let edges = truth.wrapping_sub(self.last_true[axle][wheel]);
            if edges != 0 {
                let lost = self.lost(edges);
                self.missed[axle][wheel] += edges.signum() * lost;
            }
            self.last_true[axle][wheel] = truth;
        }
        let mut count = truth.wrapping_sub(self.missed[axle][wheel]);
        if self.noise_counts > 0.0 {
            count =
                count.wrapping_add((self.noise_counts * gaussian(&mut self.rng)).round() as i64);
        }
        count
    }

    /// One reading of every axle after a step of `dt_s`: counts, speeds, odometry, frame load.
    pub(crate) fn update(&mut self, sensors: &mut [AxleSensors], truth: &[AxleTruth], dt_s: f64) {
        let per_count = self.metres_per_count;
        let inv_dt = 1.0 / dt_s;
        let counts_per_rad = self.counts_per_rad;
        let quantise = |angle_rad: f64| floor_to_i64(angle_rad * counts_per_rad);
        for (i, (s, t)) in sensors.iter_mut().zip(truth).enumerate() {
            let counts = [
                self.read(i, 0, quantise(t.wheel_angle_rad[0])),
                self.read(i, 1, quantise(t.wheel_angle_rad[1])),
            ];
            let ds_left_m = counts[0].wrapping_sub(s.counts[0]) as f64 * per_count;
            let ds_right_m = counts[1].wrapping_sub(s.counts[1]) as f64 * per_count;
            let ds_m = 0.5 * (ds_right_m + ds_left_m);
            let dphi_rad = (ds_right_m - ds_left_m) * self.half_inv_track;
            s.speed_mps = ds_m * inv_dt;
            s.yaw_rate_radps = dphi_rad * inv_dt;
            let (sin_mid, cos_mid) =
                self.headings[i].sin_cos(s.odometry.heading_rad + 0.5 * dphi_rad);
            s.odometry.x_m += ds_m * cos_mid;
            s.odometry.y_m += ds_m * sin_mid;
            s.odometry.heading_rad += dphi_rad;
            s.counts = counts;
            s.frame_load = frame_load(&t.frame_force);
        }
        self.readings += 1;
        let fix = self.pose_fix;
        if fix.every_steps > 0 && self.readings.is_multiple_of(fix.every_steps) {
            for (s, t) in sensors.iter_mut().zip(truth) {
                let x = t.pose.x_m + fix.noise_m * gaussian(&mut self.rng);
                let y = t.pose.y_m + fix.noise_m * gaussian(&mut self.rng);
                let h = t.pose.heading_rad + fix.noise_rad * gaussian(&mut self.rng);
                let o = &mut s.odometry;
                o.x_m += fix.gain * (x - o.x_m);
                o.y_m += fix.gain * (y - o.y_m);
                o.heading_rad += fix.gain * wrap_angle(h - o.heading_rad);
            }
        }
    }
}

/// The strain-gauge reading of a frame force [F_x, F_y, M].
#[inline]
pub(crate) fn frame_load(force: &[f64; 3]) -> f64 {
    (force[0] * force[0] + force[1] * force[1] + force[2] * force[2]).sqrt()
}
