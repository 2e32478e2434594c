//! One camera frame through the vision side, from pixels to what the agent
//! publishes and steers by: the detector (told the row's expected direction
//! as a prior), every row in view sighted in metres with the vehicle's
//! pose at the frame's exposure (thesis 3.2.3-3.2.4), the choice of the row
//! to follow, and the frame's [`DetectionMsg`] and [`Seen`] sighting.
//!
//! [`VisionPipeline`] owns the detector and the tracker, the state carried
//! from frame to frame. It does no I/O and reads no clock: the vision thread
//! (`run.rs`) hands it the frame with the pose and what the control loop
//! expects, and publishes what it returns; so it runs the same in a test as
//! in flight.

use image::DynamicImage;
use rowpilot_core::protocol::{DetectionMsg, ImageLine, Payload};
use rowpilot_core::{CameraModel, MidLine};

use crate::config::AgentConfig;
use crate::guidance::{camera_to_level, sight_row, Attitude, ExpectedRow, RowSighting};
use crate::vision::{
    AnglePrior, ConfigError, Detection, Detector, LevelView, RowTracker, TrackerConfig,
};

/// How far from the expected direction a row in view may lie [deg]: the
/// vehicle's yaw follows the row within a few degrees on it; in transit,
/// turning towards it, more.
pub const ROW_ANGLE_TOLERANCE_DEG: f64 = 20.0;

/// Below this height above the panels [m] no sighting is made: on the
/// ground and at lift-off the view is a patch of a panel or of grass.
const MIN_SIGHTING_HEIGHT_M: f64 = 0.5;

/// A frame and what is known of the moment it was taken.
#[derive(Debug, Clone, Copy)]
pub struct FrameContext<'a> {
    pub image: &'a DynamicImage,
    /// The source's frame counter.
    pub seq: u64,
    /// Exposure time, vehicle time [s].
    pub time_s: f64,
    /// Vehicle time now [s], for the detection's latency.
    pub now_s: Option<f64>,
    /// The vehicle's attitude at the exposure.
    pub attitude: Option<Attitude>,
    /// The autopilot's estimated position at the exposure, local NED [m].
    pub ned: Option<[f64; 3]>,
    /// The camera's height above the panel surface [m].
    pub height_m: Option<f64>,
    /// Where guidance expects the row being flown, on a row.
    pub expected: Option<ExpectedRow>,
    /// The course of the row being flown or flown to [rad]; without one
    /// every orientation is searched.
    pub row_course_rad: Option<f64>,
}

/// A sighting of the row followed, for the control loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    pub time_s: f64,
    /// The autopilot's estimated position the sighting was made from.
    pub vehicle_ne: [f64; 2],
    pub sighting: RowSighting,
    /// The detector's confidence in the row, 0-1.
    pub confidence: f64,
}

/// What one frame gave.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    pub detection: DetectionMsg,
    /// `None` without a row followed, or without the pose or the height to
    /// put it in metres.
    pub seen: Option<Seen>,
}

/// The vision side's state from frame to frame: see the module docs.
pub struct VisionPipeline {
    detector: Detector,
    tracker: RowTracker,
    camera: CameraModel,
    /// The camera is mounted turned (yaw offset 180 degrees): image-up is
    /// the body's back.
    flipped: bool,
}

impl VisionPipeline {
    /// The detector of `cfg.detector`, the camera of `cfg.camera`.
    pub fn new(cfg: &AgentConfig) -> Result<Self, ConfigError> {
        let mut detector = Detector::new(cfg.detector)?;
        // A camera's frames keep their kind (palette or colour): found once,
        // checked each frame.
        detector.keep_for_stream(true);
        Ok(VisionPipeline {
            detector,
            tracker: RowTracker::new(TrackerConfig::default()),
            camera: cfg.camera_model(),
            flipped: cfg.camera.yaw_offset_deg == 180.0,
        })
    }

