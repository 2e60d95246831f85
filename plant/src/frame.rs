//! The compliant frame F_K of (1): a corotational beam element between neighbouring axles.
//!
//! The paper models the frame with a post-buckled FEM element; this is a corotational beam element with
//! geometric nonlinearity instead (DESIGN.md, Plant). It is conservative: a strain energy U(q_a, q_b) of
//! the two node poses, and the generalized forces on the nodes are -grad U, computed analytically.
//! Node a is the front axle i, node b the rear axle i + 1.
//!
//! With d = p_a - p_b, l = |d|, beta = atan2(d_y, d_x), e = d / l and n = (-e_y, e_x):
//! theta_a = wrap(phi_a - beta), theta_b = wrap(phi_b - beta) are the end rotations from the chord,
//! psi = (theta_a - theta_b) / 2 is the bending half-angle, and L_c(psi) = L sin(psi) / psi is the chord
//! of a circular arc of length L subtending 2 psi. The axial deviation u = l - L_c(psi) measures the
//! stretch away from the pure-bending shape, so a pure bend carries no axial force; this is the
//! foreshortening of the bent (post-buckled) frame. Then
//! U = k_ax u^2 / 2 + k_b (theta_a^2 + theta_a theta_b + theta_b^2), with k_b = 2 EI / L the
//! Euler-Bernoulli end-rotation stiffness.
//!
//! An optional viscous damper c_ax acts on the axial deformation rate u_dot (from the node velocities),
//! adding -c_ax u_dot grad u to the generalized forces, so the stiff axial mode does not ring. It enters
//! as an effective axial force N = k_ax u + c_ax u_dot.

use crate::geometry::wrap_angle;
use crate::params::FrameParams;

/// Below this bending half-angle, sin(psi)/psi and its derivative use their Taylor series, which avoids
/// the 0/0 at psi = 0 and the cancellation just above it. It is 1e-3 rather than 1e-4: with terms to
/// psi^4 (psi^5 for the derivative) the series is exact to rounding there, and the closed form's
/// cancellation error in the derivative is then only about 1e-10 relative.
const SERIES_HALF_ANGLE_RAD: f64 = 1.0e-3;

/// Below this chord length (m), the direction of the chord is undefined; the length is floored here so
/// that the forces stay finite (they are then meaningless, but the step must not produce NaN).
const MIN_CHORD_M: f64 = 1.0e-12;

/// Pose and velocity of one frame node (an axle midpoint C_i) in the global frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameNode {
    /// Position X (m).
    pub x_m: f64,
    /// Position Y (m).
    pub y_m: f64,
    /// Heading phi (rad).
    pub heading_rad: f64,
    /// Velocity along X (m/s); only the damper uses it.
    pub vx_mps: f64,
    /// Velocity along Y (m/s); only the damper uses it.
    pub vy_mps: f64,
    /// Yaw rate (rad/s); only the damper uses it.
    pub yaw_rate_radps: f64,
}

/// Generalized forces of one frame element on its two nodes, and its internal stress resultants.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameElementForces {
    /// Force X (N), force Y (N) and moment (N m) on the front node a.
    pub on_front: [f64; 3],
    /// Force X (N), force Y (N) and moment (N m) on the rear node b.
    pub on_rear: [f64; 3],
    /// Axial force N = k_ax u + c_ax u_dot (N), positive in tension.
    pub axial_force_n: f64,
    /// Bending end moment M_a = k_b (2 theta_a + theta_b) at the front node (N m).
    pub front_moment_nm: f64,
    /// Bending end moment M_b = k_b (theta_a + 2 theta_b) at the rear node (N m).
    pub rear_moment_nm: f64,
}

/// Chord geometry shared by the energy and the forces.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Chord {
    e_x: f64,
    e_y: f64,
    l_m: f64,
    inv_l_per_m: f64,
    theta_a: f64,
    theta_b: f64,
    /// The unstrained chord L_c(psi, delta).
    arc_chord_m: f64,
    /// dL_c/dpsi (m/rad).
    arc_chord_slope_m: f64,
    /// dL_c/ddelta (m/rad).
    arc_chord_s_slope_m: f64,
}

impl Chord {
    /// The larger end rotation |theta_a|, |theta_b| from the chord (rad).
    pub(crate) fn max_end_rotation_rad(&self) -> f64 {
        self.theta_a.abs().max(self.theta_b.abs())
    }
}

