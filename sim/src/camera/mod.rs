//! The simulated downward camera: the vehicle pose, the ray-casting renderer
//! with its image-space post-processing ([`render`], the labelled test set's
//! exact path), the SITL feed's fast renderer of the same world ([`live`]),
//! thermal palettes ([`palette`]) and the exact image-space truth of every
//! row ([`truth`]).
//!
//! It owns the chain pixel -> camera ray -> body -> NED, using the core's
//! `CameraModel` (intrinsics) and `body_to_camera` (mounting), so the
//! renderer and the truth cannot disagree with the agent about the frames.

pub mod live;
pub mod palette;
pub mod render;
pub mod truth;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rowpilot_core::camera::body_to_camera;
use rowpilot_core::CameraModel;

pub use live::LiveRenderer;
pub use palette::Palette;
pub use render::{render, Modality, PostFx, ThermalOutput};
pub use truth::{row_truth, row_truths, RowTruth};

/// Vehicle pose: position in local NED metres and attitude in radians,
/// body-to-NED = Rz(yaw) Ry(pitch) Rx(roll).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position_ned: Vector3<f64>,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Pose {
    /// Level, at `altitude_m` above the ground over (north, east), heading
    /// `yaw` radians.
    pub fn level(n: f64, e: f64, altitude_m: f64, yaw: f64) -> Self {
        Self {
            position_ned: Vector3::new(n, e, -altitude_m),
            roll: 0.0,
            pitch: 0.0,
            yaw,
        }
    }

    pub fn body_to_ned(&self) -> Matrix3<f64> {
        UnitQuaternion::from_euler_angles(self.roll, self.pitch, self.yaw)
            .to_rotation_matrix()
            .into_inner()
    }

    /// Rotation taking camera-frame vectors to NED.
    pub fn camera_to_ned(&self) -> Matrix3<f64> {
        self.body_to_ned() * body_to_camera().transpose()
    }

    /// A NED point in the camera frame (z along the optical axis).
    pub fn to_camera(&self, p_ned: &Vector3<f64>) -> Vector3<f64> {
        self.camera_to_ned().transpose() * (p_ned - self.position_ned)
    }
}

/// Where the image corners look at on the horizontal plane `z = plane_z`
/// (north, east), in image order TL, TR, BR, BL. `None` if a corner ray
/// does not come down to the plane (looking at the horizon or above).
pub fn footprint(cam: &CameraModel, pose: &Pose, plane_z: f64) -> Option<[[f64; 2]; 4]> {
    let m = pose.camera_to_ned();
    let o = pose.position_ned;
    let (w, h) = (cam.width as f64, cam.height as f64);
    let mut out = [[0.0; 2]; 4];
    for (k, (u, v)) in [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)]
        .into_iter()
        .enumerate()
    {
        let d = m * cam.ray(u, v);
        let t = (plane_z - o.z) / d.z;
        if d.z <= 1e-9 || t <= 0.0 {
            return None;
        }
        out[k] = [o.x + t * d.x, o.y + t * d.y];
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_camera_looks_down_with_image_up_forward() {
        let cam = CameraModel::from_hfov(640, 480, 60.0).unwrap();
        // Heading east: image-up is east, image-right is south.
        let pose = Pose::level(0.0, 0.0, 10.0, std::f64::consts::FRAC_PI_2);
        let ahead = cam
            .project(&pose.to_camera(&Vector3::new(0.0, 3.0, 0.0)))
            .unwrap();
        assert!((ahead.x - 320.0).abs() < 1e-9 && ahead.y < 240.0);
        let south = cam
            .project(&pose.to_camera(&Vector3::new(-3.0, 0.0, 0.0)))
            .unwrap();
        assert!(south.x > 320.0 && (south.y - 240.0).abs() < 1e-9);
        let fp = footprint(&cam, &pose, 0.0).unwrap();
        // Top-left corner of the image: ahead (east) and to the left (north).
        assert!(fp[0][0] > 0.0 && fp[0][1] > 0.0);
        let (fw, _) = cam.footprint_m(10.0);
        assert!(((fp[0][0] - fp[3][0]).abs() - 0.0).abs() < 1e-9);
        assert!(((fp[0][0] - fp[1][0]).abs() - fw).abs() < 1e-9);
    }
}
