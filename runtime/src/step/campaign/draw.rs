//! What one run of a campaign is: its values, drawn from `[campaign]` by a generator of its own,
//! written as `--set KEY=VALUE` overrides of the base config, so that
//! `cfmmr simulate CONFIG --set ...` re-runs it alone and gives its result bit for bit.
//!
//! **The generator of run i.** ChaCha8 (`rand_chacha`) seeded with `seed_from_u64(s_i)`, where
//! s_i = SplitMix64(campaign.seed XOR i * 0x9E37_79B9_7F4A_7C15) (the golden-ratio increment of
//! SplitMix64, wrapping): the runs' streams are independent of one another, of the order they run
//! in and of the shard they fall in. A uniform on [0, 1) takes the top 53 bits of `next_u64`, as
//! the plant's disturbances do, so a run draws the same numbers on every machine.
//!
//! **The draws, in this order:** `mass_scale`, `inertia_scale`, `wheel_radius_scale`,
//! `half_track_scale`, `disturbance_scale`, `start_distance_m`, `start_bearing_rad`,
//! `start_heading_rad`, each lo + (hi - lo) u; then the case, `cases[floor(len * w / 2^64)]` for a
//! `next_u64` w; then the disturbance seed, the top 63 bits of a `next_u64` (TOML integers are
//! signed 64-bit); then, drawn whether or not their range is given (so a range set or left out
//! moves no other draw), the train length `n_axles[floor(len * w / 2^64)]` for a `next_u64` w,
//! `encoder_noise_counts`, `encoder_miss_rate`, `friction_coefficient`, and `tyre_scale` twice
//! (left, then right), each lo + (hi - lo) u.
//!
//! **The overrides.** The scales apply to what the plant is (the truth), the controllers keep
//! the nominal values: `robot.mass_kg`, `robot.inertia_kgm2`, `robot.wheel_radius_m` and
//! `robot.half_track_m` are the base value times the scale, `disturbance.force_max_n` and
//! `disturbance.torque_max_nm` the base bound times `disturbance_scale`, and [`model_overrides`]
//! holds what the controllers believe. `scenario.start` is the target's position plus the distance
//! at the bearing, the bearing measured from the target's heading (in the target's frame, as
//! `cfmmr scan` does); the start heading is the drawn one, in the world frame. `scenario.case`,
//! `scenario.seed` and `scenario.duration_s` (= `campaign.duration_s`) complete the run. A range
//! given among the later draws adds its override: `robot.n_axles`, `sensors.encoder_noise_counts`,
//! `sensors.encoder_miss_rate`, `slip.friction_coefficient`, `robot.wheel_radius_scale=[l, r]`;
//! one left out adds none (the base config's value holds, and reproduce lines stay as they
//! were). Floats are printed with `{:?}`, Rust's shortest representation that reads back to the
//! same bits.

use crate::config::Config;
use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The golden-ratio increment of SplitMix64.
const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function of `x` (Steele, Lea and Flood, OOPSLA 2014).
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(GOLDEN_GAMMA);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of run `run`'s generator in a campaign of seed `seed`.
pub fn run_seed(seed: u64, run: u32) -> u64 {
    splitmix64(seed ^ u64::from(run).wrapping_mul(GOLDEN_GAMMA))
}

/// A uniform number on [0, 1) from the top 53 bits of `next_u64`.
fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform number on [lo, hi) (exactly lo when lo = hi).
fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    lo + (hi - lo) * unit(rng)
}

/// The values one run drew.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunDraw {
    /// Scale on every axle's mass.
    pub mass_scale: f64,
    /// Scale on every axle's yaw inertia.
    pub inertia_scale: f64,
    /// Scale on the wheel radius.
    pub wheel_radius_scale: f64,
    /// Scale on the half track.
    pub half_track_scale: f64,
    /// Scale on both disturbance bounds.
    pub disturbance_scale: f64,
    /// Start distance of O from the target (m).
    pub start_distance_m: f64,
    /// Start bearing seen from the target, from its heading (rad).
    pub start_bearing_rad: f64,
    /// Start heading of O in the world (rad).
    pub start_heading_rad: f64,
    /// Interaction case, 1 to 3.
    pub case: u8,
    /// Seed of the run's disturbances (below 2^63).
    pub disturbance_seed: u64,
    /// The train's length (`campaign.n_axles`).
    pub n_axles: Option<usize>,
    /// Encoder noise (counts).
    pub encoder_noise_counts: Option<f64>,
    /// Counts lost per reading.
    pub encoder_miss_rate: Option<f64>,
    /// The traction limit mu.
    pub friction_coefficient: Option<f64>,
    /// Each wheel's radius scale [left, right].
    pub tyre_scale: Option<[f64; 2]>,
}

/// `lo + (hi - lo) u` of a range given, `u` drawn either way.
fn maybe(rng: &mut ChaCha8Rng, range: Option<[f64; 2]>) -> Option<f64> {
    let u = unit(rng);
    range.map(|[lo, hi]| lo + (hi - lo) * u)
}

/// An index below `len` from one `next_u64` (`len` > 0).
fn pick(rng: &mut ChaCha8Rng, len: usize) -> usize {
    ((u128::from(rng.next_u64()) * len as u128) >> 64) as usize
}