/// Exact angles of one element at some recent state, from which nearby states get theirs by series
/// (see [`FrameElement::chord_near`]); it refreshes itself whenever a state is too far from it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ChordBase {
    /// Unit chord direction (cos beta, sin beta); zero means "no base yet".
    e_x: f64,
    e_y: f64,
    beta: f64,
    psi: f64,
    sin_psi: f64,
    cos_psi: f64,
}

impl Default for ChordBase {
    /// No chord direction yet (the first use computes it), and the exact angle data of psi = 0.
    fn default() -> Self {
        Self {
            e_x: 0.0,
            e_y: 0.0,
            beta: 0.0,
            psi: 0.0,
            sin_psi: 0.0,
            cos_psi: 1.0,
        }
    }
}

/// sin(x)/x and its derivative from x, sin x and cos x, with Taylor series near zero.
#[inline]
fn sinc_and_slope(x: f64, sin_x: f64, cos_x: f64) -> (f64, f64) {
    if x.abs() < SERIES_HALF_ANGLE_RAD {
        let x2 = x * x;
        let sinc = 1.0 - x2 * (1.0 / 6.0) * (1.0 - x2 * (1.0 / 20.0));
        let slope = -x * (1.0 / 3.0) * (1.0 - x2 * (1.0 / 10.0) * (1.0 - x2 * (1.0 / 28.0)));
        (sinc, slope)
    } else {
        let inv_x = 1.0 / x;
        let sinc = sin_x * inv_x;
        (sinc, (cos_x - sinc) * inv_x)
    }
}

/// Largest angle increment (rad) taken by the series in [`rotate_small`] and [`atan_small`]; their
/// truncation errors are then below 1e-18.
const SMALL_INCREMENT_RAD: f64 = 0.02;

/// (sin, cos) of x0 + delta from (sin x0, cos x0) when |delta| is small, else `None`.
#[inline]
pub(crate) fn rotate_small(sin0: f64, cos0: f64, delta: f64) -> Option<(f64, f64)> {
    if delta.abs() < SMALL_INCREMENT_RAD {
        let d2 = delta * delta;
        // Reciprocal constants, not divisions: a division by a non-power of two is not folded.
        let c = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)));
        let s = delta
            * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))));
        Some((sin0 * c + cos0 * s, cos0 * c - sin0 * s))
    } else {
        None
    }
}

/// The sine and cosine of an angle near an exactly evaluated base angle.
///
/// The plant's angles move by far less than 0.02 rad per RK4 stage or plant step, so most evaluations
/// rotate the exact base by a small increment (a series, see [`rotate_small`]) instead of calling
/// `sin_cos`; an angle further away is evaluated exactly and becomes the new base. Increments are
/// always taken from an exact base, so rounding errors do not accumulate.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NearAngle {
    base_rad: f64,
    sin_base: f64,
    cos_base: f64,
}

impl Default for NearAngle {
    fn default() -> Self {
        Self {
            base_rad: 0.0,
            sin_base: 0.0,
            cos_base: 1.0,
        }
    }
}

impl NearAngle {
    /// (sin, cos) of `angle_rad`, to a few ulps.
    #[inline]
    pub(crate) fn sin_cos(&mut self, angle_rad: f64) -> (f64, f64) {
        match rotate_small(self.sin_base, self.cos_base, angle_rad - self.base_rad) {
            Some(sin_cos) => sin_cos,
            None => {
                let (sin, cos) = angle_rad.sin_cos();
                *self = Self {
                    base_rad: angle_rad,
                    sin_base: sin,
                    cos_base: cos,
                };
                (sin, cos)
            }
        }
    }
}

/// atan(t) for |t| < SMALL_INCREMENT_RAD by its series.
#[inline]
fn atan_small(t: f64) -> f64 {
    let t2 = t * t;
    t * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0)))))
}

/// d = p_a - p_b, its length l (floored at [`MIN_CHORD_M`]) and 1 / l.
#[inline]
fn chord_vector(a: &FrameNode, b: &FrameNode) -> (f64, f64, f64, f64) {
    let d_x = a.x_m - b.x_m;
    let d_y = a.y_m - b.y_m;
    let l_m = (d_x * d_x + d_y * d_y).sqrt().max(MIN_CHORD_M);
    (d_x, d_y, l_m, 1.0 / l_m)
}

