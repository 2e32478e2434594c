//! From the image to metres: where the detected row's centre line lies on the
//! ground relative to the vehicle, in the local NED frame, with the camera's
//! tilt (the vehicle's roll and pitch) compensated.
//!
//! This module owns the geometry of one observation and nothing else: no
//! state, no filtering. It implements the thesis's pixel-to-metre conversion
//! (thesis 3.2.3, `GSD = h * pixel_pitch / f`) and the change of reference
//! frame (thesis 3.2.4, camera -> body -> NED), exactly, by casting rays
//! through the camera model and intersecting them with the panel plane; the
//! first-order form the thesis's explanation uses is [`sight_row_small_angle`],
//! kept for the docs and checked against the exact form in the tests.
//!
//! Frames (docs/design.md): NED, headings from North clockwise; body x forward,
//! y right, z down; camera x right, y down in the image, z along the optical
//! axis, with `x_c = y_b, y_c = -x_b, z_c = z_b` ([`body_to_camera`]).
//! Euler angles are the usual aerospace Z-Y-X sequence:
//! `R_ned_body = Rz(yaw) * Ry(pitch) * Rx(roll)`.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rowpilot_core::camera::body_to_camera;
use rowpilot_core::{CameraModel, MidLine};

/// The vehicle's attitude at the frame's time (Z-Y-X Euler angles), radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Attitude {
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

/// One observation of a row's centre line, relative to the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowSighting {
    /// Signed distance from the vehicle's nadir to the row's centre line,
    /// metres, positive when the line is to the right of the vehicle's
    /// heading (measured along the right normal of `direction_rad`).
    pub right_m: f64,
    /// The line's direction in NED, radians from North clockwise, the sense
    /// within 90 degrees of the vehicle's yaw.
    pub direction_rad: f64,
    /// The line's point nearest the nadir, relative to the vehicle,
    /// (north, east) metres.
    pub nearest_ne: [f64; 2],
}

/// Rotation from the body frame to the level frame (yaw removed):
/// `Ry(pitch) * Rx(roll)`.
fn body_to_level(att: &Attitude) -> Matrix3<f64> {
    (Rotation3::from_axis_angle(&Vector3::y_axis(), att.pitch_rad)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), att.roll_rad))
    .into_inner()
}

/// Rotation from the camera's axes to those of the same camera held level
/// (yaw kept): what turns the frame into the view straight down
/// ([`crate::vision::LevelView`]). `flipped`: the camera is mounted turned
/// by 180 degrees (image-up is the body's back).
pub fn camera_to_level(att: &Attitude, flipped: bool) -> Matrix3<f64> {
    let b = if flipped {
        Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0)) * body_to_camera()
    } else {
        body_to_camera()
    };
    b * body_to_level(att) * b.transpose()
}

/// Where the ray through pixel `(u, v)` meets the plane `height_m` below the
/// camera, in the level frame (x forward, y right, z down) relative to the
/// camera. `None` when the ray does not point below the horizon.
fn ground_point(
    cam: &CameraModel,
    u: f64,
    v: f64,
    cam_to_level: &Matrix3<f64>,
    height_m: f64,
) -> Option<Vector3<f64>> {
    let r = cam_to_level * cam.ray(u, v);
    // A ray within ~0.06 degrees of the horizon meets the plane kilometres
    // away: no useful measurement.
    if r.z < 1e-3 * r.norm() {
        return None;
    }
    Some(r * (height_m / r.z))
}

