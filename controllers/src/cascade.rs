//! The cascade connection of Sect. V.A: from the centre's v and kappa to each axle's reference
//! velocities, (35)-(36), written for an n-axle serial train.
//!
//! The kinematic layer uses it for two axles only, where it is the paper's exactly. For n >= 3
//! the one-arc shape below asks the inner axles to move sideways whenever psi changes (about
//! -(L / 4) (b^2 - a_i^2) psi_dot, which no unicycle reference can do; the term vanishes for
//! n = 2): trains take their references from `crate::train` (follow-the-leader) instead. The
//! n-axle form stays for the tests that show why.
//!
//! Pure bending of a uniform train: every frame module bends by the same relative steering angle
//! psi (psi_1 = -psi_2 = psi for two axles), all axles lie on one arc of radius L / (2 psi) whose
//! centre is the instantaneous centre, and O is the midpoint of the chord C_1 C_n. With
//! b = n - 1 and a_i = n + 1 - 2 i (i = 1 front .. n rear; a = +-1, b = 1 for two axles):
//! - (35) becomes kappa = 2 psi / (L cos(b psi)), solved in the division-free form
//!   2 psi - kappa L cos(b psi) = 0;
//! - axle i's heading is phi + a_i psi and (36) becomes
//!   v_i = v / cos(b psi) + L psi psi_dot a_i (a_i^2 - 3 b^2) / 12, omega_i = phi_dot + a_i psi_dot.
//!   For n = 2 this is (36) exactly: the foreshortening term is (-1)^i L psi psi_dot / 6.
//!   It is the leading order of the exact foreshortening rate of the arc's chord (derived in
//!   ARCHITECTURE.md); the paper's form is kept so two axles reproduce the paper.
//!
//! psi_dot is a filtered derivative (first order, `psi_filter_s`): a raw finite difference of psi
//! jumps whenever the curvature command does and saturates the axle torques (the robust law's
//! xi contains v_r_dot). The filter starts at the first psi, so the first step has no 1/dt spike.

use crate::geometry::{NearAngle, Pose};
use crate::kinematic::KinematicCommand;

/// The tolerance to which (35) is solved: |2 psi - kappa L cos(b psi)| <= this.
pub const PSI_TOLERANCE_RAD: f64 = 1e-12;

/// Solves the generalised (35), 2 psi - kappa L cos(b psi) = 0 with b = n_axles - 1, for psi.
///
/// The root is unique in |b psi| < pi/2 and odd in kappa. Newton's method from the small-angle
/// guess kappa L / 2, safeguarded by bisection on the bracket [0, pi / (2 b)); it converges to
/// [`PSI_TOLERANCE_RAD`] in a handful of iterations and never allocates.
pub fn solve_psi(kappa_per_m: f64, frame_length_m: f64, n_axles: usize) -> f64 {
    solve_psi_near(kappa_per_m, frame_length_m, n_axles, None)
}

/// [`solve_psi`] started from `guess` (the previous step's |psi|), which saves iterations when
/// the curvature changes little from step to step.
pub fn solve_psi_near(
    kappa_per_m: f64,
    frame_length_m: f64,
    n_axles: usize,
    guess: Option<f64>,
) -> f64 {
    solve(kappa_per_m, frame_length_m, n_axles, guess, f64::sin_cos).0
}

/// [`solve_psi_near`] with the sine and cosine from `sin_cos`, and cos(b psi) when the last
/// iteration evaluated it at the root it returns (the cascade needs it for (36)).
fn solve(
    kappa_per_m: f64,
    frame_length_m: f64,
    n_axles: usize,
    guess: Option<f64>,
    mut sin_cos: impl FnMut(f64) -> (f64, f64),
) -> (f64, Option<f64>) {
    let b = (n_axles.max(2) - 1) as f64;
    let k = kappa_per_m.abs() * frame_length_m;
    if !(k.is_finite()) || k == 0.0 {
        return (0.0, None);
    }
    let (mut lo, mut hi) = (0.0, std::f64::consts::FRAC_PI_2 / b);
    let mut psi = match guess {
        Some(g) if g.is_finite() && g > lo && g < hi => g,
        _ => (0.5 * k).min(0.5 * hi),
    };
    let mut cos_at_psi = None;
    for _ in 0..100 {
        let (s, c) = sin_cos(b * psi);
        let gp = 2.0 * psi - k * c;
        if gp.abs() <= 0.25 * PSI_TOLERANCE_RAD {
            cos_at_psi = Some(c);
            break;
        }
        if gp > 0.0 {
            hi = psi;
        } else {
            lo = psi;
        }
        let dg = 2.0 + k * b * s;
        let mut next = psi - gp / dg;
        if !(next >= lo && next <= hi) {
            next = 0.5 * (lo + hi);
        }
        let step = (next - psi).abs();
        psi = next;
        if step <= 1e-3 * PSI_TOLERANCE_RAD {
            break;
        }
    }
    (psi.copysign(kappa_per_m), cos_at_psi)
}