/// theta_a, theta_b and psi for the chord direction `beta`. psi = (theta_a - theta_b) / 2 is
/// taken from the headings, half their difference (beta cancels), and theta_b from theta_a and
/// psi.
///
/// The headings are the plant's, unwrapped (they count whole turns), so psi is continuous
/// through any relative heading the axles reach: half the *wrapped* difference jumped from
/// +pi/2 to -pi/2 as the relative heading passed pi, and with it the bending energy and every
/// force. (Within half a turn wrapping changes nothing: the angles are the same bits.) Only
/// theta_a is wrapped, which jumps where an axle points straight back along its chord: a frame
/// folded past the model's range long before (`FRAME_RANGE_RAD`).
#[inline]
fn end_rotations(a: &FrameNode, b: &FrameNode, beta: f64) -> (f64, f64, f64) {
    let psi = 0.5 * (a.heading_rad - b.heading_rad);
    let theta_a = wrap_angle(a.heading_rad - beta);
    (theta_a, theta_a - 2.0 * psi, psi)
}

/// The end rotation from its chord (rad) beyond which an element is outside the range its model
/// holds: an axle turned more than a right angle from the frame's chord. The plant counts the
/// steps that pass it (`PlantCounters::frame_out_of_range_steps`).
pub const FRAME_RANGE_RAD: f64 = std::f64::consts::FRAC_PI_2;

/// The S-shape's foreshortening: an inextensible module whose ends turn by delta the same way
/// (an S) has, bent as the shallow cubic of beam theory, the chord L / (1 + delta^2 / 10) (the
/// arc length of y with y' = delta at both ends is L (1 + (2 t0^2 - t0 t1 + 2 t1^2) / 30) for end
/// slopes t0, t1; pure bending, t0 = -t1 = psi, gives the circle's L sin(psi) / psi to the same
/// order and S-bending, t0 = t1 = delta, this).
const S_FORESHORTENING: f64 = 0.1;

/// A frame element with its stiffness constants precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameElement {
    length_m: f64,
    axial_stiffness_n_per_m: f64,
    rotation_stiffness_nm_per_rad: f64,
    axial_damping_ns_per_m: f64,
}

impl FrameElement {
    /// Precomputes k_b = 2 EI / L; the parameters are assumed validated.
    pub fn new(params: &FrameParams) -> Self {
        Self {
            length_m: params.length_m,
            axial_stiffness_n_per_m: params.axial_stiffness_n_per_m,
            rotation_stiffness_nm_per_rad: 2.0 * params.bending_stiffness_nm2 / params.length_m,
            axial_damping_ns_per_m: params.axial_damping_ns_per_m,
        }
    }

    /// End-rotation stiffness k_b = 2 EI / L (N m/rad).
    pub fn rotation_stiffness_nm_per_rad(&self) -> f64 {
        self.rotation_stiffness_nm_per_rad
    }

    /// The chord of the pair, every angle computed from scratch.
    #[inline]
    fn chord(&self, a: &FrameNode, b: &FrameNode) -> Chord {
        let (d_x, d_y, l_m, inv_l) = chord_vector(a, b);
        let beta = d_y.atan2(d_x);
        let (theta_a, theta_b, psi) = end_rotations(a, b, beta);
        let (sin_psi, cos_psi) = psi.sin_cos();
        self.finish_chord(
            d_x, d_y, l_m, inv_l, theta_a, theta_b, psi, sin_psi, cos_psi,
        )
    }

