//! Planar poses and angle arithmetic shared by the control laws.
//!
//! The controllers keep their own `Pose` rather than borrowing the plant's: the control laws run on
//! the robot and must not depend on the simulator (see ARCHITECTURE.md).

use std::f64::consts::{PI, TAU};

/// A planar pose: position of a reference point and its heading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// Global X coordinate (m).
    pub x_m: f64,
    /// Global Y coordinate (m).
    pub y_m: f64,
    /// Heading, counter-clockwise from the global X axis (rad).
    pub heading_rad: f64,
}

impl Pose {
    /// A pose from its three coordinates.
    pub const fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            heading_rad,
        }
    }

    /// Advances the pose along a unicycle arc of constant speed and yaw rate for `dt_s`.
    ///
    /// The integration is exact for constant inputs (no Euler error), which keeps the
    /// kinematic model of Case 1 and the reference integration (18) on the intended arc.
    pub fn advance_arc(self, speed_mps: f64, yaw_rate_radps: f64, dt_s: f64) -> Self {
        self.advance_arc_with(speed_mps, yaw_rate_radps, dt_s, f64::sin_cos)
    }

    /// [`Self::advance_arc`], the mean heading's sine and cosine from `near` (a pose advanced
    /// period after period).
    pub fn advance_arc_near(
        self,
        speed_mps: f64,
        yaw_rate_radps: f64,
        dt_s: f64,
        near: &mut NearAngle,
    ) -> Self {
        self.advance_arc_with(speed_mps, yaw_rate_radps, dt_s, |a| near.sin_cos(a))
    }

    #[inline]
    fn advance_arc_with(
        self,
        speed_mps: f64,
        yaw_rate_radps: f64,
        dt_s: f64,
        mut sin_cos: impl FnMut(f64) -> (f64, f64),
    ) -> Self {
        let dphi = yaw_rate_radps * dt_s;
        let ds = speed_mps * dt_s;
        // ds * sinc(dphi/2) along the mean heading is exact for a circular arc.
        let half = 0.5 * dphi;
        // A period's turn is far below 0.02 rad: the series of sinc to half^6, exact to rounding
        // there (the next term is below 1e-19), instead of a `sin`.
        let chord = if half.abs() < 0.02 {
            let h2 = half * half;
            ds * (1.0 - h2 * (1.0 / 6.0) * (1.0 - h2 * (1.0 / 20.0) * (1.0 - h2 * (1.0 / 42.0))))
        } else {
            ds * half.sin() / half
        };
        let (sin_mid, cos_mid) = sin_cos(self.heading_rad + half);
        Self {
            x_m: self.x_m + chord * cos_mid,
            y_m: self.y_m + chord * sin_mid,
            heading_rad: wrap_angle(self.heading_rad + dphi),
        }
    }

    /// This pose expressed in the frame of `frame` (position relative to it, rotated into it).
    pub fn relative_to(self, frame: Pose) -> Pose {
        let (s, c) = frame.heading_rad.sin_cos();
        let dx = self.x_m - frame.x_m;
        let dy = self.y_m - frame.y_m;
        Pose {
            x_m: c * dx + s * dy,
            y_m: -s * dx + c * dy,
            heading_rad: wrap_angle(self.heading_rad - frame.heading_rad),
        }
    }

    /// Distance between the positions of two poses (m).
    pub fn distance_m(self, other: Pose) -> f64 {
        (self.x_m - other.x_m).hypot(self.y_m - other.y_m)
    }

    /// True when all three coordinates are finite.
    pub fn is_finite(self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.heading_rad.is_finite()
    }
}

/// Largest increment (rad) from its base that [`NearAngle`] rotates by series; the truncation
/// errors are then below 1e-18.
const NEAR_INCREMENT_RAD: f64 = 0.02;