/// The reference velocities of one axle, the input of (18).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxleReference {
    /// Forward speed v_r,i of the axle midpoint C_i (m/s).
    pub v_mps: f64,
    /// Yaw rate omega_r,i (rad/s).
    pub omega_radps: f64,
}

/// Beyond the paper: how fast two axles' bend may change (`kinematic.bend_rate_per_m`).
///
/// The paper's cascade takes psi from (35) at every step, so psi jumps whenever the law's
/// curvature does, and (36) turns the jump into psi_dot, whatever O's speed: the axles pivot.
/// As v -> 0 that is at its worst: the law's curvature is phi_dot / v of two vanishing numbers,
/// it swings between -kappa_max and +kappa_max with the noise, psi swings by +-0.468 rad and
/// the references ask yaw rates of 18 rad/s and speeds of -0.5 m/s (reverse) of axles standing
/// still, which fold the frame.
///
/// A frame's bend changes as its axles roll. Under this limit the bend psi is a state of its
/// own: it moves toward (35)'s as the psi_dot filter would move it, at most `rate_per_m`
/// radians per metre O travels (so at rest it holds), and never so fast that (36)'s
/// foreshortening term reverses an axle. Where the fastest axle would pass v_max, O slows
/// instead (the bend's rate with it); holding the bend back for v_max, the other way, left
/// the references of a fast manoeuvre out of the frame's shape, and the stiff frame's force
/// saturated 6.5 % of the campaign's axle steps (0.27 % so). The axles' curvature may still
/// exceed kappa_max while the bend changes (the summary counts it): holding it would slow the
/// bend to a fraction of a radian per metre near kappa_max, which (13)'s final approach and
/// the supervisor's paths, built for a unicycle, do not survive (docs/results.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BendLimit {
    /// v_max of every axle (m/s).
    pub v_max_mps: f64,
    /// The most psi may change per metre O travels (rad/m), > 0.
    pub rate_per_m: f64,
}

/// The cascade state: the filtered psi_dot of (36).
#[derive(Debug, Clone)]
pub struct Cascade {
    frame_length_m: f64,
    n_axles: usize,
    filter_s: f64,
    bend_limit: Option<BendLimit>,
    psi_prev: Option<f64>,
    psi_dot: f64,
    psi: f64,
    /// cos(b psi) of the last step.
    cos_b_psi: f64,
    /// The solve's sines and cosines of b |psi|, near the last step's.
    near_b_psi: NearAngle,
    kappa_prev: f64,
    /// (35)'s psi for `kappa_prev` and cos(b psi) there (the bend itself under a
    /// [`BendLimit`] is `psi`).
    solved: (f64, f64),
}

impl Cascade {
    /// A cascade for `n_axles` axles joined by frames of length `frame_length_m`, with a psi_dot
    /// filter of time constant `psi_filter_s` (0 = raw finite difference).
    pub fn new(frame_length_m: f64, n_axles: usize, psi_filter_s: f64) -> Self {
        Self {
            frame_length_m,
            n_axles,
            filter_s: psi_filter_s,
            bend_limit: None,
            psi_prev: None,
            psi_dot: 0.0,
            psi: 0.0,
            cos_b_psi: 1.0,
            near_b_psi: NearAngle::default(),
            kappa_prev: 0.0,
            solved: (0.0, 1.0),
        }
    }

    /// The same cascade with its bend held to `limit` ([`BendLimit`]).
    pub fn with_bend_limit(mut self, limit: BendLimit) -> Self {
        self.bend_limit = Some(limit);
        self
    }

    /// The relative steering angle psi of the last step (rad).
    pub fn psi_rad(&self) -> f64 {
        self.psi
    }