    /// The chord of the pair, the same as the exact one to a few ulps, from the angles in `base`.
    ///
    /// When the chord direction and the bending half-angle are within 0.02 rad of `base`, the new angles
    /// come from series in the increments instead of `atan2` and `sin_cos`; otherwise they are computed
    /// exactly and become the new base. The increments are always taken from an exact base, never
    /// chained, so rounding errors do not accumulate. This is the plant's hot path: between plant steps
    /// and RK4 stages the frame angles move by far less than 0.02 rad.
    ///
    /// Cost: psi comes from the headings alone, beside the chord direction's chain rather than
    /// after it, and a new base takes its unit direction from d (no `sin_cos`).
    #[inline]
    pub(crate) fn chord_near(&self, a: &FrameNode, b: &FrameNode, base: &mut ChordBase) -> Chord {
        let (d_x, d_y, l_m, inv_l) = chord_vector(a, b);
        // The angle from the base chord direction to d is atan(cross / dot): its division runs
        // beside the square root and division of l, not after them.
        let dot = base.e_x * d_x + base.e_y * d_y;
        let cross = base.e_x * d_y - base.e_y * d_x;
        let beta = if dot > 0.0 && cross.abs() < SMALL_INCREMENT_RAD * dot {
            base.beta + atan_small(cross / dot)
        } else {
            let beta = d_y.atan2(d_x);
            (base.e_x, base.e_y, base.beta) = (d_x * inv_l, d_y * inv_l, beta);
            beta
        };
        let (theta_a, theta_b, psi) = end_rotations(a, b, beta);
        let (sin_psi, cos_psi) = match rotate_small(base.sin_psi, base.cos_psi, psi - base.psi) {
            Some(sin_cos) => sin_cos,
            None => {
                let (sin_psi, cos_psi) = psi.sin_cos();
                (base.psi, base.sin_psi, base.cos_psi) = (psi, sin_psi, cos_psi);
                (sin_psi, cos_psi)
            }
        };
        self.finish_chord(
            d_x, d_y, l_m, inv_l, theta_a, theta_b, psi, sin_psi, cos_psi,
        )
    }

    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn finish_chord(
        &self,
        d_x: f64,
        d_y: f64,
        l_m: f64,
        inv_l: f64,
        theta_a: f64,
        theta_b: f64,
        psi: f64,
        sin_psi: f64,
        cos_psi: f64,
    ) -> Chord {
        let (sinc, slope) = sinc_and_slope(psi, sin_psi, cos_psi);
        // The chord of the bent module: the arc's L sin(psi) / psi, foreshortened by the S part
        // delta = (theta_a + theta_b) / 2 of the end rotations.
        let delta = theta_a - psi;
        let s_inv = 1.0 / (1.0 + S_FORESHORTENING * delta * delta);
        let arc_chord_m = self.length_m * sinc * s_inv;
        Chord {
            e_x: d_x * inv_l,
            e_y: d_y * inv_l,
            l_m,
            inv_l_per_m: inv_l,
            theta_a,
            theta_b,
            arc_chord_m,
            arc_chord_slope_m: self.length_m * slope * s_inv,
            arc_chord_s_slope_m: -2.0 * S_FORESHORTENING * delta * arc_chord_m * s_inv,
        }
    }

    /// Strain energy U of the element (J); the damper stores none.
    pub fn energy_j(&self, a: &FrameNode, b: &FrameNode) -> f64 {
        let c = self.chord(a, b);
        let u = c.l_m - c.arc_chord_m;
        0.5 * self.axial_stiffness_n_per_m * u * u
            + self.rotation_stiffness_nm_per_rad
                * (c.theta_a * c.theta_a + c.theta_a * c.theta_b + c.theta_b * c.theta_b)
    }

    /// Generalized forces -grad U - c_ax u_dot grad u on both nodes.
    ///
    /// With the node velocities zero (or c_ax = 0) this is exactly -grad U. The forces on the two nodes
    /// sum to zero; the moments do not, because the force pair has a lever arm.
    #[inline]
    pub fn forces(&self, a: &FrameNode, b: &FrameNode) -> FrameElementForces {
        self.forces_at(&self.chord(a, b), a, b)
    }