/// The row's centre line on the ground relative to the vehicle (thesis 3.2.3
/// and 3.2.4, exact form).
///
/// `mid` is in the pixels of a frame of `width` x `height`; `camera` may be
/// for another resolution (it is scaled). `height_m`: camera height above the
/// panel surface (> 0). The rays of two points of the mid-line are cast
/// through the camera model, rotated camera -> body -> level frame with roll
/// and pitch, intersected with the plane `height_m` below, and rotated by yaw
/// to NED. `None` when a ray does not reach the plane (looking at the
/// horizon) or an input is not finite.
pub fn sight_row(
    mid: &MidLine,
    width: u32,
    height: u32,
    camera: &CameraModel,
    height_m: f64,
    att: &Attitude,
) -> Option<RowSighting> {
    let finite = [
        mid.x_px,
        mid.angle_deg,
        height_m,
        att.roll_rad,
        att.pitch_rad,
        att.yaw_rad,
    ]
    .iter()
    .all(|v| v.is_finite());
    if !finite || height_m <= 0.0 || width < 2 || height < 2 {
        return None;
    }
    let cam = if (camera.width, camera.height) == (width, height) {
        *camera
    } else {
        camera.scaled_to(width, height)
    };
    let h2 = height as f64 / 2.0;
    // Two points of the mid-line a quarter image apart about the middle row:
    // far enough apart for a well-conditioned direction, inside the frame
    // for any angle the detector reports.
    let (dx, dy) = mid.direction();
    let s = height as f64 / 4.0;
    let p1 = (mid.x_px, h2);
    let p2 = (mid.x_px + s * dx, h2 + s * dy);
    let cam_to_level = body_to_level(att) * body_to_camera().transpose();
    let g1 = ground_point(&cam, p1.0, p1.1, &cam_to_level, height_m)?;
    let g2 = ground_point(&cam, p2.0, p2.1, &cam_to_level, height_m)?;
    // Level frame (forward, right) -> NED (north, east): rotate by yaw.
    let (sy, cy) = att.yaw_rad.sin_cos();
    let ne = |g: &Vector3<f64>| [cy * g.x - sy * g.y, sy * g.x + cy * g.y];
    let (a, b) = (ne(&g1), ne(&g2));
    let (mut un, mut ue) = (b[0] - a[0], b[1] - a[1]);
    let len = un.hypot(ue);
    if len.is_nan() || len <= 1e-9 {
        return None;
    }
    un /= len;
    ue /= len;
    // Choose the sense within 90 degrees of the heading.
    if un * cy + ue * sy < 0.0 {
        un = -un;
        ue = -ue;
    }
    let along = a[0] * un + a[1] * ue;
    let nearest = [a[0] - along * un, a[1] - along * ue];
    // Right normal of the direction (un, ue) is (-ue, un).
    let right_m = nearest[0] * -ue + nearest[1] * un;
    Some(RowSighting {
        right_m,
        direction_rad: ue.atan2(un),
        nearest_ne: nearest,
    })
}