impl RunDraw {
    /// The draws of run `run` of the campaign of `config.campaign`, in the module doc's order.
    pub fn new(config: &Config, run: u32) -> Self {
        let c = &config.campaign;
        let mut rng = ChaCha8Rng::seed_from_u64(run_seed(c.seed, run));
        let mass_scale = uniform(&mut rng, c.mass_scale);
        let inertia_scale = uniform(&mut rng, c.inertia_scale);
        let wheel_radius_scale = uniform(&mut rng, c.wheel_radius_scale);
        let half_track_scale = uniform(&mut rng, c.half_track_scale);
        let disturbance_scale = uniform(&mut rng, c.disturbance_scale);
        let start_distance_m = uniform(&mut rng, c.start_distance_m);
        let start_bearing_rad = uniform(&mut rng, c.start_bearing_rad);
        let start_heading_rad = uniform(&mut rng, c.start_heading_rad);
        // Invariant: `cases` is not empty (validated), so the index is below its length.
        let case = c
            .cases
            .get(pick(&mut rng, c.cases.len()))
            .copied()
            .unwrap_or(1);
        let disturbance_seed = rng.next_u64() >> 1;
        let lengths = c.n_axles.as_deref().unwrap_or(&[]);
        let n = pick(&mut rng, lengths.len().max(1));
        let n_axles = lengths.get(n).copied();
        let encoder_noise_counts = maybe(&mut rng, c.encoder_noise_counts);
        let encoder_miss_rate = maybe(&mut rng, c.encoder_miss_rate);
        let friction_coefficient = maybe(&mut rng, c.friction_coefficient);
        let left = maybe(&mut rng, c.tyre_scale);
        let right = maybe(&mut rng, c.tyre_scale);
        Self {
            mass_scale,
            inertia_scale,
            wheel_radius_scale,
            half_track_scale,
            disturbance_scale,
            start_distance_m,
            start_bearing_rad,
            start_heading_rad,
            case,
            disturbance_seed,
            n_axles,
            encoder_noise_counts,
            encoder_miss_rate,
            friction_coefficient,
            tyre_scale: left.zip(right).map(|(l, r)| [l, r]),
        }
    }

    /// The start pose of O [x_m, y_m, heading_rad]: the target's position plus the distance at
    /// the bearing (from the target's heading), and the drawn heading.
    pub fn start(&self, config: &Config) -> [f64; 3] {
        let [tx, ty, th] = config.scenario.target;
        let (s, c) = (th + self.start_bearing_rad).sin_cos();
        [
            tx + self.start_distance_m * c,
            ty + self.start_distance_m * s,
            self.start_heading_rad,
        ]
    }

    /// The run as `KEY=VALUE` overrides of `base` (the module doc says what each is).
    pub fn overrides(&self, base: &Config) -> Vec<String> {
        let r = &base.robot;
        let d = &base.disturbance;
        let [x, y, h] = self.start(base);
        let mut sets = vec![
            format!("robot.mass_kg={:?}", r.mass_kg * self.mass_scale),
            format!(
                "robot.inertia_kgm2={:?}",
                r.inertia_kgm2 * self.inertia_scale
            ),
            format!(
                "robot.wheel_radius_m={:?}",
                r.wheel_radius_m * self.wheel_radius_scale
            ),
            format!(
                "robot.half_track_m={:?}",
                r.half_track_m * self.half_track_scale
            ),
        ];
        sets.extend(model_overrides(base));
        sets.extend([
            format!(
                "disturbance.force_max_n={:?}",
                d.force_max_n * self.disturbance_scale
            ),
            format!(
                "disturbance.torque_max_nm={:?}",
                d.torque_max_nm * self.disturbance_scale
            ),
            format!("scenario.start=[{x:?}, {y:?}, {h:?}]"),
            format!("scenario.case={}", self.case),
            format!("scenario.seed={}", self.disturbance_seed),
            format!("scenario.duration_s={:?}", base.campaign.duration_s),
        ]);
        if let Some(n) = self.n_axles {
            sets.push(format!("robot.n_axles={n}"));
        }
        for (key, value) in [
            ("sensors.encoder_noise_counts", self.encoder_noise_counts),
            ("sensors.encoder_miss_rate", self.encoder_miss_rate),
            ("slip.friction_coefficient", self.friction_coefficient),
        ] {
            if let Some(v) = value {
                sets.push(format!("{key}={v:?}"));
            }
        }
        if let Some([l, r]) = self.tyre_scale {
            sets.push(format!("robot.wheel_radius_scale=[{l:?}, {r:?}]"));
        }
        sets
    }
}

/// What the controllers and odometry believe the robot is, as overrides: the one place where a
/// campaign's mismatch between truth and model is joined to the config.
///
/// `model.mass_kg`, `model.inertia_kgm2`, `model.wheel_radius_m` and `model.half_track_m` at
/// `base`'s believed values (`Config::axle_model`: its `model.<key>` where it sets one, else its
/// `robot.<key>`), printed with `{:?}`: every run keeps the nominal model while its plant is
/// scaled. Without them a `[model]` key left out would follow the scaled `robot.<key>`, and
/// there would be no mismatch.
pub fn model_overrides(base: &Config) -> Vec<String> {
    let m = base.axle_model();
    let mut sets = vec![
        format!("model.mass_kg={:?}", m.mass_kg),
        format!("model.inertia_kgm2={:?}", m.inertia_kgm2),
        format!("model.wheel_radius_m={:?}", m.wheel_radius_m),
        format!("model.half_track_m={:?}", m.half_track_m),
    ];
    // The traction the controllers believe, where the campaign draws the true one.
    if base.campaign.friction_coefficient.is_some() {
        let mu = base.believed_friction_coefficient();
        sets.push(format!("model.friction_coefficient={mu:?}"));
    }
    sets
}