    /// Generalized forces from an already computed chord of the pair `a`, `b`.
    #[inline]
    pub(crate) fn forces_at(&self, c: &Chord, a: &FrameNode, b: &FrameNode) -> FrameElementForces {
        let u = c.l_m - c.arc_chord_m;
        let n_x = -c.e_y;
        let n_y = c.e_x;
        // With psi = (phi_a - phi_b) / 2 and delta = (phi_a + phi_b) / 2 - beta (dbeta/dp_a =
        // n / l): du/dp_a = e + (L_c,delta / l) n = -du/dp_b, du/dphi_a = -(L_c,psi +
        // L_c,delta) / 2 and du/dphi_b = (L_c,psi - L_c,delta) / 2.
        let s_slope = c.arc_chord_s_slope_m;
        let lateral = s_slope * c.inv_l_per_m;
        let (dvx, dvy) = (a.vx_mps - b.vx_mps, a.vy_mps - b.vy_mps);
        let u_dot = c.e_x * dvx + c.e_y * dvy + lateral * (n_x * dvx + n_y * dvy)
            - 0.5 * c.arc_chord_slope_m * (a.yaw_rate_radps - b.yaw_rate_radps)
            - 0.5 * s_slope * (a.yaw_rate_radps + b.yaw_rate_radps);
        let axial = self.axial_stiffness_n_per_m * u + self.axial_damping_ns_per_m * u_dot;
        let k_b = self.rotation_stiffness_nm_per_rad;
        let m_a = k_b * (2.0 * c.theta_a + c.theta_b);
        let m_b = k_b * (c.theta_a + 2.0 * c.theta_b);
        // The bending energy pulls p_a along n with (M_a + M_b) / l (a shear); the S part of
        // the chord adds the axial force's N L_c,delta / l against it.
        let shear = (m_a + m_b) * c.inv_l_per_m - axial * lateral;
        // grad_{p_a} U = N e - shear n; the force is its negative, and the rear node gets the opposite.
        let f_x = -(axial * c.e_x - shear * n_x);
        let f_y = -(axial * c.e_y - shear * n_y);
        let half_slope_force = 0.5 * axial * c.arc_chord_slope_m;
        let half_s_force = 0.5 * axial * s_slope;
        FrameElementForces {
            on_front: [f_x, f_y, -(m_a - half_slope_force - half_s_force)],
            on_rear: [-f_x, -f_y, -(m_b + half_slope_force - half_s_force)],
            axial_force_n: axial,
            front_moment_nm: m_a,
            rear_moment_nm: m_b,
        }
    }
}