    pub fn process(&mut self, f: &FrameContext) -> FrameResult {
        // The row's direction in the image: its course less the camera's
        // heading (image-up is the body's forward, or its back for a camera
        // mounted turned; a line's angle is the same modulo 180). A prior
        // that is refused leaves every orientation searched.
        let prior = f.row_course_rad.zip(f.attitude).and_then(|(c, a)| {
            AnglePrior::new((c - a.yaw_rad).to_degrees(), ROW_ANGLE_TOLERANCE_DEG).ok()
        });
        let _ = self.detector.set_prior(prior);
        let flipped = self.flipped;
        self.detector.set_level_view(f.attitude.map(|a| LevelView {
            camera: self.camera,
            cam_to_level: camera_to_level(&a, flipped),
        }));
        let d = self.detector.detect_image(f.image);
        let (w, h) = (d.width, d.height);
        let oriented = |m: MidLine| {
            if flipped {
                MidLine {
                    x_px: w as f64 - m.x_px,
                    angle_deg: m.angle_deg,
                }
            } else {
                m
            }
        };
        let pose = f.attitude.zip(f.ned);
        let cam = scaled(&self.camera, w, h);
        let sightings: Vec<Option<RowSighting>> = (d.rows.iter())
            .map(|r| match (&pose, f.height_m) {
                (Some((att, _)), Some(hgt)) if hgt > MIN_SIGHTING_HEIGHT_M => {
                    sight_row(&oriented(r.midline), w, h, &cam, hgt, att)
                }
                _ => None,
            })
            .collect();
        // On a row, the row to follow is the one guidance expects, not the
        // tracker's (guidance/row.rs explains why); elsewhere, and when
        // guidance would take none of them, the tracker's.
        let expected = match (f.expected, &pose) {
            (Some(x), Some((_, ned))) => {
                let seen: Vec<(usize, (RowSighting, f64))> = (sightings.iter().enumerate())
                    .filter_map(|(i, s)| Some((i, ((*s)?, d.rows[i].confidence as f64))))
                    .collect();
                let candidates: Vec<_> = seen.iter().map(|(_, c)| *c).collect();
                x.choose([ned[0], ned[1]], &candidates).map(|k| seen[k].0)
            }
            _ => None,
        };
        let target_index = match expected {
            Some(i) => {
                self.tracker.follow(&d.rows[i]);
                Some(i)
            }
            None => self.tracker.update(d),
        };
        let target = target_index.and_then(|i| d.rows.get(i));
        let mid = target.map(|r| oriented(r.midline));
        let confidence = target.map_or(0.0, |r| r.confidence as f64);
        let sighting = target_index.and_then(|i| sightings.get(i).copied().flatten());
        let detection = DetectionMsg {
            v: DetectionMsg::VERSION,
            time_s: f.time_s,
            seq: f.seq,
            width: w,
            height: h,
            found: mid.is_some(),
            x_px: mid.map(|m| m.x_px),
            angle_deg: mid.map(|m| m.angle_deg),
            confidence,
            edges: edges_of(d),
            rows_seen: d.rows.len() as u32,
            latency_ms: f.now_s.map_or(0.0, |t| ((t - f.time_s) * 1e3).max(0.0)),
            offset_m: sighting.as_ref().map(|s| s.right_m),
        };
        let seen = sighting.zip(pose).map(|(s, (_, ned))| Seen {
            time_s: f.time_s,
            vehicle_ne: [ned[0], ned[1]],
            sighting: s,
            confidence,
        });
        FrameResult { detection, seen }
    }
}

fn scaled(camera: &CameraModel, w: u32, h: u32) -> CameraModel {
    if (camera.width, camera.height) == (w, h) {
        *camera
    } else {
        camera.scaled_to(w, h)
    }
}