/// The first-order (small-angle) form of [`sight_row`], the one the docs use
/// to explain the compensation (docs/guidance.md, "Attitude compensation"):
///
/// ```text
/// alpha   = angle_deg (the line's angle from image-up)
/// right_m = (GSD * (x_px - cx) - h * tan(roll)) * cos(alpha) - h * tan(pitch) * sin(alpha)
/// direction = yaw + alpha
/// ```
///
/// with `GSD = h / f_px`. Rolling right tilts the optical axis to the left,
/// so the image centre sees the ground `h tan(roll)` left of the nadir;
/// pitching up tilts it forward by `h tan(pitch)`, where a line leaning by
/// alpha sits `h tan(pitch) sin(alpha)` further left. It neglects lens
/// distortion and the growth of the slant range off-axis (the error grows
/// like `h tan(roll) (offset / h)^2`): at 15 m, for roll and pitch within 5
/// degrees and |alpha| <= 20 degrees, it agrees with the exact form to
/// within 12 cm for lines up to 3 m from the nadir and 3 cm up to 1 m
/// (tested). Guidance uses the exact form.
pub fn sight_row_small_angle(
    mid: &MidLine,
    width: u32,
    height: u32,
    camera: &CameraModel,
    height_m: f64,
    att: &Attitude,
) -> Option<RowSighting> {
    if !(mid.x_px.is_finite() && height_m.is_finite() && height_m > 0.0) {
        return None;
    }
    let cam = camera.scaled_to(width, height);
    let gsd = height_m / cam.focal_px;
    let alpha = mid.angle_deg.to_radians();
    let right_m = (gsd * (mid.x_px - cam.cx) - height_m * att.roll_rad.tan()) * alpha.cos()
        - height_m * att.pitch_rad.tan() * alpha.sin();
    let dir = att.yaw_rad + alpha;
    let (sd, cd) = dir.sin_cos();
    Some(RowSighting {
        right_m,
        direction_rad: sd.atan2(cd),
        nearest_ne: [-sd * right_m, cd * right_m],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: u32 = 640;
    const H: u32 = 480;

    fn cam() -> CameraModel {
        CameraModel::from_hfov(W, H, 60.0).unwrap()
    }

    /// The mid-line a camera in pose `att`, `h` above the plane, sees of the
    /// ground line through `q` (level frame: forward, right) with direction
    /// `psi_level` (radians from forward, clockwise): project two of its
    /// points with the camera model.
    fn image_of(att: &Attitude, h: f64, q: [f64; 2], psi_level: f64) -> MidLine {
        let level_to_cam = body_to_camera() * body_to_level(att).transpose();
        let px = |t: f64| {
            let g = Vector3::new(q[0] + t * psi_level.cos(), q[1] + t * psi_level.sin(), h);
            let p = cam().project(&(level_to_cam * g)).unwrap();
            (p.x, p.y)
        };
        MidLine::through(px(-3.0), px(3.0), H as f64).unwrap()
    }

    #[test]
    fn level_offset_is_gsd_times_pixels() {
        let att = Attitude {
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 30f64.to_radians(),
        };
        let mid = MidLine {
            x_px: 400.0,
            angle_deg: 0.0,
        };
        let s = sight_row(&mid, W, H, &cam(), 15.0, &att).unwrap();
        let gsd = cam().gsd_m(15.0);
        assert!(
            (s.right_m - 80.0 * gsd).abs() < 1e-9,
            "right {} vs 80 * GSD = {}",
            s.right_m,
            80.0 * gsd
        );
        assert!((s.direction_rad - att.yaw_rad).abs() < 1e-12);
        // The nearest point lies to the right of the heading 30 deg: at
        // heading 120 deg.
        let r = [-(30f64.to_radians().sin()), 30f64.to_radians().cos()];
        assert!((s.nearest_ne[0] - r[0] * 80.0 * gsd).abs() < 1e-9);
        assert!((s.nearest_ne[1] - r[1] * 80.0 * gsd).abs() < 1e-9);
        // A frame at half the resolution: the same line at half the pixels.
        let half = MidLine {
            x_px: 200.0,
            angle_deg: 0.0,
        };
        let s2 = sight_row(&half, W / 2, H / 2, &cam(), 15.0, &att).unwrap();
        assert!((s2.right_m - s.right_m).abs() < 1e-9);
    }

    #[test]
    fn camera_to_level_turns_a_tilted_frame_into_the_level_one() {
        let cam = CameraModel::from_hfov(640, 480, 70.0).unwrap();
        let k = cam.k();
        for flipped in [false, true] {
            for (roll, pitch) in [(10.0f64, 0.0f64), (0.0, -8.0), (12.0, 5.0)] {
                let att = Attitude {
                    roll_rad: roll.to_radians(),
                    pitch_rad: pitch.to_radians(),
                    yaw_rad: 0.3,
                };
                let b = if flipped {
                    Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0)) * body_to_camera()
                } else {
                    body_to_camera()
                };
                // A point on the ground ahead and to the right, level frame.
                let p = Vector3::new(3.0, 2.0, 15.0);
                let tilted = k * (b * body_to_level(&att).transpose() * p);
                let level = k * (b * p);
                let mapped = k * camera_to_level(&att, flipped) * k.try_inverse().unwrap() * tilted;
                let px = |v: Vector3<f64>| (v.x / v.z, v.y / v.z);
                let (a, e) = (px(mapped), px(level));
                assert!(
                    (a.0 - e.0).abs() < 1e-6 && (a.1 - e.1).abs() < 1e-6,
                    "roll {roll} pitch {pitch} flipped {flipped}: {a:?} vs {e:?}"
                );
                assert!((px(tilted).0 - e.0).abs() > 1.0, "the tilt moves the point");
            }
        }
    }

    #[test]
    fn roll_and_pitch_are_compensated_exactly() {
        let h = 15.0;
        for (roll, pitch, q, psi) in [
            (5.0, 0.0, [0.0, 2.0], 0.0),
            (-5.0, 0.0, [0.0, -1.5], 0.0),
            (0.0, 5.0, [0.0, 2.0], 10.0),
            (0.0, -4.0, [1.0, 1.0], -15.0),
            (3.0, 4.0, [0.0, 2.5], 12.0),
        ] {
            let att = Attitude {
                roll_rad: f64::to_radians(roll),
                pitch_rad: f64::to_radians(pitch),
                yaw_rad: 30f64.to_radians(),
            };
            let psi = f64::to_radians(psi);
            let mid = image_of(&att, h, q, psi);
            let s = sight_row(&mid, W, H, &cam(), h, &att).unwrap();
            // True signed distance of the line from the nadir, right of psi.
            let truth = -q[0] * psi.sin() + q[1] * psi.cos();
            assert!(
                (s.right_m - truth).abs() < 0.01,
                "roll {roll} pitch {pitch}: {} vs {truth}",
                s.right_m
            );
            let dir_err = (s.direction_rad - (att.yaw_rad + psi)).abs();
            assert!(dir_err < 1e-6, "direction off by {dir_err}");
            // Ignoring the tilt would be off by about h * tan(tilt).
            let naive = sight_row(
                &mid,
                W,
                H,
                &cam(),
                h,
                &Attitude {
                    yaw_rad: att.yaw_rad,
                    ..Default::default()
                },
            )
            .unwrap();
            if roll != 0.0 {
                assert!((naive.right_m - truth).abs() > 0.5);
            }
        }
    }

    #[test]
    fn small_angle_form_agrees_within_12_cm() {
        let h = 15.0;
        let (mut worst, mut worst_near) = (0.0f64, 0.0f64);
        for roll in [-5.0, -2.0, 0.0, 2.0, 5.0] {
            for pitch in [-5.0, 0.0, 5.0] {
                for off in [-3.0, -1.0, 0.0, 1.5, 3.0] {
                    for psi in [-20.0, 0.0, 20.0] {
                        let att = Attitude {
                            roll_rad: f64::to_radians(roll),
                            pitch_rad: f64::to_radians(pitch),
                            yaw_rad: -70f64.to_radians(),
                        };
                        let psi = f64::to_radians(psi);
                        let q = [-off * psi.sin(), off * psi.cos()];
                        let mid = image_of(&att, h, q, psi);
                        let e = sight_row(&mid, W, H, &cam(), h, &att).unwrap();
                        let a = sight_row_small_angle(&mid, W, H, &cam(), h, &att).unwrap();
                        let err = (e.right_m - a.right_m).abs();
                        worst = worst.max(err);
                        if off.abs() <= 1.0 {
                            worst_near = worst_near.max(err);
                        }
                    }
                }
            }
        }
        let msg = format!("small-angle form off by {worst:.4} m ({worst_near:.4} m within 1 m)");
        eprintln!("{msg}");
        assert!(worst < 0.12, "{msg}");
        assert!(worst_near < 0.03, "{msg}");
        assert!(
            worst > 1e-3,
            "the comparison must exercise the approximation"
        );
    }

    #[test]
    fn horizon_and_bad_input_give_none() {
        let mid = MidLine {
            x_px: 320.0,
            angle_deg: 0.0,
        };
        let tilted = Attitude {
            roll_rad: 0.0,
            pitch_rad: 80f64.to_radians(),
            yaw_rad: 0.0,
        };
        assert!(sight_row(&mid, W, H, &cam(), 15.0, &tilted).is_none());
        assert!(sight_row(&mid, W, H, &cam(), 0.0, &Attitude::default()).is_none());
        let nan = MidLine {
            x_px: f64::NAN,
            angle_deg: 0.0,
        };
        assert!(sight_row(&nan, W, H, &cam(), 15.0, &Attitude::default()).is_none());
    }
}
