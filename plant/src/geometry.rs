//! Planar poses and angle helpers shared by the plant, its sensors and its callers.
//!
//! The centre posture O of the paper (Sect. III) is the midpoint of the front and rear axles; both the
//! ground truth and the odometry estimate of it are computed with the same pure function here, so the
//! controllers and telemetry agree on its definition.

use std::f64::consts::PI;

/// Planar pose of a point with a heading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    /// Position along the global X axis (m).
    pub x_m: f64,
    /// Position along the global Y axis (m).
    pub y_m: f64,
    /// Heading measured from the global X axis, counter-clockwise positive (rad).
    pub heading_rad: f64,
}

impl Pose {
    /// Builds a pose from its three coordinates.
    pub const fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            heading_rad,
        }
    }

    /// Returns true when every coordinate is finite.
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.heading_rad.is_finite()
    }
}

/// Wraps an angle to the half-open interval (-pi, pi].
///
/// A non-finite input gives NaN; the function never panics.
#[inline]
pub fn wrap_angle(angle_rad: f64) -> f64 {
    if angle_rad > -PI && angle_rad <= PI {
        return angle_rad;
    }
    let two_pi = 2.0 * PI;
    let mut wrapped = angle_rad - two_pi * floor_f64((angle_rad + PI) * (1.0 / (2.0 * PI)));
    // Rounding in the line above can land just outside the interval; fold it back in.
    if wrapped <= -PI {
        wrapped += two_pi;
    }
    if wrapped > PI {
        wrapped -= two_pi;
    }
    wrapped
}

/// floor(x) through an integer conversion.
///
/// Without SSE4.1 in the target features, `f64::floor` is a library call; this is the same value for
/// finite inputs (up to the sign of a zero) and is cheap. Non-finite inputs give NaN or infinity.
#[inline]
pub(crate) fn floor_f64(x: f64) -> f64 {
    if x.abs() < 4.5e15 {
        let truncated = x as i64 as f64;
        if truncated > x {
            truncated - 1.0
        } else {
            truncated
        }
    } else {
        x.floor()
    }
}

/// floor(x) as an i64, saturating at the ends of the i64 range; NaN gives 0.
#[inline]
pub(crate) fn floor_to_i64(x: f64) -> i64 {
    let truncated = x as i64;
    if (truncated as f64) > x {
        truncated.saturating_sub(1)
    } else {
        truncated
    }
}

/// Pose of the centre point O from the front (axle 1) and rear (axle n) poses.
///
/// The position is the midpoint of the two axle midpoints. The heading is the angle mean
/// `rear + wrap(front - rear) / 2`; it is deliberately not wrapped, so it stays continuous when the
/// axle headings are unwrapped (accumulated) angles, as the plant's are.
#[inline]
pub fn centre_pose(front: Pose, rear: Pose) -> Pose {
    Pose {
        x_m: 0.5 * (front.x_m + rear.x_m),
        y_m: 0.5 * (front.y_m + rear.y_m),
        heading_rad: rear.heading_rad + 0.5 * wrap_angle(front.heading_rad - rear.heading_rad),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wrap_angle_keeps_interval_ends() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(0.0), 0.0);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-2.5 * PI) + 0.5 * PI).abs() < 1e-12);
        assert!(wrap_angle(f64::NAN).is_nan());
        assert!(wrap_angle(f64::INFINITY).is_nan());
    }

    #[test]
    fn centre_pose_averages_across_the_cut() {
        let front = Pose::new(1.0, 0.0, PI - 0.1);
        let rear = Pose::new(0.0, 2.0, -PI + 0.1);
        let centre = centre_pose(front, rear);
        assert_eq!(centre.x_m, 0.5);
        assert_eq!(centre.y_m, 1.0);
        // The mean of the two headings lies on the cut at +-pi, not at 0.
        assert!((wrap_angle(centre.heading_rad).abs() - PI).abs() < 1e-12);
    }

    #[test]
    fn fast_floors_agree_with_floor() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.9999,
            -2.0001,
            1.0e15 + 0.5,
            -7.0e18,
            1.0e300,
        ] {
            assert_eq!(floor_f64(x), x.floor(), "{x}");
            assert_eq!(floor_to_i64(x), x.floor() as i64, "{x}");
        }
        assert_eq!(floor_to_i64(f64::NAN), 0);
        assert_eq!(floor_to_i64(-1.0e300), i64::MIN);
        assert!(floor_f64(f64::NAN).is_nan());
    }

    proptest! {
        #[test]
        fn fast_floor_matches(x in -1.0e6f64..1.0e6) {
            prop_assert_eq!(floor_f64(x), x.floor());
            prop_assert_eq!(floor_to_i64(x), x.floor() as i64);
        }

        #[test]
        fn wrap_angle_is_in_range_and_equivalent(angle in -1.0e4f64..1.0e4) {
            let wrapped = wrap_angle(angle);
            prop_assert!(wrapped > -PI && wrapped <= PI);
            let turns = (angle - wrapped) / (2.0 * PI);
            prop_assert!((turns - turns.round()).abs() < 1e-9);
        }
    }
}
