//! Exact image-space truth of the rows: each row's centre line at panel
//! height, projected through the pinhole (clipped to what is in front of
//! the camera) and clipped to the image, expressed in the core's
//! [`MidLine`] convention.

use nalgebra::Vector3;
use rowpilot_core::{CameraModel, MidLine, Plant, Row};
use serde::{Deserialize, Serialize};

use super::Pose;

/// The truth of one row in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowTruth {
    pub row_id: String,
    pub midline: MidLine,
    /// Distance between the projected left and right edge lines,
    /// perpendicular to the mid-line, at the image's middle row (or at the
    /// middle of the visible part if the row does not reach it).
    pub width_px: f64,
    /// Perpendicular distance from the image centre to the mid-line.
    pub centre_distance_px: f64,
    /// Length of the visible part of the centre line inside the image.
    pub visible_len_px: f64,
    /// Whether an end of the row's centre line falls inside the image.
    pub end_in_view: bool,
}

/// Points closer than this in front of the lens are behind it for
/// projection purposes (metres along the optical axis).
const NEAR_M: f64 = 1e-3;

type P2 = (f64, f64);

/// Truth for every row whose centre line projects to a usable image line
/// (in front of the camera and not horizontal in the image), with the
/// row's index in the plant.
pub fn row_truths(plant: &Plant, cam: &CameraModel, pose: &Pose) -> Vec<(usize, RowTruth)> {
    plant
        .rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| row_truth(r, cam, pose).map(|t| (i, t)))
        .collect()
}

pub fn row_truth(row: &Row, cam: &CameraModel, pose: &Pose) -> Option<RowTruth> {
    let (w, h) = (cam.width as f64, cam.height as f64);
    let z = -row.panel_height_m;
    let hd = row.heading_rad();
    let right = [-hd.sin(), hd.cos()];
    let at = |p: [f64; 2], off: f64| Vector3::new(p[0] + right[0] * off, p[1] + right[1] * off, z);
    let (a, b) = project_segment(cam, pose, &at(row.start, 0.0), &at(row.end, 0.0))?;
    let midline = MidLine::through(a, b, h)?;
    let visible = clip_to_rect(a, b, w, h);
    let visible_len_px = visible.map_or(0.0, |(p, q)| (q.0 - p.0).hypot(q.1 - p.1));

    // Measure across where the row is: the middle row if it is visible
    // there, else the middle of what is visible.
    let on_mid = (midline.x_px, h / 2.0);
    let reference = match visible {
        Some((p, q)) if p.1.min(q.1) <= h / 2.0 && h / 2.0 <= p.1.max(q.1) => on_mid,
        Some((p, q)) => ((p.0 + q.0) / 2.0, (p.1 + q.1) / 2.0),
        None => on_mid,
    };
    let (dx, dy) = midline.direction();
    let normal = (-dy, dx);
    let hw = row.width_m / 2.0;
    let edge = |off: f64| {
        let (p, q) = project_segment(cam, pose, &at(row.start, off), &at(row.end, off))?;
        intersect(reference, normal, p, q)
    };
    let width_px = (edge(hw)? - edge(-hw)?).abs();

    let inside = |p: &Vector3<f64>| {
        let c = pose.to_camera(p);
        c.z > NEAR_M
            && cam
                .project(&c)
                .is_some_and(|u| (0.0..=w).contains(&u.x) && (0.0..=h).contains(&u.y))
    };
    let end_in_view = inside(&at(row.start, 0.0)) || inside(&at(row.end, 0.0));
    Some(RowTruth {
        row_id: row.id.clone(),
        midline,
        width_px,
        centre_distance_px: midline.distance_to(w / 2.0, h / 2.0, h),
        visible_len_px,
        end_in_view,
    })
}

/// The image of the 3-D segment a-b (NED), cut where it passes behind the
/// camera. `None` if it is entirely behind.
pub fn project_segment(
    cam: &CameraModel,
    pose: &Pose,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
) -> Option<(P2, P2)> {
    let (mut ca, mut cb) = (pose.to_camera(a), pose.to_camera(b));
    if ca.z <= NEAR_M && cb.z <= NEAR_M {
        return None;
    }
    // A projected straight line stays straight, so cutting the 3-D segment
    // at the near plane and projecting the ends gives the visible image.
    if ca.z <= NEAR_M {
        ca = cb + (ca - cb) * ((cb.z - NEAR_M) / (cb.z - ca.z));
    } else if cb.z <= NEAR_M {
        cb = ca + (cb - ca) * ((ca.z - NEAR_M) / (ca.z - cb.z));
    }
    let (pa, pb) = (cam.project(&ca)?, cam.project(&cb)?);
    Some(((pa.x, pa.y), (pb.x, pb.y)))
}

/// Liang-Barsky clipping of segment p-q to [0, w] x [0, h].
pub fn clip_to_rect(p: P2, q: P2, w: f64, h: f64) -> Option<(P2, P2)> {
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (pk, qk) in [(-dx, p.0), (dx, w - p.0), (-dy, p.1), (dy, h - p.1)] {
        if pk.abs() < 1e-15 {
            if qk < 0.0 {
                return None;
            }
        } else {
            let t = qk / pk;
            if pk < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 < t1).then_some((
        (p.0 + t0 * dx, p.1 + t0 * dy),
        (p.0 + t1 * dx, p.1 + t1 * dy),
    ))
}

/// Parameter s where `origin + s * dir` meets the infinite line through p, q.
fn intersect(origin: P2, dir: P2, p: P2, q: P2) -> Option<f64> {
    let (ex, ey) = (q.0 - p.0, q.1 - p.1);
    let det = -dir.0 * ey + ex * dir.1;
    if det.abs() < 1e-12 {
        return None;
    }
    let (rx, ry) = (p.0 - origin.0, p.1 - origin.1);
    Some((-rx * ey + ex * ry) / det)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_keeps_the_inside() {
        let (p, q) = clip_to_rect((-10.0, 50.0), (110.0, 50.0), 100.0, 80.0).unwrap();
        assert!((p.0 - 0.0).abs() < 1e-12 && (q.0 - 100.0).abs() < 1e-12);
        assert!(clip_to_rect((-10.0, -5.0), (110.0, -1.0), 100.0, 80.0).is_none());
        let (p, q) = clip_to_rect((10.0, 10.0), (20.0, 30.0), 100.0, 80.0).unwrap();
        assert_eq!((p, q), ((10.0, 10.0), (20.0, 30.0)));
    }

    #[test]
    fn nadir_row_truth_is_the_pinhole_projection() {
        let cam = CameraModel::from_hfov(640, 480, 60.0).unwrap();
        let plant = Plant::regular([-50.0, 0.0], 0.0, 1, 100.0, 8.0, 2.0, 1.0);
        // 1 m east of the row, 21 m up: the row is 1 m left at 20 m depth.
        let pose = Pose::level(0.0, 1.0, 21.0, 0.0);
        let t = row_truth(&plant.rows[0], &cam, &pose).unwrap();
        let f = cam.focal_px;
        assert!((t.midline.x_px - (320.0 - f / 20.0)).abs() < 1e-9);
        assert!(t.midline.angle_deg.abs() < 1e-9);
        assert!((t.width_px - 2.0 * f / 20.0).abs() < 1e-9);
        assert!((t.centre_distance_px - f / 20.0).abs() < 1e-9);
        assert!((t.visible_len_px - 480.0).abs() < 1e-9);
        assert!(!t.end_in_view);
    }
}