/// The sine and cosine of an angle that moves little from call to call (a heading from one
/// control period to the next): an exactly evaluated base, rotated by a series in the small
/// increment; an angle farther than 0.02 rad from the base is evaluated exactly and becomes the
/// new base. Increments are always taken from an exact base, so rounding errors do not
/// accumulate: the result agrees with `sin_cos` to a few ulps (tested).
#[derive(Debug, Clone, Copy)]
pub struct NearAngle {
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
    /// (sin, cos) of `angle_rad`.
    #[inline]
    pub fn sin_cos(&mut self, angle_rad: f64) -> (f64, f64) {
        let delta = angle_rad - self.base_rad;
        if delta.abs() < NEAR_INCREMENT_RAD {
            let d2 = delta * delta;
            let c = 1.0 - d2 * 0.5 * (1.0 - d2 * (1.0 / 12.0) * (1.0 - d2 * (1.0 / 30.0)));
            let s = delta
                * (1.0 - d2 * (1.0 / 6.0) * (1.0 - d2 * (1.0 / 20.0) * (1.0 - d2 * (1.0 / 42.0))));
            (
                self.sin_base * c + self.cos_base * s,
                self.cos_base * c - self.sin_base * s,
            )
        } else {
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

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let w = a - TAU * ((a + PI) / TAU).floor();
    // `w` is in [-pi, pi); move -pi to +pi so the range is (-pi, pi].
    if w <= -PI { w + TAU } else { w }
}

/// The pose of the centre point O of a train from its front and rear axle poses: the midpoint
/// of C_1 C_n, heading the angle mean of the two axle headings (the chord direction in pure bending).
pub fn centre_pose(front: Pose, rear: Pose) -> Pose {
    Pose {
        x_m: 0.5 * (front.x_m + rear.x_m),
        y_m: 0.5 * (front.y_m + rear.y_m),
        heading_rad: wrap_angle(
            rear.heading_rad + 0.5 * wrap_angle(front.heading_rad - rear.heading_rad),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_angle_matches_sin_cos() {
        let mut near = NearAngle::default();
        let mut angle = -0.3;
        for k in 0..20_000 {
            // Small steps with an occasional jump, as a heading moves from period to period.
            angle += if k % 997 == 0 { 0.5 } else { 0.0037 };
            let (s, c) = near.sin_cos(angle);
            let (s0, c0) = angle.sin_cos();
            assert!((s - s0).abs() < 1e-15 && (c - c0).abs() < 1e-15, "{angle}");
        }
    }

    #[test]
    fn an_arc_advanced_with_a_near_angle_stays_on_the_exact_one() {
        let mut near = NearAngle::default();
        let (mut a, mut b) = (Pose::new(0.1, -0.2, 3.0), Pose::new(0.1, -0.2, 3.0));
        for k in 0..20_000 {
            let w = 0.8 * (f64::from(k) * 1e-3).sin();
            a = a.advance_arc(0.3, w, 1e-3);
            b = b.advance_arc_near(0.3, w, 1e-3, &mut near);
        }
        assert!(
            (a.x_m - b.x_m).abs() < 1e-12 && (a.y_m - b.y_m).abs() < 1e-12,
            "{a:?} {b:?}"
        );
        assert_eq!(a.heading_rad, b.heading_rad);
    }

    #[test]
    fn wrap_angle_range() {
        for k in -20..=20 {
            let a = k as f64 * 0.7;
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(((a - w) / TAU - ((a - w) / TAU).round()).abs() < 1e-12);
        }
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(PI), PI);
    }

    #[test]
    fn arc_is_exact_on_a_circle() {
        // A quarter circle of radius 1 m at 1 m/s takes pi/2 s.
        let mut p = Pose::default();
        let steps = 1000;
        let dt = (PI / 2.0) / steps as f64;
        for _ in 0..steps {
            p = p.advance_arc(1.0, 1.0, dt);
        }
        assert!(
            (p.x_m - 1.0).abs() < 1e-12 && (p.y_m - 1.0).abs() < 1e-12,
            "{p:?}"
        );
        assert!((p.heading_rad - PI / 2.0).abs() < 1e-12);
    }

    #[test]
    fn centre_of_a_straight_train() {
        let c = centre_pose(Pose::new(1.0, 2.0, 3.1), Pose::new(0.0, 0.0, -3.1));
        assert!((c.x_m - 0.5).abs() < 1e-15 && (c.y_m - 1.0).abs() < 1e-15);
        // The angle mean goes across the +-pi seam, not through 0.
        assert!((c.heading_rad.abs() - PI).abs() < 1e-12, "{c:?}");
    }
}
