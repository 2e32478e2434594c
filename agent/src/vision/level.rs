//! The level view of a tilted frame: what the camera would see from the
//! same point looking straight down, as a homography onto the frame's
//! working pixels.
//!
//! A multirotor holds its position by tilting: in a crosswind with gusts it
//! flies rows at 5-15 degrees of roll. The row's edges run along the roll
//! axis and stay straight and nearly parallel in the frame, but the module
//! frames across the row converge towards a vanishing point to the side, a
//! few degrees at the frame's top and bottom edges, the other way each. The
//! row grouping tells a row from ground by the module pattern repeating
//! across the row, and profiles taken a few tenths of the row's width apart
//! stop agreeing once the frame lines between them are skewed by more than
//! a pixel or two. In the level view the cross-lines are square to the
//! row again; the grouping samples its texture profiles there when it is
//! told the tilt ([`super::Detector::set_level_view`]).
//!
//! A pure rotation of the camera maps its image by `H = K R K^-1` (K the
//! intrinsics, R the rotation between the two orientations), whatever the
//! scene; this module owns that map in the grouping's coordinates (working
//! pixels, origin at the image centre) and the transforms of points and
//! [`EdgeLine`]s it needs. Lens distortion is not modelled: the camera
//! models in use have none, and a few tenths of a pixel of it would not
//! change the texture measure.

use super::hough::EdgeLine;
use nalgebra::{Matrix3, Vector3};
use rowpilot_core::CameraModel;

/// What the detector is told of a frame's tilt: the camera and the rotation
/// from its axes (x right, y down in the image, z along the optical axis)
/// to those of the same camera held level and looking straight down (image
/// axes turned about the vertical as the vehicle's heading turns them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelView {
    pub camera: CameraModel,
    pub cam_to_level: Matrix3<f64>,
}

/// The homography between the level view and the frame, in working pixels
/// with the origin at the image centre, both ways.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Level {
    to_image: Matrix3<f32>,
    to_level: Matrix3<f32>,
}

impl Level {
    /// The map for a frame of `frame_w` x `frame_h` worked reduced by
    /// `factor` to `work_w` x `work_h`; `None` when the view or the camera
    /// is not usable (not finite), or for no tilt worth the cost (under a
    /// tenth of a degree).
    pub fn new(
        view: &LevelView,
        (frame_w, frame_h): (u32, u32),
        factor: u32,
        (work_w, work_h): (u32, u32),
    ) -> Option<Self> {
        let cam = if (view.camera.width, view.camera.height) == (frame_w, frame_h) {
            view.camera
        } else {
            view.camera.scaled_to(frame_w, frame_h)
        };
        let r = view.cam_to_level;
        let tilt = (r - Matrix3::identity()).norm();
        if !tilt.is_finite() || tilt < 2e-3 || !cam.focal_px.is_finite() || cam.focal_px <= 0.0 {
            return None;
        }
        let f = factor.max(1) as f64;
        // Working centred -> frame pixels.
        let (wc, hc) = (work_w as f64 / 2.0, work_h as f64 / 2.0);
        let s = Matrix3::new(f, 0.0, f * wc, 0.0, f, f * hc, 0.0, 0.0, 1.0);
        let s_inv = s.try_inverse()?;
        let k = cam.k();
        let k_inv = k.try_inverse()?;
        // x_frame = K R^T K^-1 x_level: the level ray R^T turns back into
        // the camera's.
        let to_image = s_inv * k * r.transpose() * k_inv * s;
        let to_level = s_inv * k * r * k_inv * s;
        Some(Self {
            to_image: to_image.cast(),
            to_level: to_level.cast(),
        })
    }

    /// A level-view point in the frame (`None`: behind the camera).
    #[inline]
    pub fn to_image(&self, x: f32, y: f32) -> Option<(f32, f32)> {
        apply(&self.to_image, x, y)
    }

    /// A frame point in the level view.
    #[inline]
    pub fn to_level(&self, x: f32, y: f32) -> Option<(f32, f32)> {
        apply(&self.to_level, x, y)
    }

    /// `l` in the level view, its normal kept on the same side (so two
    /// aligned lines stay aligned) and its extent mapped through its end
    /// points. `None` when the line leaves the half-space in front of the
    /// camera.
    pub fn line(&self, l: &EdgeLine) -> Option<EdgeLine> {
        let (s, c) = l.theta.sin_cos();
        // x_image = H x_level, so a line's coefficients map by H^T.
        let ll = self.to_image.tr_mul(&Vector3::new(c, s, -l.rho));
        let n = ll.x.hypot(ll.y);
        if !n.is_finite() || n < 1e-9 {
            return None;
        }
        let mut theta = ll.y.atan2(ll.x);
        let mut rho = -ll.z / n;
        // Keep the normal within a right angle of the frame line's.
        let d = (theta - l.theta + std::f32::consts::PI).rem_euclid(2.0 * std::f32::consts::PI)
            - std::f32::consts::PI;
        theta = l.theta + d;
        if d.abs() > std::f32::consts::FRAC_PI_2 {
            theta -= std::f32::consts::PI.copysign(d);
            rho = -rho;
        }
        let along = |t: f32| -> Option<f32> {
            let p = self.to_level(l.rho * c - t * s, l.rho * s + t * c)?;
            let (sn, cs) = theta.sin_cos();
            Some(-p.0 * sn + p.1 * cs)
        };
        let (t0, t1) = (along(l.t_min)?, along(l.t_max)?);
        Some(EdgeLine {
            theta,
            rho,
            t_min: t0.min(t1),
            t_max: t0.max(t1),
            ..*l
        })
    }