    /// The filtered psi_dot of the last step (rad/s).
    pub fn psi_dot_radps(&self) -> f64 {
        self.psi_dot
    }

    /// One step: solves (35) for the command and writes each axle's reference (36) into `out`
    /// (front first; `out.len()` is the number of axles). `dt_s` is the kinematic period.
    /// Returns the command O is given: `cmd` itself, or under a [`BendLimit`] the command the
    /// bend allows.
    pub fn step(
        &mut self,
        cmd: &KinematicCommand,
        dt_s: f64,
        out: &mut [AxleReference],
    ) -> KinematicCommand {
        // The same curvature gives the same psi: skip the solve (bit-identical either way).
        let n = out.len();
        let b = (n.max(2) - 1) as f64;
        let (psi, cos_b_psi) = if cmd.kappa_per_m.to_bits() == self.kappa_prev.to_bits() {
            self.solved
        } else {
            // psi moves little from step to step: sines and cosines near the last ones.
            let near = &mut self.near_b_psi;
            let (psi, cos) = solve(
                cmd.kappa_per_m,
                self.frame_length_m,
                self.n_axles,
                Some(self.solved.0.abs()),
                |x| near.sin_cos(x),
            );
            // cos is even, so the root's sign does not change it.
            let cos = match cos {
                Some(c) if n.max(2) == self.n_axles.max(2) => c,
                _ => near.sin_cos((b * psi).abs()).1,
            };
            (psi, cos)
        };
        self.kappa_prev = cmd.kappa_per_m;
        self.solved = (psi, cos_b_psi);
        if let Some(limit) = self.bend_limit {
            return self.step_limited(cmd, psi, dt_s, limit, out);
        }
        let prev = *self.psi_prev.get_or_insert(psi);
        let raw = (psi - prev) / dt_s;
        self.psi_dot = if self.filter_s > 0.0 {
            // Backward-Euler first-order low-pass of the finite difference: stable for any dt.
            let a = dt_s / (self.filter_s + dt_s);
            flush_subnormal(self.psi_dot + a * (raw - self.psi_dot))
        } else {
            raw
        };
        self.psi_prev = Some(psi);
        self.psi = psi;
        self.cos_b_psi = cos_b_psi;
        let v_centre = cmd.v_mps / cos_b_psi;
        for (i, r) in out.iter_mut().enumerate() {
            let a = axle_offset(i, n);
            // (36), generalised; for n = 2 the second term is (-1)^i L psi psi_dot / 6.
            r.v_mps = v_centre
                + self.frame_length_m * psi * self.psi_dot * a * (a * a - 3.0 * b * b) / 12.0;
            r.omega_radps = cmd.phi_dot_radps + a * self.psi_dot;
        }
        *cmd
    }
}

impl Cascade {
    /// [`Self::step`] under a [`BendLimit`] ([`BendLimit`] says how), with (35)'s psi
    /// `psi_35`; returns the command O is given.
    fn step_limited(
        &mut self,
        cmd: &KinematicCommand,
        psi_35: f64,
        dt_s: f64,
        limit: BendLimit,
        out: &mut [AxleReference],
    ) -> KinematicCommand {
        let n = out.len();
        let b = (n.max(2) - 1) as f64;
        let l = self.frame_length_m;
        // The first step starts the bend at (35)'s, as the reference shape does.
        let psi = *self.psi_prev.get_or_insert(psi_35);
        let cos_b_psi = (b * psi).cos();
        let wanted = (psi_35 - psi) / (self.filter_s + dt_s);
        let g_of = |i: usize| {
            let a = axle_offset(i, n);
            l * psi * a * (a * a - 3.0 * b * b) / 12.0
        };
        // psi_dot within the rate of O's travel, and so that (36)'s foreshortening term never
        // reverses an axle (0 <= v_i = v_centre + g psi_dot).
        let rate_at = |v: f64| {
            let v_centre = v / cos_b_psi;
            let (mut lo, mut hi) = (-limit.rate_per_m * v, limit.rate_per_m * v);
            for i in 0..n {
                let g = g_of(i);
                if g > 0.0 {
                    lo = lo.max(-v_centre / g);
                } else if g < 0.0 {
                    hi = hi.min(-v_centre / g);
                }
            }
            // Invariant: lo <= 0 <= hi (each bound holds at psi_dot = 0).
            wanted.clamp(lo.min(0.0), hi.max(0.0))
        };
        let psi_dot = rate_at(cmd.v_mps);
        // O slows where the fastest axle would pass v_max; the bend's rate then follows it
        // (no faster, the same sign, so no axle is faster than before).
        let fastest = (0..n).fold(0.0f64, |m, i| m.max(g_of(i) * psi_dot));
        let v = cmd
            .v_mps
            .min(((limit.v_max_mps - fastest) * cos_b_psi).max(0.0));
        let psi_dot = flush_subnormal(if v < cmd.v_mps {
            rate_at(v).clamp(psi_dot.min(0.0), psi_dot.max(0.0))
        } else {
            psi_dot
        });
        let v_centre = v / cos_b_psi;
        self.psi_dot = psi_dot;
        self.psi = psi;
        self.cos_b_psi = cos_b_psi;
        self.psi_prev = Some(psi + psi_dot * dt_s);
        let given = KinematicCommand {
            v_mps: v,
            kappa_per_m: cmd.kappa_per_m,
            phi_dot_radps: cmd.kappa_per_m * v,
        };
        for (i, r) in out.iter_mut().enumerate() {
            let a = axle_offset(i, n);
            r.v_mps = v_centre + l * psi * psi_dot * a * (a * a - 3.0 * b * b) / 12.0;
            r.omega_radps = given.phi_dot_radps + a * psi_dot;
        }
        given
    }
}

