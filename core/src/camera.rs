//! The camera model: pinhole intrinsics, radial distortion, the mounting of a
//! downward camera on the body, and the ground sample distance (GSD).
//!
//! Image coordinates follow docs/design.md: origin at the top-left corner of the
//! top-left pixel, x right, y down, so the centre of pixel (i, j) is at
//! (i + 0.5, j + 0.5) and the image centre of a W x H image is (W/2, H/2).
//! The camera frame is the usual optical one: x right in the image, y down in
//! the image, z along the optical axis. Mounted looking down with image-up =
//! body-forward, the camera axes are x_c = y_b, y_c = -x_b, z_c = z_b.
//!
//! GSD (thesis, 3.2.3): the ground footprint of one pixel at height `h`
//! above the observed plane is `GSD = h * pixel_pitch / focal_length`, which
//! is `h / f_px` with the focal length in pixels (`f_px = f / pitch`).

use nalgebra::{Matrix3, Point2, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::range::OutOfRange;

/// Why a camera configuration was refused; each names the field at fault.
#[derive(Debug, Error, PartialEq)]
pub enum CameraError {
    #[error("camera: {0}")]
    OutOfRange(#[from] OutOfRange),
    #[error("camera: give the focal length as exactly one of focal_px, focal_mm or hfov_deg")]
    FocalLength,
}

/// Radial distortion (Brown's model, two terms), on normalised coordinates:
/// `x_d = x (1 + k1 r^2 + k2 r^4)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
}

/// The camera as written in a configuration file (TOML/JSON). The focal
/// length is given once, in pixels, in millimetres (with the pixel pitch), or
/// as the horizontal field of view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    #[serde(default)]
    pub focal_px: Option<f64>,
    #[serde(default)]
    pub focal_mm: Option<f64>,
    #[serde(default)]
    pub hfov_deg: Option<f64>,
    /// Physical size of one pixel on the sensor, micrometres.
    #[serde(default = "default_pitch_um")]
    pub pixel_pitch_um: f64,
    /// Principal point (cx, cy) in pixels; the image centre when absent.
    #[serde(default)]
    pub principal_px: Option<[f64; 2]>,
    #[serde(default)]
    pub k1: f64,
    #[serde(default)]
    pub k2: f64,
}

fn default_pitch_um() -> f64 {
    3.0
}

impl CameraConfig {
    /// A distortion-free camera with the principal point at the image
    /// centre, from its horizontal field of view (the pixel pitch is the
    /// default: it has no effect on a field-of-view focal length).
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Self {
        Self {
            width,
            height,
            focal_px: None,
            focal_mm: None,
            hfov_deg: Some(hfov_deg),
            pixel_pitch_um: default_pitch_um(),
            principal_px: None,
            k1: 0.0,
            k2: 0.0,
        }
    }
}

/// A validated pinhole camera with square pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels (fx = fy).
    pub focal_px: f64,
    /// Pixel pitch in metres.
    pub pixel_pitch_m: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Distortion,
}

/// Largest image side the model accepts; larger is a configuration error,
/// not a camera.
pub const MAX_SIDE: u32 = 16384;

