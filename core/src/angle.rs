//! Angles: one wrap for headings and yaw, one for the direction of a line
//! (which has no sense), so every part compares angles the same way.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// `a` wrapped into (-pi, pi] [rad].
pub fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

/// The direction difference `a` of two lines wrapped into (-pi/2, pi/2]
/// [rad]: a line at `t` and at `t + pi` is the same line.
pub fn wrap_half_pi(a: f64) -> f64 {
    let w = wrap_pi(a);
    if w > FRAC_PI_2 {
        w - PI
    } else if w <= -FRAC_PI_2 {
        w + PI
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_are_half_open() {
        assert!((wrap_pi(PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_pi(-7.0 * PI) - PI).abs() < 1e-9);
        assert_eq!(wrap_pi(0.25), 0.25);
        assert!((wrap_half_pi(FRAC_PI_2) - FRAC_PI_2).abs() < 1e-12);
        assert!((wrap_half_pi(-FRAC_PI_2) - FRAC_PI_2).abs() < 1e-12);
        assert!((wrap_half_pi(PI - 0.1) + 0.1).abs() < 1e-12);
        assert!((wrap_half_pi(0.3 + PI) - 0.3).abs() < 1e-12);
    }
}