    /// The span `t0..t1` along the mid-line of `a` and `b` (frame), as the
    /// span along the mid-line of their level-view lines `la`, `lb`.
    pub fn span(
        &self,
        (a, b): (&EdgeLine, &EdgeLine),
        (la, lb): (&EdgeLine, &EdgeLine),
        t0: f32,
        t1: f32,
    ) -> Option<(f32, f32)> {
        let (s, c) = (0.5 * (a.theta + b.theta)).sin_cos();
        let rho = 0.5 * (a.rho + b.rho);
        let (sl, cl) = (0.5 * (la.theta + lb.theta)).sin_cos();
        let along = |t: f32| -> Option<f32> {
            let p = self.to_level(rho * c - t * s, rho * s + t * c)?;
            Some(-p.0 * sl + p.1 * cl)
        };
        let (u0, u1) = (along(t0)?, along(t1)?);
        Some((u0.min(u1), u0.max(u1)))
    }
}

#[inline]
fn apply(h: &Matrix3<f32>, x: f32, y: f32) -> Option<(f32, f32)> {
    let p = h * Vector3::new(x, y, 1.0);
    if p.z <= 1e-6 {
        return None;
    }
    Some((p.x / p.z, p.y / p.z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn cam() -> CameraModel {
        CameraModel::from_hfov(1280, 960, 86.6).unwrap()
    }

    fn rolled(deg: f64) -> LevelView {
        // Roll about the body's x axis (forward) is about the camera's -y.
        LevelView {
            camera: cam(),
            cam_to_level: Rotation3::from_axis_angle(&Vector3::y_axis(), -deg.to_radians())
                .into_inner(),
        }
    }

    #[test]
    fn no_tilt_is_no_map() {
        let v = LevelView {
            camera: cam(),
            cam_to_level: Matrix3::identity(),
        };
        assert_eq!(Level::new(&v, (1280, 960), 4, (320, 240)), None);
    }

    #[test]
    fn the_two_maps_are_inverse_and_the_centre_moves_by_the_tilt() {
        let l = Level::new(&rolled(10.0), (1280, 960), 4, (320, 240)).unwrap();
        for (x, y) in [(0.0, 0.0), (100.0, -80.0), (-150.0, 110.0)] {
            let (u, v) = l.to_image(x, y).unwrap();
            let (x2, y2) = l.to_level(u, v).unwrap();
            assert!((x2 - x).abs() < 1e-3 && (y2 - y).abs() < 1e-3, "{x2},{y2}");
        }
        // The image centre sees the ground f tan(roll) to the side of the
        // nadir: in working pixels (a quarter of the frame's).
        let (x, _) = l.to_level(0.0, 0.0).unwrap();
        let expected = cam().focal_px / 4.0 * 10f64.to_radians().tan();
        assert!((x.abs() as f64 - expected).abs() < 0.5, "{x} vs {expected}");
    }

    #[test]
    fn lines_across_a_rolled_frame_converge_and_are_parallel_in_the_level_view() {
        let l = Level::new(&rolled(10.0), (1280, 960), 4, (320, 240)).unwrap();
        // Two level-view lines across the row (horizontal: normal angle 90
        // degrees) near the top and the bottom of the frame.
        let tilt_in_frame = |y: f32| {
            let (p, q) = (l.to_image(-40.0, y).unwrap(), l.to_image(40.0, y).unwrap());
            ((q.1 - p.1) / (q.0 - p.0)).atan().to_degrees()
        };
        let (top, bottom) = (tilt_in_frame(-100.0), tilt_in_frame(100.0));
        assert!(top * bottom < 0.0 && top.abs() > 2.0, "{top} {bottom}");
        // The frame's line through those two points, taken back, is
        // horizontal again.
        let (p, q) = (
            l.to_image(-40.0, -100.0).unwrap(),
            l.to_image(40.0, -100.0).unwrap(),
        );
        let theta = (q.0 - p.0).atan2(-(q.1 - p.1));
        let rho = p.0 * theta.cos() + p.1 * theta.sin();
        let frame_line = EdgeLine {
            theta,
            rho,
            polarity: 1,
            support: 10,
            t_min: -10.0,
            t_max: 10.0,
            coverage: 1.0,
        };
        let back = l.line(&frame_line).unwrap();
        assert!((back.theta - theta).abs() < 0.5, "normal kept on its side");
        let normal_deg = back.theta.to_degrees().rem_euclid(180.0);
        assert!((normal_deg - 90.0).abs() < 0.05, "{normal_deg}");
        assert!((back.rho.abs() - 100.0).abs() < 0.05, "{}", back.rho);
    }
}