impl CameraModel {
    /// A distortion-free camera with the principal point at the image centre,
    /// from its horizontal field of view.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Result<Self, CameraError> {
        Self::from_config(&CameraConfig::from_hfov(width, height, hfov_deg))
    }

    pub fn from_config(c: &CameraConfig) -> Result<Self, CameraError> {
        let side = |field, v: u32| {
            if !(2..=MAX_SIDE).contains(&v) {
                Err(CameraError::OutOfRange(OutOfRange::new(
                    field,
                    "between 2 and 16384 pixels",
                    v as f64,
                )))
            } else {
                Ok(())
            }
        };
        side("width", c.width)?;
        side("height", c.height)?;
        if !(c.pixel_pitch_um.is_finite() && c.pixel_pitch_um > 0.0 && c.pixel_pitch_um < 1000.0) {
            return Err(CameraError::OutOfRange(OutOfRange::new(
                "pixel_pitch_um",
                "positive and below 1000",
                c.pixel_pitch_um,
            )));
        }
        let pitch_m = c.pixel_pitch_um * 1e-6;
        let focal_px = match (c.focal_px, c.focal_mm, c.hfov_deg) {
            (Some(f), None, None) => positive("focal_px", f)?,
            (None, Some(mm), None) => positive("focal_mm", mm)? * 1e-3 / pitch_m,
            (None, None, Some(fov)) => {
                if !(fov.is_finite() && fov > 1.0 && fov < 170.0) {
                    return Err(CameraError::OutOfRange(OutOfRange::new(
                        "hfov_deg",
                        "between 1 and 170 degrees",
                        fov,
                    )));
                }
                c.width as f64 / 2.0 / (fov.to_radians() / 2.0).tan()
            }
            _ => return Err(CameraError::FocalLength),
        };
        let [cx, cy] = c
            .principal_px
            .unwrap_or([c.width as f64 / 2.0, c.height as f64 / 2.0]);
        for (field, v, max) in [
            ("principal_px[0]", cx, c.width),
            ("principal_px[1]", cy, c.height),
        ] {
            if !(v.is_finite() && v >= 0.0 && v <= max as f64) {
                return Err(CameraError::OutOfRange(OutOfRange::new(
                    field,
                    "inside the image",
                    v,
                )));
            }
        }
        for (field, v) in [("k1", c.k1), ("k2", c.k2)] {
            if !(v.is_finite() && v.abs() < 10.0) {
                return Err(CameraError::OutOfRange(OutOfRange::new(
                    field,
                    "finite and below 10 in magnitude",
                    v,
                )));
            }
        }
        Ok(Self {
            width: c.width,
            height: c.height,
            focal_px,
            pixel_pitch_m: pitch_m,
            cx,
            cy,
            distortion: Distortion { k1: c.k1, k2: c.k2 },
        })
    }

    /// The same camera with its image scaled to `width` x `height` (what a
    /// resized frame sees): focal length and principal point scale with it.
    pub fn scaled_to(&self, width: u32, height: u32) -> Self {
        let s = width as f64 / self.width as f64;
        Self {
            width,
            height,
            focal_px: self.focal_px * s,
            pixel_pitch_m: self.pixel_pitch_m / s,
            cx: self.cx * s,
            cy: self.cy * height as f64 / self.height as f64,
            distortion: self.distortion,
        }
    }

    /// Focal length in metres.
    pub fn focal_m(&self) -> f64 {
        self.focal_px * self.pixel_pitch_m
    }

    /// Horizontal field of view, degrees.
    pub fn hfov_deg(&self) -> f64 {
        (2.0 * (self.width as f64 / 2.0 / self.focal_px).atan()).to_degrees()
    }

    /// Ground sample distance, metres per pixel, at `height_m` above the
    /// observed plane, looking straight down (thesis 3.2.3).
    pub fn gsd_m(&self, height_m: f64) -> f64 {
        height_m * self.pixel_pitch_m / self.focal_m()
    }

    /// Width and height of the ground footprint at `height_m`, metres.
    pub fn footprint_m(&self, height_m: f64) -> (f64, f64) {
        let g = self.gsd_m(height_m);
        (g * self.width as f64, g * self.height as f64)
    }

    /// Intrinsic matrix K.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.focal_px,
            0.0,
            self.cx,
            0.0,
            self.focal_px,
            self.cy,
            0.0,
            0.0,
            1.0,
        )
    }

    /// Project a point in the camera frame to pixel coordinates, applying
    /// distortion. `None` behind the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-9 {
            return None;
        }
        let (x, y) = self.distort(p.x / p.z, p.y / p.z);
        Some(Point2::new(
            self.cx + self.focal_px * x,
            self.cy + self.focal_px * y,
        ))
    }

    /// The ray (camera frame, z = 1) through pixel coordinates `(u, v)`,
    /// removing distortion.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self.undistort((u - self.cx) / self.focal_px, (v - self.cy) / self.focal_px);
        Vector3::new(x, y, 1.0)
    }

    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let Distortion { k1, k2 } = self.distortion;
        if k1 == 0.0 && k2 == 0.0 {
            return (x, y);
        }
        let r2 = x * x + y * y;
        let s = 1.0 + k1 * r2 + k2 * r2 * r2;
        (x * s, y * s)
    }

    fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        let Distortion { k1, k2 } = self.distortion;
        if k1 == 0.0 && k2 == 0.0 {
            return (xd, yd);
        }
        // Fixed-point iteration: converges for the mild distortion of
        // inspection cameras (|k1| r^2 well below 1).
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let r2 = x * x + y * y;
            let s = 1.0 + k1 * r2 + k2 * r2 * r2;
            x = xd / s;
            y = yd / s;
        }
        (x, y)
    }
}