/// Generalized forces of one frame element on its front (a) and rear (b) nodes.
///
/// A convenience over [`FrameElement::forces`] for callers that do not keep the element around.
pub fn frame_element_forces(
    params: &FrameParams,
    front: &FrameNode,
    rear: &FrameNode,
) -> FrameElementForces {
    FrameElement::new(params).forces(front, rear)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PlantParams;
    use proptest::prelude::*;

    fn element() -> FrameElement {
        FrameElement::new(&PlantParams::default().frame)
    }

    fn node(x_m: f64, y_m: f64, heading_rad: f64) -> FrameNode {
        FrameNode {
            x_m,
            y_m,
            heading_rad,
            ..FrameNode::default()
        }
    }

    /// Central finite differences of U in the six node coordinates.
    fn numeric_gradient(el: &FrameElement, a: &FrameNode, b: &FrameNode) -> [f64; 6] {
        let mut grad = [0.0; 6];
        for (k, g) in grad.iter_mut().enumerate() {
            let h = if k % 3 == 2 { 1.0e-6 } else { 1.0e-7 };
            let shifted = |sign: f64| {
                let mut a2 = *a;
                let mut b2 = *b;
                let target = match k {
                    0 => &mut a2.x_m,
                    1 => &mut a2.y_m,
                    2 => &mut a2.heading_rad,
                    3 => &mut b2.x_m,
                    4 => &mut b2.y_m,
                    _ => &mut b2.heading_rad,
                };
                *target += sign * h;
                el.energy_j(&a2, &b2)
            };
            *g = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
        }
        grad
    }

    fn check_gradient(
        el: &FrameElement,
        a: &FrameNode,
        b: &FrameNode,
    ) -> Result<(), TestCaseError> {
        let f = el.forces(a, b);
        let analytic = [
            -f.on_front[0],
            -f.on_front[1],
            -f.on_front[2],
            -f.on_rear[0],
            -f.on_rear[1],
            -f.on_rear[2],
        ];
        let numeric = numeric_gradient(el, a, b);
        let scale = analytic.iter().fold(1.0e-3f64, |m, g| m.max(g.abs()));
        for k in 0..6 {
            prop_assert!(
                (analytic[k] - numeric[k]).abs() <= 1.0e-6 * scale,
                "component {} analytic {} numeric {} scale {}",
                k,
                analytic[k],
                numeric[k],
                scale
            );
        }
        Ok(())
    }

    /// Builds a node pair from chord and end-rotation coordinates, away from the wrap cut.
    fn pair(
        x_b: f64,
        y_b: f64,
        beta: f64,
        stretch: f64,
        theta_a: f64,
        theta_b: f64,
    ) -> (FrameNode, FrameNode) {
        let l = 0.35 * stretch;
        let b = node(x_b, y_b, beta + theta_b);
        let a = node(x_b + l * beta.cos(), y_b + l * beta.sin(), beta + theta_a);
        (a, b)
    }

    /// Checks two force sets agree to 1e-11 of their largest component.
    fn close(x: &FrameElementForces, y: &FrameElementForces) -> Result<(), TestCaseError> {
        let scale = y
            .on_front
            .iter()
            .chain(&y.on_rear)
            .fold(1.0f64, |m, f| m.max(f.abs()));
        for (p, q) in x
            .on_front
            .iter()
            .chain(&x.on_rear)
            .zip(y.on_front.iter().chain(&y.on_rear))
        {
            prop_assert!((p - q).abs() <= 1e-11 * scale, "{:?} vs {:?}", x, y);
        }
        Ok(())
    }

    #[test]
    fn gradient_matches_in_the_series_region() {
        let el = element();
        for psi in [0.0, 1.0e-7, -3.0e-5, 2.0e-4, 9.9e-4, 1.01e-3] {
            let (a, b) = pair(0.3, -0.2, 0.4, 0.999, 0.01 + psi, 0.01 - psi);
            assert!(check_gradient(&el, &a, &b).is_ok(), "psi = {psi}");
        }
    }

    /// The bend is half the unwrapped relative heading: a symmetric bend swept through a
    /// relative heading of pi (to 3.8 rad) changes the energy and the forces smoothly. Half the
    /// wrapped difference flipped psi from +pi/2 to -pi/2 there, and the bending energy jumped
    /// by 2 k_b pi^2 / 4 (2.8 J) in one thousandth of a radian.
    #[test]
    fn the_bend_is_continuous_through_a_relative_heading_of_pi() {
        let el = element();
        // The chord of the pure bend at a relative heading of pi: 0.35 sin(pi/2) / (pi/2).
        let half = 0.5 * 0.35 * std::f64::consts::FRAC_2_PI;
        let at = |rel: f64| {
            let (a, b) = (node(half, 0.0, 0.5 * rel), node(-half, 0.0, -0.5 * rel));
            (el.energy_j(&a, &b), el.forces(&a, &b))
        };
        let step = 1e-3;
        let (mut u, mut f) = at(2.5);
        let mut rel = 2.5;
        while rel < 3.8 {
            rel += step;
            let (u1, f1) = at(rel);
            // dU/d(rel) stays below 40 J/rad here (bending k_b rel / 2, and the axial spring as
            // the bend leaves this chord's) and the forces' rates below 400 N/rad; the wrapped
            // bend jumped by 20 J and 3.6 N m.
            assert!((u1 - u).abs() < 4e-2, "energy at {rel}: {u} -> {u1}");
            for (p, q) in f
                .on_front
                .iter()
                .chain(&f.on_rear)
                .zip(f1.on_front.iter().chain(&f1.on_rear))
            {
                assert!((p - q).abs() < 0.4, "forces at {rel}: {f:?} -> {f1:?}");
            }
            (u, f) = (u1, f1);
        }
    }

    /// An S-bent module (both ends turned by delta the same way) is foreshortened like the
    /// shallow cubic it bends into, L / (1 + delta^2 / 10): at that chord it carries no axial
    /// force. The arc's chord alone, L, pushed its axles apart.
    #[test]
    fn an_s_bend_is_foreshortened_like_the_beam() {
        let el = element();
        for delta in [-0.4, -0.1, 0.05, 0.3] {
            let stretch = 1.0 / (1.0 + 0.1 * delta * delta);
            let (a, b) = pair(0.1, 0.2, 0.3, stretch, delta, delta);
            let f = el.forces(&a, &b);
            assert!(f.axial_force_n.abs() < 1e-9, "delta {delta}: {f:?}");
            let (a, b) = pair(0.1, 0.2, 0.3, 1.0, delta, delta);
            let longer = el.forces(&a, &b).axial_force_n;
            let k = PlantParams::default().frame.axial_stiffness_n_per_m;
            let expected = k * 0.35 * (1.0 - stretch);
            assert!(
                (longer - expected).abs() < 1e-9 * expected.max(1.0),
                "delta {delta}: {longer} vs {expected}"
            );
        }
    }

    #[test]
    fn straight_unstrained_frame_has_no_force() {
        let el = element();
        let f = el.forces(&node(0.175, 0.0, 0.0), &node(-0.175, 0.0, 0.0));
        assert_eq!(f.on_front, [0.0, 0.0, 0.0]);
        assert_eq!(f.on_rear, [0.0, 0.0, 0.0]);
    }

    proptest! {
        #[test]
        fn analytic_gradient_matches_finite_differences(
            x_b in -2.0f64..2.0, y_b in -2.0f64..2.0, beta in -3.1f64..3.1,
            stretch in 0.5f64..1.2, theta_a in -1.2f64..1.2, theta_b in -1.2f64..1.2,
        ) {
            let (a, b) = pair(x_b, y_b, beta, stretch, theta_a, theta_b);
            check_gradient(&element(), &a, &b)?;
        }

        #[test]
        fn incremental_chord_matches_the_exact_one(
            x_b in -2.0f64..2.0, y_b in -2.0f64..2.0, beta in -3.1f64..3.1,
            stretch in 0.5f64..1.2, theta_a in -1.2f64..1.2, theta_b in -1.2f64..1.2,
            delta in proptest::array::uniform4(-0.03f64..0.03),
            turns in -50.0f64..50.0,
        ) {
            let el = element();
            // Unwrapped headings several turns away exercise the wrap as the plant does.
            let turn = 2.0 * std::f64::consts::PI * turns.round();
            let (mut a, mut b) = pair(x_b, y_b, beta, stretch, theta_a, theta_b);
            a.heading_rad += turn;
            b.heading_rad -= turn;
            let mut base = ChordBase::default();
            let first = el.forces_at(&el.chord_near(&a, &b, &mut base), &a, &b);
            close(&first, &el.forces(&a, &b))?;
            a.x_m += delta[0] * 0.1;
            a.heading_rad += delta[1];
            b.y_m += delta[2] * 0.1;
            b.heading_rad += delta[3];
            let near = el.forces_at(&el.chord_near(&a, &b, &mut base), &a, &b);
            close(&near, &el.forces(&a, &b))?;
        }

        #[test]
        fn internal_forces_sum_to_zero(
            x_b in -2.0f64..2.0, y_b in -2.0f64..2.0, beta in -3.1f64..3.1,
            stretch in 0.5f64..1.2, theta_a in -1.2f64..1.2, theta_b in -1.2f64..1.2,
            v in proptest::array::uniform6(-1.0f64..1.0),
        ) {
            let (mut a, mut b) = pair(x_b, y_b, beta, stretch, theta_a, theta_b);
            (a.vx_mps, a.vy_mps, a.yaw_rate_radps) = (v[0], v[1], v[2]);
            (b.vx_mps, b.vy_mps, b.yaw_rate_radps) = (v[3], v[4], v[5]);
            let f = element().forces(&a, &b);
            let scale = f.on_front[0].abs().max(f.on_front[1].abs()).max(1.0);
            prop_assert!((f.on_front[0] + f.on_rear[0]).abs() <= 1e-12 * scale);
            prop_assert!((f.on_front[1] + f.on_rear[1]).abs() <= 1e-12 * scale);
        }

        #[test]
        fn pure_bending_has_no_axial_force_and_no_shear(
            x_b in -2.0f64..2.0, y_b in -2.0f64..2.0, beta in -3.1f64..3.1, psi in -1.4f64..1.4,
        ) {
            let el = element();
            let arc_chord = if psi == 0.0 { 0.35 } else { 0.35 * psi.sin() / psi };
            let stretch = arc_chord / 0.35;
            let (a, b) = pair(x_b, y_b, beta, stretch, psi, -psi);
            let f = el.forces(&a, &b);
            let k_b = el.rotation_stiffness_nm_per_rad();
            prop_assert!(f.axial_force_n.abs() < 1e-9, "axial {}", f.axial_force_n);
            prop_assert!((f.front_moment_nm + f.rear_moment_nm).abs() < 1e-12);
            prop_assert!((f.front_moment_nm - k_b * psi).abs() < 1e-12);
            prop_assert!((f.rear_moment_nm + k_b * psi).abs() < 1e-12);
            // No shear and no axial force: no net force on either node, only the end moments.
            prop_assert!(f.on_front[0].abs() < 1e-9 && f.on_front[1].abs() < 1e-9);
            prop_assert!((f.on_front[2] + k_b * psi).abs() < 1e-9);
            prop_assert!((f.on_rear[2] - k_b * psi).abs() < 1e-9);
        }
    }
}