/// The followed row's two edges as image segments, in the frame's pixels.
fn edges_of(d: &Detection) -> Vec<ImageLine> {
    let Some(row) = d.target_row() else {
        return Vec::new();
    };
    let s = d.scale.max(1) as f64;
    let (cx, cy) = (d.width as f64 / s / 2.0, d.height as f64 / s / 2.0);
    [&row.left, &row.right]
        .iter()
        .map(|l| {
            let (c, sn) = ((l.theta as f64).cos(), (l.theta as f64).sin());
            let (r, t0, t1) = (l.rho as f64, l.t_min as f64, l.t_max as f64);
            let at = |t: f64| (cx + r * c - t * sn, cy + r * sn + t * c);
            let (a, b) = (at(t0), at(t1));
            ImageLine {
                x0: a.0 * s,
                y0: a.1 * s,
                x1: b.0 * s,
                y1: b.1 * s,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::tests::band_image;

    const H_M: f64 = 20.0;

    fn frame(x_mid: f32) -> DynamicImage {
        DynamicImage::ImageLuma8(band_image(640, 480, x_mid, 0.0, 90.0, true))
    }

    fn level(yaw_rad: f64) -> Attitude {
        Attitude {
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad,
        }
    }

    fn context(image: &DynamicImage) -> FrameContext<'_> {
        FrameContext {
            image,
            seq: 7,
            time_s: 10.0,
            now_s: Some(10.05),
            attitude: Some(level(0.0)),
            ned: Some([3.0, 4.0, -H_M]),
            height_m: Some(H_M),
            expected: None,
            row_course_rad: Some(0.0),
        }
    }

    #[test]
    fn a_row_right_of_the_centre_is_sighted_right_of_the_vehicle_in_metres() {
        let cfg = AgentConfig::default();
        let mut p = VisionPipeline::new(&cfg).unwrap();
        let img = frame(420.0);
        let out = p.process(&context(&img));
        let d = &out.detection;
        assert!(d.found, "{d:?}");
        assert_eq!((d.seq, d.time_s, d.width, d.height), (7, 10.0, 640, 480));
        assert!((d.x_px.unwrap() - 420.0).abs() < 2.0, "{d:?}");
        assert!((d.latency_ms - 50.0).abs() < 1e-6);
        assert_eq!(d.edges.len(), 2, "the followed row's two edges");
        let seen = out.seen.expect("a sighting with pose and height");
        assert_eq!(seen.vehicle_ne, [3.0, 4.0]);
        // Right of the principal point by so many pixels at the focal length.
        let cam = scaled(&cfg.camera_model(), 640, 480);
        let want = (420.0 - cam.cx) * H_M / cam.focal_px;
        assert!(
            (seen.sighting.right_m - want).abs() < 0.05 * want,
            "{} m, expected {want} m",
            seen.sighting.right_m
        );
        assert_eq!(d.offset_m, Some(seen.sighting.right_m));
    }

    #[test]
    fn without_the_pose_or_the_height_the_row_is_reported_but_not_sighted() {
        let cfg = AgentConfig::default();
        let mut p = VisionPipeline::new(&cfg).unwrap();
        let img = frame(420.0);
        for ctx in [
            FrameContext {
                ned: None,
                ..context(&img)
            },
            FrameContext {
                height_m: None,
                ..context(&img)
            },
            FrameContext {
                height_m: Some(0.2),
                ..context(&img)
            },
        ] {
            let out = p.process(&ctx);
            assert!(out.detection.found);
            assert_eq!((out.seen, out.detection.offset_m), (None, None));
        }
    }

    #[test]
    fn a_camera_mounted_turned_mirrors_the_line() {
        let mut cfg = AgentConfig::default();
        cfg.camera.yaw_offset_deg = 180.0;
        let mut p = VisionPipeline::new(&cfg).unwrap();
        let img = frame(420.0);
        let d = p.process(&context(&img)).detection;
        assert!((d.x_px.unwrap() - 220.0).abs() < 2.0, "{d:?}");
    }

    #[test]
    fn the_rows_course_limits_the_directions_searched() {
        let cfg = AgentConfig::default();
        let mut p = VisionPipeline::new(&cfg).unwrap();
        let img = frame(420.0);
        // The row runs along the image's up (the body's forward): found
        // when the row's course is the heading, not when it lies across.
        let across = FrameContext {
            row_course_rad: Some(std::f64::consts::FRAC_PI_2),
            ..context(&img)
        };
        assert!(!p.process(&across).detection.found);
        let any = FrameContext {
            row_course_rad: None,
            ..across
        };
        assert!(p.process(&any).detection.found);
        assert!(p.process(&context(&img)).detection.found);
    }

    #[test]
    fn a_frame_without_a_row_reports_none() {
        let cfg = AgentConfig::default();
        let mut p = VisionPipeline::new(&cfg).unwrap();
        let img =
            DynamicImage::ImageLuma8(image::GrayImage::from_pixel(640, 480, image::Luma([90])));
        let out = p.process(&context(&img));
        assert!(!out.detection.found);
        assert_eq!(out.detection.rows_seen, 0);
        assert!(out.detection.edges.is_empty());
        assert_eq!(out.seen, None);
    }
}