fn positive(field: &'static str, v: f64) -> Result<f64, CameraError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(CameraError::OutOfRange(OutOfRange::new(
            field, "positive", v,
        )))
    }
}

/// Rotation from the body frame (x forward, y right, z down) to the frame of
/// a camera looking down with image-up = body-forward.
pub fn body_to_camera() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraModel {
        CameraModel::from_hfov(640, 480, 60.0).unwrap()
    }

    #[test]
    fn gsd_matches_pitch_over_focal() {
        let c = CameraModel::from_config(&CameraConfig {
            width: 640,
            height: 512,
            focal_px: None,
            focal_mm: Some(13.0),
            hfov_deg: None,
            pixel_pitch_um: 17.0,
            principal_px: None,
            k1: 0.0,
            k2: 0.0,
        })
        .unwrap();
        // 30 m * 17 um / 13 mm = 3.923 cm per pixel.
        assert!((c.gsd_m(30.0) - 30.0 * 17e-6 / 13e-3).abs() < 1e-12);
        assert!((c.gsd_m(30.0) - 30.0 / c.focal_px).abs() < 1e-12);
    }

    #[test]
    fn hfov_round_trips() {
        assert!((cam().hfov_deg() - 60.0).abs() < 1e-9);
        let (w, _) = cam().footprint_m(10.0);
        assert!((w - 2.0 * 10.0 * 30f64.to_radians().tan()).abs() < 1e-9);
    }

    #[test]
    fn project_and_ray_are_inverse_with_distortion() {
        let mut c = cam();
        c.distortion = Distortion {
            k1: -0.12,
            k2: 0.03,
        };
        let p = Vector3::new(1.3, -0.7, 4.0);
        let px = c.project(&p).unwrap();
        let r = c.ray(px.x, px.y);
        assert!((r.x - p.x / p.z).abs() < 1e-9 && (r.y - p.y / p.z).abs() < 1e-9);
        assert!(c.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn body_forward_is_image_up() {
        let c = cam();
        // A point ahead of the vehicle and below it appears above the centre.
        let p_cam = body_to_camera() * Vector3::new(1.0, 0.0, 10.0);
        let px = c.project(&p_cam).unwrap();
        assert!((px.x - 320.0).abs() < 1e-9 && px.y < 240.0);
        // A point to the right appears right of the centre.
        let p_cam = body_to_camera() * Vector3::new(0.0, 1.0, 10.0);
        assert!(c.project(&p_cam).unwrap().x > 320.0);
        assert!((body_to_camera().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_config_names_the_field() {
        let base = CameraConfig {
            width: 640,
            height: 480,
            focal_px: Some(500.0),
            focal_mm: None,
            hfov_deg: None,
            pixel_pitch_um: 3.0,
            principal_px: None,
            k1: 0.0,
            k2: 0.0,
        };
        let mut c = base.clone();
        c.width = 0;
        assert!(CameraModel::from_config(&c)
            .unwrap_err()
            .to_string()
            .contains("width"));
        let mut c = base.clone();
        c.hfov_deg = Some(60.0);
        assert_eq!(
            CameraModel::from_config(&c).unwrap_err(),
            CameraError::FocalLength
        );
        let mut c = base.clone();
        c.focal_px = Some(f64::NAN);
        assert!(CameraModel::from_config(&c)
            .unwrap_err()
            .to_string()
            .contains("focal_px"));
        let mut c = base;
        c.principal_px = Some([700.0, 10.0]);
        assert!(CameraModel::from_config(&c)
            .unwrap_err()
            .to_string()
            .contains("principal_px[0]"));
        let err =
            toml::from_str::<CameraConfig>("width = 640\nheight = 480\nfocal = 3").unwrap_err();
        assert!(err.to_string().contains("focal"));
    }
}