/// `x`, or 0 where it is subnormal (below 2.2e-308).
///
/// A low-pass filter of a derivative that has gone to zero decays geometrically and, after about
/// a minute at rest, into subnormal numbers, on which every multiplication costs about a hundred
/// cycles: a long simulation at rest ran at two thirds of its speed. Flushed, nothing else
/// changes: the value was already 0 to any product that matters.
#[inline]
pub(crate) fn flush_subnormal(x: f64) -> f64 {
    if x.abs() < f64::MIN_POSITIVE { 0.0 } else { x }
}

/// a_i = n + 1 - 2 i for the 1-based axle i: the axle's heading offset is a_i psi.
pub fn axle_offset(index: usize, n_axles: usize) -> f64 {
    (n_axles as f64 + 1.0) - 2.0 * (index as f64 + 1.0)
}

/// The poses of the axles of a train in pure bending by `psi_rad` around the centre pose `centre`
/// (front first): the reference shape (18) starts from at t = 0.
pub fn bent_shape(centre: Pose, psi_rad: f64, frame_length_m: f64, out: &mut [Pose]) {
    let n = out.len();
    let b = (n.max(2) - 1) as f64;
    let (s, c) = centre.heading_rad.sin_cos();
    for (i, p) in out.iter_mut().enumerate() {
        let a = axle_offset(i, n);
        // In O's frame: x = R sin(a psi), y = R (cos(b psi) - cos(a psi)) with R = L / (2 psi);
        // written with sinc-like limits so psi -> 0 gives the straight train x = a L / 2, y = 0.
        let (x, y) = if psi_rad.abs() < 1e-8 {
            (0.5 * a * frame_length_m, 0.0)
        } else {
            let r = frame_length_m / (2.0 * psi_rad);
            (
                r * (a * psi_rad).sin(),
                r * ((b * psi_rad).cos() - (a * psi_rad).cos()),
            )
        };
        *p = Pose {
            x_m: centre.x_m + c * x - s * y,
            y_m: centre.y_m + s * x + c * y,
            heading_rad: crate::geometry::wrap_angle(centre.heading_rad + a * psi_rad),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::centre_pose;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn psi_solves_35_to_1e_12(kappa in -3.0f64..3.0, l in 0.1f64..1.0, n in 2usize..9) {
            let psi = solve_psi(kappa, l, n);
            let b = (n - 1) as f64;
            prop_assert!((2.0 * psi - kappa * l * (b * psi).cos()).abs() <= 1e-12);
            prop_assert!((b * psi).abs() < std::f64::consts::FRAC_PI_2);
            if n == 2 && kappa != 0.0 {
                // The paper's form (35): kappa = 2 psi / (L cos psi).
                prop_assert!((2.0 * psi / (l * psi.cos()) - kappa).abs() <= 1e-9 * kappa.abs().max(1.0));
            }
        }

        #[test]
        fn a_warm_start_solves_35_too(kappa in -3.0f64..3.0, guess in -1.0f64..2.0, n in 2usize..9) {
            let psi = solve_psi_near(kappa, 0.35, n, Some(guess));
            let b = (n - 1) as f64;
            prop_assert!((2.0 * psi - kappa * 0.35 * (b * psi).cos()).abs() <= 1e-12);
        }

        #[test]
        fn bent_shape_is_centred_and_curves_at_kappa(kappa in -3.0f64..3.0, n in 2usize..7) {
            let l = 0.35;
            let psi = solve_psi(kappa, l, n);
            let centre = Pose::new(0.3, -0.2, 0.7);
            let mut poses = [Pose::default(); 6];
            let poses = &mut poses[..n];
            bent_shape(centre, psi, l, poses);
            let c = centre_pose(poses[0], poses[n - 1]);
            prop_assert!(c.distance_m(centre) < 1e-12 && (c.heading_rad - centre.heading_rad).abs() < 1e-12);
            for w in poses.windows(2) {
                // Neighbours sit on the chord of an arc of length L bent by 2 psi.
                let chord = if psi == 0.0 { l } else { l * psi.sin() / psi };
                prop_assert!((w[0].distance_m(w[1]) - chord).abs() < 1e-12);
            }
        }
    }

    proptest! {
        /// Under a bend limit no axle's reference reverses or passes v_max, and psi changes by
        /// at most the rate per metre O travels (so at rest it holds, whatever the curvature).
        #[test]
        fn a_limited_bend_never_reverses_an_axle(
            steps in proptest::collection::vec((0.0f64..0.5, -3.0f64..3.0), 1..300),
        ) {
            let limit = BendLimit { v_max_mps: 0.5, rate_per_m: 30.0 };
            let mut c = Cascade::new(0.35, 2, 0.05).with_bend_limit(limit);
            let mut out = [AxleReference::default(); 2];
            let dt = 0.001;
            let mut psi = None;
            for (i, &(v, kappa)) in steps.iter().enumerate() {
                // Every third step at rest.
                let v = if i % 3 == 0 { 0.0 } else { v };
                let cmd = KinematicCommand { v_mps: v, kappa_per_m: kappa, phi_dot_radps: kappa * v };
                let given = c.step(&cmd, dt, &mut out);
                prop_assert!(given.v_mps <= v && given.kappa_per_m == kappa);
                for r in out {
                    prop_assert!(r.v_mps >= -1e-15 && r.v_mps <= 0.5 + 1e-15, "{r:?} at {cmd:?}");
                }
                prop_assert!(c.psi_dot_radps().abs() <= 30.0 * given.v_mps * (1.0 + 1e-12));
                if let Some(before) = psi.replace(c.psi_rad()) && v == 0.0 {
                    // The bend of this step is the last one's advanced by its rate.
                    prop_assert!((c.psi_rad() - before).abs() <= 30.0 * 0.5 * dt * (1.0 + 1e-12));
                }
                if v == 0.0 {
                    prop_assert_eq!(c.psi_dot_radps(), 0.0);
                    for r in out {
                        prop_assert_eq!(r.v_mps, 0.0);
                        prop_assert_eq!(r.omega_radps, 0.0);
                    }
                }
            }
        }
    }

    /// At rest the paper's cascade pivots the axles when the curvature flips (psi jumps by
    /// 0.94 rad and (36) asks for it at once); a bend limit holds the bend and the axles.
    #[test]
    fn a_curvature_flip_at_rest_pivots_the_paper_cascade_only() {
        let at_rest = |kappa: f64| KinematicCommand {
            v_mps: 0.0,
            kappa_per_m: kappa,
            phi_dot_radps: 0.0,
        };
        let limit = BendLimit {
            v_max_mps: 0.5,
            rate_per_m: 30.0,
        };
        for limited in [false, true] {
            let c = Cascade::new(0.35, 2, 0.05);
            let mut c = if limited { c.with_bend_limit(limit) } else { c };
            let mut out = [AxleReference::default(); 2];
            c.step(&at_rest(3.0), 0.001, &mut out);
            let mut worst = 0.0f64;
            for k in 0..50 {
                c.step(
                    &at_rest(if k % 10 < 5 { -3.0 } else { 3.0 }),
                    0.001,
                    &mut out,
                );
                worst = out
                    .iter()
                    .fold(worst, |w, r| w.max(r.omega_radps.abs()).max(-r.v_mps));
            }
            if limited {
                assert_eq!(worst, 0.0);
            } else {
                assert!(worst > 1.0, "the paper's cascade pivots: {worst}");
            }
        }
    }

    #[test]
    fn two_axle_references_follow_36() {
        let mut c = Cascade::new(0.35, 2, 0.0);
        let mut out = [AxleReference::default(); 2];
        let dt = 0.001;
        c.step(
            &KinematicCommand {
                v_mps: 0.3,
                kappa_per_m: 1.0,
                phi_dot_radps: 0.3,
            },
            dt,
            &mut out,
        );
        // First step: psi_dot starts at 0 (no 1/dt spike).
        assert_eq!(c.psi_dot_radps(), 0.0);
        let psi0 = c.psi_rad();
        c.step(
            &KinematicCommand {
                v_mps: 0.3,
                kappa_per_m: 1.1,
                phi_dot_radps: 0.33,
            },
            dt,
            &mut out,
        );
        let psi = c.psi_rad();
        let psi_dot = (psi - psi0) / dt;
        let v = 0.3 / psi.cos();
        assert!((out[0].v_mps - (v - 0.35 * psi * psi_dot / 6.0)).abs() < 1e-12);
        assert!((out[1].v_mps - (v + 0.35 * psi * psi_dot / 6.0)).abs() < 1e-12);
        assert!((out[0].omega_radps - (0.33 + psi_dot)).abs() < 1e-12);
        assert!((out[1].omega_radps - (0.33 - psi_dot)).abs() < 1e-12);
    }

    #[test]
    fn zero_curvature_gives_equal_straight_references() {
        let mut c = Cascade::new(0.35, 4, 0.05);
        let mut out = [AxleReference::default(); 4];
        c.step(
            &KinematicCommand {
                v_mps: 0.2,
                kappa_per_m: 0.0,
                phi_dot_radps: 0.0,
            },
            0.001,
            &mut out,
        );
        for r in out {
            assert_eq!(
                r,
                AxleReference {
                    v_mps: 0.2,
                    omega_radps: 0.0
                }
            );
        }
    }

    /// After a change of curvature the filtered psi_dot decays to exactly 0, never through the
    /// subnormal numbers (where, unflushed, it stuck at 5e-324 for good and every step's
    /// products with it ran a hundred times slower).
    #[test]
    fn a_decayed_psi_dot_is_zero_not_subnormal() {
        let mut c = Cascade::new(0.35, 2, 0.05);
        let mut out = [AxleReference::default(); 2];
        for k in 0..60_000 {
            let kappa_per_m = if k < 10 { 0.1 * f64::from(k) } else { 1.0 };
            let cmd = KinematicCommand {
                v_mps: 0.0,
                kappa_per_m,
                phi_dot_radps: 0.0,
            };
            c.step(&cmd, 0.001, &mut out);
            let d = c.psi_dot_radps();
            assert!(d == 0.0 || d.is_normal(), "step {k}: psi_dot {d:e}");
        }
        assert_eq!(c.psi_dot_radps(), 0.0);
    }

    /// The foreshortening term of (36), generalised, is the leading order of the along-heading
    /// velocity of C_i in O's frame as the bent shape changes: check it by finite differences.
    #[test]
    fn foreshortening_matches_the_bent_shape() {
        let l = 0.35;
        for n in 2..=5 {
            let b = (n - 1) as f64;
            let psi = 0.01;
            let dpsi = 1e-7;
            let mut p0 = [Pose::default(); 5];
            let mut p1 = [Pose::default(); 5];
            bent_shape(Pose::default(), psi, l, &mut p0[..n]);
            bent_shape(Pose::default(), psi + dpsi, l, &mut p1[..n]);
            for i in 0..n {
                let a = axle_offset(i, n);
                let (s, c) = p0[i].heading_rad.sin_cos();
                let along = (c * (p1[i].x_m - p0[i].x_m) + s * (p1[i].y_m - p0[i].y_m)) / dpsi;
                let model = l * psi * a * (a * a - 3.0 * b * b) / 12.0;
                assert!(
                    (along - model).abs() <= 0.01 * model.abs() + 1e-9,
                    "n {n} axle {i}: {along} vs {model}"
                );
            }
        }
    }
}
