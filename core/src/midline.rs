//! The mid-line of a PV row as seen in an image, in the convention of
//! docs/design.md: `x_px` is the column where the line crosses the image's middle
//! row (y = H/2), `angle_deg` its direction from image-up, clockwise
//! positive, in (-90, 90]. Image coordinates: origin top-left, x right,
//! y down, pixel centres at half-integers.
//!
//! The detector reports it, the SITL's truth reports it, guidance consumes
//! it: one definition keeps the three from disagreeing by a sign.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MidLine {
    pub x_px: f64,
    pub angle_deg: f64,
}

impl MidLine {
    /// The line through two image points, for an image `height` pixels high.
    /// `None` when the points coincide or the line is horizontal (it never
    /// crosses the middle row).
    pub fn through(p: (f64, f64), q: (f64, f64), height: f64) -> Option<Self> {
        let (mut dx, mut dy) = (q.0 - p.0, q.1 - p.1);
        let len = dx.hypot(dy);
        if len < 1e-9 || dy.abs() < 1e-9 * len {
            return None;
        }
        if dy > 0.0 {
            // Point the direction towards image-up.
            dx = -dx;
            dy = -dy;
        }
        let angle = dx.atan2(-dy).to_degrees();
        let x = p.0 + (height / 2.0 - p.1) * dx / dy;
        Some(Self {
            x_px: x,
            angle_deg: normalise_angle_deg(angle),
        })
    }

    /// Unit direction (dx, dy) of the line, pointing towards image-up.
    pub fn direction(&self) -> (f64, f64) {
        let a = self.angle_deg.to_radians();
        (a.sin(), -a.cos())
    }

    /// Perpendicular distance, pixels, from `(x, y)` to the line in an image
    /// `height` pixels high.
    pub fn distance_to(&self, x: f64, y: f64, height: f64) -> f64 {
        let (dx, dy) = self.direction();
        let (rx, ry) = (x - self.x_px, y - height / 2.0);
        (rx * dy - ry * dx).abs()
    }

    /// The column at which the line crosses image row `y`.
    pub fn x_at(&self, y: f64, height: f64) -> f64 {
        self.x_px - (y - height / 2.0) * self.angle_deg.to_radians().tan()
    }
}

/// Wrap an angle in degrees into (-90, 90] (a line has no sense of travel).
pub fn normalise_angle_deg(a: f64) -> f64 {
    let mut a = a % 180.0;
    if a <= -90.0 {
        a += 180.0;
    } else if a > 90.0 {
        a -= 180.0;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertical_line_through_column() {
        let m = MidLine::through((100.0, 10.0), (100.0, 300.0), 480.0).unwrap();
        assert!((m.x_px - 100.0).abs() < 1e-12);
        assert!(m.angle_deg.abs() < 1e-12);
    }

    #[test]
    fn leaning_right_at_the_top_is_positive() {
        // From (300, 400) up to (400, 300): 45 degrees clockwise from up.
        let m = MidLine::through((300.0, 400.0), (400.0, 300.0), 480.0).unwrap();
        assert!((m.angle_deg - 45.0).abs() < 1e-9);
        assert!((m.x_px - 460.0).abs() < 1e-9);
        assert!((m.x_at(400.0, 480.0) - 300.0).abs() < 1e-9);
        assert!((m.distance_to(300.0, 400.0, 480.0)).abs() < 1e-9);
        assert!((m.distance_to(460.0 + 2f64.sqrt(), 240.0, 480.0) - 1.0).abs() < 1e-9);
        // Order of the points does not matter.
        let n = MidLine::through((400.0, 300.0), (300.0, 400.0), 480.0).unwrap();
        assert_eq!(m, n);
    }

    #[test]
    fn horizontal_or_degenerate_has_none() {
        assert!(MidLine::through((0.0, 5.0), (10.0, 5.0), 480.0).is_none());
        assert!(MidLine::through((3.0, 5.0), (3.0, 5.0), 480.0).is_none());
    }

    #[test]
    fn angles_wrap_into_half_open_range() {
        assert_eq!(normalise_angle_deg(90.0), 90.0);
        assert_eq!(normalise_angle_deg(-90.0), 90.0);
        assert!((normalise_angle_deg(170.0) + 10.0).abs() < 1e-12);
        assert!((normalise_angle_deg(-100.0) - 80.0).abs() < 1e-12);
    }
}
